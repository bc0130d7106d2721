//! The smoothing problem of a run folder: a pose per laser frame, the odometry between
//! consecutive frames as relative-pose factors, the run's landmarks and its own pairings
//! (`decisions.csv`) as range-bearing factors.
//!
//! **Odometry.** Between frames `k−1` and `k` the filter predicted with the vehicle model
//! at every odometry sample, the last control held until the next event (zero-order hold,
//! [`crate::replay`]'s `predict_to`). The same intervals are integrated here from the
//! identity pose: `x ← f(x, u, Δt)`, `Σ ← Fx Σ Fxᵀ + Fu Q Fuᵀ` per interval (`Q` =
//! `cfg.noise.Q()`, as the filter adds it), giving the relative pose `z` (frame `k` in
//! frame `k−1`) and its covariance. The factor's residual is GTSAM's `log(z⁻¹ ∘ xₖ₋₁⁻¹ ∘
//! xₖ)`, whose covariance at `z` is `T Σ Tᵀ` with `T = blockdiag(R(z_θ)ᵀ, 1)`. When the
//! car stands still only the speed noise moves the pose, along one direction: `Σ` has rank
//! one. A floor `diag(σ_xy², σ_xy², σ_θ²)` is added once per frame interval (as PHD-SLAM
//! 3.0 adds its `Qn`) so every factor has an information matrix; see
//! [`BuildOptions::odometry_floor`].
//!
//! **Landmarks.** Each `new` decision creates one, each `matched` one adds a range-bearing
//! factor on it (`rejected` ones add nothing); σr and σθ are the run's
//! (`cfg.noise`). Initial values: the filter's poses at the frames (`trajectory.csv`) and
//! its landmark estimates (`map.csv`, else `landmarks.csv` for one landmark management
//! removed), or each landmark from its first measurement.
//!
//! **Start.** The first frame's pose is held at the filter's (`Start::Fixed`), or gets a
//! prior there (`Start::Prior`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::SmoothError;

type Result<T> = std::result::Result<T, SmoothError>;

/// Returns a [`SmoothError::Invalid`] with the formatted message (it names its file).
macro_rules! bail {
    ($($t:tt)*) => {
        return Err(SmoothError::Invalid(format!($($t)*)))
    };
}
use nalgebra::{Matrix3, Vector2, Vector3};
use serde::Serialize;

use super::graph::{Between, Graph, Prior, RangeBearing};
use super::robust::Kernel;
use super::se2;
use crate::config::Config;
use crate::data::{self, DataFormat, Dataset, Event, GpsFix};
use crate::model::{MotionModel, RangeBearing as RangeBearingModel};
use crate::replay::io as runio;
use crate::replay::{DecisionKind, DecisionRow, LandmarkRow, MapRow, Summary, TrajectoryRow};

/// How the first pose is tied down.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// Held at the filter's first pose (not a variable).
    Fixed,
    /// Free, with a prior at the filter's first pose.
    Prior,
}

/// Where the landmarks' initial values come from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LandmarkInit {
    /// The filter's estimate (`map.csv`, or `landmarks.csv` for a removed landmark).
    Ekf,
    /// The first measurement, from the filter's pose at that frame.
    Measurement,
}

/// Which of the run's landmarks (and their pairings) the graph holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum GraphLandmarks {
    /// Every landmark a `new` decision created, with all its pairings.
    #[default]
    All,
    /// Only those in the run's final map (`map.csv`): the ones the filter's landmark
    /// management kept; the pairings with landmarks it removed are left out.
    Kept,
}

/// How the graph is built.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BuildOptions {
    pub start: Start,
    /// σ of the prior (x m, y m, θ rad) for [`Start::Prior`].
    pub prior_sigma: [f64; 3],
    pub landmark_init: LandmarkInit,
    pub landmarks: GraphLandmarks,
    /// σ (x m, y m, θ rad) added once per frame interval to the odometry covariance.
    /// Default 1 mm, 1 mm, 0.01°: well below what one interval of driving adds with the
    /// noise values in use (centimetres along the track, 0.1° of heading), but it keeps a
    /// stop's rank-one covariance invertible.
    pub odometry_floor: [f64; 3],
    pub kernel: Option<Kernel>,
    /// Subtracted from every measured range (m): a known bias of the detector's ranges, or
    /// the one [`crate::smooth::smooth_run`] estimates.
    pub range_bias_m: f64,
    /// Subtracted from every measured bearing (deg): a known yaw of the laser against the
    /// vehicle's axis, or the one [`crate::smooth::smooth_run`] estimates. The graph adds it
    /// to its [`Graph::bearing_offset`].
    pub bearing_bias_deg: f64,
    /// How long before the run's frame times (s) the scans were taken, beyond the run's own
    /// `[sensor] laser_delay_s`: the poses are put at the frames' times minus this, and the
    /// odometry integrated between those ([`odometry_at_delay`]); a known latency of the
    /// laser's stamps, or the one [`crate::smooth::smooth_run`] estimates.
    pub laser_delay_s: f64,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            start: Start::Fixed,
            prior_sigma: [0.1, 0.1, 0.1f64.to_radians()],
            landmark_init: LandmarkInit::Ekf,
            landmarks: GraphLandmarks::All,
            odometry_floor: [0.001, 0.001, 0.01f64.to_radians()],
            kernel: None,
            range_bias_m: 0.0,
            bearing_bias_deg: 0.0,
            laser_delay_s: 0.0,
        }
    }
}

/// A run folder read back, with the data it replayed.
#[derive(Clone, Debug)]
pub struct RunInput {
    pub dir: PathBuf,
    pub cfg: Config,
    pub summary: Summary,
    pub decisions: Vec<DecisionRow>,
    pub map: Vec<MapRow>,
    pub landmarks: Option<Vec<LandmarkRow>>,
    pub trajectory: Vec<TrajectoryRow>,
    pub dataset: Dataset,
}

/// Reads a run folder and the data it replayed (`data`: instead of `summary.json`'s
/// `data_dir`).
pub fn read_run(dir: &Path, data: Option<&Path>) -> Result<RunInput> {
    if !dir.is_dir() {
        bail!(
            "{}: not a folder (a run folder written by `vpslam replay` or `compare`)",
            dir.display()
        );
    }
    let summary = runio::read_summary(dir)?;
    let cfg_path = dir.join(runio::CONFIG);
    let cfg = Config::from_toml_file(&cfg_path)?;
    let decisions = runio::read_decisions(dir)?;
    if decisions.is_empty() {
        bail!(
            "{}: no decisions: the run processed no measurement, there is nothing to smooth",
            dir.join(runio::DECISIONS).display()
        );
    }
    let map: Vec<MapRow> = runio::read_csv(&dir.join(runio::MAP))?;
    let landmarks = runio::read_landmarks(dir)?;
    let trajectory: Vec<TrajectoryRow> = runio::read_csv(&dir.join(runio::TRAJECTORY))?;
    let data_dir = match (data, &summary.data_dir) {
        (Some(d), _) => d.to_path_buf(),
        (None, Some(d)) => PathBuf::from(d),
        (None, None) => bail!(
            "{}: has no data_dir (written before vpslam recorded it): pass the data folder with --data",
            dir.join(runio::SUMMARY).display()
        ),
    };
    let format = match summary.data_format.as_str() {
        "detections" => Some(DataFormat::Detections),
        "ascii" => Some(DataFormat::Ascii),
        "matlab" => Some(DataFormat::Matlab),
        _ => None,
    };
    let dataset = data::load(&data_dir, format).map_err(|source| SmoothError::Data {
        path: data_dir.clone(),
        source: Box::new(source),
    })?;
    Ok(RunInput {
        dir: dir.to_path_buf(),
        cfg,
        summary,
        decisions,
        map,
        landmarks,
        trajectory,
        dataset,
    })
}

/// The laser frames of a replay and the odometry intervals before each.
#[derive(Clone, Debug, Default)]
pub struct Frames {
    pub times: Vec<f64>,
    /// `intervals[k]`: the controls and durations the filter predicted with between frame
    /// `k−1` (the start for `k = 0`) and frame `k`.
    pub intervals: Vec<Vec<(nalgebra::Vector2<f64>, f64)>>,
    /// Every GPS fix of the data.
    pub gps: Vec<GpsFix>,
}

/// The first `n` laser frames of `data` with the intervals the replay predicts over.
pub fn frames(data: &Dataset, n: usize) -> Frames {
    let mut f = Frames::default();
    let mut time: Option<f64> = None;
    let mut control = nalgebra::Vector2::zeros();
    let mut bucket = Vec::new();
    let mut advance = |t: f64, u: nalgebra::Vector2<f64>, bucket: &mut Vec<_>| {
        if let Some(t0) = time {
            if t - t0 > 0.0 {
                bucket.push((u, t - t0));
            }
        }
        time = Some(time.map_or(t, |t0: f64| t0.max(t)));
    };
    for e in &data.events {
        match e {
            Event::Odometry(o) => {
                advance(o.time, control, &mut bucket);
                control = nalgebra::Vector2::new(o.speed, o.steering);
            }
            Event::Laser(l) => {
                if f.times.len() < n {
                    advance(l.time, control, &mut bucket);
                    f.times.push(l.time);
                    f.intervals.push(std::mem::take(&mut bucket));
                }
            }
            Event::Gps(g) => f.gps.push(*g),
        }
    }
    f
}

/// The relative pose over `intervals` from the identity and the covariance of its
/// coordinates, both as the filter propagates them.
pub fn integrate(
    model: &dyn MotionModel,
    Q: &nalgebra::Matrix2<f64>,
    intervals: &[(nalgebra::Vector2<f64>, f64)],
) -> (Vector3<f64>, Matrix3<f64>) {
    let mut x = Vector3::zeros();
    let mut P = Matrix3::zeros();
    for (u, dt) in intervals {
        let (Fx, Fu) = model.jacobians(&x, u, *dt);
        x = model.predict(&x, u, *dt);
        P = Fx * P * Fx.transpose() + Fu * Q * Fu.transpose();
        P = (P + P.transpose()) * 0.5;
    }
    (x, P)
}

/// A graph built from a run, with what ties it to the run's files.
#[derive(Clone, Debug)]
pub struct RunGraph {
    pub graph: Graph,
    /// Per pose: the laser frame's time, less [`BuildOptions::laser_delay_s`].
    pub frame_times: Vec<f64>,
    /// Per pose: the laser frame's time in the run (where its filter pose is).
    pub run_times: Vec<f64>,
    /// Per landmark: its id in the run (`map.csv`, `decisions.csv`).
    pub landmark_ids: Vec<u64>,
    /// Per range-bearing factor: the row of `decisions.csv` (0-based, line = row + 2).
    pub factor_rows: Vec<usize>,
    /// Every GPS fix of the data.
    pub gps: Vec<GpsFix>,
}

/// Builds the graph of a run (see the module docs).
pub fn build(run: &RunInput, opts: &BuildOptions) -> Result<RunGraph> {
    let n = run.summary.scans;
    let fr = frames(&run.dataset.with_laser_delay(run.cfg.sensor.laser_delay_s), n);
    if fr.times.len() != n {
        bail!(
            "{}: the run has {n} laser frames but the data ({}) has {}: not the data it replayed",
            run.dir.join(runio::SUMMARY).display(),
            run.dataset.dir.display(),
            fr.times.len()
        );
    }
    let ekf_poses = filter_poses(run, &fr.times)?;
    let lm = landmark_factors(run, opts, &fr.times, &ekf_poses)?;
    let (between, frame_times) = if opts.laser_delay_s == 0.0 {
        (odometry_factors(run, opts, &fr)?, fr.times.clone())
    } else {
        odometry_at_delay(run, opts, opts.laser_delay_s)?
    };
    let (fixed, priors) = start(opts, &ekf_poses);
    Ok(RunGraph {
        graph: Graph {
            poses: ekf_poses,
            landmarks: lm.values,
            fixed,
            between,
            priors,
            range_bearing: lm.factors,
            bearing_offset: run.cfg.sensor_model().convention.offset() + opts.bearing_bias_deg.to_radians(),
            kernel: opts.kernel,
        },
        frame_times,
        run_times: fr.times,
        landmark_ids: lm.ids,
        factor_rows: lm.rows,
        gps: fr.gps,
    })
}

/// The odometry factors and the poses' times with the scans taken `delay` (s) before the
/// run's frame times: the data's frames at the run's own `[sensor] laser_delay_s` plus
/// `delay` ([`Dataset::with_laser_delay`]), the odometry integrated between them (the
/// same controls, split at the moved times). A delay that leaves fewer frames than the
/// run's is an error.
pub fn odometry_at_delay(
    run: &RunInput,
    opts: &BuildOptions,
    delay: f64,
) -> Result<(Vec<Between>, Vec<f64>)> {
    let n = run.summary.scans;
    let fr = frames(
        &run.dataset.with_laser_delay(run.cfg.sensor.laser_delay_s + delay),
        n,
    );
    if fr.times.len() != n {
        bail!(
            "{}: a laser delay of {delay} s leaves {} of the run's {n} laser frames",
            run.dataset.dir.display(),
            fr.times.len()
        );
    }
    Ok((odometry_factors(run, opts, &fr)?, fr.times))
}

/// The filter's pose after each laser frame at `times`: the last trajectory row at the
/// frame's time.
fn filter_poses(run: &RunInput, times: &[f64]) -> Result<Vec<Vector3<f64>>> {
    let n = times.len();
    let mut ekf_poses = Vec::with_capacity(n);
    let rows = &run.trajectory;
    let mut k = 0;
    for (r, row) in rows.iter().enumerate() {
        if k < n && row.time == times[k] && rows.get(r + 1).is_none_or(|next| next.time != row.time) {
            ekf_poses.push(Vector3::new(row.x, row.y, row.phi));
            k += 1;
        }
    }
    if ekf_poses.len() != n {
        bail!(
            "{}: holds poses at {} of the run's {n} laser frames",
            run.dir.join(runio::TRAJECTORY).display(),
            ekf_poses.len()
        );
    }
    Ok(ekf_poses)
}

/// The relative-pose factor between each two consecutive laser frames of `fr`: the
/// odometry integrated over the interval, its covariance with the floor added.
fn odometry_factors(run: &RunInput, opts: &BuildOptions, fr: &Frames) -> Result<Vec<Between>> {
    let n = fr.times.len();
    let model = &run.cfg.vehicle as &dyn MotionModel;
    let Q = run.cfg.noise.Q();
    let floor = Matrix3::from_diagonal(&Vector3::from(opts.odometry_floor.map(|s| s * s)));
    let mut between = Vec::with_capacity(n.saturating_sub(1));
    for k in 1..n {
        let (z, P) = integrate(model, &Q, &fr.intervals[k]);
        let T = se2::unrotate3(z.z);
        let cov = T * P * T.transpose() + floor;
        let information = cov
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                SmoothError::Invalid(format!("odometry between laser frames {} and {k}: covariance {cov} is singular (raise the odometry floor)", k - 1))
            })?;
        between.push(Between {
            i: k - 1,
            j: k,
            z,
            information: (information + information.transpose()) * 0.5,
        });
    }
    Ok(between)
}

/// The landmarks of a run and their range-bearing factors.
struct LandmarkFactors {
    /// Per landmark: its id in the run, and its initial value.
    ids: Vec<u64>,
    values: Vec<Vector2<f64>>,
    factors: Vec<RangeBearing>,
    /// Per factor: its row of `decisions.csv`.
    rows: Vec<usize>,
}

/// A landmark per `new` decision of the run and a range-bearing factor per `new` or
/// `matched` one, checked against the laser frames at `times` (the filter's poses there
/// are `ekf_poses`).
fn landmark_factors(
    run: &RunInput,
    opts: &BuildOptions,
    times: &[f64],
    ekf_poses: &[Vector3<f64>],
) -> Result<LandmarkFactors> {
    let dec_path = run.dir.join(runio::DECISIONS);
    let (sr, sb) = (
        run.cfg.noise.sigma_range,
        run.cfg.noise.sigma_bearing_deg.to_radians(),
    );
    let init = LandmarkInitial::new(run, opts, ekf_poses);
    let mut index: HashMap<u64, usize> = HashMap::new();
    let kept: Option<std::collections::HashSet<u64>> =
        (opts.landmarks == GraphLandmarks::Kept).then(|| run.map.iter().map(|m| m.id).collect());
    let mut lm = LandmarkFactors {
        ids: Vec::new(),
        values: Vec::new(),
        factors: Vec::new(),
        rows: Vec::new(),
    };
    for (row, d) in run.decisions.iter().enumerate() {
        let at = || format!("{}:{}", dec_path.display(), row + 2);
        check_decision(d, times, &at)?;
        let landmark = match d.decision {
            DecisionKind::Rejected | DecisionKind::Candidate => continue,
            DecisionKind::New | DecisionKind::Matched => d.landmark.ok_or_else(|| {
                SmoothError::Invalid(format!(
                    "{}: a `{}` decision without a landmark id",
                    at(),
                    d.decision
                ))
            })?,
        };
        if kept.as_ref().is_some_and(|k| !k.contains(&landmark)) {
            continue;
        }
        let l = match (d.decision, index.get(&landmark)) {
            (DecisionKind::New, Some(_)) => bail!("{}: landmark {landmark} is created a second time", at()),
            (DecisionKind::Matched, None) => bail!(
                "{}: matched to landmark {landmark}, which no earlier `new` decision created",
                at()
            ),
            (DecisionKind::Matched, Some(&l)) => l,
            _ => {
                let value = init.value(d, landmark, &at)?;
                index.insert(landmark, lm.values.len());
                lm.ids.push(landmark);
                lm.values.push(value);
                lm.values.len() - 1
            }
        };
        lm.factors.push(RangeBearing {
            pose: d.frame,
            landmark: l,
            range: d.range - opts.range_bias_m,
            bearing: d.bearing,
            sigma_range: sr,
            sigma_bearing: sb,
        });
        lm.rows.push(row);
    }
    // Map rows that no decision created: the files disagree.
    if let Some(m) = run.map.iter().find(|m| !index.contains_key(&m.id)) {
        bail!(
            "{}: landmark {} is in the map but no decision in {} created it",
            run.dir.join(runio::MAP).display(),
            m.id,
            dec_path.display()
        );
    }
    Ok(lm)
}

/// Checks decision `d` (at `at()`) against the run's laser frames at `times`: its frame,
/// its time and its measurement.
fn check_decision(d: &DecisionRow, times: &[f64], at: &dyn Fn() -> String) -> Result<()> {
    let n = times.len();
    if d.frame >= n {
        bail!("{}: frame {} is past the run's {n} laser frames", at(), d.frame);
    }
    if d.time != times[d.frame] {
        bail!(
            "{}: frame {} is at {} s in the data but {} s here: not the data the run replayed",
            at(),
            d.frame,
            times[d.frame],
            d.time
        );
    }
    if !(d.range.is_finite() && d.range > 0.0 && d.bearing.is_finite()) {
        bail!(
            "{}: range {} and bearing {}: expected finite numbers, range > 0",
            at(),
            d.range,
            d.bearing
        );
    }
    Ok(())
}

/// Where a new landmark's initial value comes from ([`BuildOptions::landmark_init`]).
struct LandmarkInitial<'r> {
    run: &'r RunInput,
    init: LandmarkInit,
    sensor: RangeBearingModel,
    ekf_poses: &'r [Vector3<f64>],
    by_id_map: HashMap<u64, &'r MapRow>,
    by_id_all: HashMap<u64, &'r LandmarkRow>,
}

impl<'r> LandmarkInitial<'r> {
    fn new(run: &'r RunInput, opts: &BuildOptions, ekf_poses: &'r [Vector3<f64>]) -> Self {
        LandmarkInitial {
            run,
            init: opts.landmark_init,
            sensor: run.cfg.sensor_model(),
            ekf_poses,
            by_id_map: run.map.iter().map(|m| (m.id, m)).collect(),
            by_id_all: run.landmarks.iter().flatten().map(|l| (l.id, l)).collect(),
        }
    }

    /// The initial value of `landmark`, created by decision `d` (at `at()`): the filter's
    /// estimate, or the measurement from the filter's pose at the frame.
    fn value(&self, d: &DecisionRow, landmark: u64, at: &dyn Fn() -> String) -> Result<Vector2<f64>> {
        let value = match self.init {
            LandmarkInit::Ekf => match (self.by_id_map.get(&landmark), self.by_id_all.get(&landmark)) {
                (Some(m), _) => Vector2::new(m.x, m.y),
                (None, Some(l)) => Vector2::new(l.x, l.y),
                (None, None) => bail!(
                    "{}: landmark {landmark} is in neither map.csv nor landmarks.csv{}: the run folder is incomplete (or smooth with --landmark-init measurement)",
                    at(),
                    if self.run.landmarks.is_none() { " (the folder has no landmarks.csv)" } else { "" }
                ),
            },
            LandmarkInit::Measurement => self
                .sensor
                .inverse(&self.ekf_poses[d.frame], &Vector2::new(d.range, d.bearing)),
        };
        if !value.iter().all(|v| v.is_finite()) {
            bail!("{}: landmark {landmark}: its estimate is not finite", at());
        }
        Ok(value)
    }
}

/// How the first pose is tied down ([`BuildOptions::start`]): held (the fixed flags of
/// the poses), or a prior at the filter's pose.
fn start(opts: &BuildOptions, ekf_poses: &[Vector3<f64>]) -> (Vec<bool>, Vec<Prior>) {
    let n = ekf_poses.len();
    let mut fixed = vec![false; n];
    let mut priors = Vec::new();
    if n > 0 {
        match opts.start {
            Start::Fixed => fixed[0] = true,
            Start::Prior => priors.push(Prior {
                i: 0,
                z: ekf_poses[0],
                information: Matrix3::from_diagonal(&Vector3::from(opts.prior_sigma.map(|s| 1.0 / (s * s)))),
            }),
        }
    }
    (fixed, priors)
}
