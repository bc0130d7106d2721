//! Offline smoothing of a run (`vpslam smooth`): the best path the run's associations
//! allow. A batch nonlinear least-squares problem over the poses at the laser frames and
//! the run's landmarks ([`build`]: odometry between frames as relative-pose factors with
//! the covariance the vehicle model propagates, the run's own pairings from
//! `decisions.csv` as range-bearing factors, the first pose fixed or with a prior),
//! solved by Levenberg–Marquardt on a sparse Cholesky factorisation ([`solver`], faer),
//! optionally with a robust kernel ([`robust`]). The cost is GTSAM's, `½ Σ ‖r‖²_Σ`, and
//! the problem can be written for GTSAM ([`gtsam_files`]), which `tests/smooth.rs` uses
//! to check the answer against GTSAM 4.3 itself.
//!
//! [`smooth_run`] does it all for one run folder; [`outputs`] gives the files of the
//! smoothed run: `trajectory.csv`, `trajectory.tum`, `map.csv`, `gps.csv`,
//! `down_weighted.csv`, `residuals.csv` and `summary.json`.
//!
//! ```no_run
//! use vpslam::clock::MonotonicClock;
//! use vpslam::smooth::{smooth_run, SmoothOptions};
//!
//! # fn main() -> Result<(), vpslam::smooth::SmoothError> {
//! let r = smooth_run("runs/ocdjcbb".as_ref(), &SmoothOptions::default(), &MonotonicClock::new())?;
//! println!("cost {} → {}", r.summary.initial_cost.total, r.summary.final_cost.total);
//! # Ok(())
//! # }
//! ```
//!
//! Notation: `x` pose `(x, y, θ)` (the laser's), `l` landmark, `z` measurement, `Σ` its
//! covariance, `r` residual, `H = JᵀJ` and `g = Jᵀr` of the whitened system, `λ` the
//! damping.

pub mod build;
pub mod calibrate;
pub mod graph;
pub mod gtsam_files;
pub mod robust;
pub mod se2;
pub mod solver;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use build::{BuildOptions, GraphLandmarks, LandmarkInit, Start};
pub use calibrate::{CalibrateOptions, Calibration};
pub use graph::{Cost, Graph, Values};
pub use robust::{Kernel, KernelKind};
pub use solver::{SolveError, SolveReport, SolverOptions};

use crate::clock::Clock;
use crate::config::Config;
use crate::data::{DataFormat, GpsFix};
use crate::eval::gps::{self, GpsResidual};
use crate::eval::protocol::{self, ProtocolErrors};
use crate::eval::tum::{self, PlanarPose};
use crate::output::Outputs;
use crate::replay::GpsSummary;

/// Why smoothing a run failed: a run folder that cannot be read back or holds something
/// wrong (the message names the file and line), the data it replayed, the solver, or the
/// outputs.
#[derive(Debug, thiserror::Error)]
pub enum SmoothError {
    #[error(transparent)]
    Run(#[from] crate::replay::ReplayError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// What a run folder holds that cannot be smoothed; the message names the file.
    #[error("{0}")]
    Invalid(String),
    #[error("loading the data the run replayed ({})", path.display())]
    Data {
        path: std::path::PathBuf,
        #[source]
        source: Box<crate::data::DataError>,
    },
    #[error("smoothing {}", dir.display())]
    Solve {
        dir: std::path::PathBuf,
        #[source]
        source: SolveError,
    },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error("writing trajectory.tum")]
    Tum(#[source] crate::eval::tum::TumError),
}

type Result<T> = std::result::Result<T, SmoothError>;

/// The files of a smoothed run.
pub const SUMMARY: &str = "summary.json";
pub const TRAJECTORY: &str = "trajectory.csv";
pub const TRAJECTORY_TUM: &str = "trajectory.tum";
pub const MAP: &str = "map.csv";
pub const GPS: &str = "gps.csv";
pub const DOWN_WEIGHTED: &str = "down_weighted.csv";
pub const RESIDUALS: &str = "residuals.csv";

/// Everything [`smooth_run`] needs besides the folder.
#[derive(Clone, Debug, Default)]
pub struct SmoothOptions {
    pub build: BuildOptions,
    pub solver: SolverOptions,
    /// The data folder, instead of the one the run recorded.
    pub data: Option<PathBuf>,
    /// Calibrate the noise model on the smoother's residuals ([`calibrate`]); `None`: the
    /// run's σ.
    pub calibrate: Option<CalibrateOptions>,
    /// Estimate a bias common to every measured range ([`estimate_range_bias`]) instead of
    /// taking [`BuildOptions::range_bias_m`] as known.
    pub estimate_range_bias: bool,
    /// Estimate a bias common to every measured bearing ([`estimate_bias`]) instead of
    /// taking [`BuildOptions::bearing_bias_deg`] as known. With both, the two are
    /// estimated in turn ([`BIAS_ROUNDS`]).
    pub estimate_bearing_bias: bool,
    /// Estimate the laser's delay ([`estimate_laser_delay`]) instead of taking
    /// [`BuildOptions::laser_delay_s`] as known; with a bias also estimated, in turn.
    pub estimate_laser_delay: bool,
}

/// The range bias of a smoothing (`summary.json` `range_bias`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RangeBias {
    /// Subtracted from every measured range (m).
    pub value_m: f64,
    pub estimated: bool,
    /// Whether the last profile's lowest cost lay at an end of its search: the value lies
    /// beyond it.
    pub at_edge: bool,
    /// The profile the estimate was read from: the bias tried and the final cost there, in
    /// the order tried.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile: Vec<[f64; 2]>,
}

/// The bearing bias of a smoothing (`summary.json` `bearing_bias`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BearingBias {
    /// Subtracted from every measured bearing (deg): the laser's yaw against the axis the
    /// vehicle model assumes.
    pub value_deg: f64,
    pub estimated: bool,
    /// As [`RangeBias::at_edge`].
    pub at_edge: bool,
    /// As [`RangeBias::profile`], in degrees.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile: Vec<[f64; 2]>,
}

/// The laser delay of a smoothing (`summary.json` `laser_delay`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LaserDelay {
    /// How long before the run's frame times the scans were taken (s), beyond `run_s`.
    pub value_s: f64,
    /// The run's own `[sensor] laser_delay_s`, already in its frame times.
    pub run_s: f64,
    pub estimated: bool,
    /// As [`RangeBias::at_edge`].
    pub at_edge: bool,
    /// As [`RangeBias::profile`], in seconds.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile: Vec<[f64; 2]>,
}

/// With more than one of the biases and the delay estimated, at most this many rounds of
/// one profile each, in turn; they stop when a round moves none of them by more than its
/// search's width.
pub const BIAS_ROUNDS: usize = 4;

/// The interval searched for a range bias (m) and the width it is narrowed to.
pub const RANGE_BIAS_SEARCH: (f64, f64, f64) = (-1.0, 1.0, 0.002);

/// The interval searched for a bearing bias (deg) and the width it is narrowed to.
pub const BEARING_BIAS_SEARCH: (f64, f64, f64) = (-3.0, 3.0, 0.005);

/// The interval searched for a laser delay (s) and the width it is narrowed to: within
/// about 1.5 laser periods of the real log either way.
pub const LASER_DELAY_SEARCH: (f64, f64, f64) = (-0.3, 0.3, 0.001);

/// A bias common to every measurement of one kind, estimated by [`estimate_bias`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BiasKind {
    /// Added to every measured range (m): the graph takes it off each range.
    Range,
    /// Added to every measured bearing (deg): a yaw of the laser against the vehicle's
    /// axis; the graph adds it to its bearing offset.
    Bearing,
}

impl BiasKind {
    /// The interval searched, in the kind's unit (m or deg), and the width it is narrowed to.
    pub fn search(self) -> (f64, f64, f64) {
        match self {
            BiasKind::Range => RANGE_BIAS_SEARCH,
            BiasKind::Bearing => BEARING_BIAS_SEARCH,
        }
    }
}

/// The maximum-likelihood estimate of a bias `b` common to every measured range or every
/// measured bearing, with the σ held: the `b` in [`BiasKind::search`] (m or deg) whose
/// smoothed final cost (`z_r − b`, or `z_θ − b`, for every measurement) is lowest — the
/// profile likelihood, minimised by golden-section search, each solve starting from the
/// last one's solution. The bias is relative to what the graph already takes off. Returns
/// the bias, its solve and the profile; the report's initial cost is at the graph's own
/// values with that bias, its iterations and solves those of the whole profile, and the
/// graph is left with the bias taken off. The cost in `b` is smooth and, on the logs
/// measured, has one minimum in the interval; a minimum at an end says the bias lies
/// beyond it. A graph without range-bearing factors is an error.
pub fn estimate_bias(
    g: &mut Graph,
    kind: BiasKind,
    opts: &SolverOptions,
) -> std::result::Result<(f64, solver::SolveReport, Vec<[f64; 2]>), solver::SolveError> {
    if g.range_bearing.is_empty() {
        return Err(solver::SolveError::Linear(
            "no range-bearing factor: there is no measurement to estimate a bias of".into(),
        ));
    }
    let raw: Vec<f64> = g.range_bearing.iter().map(|f| f.range).collect();
    let offset = g.bearing_offset;
    let mut set = |g: &mut Graph, b: f64| {
        match kind {
            BiasKind::Range => {
                for (f, r) in g.range_bearing.iter_mut().zip(&raw) {
                    f.range = r - b;
                }
            }
            BiasKind::Bearing => g.bearing_offset = offset + b.to_radians(),
        }
        Ok(())
    };
    profile_minimum(g, kind.search(), &mut set, opts)
}

/// The maximum-likelihood estimate of the laser's delay `d` (s) beyond what `rg` already
/// has ([`BuildOptions::laser_delay_s`]): as [`estimate_bias`], with every scan taken `d`
/// earlier among the odometry, so that each odometry factor integrates the controls up to
/// the moved times ([`build::odometry_at_delay`]); [`LASER_DELAY_SEARCH`] is searched. The
/// pairings, the range-bearing factors and the poses' initial values are kept. Returns the
/// delay, its solve and the profile; `rg` is left at the delay, its frame times moved.
pub fn estimate_laser_delay(
    rg: &mut build::RunGraph,
    run: &build::RunInput,
    build_opts: &BuildOptions,
    opts: &SolverOptions,
) -> std::result::Result<(f64, solver::SolveReport, Vec<[f64; 2]>), solver::SolveError> {
    if rg.graph.range_bearing.is_empty() {
        return Err(solver::SolveError::Linear(
            "no range-bearing factor: there is no measurement to time against the odometry".into(),
        ));
    }
    let base = build_opts.laser_delay_s;
    // The frame times of the delay set last: the profile ends by setting its minimum.
    let mut times = Vec::new();
    let mut set = |g: &mut Graph, d: f64| {
        (g.between, times) = build::odometry_at_delay(run, build_opts, base + d)
            .map_err(|e| solver::SolveError::Linear(format!("{e:#}")))?;
        Ok(())
    };
    let (d, rep, profile) = profile_minimum(&mut rg.graph, LASER_DELAY_SEARCH, &mut set, opts)?;
    rg.frame_times = times;
    Ok((d, rep, profile))
}

/// A function of the graph to set a parameter `b` in (relative to the graph's own).
type SetParameter<'a> = dyn FnMut(&mut Graph, f64) -> std::result::Result<(), solver::SolveError> + 'a;

/// The `b` in `search` (lo, hi, width) whose solve after `set(g, b)` has the lowest final
/// cost, by golden-section search, each solve starting from the last one's solution (see
/// [`estimate_bias`] for what is returned).
fn profile_minimum(
    g: &mut Graph,
    search: (f64, f64, f64),
    set: &mut SetParameter<'_>,
    opts: &SolverOptions,
) -> std::result::Result<(f64, solver::SolveReport, Vec<[f64; 2]>), solver::SolveError> {
    let mut start = g.values();
    let mut profile = Vec::new();
    let (mut iterations, mut solves) = (0, 0);
    let mut best: Option<(f64, solver::SolveReport)> = None;
    let mut eval =
        |g: &mut Graph, b: f64, start: &mut Values| -> std::result::Result<f64, solver::SolveError> {
            set(g, b)?;
            let rep = solver::solve_from(g, start.clone(), opts)?;
            iterations += rep.iterations;
            solves += rep.solves;
            let c = rep.final_cost.total;
            profile.push([b, c]);
            *start = rep.values.clone();
            if best.as_ref().is_none_or(|(_, r)| c < r.final_cost.total) {
                best = Some((b, rep));
            }
            Ok(c)
        };
    let (mut lo, mut hi, tol) = search;
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let (mut x1, mut x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
    let (mut f1, mut f2) = (eval(g, x1, &mut start)?, eval(g, x2, &mut start)?);
    while hi - lo > tol {
        if f1 <= f2 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - phi * (hi - lo);
            f1 = eval(g, x1, &mut start)?;
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + phi * (hi - lo);
            f2 = eval(g, x2, &mut start)?;
        }
    }
    let (b, mut rep) = best.expect("at least two points were evaluated");
    set(g, b)?;
    // As a plain solve reports it: the cost at the graph's own values with this parameter,
    // and the work of every solve of the profile.
    rep.initial_cost = g.cost(&g.values());
    rep.iterations = iterations;
    rep.solves = solves;
    Ok((b, rep, profile))
}

/// [`estimate_bias`] of the ranges (m).
pub fn estimate_range_bias(
    g: &mut Graph,
    opts: &SolverOptions,
) -> std::result::Result<(f64, solver::SolveReport, Vec<[f64; 2]>), solver::SolveError> {
    estimate_bias(g, BiasKind::Range, opts)
}

/// Which noise model a run was smoothed with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum NoiseSource {
    /// The σ the run was replayed with (its config.toml).
    #[default]
    Run,
    /// The run's σ scaled by variance-component estimation on the smoother's own
    /// residuals ([`calibrate`]).
    Calibrated,
}

/// The σ of the smoothing problem (`summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoiseUsed {
    pub source: NoiseSource,
    /// The odometry covariance is scaled as a whole: these are the run's σv and σG times
    /// its scale.
    pub sigma_speed: f64,
    pub sigma_steering_deg: f64,
    pub sigma_range: f64,
    pub sigma_bearing_deg: f64,
    /// At the solution, per group of residual rows (odometry, ranges, bearings): the rows,
    /// the redundancy and the variance factor `Σ w r² / redundancy`, which is 1 when the
    /// group's σ are right ([`solver::group_fits`]). `None` when they cannot be computed
    /// at the solution (`fit_error` says why); the smoothing stands without them.
    pub fit: Option<GroupFits>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fit_error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
}

/// [`NoiseUsed::fit`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GroupFits {
    pub odometry: solver::GroupFit,
    pub range: solver::GroupFit,
    pub bearing: solver::GroupFit,
}

/// Hutchinson probes per group for [`NoiseUsed::fit`].
pub const FIT_PROBES: usize = 16;

/// One smoothed pose of `trajectory.csv`, beside the filter's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRow {
    pub frame: usize,
    /// The frame's time, less the smoothing's laser delay ([`LaserDelay::value_s`]); the
    /// filter's pose (`ekf_*`, the graph's initial value) is at the run's frame time, so
    /// with a delay `moved_*` include the vehicle's motion over it.
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub phi: f64,
    pub ekf_x: f64,
    pub ekf_y: f64,
    pub ekf_phi: f64,
    /// Distance (m) and heading change (deg) from the filter's pose.
    pub moved_m: f64,
    pub moved_deg: f64,
}

/// One smoothed landmark of `map.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkRow {
    /// As in the run's `map.csv` and `decisions.csv`.
    pub id: u64,
    pub x: f64,
    pub y: f64,
    /// Range-bearing factors on it.
    pub observations: usize,
    /// Of those, down-weighted by the robust kernel.
    pub down_weighted: usize,
    /// The initial value (the filter's estimate, or the first measurement's).
    pub initial_x: f64,
    pub initial_y: f64,
    pub moved_m: f64,
}

/// One pairing's residual at the solution (`residuals.csv`): measured minus predicted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualRow {
    /// The line of the run's `decisions.csv`.
    pub decisions_line: usize,
    pub frame: usize,
    pub measurement: usize,
    pub landmark: u64,
    /// The measurement as `decisions.csv` has it (before any range bias is taken off).
    pub range: f64,
    pub bearing: f64,
    /// Measured (less the range bias) minus predicted at the solution: range (m), bearing
    /// (degrees, wrapped).
    pub range_residual_m: f64,
    pub bearing_residual_deg: f64,
    /// Mahalanobis length of the residual under the σ solved with.
    pub distance: f64,
    /// The robust kernel's weight at the solution (1 without a kernel).
    pub weight: f64,
}

/// A pairing the robust kernel down-weighted (`down_weighted.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DownWeightedRow {
    /// The line of the run's `decisions.csv`.
    pub decisions_line: usize,
    pub frame: usize,
    pub time: f64,
    pub measurement: usize,
    pub landmark: u64,
    /// Mahalanobis length of the residual at the solution.
    pub distance: f64,
    pub weight: f64,
}

/// Largest and RMS change of a set of estimates.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Moved {
    pub rms_m: f64,
    pub max_m: f64,
    /// Where the largest change is (the frame of a pose, the id of a landmark).
    pub max_at: Option<u64>,
    /// Heading (poses only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_deg_at: Option<u64>,
}

/// Every GPS evaluation of one trajectory of laser-frame poses.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GpsReport {
    /// Today's protocol: the trajectory interpolated at the fixes, one rigid fit
    /// ([`crate::eval::gps::evaluate`]); `None` with too few fixes.
    pub rigid_fit: Option<GpsSummary>,
    /// Under every protocol ([`crate::eval::protocol`]): the run's own first, then every
    /// preset of another name (PHD-SLAM 3.0's, TTK4250's, …); the laser-frame poses are
    /// the trajectory (interpolated between frames where the protocol interpolates).
    pub protocols: Vec<ProtocolErrors>,
    /// Today's protocol on each half of the run apart — the fixes before and after the
    /// midpoint of the laser frames' span, each half with its own rigid fit — so that a
    /// smoothing option can be chosen on the first half and reported on the second.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub halves: Option<Halves>,
}

/// The rigid-fit figures of the two halves of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Halves {
    /// Where the halves meet (s, the data's clock).
    pub split_s: f64,
    pub first: GpsSummary,
    pub second: GpsSummary,
}

impl GpsReport {
    /// The figures under protocol `name`.
    pub fn protocol(&self, name: &str) -> Option<&ProtocolErrors> {
        self.protocols.iter().find(|p| p.protocol == name)
    }
}

/// The GPS evaluations of `poses` (time-ordered laser-frame poses) — the one place every
/// protocol is called from — and the rigid fit's residuals.
pub fn evaluate_gps(
    poses: &[(f64, Vector3<f64>)],
    fixes: &[GpsFix],
    cfg: &Config,
    format: DataFormat,
) -> (GpsReport, Vec<GpsResidual>) {
    let traj: Vec<(f64, f64, f64)> = poses.iter().map(|(t, p)| (*t, p.x, p.y)).collect();
    let (rigid_fit, residuals) = match gps::evaluate(&traj, fixes, &cfg.gps) {
        Ok(e) => (Some(GpsSummary::from(e.errors)), e.residuals),
        Err(_) => (None, Vec::new()),
    };
    let path = protocol::Path {
        trajectory: &traj,
        frames: &traj,
    };
    let protocols = protocol::evaluations(&path, fixes, format, &cfg.evaluation, &cfg.gps);
    let halves = halves(&traj, fixes, cfg);
    (
        GpsReport {
            rigid_fit,
            protocols,
            halves,
        },
        residuals,
    )
}

/// [`GpsReport::halves`]; `None` when a half has too few fixes.
fn halves(traj: &[(f64, f64, f64)], fixes: &[GpsFix], cfg: &Config) -> Option<Halves> {
    let split_s = 0.5 * (traj.first()?.0 + traj.last()?.0);
    let (first, second): (Vec<GpsFix>, Vec<GpsFix>) = fixes.iter().cloned().partition(|f| f.time < split_s);
    let score = |fixes: &[GpsFix]| {
        gps::evaluate(traj, fixes, &cfg.gps)
            .ok()
            .map(|e| GpsSummary::from(e.errors))
    };
    Some(Halves {
        split_s,
        first: score(&first)?,
        second: score(&second)?,
    })
}

/// The cost convention, as `summary.json` states it.
pub const COST_CONVENTION: &str =
    "0.5·Σ‖r‖²_Σ over the factors (GTSAM's NonlinearFactorGraph::error); a robust factor contributes ρ(‖r‖_Σ)";

/// Factors of the problem.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FactorCounts {
    pub odometry: usize,
    pub range_bearing: usize,
    pub priors: usize,
    pub fixed_poses: usize,
}

/// `summary.json` of a smoothed run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SmoothSummary {
    /// The run folder smoothed and its method.
    pub run: String,
    pub assoc: String,
    pub data_format: String,
    pub frames: usize,
    pub landmarks: usize,
    pub factors: FactorCounts,
    pub options: BuildOptions,
    pub noise: NoiseUsed,
    /// The bias taken off every measured range: the known one, or the estimate.
    pub range_bias: RangeBias,
    /// The bias taken off every measured bearing: the known one, or the estimate.
    pub bearing_bias: BearingBias,
    /// How long before the frame times the scans were taken: the known delay, or the
    /// estimate.
    pub laser_delay: LaserDelay,
    pub solver: SolverOptions,
    pub cost_convention: &'static str,
    pub initial_cost: Cost,
    pub final_cost: Cost,
    pub iterations: usize,
    pub linear_solves: usize,
    pub converged: bool,
    pub stop: String,
    pub unknowns: usize,
    pub cholesky_nonzeros: usize,
    /// From the filter's estimate to the smoothed one.
    pub moved_poses: Moved,
    pub moved_landmarks: Moved,
    /// Pairings the robust kernel down-weighted (`down_weighted.csv`).
    pub down_weighted: usize,
    /// The filter's poses at the laser frames and the smoothed ones, under every protocol.
    pub gps_filtered: GpsReport,
    pub gps_smoothed: GpsReport,
    /// Reading the run and its data, building the graph; solving (wall s).
    pub build_s: f64,
    pub solve_s: f64,
    pub version: String,
}

/// A smoothed run.
#[derive(Clone, Debug)]
pub struct SmoothResult {
    pub summary: SmoothSummary,
    pub trajectory: Vec<PoseRow>,
    pub map: Vec<LandmarkRow>,
    pub gps_residuals: Vec<GpsResidual>,
    pub down_weighted: Vec<DownWeightedRow>,
    /// Every pairing's residual at the solution.
    pub residuals: Vec<ResidualRow>,
    /// The problem, at its initial values (what `--export-graph` writes).
    pub graph: Graph,
}

fn rms_max(v: impl Iterator<Item = (f64, u64)>) -> (f64, f64, Option<u64>) {
    let (mut sq, mut n, mut max, mut at) = (0.0, 0usize, 0.0f64, None);
    for (d, k) in v {
        sq += d * d;
        n += 1;
        if at.is_none() || d > max {
            max = d;
            at = Some(k);
        }
    }
    ((sq / n.max(1) as f64).sqrt(), max, at)
}

/// Smooths the run in `dir` (see the module docs). Non-convergence is not an error: the
/// summary says so and the result holds the best iterate.
pub fn smooth_run(dir: &Path, opts: &SmoothOptions, clock: &dyn Clock) -> Result<SmoothResult> {
    let t0 = clock.now();
    let run = build::read_run(dir, opts.data.as_deref())?;
    let mut rg = build::build(&run, &opts.build)?;
    let t1 = clock.now();
    let solve_error = |source| SmoothError::Solve {
        dir: dir.to_path_buf(),
        source,
    };
    let estimating = opts.estimate_range_bias || opts.estimate_bearing_bias || opts.estimate_laser_delay;
    if estimating && opts.calibrate.is_some() {
        return Err(SmoothError::Invalid(
            "a bias or delay cannot be estimated while the noise is calibrated (the estimate holds the σ)"
                .into(),
        ));
    }
    let mut range_bias = RangeBias {
        value_m: opts.build.range_bias_m,
        estimated: opts.estimate_range_bias,
        ..RangeBias::default()
    };
    let mut bearing_bias = BearingBias {
        value_deg: opts.build.bearing_bias_deg,
        estimated: opts.estimate_bearing_bias,
        ..BearingBias::default()
    };
    let mut laser_delay = LaserDelay {
        value_s: opts.build.laser_delay_s,
        run_s: run.cfg.sensor.laser_delay_s,
        estimated: opts.estimate_laser_delay,
        ..LaserDelay::default()
    };
    let (report, calibration) = match &opts.calibrate {
        None if estimating => {
            // The graph already takes the known biases and delay off; each profile is
            // relative to what it takes off when the profile begins.
            let unknowns: Vec<Option<BiasKind>> = [
                (Some(BiasKind::Range), opts.estimate_range_bias),
                (Some(BiasKind::Bearing), opts.estimate_bearing_bias),
                (None, opts.estimate_laser_delay),
            ]
            .into_iter()
            .filter_map(|(k, on)| on.then_some(k))
            .collect();
            let rounds = if unknowns.len() > 1 { BIAS_ROUNDS } else { 1 };
            let (mut iterations, mut solves) = (0, 0);
            let mut last = None;
            for _ in 0..rounds {
                let mut moved = false;
                for &unknown in &unknowns {
                    let (b, rep, profile) = match unknown {
                        Some(kind) => estimate_bias(&mut rg.graph, kind, &opts.solver),
                        None => {
                            let at = BuildOptions {
                                laser_delay_s: laser_delay.value_s,
                                ..opts.build.clone()
                            };
                            estimate_laser_delay(&mut rg, &run, &at, &opts.solver)
                        }
                    }
                    .map_err(solve_error)?;
                    iterations += rep.iterations;
                    solves += rep.solves;
                    let (value, all, edge, (lo, hi, width)) = match unknown {
                        Some(BiasKind::Range) => (
                            &mut range_bias.value_m,
                            &mut range_bias.profile,
                            &mut range_bias.at_edge,
                            RANGE_BIAS_SEARCH,
                        ),
                        Some(BiasKind::Bearing) => (
                            &mut bearing_bias.value_deg,
                            &mut bearing_bias.profile,
                            &mut bearing_bias.at_edge,
                            BEARING_BIAS_SEARCH,
                        ),
                        None => (
                            &mut laser_delay.value_s,
                            &mut laser_delay.profile,
                            &mut laser_delay.at_edge,
                            LASER_DELAY_SEARCH,
                        ),
                    };
                    moved |= b.abs() > width;
                    // Each search is about the value it starts from; the last one decides.
                    *edge = b < lo + 2.0 * width || b > hi - 2.0 * width;
                    all.extend(profile.iter().map(|[x, c]| [*value + x, *c]));
                    *value += b;
                    last = Some(rep);
                }
                if !moved {
                    break;
                }
            }
            let mut rep = last.expect("at least one bias was estimated");
            rep.iterations = iterations;
            rep.solves = solves;
            (rep, None)
        }
        None => (solver::solve(&rg.graph, &opts.solver).map_err(solve_error)?, None),
        Some(c) => {
            let cal = calibrate::calibrate(&rg.graph, c, &opts.solver).map_err(solve_error)?;
            rg.graph = cal.graph;
            (cal.report, Some(cal.calibration))
        }
    };
    let (fit, fit_error) = match solver::group_fits(&rg.graph, &report.values, FIT_PROBES) {
        Ok([odometry, range, bearing]) => (
            Some(GroupFits {
                odometry,
                range,
                bearing,
            }),
            None,
        ),
        Err(e) => (None, Some(e.to_string())),
    };
    let n = &run.cfg.noise;
    let (so, sr, sb) = calibration.as_ref().map_or((1.0, 1.0, 1.0), |k| {
        (k.scale_odometry, k.scale_range, k.scale_bearing)
    });
    let noise = NoiseUsed {
        source: if calibration.is_some() {
            NoiseSource::Calibrated
        } else {
            NoiseSource::Run
        },
        sigma_speed: n.sigma_speed * so,
        sigma_steering_deg: n.sigma_steering_deg * so,
        sigma_range: n.sigma_range * sr,
        sigma_bearing_deg: n.sigma_bearing_deg * sb,
        fit,
        fit_error,
        calibration,
    };
    let t2 = clock.now();
    let g = &rg.graph;
    let v = &report.values;

    let trajectory: Vec<PoseRow> = (0..g.poses.len())
        .map(|k| {
            let (p, e) = (v.poses[k], g.poses[k]);
            PoseRow {
                frame: k,
                time: rg.frame_times[k],
                x: p.x,
                y: p.y,
                phi: p.z,
                ekf_x: e.x,
                ekf_y: e.y,
                ekf_phi: e.z,
                moved_m: (p.xy() - e.xy()).norm(),
                moved_deg: crate::geometry::wrap_angle(p.z - e.z).abs().to_degrees(),
            }
        })
        .collect();
    let kernel = g.kernel;
    let mut observations = vec![0usize; g.landmarks.len()];
    let mut down = vec![0usize; g.landmarks.len()];
    let mut down_weighted = Vec::new();
    let mut residuals = Vec::with_capacity(g.range_bearing.len());
    for (k, f) in g.range_bearing.iter().enumerate() {
        observations[f.landmark] += 1;
        let row = rg.factor_rows[k];
        let dr = &run.decisions[row];
        let whitened = g.range_bearing_residual(f, v);
        residuals.push(ResidualRow {
            decisions_line: row + 2,
            frame: dr.frame,
            measurement: dr.measurement,
            landmark: rg.landmark_ids[f.landmark],
            range: dr.range,
            bearing: dr.bearing,
            range_residual_m: whitened.map_or(f64::NAN, |r| -r.x * f.sigma_range),
            bearing_residual_deg: whitened.map_or(f64::NAN, |r| (-r.y * f.sigma_bearing).to_degrees()),
            distance: whitened.map_or(f64::INFINITY, |r| r.norm()),
            weight: if kernel.is_some() {
                report.weights.get(k).copied().unwrap_or(f64::NAN)
            } else {
                1.0
            },
        });
        let Some(kern) = kernel else { continue };
        let d = whitened.map_or(f64::INFINITY, |r| r.norm());
        if kern.down_weights(d) {
            down[f.landmark] += 1;
            down_weighted.push(DownWeightedRow {
                decisions_line: row + 2,
                frame: dr.frame,
                time: dr.time,
                measurement: dr.measurement,
                landmark: rg.landmark_ids[f.landmark],
                distance: d,
                weight: report.weights.get(k).copied().unwrap_or(f64::NAN),
            });
        }
    }
    let map: Vec<LandmarkRow> = (0..g.landmarks.len())
        .map(|l| LandmarkRow {
            id: rg.landmark_ids[l],
            x: v.landmarks[l].x,
            y: v.landmarks[l].y,
            observations: observations[l],
            down_weighted: down[l],
            initial_x: g.landmarks[l].x,
            initial_y: g.landmarks[l].y,
            moved_m: (v.landmarks[l] - g.landmarks[l]).norm(),
        })
        .collect();

    let (rms, max, at) = rms_max(trajectory.iter().map(|p| (p.moved_m, p.frame as u64)));
    let (rms_deg, max_deg, at_deg) = rms_max(trajectory.iter().map(|p| (p.moved_deg, p.frame as u64)));
    let moved_poses = Moved {
        rms_m: rms,
        max_m: max,
        max_at: at,
        rms_deg: Some(rms_deg),
        max_deg: Some(max_deg),
        max_deg_at: at_deg,
    };
    let (rms, max, at) = rms_max(map.iter().map(|l| (l.moved_m, l.id)));
    let moved_landmarks = Moved {
        rms_m: rms,
        max_m: max,
        max_at: at,
        ..Moved::default()
    };

    let format = run.dataset.format;
    let timed = |p: &[Vector3<f64>]| -> Vec<(f64, Vector3<f64>)> {
        rg.frame_times.iter().copied().zip(p.iter().copied()).collect()
    };
    let filtered: Vec<(f64, Vector3<f64>)> = rg
        .run_times
        .iter()
        .copied()
        .zip(g.poses.iter().copied())
        .collect();
    let (gps_filtered, _) = evaluate_gps(&filtered, &rg.gps, &run.cfg, format);
    let (gps_smoothed, gps_residuals) = evaluate_gps(&timed(&v.poses), &rg.gps, &run.cfg, format);

    let summary = SmoothSummary {
        run: dir.display().to_string(),
        assoc: run.summary.assoc.clone(),
        data_format: run.summary.data_format.clone(),
        frames: g.poses.len(),
        landmarks: g.landmarks.len(),
        factors: FactorCounts {
            odometry: g.between.len(),
            range_bearing: g.range_bearing.len(),
            priors: g.priors.len(),
            fixed_poses: g.fixed.iter().filter(|f| **f).count(),
        },
        options: opts.build.clone(),
        noise,
        range_bias,
        bearing_bias,
        laser_delay,
        solver: opts.solver.clone(),
        cost_convention: COST_CONVENTION,
        initial_cost: report.initial_cost,
        final_cost: report.final_cost,
        iterations: report.iterations,
        linear_solves: report.solves,
        converged: report.converged,
        stop: report.stop.clone(),
        unknowns: report.unknowns,
        cholesky_nonzeros: report.factor_nonzeros,
        moved_poses,
        moved_landmarks,
        down_weighted: down_weighted.len(),
        gps_filtered,
        gps_smoothed,
        build_s: t1.saturating_sub(t0).as_secs_f64(),
        solve_s: t2.saturating_sub(t1).as_secs_f64(),
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    Ok(SmoothResult {
        summary,
        trajectory,
        map,
        gps_residuals,
        down_weighted,
        residuals,
        graph: rg.graph,
    })
}

/// The files of a smoothed run, ready to be committed into a folder.
pub fn outputs(r: &SmoothResult) -> Result<Outputs> {
    let mut o = Outputs::new();
    o.add_json(SUMMARY, &r.summary)?;
    o.add_csv(TRAJECTORY, &r.trajectory)?;
    o.add_csv(MAP, &r.map)?;
    o.add_csv(GPS, &r.gps_residuals)?;
    o.add_csv(DOWN_WEIGHTED, &r.down_weighted)?;
    o.add_csv(RESIDUALS, &r.residuals)?;
    let poses: Vec<PlanarPose> = r
        .trajectory
        .iter()
        .map(|p| PlanarPose {
            time: p.time,
            x: p.x,
            y: p.y,
            yaw: p.phi,
        })
        .collect();
    o.add(
        TRAJECTORY_TUM,
        tum::format(&poses).map_err(SmoothError::Tum)?.into_bytes(),
    );
    Ok(o)
}
