//! One EKF-SLAM run in the simulator, scored against ground truth.
//!
//! The loop reads like the paper's Section 4: at every control step, predict with the noisy
//! control; at every observation step, associate the scan with the map, update with the
//! matched pairs and augment the map with the new measurements. Around that, and outside
//! the timed calls, the run scores each decision (Eqs. 23–27), tests the true hypothesis with
//! each joint model, and records the vehicle error and covariance for the NEES.

use std::time::Duration;

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::map::SimMap;
use super::simulator::{Finish, RunSeed, Simulator};
use super::{SimConfig, SimError};
use crate::assoc::{AssocError, Association, Associator, Decision, Frame, IndividualView, Never, Stop};
use crate::clock::Span;
use crate::ekf::Ekf;
use crate::eval::metrics::{self, Counts, Explained, JcCheck, JcModel, MapOrigins, MetricsError, Removed};
use crate::landmarks::LandmarkConfig;
use crate::model::{BearingConvention, Bicycle, RangeBearing};
use crate::slam::divergence::{DivergenceConfig, DivergenceReport};
use crate::slam::{Hooks, Params, Slam, StepError};

pub use crate::clock::{Clock, FakeClock, MonotonicClock};

/// The filter's models and noise in the simulator: the bicycle model (Eq. 21).
pub type SlamParams = Params<Bicycle>;

impl Params<Bicycle> {
    /// The filter Bailey's simulator runs: the true models and the true noise (no
    /// inflation), an exactly known start pose, and no landmark management (every feature
    /// stays, the paper's protocol).
    pub fn from_sim(cfg: &SimConfig) -> SlamParams {
        let sg = cfg.sigma_steering();
        SlamParams {
            model: Bicycle {
                wheel_base: cfg.wheel_base,
                steering: cfg.steering,
            },
            Q: Matrix2::new(cfg.sigma_speed.powi(2), 0.0, 0.0, sg * sg),
            sensor: RangeBearing::new(
                BearingConvention::Vehicle,
                cfg.sigma_range,
                cfg.sigma_bearing(),
                cfg.max_range,
            ),
            P0: Matrix3::zeros(),
            time_limit: None,
            update_gate: None,
            landmarks: LandmarkConfig::paper(),
            min_range: 0.0,
            check_health: false,
            divergence: DivergenceConfig::default(),
            ekf: crate::ekf::compressed::EkfConfig::default(),
        }
    }
}

/// What is evaluated beyond the association metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Joint models whose test of the true hypothesis is recorded at every observation
    /// step. Default: every model of [`JcModel::ALL`].
    pub jc_models: Vec<JcModel>,
    /// Confidence of that test, `χ²(2k, confidence)`. Default 0.99, the paper's.
    pub jc_confidence: f64,
    /// Check the covariance's health after every observation step (symmetric within
    /// 1e-9 relative, positive semi-definite, finite); a failure stops the run with an
    /// error naming the step. Default off (it costs an O(n³) Cholesky per step).
    pub check_health: bool,
    /// A run has diverged (ground truth) when its position error stays above
    /// `diverged_m` for `diverged_s` seconds. Defaults 5 m, 10 s.
    pub diverged_m: f64,
    pub diverged_s: f64,
    /// A run is inconsistent (ground truth) when its vehicle NEES stays above
    /// `χ²(3, inconsistent_confidence)` for `diverged_s` seconds: the error beyond what
    /// its covariance allows, whatever its size. Default 0.999 (NEES 16.27).
    pub inconsistent_confidence: f64,
}

impl EvalConfig {
    /// Checks every value: `Err((field, message))`, the field as `[eval]` spells it.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, c) in [
            ("jc_confidence", self.jc_confidence),
            ("inconsistent_confidence", self.inconsistent_confidence),
        ] {
            if !(c > 0.0 && c < 1.0) {
                return Err((field, format!("expected a probability in (0, 1), found {c}")));
            }
        }
        if !(self.diverged_m.is_finite() && self.diverged_m > 0.0) {
            return Err((
                "diverged_m",
                format!("expected a distance > 0 (m), found {}", self.diverged_m),
            ));
        }
        if !(self.diverged_s.is_finite() && self.diverged_s >= 0.0) {
            return Err((
                "diverged_s",
                format!("expected a duration ≥ 0 (s), found {}", self.diverged_s),
            ));
        }
        Ok(())
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            jc_models: JcModel::ALL.to_vec(),
            jc_confidence: 0.99,
            check_health: false,
            diverged_m: 5.0,
            diverged_s: 10.0,
            inconsistent_confidence: 0.999,
        }
    }
}

/// What was recorded at one observation step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepRecord {
    /// Control step index (from 0) of the scan.
    pub step: usize,
    /// Wall time spent in the associator.
    pub assoc_time: Duration,
    /// CPU time of the associator (`None` where the clock gives none).
    pub assoc_cpu: Option<Duration>,
    /// Wall time of the whole filter step: the predictions since the previous scan, the
    /// association, the update and the augmentation.
    pub step_time: Duration,
    /// CPU time of the whole filter step.
    pub step_cpu: Option<Duration>,
    /// The step was switched out or waited ([`Span::preempted`]); `None` without CPU time.
    pub preempted: Option<bool>,
    /// The association's time limit or node cap stopped its search.
    pub search_stopped: bool,
    /// Interpretation-tree nodes tested for joint compatibility.
    pub nodes: u64,
    /// The association's other work counters.
    pub work: crate::assoc::Work,
    /// Outcomes of this step's decisions.
    pub counts: Counts,
    /// Measurements in the scan.
    pub measurements: usize,
    /// Map features after this step's augmentation and landmark management.
    pub map_size: usize,
    /// True pose at the scan.
    pub true_pose: Vector3<f64>,
    /// Estimated pose after the update.
    pub est_pose: Vector3<f64>,
    /// Pose block of `P` after the update.
    pub P_pose: Matrix3<f64>,
    /// Vehicle NEES after the update; `None` where the pose covariance is not positive
    /// definite.
    pub nees: Option<f64>,
    /// Per model of [`EvalConfig::jc_models`], the test of the true hypothesis at the
    /// predicted state; `None` when no measured landmark was in the map.
    pub jc: Vec<Option<JcCheck>>,
    /// The divergence detector's alarm is up after this step.
    pub alarm: bool,
}

/// A feature of the final estimated map.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MapFeature {
    pub estimate: Vector2<f64>,
    /// The true landmark of the measurement that created it; `None`: clutter.
    pub origin: Option<usize>,
}

/// One run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunResult {
    /// The associator's name.
    pub method: String,
    pub seed: RunSeed,
    /// Control steps simulated.
    pub control_steps: usize,
    /// One record per observation step.
    pub steps: Vec<StepRecord>,
    /// Outcomes over the run.
    pub counts: Counts,
    /// Wall time of all filter work (every prediction, association, update, augmentation).
    pub slam_time: Duration,
    /// Wall time spent in the associator.
    pub assoc_time: Duration,
    /// CPU time of all filter work (`None` where the clock gives none).
    pub slam_cpu: Option<Duration>,
    /// CPU time spent in the associator.
    pub assoc_cpu: Option<Duration>,
    /// Map features beyond the first for a landmark.
    pub duplicates: usize,
    /// Landmarks with two or more features.
    pub duplicated_landmarks: usize,
    /// Features created from clutter (in the final map).
    pub clutter_features: usize,
    /// Distinct landmarks measured at least once.
    pub landmarks_seen: usize,
    /// Features created over the run (the final map plus those removed).
    pub features_created: usize,
    /// Features created from clutter over the run.
    pub clutter_created: usize,
    /// What landmark management removed.
    pub removed: Removed,
    /// Why measurements were lost (FN) or wrongly paired (FP).
    pub explained: Explained,
    /// The run was given up at this control step (`run_once_until`'s `abort`); its figures
    /// cover the steps before it.
    pub aborted_at: Option<usize>,
    /// The final map with the origin of each feature.
    pub map: Vec<MapFeature>,
    /// What the divergence detector said (no ground truth used).
    pub detector: DivergenceReport,
    /// The control step where the run diverged by ground truth (position error above
    /// `EvalConfig::diverged_m` for `diverged_s`), if it did.
    pub diverged_at: Option<usize>,
    /// The control step where the run became inconsistent by ground truth (vehicle NEES
    /// above `χ²(3, EvalConfig::inconsistent_confidence)` for `diverged_s`), if it did.
    pub inconsistent_at: Option<usize>,
    /// The models of [`StepRecord::jc`], in order.
    pub jc_models: Vec<JcModel>,
}

/// Runs EKF-SLAM with `associator` through one simulation (run `seed.run` of `seed.seed`).
///
/// Timing: `clock` is read around the filter's work only. The simulation of the control
/// steps up to the next scan runs first, untimed; then one timed span covers their
/// predictions and the association, and another the update and augmentation; scoring and
/// the joint-compatibility checks between them are not timed. So a step's time is the
/// filter's work since the previous scan, as in the replay.
///
/// Errors: an invalid configuration or map, an associator error or an answer that does not
/// fit the frame (wrong length, unknown feature, a feature matched twice), an EKF failure,
/// or the step limit.
pub fn run_once(
    map: &SimMap,
    sim_cfg: &SimConfig,
    slam: &SlamParams,
    eval: &EvalConfig,
    associator: &dyn Associator,
    seed: RunSeed,
    clock: &dyn Clock,
) -> Result<RunResult, SimError> {
    run_once_until(map, sim_cfg, slam, eval, associator, seed, clock, &Never)
}

/// [`run_once`] that gives up when `abort` says so (asked at every scan and inside the
/// association's search): the result then holds the steps done so far and
/// [`RunResult::aborted_at`] the control step where it stopped.
#[allow(clippy::too_many_arguments)]
pub fn run_once_until(
    map: &SimMap,
    sim_cfg: &SimConfig,
    slam: &SlamParams,
    eval: &EvalConfig,
    associator: &dyn Associator,
    seed: RunSeed,
    clock: &dyn Clock,
    abort: &dyn Stop,
) -> Result<RunResult, SimError> {
    let mut sim = Simulator::new(map, sim_cfg, seed)?;
    let params = SlamParams {
        check_health: eval.check_health,
        ..slam.clone()
    };
    let mut filter = Slam::new(params, Vector3::from(sim_cfg.start_pose));
    let mut score = Score::new(map, eval, associator);
    let mut steps = Vec::new();
    let (mut slam_time, mut assoc_time) = (Span::default(), Span::default());
    slam_time.cpu = clock.measures_cpu().then_some(Duration::ZERO);
    assoc_time.cpu = slam_time.cpu;
    let mut control_steps = 0;
    let mut z: Vec<Vector2<f64>> = Vec::new();
    let mut segment = Vec::new();
    let mut aborted_at = None;

    loop {
        // The control steps up to and including the next scan, simulated untimed.
        segment.clear();
        while let Some(s) = sim.next_step() {
            control_steps += 1;
            let scan = s.observations.is_some();
            segment.push(s);
            if scan {
                break;
            }
        }
        let Some(last) = segment.last() else { break };
        let t0 = clock.start();
        for s in &segment {
            filter.predict(&s.control_noisy, s.dt);
        }
        let predicted = t0.to(&clock.stop());
        let Some(obs) = &last.observations else {
            // Predictions after the last scan.
            slam_time = slam_time.plus(&predicted);
            break;
        };
        let step = last.step;
        if abort.stop() {
            aborted_at = Some(step);
            break;
        }
        z.clear();
        z.extend(obs.iter().map(|o| o.z));
        score.scan(obs.iter().map(|o| o.landmark));
        let out = filter
            .step(&z, associator, clock, abort, &mut score)
            .map_err(|e| match e {
                StepError::Assoc(source) => SimError::Assoc { step, source },
                StepError::Answer(message) => SimError::BadAssociation {
                    method: associator.name().to_string(),
                    step,
                    message,
                },
                StepError::Ekf(source) => SimError::Ekf { step, source },
                StepError::Health(source) => SimError::Health { step, source },
                StepError::Hook(e) => e.at(step, associator.name()),
            })?;
        let gone: Vec<usize> = out.removed.iter().map(|r| r.index).collect();
        score.removed += score.origins.remove(&gone);
        let step_time = predicted.plus(&out.assoc).plus(&out.update);
        slam_time = slam_time.plus(&step_time);
        assoc_time = assoc_time.plus(&out.assoc);
        let ekf = filter.ekf();
        let est_pose = ekf.pose();
        let P_pose = ekf.P().fixed_view::<3, 3>(0, 0).into_owned();
        let d = &out.association.diag;
        steps.push(StepRecord {
            step,
            assoc_time: out.assoc.wall,
            assoc_cpu: out.assoc.cpu,
            step_time: step_time.wall,
            step_cpu: step_time.cpu,
            preempted: step_time.cpu.map(|_| step_time.preempted()),
            search_stopped: d.search_stopped,
            nodes: d.nodes,
            work: d.work,
            counts: score.step_counts,
            measurements: z.len(),
            map_size: ekf.n_landmarks(),
            true_pose: last.true_pose,
            est_pose,
            P_pose,
            nees: metrics::nees(&last.true_pose, &est_pose, &P_pose),
            jc: std::mem::take(&mut score.jc),
            alarm: out.alarm,
        });
    }
    if aborted_at.is_none() && sim.finish() == Finish::StepLimit {
        return Err(SimError::StepLimit(sim_cfg.max_control_steps));
    }
    let diverged = diverged_at(&steps, sim_cfg.dt, eval);
    let inconsistent = inconsistent_at(&steps, sim_cfg.dt, eval);
    filter.sync();
    let mut result = score.finish(
        filter.ekf(),
        associator.name(),
        seed,
        control_steps,
        steps,
        slam_time,
        assoc_time,
        aborted_at,
    );
    result.detector = filter.divergence();
    result.diverged_at = diverged;
    result.inconsistent_at = inconsistent;
    Ok(result)
}

/// The first control step of the first stretch of scans whose position error stays above
/// `eval.diverged_m` for `eval.diverged_s` (scans `dt` seconds per control step apart).
fn diverged_at(steps: &[StepRecord], dt: f64, eval: &EvalConfig) -> Option<usize> {
    let beyond = steps.iter().map(|s| {
        (
            s.step,
            (s.est_pose.xy() - s.true_pose.xy()).norm() > eval.diverged_m,
        )
    });
    first_stretch(beyond, dt, eval.diverged_s)
}

/// The first control step of the first stretch of scans whose vehicle NEES stays above
/// `χ²(3, eval.inconsistent_confidence)` for `eval.diverged_s` (a scan without a NEES, a
/// singular covariance, ends a stretch).
fn inconsistent_at(steps: &[StepRecord], dt: f64, eval: &EvalConfig) -> Option<usize> {
    let bound = crate::assoc::gating::chi2_quantile(eval.inconsistent_confidence, 3);
    let beyond = steps.iter().map(|s| (s.step, s.nees.is_some_and(|n| n > bound)));
    first_stretch(beyond, dt, eval.diverged_s)
}

/// Over `(control step, condition)` per scan, in order: the first step of the first
/// stretch of scans where the condition holds from it for at least `seconds` (control
/// steps `dt` seconds apart).
fn first_stretch(scans: impl Iterator<Item = (usize, bool)>, dt: f64, seconds: f64) -> Option<usize> {
    let mut start: Option<usize> = None;
    for (step, holds) in scans {
        if holds {
            let s0 = *start.get_or_insert(step);
            if (step - s0) as f64 * dt >= seconds {
                return Some(s0);
            }
        } else {
            start = None;
        }
    }
    None
}

/// Why a step's scoring failed (the control step is added by the caller).
enum ScoreError {
    Metrics(MetricsError),
    Bad(String),
    Assoc(AssocError),
}

impl ScoreError {
    fn at(self, step: usize, method: &str) -> SimError {
        match self {
            ScoreError::Metrics(source) => SimError::Metrics { step, source },
            ScoreError::Bad(message) => SimError::BadAssociation {
                method: method.to_string(),
                step,
                message,
            },
            ScoreError::Assoc(source) => SimError::Assoc { step, source },
        }
    }
}

/// The run's scoring against ground truth: a hook of the SLAM step that sees each scan
/// at the predicted state, after the association and before the update (untimed). It
/// tests the true hypothesis with each joint model, classifies every decision (Eqs.
/// 23–27) and explains the losses, and keeps the origin of every feature.
struct Score<'a> {
    eval: &'a EvalConfig,
    associator: &'a dyn Associator,
    /// The true landmark of each measurement of the current scan (`None`: clutter).
    truth: Vec<Option<usize>>,
    origins: MapOrigins,
    seen: Vec<bool>,
    counts: Counts,
    step_counts: Counts,
    jc: Vec<Option<JcCheck>>,
    explained: Explained,
    removed: Removed,
    features_created: usize,
    clutter_created: usize,
}

impl<'a> Score<'a> {
    fn new(map: &SimMap, eval: &'a EvalConfig, associator: &'a dyn Associator) -> Self {
        Score {
            eval,
            associator,
            truth: Vec::new(),
            origins: MapOrigins::new(),
            seen: vec![false; map.landmarks.len()],
            counts: Counts::default(),
            step_counts: Counts::default(),
            jc: Vec::new(),
            explained: Explained::default(),
            removed: Removed::default(),
            features_created: 0,
            clutter_created: 0,
        }
    }

    /// A new scan whose measurements come from `truth`.
    fn scan(&mut self, truth: impl Iterator<Item = Option<usize>>) {
        self.truth.clear();
        self.truth.extend(truth);
        for t in self.truth.iter().flatten() {
            if let Some(s) = self.seen.get_mut(*t) {
                *s = true;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn finish(
        self,
        ekf: &Ekf,
        method: &str,
        seed: RunSeed,
        control_steps: usize,
        steps: Vec<StepRecord>,
        slam_time: Span,
        assoc_time: Span,
        aborted_at: Option<usize>,
    ) -> RunResult {
        let map = (0..ekf.n_landmarks())
            .map(|j| MapFeature {
                estimate: ekf.landmark(j),
                origin: self.origins.origin(j).flatten(),
            })
            .collect();
        RunResult {
            method: method.to_string(),
            seed,
            control_steps,
            steps,
            counts: self.counts,
            slam_time: slam_time.wall,
            assoc_time: assoc_time.wall,
            slam_cpu: slam_time.cpu,
            assoc_cpu: assoc_time.cpu,
            duplicates: self.origins.duplicates(),
            duplicated_landmarks: self.origins.duplicated_landmarks(),
            clutter_features: self.origins.clutter_features(),
            landmarks_seen: self.seen.iter().filter(|s| **s).count(),
            features_created: self.features_created,
            clutter_created: self.clutter_created,
            removed: self.removed,
            explained: self.explained,
            aborted_at,
            map,
            jc_models: self.eval.jc_models.clone(),
            detector: DivergenceReport::default(),
            diverged_at: None,
            inconsistent_at: None,
        }
    }
}

impl Hooks for Score<'_> {
    type Error = ScoreError;

    fn associated(&mut self, frame: &Frame<'_>, assoc: &Association) -> Result<(), ScoreError> {
        let truth = &self.truth;
        let origins = &self.origins;
        self.jc = self
            .eval
            .jc_models
            .iter()
            .map(|m| metrics::check_true_hypothesis(*m, frame, truth, origins, self.eval.jc_confidence))
            .collect::<Result<Vec<_>, _>>()
            .map_err(ScoreError::Metrics)?;
        let outcomes = metrics::classify(&assoc.decisions, truth, origins)
            .map_err(|e| ScoreError::Bad(e.to_string()))?;
        self.step_counts = outcomes.iter().copied().collect();
        let feats = metrics::features_to_explain(&outcomes, truth, origins);
        let view = if feats.is_empty() {
            IndividualView {
                considered: Vec::new(),
                nis: vec![Vec::new(); frame.z.len()],
                gate: 0.0,
            }
        } else {
            self.associator
                .individual_view(frame, &feats)
                .map_err(ScoreError::Assoc)?
        };
        self.explained += metrics::explain_frame(&assoc.decisions, truth, &outcomes, origins, &feats, &view);
        for (d, t) in assoc.decisions.iter().zip(truth) {
            if *d == Decision::New {
                self.origins.push(*t);
                self.features_created += 1;
                self.clutter_created += usize::from(t.is_none());
            }
        }
        self.counts += self.step_counts;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::first_stretch;

    #[test]
    fn a_stretch_counts_from_its_first_scan_and_any_break_restarts_it() {
        // Scans 8 control steps apart, 0.025 s each: 0.2 s per scan.
        let scans = |held: &[bool]| {
            held.iter()
                .enumerate()
                .map(|(k, &h)| (8 * k, h))
                .collect::<Vec<_>>()
        };
        // Held from scan 2 on: 1 s is reached at scan 7.
        let mut held = vec![false, false];
        held.extend([true; 6]);
        assert_eq!(first_stretch(scans(&held).into_iter(), 0.025, 1.0), Some(16));
        // One scan short of the duration: nothing.
        assert_eq!(first_stretch(scans(&held[..7]).into_iter(), 0.025, 1.0), None);
        // A break restarts the count.
        let mut broken = vec![true, true, true, false];
        broken.extend([true; 6]);
        assert_eq!(first_stretch(scans(&broken).into_iter(), 0.025, 1.0), Some(32));
        assert_eq!(first_stretch(std::iter::empty(), 0.025, 1.0), None);
    }
}
