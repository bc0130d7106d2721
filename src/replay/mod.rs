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

pub mod io;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod retime;
mod rows;

pub use rows::{
    CounterStats, DecisionCounts, DecisionRow, GpsSummary, LandmarkRow, MapRow, StepRow, Summary,
    TrajectoryRow, WorkSummary,
};

use anyhow::{anyhow, Context, Result};
use nalgebra::{Matrix3, Vector2, Vector3};

use crate::assoc::{self, Association, Associator, Decision, Frame};
use crate::clock::{Clock, Span};
use crate::config::Config;
use crate::data::{Dataset, Event, GpsFix, LaserFrame};
use crate::ekf::Ekf;
use crate::eval::gps::{self, GpsResidual};
use crate::eval::stats::TimeStats;
use crate::landmarks::{self, Manager};
use crate::model::{MotionModel, RangeBearing};

/// Options of one replay that are not part of the filter's configuration.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// The association method (a name of [`assoc::METHOD_NAMES`]); [`replay_with`] reports
    /// the associator's own name instead.
    pub assoc: String,
    /// The time budget per step (ms): 214 ms, the laser period.
    pub budget_ms: f64,
    /// Check the covariance's health at every frame and stop at the first failure.
    pub check_health: bool,
    /// Keep every frame's association problem in the state form (JSON lines).
    pub dump_problems: bool,
    /// Stop after this many laser frames (`None`: the whole log).
    pub max_frames: Option<usize>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            assoc: "ocdjcbb".into(),
            budget_ms: 214.0,
            check_health: false,
            dump_problems: false,
            max_frames: None,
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

/// The replay's filter and the bookkeeping around it.
struct Slam<'a> {
    cfg: &'a Config,
    sensor: RangeBearing,
    Q: nalgebra::Matrix2<f64>,
    ekf: Ekf,
    time: Option<f64>,
    control: Vector2<f64>,
    /// Landmark management: a track per feature, in state order.
    manager: Manager,
    /// The `id` of each feature, in state order.
    ids: Vec<u64>,
    next_id: u64,
}

impl<'a> Slam<'a> {
    fn new(cfg: &'a Config) -> Self {
        Slam {
            cfg,
            sensor: cfg.sensor_model(),
            Q: cfg.noise.Q(),
            ekf: Ekf::new(Vector3::zeros(), Matrix3::zeros()),
            time: None,
            control: Vector2::zeros(),
            manager: Manager::new(&cfg.landmarks),
            ids: Vec::new(),
            next_id: 0,
        }
    }

    /// Predicts from the filter's time to `t` with the last control (zero-order hold).
    fn predict_to(&mut self, t: f64) {
        if let Some(t0) = self.time {
            let dt = t - t0;
            if dt > 0.0 {
                self.ekf
                    .predict(&self.cfg.vehicle as &dyn MotionModel, &self.control, &self.Q, dt);
            }
        }
        self.time = Some(self.time.map_or(t, |t0| t0.max(t)));
    }

    /// The frame's usable measurements `[range, bearing]` (inside the range limits).
    fn measurements(&self, frame: &LaserFrame) -> Vec<Vector2<f64>> {
        let (lo, hi) = (self.cfg.sensor.min_range, self.cfg.sensor.max_range);
        frame
            .detections
            .iter()
            .filter(|d| d.range >= lo && d.range <= hi)
            .map(|d| Vector2::new(d.range, d.bearing))
            .collect()
    }

    /// Applies the decisions: one batch update with the pairings, then the new landmarks.
    /// Returns, per measurement, the id of the landmark it was matched to or created.
    fn apply(&mut self, z: &[Vector2<f64>], decisions: &[Decision]) -> Result<Vec<Option<u64>>> {
        let pairs: Vec<(usize, Vector2<f64>)> = decisions
            .iter()
            .zip(z)
            .filter_map(|(d, zi)| match d {
                Decision::Matched(j) => Some((*j, *zi)),
                _ => None,
            })
            .collect();
        let mut ids: Vec<Option<u64>> = decisions
            .iter()
            .map(|d| match d {
                Decision::Matched(j) => self.ids.get(*j).copied(),
                _ => None,
            })
            .collect();
        if !pairs.is_empty() {
            self.ekf
                .update(&self.sensor, &pairs)
                .map_err(|e| anyhow!("{e}"))?;
        }
        for ((d, zi), id) in decisions.iter().zip(z).zip(ids.iter_mut()) {
            if *d == Decision::New {
                self.ekf.augment(&self.sensor, zi);
                self.ids.push(self.next_id);
                *id = Some(self.next_id);
                self.next_id += 1;
            }
        }
        Ok(ids)
    }

    /// Landmark management after frame `index` with `decisions`: removes the features the
    /// policy gives up (module [`crate::landmarks`]). Returns the removed ones' ids and
    /// estimates `[x, y, σxx, σxy, σyy]`.
    fn manage_landmarks(
        &mut self,
        index: usize,
        decisions: &[Decision],
        z: &[Vector2<f64>],
    ) -> Vec<(u64, [f64; 5])> {
        let missed = if self.manager.policy() == landmarks::Policy::None {
            Vec::new()
        } else {
            let old = self.manager.tracks().len();
            let frame = self.ekf.frame(z, &self.sensor);
            landmarks::missed(
                &frame,
                decisions,
                old,
                self.cfg.sensor.min_range,
                &self.cfg.landmarks,
            )
        };
        let remove = self
            .manager
            .frame(index, decisions, |j| missed.get(j).copied().unwrap_or(false));
        let P = self.ekf.P();
        let gone = remove
            .iter()
            .map(|&j| {
                let (m, k) = (self.ekf.landmark(j), 3 + 2 * j);
                (
                    self.ids[j],
                    [m.x, m.y, P[(k, k)], P[(k, k + 1)], P[(k + 1, k + 1)]],
                )
            })
            .collect();
        self.ekf.remove_landmarks(&remove);
        for &j in remove.iter().rev() {
            self.ids.remove(j);
        }
        gone
    }

    fn trajectory_row(&self, time: f64) -> TrajectoryRow {
        let p = self.ekf.pose();
        let P = self.ekf.P();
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
}

/// Replays `data` with the method named `opts.assoc` and the configuration given. Progress
/// is reported as (laser frames done, total) through `progress`.
pub fn replay(
    data: &Dataset,
    cfg: &Config,
    opts: &ReplayOptions,
    clock: &dyn Clock,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ReplayResult> {
    let associator = assoc::build(&opts.assoc, &cfg.assoc)?;
    let mut observer = Progress(progress);
    replay_with(data, cfg, associator.as_ref(), opts, clock, &mut observer)
}

/// Replays `data` with `associator` (any [`Associator`], e.g. one written outside this
/// crate): at every laser frame, predict to the frame's time → select the measurements →
/// associate (timed; with `cfg.assoc.time_budget_ms` as an anytime budget) → update → add
/// new landmarks → manage landmarks. `observer` sees every frame. `opts.assoc` is ignored:
/// the run is named after [`Associator::name`].
pub fn replay_with(
    data: &Dataset,
    cfg: &Config,
    associator: &dyn Associator,
    opts: &ReplayOptions,
    clock: &dyn Clock,
    observer: &mut dyn Observer,
) -> Result<ReplayResult> {
    let total_frames = data
        .events
        .iter()
        .filter(|e| matches!(e, Event::Laser(_)))
        .count();
    let total_frames = opts.max_frames.map_or(total_frames, |m| m.min(total_frames));
    let budget = cfg
        .assoc
        .time_budget_ms
        .map(|ms| std::time::Duration::from_secs_f64(ms / 1e3));
    let mut slam = Slam::new(cfg);
    let mut steps = Vec::with_capacity(total_frames);
    let mut decision_rows = Vec::new();
    let mut landmark_rows: Vec<LandmarkRow> = Vec::new();
    let mut trajectory = Vec::with_capacity(data.events.len());
    let mut fixes: Vec<GpsFix> = Vec::new();
    let mut problems = Vec::new();
    let mut counts = DecisionCounts::default();
    let (mut n_odometry, mut n_detections, mut removed) = (0usize, 0usize, 0usize);
    // Each step's span opens with a `start` reading (wall, then CPU) right after the
    // previous one closed (CPU, then wall), so its CPU interval is nested in its wall one.
    let start = clock.start();
    let mut step_start = start;

    for event in &data.events {
        match event {
            Event::Odometry(o) => {
                slam.predict_to(o.time);
                slam.control = Vector2::new(o.speed, o.steering);
                n_odometry += 1;
                trajectory.push(slam.trajectory_row(o.time));
            }
            Event::Gps(g) => fixes.push(*g),
            Event::Laser(frame) => {
                if steps.len() >= total_frames {
                    break;
                }
                let k = steps.len();
                slam.predict_to(frame.time);
                let z = slam.measurements(frame);
                n_detections += frame.detections.len();
                let problem = slam.ekf.frame(&z, &slam.sensor);
                if opts.dump_problems && !z.is_empty() {
                    problems.push(assoc::problem::frame_to_json(&problem, Some(&cfg.assoc)).to_string());
                }
                observer.predicted(k, frame.time, &problem);
                let a0 = clock.start();
                let a = match budget {
                    Some(b) => {
                        let over = || clock.now().saturating_sub(a0.wall) > b;
                        associator.associate_until(&problem, &over)
                    }
                    None => associator.associate(&problem),
                }
                .with_context(|| {
                    format!("association failed at laser frame {k} (t = {:.3} s)", frame.time)
                })?;
                let a1 = clock.stop();
                check_answer(&a, z.len(), slam.ekf.n_landmarks())
                    .with_context(|| format!("associator `{}` at laser frame {k}", associator.name()))?;
                let update_n = slam.ekf.n_landmarks();
                let ids = slam
                    .apply(&z, &a.decisions)
                    .with_context(|| format!("update failed at laser frame {k} (t = {:.3} s)", frame.time))?;
                for (d, id) in a.decisions.iter().zip(&ids) {
                    if let (Decision::New, Some(id)) = (d, id) {
                        landmark_rows.push(LandmarkRow {
                            id: *id,
                            created_frame: k,
                            created_time: frame.time,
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
                let gone = slam.manage_landmarks(k, &a.decisions, &z);
                removed += gone.len();
                for (id, [x, y, sxx, sxy, syy]) in gone {
                    // Ids are given out in creation order from 0: row `id` is landmark `id`.
                    if let Some(r) = landmark_rows.get_mut(id as usize).filter(|r| r.id == id) {
                        *r = LandmarkRow {
                            removed_frame: Some(k),
                            removed_time: Some(frame.time),
                            x,
                            y,
                            sxx,
                            sxy,
                            syy,
                            ..r.clone()
                        };
                    }
                }
                if opts.check_health {
                    slam.ekf.check_health(1e-9).map_err(|e| {
                        anyhow!(
                            "health check failed at laser frame {k} (t = {:.3} s): {e}",
                            frame.time
                        )
                    })?;
                }
                let step_end = clock.stop();
                let c = DecisionCounts::of(&a.decisions);
                counts.add(&c);
                let row = step_row(
                    frame.time,
                    &z,
                    &a,
                    &c,
                    slam.ekf.n_landmarks(),
                    update_n,
                    &a0.to(&a1),
                    &step_start.to(&step_end),
                );
                for (i, ((zi, d), id)) in z.iter().zip(&a.decisions).zip(&ids).enumerate() {
                    let nis = a.diag.individual_nis.get(i).copied().filter(|v| v.is_finite());
                    decision_rows.push(DecisionRow {
                        frame: k,
                        time: frame.time,
                        measurement: i,
                        range: zi.x,
                        bearing: zi.y,
                        decision: decision_name(d).to_string(),
                        landmark: *id,
                        nis,
                    });
                }
                observer.updated(&FrameOutcome {
                    index: k,
                    time: frame.time,
                    z: &z,
                    association: &a,
                    step: &row,
                    ekf: &slam.ekf,
                    landmark_ids: &slam.ids,
                    measurement_landmarks: &ids,
                    sensor: &slam.sensor,
                });
                steps.push(row);
                trajectory.push(slam.trajectory_row(frame.time));
                step_start = clock.start();
                observer.progress(steps.len(), total_frames);
                if observer.done(k) {
                    break;
                }
            }
        }
    }
    let wall_s = clock.now().saturating_sub(start.wall).as_secs_f64();

    let traj_xy: Vec<(f64, f64, f64)> = trajectory.iter().map(|r| (r.time, r.x, r.y)).collect();
    let (gps_error_m, gps_residuals, gps_fixes) = match gps::evaluate(&traj_xy, &fixes, &cfg.gps) {
        Ok(e) => (Some(e.errors), e.residuals, e.fixes),
        Err(_) => (None, Vec::new(), Vec::new()),
    };
    let map = map_rows(&slam);
    for m in &map {
        if let Some(r) = landmark_rows.get_mut(m.id as usize).filter(|r| r.id == m.id) {
            (r.x, r.y, r.sxx, r.sxy, r.syy) = (m.x, m.y, m.sxx, m.sxy, m.syy);
        }
    }
    let assoc_ms: Vec<f64> = steps.iter().map(|s| s.assoc_ms).collect();
    let step_ms: Vec<f64> = steps.iter().map(|s| s.step_ms).collect();
    let over_budget_steps = assoc_ms.iter().filter(|t| **t > opts.budget_ms).count();
    let cpu_stats = |f: fn(&StepRow) -> Option<f64>| -> Option<TimeStats> {
        let v: Option<Vec<f64>> = steps.iter().map(f).collect();
        v.filter(|_| clock.measures_cpu()).map(|v| TimeStats::of(&v))
    };
    let count_flag = |f: fn(&StepRow) -> Option<bool>| -> Option<usize> {
        clock
            .measures_cpu()
            .then(|| steps.iter().filter(|s| f(s) == Some(true)).count())
    };
    let summary = Summary {
        assoc: associator.name().to_string(),
        data_format: serde_json::to_value(data.format)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default(),
        data_dir: None,
        scans: steps.len(),
        odometry: n_odometry,
        gps: fixes.len(),
        detections: n_detections,
        measurements_used: counts.total(),
        landmarks: slam.ekf.n_landmarks(),
        landmarks_removed: removed,
        matched: counts.matched,
        new: counts.new,
        rejected: counts.rejected,
        gps_error_m: gps_error_m.map(GpsSummary::from),
        assoc_ms: TimeStats::of(&assoc_ms),
        step_ms: TimeStats::of(&step_ms),
        assoc_cpu_ms: cpu_stats(|s| s.assoc_cpu_ms),
        step_cpu_ms: cpu_stats(|s| s.step_cpu_ms),
        preempted_steps: count_flag(|s| s.preempted),
        assoc_preempted_steps: count_flag(|s| s.assoc_preempted),
        budget_hit_steps: steps.iter().filter(|s| s.budget_hit).count(),
        work: WorkSummary::of(&steps),
        budget_ms: opts.budget_ms,
        over_budget_steps,
        over_budget_steps_step: step_ms.iter().filter(|t| **t > opts.budget_ms).count(),
        wall_s,
        version: env!("CARGO_PKG_VERSION").to_string(),
        // Filled in from the final map by the caller that has the satellite image.
        canopy_share: None,
        canopy_share_random: None,
    };
    Ok(ReplayResult {
        summary,
        steps,
        trajectory,
        map,
        gps_residuals,
        decisions: decision_rows,
        landmarks: landmark_rows,
        gps_fixes,
        problems,
    })
}

/// Checks that an associator's answer fits the frame: one decision per measurement, every
/// match to an existing feature, no feature twice (a method written outside the crate may
/// get this wrong; the filter must not be corrupted by it).
fn check_answer(a: &Association, m: usize, n: usize) -> Result<()> {
    if a.decisions.len() != m {
        anyhow::bail!("{} decisions for {m} measurements", a.decisions.len());
    }
    let mut used = vec![false; n];
    for (i, d) in a.decisions.iter().enumerate() {
        if let Decision::Matched(j) = *d {
            if j >= n {
                anyhow::bail!("measurement {i} matched to feature {j}, but the map has {n} features");
            }
            if std::mem::replace(&mut used[j], true) {
                anyhow::bail!("feature {j} is matched twice");
            }
        }
    }
    Ok(())
}

/// The name of a decision in `decisions.csv`.
pub fn decision_name(d: &Decision) -> &'static str {
    match d {
        Decision::Matched(_) => "matched",
        Decision::New => "new",
        Decision::Rejected => "rejected",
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
        budget_hit: a.diag.budget_hit,
        gating_tests: w.gating_tests,
        nodes: a.diag.nodes,
        tree_nodes: w.tree_nodes,
        cdt_transforms: w.cdt_transforms,
        cdt_dim_sum: w.cdt_dim_sum,
        cdt_dim_max: w.cdt_dim_max,
        update_k: c.matched,
        update_n,
    }
}

fn map_rows(slam: &Slam<'_>) -> Vec<MapRow> {
    let P = slam.ekf.P();
    slam.manager
        .tracks()
        .iter()
        .zip(&slam.ids)
        .enumerate()
        .map(|(j, (t, &id))| {
            let m = slam.ekf.landmark(j);
            let k = 3 + 2 * j;
            MapRow {
                id,
                x: m.x,
                y: m.y,
                sxx: P[(k, k)],
                sxy: P[(k, k + 1)],
                syy: P[(k + 1, k + 1)],
                observed: t.hits + 1,
                tentative: t.tentative,
            }
        })
        .collect()
}
