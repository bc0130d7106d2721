//! The comparison table of several runs (`comparison.md`, `comparison.json`).

use serde::Serialize;

use crate::eval::stats::{grouped, sig3, TimeStats};
use crate::replay::io::SavedRun;
use crate::replay::CounterStats;

/// One method's row of the comparison.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareRow {
    pub method: String,
    pub scans: usize,
    pub landmarks: usize,
    /// Landmarks the management removed during the run.
    pub landmarks_removed: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    pub gps_rmse_m: Option<f64>,
    pub gps_max_m: Option<f64>,
    pub gps_median_m: Option<f64>,
    pub gps_mean_abs_x_m: Option<f64>,
    pub gps_mean_abs_y_m: Option<f64>,
    pub gps_fixes_used: Option<usize>,
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    /// CPU time of the association calls (where measured).
    pub assoc_cpu_ms: Option<TimeStats>,
    /// Steps switched out or waited (where measured).
    pub preempted_steps: Option<usize>,
    /// Interpretation-tree nodes tested (deterministic): total and most in one step.
    pub nodes: CounterStats,
    pub budget_ms: f64,
    pub over_budget_steps: usize,
    pub wall_s: f64,
    /// Share of landmarks on tree canopy, and of random points (runs made with the
    /// satellite image only).
    pub canopy_share: Option<f64>,
    pub canopy_share_random: Option<f64>,
}

pub fn rows(runs: &[SavedRun]) -> Vec<CompareRow> {
    runs.iter()
        .map(|r| {
            let s = &r.summary;
            let g = s.gps_error_m.as_ref();
            CompareRow {
                method: s.assoc.clone(),
                scans: s.scans,
                landmarks: s.landmarks,
                landmarks_removed: s.landmarks_removed,
                matched: s.matched,
                new: s.new,
                rejected: s.rejected,
                gps_rmse_m: g.map(|g| g.rmse),
                gps_max_m: g.map(|g| g.max),
                gps_median_m: g.map(|g| g.median),
                gps_mean_abs_x_m: g.map(|g| g.mean_abs_x),
                gps_mean_abs_y_m: g.map(|g| g.mean_abs_y),
                gps_fixes_used: g.map(|g| g.fixes_used),
                assoc_ms: s.assoc_ms,
                step_ms: s.step_ms,
                assoc_cpu_ms: s.assoc_cpu_ms,
                preempted_steps: s.preempted_steps,
                nodes: s.work.nodes,
                budget_ms: s.budget_ms,
                over_budget_steps: s.over_budget_steps,
                wall_s: s.wall_s,
                canopy_share: s.canopy_share,
                canopy_share_random: s.canopy_share_random,
            }
        })
        .collect()
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.digits$}"))
}

/// `wall / CPU` with three significant digits each (`–` for a CPU time not measured).
fn wall_cpu(wall: f64, cpu: Option<f64>) -> String {
    format!("{} / {}", sig3(wall), cpu.map_or_else(|| "–".to_string(), sig3))
}

/// The comparison as Markdown, two tables narrow enough for a terminal: the headline (map
/// size, GPS error, association time against the budget, search size) and the details
/// (decisions, median error, canopy, totals). The README quotes the first as `compare`
/// writes it, docs/results.md both.
pub fn markdown(rows: &[CompareRow]) -> String {
    let mut s = String::new();
    let budget = sig3(rows.first().map_or(214.0, |r| r.budget_ms));
    s.push_str(&format!("| method | landmarks (removed) | GPS RMSE (m) | GPS max (m) | assoc p99 wall / CPU (ms) | assoc max wall / CPU (ms) | nodes max | steps over {budget} ms |\n"));
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let cpu = r.assoc_cpu_ms.as_ref();
        s.push_str(&format!(
            "| {} | {} ({}) | {} | {} | {} | {} | {} | {} |\n",
            r.method,
            grouped(r.landmarks),
            grouped(r.landmarks_removed),
            opt(r.gps_rmse_m, 2),
            opt(r.gps_max_m, 2),
            wall_cpu(r.assoc_ms.p99, cpu.map(|c| c.p99)),
            wall_cpu(r.assoc_ms.max, cpu.map(|c| c.max)),
            grouped(r.nodes.max as usize),
            r.over_budget_steps,
        ));
    }
    s.push('\n');
    s.push_str("| method | matched | new | rejected | GPS median (m) | on canopy (random) | assoc total (s) | step max (ms) | preempted steps | wall (s) |\n");
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let canopy = match (r.canopy_share, r.canopy_share_random) {
            (Some(c), Some(rand)) => format!("{c:.3} ({rand:.3})"),
            _ => "–".to_string(),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {:.3} | {} | {} | {:.2} |\n",
            r.method,
            grouped(r.matched),
            grouped(r.new),
            grouped(r.rejected),
            opt(r.gps_median_m, 2),
            canopy,
            r.assoc_ms.total / 1e3,
            sig3(r.step_ms.max),
            r.preempted_steps
                .map_or_else(|| "–".to_string(), |p| p.to_string()),
            r.wall_s,
        ));
    }
    s
}
