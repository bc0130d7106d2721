//! Reading and writing run folders.

use std::path::Path;

use serde::de::DeserializeOwned;

use super::{DecisionRow, LandmarkRow, MapRow, ReplayError, ReplayResult, StepRow, Summary, TrajectoryRow};
use crate::config::Config;
use crate::eval::gps::GpsResidual;
use crate::eval::tum::{self, PlanarPose};
use crate::output::Outputs;

type Result<T> = std::result::Result<T, ReplayError>;

/// The files of a run folder.
pub const SUMMARY: &str = "summary.json";
pub const STEPS: &str = "steps.csv";
pub const TRAJECTORY: &str = "trajectory.csv";
pub const MAP: &str = "map.csv";
pub const GPS: &str = "gps.csv";
pub const DECISIONS: &str = "decisions.csv";
/// Every landmark created: when, when it was removed, its last estimate.
pub const LANDMARKS: &str = "landmarks.csv";
pub const CONFIG: &str = "config.toml";
/// The estimate at every time of `trajectory.csv` (the last row of a repeated time), in
/// the TUM format (for evo).
pub const TRAJECTORY_TUM: &str = "trajectory.tum";
/// The GPS fixes the evaluation used, in the GPS frame, in the TUM format (heading 0).
pub const GPS_TUM: &str = "gps.tum";
/// The estimate interpolated at the times of `gps.tum`, in the TUM format.
pub const TRAJECTORY_AT_GPS_TUM: &str = "trajectory_at_gps.tum";

/// The run folder's own description of its files.
pub const README: &str = "README.md";

/// One file of a run folder, as its `README.md` describes it: what it holds and, for a
/// table, each column with its unit.
pub struct FileDoc {
    pub name: &'static str,
    pub what: &'static str,
    pub columns: &'static [(&'static str, &'static str)],
}

/// Every file a replay writes into its run folder: the one table `README.md` is made from.
pub const RUN_FILES: &[FileDoc] = &[
    FileDoc {
        name: README,
        what: "this description of the folder",
        columns: &[],
    },
    FileDoc {
        name: SUMMARY,
        what: "the run in figures: method, data folder and format, counts, GPS errors under each protocol (m), association and step times (ms, wall and thread CPU), work counters, budget, divergence, canopy share",
        columns: &[],
    },
    FileDoc {
        name: CONFIG,
        what: "the effective configuration, every key (pass it back with `--config`); with `summary.json`'s `data_dir` and `assoc` it rebuilds any frame",
        columns: &[],
    },
    FileDoc {
        name: STEPS,
        what: "one row per laser frame: row k (0-based, after the header) is frame k, the `frame` of decisions.csv and of `vpslam frame --frame k`",
        columns: &[
            ("time", "log time of the laser frame (s)"),
            ("measurements", "detections inside the range limits (each gets one decision)"),
            ("map_features", "landmarks in the map before the association"),
            ("local_features", "landmarks the method considered (OCDJCBB: its local region; the others: the whole map)"),
            ("groups", "OPTICS groups of the measurements (OCDJCBB)"),
            ("matched", "measurements paired with a landmark"),
            ("new", "measurements that made a new landmark"),
            ("rejected", "measurements neither paired nor made new"),
            ("assoc_ms", "wall time of the association (ms)"),
            ("step_ms", "wall time of the whole step: predict, associate, update, add (ms)"),
            ("assoc_cpu_ms", "the thread's CPU time of the association (ms; empty without a thread CPU clock)"),
            ("step_cpu_ms", "the thread's CPU time of the whole step (ms)"),
            ("assoc_ctx_switches", "involuntary context switches during the association"),
            ("ctx_switches", "involuntary context switches during the step"),
            ("assoc_preempted", "the association was switched out or waited (true/false)"),
            ("preempted", "the step was switched out or waited (true/false)"),
            ("search_stopped", "the anytime limit or node cap stopped the search (true/false)"),
            ("gating_tests", "individual NIS tests"),
            ("nodes", "interpretation-tree nodes tested for joint compatibility"),
            ("tree_nodes", "interpretation-tree nodes visited, unpaired branches included"),
            ("cdt_transforms", "central-difference transforms"),
            ("cdt_dim_sum", "sum of their dimensions L"),
            ("cdt_dim_max", "largest dimension L"),
            ("update_k", "pairings in the EKF update (k)"),
            ("update_n", "landmarks in the state at the update (n; the update costs O(k·n²))"),
            ("divergence_alarm", "the divergence detector's alarm is up after this frame (true/false)"),
            ("global_update", "the compressed EKF brought the whole map up to date in this frame, inside its step time (true/false; always false for the full EKF)"),
            ("gate_rejected", "pairings the update gate rejected before the update (0 without `[assoc] update_gate`)"),
        ],
    },
    FileDoc {
        name: TRAJECTORY,
        what: "the estimated laser pose and its covariance, in the map frame: at the start and after each laser frame's update (`--trajectory laser`, the default), or also at every odometry sample (`--trajectory odometry`; where a sample and a frame share a time, two rows: before and after the update); summary.json's `trajectory_rate` says which",
        columns: &[
            ("time", "log time (s)"),
            ("x", "position (m)"),
            ("y", "position (m)"),
            ("phi", "heading (rad)"),
            ("p_xx", "covariance of x (m²)"),
            ("p_xy", "covariance of x and y (m²)"),
            ("p_xphi", "covariance of x and phi (m·rad)"),
            ("p_yy", "covariance of y (m²)"),
            ("p_yphi", "covariance of y and phi (m·rad)"),
            ("p_phiphi", "covariance of phi (rad²)"),
        ],
    },
    FileDoc {
        name: MAP,
        what: "the final map: the landmarks in the state at the end, in the map frame (landmarks.csv also has the removed ones)",
        columns: &[
            ("id", "landmark id, as in decisions.csv and landmarks.csv"),
            ("x", "position (m)"),
            ("y", "position (m)"),
            ("sxx", "covariance of x (m²)"),
            ("sxy", "covariance of x and y (m²)"),
            ("syy", "covariance of y (m²)"),
            ("observed", "times observed, the creating measurement included"),
            ("tentative", "not yet confirmed by landmark management (true/false)"),
        ],
    },
    FileDoc {
        name: LANDMARKS,
        what: "every landmark the run created, removed ones included, in the map frame",
        columns: &[
            ("id", "landmark id, as in map.csv and decisions.csv"),
            ("created_frame", "laser frame of the measurement that created it (0-based)"),
            ("created_time", "its log time (s)"),
            ("removed_frame", "laser frame after which it was removed (empty: in the final map)"),
            ("removed_time", "its log time (s)"),
            ("x", "position when removed, or at the end (m)"),
            ("y", "position when removed, or at the end (m)"),
            ("sxx", "covariance of x (m²)"),
            ("sxy", "covariance of x and y (m²)"),
            ("syy", "covariance of y (m²)"),
        ],
    },
    FileDoc {
        name: DECISIONS,
        what: "one row per measurement of every laser frame: what became of it",
        columns: &[
            ("frame", "laser frame (0-based; the row of steps.csv)"),
            ("time", "its log time (s)"),
            ("measurement", "index among the frame's measurements inside the range limits"),
            ("range", "range (m)"),
            ("bearing", "bearing in the laser frame (rad; 0 right, π/2 ahead, π left)"),
            ("decision", "matched, new, rejected, or candidate (policy existence)"),
            ("landmark", "the landmark matched or created (empty: rejected)"),
            ("nis", "smallest individual NIS over the landmarks tested (no unit; empty: none)"),
            ("injected", "the measurement was injected by [perturb], not detected (true/false)"),
        ],
    },
    FileDoc {
        name: GPS,
        what: "the GPS evaluation, one row per fix used: the estimate against the fix aligned onto it by the evaluation's fit (so in the map frame; gps.tum has the raw fixes)",
        columns: &[
            ("time", "log time of the fix (s)"),
            ("est_x", "the estimate interpolated at the fix's time (m, map frame)"),
            ("est_y", "the estimate interpolated at the fix's time (m, map frame)"),
            ("gps_x", "the fix aligned onto the estimate (m, map frame)"),
            ("gps_y", "the fix aligned onto the estimate (m, map frame)"),
            ("error", "distance between the two (m)"),
        ],
    },
    FileDoc {
        name: TRAJECTORY_TUM,
        what: "the estimate in the TUM format (`t x y z qx qy qz qw`: s, m, unit quaternion of the heading about z), one line per time of trajectory.csv (the row after the update where two share a time), map frame",
        columns: &[],
    },
    FileDoc {
        name: GPS_TUM,
        what: "the GPS fixes the evaluation used, raw: in the GPS frame as read (m), TUM format, heading 0; one line per row of gps.csv",
        columns: &[],
    },
    FileDoc {
        name: TRAJECTORY_AT_GPS_TUM,
        what: "the estimate at the times of gps.tum (gps.csv's est_x, est_y), TUM format, map frame: `evo_ape tum gps.tum trajectory_at_gps.tum --align` gives summary.json's GPS error",
        columns: &[],
    },
];

/// The run folder's `README.md`, from [`RUN_FILES`].
pub fn readme() -> String {
    let mut o = String::from(
        "# vpslam run folder\n\nWritten by `vpslam replay` (or `vpslam compare`, one folder per method). Positions are in the map frame: the origin and the x axis are the vehicle's start pose. Times are the log's, in seconds.\n\n| file | what it holds |\n|---|---|\n",
    );
    for f in RUN_FILES {
        o.push_str(&format!("| `{}` | {} |\n", f.name, f.what));
    }
    for f in RUN_FILES.iter().filter(|f| !f.columns.is_empty()) {
        o.push_str(&format!(
            "\n## {}\n\n| column | meaning (unit) |\n|---|---|\n",
            f.name
        ));
        for (c, m) in f.columns {
            o.push_str(&format!("| `{c}` | {m} |\n"));
        }
    }
    o
}

/// A replay's run folder: it holds `summary.json` or `steps.csv` (what every replay
/// writes; a folder of vpslam 0.1 has only the latter), and not `runs.csv`, which the
/// simulator's and the Monte Carlo studies' folders (also with a `summary.json`) hold.
pub fn is_run_folder(dir: &Path) -> bool {
    dir.is_dir()
        && (dir.join(SUMMARY).is_file() || dir.join(STEPS).is_file())
        && !dir.join(STUDY_RUNS).exists()
}

/// `runs.csv` of a study folder (`simulate`, `stress`, `compare --runs`).
pub const STUDY_RUNS: &str = "runs.csv";

/// The outputs of a replay, ready to be committed into a run folder.
pub fn outputs(result: &ReplayResult, cfg: &Config) -> Result<Outputs> {
    let mut o = Outputs::new();
    o.add_json(SUMMARY, &result.summary)?;
    o.add_csv(STEPS, &result.steps)?;
    o.add_csv(TRAJECTORY, &result.trajectory)?;
    o.add_csv(MAP, &result.map)?;
    o.add_csv(GPS, &result.gps_residuals)?;
    o.add_csv(DECISIONS, &result.decisions)?;
    o.add_csv(LANDMARKS, &result.landmarks)?;
    o.add(CONFIG, cfg.to_toml().into_bytes());
    o.add(README, readme().into_bytes());
    for (name, poses) in tum_exports(result) {
        let text = tum::format(&poses).map_err(|source| ReplayError::Tum { name, source })?;
        o.add(name, text.into_bytes());
    }
    Ok(o)
}

/// The poses of the three TUM files. `gps.tum` and `trajectory_at_gps.tum` hold the pairs
/// of the GPS evaluation (one line per row of `gps.csv`, the same times), so
/// `evo_ape tum gps.tum trajectory_at_gps.tum --align` fits the same rigid transform and
/// reports summary.json's RMSE and max: the positions of `trajectory_at_gps.tum` are
/// `gps.csv`'s `est_x, est_y` and its heading is interpolated the same way (shorter arc).
/// Both are empty when the GPS evaluation had too few fixes.
fn tum_exports(result: &ReplayResult) -> [(&'static str, Vec<PlanarPose>); 3] {
    let traj: Vec<(f64, f64, f64, f64)> = result
        .trajectory
        .iter()
        .map(|r| (r.time, r.x, r.y, r.phi))
        .collect();
    // One pose per time: where an odometry sample and a laser frame share a time,
    // trajectory.csv has the pose before and after the laser update; the file keeps the
    // latter (evo's checks reject repeated timestamps).
    let trajectory = traj
        .iter()
        .zip(traj.iter().skip(1).map(|p| Some(p.0)).chain([None]))
        .filter(|(p, next)| *next != Some(p.0))
        .map(|(&(time, x, y, yaw), _)| PlanarPose { time, x, y, yaw })
        .collect();
    let fixes = result
        .gps_fixes
        .iter()
        .map(|f| PlanarPose {
            time: f.time,
            x: f.x,
            y: f.y,
            yaw: 0.0,
        })
        .collect();
    let at_fixes = result
        .gps_residuals
        .iter()
        .zip(&result.gps_headings)
        .map(|(r, &yaw)| PlanarPose {
            time: r.time,
            x: r.est_x,
            y: r.est_y,
            yaw,
        })
        .collect();
    [
        (TRAJECTORY_TUM, trajectory),
        (GPS_TUM, fixes),
        (TRAJECTORY_AT_GPS_TUM, at_fixes),
    ]
}

/// A run folder read back.
#[derive(Clone, Debug)]
pub struct SavedRun {
    pub name: String,
    pub summary: Summary,
    pub steps: Vec<StepRow>,
    pub trajectory: Vec<TrajectoryRow>,
    pub map: Vec<MapRow>,
    pub gps: Vec<GpsResidual>,
}

/// Reads a CSV file of records; errors name the file and line.
pub fn read_csv<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let mut r = csv::Reader::from_path(path).map_err(|e| ReplayError::read(path, e))?;
    let mut rows = Vec::new();
    for (k, rec) in r.deserialize().enumerate() {
        let row: T = rec.map_err(|e| {
            let line = e.position().map(|p| p.line()).unwrap_or(k as u64 + 2);
            ReplayError::invalid(path, Some(line), e.to_string())
        })?;
        rows.push(row);
    }
    Ok(rows)
}

/// `steps.csv` of a run folder read back, with what its columns hold.
#[derive(Clone, Debug)]
pub struct StepsFile {
    pub rows: Vec<StepRow>,
    /// The file has the CPU-time columns (written by vpslam 0.2 or later)…
    pub has_cpu_columns: bool,
    /// … and they hold values (empty where the system had no thread CPU clock).
    pub cpu_measured: bool,
    /// The file has the work-counter columns.
    pub has_work_columns: bool,
}

impl StepsFile {
    /// Why CPU times cannot be audited, or `None` when they can.
    pub fn cpu_unavailable(&self, dir: &Path) -> Option<String> {
        if !self.has_cpu_columns {
            Some(format!(
                "{}: has no CPU times (written before vpslam measured them): replay it again with `vpslam replay` to get them, or audit wall time (`--clock wall`)",
                dir.join(STEPS).display()
            ))
        } else if !self.cpu_measured {
            Some(format!(
                "{}: has no CPU times: the system it ran on gives no thread CPU clock; audit wall time (`--clock wall`)",
                dir.join(STEPS).display()
            ))
        } else {
            None
        }
    }
}

/// Reads `steps.csv` of a run folder.
pub fn read_steps(dir: &Path) -> Result<Vec<StepRow>> {
    Ok(read_steps_file(dir)?.rows)
}

/// Reads `steps.csv` of a run folder and which columns it has.
pub fn read_steps_file(dir: &Path) -> Result<StepsFile> {
    let path = dir.join(STEPS);
    if !path.exists() {
        return Err(ReplayError::invalid(
            &path,
            None,
            format!(
                "no such file: is {} a run folder (written by `vpslam replay`)?",
                dir.display()
            ),
        ));
    }
    let header: Vec<String> = csv::Reader::from_path(&path)
        .and_then(|mut r| r.headers().map(|h| h.iter().map(str::to_string).collect()))
        .map_err(|e| ReplayError::read(&path, e))?;
    let has = |c: &str| header.iter().any(|h| h == c);
    let steps: Vec<StepRow> = read_csv(&path)?;
    for (k, s) in steps.iter().enumerate() {
        for (field, v) in [("time", s.time), ("assoc_ms", s.assoc_ms), ("step_ms", s.step_ms)] {
            if !v.is_finite() || (field != "time" && v < 0.0) {
                return Err(ReplayError::invalid(
                    &path,
                    Some(k as u64 + 2),
                    format!("{field}: expected a finite non-negative number, found {v}"),
                ));
            }
        }
    }
    for (k, s) in steps.iter().enumerate() {
        for (field, v) in [("assoc_cpu_ms", s.assoc_cpu_ms), ("step_cpu_ms", s.step_cpu_ms)] {
            if v.is_some_and(|v| !v.is_finite() || v < 0.0) {
                return Err(ReplayError::invalid(
                    &path,
                    Some(k as u64 + 2),
                    format!(
                        "{field}: expected a finite non-negative number, found {}",
                        v.unwrap_or_default()
                    ),
                ));
            }
        }
    }
    let has_cpu_columns = has("assoc_cpu_ms") && has("step_cpu_ms");
    let cpu_measured = has_cpu_columns
        && !steps.is_empty()
        && steps
            .iter()
            .all(|s| s.assoc_cpu_ms.is_some() && s.step_cpu_ms.is_some());
    Ok(StepsFile {
        rows: steps,
        has_cpu_columns,
        cpu_measured,
        has_work_columns: has("nodes") && has("gating_tests"),
    })
}

/// Reads `decisions.csv` of a run folder.
pub fn read_decisions(dir: &Path) -> Result<Vec<DecisionRow>> {
    let path = dir.join(DECISIONS);
    if !path.exists() {
        return Err(ReplayError::invalid(
            &path,
            None,
            "no such file: the run folder was written before vpslam kept per-measurement decisions; replay it again",
        ));
    }
    read_csv(&path)
}

/// Reads `landmarks.csv` of a run folder; `None` for a folder written before vpslam kept it.
pub fn read_landmarks(dir: &Path) -> Result<Option<Vec<LandmarkRow>>> {
    let path = dir.join(LANDMARKS);
    if !path.exists() {
        return Ok(None);
    }
    let rows: Vec<LandmarkRow> = read_csv(&path)?;
    for (k, r) in rows.iter().enumerate() {
        if ![r.x, r.y, r.sxx, r.sxy, r.syy, r.created_time]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(ReplayError::invalid(
                &path,
                Some(k as u64 + 2),
                "expected finite numbers",
            ));
        }
    }
    Ok(Some(rows))
}

/// Reads `summary.json` of a run folder.
pub fn read_summary(dir: &Path) -> Result<Summary> {
    let sp = dir.join(SUMMARY);
    let text = std::fs::read_to_string(&sp).map_err(|e| ReplayError::read(&sp, e))?;
    serde_json::from_str(&text).map_err(|e| ReplayError::invalid(&sp, Some(e.line() as u64), e.to_string()))
}

/// Reads a whole run folder.
pub fn read_run(dir: &Path) -> Result<SavedRun> {
    let steps = read_steps(dir)?;
    let summary = read_summary(dir)?;
    Ok(SavedRun {
        name: summary.assoc.clone(),
        summary,
        steps,
        trajectory: read_csv(&dir.join(TRAJECTORY))?,
        map: read_csv(&dir.join(MAP))?,
        gps: read_csv(&dir.join(GPS))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every column of the CSV files is described, in the order written.
    #[test]
    fn readme_describes_every_column() {
        fn csv_of<T: serde::Serialize>(row: &T) -> Vec<String> {
            let mut w = csv::Writer::from_writer(Vec::new());
            w.serialize(row).expect("row");
            let text = String::from_utf8(w.into_inner().expect("csv")).expect("utf-8");
            text.lines()
                .next()
                .unwrap_or_default()
                .split(',')
                .map(str::to_string)
                .collect()
        }
        let gps = GpsResidual {
            time: 0.0,
            est_x: 0.0,
            est_y: 0.0,
            gps_x: 0.0,
            gps_y: 0.0,
            error: 0.0,
        };
        let map = MapRow {
            id: 0,
            x: 0.0,
            y: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            syy: 0.0,
            observed: 1,
            tentative: false,
        };
        let landmark = LandmarkRow {
            id: 0,
            created_frame: 0,
            created_time: 0.0,
            removed_frame: None,
            removed_time: None,
            x: 0.0,
            y: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            syy: 0.0,
        };
        let decision = DecisionRow {
            frame: 0,
            time: 0.0,
            measurement: 0,
            range: 1.0,
            bearing: 0.0,
            decision: super::super::DecisionKind::New,
            landmark: Some(0),
            nis: None,
            injected: false,
        };
        let cases: [(&str, Vec<String>); 6] = [
            (STEPS, csv_of(&StepRow::default())),
            (TRAJECTORY, csv_of(&TrajectoryRow::default())),
            (MAP, csv_of(&map)),
            (GPS, csv_of(&gps)),
            (LANDMARKS, csv_of(&landmark)),
            (DECISIONS, csv_of(&decision)),
        ];
        for (name, columns) in cases {
            let doc = RUN_FILES.iter().find(|f| f.name == name).expect("listed");
            let described: Vec<&str> = doc.columns.iter().map(|c| c.0).collect();
            assert_eq!(described, columns, "{name}");
        }
        let text = readme();
        for f in RUN_FILES {
            assert!(text.contains(&format!("| `{}` |", f.name)), "{}", f.name);
        }
    }
}
