//! The records of a run folder (`steps.csv`, `trajectory.csv`, `map.csv`,
//! `summary.json`).

use serde::{Deserialize, Serialize};

use crate::assoc::Decision;
use crate::eval::gps::GpsErrors;
use crate::eval::protocol::ProtocolErrors;
use crate::eval::stats::TimeStats;

/// One laser frame of `steps.csv`.
///
/// Times: wall time (`*_ms`, what a real-time system sees) and the thread's CPU time
/// (`*_cpu_ms`, what the code cost; empty where the system gives no thread CPU clock), for
/// the association call and for the whole step (the predictions since the previous frame,
/// association, update, new landmarks, landmark management). `ctx_switches`: involuntary
/// context switches during the step (`assoc_ctx_switches`: during the association);
/// `preempted`: the step was switched out, or its wall time exceeds its CPU time by more
/// than [`crate::clock::PREEMPTION_MARGIN`]. The work counters (`gating_tests` …
/// `update_n`) are deterministic: the same on any machine.
///
/// Run folders written before a column existed read it as empty or zero (`serde(default)`);
/// [`super::io::read_steps`] reports which columns the file has.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    pub time: f64,
    pub measurements: usize,
    pub map_features: usize,
    pub local_features: usize,
    pub groups: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    pub assoc_ms: f64,
    pub step_ms: f64,
    #[serde(default)]
    pub assoc_cpu_ms: Option<f64>,
    #[serde(default)]
    pub step_cpu_ms: Option<f64>,
    #[serde(default)]
    pub assoc_ctx_switches: Option<u64>,
    #[serde(default)]
    pub ctx_switches: Option<u64>,
    #[serde(default)]
    pub assoc_preempted: Option<bool>,
    #[serde(default)]
    pub preempted: Option<bool>,
    /// The association's anytime limit (`assoc.time_limit_ms`) or node cap stopped the
    /// search: its answer is the best hypothesis found until then.
    #[serde(default)]
    #[serde(alias = "budget_hit")]
    pub search_stopped: bool,
    #[serde(default)]
    pub gating_tests: u64,
    /// Interpretation-tree nodes tested for joint compatibility (joint-NIS extensions).
    #[serde(default)]
    pub nodes: u64,
    /// Interpretation-tree nodes visited, "unpaired" branches included.
    #[serde(default)]
    pub tree_nodes: u64,
    #[serde(default)]
    pub cdt_transforms: u64,
    #[serde(default)]
    pub cdt_dim_sum: u64,
    #[serde(default)]
    pub cdt_dim_max: u64,
    /// Pairings in the EKF update (k).
    #[serde(default)]
    pub update_k: usize,
    /// Map features in the state at the update (n): the update costs O(k·n²).
    #[serde(default)]
    pub update_n: usize,
    /// The divergence detector's alarm is up after this frame ([`crate::slam::divergence`]).
    #[serde(default)]
    pub divergence_alarm: bool,
    /// The compressed EKF (`ekf.mode = "compressed"`) brought the whole map up to date in
    /// this step; its time is part of the step's. Always false for the full EKF.
    #[serde(default)]
    pub global_update: bool,
    /// Pairings the update gate (`[assoc] update_gate`) rejected before the update; 0
    /// without the gate.
    #[serde(default)]
    pub gate_rejected: usize,
}

/// One measurement of `decisions.csv`: what became of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecisionRow {
    /// 0-based laser frame (the row of `steps.csv`).
    pub frame: usize,
    pub time: f64,
    /// Index among the frame's measurements inside the range limits.
    pub measurement: usize,
    pub range: f64,
    /// Bearing as in the data (laser frame: 0 right, π/2 ahead, π left).
    pub bearing: f64,
    /// `matched`, `new`, `rejected`, or `candidate` (policy `existence`: made new by the
    /// association, kept out of the filter as a landmark candidate).
    pub decision: DecisionKind,
    /// The landmark (`id` of `map.csv`, stable through removals): the one matched, or the one
    /// created. Empty for a rejected measurement.
    pub landmark: Option<u64>,
    /// The smallest individual NIS over the features the method tested (empty: none).
    pub nis: Option<f64>,
    /// The measurement was injected into the log (clutter, `[perturb]`), not detected.
    #[serde(default)]
    pub injected: bool,
}

/// What became of a measurement (the `decision` column of `decisions.csv`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecisionKind {
    Matched,
    New,
    Rejected,
    /// Made new by the association and kept out of the filter as a landmark candidate
    /// (policy `existence`).
    Candidate,
}

impl DecisionKind {
    /// The kind of an association decision.
    pub fn of(d: &Decision) -> DecisionKind {
        match d {
            Decision::Matched(_) => DecisionKind::Matched,
            Decision::New => DecisionKind::New,
            Decision::Rejected => DecisionKind::Rejected,
        }
    }

    /// Its name in `decisions.csv`.
    pub fn name(self) -> &'static str {
        match self {
            DecisionKind::Matched => "matched",
            DecisionKind::New => "new",
            DecisionKind::Rejected => "rejected",
            DecisionKind::Candidate => "candidate",
        }
    }
}

impl std::fmt::Display for DecisionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One landmark of `landmarks.csv`: every landmark the run created, when, and — when
/// landmark management removed it — when it left the map. Its estimate is the one it had
/// when it was removed, or at the end of the run (then the same as in `map.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkRow {
    /// As in `map.csv` and `decisions.csv`.
    pub id: u64,
    /// The laser frame (0-based) and log time (s) of the measurement that created it.
    pub created_frame: usize,
    pub created_time: f64,
    /// The laser frame and log time after which it was removed (empty: in the final map).
    pub removed_frame: Option<usize>,
    pub removed_time: Option<f64>,
    pub x: f64,
    pub y: f64,
    pub sxx: f64,
    pub sxy: f64,
    pub syy: f64,
}

/// One pose of `trajectory.csv`: the laser pose and its 3×3 covariance (upper triangle).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub phi: f64,
    pub p_xx: f64,
    pub p_xy: f64,
    pub p_xphi: f64,
    pub p_yy: f64,
    pub p_yphi: f64,
    pub p_phiphi: f64,
}

/// One landmark of `map.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapRow {
    pub id: u64,
    pub x: f64,
    pub y: f64,
    pub sxx: f64,
    pub sxy: f64,
    pub syy: f64,
    /// Times observed (the creating measurement included).
    pub observed: u32,
    /// Still tentative (landmark management on, not yet confirmed).
    pub tentative: bool,
}

/// Decisions of one or many frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionCounts {
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
}

impl DecisionCounts {
    pub fn of(decisions: &[Decision]) -> Self {
        let mut c = DecisionCounts::default();
        for d in decisions {
            match d {
                Decision::Matched(_) => c.matched += 1,
                Decision::New => c.new += 1,
                Decision::Rejected => c.rejected += 1,
            }
        }
        c
    }
    pub fn add(&mut self, o: &DecisionCounts) {
        self.matched += o.matched;
        self.new += o.new;
        self.rejected += o.rejected;
    }
    pub fn total(&self) -> usize {
        self.matched + self.new + self.rejected
    }
}

/// GPS errors as `summary.json` reports them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpsSummary {
    pub rmse: f64,
    pub max: f64,
    pub mean_abs_x: f64,
    pub mean_abs_y: f64,
    /// Median and 95th percentile of the errors.
    #[serde(default)]
    pub median: f64,
    #[serde(default)]
    pub p95: f64,
    pub fixes_used: usize,
    /// Fixes dropped by the reacquisition and speed rules.
    pub outliers: usize,
    /// Of those, dropped by the reacquisition rule (`gps.reacquire_*`).
    #[serde(default)]
    pub reacquisition_dropped: usize,
}

impl From<GpsErrors> for GpsSummary {
    fn from(e: GpsErrors) -> Self {
        GpsSummary {
            rmse: e.rmse,
            max: e.max,
            mean_abs_x: e.mean_abs_x,
            mean_abs_y: e.mean_abs_y,
            median: e.median,
            p95: e.p95,
            fixes_used: e.fixes_used,
            outliers: e.outliers,
            reacquisition_dropped: e.reacquisition_dropped,
        }
    }
}

/// The divergence detector over a run: whether it alarmed, when (s from the log's start),
/// and its report (each test's onset and statistic), whose fields sit beside these in
/// `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DivergenceSummary {
    pub alarmed: bool,
    pub onset_time: Option<f64>,
    #[serde(flatten)]
    pub report: crate::slam::divergence::DivergenceReport,
}

/// What a run's perturbation of the log did, and what became of the injected clutter.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PerturbationSummary {
    /// The `[perturb]` seed of the run.
    pub seed: u64,
    /// Real detections cut by the field of view and dropped by the detection
    /// probability; clutter injected.
    pub outside_fov: usize,
    pub missed: usize,
    pub injected: usize,
    /// Injected measurements inside the filter's range limits (each got a decision).
    pub clutter_used: usize,
    /// Of those: paired with a landmark, made a new landmark, rejected.
    pub clutter_matched: usize,
    pub clutter_new: usize,
    pub clutter_rejected: usize,
    /// Landmarks of the final map created by a clutter measurement.
    pub clutter_in_map: usize,
}

/// A work counter over the steps of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CounterStats {
    pub total: u64,
    /// The largest value in one step.
    pub max: u64,
}

impl CounterStats {
    pub fn of(values: impl IntoIterator<Item = u64>) -> CounterStats {
        values
            .into_iter()
            .fold(CounterStats::default(), |c, v| CounterStats {
                total: c.total + v,
                max: c.max.max(v),
            })
    }
}

/// The deterministic work counters of a run (see [`StepRow`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkSummary {
    pub gating_tests: CounterStats,
    pub nodes: CounterStats,
    pub tree_nodes: CounterStats,
    pub cdt_transforms: CounterStats,
    pub cdt_dim_sum: CounterStats,
    /// `max`: the largest transform of the run.
    pub cdt_dim_max: CounterStats,
    pub update_k: CounterStats,
    pub update_n: CounterStats,
}

impl WorkSummary {
    pub fn of(steps: &[StepRow]) -> WorkSummary {
        let c = |f: fn(&StepRow) -> u64| CounterStats::of(steps.iter().map(f));
        WorkSummary {
            gating_tests: c(|s| s.gating_tests),
            nodes: c(|s| s.nodes),
            tree_nodes: c(|s| s.tree_nodes),
            cdt_transforms: c(|s| s.cdt_transforms),
            cdt_dim_sum: c(|s| s.cdt_dim_sum),
            cdt_dim_max: c(|s| s.cdt_dim_max),
            update_k: c(|s| s.update_k as u64),
            update_n: c(|s| s.update_n as u64),
        }
    }
}

/// Which poses a run's `trajectory.csv` (and `trajectory.tum`) holds. The GPS evaluation
/// uses the filter's pose at every odometry sample whichever is written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum TrajectoryRate {
    /// The start and the pose after each laser frame's update (about one row in ten).
    #[default]
    Laser,
    /// Every odometry sample, and before and after each laser frame's update.
    Odometry,
}

impl TrajectoryRate {
    fn odometry() -> TrajectoryRate {
        TrajectoryRate::Odometry
    }
}

/// `summary.json` of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub assoc: String,
    /// Which distribution of the dataset was replayed (`detections`, `ascii`, `matlab`).
    pub data_format: String,
    /// The data folder replayed (absolute where it could be resolved): with `config.toml`
    /// and `assoc` it rebuilds any frame of the run exactly (`vpslam audit --retime`,
    /// `vpslam frame`).
    #[serde(default)]
    pub data_dir: Option<String>,
    /// Laser frames processed.
    pub scans: usize,
    pub odometry: usize,
    pub gps: usize,
    /// Detections in the processed frames (before the range limits).
    pub detections: usize,
    /// Detections inside the range limits: each gets one decision.
    pub measurements_used: usize,
    /// Final map size.
    pub landmarks: usize,
    /// Tentative landmarks removed by landmark management.
    pub landmarks_removed: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    /// Errors against GPS after the rigid fit (`null` when there were too few fixes):
    /// protocol `vpslam`.
    pub gps_error_m: Option<GpsSummary>,
    /// The path under each protocol: the run's own (`[evaluation]`) first, then every
    /// preset of another name ([`crate::eval::protocol::PRESET_NAMES`]). A protocol with too few
    /// fixes inside the run is left out.
    #[serde(default)]
    pub evaluations: Vec<ProtocolErrors>,
    /// What the divergence detector said ([`crate::slam::divergence`]): the first alarmed
    /// frame and its time (s), the frames alarmed.
    #[serde(default)]
    pub divergence: DivergenceSummary,
    /// What the perturbation did (absent when the log was replayed as recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<PerturbationSummary>,
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    /// CPU time of the association calls (`null` where the system has no thread CPU clock).
    #[serde(default)]
    pub assoc_cpu_ms: Option<TimeStats>,
    /// CPU time of the whole steps.
    #[serde(default)]
    pub step_cpu_ms: Option<TimeStats>,
    /// Steps that were switched out or waited (`preempted` in `steps.csv`).
    #[serde(default)]
    pub preempted_steps: Option<usize>,
    /// Association calls that were switched out or waited.
    #[serde(default)]
    pub assoc_preempted_steps: Option<usize>,
    /// Steps whose search the time limit or node cap stopped.
    #[serde(default)]
    #[serde(alias = "budget_hit_steps")]
    pub search_stopped_steps: usize,
    /// Deterministic work counters.
    #[serde(default)]
    pub work: WorkSummary,
    pub budget_ms: f64,
    /// Steps whose association time exceeded the budget.
    pub over_budget_steps: usize,
    /// Steps whose whole step time exceeded the budget.
    pub over_budget_steps_step: usize,
    pub wall_s: f64,
    pub version: String,
    /// Which poses `trajectory.csv` holds; a run folder written before vpslam chose
    /// (0.2.0 and earlier) holds every odometry sample.
    #[serde(default = "TrajectoryRate::odometry")]
    pub trajectory_rate: TrajectoryRate,
    /// Share of the final map's landmarks on tree canopy in the satellite image
    /// (`vpslam::data::satellite`); absent when the run was made without the image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_share: Option<f64>,
    /// The same share for random points over the bounding box of the landmarks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_share_random: Option<f64>,
}
