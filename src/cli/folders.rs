//! The folders the commands read and write: run folders named directly or through the
//! compare folder holding them, and the checks on an output folder before any work.

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Result};

use crate::data::DataFormat;
use crate::replay::io as runio;

/// `comparison.json` and `comparison.md` of a compare folder.
const COMPARISON: &str = "comparison.json";
const COMPARISON_MD: &str = "comparison.md";
/// `partial.json` of a shard's folder (`stress --shard`, `compare --runs --shard`).
pub(super) const PARTIAL: &str = "partial.json";

/// Parses `--shard K/N`.
pub(super) fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {s}: expected K/N with 1 <= K <= N (e.g. 2/8)");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// The run folders that command-line arguments mean: a run folder is itself; a folder
/// holding run folders (a compare folder) means those, in the comparison's order; any
/// other entry (what a glob such as `runs/compare/*` also catches: `comparison.json`,
/// `plots/`) is named on stderr and skipped. A path that does not exist is an error, and
/// so is an argument list with no run folder at all.
pub(super) fn expand_runs(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut runs = Vec::new();
    let mut skipped = Vec::new();
    for arg in args {
        if arg.symlink_metadata().is_err() {
            bail!("{}: no such file or folder", arg.display());
        }
        if runio::is_run_folder(arg) {
            runs.push(arg.clone());
            continue;
        }
        let inside = runs_inside(arg);
        if inside.is_empty() {
            skipped.push(arg);
        } else {
            runs.extend(inside);
        }
    }
    if runs.is_empty() {
        let what = match skipped.as_slice() {
            [one] => format!("{}: not a run folder", one.display()),
            _ => "no run folder among the arguments".to_string(),
        };
        bail!(
            "{what}: a run folder holds {} and {} (written by `vpslam replay` or `compare`); a compare folder holds run folders",
            runio::SUMMARY,
            runio::STEPS
        );
    }
    for s in skipped.iter().filter(|_| !super::context::quiet()) {
        eprintln!("skipping {}: not a run folder", s.display());
    }
    Ok(runs)
}

/// The run folders directly inside `dir`: first those `comparison.json` lists, in its
/// order, then any other, by name.
fn runs_inside(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| runio::is_run_folder(p))
        .collect();
    found.sort();
    let listed: Vec<String> = std::fs::read_to_string(dir.join(COMPARISON))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<serde_json::Value>>(&t).ok())
        .unwrap_or_default()
        .iter()
        .filter_map(|r| r.get("method").and_then(|m| m.as_str()).map(str::to_string))
        .collect();
    let mut ordered = Vec::new();
    for name in listed {
        if let Some(i) = found
            .iter()
            .position(|p| p.file_name().is_some_and(|n| *n == *name))
        {
            ordered.push(found.remove(i));
        }
    }
    ordered.extend(found);
    ordered
}

/// Checks that `dir` is a replay's run folder (the commands that read one run's files),
/// with a message that says what it is instead.
pub(super) fn check_run_folder(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!("{}: no such run folder", dir.display());
    }
    if dir.join(runio::STUDY_RUNS).exists() {
        bail!(
            "{}: is a study folder (of `simulate`, `stress` or `compare --runs`: it holds {}), not a replay run folder",
            dir.display(),
            runio::STUDY_RUNS
        );
    }
    if !runio::is_run_folder(dir) {
        let what = if runs_inside(dir).is_empty() {
            "not a replay run folder"
        } else {
            "a compare folder, not a replay run folder: name one of its runs"
        };
        bail!(
            "{}: {what} (a run folder holds {} and {}, written by `vpslam replay` or `compare`)",
            dir.display(),
            runio::SUMMARY,
            runio::STEPS
        );
    }
    Ok(())
}

/// What a command does with its output folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum OutKind {
    /// The command's own folder (a run, a comparison, a study): replaced whole.
    Folder,
    /// A folder of pictures (`plot --out`): the plots are written into it, replacing the
    /// pictures of the same names.
    Pictures,
}

/// Checks, before any work, that a folder the command will write files into can be one
/// (`diff --out`, `smooth --out`): not an empty path, not an existing file.
pub(super) fn check_out_folder(out: &Path, flag: &str) -> Result<()> {
    if out.as_os_str().is_empty() {
        bail!("{flag}: the path is empty");
    }
    if out.exists() && !out.is_dir() {
        bail!("{flag} {}: is a file, not a folder", out.display());
    }
    Ok(())
}

/// Checks an output folder before any work: `flag` names it in the messages.
///
/// - a regular file there is an error;
/// - the dataset's folder (one holding a complete set of one of the three distributions,
///   or a file of one and no vpslam output), or a folder inside it, is refused, `--force`
///   or not;
/// - a [`OutKind::Folder`] that holds the current folder or the data folder `data` is
///   refused (replacing it would delete them);
/// - a non-empty folder that is not a vpslam output (no `summary.json`,
///   `comparison.json`, `comparison.md` or `partial.json`; for [`OutKind::Pictures`]: holding anything but
///   pictures) is refused unless `force`.
pub(super) fn check_out_dir(
    out: &Path,
    flag: &str,
    force: bool,
    kind: OutKind,
    data: Option<&Path>,
) -> Result<()> {
    check_out_folder(out, flag)?;
    let shown = out.display();
    let abs = absolute(out);
    for dir in abs.ancestors() {
        if let Some(file) = dataset_file(dir) {
            let place = if dir == abs {
                "is the dataset folder".to_string()
            } else {
                format!("lies inside the dataset folder {}", dir.display())
            };
            bail!(
                "{flag} {shown}: {place} (it holds {file}): vpslam never writes there, not even with --force; choose another folder"
            );
        }
    }
    if kind == OutKind::Folder {
        if let Ok(cwd) = std::env::current_dir() {
            if absolute(&cwd).starts_with(&abs) {
                bail!("{flag} {shown}: holds the current folder, which vpslam does not replace; choose another folder");
            }
        }
        if let Some(d) = data {
            if absolute(d).starts_with(&abs) {
                bail!(
                    "{flag} {shown}: holds the data folder {}: replacing it would delete the data; choose another folder",
                    d.display()
                );
            }
        }
    }
    if force || !out.is_dir() || is_empty_dir(out) {
        return Ok(());
    }
    match kind {
        OutKind::Folder if !is_vpslam_output(out) => bail!(
            "{flag} {shown}: the folder is not empty and is not a vpslam output (it has no {}, {COMPARISON}, {COMPARISON_MD} or {PARTIAL}): pass --force to replace it, or choose another folder",
            runio::SUMMARY
        ),
        OutKind::Pictures if !only_pictures(out) => bail!(
            "{flag} {shown}: the folder holds files other than pictures (PNG, SVG, GIF): pass --force to write the plots into it anyway, or choose another folder"
        ),
        _ => Ok(()),
    }
}

/// A folder vpslam wrote: a run, a comparison, a study or a shard.
fn is_vpslam_output(dir: &Path) -> bool {
    [runio::SUMMARY, COMPARISON, COMPARISON_MD, PARTIAL]
        .iter()
        .any(|f| dir.join(f).is_file())
}

fn is_empty_dir(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|mut e| e.next().is_none())
}

/// Every file under `dir` (its subfolders too) is a picture.
fn only_pictures(dir: &Path) -> bool {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return false;
    };
    entries.filter_map(|e| e.ok()).all(|e| {
        let p = e.path();
        if p.is_dir() {
            only_pictures(&p)
        } else {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "png" | "svg" | "gif"))
        }
    })
}

/// Why `dir` is the dataset's folder, or `None`: it holds a complete set of one of the
/// three distributions, or a file of one and is not a vpslam output (a run folder may hold
/// the `measurements.dat` of `vpslam detect --out`).
fn dataset_file(dir: &Path) -> Option<&'static str> {
    let complete = DataFormat::PRIORITY
        .iter()
        .find(|f| f.files().iter().all(|n| dir.join(n).is_file()));
    if let Some(f) = complete {
        return f.files().first().copied();
    }
    if is_vpslam_output(dir) {
        return None;
    }
    DataFormat::PRIORITY
        .iter()
        .flat_map(|f| f.files().iter().copied())
        .find(|f| dir.join(f).is_file())
}

/// `p` made absolute with its existing part resolved (symbolic links, `..`), the part
/// that does not exist yet appended as written.
fn absolute(p: &Path) -> PathBuf {
    let joined = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    let mut existing = joined.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = std::fs::canonicalize(existing) {
            let mut out = c;
            for part in rest.iter().rev() {
                out.push(part);
            }
            return normalise(&out);
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return normalise(&joined),
        }
    }
}

/// Drops `.` and resolves `..` lexically.
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}
