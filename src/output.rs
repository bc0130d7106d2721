//! Output through one place: results are serialized to bytes in memory and written to a
//! folder atomically — every file goes to a temporary name first and is renamed only when
//! all of them were written, so a failed run never leaves half-written files and never
//! changes what the folder held before.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

/// Why outputs could not be serialised or written: the path and what was being done.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("serializing JSON")]
    Json(#[source] serde_json::Error),
    #[error("serializing CSV")]
    Csv(#[source] csv::Error),
    /// An I/O step that failed: `what` says which (e.g. "creating /runs/x").
    #[error("{what}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A path that cannot take the output (a file where a folder must go, or the reverse).
    #[error("{0}")]
    Path(String),
}

type Result<T> = std::result::Result<T, OutputError>;

/// The I/O step `what` failed with `source`.
fn io(what: String) -> impl FnOnce(std::io::Error) -> OutputError {
    move |source| OutputError::Io { what, source }
}

/// CSV of serde records after leading columns their type does not know (a study's axes)
/// and before trailing ones (one pair per model): the header is `lead`, the field names of
/// `T` and `trail`; each row is its lead values, its record as serde writes it (numbers as
/// in every other CSV of a run folder) and its trail values. The lead and trail values of
/// every row must match the header in number.
pub fn csv_with_columns<T: Serialize + Default>(
    lead: &[String],
    trail: &[String],
    rows: impl IntoIterator<Item = (Vec<String>, T, Vec<String>)>,
) -> Result<Vec<u8>> {
    let fields = {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(T::default()).map_err(OutputError::Csv)?;
        let bytes = w
            .into_inner()
            .map_err(|e| io("finishing CSV".into())(e.into_error()))?;
        let mut r = csv::Reader::from_reader(bytes.as_slice());
        r.headers().map_err(OutputError::Csv)?.clone()
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(
        lead.iter()
            .map(String::as_str)
            .chain(&fields)
            .chain(trail.iter().map(String::as_str)),
    )
    .map_err(OutputError::Csv)?;
    for (before, row, after) in rows {
        let record = {
            let mut one = csv::WriterBuilder::new()
                .has_headers(false)
                .from_writer(Vec::new());
            one.serialize(&row).map_err(OutputError::Csv)?;
            let bytes = one
                .into_inner()
                .map_err(|e| io("finishing CSV".into())(e.into_error()))?;
            let mut r = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(bytes.as_slice());
            r.records()
                .next()
                .transpose()
                .map_err(OutputError::Csv)?
                .unwrap_or_default()
        };
        if before.len() != lead.len() || after.len() != trail.len() || record.len() != fields.len() {
            return Err(OutputError::Path(format!(
                "a CSV row of {} + {} + {} fields under a header of {} + {} + {}",
                before.len(),
                record.len(),
                after.len(),
                lead.len(),
                fields.len(),
                trail.len()
            )));
        }
        w.write_record(
            before
                .iter()
                .map(String::as_str)
                .chain(&record)
                .chain(after.iter().map(String::as_str)),
        )
        .map_err(OutputError::Csv)?;
    }
    w.into_inner()
        .map_err(|e| io("finishing CSV".into())(e.into_error()))
}

/// A set of files to be written together.
#[derive(Debug, Default)]
pub struct Outputs {
    files: Vec<(PathBuf, Vec<u8>)>,
}

impl Outputs {
    pub fn new() -> Self {
        Outputs::default()
    }

    /// Adds a file (path relative to the output folder) with the given contents; a later
    /// file with the same path replaces an earlier one.
    pub fn add(&mut self, rel: impl Into<PathBuf>, bytes: Vec<u8>) {
        let rel = rel.into();
        self.files.retain(|(p, _)| *p != rel);
        self.files.push((rel, bytes));
    }

    /// Adds pretty-printed JSON with a trailing newline.
    pub fn add_json<T: Serialize>(&mut self, rel: impl Into<PathBuf>, value: &T) -> Result<()> {
        let mut bytes = serde_json::to_vec_pretty(value).map_err(OutputError::Json)?;
        bytes.push(b'\n');
        self.add(rel, bytes);
        Ok(())
    }

    /// Adds a CSV file with a header row from the serde field names of `T`.
    pub fn add_csv<T: Serialize>(&mut self, rel: impl Into<PathBuf>, rows: &[T]) -> Result<()> {
        let mut w = csv::Writer::from_writer(Vec::new());
        for r in rows {
            w.serialize(r).map_err(OutputError::Csv)?;
        }
        let bytes = w
            .into_inner()
            .map_err(|e| io("finishing CSV".into())(e.into_error()))?;
        self.add(rel, bytes);
        Ok(())
    }

    /// Adds every file of `other` under the relative folder `dir` (to commit several
    /// folders' files together).
    pub fn add_under(&mut self, dir: impl AsRef<Path>, other: Outputs) {
        for (rel, bytes) in other.files {
            self.add(dir.as_ref().join(rel), bytes);
        }
    }

    pub fn paths(&self) -> impl Iterator<Item = &Path> {
        self.files.iter().map(|(p, _)| p.as_path())
    }

    /// Writes every file under `dir` (created if needed): all to temporary names first,
    /// then renamed into place. On any error the temporary files are removed and the
    /// folder's previous contents are left as they were.
    pub fn commit(&self, dir: &Path) -> Result<()> {
        crate::interrupt::critical(dir, || self.commit_files(dir))
    }

    /// Writes every file into a new folder that then takes the place of `dir` whole:
    /// nothing `dir` held before is left (a compare folder's runs of methods no longer
    /// compared, a run's stale `smooth/`). The new folder is built beside `dir` under a
    /// temporary name and swapped in by renames, so a failure leaves `dir` as it was. A
    /// symbolic link to a folder is followed (the folder it names is replaced).
    pub fn commit_replacing(&self, dir: &Path) -> Result<()> {
        crate::interrupt::critical(dir, || self.replace_dir(dir))
    }

    fn replace_dir(&self, dir: &Path) -> Result<()> {
        let is_link = dir.symlink_metadata().is_ok_and(|m| m.file_type().is_symlink());
        let target = if is_link {
            fs::canonicalize(dir).map_err(io(format!("resolving {}", dir.display())))?
        } else {
            dir.to_path_buf()
        };
        let Some(name) = target.file_name().map(|n| n.to_string_lossy().into_owned()) else {
            return Err(OutputError::Path(format!(
                "{}: cannot be replaced (name a folder)",
                dir.display()
            )));
        };
        let parent = target
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        fs::create_dir_all(&parent).map_err(io(format!("creating {}", parent.display())))?;
        let pid = std::process::id();
        let fresh = parent.join(format!(".{name}.new.{pid}.tmp"));
        let old = parent.join(format!(".{name}.old.{pid}.tmp"));
        let _ = fs::remove_dir_all(&fresh);
        fs::create_dir_all(&fresh).map_err(io(format!("creating {}", fresh.display())))?;
        if let Err(e) = self.commit_files(&fresh) {
            let _ = fs::remove_dir_all(&fresh);
            return Err(e);
        }
        if !target.exists() {
            return fs::rename(&fresh, &target).map_err(|e| {
                let _ = fs::remove_dir_all(&fresh);
                io(format!("renaming {} to {}", fresh.display(), target.display()))(e)
            });
        }
        if !target.is_dir() {
            let _ = fs::remove_dir_all(&fresh);
            return Err(OutputError::Path(format!(
                "{}: is a file, not a folder",
                target.display()
            )));
        }
        if let Err(e) = fs::rename(&target, &old) {
            let _ = fs::remove_dir_all(&fresh);
            return Err(io(format!("moving {} aside", target.display()))(e));
        }
        if let Err(e) = fs::rename(&fresh, &target) {
            let _ = fs::rename(&old, &target);
            let _ = fs::remove_dir_all(&fresh);
            return Err(io(format!(
                "renaming {} to {}",
                fresh.display(),
                target.display()
            ))(e));
        }
        fs::remove_dir_all(&old).map_err(io(format!(
            "removing the previous contents of {} (left in {})",
            target.display(),
            old.display()
        )))
    }

    fn commit_files(&self, dir: &Path) -> Result<()> {
        let mut temps: Vec<(PathBuf, PathBuf)> = Vec::new();
        let result = (|| -> Result<()> {
            for (rel, bytes) in &self.files {
                let target = dir.join(rel);
                let parent = target.parent().unwrap_or(dir).to_path_buf();
                fs::create_dir_all(&parent).map_err(io(format!("creating {}", parent.display())))?;
                let name = target
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let tmp = parent.join(format!(".{name}.{}.tmp", std::process::id()));
                temps.push((tmp.clone(), target.clone()));
                if target.is_dir() {
                    return Err(OutputError::Path(format!(
                        "{} is a directory, cannot write a file there",
                        target.display()
                    )));
                }
                let mut f = fs::File::create(&tmp).map_err(io(format!("creating {}", tmp.display())))?;
                f.write_all(bytes)
                    .map_err(io(format!("writing {}", tmp.display())))?;
                f.sync_all().ok();
            }
            Ok(())
        })();
        if let Err(e) = result {
            for (tmp, _) in &temps {
                let _ = fs::remove_file(tmp);
            }
            return Err(e);
        }
        for (i, (tmp, target)) in temps.iter().enumerate() {
            if let Err(e) = fs::rename(tmp, target) {
                for (t, _) in &temps[i..] {
                    let _ = fs::remove_file(t);
                }
                return Err(io(format!("renaming {} to {}", tmp.display(), target.display()))(
                    e,
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, Default)]
    struct Row<'a> {
        name: &'a str,
        x: f64,
        n: Option<u32>,
    }

    #[test]
    fn csv_columns_around_serde_records() {
        let rows = vec![
            (
                vec!["1".to_string()],
                Row {
                    name: "a, b",
                    x: 0.5,
                    n: Some(3),
                },
                vec!["t".to_string()],
            ),
            (
                vec!["2".to_string()],
                Row {
                    name: "c",
                    x: 2.0,
                    n: None,
                },
                vec!["u".to_string()],
            ),
        ];
        let bytes = csv_with_columns(&["axis".to_string()], &["model".to_string()], rows).expect("csv");
        assert_eq!(
            String::from_utf8(bytes).expect("utf-8"),
            "axis,name,x,n,model\n1,\"a, b\",0.5,3,t\n2,c,2.0,,u\n"
        );
        let empty = csv_with_columns::<Row>(&["axis".to_string()], &[], Vec::new()).expect("csv");
        assert_eq!(empty, b"axis,name,x,n\n");
        let short = vec![(Vec::new(), Row::default(), Vec::new())];
        assert!(
            csv_with_columns(&["axis".to_string()], &[], short).is_err(),
            "a row without its axis"
        );
    }

    #[test]
    fn commit_writes_all_files_and_no_temporaries() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut o = Outputs::new();
        o.add("a.txt", b"one".to_vec());
        o.add("sub/b.txt", b"two".to_vec());
        o.add("a.txt", b"uno".to_vec());
        o.commit(dir.path()).expect("commit");
        assert_eq!(fs::read(dir.path().join("a.txt")).expect("a"), b"uno");
        assert_eq!(fs::read(dir.path().join("sub/b.txt")).expect("b"), b"two");
        let names: Vec<_> = fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("e").file_name())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn failed_commit_leaves_previous_contents() {
        let dir = tempfile::tempdir().expect("tempdir");
        fs::write(dir.path().join("a.txt"), b"old").expect("write");
        // A regular file where a folder must go makes the second write fail.
        fs::write(dir.path().join("sub"), b"a file").expect("write");
        let mut o = Outputs::new();
        o.add("a.txt", b"new".to_vec());
        o.add("sub/b.txt", b"cannot: sub is a file".to_vec());
        assert!(o.commit(dir.path()).is_err());
        assert_eq!(fs::read(dir.path().join("a.txt")).expect("a"), b"old");
        let temps: Vec<_> = fs::read_dir(dir.path())
            .expect("ls")
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(temps.is_empty());
    }

    #[test]
    fn commit_replacing_leaves_nothing_of_the_old_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("out");
        fs::create_dir_all(dir.join("stale")).expect("mkdir");
        fs::write(dir.join("stale/run.csv"), b"old").expect("write");
        fs::write(dir.join("a.txt"), b"old").expect("write");
        let mut o = Outputs::new();
        o.add("a.txt", b"new".to_vec());
        o.add("sub/b.txt", b"two".to_vec());
        o.commit_replacing(&dir).expect("commit");
        assert_eq!(fs::read(dir.join("a.txt")).expect("a"), b"new");
        assert!(!dir.join("stale").exists());
        let names: Vec<_> = fs::read_dir(tmp.path())
            .expect("ls")
            .map(|e| e.expect("e").file_name())
            .collect();
        assert_eq!(names, ["out"], "no temporary folder left");
        // Into a folder that does not exist yet, and with nothing to write.
        Outputs::new()
            .commit_replacing(&tmp.path().join("new/empty"))
            .expect("commit");
        assert!(tmp.path().join("new/empty").is_dir());
    }

    #[test]
    fn failed_commit_replacing_leaves_the_old_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("out");
        fs::create_dir(&dir).expect("mkdir");
        fs::write(dir.join("a.txt"), b"old").expect("write");
        let mut o = Outputs::new();
        o.add("x", b"a file".to_vec());
        // `x` is a file, so nothing can go under it: the build of the new folder fails.
        o.add("x/b.txt", b"cannot".to_vec());
        assert!(o.commit_replacing(&dir).is_err());
        assert_eq!(fs::read(dir.join("a.txt")).expect("a"), b"old");
        let names: Vec<_> = fs::read_dir(tmp.path())
            .expect("ls")
            .map(|e| e.expect("e").file_name())
            .collect();
        assert_eq!(names, ["out"], "no temporary folder left");
    }
}
