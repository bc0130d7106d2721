//! Why a replay, a study of replays or reading a run folder back failed.

use std::path::{Path, PathBuf};

use crate::assoc::AssocError;
use crate::ekf::{EkfError, HealthError};
use crate::eval::tum::TumError;

/// The replay's error: a step that failed (with its laser frame and time), a run folder
/// that cannot be read back (with its file and, where there is one, its line), or a study
/// that cannot run. Its `Display` is the whole message a user needs; the underlying error,
/// where there is one, is its `source`.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The method name is none of [`crate::assoc::METHOD_NAMES`], or its settings are wrong.
    #[error(transparent)]
    Method(#[from] AssocError),
    #[error("association failed at laser frame {frame} (t = {time:.3} s)")]
    Assoc {
        frame: usize,
        time: f64,
        #[source]
        source: AssocError,
    },
    /// The associator's answer does not fit the frame (an associator written outside the
    /// crate, or a bug).
    #[error("associator `{name}` at laser frame {frame}: {message}")]
    Answer {
        name: String,
        frame: usize,
        message: String,
    },
    #[error("update failed at laser frame {frame} (t = {time:.3} s)")]
    Update {
        frame: usize,
        time: f64,
        #[source]
        source: EkfError,
    },
    #[error("health check failed at laser frame {frame} (t = {time:.3} s): {source}")]
    Health {
        frame: usize,
        time: f64,
        #[source]
        source: HealthError,
    },
    /// A file that cannot be opened or read.
    #[error("{}: cannot read", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A file read that holds something wrong: `line` is 1-based, `None` for the file as
    /// a whole (a missing file, a file that is no run's).
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        path: PathBuf,
        line: Option<u64>,
        message: String,
    },
    /// A frame asked for that the run or the data does not have.
    #[error("{0}")]
    Frame(String),
    #[error("writing {name}")]
    Tum {
        name: &'static str,
        #[source]
        source: TumError,
    },
    /// Serialising an output (JSON, CSV) or writing a folder.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A Monte Carlo study that cannot run as configured.
    #[error("{0}")]
    Study(String),
    /// One run of a study failed.
    #[error("{method}, run {run} (seed {seed})")]
    Run {
        method: String,
        run: usize,
        seed: u64,
        #[source]
        source: Box<ReplayError>,
    },
}

impl ReplayError {
    /// A file that holds something wrong, at `line` (1-based) or as a whole.
    pub fn invalid(path: &Path, line: Option<u64>, message: impl Into<String>) -> ReplayError {
        ReplayError::Invalid {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    /// A file that cannot be opened or read.
    pub fn read(path: &Path, source: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> ReplayError {
        ReplayError::Read {
            path: path.to_path_buf(),
            source: source.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_file_and_line() {
        let e = ReplayError::invalid(Path::new("run/steps.csv"), Some(7), "time: expected a number");
        assert_eq!(e.to_string(), "run/steps.csv:7: time: expected a number");
        let e = ReplayError::invalid(Path::new("run/steps.csv"), None, "no such file");
        assert_eq!(e.to_string(), "run/steps.csv: no such file");
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let e = ReplayError::read(Path::new("run/summary.json"), io);
        assert_eq!(e.to_string(), "run/summary.json: cannot read");
        assert_eq!(
            std::error::Error::source(&e).expect("a source").to_string(),
            "gone"
        );
    }

    #[test]
    fn a_failed_run_of_a_study_names_method_run_and_seed_then_the_step() {
        let step = ReplayError::Answer {
            name: "mine".into(),
            frame: 3,
            message: "2 decisions for 3 measurements".into(),
        };
        let e = ReplayError::Run {
            method: "jcbb".into(),
            run: 4,
            seed: 11,
            source: Box::new(step),
        };
        assert_eq!(e.to_string(), "jcbb, run 4 (seed 11)");
        let cause = std::error::Error::source(&e).expect("a source").to_string();
        assert_eq!(
            cause,
            "associator `mine` at laser frame 3: 2 decisions for 3 measurements"
        );
    }
}
