//! Reading and writing run folders.

use std::path::Path;

use anyhow::{Context, Result};
use serde::de::DeserializeOwned;

use super::{MapRow, ReplayResult, StepRow, Summary, TrajectoryRow};
use crate::config::Config;
use crate::eval::gps::GpsResidual;
use crate::output::Outputs;

/// The files of a run folder.
pub const SUMMARY: &str = "summary.json";
pub const STEPS: &str = "steps.csv";
pub const TRAJECTORY: &str = "trajectory.csv";
pub const MAP: &str = "map.csv";
pub const GPS: &str = "gps.csv";
pub const CONFIG: &str = "config.toml";

/// The outputs of a replay, ready to be committed into a run folder.
pub fn outputs(result: &ReplayResult, cfg: &Config) -> Result<Outputs> {
    let mut o = Outputs::new();
    o.add_json(SUMMARY, &result.summary)?;
    o.add_csv(STEPS, &result.steps)?;
    o.add_csv(TRAJECTORY, &result.trajectory)?;
    o.add_csv(MAP, &result.map)?;
    o.add_csv(GPS, &result.gps_residuals)?;
    o.add(CONFIG, cfg.to_toml().into_bytes());
    Ok(o)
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
    let mut r = csv::Reader::from_path(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut rows = Vec::new();
    for (k, rec) in r.deserialize().enumerate() {
        let row: T = rec.map_err(|e| {
            let line = e.position().map(|p| p.line()).unwrap_or(k as u64 + 2);
            anyhow::anyhow!("{}:{line}: {e}", path.display())
        })?;
        rows.push(row);
    }
    Ok(rows)
}

/// Reads `steps.csv` of a run folder.
pub fn read_steps(dir: &Path) -> Result<Vec<StepRow>> {
    let path = dir.join(STEPS);
    if !path.exists() {
        anyhow::bail!(
            "{}: no such file: is {} a run folder (written by `vpslam replay`)?",
            path.display(),
            dir.display()
        );
    }
    let steps: Vec<StepRow> = read_csv(&path)?;
    for (k, s) in steps.iter().enumerate() {
        for (field, v) in [("time", s.time), ("assoc_ms", s.assoc_ms), ("step_ms", s.step_ms)] {
            if !v.is_finite() || (field != "time" && v < 0.0) {
                anyhow::bail!(
                    "{}:{}: {field}: expected a finite non-negative number, found {v}",
                    path.display(),
                    k + 2
                );
            }
        }
    }
    Ok(steps)
}

/// Reads a whole run folder.
pub fn read_run(dir: &Path) -> Result<SavedRun> {
    let steps = read_steps(dir)?;
    let sp = dir.join(SUMMARY);
    let text = std::fs::read_to_string(&sp).with_context(|| format!("{}: cannot read", sp.display()))?;
    let summary: Summary = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", sp.display(), e.line(), e.column()))?;
    Ok(SavedRun {
        name: summary.assoc.clone(),
        summary,
        steps,
        trajectory: read_csv(&dir.join(TRAJECTORY))?,
        map: read_csv(&dir.join(MAP))?,
        gps: read_csv(&dir.join(GPS))?,
    })
}
