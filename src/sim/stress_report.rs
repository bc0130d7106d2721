//! The outputs of a stress study: `summary.json`, `tables.md`, `points.csv`, `runs.csv`.

use serde::Serialize;

use super::stress::{FrontierRow, PointResult, StressResult};
use super::SimError;
use crate::eval::stats::TimeStats;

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

/// `points.csv`: one row per point and method.
pub fn points_csv(r: &StressResult) -> Result<String, SimError> {
    let cfg = &r.fingerprint.config;
    let err = |e: csv::Error| SimError::Export(e.to_string());
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = cfg.axes.iter().map(|a| a.kind.name().to_string()).collect();
    header.extend(
        [
            "method",
            "runs",
            "capped_runs",
            "abandoned_runs",
            "tp",
            "tn",
            "fp",
            "fn",
            "aa",
            "tpr",
            "fpr",
            "fnr",
            "map_size",
            "landmarks_seen",
            "duplicates",
            "clutter_features",
            "removed",
            "pose_err_x",
            "pose_err_y",
            "pose_err_heading",
            "nees",
            "assoc_ms_mean",
            "assoc_ms_p99",
            "assoc_ms_max",
            "assoc_cpu_ms_p99",
            "assoc_cpu_ms_max",
            "step_ms_mean",
            "step_ms_p99",
            "step_ms_max",
            "step_cpu_ms_p99",
            "step_cpu_ms_max",
            "over_budget_steps",
            "over_budget_assoc_steps",
            "search_stopped_steps",
            "max_nodes",
            "run_wall_s",
        ]
        .map(String::from),
    );
    w.write_record(&header).map_err(err)?;
    let opt =
        |s: Option<&TimeStats>, g: fn(&TimeStats) -> f64| s.map(|s| g(s).to_string()).unwrap_or_default();
    for p in &r.points {
        let mut rec: Vec<String> = cfg
            .axes
            .iter()
            .map(|a| p.axes.get(a.kind.name()).map(f64::to_string).unwrap_or_default())
            .collect();
        rec.extend([
            p.method.clone(),
            p.runs.to_string(),
            p.capped_runs.to_string(),
            p.abandoned_runs.to_string(),
            p.counts.tp.to_string(),
            p.counts.tn.to_string(),
            p.counts.fp.to_string(),
            p.counts.fn_.to_string(),
            p.aa.to_string(),
            p.tpr.to_string(),
            p.fpr.to_string(),
            p.fnr.to_string(),
            p.map_size.to_string(),
            p.landmarks_seen.to_string(),
            p.duplicates.to_string(),
            p.clutter_features.to_string(),
            p.removed.to_string(),
            p.pose_error[0].to_string(),
            p.pose_error[1].to_string(),
            p.pose_error[2].to_string(),
            p.nees.to_string(),
            p.assoc_ms.mean.to_string(),
            p.assoc_ms.p99.to_string(),
            p.assoc_ms.max.to_string(),
            opt(p.assoc_cpu_ms.as_ref(), |s| s.p99),
            opt(p.assoc_cpu_ms.as_ref(), |s| s.max),
            p.step_ms.mean.to_string(),
            p.step_ms.p99.to_string(),
            p.step_ms.max.to_string(),
            opt(p.step_cpu_ms.as_ref(), |s| s.p99),
            opt(p.step_cpu_ms.as_ref(), |s| s.max),
            p.over_budget_steps.to_string(),
            p.over_budget_assoc_steps.to_string(),
            p.search_stopped_steps.to_string(),
            p.max_nodes.to_string(),
            p.run_wall_s.to_string(),
        ]);
        w.write_record(&rec).map_err(err)?;
    }
    let bytes = w.into_inner().map_err(|e| SimError::Export(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
}

/// `runs.csv`: one row per run (point, method, run), without its histograms.
pub fn runs_csv(r: &StressResult) -> Result<String, SimError> {
    let cfg = &r.fingerprint.config;
    let points = cfg.points();
    let err = |e: csv::Error| SimError::Export(e.to_string());
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = cfg.axes.iter().map(|a| a.kind.name().to_string()).collect();
    header.extend(
        [
            "method",
            "run",
            "capped",
            "abandoned_at",
            "tp",
            "tn",
            "fp",
            "fn",
            "map_size",
            "landmarks_seen",
            "duplicates",
            "clutter_features",
            "observation_steps",
            "assoc_ms_max",
            "step_ms_max",
            "over_budget_steps",
            "search_stopped_steps",
            "max_nodes",
            "wall_s",
        ]
        .map(String::from),
    );
    w.write_record(&header).map_err(err)?;
    for s in &r.runs {
        let mut rec: Vec<String> = points[s.point].iter().map(f64::to_string).collect();
        rec.extend([
            cfg.methods[s.method].clone(),
            s.run.to_string(),
            s.capped.to_string(),
            s.abandoned_at.map(|v| v.to_string()).unwrap_or_default(),
            s.counts.tp.to_string(),
            s.counts.tn.to_string(),
            s.counts.fp.to_string(),
            s.counts.fn_.to_string(),
            s.map_size.to_string(),
            s.landmarks_seen.to_string(),
            s.duplicates.to_string(),
            s.clutter_features.to_string(),
            s.observation_steps.to_string(),
            s.assoc_ms.max_ms.to_string(),
            s.step_ms.max_ms.to_string(),
            s.over_budget_steps.to_string(),
            s.search_stopped_steps.to_string(),
            s.max_nodes.to_string(),
            s.wall_s.to_string(),
        ]);
        w.write_record(&rec).map_err(err)?;
    }
    let bytes = w.into_inner().map_err(|e| SimError::Export(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
}
