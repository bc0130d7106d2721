//! The study's report: `summary.json` (per method, the paper's metrics and ours) and
//! `tables.md` (Tables III–VI laid out like the paper's, our measurement beside the
//! paper's numbers, and which of its claims hold here).

use serde::Serialize;

use super::montecarlo::{DetectorStats, MethodSummary, PoseError, RemovedMeans, StepTimes, StudyResult};
use crate::eval::metrics::{Counts, FnCauses, FpCauses, JcModel, NeesSummary};
use crate::eval::stats::TimeStats;

/// The paper's reported results (its Matlab implementation on an Intel i5-3470), for the
/// three methods it compares: Tables III–VI.
#[derive(Clone, Copy, Debug)]
pub struct PaperRow {
    pub method: &'static str,
    /// Table III: CPU time of the whole SLAM and of the association (s, mean of 50 runs).
    pub cpu_slam_s: f64,
    pub cpu_assoc_s: f64,
    /// Table IV.
    pub tpr: f64,
    pub tnr: f64,
    pub fpr: f64,
    pub fnr: f64,
    /// Table V.
    pub aa: f64,
    /// Table VI: mean absolute pose error X (m), Y (m), heading (rad).
    pub pose: [f64; 3],
}

pub const PAPER: [PaperRow; 3] = [
    PaperRow {
        method: "ocdjcbb",
        cpu_slam_s: 62.661,
        cpu_assoc_s: 32.016,
        tpr: 0.9678,
        tnr: 0.0233,
        fpr: 0.0052,
        fnr: 0.0037,
        aa: 0.9911,
        pose: [0.2297, 0.5321, 0.0137],
    },
    PaperRow {
        method: "jcbb",
        cpu_slam_s: 286.626,
        cpu_assoc_s: 259.289,
        tpr: 0.9653,
        tnr: 0.0213,
        fpr: 0.0024,
        fnr: 0.0113,
        aa: 0.9866,
        pose: [0.4632, 0.6391, 0.0141],
    },
    PaperRow {
        method: "scnn",
        cpu_slam_s: 262.322,
        cpu_assoc_s: 234.256,
        tpr: 0.9613,
        tnr: 0.0212,
        fpr: 0.0013,
        fnr: 0.0162,
        aa: 0.9825,
        pose: [0.6212, 0.7285, 0.0147],
    },
];

/// JC calibration of one model, as `summary.json` reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct JcShare {
    pub model: JcModel,
    pub tested: u64,
    pub accepted: u64,
    pub share: f64,
}

/// Time per run (s): all filter work, and the association alone.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Seconds {
    pub slam: f64,
    pub assoc: f64,
}

/// One method of `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodReport {
    pub method: String,
    pub runs: usize,
    pub tpr: f64,
    pub tnr: f64,
    pub fpr: f64,
    pub fnr: f64,
    pub aa: f64,
    pub counts: Counts,
    /// Mean duplicate features per run.
    pub duplicates: f64,
    /// Mean final map size per run.
    pub map_size: f64,
    /// Mean distinct landmarks measured per run.
    pub landmarks_seen: f64,
    /// Mean features from clutter in the final map per run.
    pub clutter_features: f64,
    /// Mean features created per run, and of those from clutter.
    pub features_created: f64,
    pub clutter_created: f64,
    /// Mean features removed by landmark management per run, by origin.
    pub removed: RemovedMeans,
    /// Why measurements were lost: counts over all runs, adding up to `counts.fn`.
    pub fn_causes: FnCauses,
    /// What the wrong pairings were: counts over all runs, adding up to `counts.fp`.
    pub fp_causes: FpCauses,
    /// True positives paired with a duplicate feature of the right landmark.
    pub tp_duplicate: u64,
    pub pose_error: PoseError,
    /// Mean wall time of the filter's work per run (s).
    pub wall_s: Seconds,
    /// Mean CPU time of the filter's work per run (s): the paper's Table III (theirs is
    /// Matlab CPU time). `null` where the system gives no thread CPU clock.
    pub cpu_s: Option<Seconds>,
    /// Per observation step: association and step times (wall; CPU where measured),
    /// steps switched out or waited, steps whose search a time limit or node cap stopped,
    /// the most interpretation-tree nodes tested in one step.
    #[serde(flatten)]
    pub steps: StepTimes,
    pub nees: NeesSummary,
    pub jc_calibration: Vec<JcShare>,
    /// The divergence detector against ground truth.
    pub detector: DetectorStats,
    /// The same against a failure: diverged or inconsistent by ground truth.
    pub detector_failed: DetectorStats,
}

/// `summary.json` of a study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StudyReport {
    pub map: String,
    pub landmarks: usize,
    pub runs: usize,
    pub seed: u64,
    pub methods: Vec<MethodReport>,
    /// The paper's claims judged for each reading of its method in the study.
    pub claims: Vec<Claim>,
    pub version: String,
}

impl MethodReport {
    pub fn of(m: &MethodSummary) -> MethodReport {
        MethodReport {
            method: m.method.clone(),
            runs: m.runs,
            tpr: m.rates.tpr,
            tnr: m.rates.tnr,
            fpr: m.rates.fpr,
            fnr: m.rates.fnr,
            aa: m.rates.aa,
            counts: m.counts,
            duplicates: m.duplicates,
            map_size: m.map_size,
            landmarks_seen: m.landmarks_seen,
            clutter_features: m.clutter_features,
            features_created: m.features_created,
            clutter_created: m.clutter_created,
            removed: m.removed,
            fn_causes: m.explained.fn_causes,
            fp_causes: m.explained.fp_causes,
            tp_duplicate: m.explained.tp_duplicate,
            pose_error: m.pose_error,
            wall_s: Seconds {
                slam: m.timing.slam_wall_s,
                assoc: m.timing.assoc_wall_s,
            },
            cpu_s: m
                .timing
                .slam_cpu_s
                .zip(m.timing.assoc_cpu_s)
                .map(|(slam, assoc)| Seconds { slam, assoc }),
            steps: m.timing.steps,
            nees: m.nees,
            jc_calibration: m
                .jc
                .iter()
                .map(|j| JcShare {
                    model: j.model,
                    tested: j.summary.tested,
                    accepted: j.summary.accepted,
                    share: j.summary.share,
                })
                .collect(),
            detector: m.detector,
            detector_failed: m.detector_failed,
        }
    }
}

impl MethodReport {
    /// Time per run as Table III reports it: CPU time where measured, else wall time.
    pub fn table_iii(&self) -> &Seconds {
        self.cpu_s.as_ref().unwrap_or(&self.wall_s)
    }

    /// Per-step association time for Fig. 5: CPU time where measured, else wall time.
    pub fn assoc_step_ms(&self) -> &TimeStats {
        self.steps.assoc_cpu_ms.as_ref().unwrap_or(&self.steps.assoc_ms)
    }
}

impl StudyReport {
    pub fn of(s: &StudyResult) -> StudyReport {
        let mut r = StudyReport {
            map: s.map.clone(),
            landmarks: s.landmarks,
            runs: s.config.runs,
            seed: s.config.seed,
            methods: s.methods.iter().map(MethodReport::of).collect(),
            claims: Vec::new(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        r.claims = claims(&r);
        r
    }
}

fn paper(method: &str) -> Option<&'static PaperRow> {
    PAPER.iter().find(|p| p.method == method)
}

fn f(v: f64, d: usize) -> String {
    format!("{v:.d$}")
}

/// `tables.md`: Tables III–VI with the paper's numbers beside ours, and the claims.
pub fn tables_markdown(s: &StudyResult, command: &str) -> String {
    let r = StudyReport::of(s);
    let mut o = String::new();
    header(&mut o, &r, command);
    table_iii(&mut o, &r);
    step_times(&mut o, &r);
    table_iv(&mut o, &r);
    table_v(&mut o, &r);
    map_table(&mut o, &r, s.config.landmarks.effective().name());
    loss_causes(&mut o, &r);
    table_vi(&mut o, &r);
    consistency(&mut o, &r);
    detector(&mut o, &r);
    o.push_str("\n## The paper's claims, checked on this measurement\n\nFor each reading of the paper's method in the study (the joint covariance, Eq. 9's block-diagonal covariance, the local region widened behind the sensor), against JCBB and SCNN.\n\n");
    o.push_str(&claims_markdown(&r.claims));
    o.push_str(&small_sample_caveat(&r));
    o
}

/// Whether every method's times were measured on a CPU clock.
fn measures_cpu(r: &StudyReport) -> bool {
    r.methods.iter().all(|m| m.cpu_s.is_some())
}

/// The title, the command that made the study, and which clock the times are read on.
fn header(o: &mut String, r: &StudyReport, command: &str) {
    let cpu = measures_cpu(r);
    o.push_str(&format!(
        "# Simulation study: map `{}` ({} landmarks), {} runs per method, seed {}\n\n",
        r.map, r.landmarks, r.runs, r.seed
    ));
    o.push_str(&format!("Produced by `{command}` (vpslam {}).\n", r.version));
    o.push_str(if cpu {
        "Ours: Rust on this machine, CPU time of the filter's own calls (the thread's CPU clock; wall time beside it). Paper: Matlab CPU time on an Intel i5-3470.\n\n"
    } else {
        "Ours: Rust on this machine, wall time of the filter's own calls (this system gives no thread CPU clock). Paper: Matlab CPU time on an Intel i5-3470.\n\n"
    });
}

/// Table III: time per run, ours (CPU time where measured, else wall time) beside the paper's.
fn table_iii(o: &mut String, r: &StudyReport) {
    let cpu = measures_cpu(r);
    let kind = if cpu { "CPU" } else { "wall" };
    o.push_str(&format!("## Table III — running time per run (s)\n\n| algorithm | SLAM (ours, {kind}) | association (ours, {kind}) | SLAM (ours, wall) | association (ours, wall) | SLAM (paper) | association (paper) |\n|---|---:|---:|---:|---:|---:|---:|\n"));
    for m in &r.methods {
        let p = paper(&m.method);
        let t = m.table_iii();
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            f(t.slam, 3),
            f(t.assoc, 3),
            f(m.wall_s.slam, 3),
            f(m.wall_s.assoc, 3),
            p.map_or("–".into(), |p| f(p.cpu_slam_s, 3)),
            p.map_or("–".into(), |p| f(p.cpu_assoc_s, 3))
        ));
    }
}

/// The per-step association times, ours.
fn step_times(o: &mut String, r: &StudyReport) {
    o.push_str("\nPer-step association time (ms, ours): wall time, and CPU time where measured; steps switched out (preempted), steps whose search a time limit stopped, and the most interpretation-tree nodes tested in one step.\n\n| algorithm | wall mean | wall p50 | wall p99 | wall max | CPU mean | CPU p99 | CPU max | preempted steps | search stopped | max nodes |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        let t = &m.steps.assoc_ms;
        let c = m.steps.assoc_cpu_ms.as_ref();
        let cf = |g: fn(&TimeStats) -> f64, d: usize| c.map_or("–".into(), |c| f(g(c), d));
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            f(t.mean, 4),
            f(t.p50, 4),
            f(t.p99, 4),
            f(t.max, 3),
            cf(|c| c.mean, 4),
            cf(|c| c.p99, 4),
            cf(|c| c.max, 3),
            m.steps.preempted_steps.map_or("–".into(), |p| p.to_string()),
            m.steps.search_stopped_steps,
            m.steps.max_nodes
        ));
    }
}

/// Table IV: the association's rates, ours beside the paper's.
fn table_iv(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Table IV — association performance (fractions of all decisions)\n\n| algorithm | TPR | TNR | FPR | FNR | TPR (paper) | TNR (paper) | FPR (paper) | FNR (paper) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        let p = paper(&m.method);
        let pp = |g: fn(&PaperRow) -> f64| p.map_or("–".into(), |p| f(g(p), 4));
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            f(m.tpr, 4),
            f(m.tnr, 4),
            f(m.fpr, 4),
            f(m.fnr, 4),
            pp(|p| p.tpr),
            pp(|p| p.tnr),
            pp(|p| p.fpr),
            pp(|p| p.fnr)
        ));
    }
}

/// Table V: association accuracy, ours beside the paper's.
fn table_v(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Table V — association accuracy AA = (TP + TN) / all\n\n| algorithm | AA | AA (paper) | duplicate features per run | decisions |\n|---|---:|---:|---:|---:|\n");
    for m in &r.methods {
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            m.method,
            f(m.aa, 4),
            paper(&m.method).map_or("–".into(), |p| f(p.aa, 4)),
            f(m.duplicates, 1),
            m.counts.total()
        ));
    }
}

/// The map each method builds under landmark management `policy`.
fn map_table(o: &mut String, r: &StudyReport, policy: &str) {
    o.push_str(&format!(
        "\n## The map (beyond the paper), landmark management: {}\n\nMeans per run. A feature created from clutter, or a second feature of a landmark (a duplicate), is a mapping error; management removes features it gives up.\n\n| algorithm | final map | landmarks seen | map / seen | duplicates | clutter features | created | created from clutter | removed: clutter | removed: duplicates | removed: a landmark's only feature |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        policy
    ));
    for m in &r.methods {
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            f(m.map_size, 1),
            f(m.landmarks_seen, 1),
            f(m.map_size / m.landmarks_seen.max(1.0), 3),
            f(m.duplicates, 1),
            f(m.clutter_features, 1),
            f(m.features_created, 1),
            f(m.clutter_created, 1),
            f(m.removed.clutter, 1),
            f(m.removed.duplicate, 1),
            f(m.removed.landmark, 1)
        ));
    }
}

/// Why measurements are lost and wrongly paired.
fn loss_causes(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Why measurements are lost (FN) and wrongly paired (FP)\n\nCounts over all runs. A false negative is counted under the first cause that applies: no feature of its landmark in the method's local region; every such feature individually incompatible (then made a new feature, i.e. a duplicate, or rejected as noise by the augmented threshold); every compatible feature paired with another measurement; or compatible with a free feature yet left out by the joint test.\n\n| algorithm | FN | outside region | incompatible → new | incompatible → rejected as noise | feature taken | lost in the joint test | FP | wrong landmark | clutter matched | clutter feature | TP to a duplicate |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        let (c, p) = (&m.fn_causes, &m.fp_causes);
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            m.counts.fn_,
            c.outside_region,
            c.individually_incompatible,
            c.rejected_as_noise,
            c.feature_taken,
            c.lost_joint_test,
            m.counts.fp,
            p.wrong_landmark,
            p.clutter_matched,
            p.clutter_feature,
            m.tp_duplicate
        ));
    }
}

/// Table VI: mean absolute pose error, ours beside the paper's.
fn table_vi(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Table VI — mean absolute vehicle pose error\n\n| algorithm | X (m) | Y (m) | heading (rad) | X (paper) | Y (paper) | heading (paper) |\n|---|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        let p = paper(&m.method);
        let pp = |k: usize| p.map_or("–".into(), |p| f(p.pose[k], 4));
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            m.method,
            f(m.pose_error.x, 4),
            f(m.pose_error.y, 4),
            f(m.pose_error.heading, 4),
            pp(0),
            pp(1),
            pp(2)
        ));
    }
}

/// Filter consistency (NEES) and the joint models' calibration.
fn consistency(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Beyond the paper: filter consistency and joint-compatibility calibration\n\n| algorithm | mean NEES (3 if consistent) | NEES inside 95% band | ");
    let models: Vec<JcModel> = r
        .methods
        .first()
        .map(|m| m.jc_calibration.iter().map(|j| j.model).collect())
        .unwrap_or_default();
    for j in &models {
        o.push_str(&format!("true hypothesis accepted, {} | ", j.name()));
    }
    o.push_str("\n|---|---:|---:|");
    for _ in &models {
        o.push_str("---:|");
    }
    o.push('\n');
    for m in &r.methods {
        o.push_str(&format!(
            "| {} | {} | {} | ",
            m.method,
            f(m.nees.mean, 2),
            f(m.nees.share_two_sided_95, 3)
        ));
        for j in &m.jc_calibration {
            o.push_str(&format!("{} | ", f(j.share, 4)));
        }
        o.push('\n');
    }
    o.push_str(
        "\nA calibrated joint test at confidence 0.99 accepts the true hypothesis in about 99% of frames.\n",
    );
}

/// The divergence detector against ground truth.
fn detector(o: &mut String, r: &StudyReport) {
    o.push_str("\n## Beyond the paper: the divergence detector against ground truth\n\nA run diverged when its position error stayed above 5 m for 10 s (ground truth); the detector sees only the filter's own evidence (`[divergence]`: over a window, the share of established, predicted-visible landmarks missed, and the share of revisits — landmarks back in view after an absence — not matched within their first scans in view; the NIS and pose-correction tests when turned on).\n\n| algorithm | runs | diverged | alarms | hits | false alarms | missed | onset lag (steps, mean over hits) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        o.push_str(&detector_row(m, &m.detector, None));
    }
    o.push_str("\nAgainst a failure — diverged, or inconsistent: the vehicle NEES above χ²(3, `eval.inconsistent_confidence`) for `eval.diverged_s` (0.999 and 10 s by default), an error beyond what the covariance allows whatever its size — whichever came first:\n\n| algorithm | runs | failed | of them inconsistent only | alarms | hits | false alarms | missed | onset lag (steps, mean over hits) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for m in &r.methods {
        let only = m.detector_failed.diverged - m.detector.diverged;
        o.push_str(&detector_row(m, &m.detector_failed, Some(only)));
    }
}

/// One method's row of a detector table (`extra`: a column after the ground truth's count).
fn detector_row(m: &MethodReport, d: &DetectorStats, extra: Option<usize>) -> String {
    format!(
        "| {} | {} | {}{} | {} | {} | {} | {} | {} |\n",
        m.method,
        m.runs,
        d.diverged,
        extra.map_or(String::new(), |v| format!(" | {v}")),
        d.alarms,
        d.hits,
        d.false_alarms,
        d.missed,
        d.lag_steps_mean.map_or("–".into(), |v| format!("{v:.0}"))
    )
}

/// Fewer runs per method than this and the claims table says how little they show.
pub const FEW_RUNS: usize = 20;

/// A line under the claims when the study is small: the orderings are this measurement's,
/// not tested differences.
fn small_sample_caveat(r: &StudyReport) -> String {
    let runs = r.methods.iter().map(|m| m.runs).min().unwrap_or(0);
    if r.claims.is_empty() || runs >= FEW_RUNS {
        return String::new();
    }
    format!(
        "\n*A small sample:* {runs} run{} per method. \"Holds\" and \"does not hold\" are this measurement's orderings, not tested differences: with so few runs the rates' run-to-run spread can exceed the gaps between methods. Read them after {FEW_RUNS} runs or more (the documented study has 50).\n",
        if runs == 1 { "" } else { "s" }
    )
}

/// The readings of the paper's method a study can judge: the joint covariance (our
/// default), Eq. 9 as written (block-diagonal), and the region widened behind the sensor.
pub const READINGS: [(&str, &str); 3] = [
    ("ocdjcbb", "joint covariance"),
    ("ocdjcbb-blockdiag", "Eq. 9, block-diagonal"),
    ("ocdjcbb-wide", "rear margin d"),
];

/// One claim of the paper's Section 4 judged for each reading of its method present in
/// the study: per reading, whether it holds and the numbers.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Claim {
    pub claim: String,
    /// `(reading's method name, holds, the numbers)`.
    pub readings: Vec<(String, bool, String)>,
}

/// The paper's claims for every reading of OCDJCBB in `r` (see [`READINGS`]), against
/// JCBB and SCNN; empty when JCBB, SCNN or every reading is missing.
pub fn claims(r: &StudyReport) -> Vec<Claim> {
    let get = |name: &str| r.methods.iter().find(|m| m.method == name);
    let (Some(j), Some(s)) = (get("jcbb"), get("scnn")) else {
        return Vec::new();
    };
    let readings: Vec<&MethodReport> = READINGS.iter().filter_map(|(n, _)| get(n)).collect();
    if readings.is_empty() {
        return Vec::new();
    }
    let kind = if j.cpu_s.is_some() { "CPU" } else { "wall" };
    type Judge<'a> = Box<dyn Fn(&MethodReport) -> (bool, String) + 'a>;
    let list: Vec<(String, Judge)> = vec![
        (
            format!("Table III: it spends the least time in association ({kind} time per run; paper 8.1× less than JCBB)"),
            Box::new(|o: &MethodReport| {
                let (ta, tj, ts) = (o.table_iii().assoc, j.table_iii().assoc, s.table_iii().assoc);
                (
                    ta < tj && ta < ts,
                    format!("{ta:.3} s vs jcbb {tj:.3}, scnn {ts:.3}; jcbb/it {:.1}", tj / ta.max(1e-12)),
                )
            }),
        ),
        (
            format!("Fig. 5: JCBB and SCNN exceed the 0.2 s observation period ({kind} time), it does not"),
            Box::new(|o: &MethodReport| {
                let over = |m: &MethodReport| m.assoc_step_ms().max > 200.0;
                (
                    over(j) && over(s) && !over(o),
                    format!(
                        "worst step {:.3} ms vs jcbb {:.3}, scnn {:.3}",
                        o.assoc_step_ms().max,
                        j.assoc_step_ms().max,
                        s.assoc_step_ms().max
                    ),
                )
            }),
        ),
        (
            "Table IV: it has the highest TPR".into(),
            Box::new(|o: &MethodReport| {
                (o.tpr > j.tpr && o.tpr > s.tpr, format!("{:.4} vs {:.4}, {:.4}", o.tpr, j.tpr, s.tpr))
            }),
        ),
        (
            "Table IV: it has the lowest FNR".into(),
            Box::new(|o: &MethodReport| {
                (o.fnr < j.fnr && o.fnr < s.fnr, format!("{:.4} vs {:.4}, {:.4}", o.fnr, j.fnr, s.fnr))
            }),
        ),
        (
            "Table IV: it has the highest FPR (the paper's admitted cost of the local region)".into(),
            Box::new(|o: &MethodReport| {
                (o.fpr > j.fpr && o.fpr > s.fpr, format!("{:.4} vs {:.4}, {:.4}", o.fpr, j.fpr, s.fpr))
            }),
        ),
        (
            "Table V: AA ranks it > JCBB > SCNN".into(),
            Box::new(|o: &MethodReport| {
                (o.aa > j.aa && j.aa > s.aa, format!("{:.4}, {:.4}, {:.4}", o.aa, j.aa, s.aa))
            }),
        ),
        (
            "Table V: every method's AA is above 0.98".into(),
            Box::new(|o: &MethodReport| {
                (o.aa > 0.98 && j.aa > 0.98 && s.aa > 0.98, format!("{:.4}, {:.4}, {:.4}", o.aa, j.aa, s.aa))
            }),
        ),
        (
            "Table VI: it has the smallest pose error in X and Y".into(),
            Box::new(|o: &MethodReport| {
                let (p, q, t) = (&o.pose_error, &j.pose_error, &s.pose_error);
                (
                    p.x < q.x && p.x < t.x && p.y < q.y && p.y < t.y,
                    format!("X {:.3}/{:.3}/{:.3}, Y {:.3}/{:.3}/{:.3} m", p.x, q.x, t.x, p.y, q.y, t.y),
                )
            }),
        ),
    ];
    list.into_iter()
        .map(|(claim, judge)| Claim {
            claim,
            readings: readings
                .iter()
                .map(|o| {
                    let (ok, numbers) = judge(o);
                    (o.method.clone(), ok, numbers)
                })
                .collect(),
        })
        .collect()
}

/// The claims as a Markdown table: a row per claim, a column per reading.
pub fn claims_markdown(claims: &[Claim]) -> String {
    let Some(first) = claims.first() else {
        return "The claims compare the paper's method (ocdjcbb, ocdjcbb-blockdiag or ocdjcbb-wide) with jcbb and scnn: run them together to check them.\n".to_string();
    };
    let label = |m: &str| {
        READINGS
            .iter()
            .find(|(n, _)| *n == m)
            .map_or(m.to_string(), |(n, r)| format!("{n} ({r})"))
    };
    let mut o = String::from("| claim |");
    for (m, _, _) in &first.readings {
        o.push_str(&format!(" {} |", label(m)));
    }
    o.push_str("\n|---|");
    for _ in &first.readings {
        o.push_str("---|");
    }
    o.push('\n');
    for c in claims {
        o.push_str(&format!("| {} |", c.claim));
        for (_, ok, numbers) in &c.readings {
            o.push_str(&format!(
                " **{}** ({numbers}) |",
                if *ok { "holds" } else { "does not hold" }
            ));
        }
        o.push('\n');
    }
    o
}
