//! Plots of runs (plotters, PNG and SVG, with an embedded font). TODO(helper-plot)

use anyhow::Result;

use crate::replay::io::SavedRun;

/// Every plot of the runs given, as (file name, bytes) pairs (PNG and SVG of each).
pub fn all(runs: &[SavedRun], budget_ms: f64) -> Result<Vec<(String, Vec<u8>)>> {
    let _ = (runs, budget_ms);
    todo!()
}
