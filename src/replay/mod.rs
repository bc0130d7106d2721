//! The Victoria Park replay: EKF-SLAM over the merged event stream, prediction at every
//! odometry sample, association and update at every laser frame.
//!
//! The step at a laser frame reads like the paper: predict to the frame's time → select
//! the frame's measurements → associate (timed) → update with the pairings → add the new
//! landmarks (and, optionally, manage tentative ones).
//!
//! [`replay`] builds the method from its name; [`replay_with`] takes any [`Associator`]
//! (a method written outside this crate) and an [`Observer`] that sees every frame: the
//! predicted state before the association, and the outcome after the update.

mod error;
pub mod io;
pub mod montecarlo;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod retime;
mod rows;

pub use rows::{
    CounterStats, DecisionCounts, DecisionKind, DecisionRow, DivergenceSummary, GpsSummary, LandmarkRow,
    MapRow, PerturbationSummary, StepRow, Summary, TrajectoryRate, TrajectoryRow, WorkSummary,
};

pub use error::ReplayError;

use std::convert::Infallible;

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::assoc::{self, Association, Associator, Decision, Frame, Never};
use crate::clock::{Clock, Reading, Span};
use crate::config::Config;
use crate::data::perturb::{self, PerturbConfig, PerturbCounts};
use crate::data::{Dataset, Event, GpsFix, LaserFrame};
use crate::ekf::Ekf;
use crate::eval::gps::{self, GpsResidual};
use crate::eval::protocol;
use crate::eval::stats::TimeStats;
use crate::model::{RangeBearing, VictoriaPark};
use crate::slam::{landmark_covariance, Hooks, Params, RemovedLandmark, Slam, StepError};

/// Options of one replay that are not part of the filter's configuration.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// The time budget per step (ms): 214 ms, the laser period.
    pub budget_ms: f64,
    /// Check the covariance's health at every frame and stop at the first failure.
    pub check_health: bool,
    /// Keep every frame's association problem in the state form (JSON lines).
    pub dump_problems: bool,
    /// Stop after this many laser frames (`None`: the whole log).
    pub max_frames: Option<usize>,
    /// Which poses the result's trajectory keeps (the GPS evaluation uses every one).
    pub trajectory: TrajectoryRate,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            budget_ms: 214.0,
            check_health: false,
            dump_problems: false,
            max_frames: None,
            trajectory: TrajectoryRate::default(),
        }
    }
}

/// Everything a replay produces.
#[derive(Clone, Debug)]
pub struct ReplayResult {
    pub summary: Summary,
    pub steps: Vec<StepRow>,
    pub trajectory: Vec<TrajectoryRow>,
    pub map: Vec<MapRow>,
    pub gps_residuals: Vec<GpsResidual>,
    /// Per measurement of every frame, its decision (`decisions.csv`).
    pub decisions: Vec<DecisionRow>,
    /// Every landmark created, with when it was created and removed (`landmarks.csv`).
    pub landmarks: Vec<LandmarkRow>,
    /// The GPS fixes the evaluation used, as read (GPS frame), one per row of
    /// `gps_residuals`: outliers and fixes outside the trajectory's span removed.
    pub gps_fixes: Vec<GpsFix>,
    /// Per row of `gps_residuals`, the estimate's heading at the fix's time (rad),
    /// interpolated between odometry samples along the shorter arc as the positions are.
    pub gps_headings: Vec<f64>,
    /// One JSON problem per laser frame with measurements, when asked for.
    pub problems: Vec<String>,
}

/// What the replay shows an [`Observer`] after a laser frame's update.
pub struct FrameOutcome<'a> {
    /// 0-based laser frame.
    pub index: usize,
    /// Time of the frame in the log (s).
    pub time: f64,
    /// The frame's measurements inside the range limits, `[range, bearing]`.
    pub z: &'a [Vector2<f64>],
    /// Per measurement of `z`, whether it was injected (clutter, `[perturb]`).
    pub injected: &'a [bool],
    /// The associator's answer, at the predicted state.
    pub association: &'a Association,
    /// The frame's row of `steps.csv`.
    pub step: &'a StepRow,
    /// The filter after the update, the new landmarks and landmark management.
    pub ekf: &'a Ekf,
    /// The `id` (as in `map.csv`) of each landmark of `ekf`, in state order.
    pub landmark_ids: &'a [u64],
    /// Per measurement, the `id` of the landmark it was matched to or created as (`None`
    /// when rejected). The indices of [`Decision::Matched`] are those of the predicted
    /// state; landmark management may have removed landmarks since, so use these ids (and
    /// `landmark_ids`) to find a landmark in `ekf`.
    pub measurement_landmarks: &'a [Option<u64>],
    /// The landmarks landmark management removed after this frame.
    pub removed: &'a [RemovedLandmark],
    /// Per measurement, whether it went to a landmark candidate outside the filter
    /// (policy `existence`; empty otherwise).
    pub deferred: &'a [bool],
    /// The sensor model the frame was associated with (bearing convention, `R`, range).
    pub sensor: &'a RangeBearing,
}

/// Sees every laser frame of a replay. Every method has a default that does nothing.
pub trait Observer {
    /// Before the association of frame `index`, with the predicted state and the frame's
    /// measurements (what `--dump-problems` writes).
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        let _ = (index, time, frame);
    }
    /// After the frame's update.
    fn updated(&mut self, outcome: &FrameOutcome<'_>) {
        let _ = outcome;
    }
    /// Laser frames done, of the total to do.
    fn progress(&mut self, done: usize, total: usize) {
        let _ = (done, total);
    }
    /// Whether the replay may stop after this frame (e.g. the frame of interest is past).
    fn done(&self, index: usize) -> bool {
        let _ = index;
        false
    }
}

/// An observer that only reports progress.
pub struct Progress<F: FnMut(usize, usize)>(pub F);

impl<F: FnMut(usize, usize)> Observer for Progress<F> {
    fn progress(&mut self, done: usize, total: usize) {
        (self.0)(done, total)
    }
}

impl<O: Observer + ?Sized> Observer for &mut O {
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        (**self).predicted(index, time, frame);
    }
    fn updated(&mut self, outcome: &FrameOutcome<'_>) {
        (**self).updated(outcome);
    }
    fn progress(&mut self, done: usize, total: usize) {
        (**self).progress(done, total);
    }
    fn done(&self, index: usize) -> bool {
        (**self).done(index)
    }
}

/// Two observers, both shown every frame (`a` first); the replay may stop when either is
/// done.
impl<A: Observer, B: Observer> Observer for (A, B) {
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        self.0.predicted(index, time, frame);
        self.1.predicted(index, time, frame);
    }
    fn updated(&mut self, outcome: &FrameOutcome<'_>) {
        self.0.updated(outcome);
        self.1.updated(outcome);
    }
    fn progress(&mut self, done: usize, total: usize) {
        self.0.progress(done, total);
        self.1.progress(done, total);
    }
    fn done(&self, index: usize) -> bool {
        self.0.done(index) || self.1.done(index)
    }
}

/// An observer that may be absent (`None` sees nothing and is never done).
impl<O: Observer> Observer for Option<O> {
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        if let Some(o) = self {
            o.predicted(index, time, frame);
        }
    }
    fn updated(&mut self, outcome: &FrameOutcome<'_>) {
        if let Some(o) = self {
            o.updated(outcome);
        }
    }
    fn progress(&mut self, done: usize, total: usize) {
        if let Some(o) = self {
            o.progress(done, total);
        }
    }
    fn done(&self, index: usize) -> bool {
        self.as_ref().is_some_and(|o| o.done(index))
    }
}

/// Replays `data` with the method named `method` (a name of [`assoc::METHOD_NAMES`]) and
/// the configuration given. Progress is reported as (laser frames done, total) through
/// `progress`.
pub fn replay(
    data: &Dataset,
    method: &str,
    cfg: &Config,
    opts: &ReplayOptions,
    clock: &dyn Clock,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ReplayResult, ReplayError> {
    let associator = assoc::build(method, &cfg.assoc)?;
    let mut observer = Progress(progress);
    replay_with(data, cfg, associator.as_ref(), opts, clock, &mut observer)
}

/// Replays `data` with `associator` (any [`Associator`], e.g. one written outside this
/// crate): at every odometry sample, predict; at every laser frame, predict to the frame's
/// time → select the measurements → one [`Slam::step`] (associate, timed, with
/// `cfg.assoc.time_limit_ms` as an anytime limit → update → add new landmarks → manage
/// landmarks). `observer` sees every frame; the run's decisions, landmarks and problem
/// dumps are observers of the same kind. The run is named after [`Associator::name`].
pub fn replay_with(
    data: &Dataset,
    cfg: &Config,
    associator: &dyn Associator,
    opts: &ReplayOptions,
    clock: &dyn Clock,
    observer: &mut dyn Observer,
) -> Result<ReplayResult, ReplayError> {
    let delayed = data.with_laser_delay(cfg.sensor.laser_delay_s);
    let (perturbed, perturb_counts) = perturb::perturb(&delayed, &cfg.perturb);
    let data = &perturbed;
    let total_frames = data
        .events
        .iter()
        .filter(|e| matches!(e, Event::Laser(_)))
        .count();
    let total_frames = opts.max_frames.map_or(total_frames, |m| m.min(total_frames));
    let mut run = Run::new(cfg, opts, total_frames);
    let mut decisions = DecisionLog::default();
    let mut landmarks = LandmarkLog::default();
    let mut dump = opts.dump_problems.then(|| ProblemDump::new(&cfg.assoc));
    let mut observers = ((&mut decisions, &mut landmarks), (&mut dump, observer));
    // Each step's span opens with a `start` reading (wall, then CPU) right after the
    // previous one closed (CPU, then wall), so its CPU interval is nested in its wall one.
    let start = clock.start();
    let mut step_start = start;
    for event in &data.events {
        match event {
            Event::Odometry(o) => run.odometry(o.time, Vector2::new(o.speed, o.steering)),
            Event::Gps(g) => run.fixes.push(*g),
            Event::Laser(frame) => {
                if run.steps.len() >= total_frames {
                    break;
                }
                let k = run.laser(frame, associator, clock, &step_start, &mut observers)?;
                step_start = clock.start();
                observers.progress(run.steps.len(), total_frames);
                if observers.done(k) {
                    break;
                }
            }
        }
    }
    // The compressed EKF brings the whole map up to date for the outputs.
    run.slam.sync();
    let wall_s = clock.now().saturating_sub(start.wall).as_secs_f64();
    let mut landmark_rows = landmarks.rows;
    let map = map_rows(&run.slam);
    for m in &map {
        if let Some(r) = landmark_rows.get_mut(m.id as usize).filter(|r| r.id == m.id) {
            (r.x, r.y, r.sxx, r.sxy, r.syy) = (m.x, m.y, m.sxx, m.sxy, m.syy);
        }
    }
    let perturbation = cfg
        .perturb
        .is_active()
        .then(|| perturbation_summary(&cfg.perturb, perturb_counts, &decisions.rows, &map));
    let mut r = run.finish(
        data,
        associator.name(),
        clock,
        wall_s,
        map,
        decisions.rows,
        landmark_rows,
        dump,
    );
    r.summary.perturbation = perturbation;
    Ok(r)
}

/// What the perturbation injected and what became of it.
fn perturbation_summary(
    cfg: &PerturbConfig,
    counts: PerturbCounts,
    decisions: &[DecisionRow],
    map: &[MapRow],
) -> PerturbationSummary {
    let mut s = PerturbationSummary {
        seed: cfg.seed,
        outside_fov: counts.outside_fov,
        missed: counts.missed,
        injected: counts.injected,
        ..PerturbationSummary::default()
    };
    let in_map: std::collections::HashSet<u64> = map.iter().map(|m| m.id).collect();
    for d in decisions.iter().filter(|d| d.injected) {
        s.clutter_used += 1;
        match d.decision {
            DecisionKind::Matched => s.clutter_matched += 1,
            DecisionKind::New => {
                s.clutter_new += 1;
                s.clutter_in_map += usize::from(d.landmark.is_some_and(|id| in_map.contains(&id)));
            }
            DecisionKind::Rejected | DecisionKind::Candidate => s.clutter_rejected += 1,
        }
    }
    s
}

/// The filter's parameters from a replay configuration: the Victoria Park vehicle model,
/// the configured noise and sensor, an exactly known start (the map frame is the start
/// pose), the configured anytime limit and landmark management.
pub fn slam_params(cfg: &Config, check_health: bool) -> Params<VictoriaPark> {
    Params {
        model: cfg.vehicle,
        Q: cfg.noise.Q(),
        sensor: cfg.sensor_model(),
        P0: Matrix3::zeros(),
        time_limit: cfg
            .assoc
            .time_limit_ms
            .map(|ms| std::time::Duration::from_secs_f64(ms / 1e3)),
        update_gate: cfg.assoc.update_gate_nis(),
        landmarks: cfg.landmarks.clone(),
        min_range: cfg.sensor.min_range,
        check_health,
        divergence: cfg.divergence.clone(),
        ekf: cfg.ekf,
    }
}

/// A replay in progress: the filter, its time and control, and the per-frame records.
struct Run<'a> {
    cfg: &'a Config,
    opts: &'a ReplayOptions,
    slam: Slam<VictoriaPark>,
    /// The filter's time (`None` before the first event) and the control held since.
    time: Option<f64>,
    control: Vector2<f64>,
    steps: Vec<StepRow>,
    trajectory: Vec<TrajectoryRow>,
    /// The rows of `trajectory` after a laser frame's update.
    laser_rows: Vec<usize>,
    /// `(time, x, y)` after each laser frame's update.
    frame_poses: Vec<(f64, f64, f64)>,
    fixes: Vec<GpsFix>,
    counts: DecisionCounts,
    n_odometry: usize,
    n_detections: usize,
    removed: usize,
}

impl<'a> Run<'a> {
    fn new(cfg: &'a Config, opts: &'a ReplayOptions, total_frames: usize) -> Self {
        Run {
            cfg,
            opts,
            slam: Slam::new(slam_params(cfg, opts.check_health), Vector3::zeros()),
            time: None,
            control: Vector2::zeros(),
            steps: Vec::with_capacity(total_frames),
            trajectory: Vec::new(),
            laser_rows: Vec::with_capacity(total_frames),
            frame_poses: Vec::with_capacity(total_frames),
            fixes: Vec::new(),
            counts: DecisionCounts::default(),
            n_odometry: 0,
            n_detections: 0,
            removed: 0,
        }
    }

    /// Predicts from the filter's time to `t` with the last control (zero-order hold).
    fn predict_to(&mut self, t: f64) {
        if let Some(t0) = self.time {
            let dt = t - t0;
            if dt > 0.0 {
                self.slam.predict(&self.control, dt);
            }
        }
        self.time = Some(self.time.map_or(t, |t0| t0.max(t)));
    }

    /// An odometry sample: predict to its time, then hold its control.
    fn odometry(&mut self, time: f64, control: Vector2<f64>) {
        self.predict_to(time);
        self.control = control;
        self.n_odometry += 1;
        self.trajectory.push(trajectory_row(self.slam.ekf(), time));
    }

    /// The frame's usable measurements `[range, bearing]` (the sensor's calibration taken
    /// off, then inside the range limits), and whether each was injected.
    fn measurements(&self, frame: &LaserFrame) -> (Vec<Vector2<f64>>, Vec<bool>) {
        let s = &self.cfg.sensor;
        let (lo, hi) = (s.min_range, s.max_range);
        let bearing_bias = s.bearing_bias_deg.to_radians();
        frame
            .detections
            .iter()
            .enumerate()
            .map(|(i, d)| {
                (
                    Vector2::new(d.range - s.range_bias_m, d.bearing - bearing_bias),
                    i,
                )
            })
            .filter(|(z, _)| z.x >= lo && z.x <= hi)
            .map(|(z, i)| (z, frame.is_injected(i)))
            .unzip()
    }

    /// A laser frame: predict to its time, one SLAM step, its records. Returns the
    /// frame's index.
    fn laser(
        &mut self,
        frame: &LaserFrame,
        associator: &dyn Associator,
        clock: &dyn Clock,
        step_start: &Reading,
        observer: &mut dyn Observer,
    ) -> Result<usize, ReplayError> {
        let k = self.steps.len();
        let t = frame.time;
        self.predict_to(t);
        let (z, injected) = self.measurements(frame);
        self.n_detections += frame.detections.len();
        let mut hooks = Predicted {
            observer: &mut *observer,
            index: k,
            time: t,
        };
        let out = self
            .slam
            .step(&z, associator, clock, &Never, &mut hooks)
            .map_err(|e| match e {
                StepError::Assoc(source) => ReplayError::Assoc {
                    frame: k,
                    time: t,
                    source,
                },
                StepError::Answer(message) => ReplayError::Answer {
                    name: associator.name().to_string(),
                    frame: k,
                    message,
                },
                StepError::Ekf(source) => ReplayError::Update {
                    frame: k,
                    time: t,
                    source,
                },
                StepError::Health(source) => ReplayError::Health {
                    frame: k,
                    time: t,
                    source,
                },
                StepError::Hook(never) => match never {},
            })?;
        let a = &out.association;
        let c = DecisionCounts::of(&a.decisions);
        self.counts.add(&c);
        self.removed += out.removed.len();
        let mut row = step_row(
            t,
            &z,
            a,
            &c,
            self.slam.ekf().n_landmarks(),
            out.update_n,
            &out.assoc,
            &step_start.to(&out.end),
        );
        row.divergence_alarm = out.alarm;
        row.global_update = out.global_update;
        row.gate_rejected = out.gate_rejected;
        observer.updated(&FrameOutcome {
            index: k,
            time: t,
            z: &z,
            injected: &injected,
            association: a,
            step: &row,
            ekf: self.slam.ekf(),
            landmark_ids: self.slam.ids(),
            measurement_landmarks: &out.measurement_ids,
            removed: &out.removed,
            deferred: &out.deferred,
            sensor: self.slam.sensor(),
        });
        self.steps.push(row);
        let pose = self.slam.ekf().pose();
        self.frame_poses.push((t, pose.x, pose.y));
        self.laser_rows.push(self.trajectory.len());
        self.trajectory.push(trajectory_row(self.slam.ekf(), t));
        Ok(k)
    }

    /// The result: the GPS evaluation and the summary over the records.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        self,
        data: &Dataset,
        name: &str,
        clock: &dyn Clock,
        wall_s: f64,
        map: Vec<MapRow>,
        decisions: Vec<DecisionRow>,
        landmarks: Vec<LandmarkRow>,
        dump: Option<ProblemDump>,
    ) -> ReplayResult {
        let traj_xy: Vec<(f64, f64, f64)> = self.trajectory.iter().map(|r| (r.time, r.x, r.y)).collect();
        let (gps_error_m, gps_residuals, gps_fixes) =
            match gps::evaluate(&traj_xy, &self.fixes, &self.cfg.gps) {
                Ok(e) => (Some(e.errors), e.residuals, e.fixes),
                Err(_) => (None, Vec::new(), Vec::new()),
            };
        let gps_headings = {
            let traj: Vec<(f64, f64, f64, f64)> = self
                .trajectory
                .iter()
                .map(|r| (r.time, r.x, r.y, r.phi))
                .collect();
            // Every residual's time lies inside the trajectory's span.
            gps_residuals
                .iter()
                .map(|r| gps::interpolate_pose(&traj, r.time).map_or(f64::NAN, |p| p[2]))
                .collect()
        };
        let path = protocol::Path {
            trajectory: &traj_xy,
            frames: &self.frame_poses,
        };
        let evaluations = protocol::evaluations(
            &path,
            &self.fixes,
            data.format,
            &self.cfg.evaluation,
            &self.cfg.gps,
        );
        let steps = &self.steps;
        let budget_ms = self.opts.budget_ms;
        let assoc_ms: Vec<f64> = steps.iter().map(|s| s.assoc_ms).collect();
        let step_ms: Vec<f64> = steps.iter().map(|s| s.step_ms).collect();
        let cpu_stats = |f: fn(&StepRow) -> Option<f64>| -> Option<TimeStats> {
            let v: Option<Vec<f64>> = steps.iter().map(f).collect();
            v.filter(|_| clock.measures_cpu()).map(|v| TimeStats::of(&v))
        };
        let count_flag = |f: fn(&StepRow) -> Option<bool>| -> Option<usize> {
            clock
                .measures_cpu()
                .then(|| steps.iter().filter(|s| f(s) == Some(true)).count())
        };
        let counts = &self.counts;
        let summary = Summary {
            assoc: name.to_string(),
            data_format: serde_json::to_value(data.format)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            data_dir: None,
            scans: steps.len(),
            odometry: self.n_odometry,
            gps: self.fixes.len(),
            detections: self.n_detections,
            measurements_used: counts.total(),
            landmarks: self.slam.ekf().n_landmarks(),
            landmarks_removed: self.removed,
            matched: counts.matched,
            new: counts.new,
            rejected: counts.rejected,
            gps_error_m: gps_error_m.map(GpsSummary::from),
            evaluations,
            divergence: {
                let d = self.slam.divergence();
                DivergenceSummary {
                    alarmed: d.alarmed(),
                    onset_time: d.onset_frame.and_then(|k| steps.get(k)).map(|s| s.time),
                    report: d,
                }
            },
            perturbation: None,
            assoc_ms: TimeStats::of(&assoc_ms),
            step_ms: TimeStats::of(&step_ms),
            assoc_cpu_ms: cpu_stats(|s| s.assoc_cpu_ms),
            step_cpu_ms: cpu_stats(|s| s.step_cpu_ms),
            preempted_steps: count_flag(|s| s.preempted),
            assoc_preempted_steps: count_flag(|s| s.assoc_preempted),
            search_stopped_steps: steps.iter().filter(|s| s.search_stopped).count(),
            work: WorkSummary::of(steps),
            budget_ms,
            over_budget_steps: assoc_ms.iter().filter(|t| **t > budget_ms).count(),
            over_budget_steps_step: step_ms.iter().filter(|t| **t > budget_ms).count(),
            wall_s,
            version: env!("CARGO_PKG_VERSION").to_string(),
            trajectory_rate: self.opts.trajectory,
            // Filled in from the final map by the caller that has the satellite image.
            canopy_share: None,
            canopy_share_random: None,
        };
        let trajectory = match self.opts.trajectory {
            TrajectoryRate::Odometry => self.trajectory,
            TrajectoryRate::Laser => {
                let mut keep = vec![false; self.trajectory.len()];
                if let Some(first) = keep.first_mut() {
                    *first = true;
                }
                for &r in &self.laser_rows {
                    keep[r] = true;
                }
                let mut rows = self.trajectory;
                let mut k = keep.iter();
                rows.retain(|_| *k.next().expect("one flag per row"));
                // The start row and the first frame's row may share a time.
                rows.dedup_by(|later, earlier| {
                    let same = later.time == earlier.time;
                    if same {
                        std::mem::swap(later, earlier);
                    }
                    same
                });
                rows
            }
        };
        ReplayResult {
            summary,
            steps: self.steps,
            trajectory,
            map,
            gps_residuals,
            decisions,
            landmarks,
            gps_fixes,
            gps_headings,
            problems: dump.map(|d| d.problems).unwrap_or_default(),
        }
    }
}

/// The step's hooks in a replay: the observer sees the predicted state.
struct Predicted<'o> {
    observer: &'o mut dyn Observer,
    index: usize,
    time: f64,
}

impl Hooks for Predicted<'_> {
    type Error = Infallible;
    fn predicted(&mut self, frame: &Frame<'_>) -> Result<(), Infallible> {
        self.observer.predicted(self.index, self.time, frame);
        Ok(())
    }
}

/// `decisions.csv`: per measurement of every frame, its decision.
#[derive(Default)]
struct DecisionLog {
    rows: Vec<DecisionRow>,
}

impl Observer for DecisionLog {
    fn updated(&mut self, o: &FrameOutcome<'_>) {
        let a = o.association;
        for (i, ((zi, d), id)) in
            o.z.iter()
                .zip(&a.decisions)
                .zip(o.measurement_landmarks)
                .enumerate()
        {
            let nis = a.diag.individual_nis.get(i).copied().filter(|v| v.is_finite());
            self.rows.push(DecisionRow {
                frame: o.index,
                time: o.time,
                measurement: i,
                range: zi.x,
                bearing: zi.y,
                decision: if o.deferred.get(i).copied().unwrap_or(false) {
                    DecisionKind::Candidate
                } else {
                    DecisionKind::of(d)
                },
                landmark: *id,
                nis,
                injected: o.injected.get(i).copied().unwrap_or(false),
            });
        }
    }
}

/// `landmarks.csv`: every landmark created, when, and when it was removed. The final
/// map's estimates are filled in at the end of the run.
#[derive(Default)]
struct LandmarkLog {
    rows: Vec<LandmarkRow>,
}

impl Observer for LandmarkLog {
    fn updated(&mut self, o: &FrameOutcome<'_>) {
        for (d, id) in o.association.decisions.iter().zip(o.measurement_landmarks) {
            if let (Decision::New, Some(id)) = (d, id) {
                self.rows.push(LandmarkRow {
                    id: *id,
                    created_frame: o.index,
                    created_time: o.time,
                    removed_frame: None,
                    removed_time: None,
                    x: f64::NAN,
                    y: f64::NAN,
                    sxx: f64::NAN,
                    sxy: f64::NAN,
                    syy: f64::NAN,
                });
            }
        }
        for g in o.removed {
            // Ids are given out in creation order from 0: row `id` is landmark `id`.
            if let Some(r) = self.rows.get_mut(g.id as usize).filter(|r| r.id == g.id) {
                let ([x, y], [sxx, sxy, syy]) = (g.position, g.covariance);
                *r = LandmarkRow {
                    removed_frame: Some(o.index),
                    removed_time: Some(o.time),
                    x,
                    y,
                    sxx,
                    sxy,
                    syy,
                    ..r.clone()
                };
            }
        }
    }
}

/// `--dump-problems`: every frame's association problem with measurements, in the state
/// form (JSON lines).
struct ProblemDump {
    cfg: crate::assoc::AssocConfig,
    problems: Vec<String>,
}

impl ProblemDump {
    fn new(cfg: &crate::assoc::AssocConfig) -> Self {
        ProblemDump {
            cfg: cfg.clone(),
            problems: Vec::new(),
        }
    }
}

impl Observer for ProblemDump {
    fn predicted(&mut self, _index: usize, _time: f64, frame: &Frame<'_>) {
        if !frame.z.is_empty() {
            self.problems
                .push(assoc::problem::frame_to_json(frame, Some(&self.cfg)).to_string());
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn step_row(
    time: f64,
    z: &[Vector2<f64>],
    a: &Association,
    c: &DecisionCounts,
    map_features: usize,
    update_n: usize,
    assoc: &Span,
    step: &Span,
) -> StepRow {
    let w = &a.diag.work;
    StepRow {
        time,
        measurements: z.len(),
        map_features,
        local_features: a.diag.local_features,
        groups: a.diag.groups,
        matched: c.matched,
        new: c.new,
        rejected: c.rejected,
        assoc_ms: assoc.wall_ms(),
        step_ms: step.wall_ms(),
        assoc_cpu_ms: assoc.cpu_ms(),
        step_cpu_ms: step.cpu_ms(),
        assoc_ctx_switches: assoc.switches,
        ctx_switches: step.switches,
        assoc_preempted: assoc.cpu.map(|_| assoc.preempted()),
        preempted: step.cpu.map(|_| step.preempted()),
        search_stopped: a.diag.search_stopped,
        gating_tests: w.gating_tests,
        nodes: a.diag.nodes,
        tree_nodes: w.tree_nodes,
        cdt_transforms: w.cdt_transforms,
        cdt_dim_sum: w.cdt_dim_sum,
        cdt_dim_max: w.cdt_dim_max,
        update_k: c.matched,
        update_n,
        divergence_alarm: false,
        global_update: false,
        gate_rejected: 0,
    }
}

fn map_rows(slam: &Slam<VictoriaPark>) -> Vec<MapRow> {
    let ekf = slam.ekf();
    let P = ekf.P();
    slam.tracks()
        .iter()
        .zip(slam.ids())
        .enumerate()
        .map(|(j, (t, &id))| {
            let m = ekf.landmark(j);
            let [sxx, sxy, syy] = landmark_covariance(&P, j);
            MapRow {
                id,
                x: m.x,
                y: m.y,
                sxx,
                sxy,
                syy,
                observed: t.hits + 1,
                tentative: t.tentative,
            }
        })
        .collect()
}

/// The filter's pose and its covariance at `time`.
fn trajectory_row(ekf: &Ekf, time: f64) -> TrajectoryRow {
    let p = ekf.pose();
    let P = ekf.P();
    TrajectoryRow {
        time,
        x: p.x,
        y: p.y,
        phi: p.z,
        p_xx: P[(0, 0)],
        p_xy: P[(0, 1)],
        p_xphi: P[(0, 2)],
        p_yy: P[(1, 1)],
        p_yphi: P[(1, 2)],
        p_phiphi: P[(2, 2)],
    }
}
