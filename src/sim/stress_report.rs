//! The outputs of a stress study: `summary.json`, `tables.md`, `points.csv`, `runs.csv`.

use serde::Serialize;

use super::stress::{FrontierRow, PointResult, StressResult};
use super::SimError;
use crate::eval::stats::TimeStats;
use crate::output::csv_with_columns;

/// One axis as `summary.json` lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AxisReport {
    pub name: String,
    pub values: Vec<f64>,
}

/// `summary.json` of a stress study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StressReport {
    pub map: String,
    /// Landmarks of the map before the density axis.
    pub landmarks: usize,
    pub runs: usize,
    pub seed: u64,
    pub budget_ms: f64,
    pub point_timeout_s: f64,
    pub cap_ms: f64,
    pub landmark_policy: String,
    pub axes: Vec<AxisReport>,
    pub methods: Vec<String>,
    /// One object per point and method.
    pub points: Vec<PointResult>,
    /// Per axis and method: where the worst step first exceeds the budget.
    pub frontier: Vec<FrontierRow>,
    pub version: String,
}

impl StressReport {
    pub fn of(r: &StressResult) -> StressReport {
        let cfg = &r.fingerprint.config;
        StressReport {
            map: r.fingerprint.map.clone(),
            landmarks: r.fingerprint.landmarks,
            runs: cfg.runs,
            seed: cfg.seed,
            budget_ms: cfg.budget_ms,
            point_timeout_s: cfg.point_timeout_s,
            cap_ms: cfg.cap_ms,
            landmark_policy: cfg.landmarks.effective().name().to_string(),
            axes: cfg
                .axes
                .iter()
                .map(|a| AxisReport {
                    name: a.kind.name().to_string(),
                    values: a.values.clone(),
                })
                .collect(),
            methods: cfg.methods.clone(),
            points: r.points.clone(),
            frontier: r.frontier.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }
}

fn f(v: f64, d: usize) -> String {
    format!("{v:.d$}")
}

fn ms(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

fn opt_ms(s: Option<&TimeStats>, g: fn(&TimeStats) -> f64) -> String {
    s.map_or("–".into(), |s| ms(g(s)))
}

/// `tables.md` of a study.
pub fn tables_markdown(r: &StressResult, command: &str) -> String {
    let cfg = &r.fingerprint.config;
    let mut o = format!(
        "# Stress study: map `{}`, {} runs per point and method, seed {}, landmark management `{}`\n\nProduced by `{command}` (vpslam {}). Times per observation step: wall time (what a real-time system sees) and the thread's CPU time; p99 from per-run histograms (3 significant digits), mean and max exact. Budget {} ms; a run still going after {} s is run again with the anytime limit `assoc.time_limit_ms = {}` (capped).\n",
        r.fingerprint.map,
        cfg.runs,
        cfg.seed,
        cfg.landmarks.effective().name(),
        env!("CARGO_PKG_VERSION"),
        cfg.budget_ms,
        cfg.point_timeout_s,
        cfg.cap_ms
    );
    for (i, a) in cfg.axes.iter().enumerate() {
        let others: Vec<String> = cfg
            .axes
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(_, b)| format!("{} = {}", b.kind.name(), b.values[0]))
            .collect();
        o.push_str(&format!(
            "\n## Along {}{}\n\n| {} | method | AA | TPR | FPR | FNR | map | landmarks seen | duplicates | pose error x, y (m) | NEES | assoc mean (ms) | assoc p99 | assoc max | assoc CPU max | step p99 | step max | step CPU max | steps over budget | search stopped | most nodes | capped / abandoned runs |\n|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            a.kind.name(),
            if others.is_empty() { String::new() } else { format!(" ({})", others.join(", ")) },
            a.kind.name()
        ));
        for v in &a.values {
            for m in &cfg.methods {
                let Some((_, p)) = r.along(i, m).into_iter().find(|(x, _)| x == v) else {
                    continue;
                };
                o.push_str(&format!(
                    "| {v} | {m} | {} | {} | {} | {} | {} | {} | {} | {}, {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} of {} |\n",
                    f(p.aa, 4),
                    f(p.tpr, 4),
                    f(p.fpr, 4),
                    f(p.fnr, 4),
                    f(p.map_size, 1),
                    f(p.landmarks_seen, 1),
                    f(p.duplicates, 1),
                    f(p.pose_error[0], 3),
                    f(p.pose_error[1], 3),
                    f(p.nees, 2),
                    ms(p.assoc_ms.mean),
                    ms(p.assoc_ms.p99),
                    ms(p.assoc_ms.max),
                    opt_ms(p.assoc_cpu_ms.as_ref(), |s| s.max),
                    ms(p.step_ms.p99),
                    ms(p.step_ms.max),
                    opt_ms(p.step_cpu_ms.as_ref(), |s| s.max),
                    p.over_budget_steps,
                    p.search_stopped_steps,
                    p.max_nodes,
                    p.capped_runs,
                    p.abandoned_runs,
                    p.runs
                ));
            }
        }
    }
    o.push_str(&format!(
        "\n## The budget frontier: where each method's worst step first exceeds {} ms\n\n| axis | method | first value over the budget | capped at |\n|---|---|---|---|\n",
        cfg.budget_ms
    ));
    for row in &r.frontier {
        o.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            row.axis,
            row.method,
            row.first_over.map_or(
                format!("not up to the hardest value tried ({})", row.hardest_tried),
                |v| v.to_string()
            ),
            if row.capped_at.is_empty() {
                "–".to_string()
            } else {
                row.capped_at
                    .iter()
                    .map(f64::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        ));
    }
    o
}

/// A row of `points.csv` after its axis columns.
#[derive(Serialize, Default)]
struct PointRow<'a> {
    method: &'a str,
    runs: usize,
    capped_runs: usize,
    abandoned_runs: usize,
    tp: u64,
    tn: u64,
    fp: u64,
    #[serde(rename = "fn")]
    fn_: u64,
    aa: f64,
    tpr: f64,
    fpr: f64,
    fnr: f64,
    map_size: f64,
    landmarks_seen: f64,
    duplicates: f64,
    clutter_features: f64,
    removed: f64,
    pose_err_x: f64,
    pose_err_y: f64,
    pose_err_heading: f64,
    nees: f64,
    assoc_ms_mean: f64,
    assoc_ms_p99: f64,
    assoc_ms_max: f64,
    assoc_cpu_ms_p99: Option<f64>,
    assoc_cpu_ms_max: Option<f64>,
    step_ms_mean: f64,
    step_ms_p99: f64,
    step_ms_max: f64,
    step_cpu_ms_p99: Option<f64>,
    step_cpu_ms_max: Option<f64>,
    over_budget_steps: u64,
    over_budget_assoc_steps: u64,
    search_stopped_steps: u64,
    max_nodes: u64,
    run_wall_s: f64,
}

impl<'a> PointRow<'a> {
    fn of(p: &'a PointResult) -> Self {
        PointRow {
            method: &p.method,
            runs: p.runs,
            capped_runs: p.capped_runs,
            abandoned_runs: p.abandoned_runs,
            tp: p.counts.tp,
            tn: p.counts.tn,
            fp: p.counts.fp,
            fn_: p.counts.fn_,
            aa: p.aa,
            tpr: p.tpr,
            fpr: p.fpr,
            fnr: p.fnr,
            map_size: p.map_size,
            landmarks_seen: p.landmarks_seen,
            duplicates: p.duplicates,
            clutter_features: p.clutter_features,
            removed: p.removed,
            pose_err_x: p.pose_error[0],
            pose_err_y: p.pose_error[1],
            pose_err_heading: p.pose_error[2],
            nees: p.nees,
            assoc_ms_mean: p.assoc_ms.mean,
            assoc_ms_p99: p.assoc_ms.p99,
            assoc_ms_max: p.assoc_ms.max,
            assoc_cpu_ms_p99: p.assoc_cpu_ms.as_ref().map(|s| s.p99),
            assoc_cpu_ms_max: p.assoc_cpu_ms.as_ref().map(|s| s.max),
            step_ms_mean: p.step_ms.mean,
            step_ms_p99: p.step_ms.p99,
            step_ms_max: p.step_ms.max,
            step_cpu_ms_p99: p.step_cpu_ms.as_ref().map(|s| s.p99),
            step_cpu_ms_max: p.step_cpu_ms.as_ref().map(|s| s.max),
            over_budget_steps: p.over_budget_steps,
            over_budget_assoc_steps: p.over_budget_assoc_steps,
            search_stopped_steps: p.search_stopped_steps,
            max_nodes: p.max_nodes,
            run_wall_s: p.run_wall_s,
        }
    }
}

/// A row of `runs.csv` after its axis columns.
#[derive(Serialize, Default)]
struct RunCsvRow<'a> {
    method: &'a str,
    run: usize,
    capped: bool,
    abandoned_at: Option<usize>,
    tp: u64,
    tn: u64,
    fp: u64,
    #[serde(rename = "fn")]
    fn_: u64,
    map_size: usize,
    landmarks_seen: usize,
    duplicates: usize,
    clutter_features: usize,
    observation_steps: u64,
    assoc_ms_max: f64,
    step_ms_max: f64,
    over_budget_steps: u64,
    search_stopped_steps: u64,
    max_nodes: u64,
    wall_s: f64,
}

/// The study's axis names: the leading columns of both CSV files.
fn axis_columns(r: &StressResult) -> Vec<String> {
    r.fingerprint
        .config
        .axes
        .iter()
        .map(|a| a.kind.name().to_string())
        .collect()
}

/// `points.csv`: one row per point and method.
pub fn points_csv(r: &StressResult) -> Result<String, SimError> {
    let cfg = &r.fingerprint.config;
    let rows = r.points.iter().map(|p| {
        let axes = cfg
            .axes
            .iter()
            .map(|a| p.axes.get(a.kind.name()).map(f64::to_string).unwrap_or_default())
            .collect();
        (axes, PointRow::of(p), Vec::new())
    });
    let bytes = csv_with_columns(&axis_columns(r), &[], rows).map_err(|e| SimError::Export(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
}

/// `runs.csv`: one row per run (point, method, run), without its histograms.
pub fn runs_csv(r: &StressResult) -> Result<String, SimError> {
    let cfg = &r.fingerprint.config;
    let points = cfg.points();
    let rows = r.runs.iter().map(|s| {
        let axes = points[s.point].iter().map(f64::to_string).collect();
        let row = RunCsvRow {
            method: &cfg.methods[s.method],
            run: s.run,
            capped: s.capped,
            abandoned_at: s.abandoned_at,
            tp: s.counts.tp,
            tn: s.counts.tn,
            fp: s.counts.fp,
            fn_: s.counts.fn_,
            map_size: s.map_size,
            landmarks_seen: s.landmarks_seen,
            duplicates: s.duplicates,
            clutter_features: s.clutter_features,
            observation_steps: s.observation_steps,
            assoc_ms_max: s.assoc_ms.max_ms,
            step_ms_max: s.step_ms.max_ms,
            over_budget_steps: s.over_budget_steps,
            search_stopped_steps: s.search_stopped_steps,
            max_nodes: s.max_nodes,
            wall_s: s.wall_s,
        };
        (axes, row, Vec::new())
    });
    let bytes = csv_with_columns(&axis_columns(r), &[], rows).map_err(|e| SimError::Export(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
}
