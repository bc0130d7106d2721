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
use crate::assoc::{Associator, Decision, IndividualView, Never, Stop};
use crate::clock::{Reading, Span};
use crate::ekf::{Ekf, EkfError};
use crate::eval::metrics::{self, Counts, Explained, JcCheck, JcModel, MapOrigins, Removed};
use crate::landmarks::{self, LandmarkConfig, Manager};
use crate::model::{BearingConvention, Bicycle, RangeBearing};

pub use crate::clock::{Clock, FakeClock, MonotonicClock};

/// The filter's models and noise.
#[derive(Clone, Debug, PartialEq)]
pub struct SlamParams {
    /// Motion model (Eq. 21).
    pub model: Bicycle,
    /// Control noise covariance `Q = diag(σV², σG²)`.
    pub Q: Matrix2<f64>,
    /// Sensor model (Eq. 22): vehicle bearing convention, `R = diag(σr², σb²)`, range.
    pub sensor: RangeBearing,
    /// Initial pose covariance. Bailey: zero (the map frame is the start pose).
    pub P0: Matrix3<f64>,
    /// Anytime budget of each association (`assoc.time_budget_ms` of the method), on the
    /// run's clock. `None`: no limit.
    pub time_budget: Option<Duration>,
    /// Landmark management ([`SlamParams::from_sim`]: none, the paper's protocol).
    pub landmarks: LandmarkConfig,
}

impl SlamParams {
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
            time_budget: None,
            landmarks: LandmarkConfig::paper(),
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
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            jc_models: JcModel::ALL.to_vec(),
            jc_confidence: 0.99,
            check_health: false,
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
    /// The association's time budget or node cap stopped its search.
    pub budget_hit: bool,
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
    /// The models of [`StepRecord::jc`], in order.
    pub jc_models: Vec<JcModel>,
}

/// The EKF update with the matched pairs (one batch), then one augmentation per `New`
/// decision in measurement order; returns the indices of the added features. `pairs` is a
/// reused buffer.
fn update_and_augment(
    ekf: &mut Ekf,
    sensor: &RangeBearing,
    decisions: &[Decision],
    z: &[Vector2<f64>],
    pairs: &mut Vec<(usize, Vector2<f64>)>,
) -> Result<Vec<usize>, EkfError> {
    pairs.clear();
    pairs.extend(decisions.iter().zip(z).filter_map(|(d, zi)| match d {
        Decision::Matched(j) => Some((*j, *zi)),
        _ => None,
    }));
    ekf.update(sensor, pairs)?;
    Ok(decisions
        .iter()
        .zip(z)
        .filter(|(d, _)| **d == Decision::New)
        .map(|(_, zi)| ekf.augment(sensor, zi))
        .collect())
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
    let mut ekf = Ekf::new(Vector3::from(sim_cfg.start_pose), slam.P0);
    let sensor = &slam.sensor;
    let mut origins = MapOrigins::new();
    let mut steps = Vec::new();
    let (mut slam_time, mut assoc_time) = (Span::default(), Span::default());
    slam_time.cpu = clock.measures_cpu().then_some(Duration::ZERO);
    assoc_time.cpu = slam_time.cpu;
    let mut counts = Counts::default();
    let mut control_steps = 0;
    let mut z: Vec<Vector2<f64>> = Vec::new();
    let mut truth: Vec<Option<usize>> = Vec::new();
    let mut pairs: Vec<(usize, Vector2<f64>)> = Vec::new();
    let mut segment = Vec::new();
    let mut manager = Manager::new(&slam.landmarks);
    let mut removed = Removed::default();
    let mut seen = vec![false; map.landmarks.len()];
    let (mut features_created, mut clutter_created) = (0usize, 0usize);
    let mut scan = 0usize;
    let mut explained = Explained::default();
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
            ekf.predict(&slam.model, &s.control_noisy, &slam.Q, s.dt);
        }
        let Some(obs) = &last.observations else {
            // Predictions after the last scan.
            slam_time = slam_time.plus(&t0.to(&clock.stop()));
            break;
        };
        let step = last.step;
        if abort.stop() {
            aborted_at = Some(step);
            break;
        }
        z.clear();
        z.extend(obs.iter().map(|o| o.z));
        truth.clear();
        truth.extend(obs.iter().map(|o| o.landmark));
        for t in truth.iter().flatten() {
            if let Some(s) = seen.get_mut(*t) {
                *s = true;
            }
        }

        let a0 = clock.start();
        let assoc = match slam.time_budget {
            Some(b) => {
                let stop = || abort.stop() || clock.now().saturating_sub(a0.wall) > b;
                associator.associate_until(&ekf.frame(&z, sensor), &stop)
            }
            None => associator.associate_until(&ekf.frame(&z, sensor), abort),
        };
        let a1 = clock.stop();
        let assoc = assoc.map_err(|source| SimError::Assoc { step, source })?;
        let dt_assoc = a0.to(&a1);
        let predict_assoc = t0.to(&a1);

        // Evaluation at the predicted state, untimed: the true hypothesis under each
        // joint model, then the outcome of every decision (which also records the
        // origins of the features about to be added).
        let frame = ekf.frame(&z, sensor);
        let jc = eval
            .jc_models
            .iter()
            .map(|m| metrics::check_true_hypothesis(*m, &frame, &truth, &origins, eval.jc_confidence))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| SimError::Metrics { step, source })?;
        let bad = |message: String| SimError::BadAssociation {
            method: associator.name().to_string(),
            step,
            message,
        };
        let n_before = origins.len();
        let outcomes =
            metrics::classify(&assoc.decisions, &truth, &origins).map_err(|e| bad(e.to_string()))?;
        let step_counts: Counts = outcomes.iter().copied().collect();
        let feats = metrics::features_to_explain(&outcomes, &truth, &origins);
        let view = if feats.is_empty() {
            IndividualView {
                considered: Vec::new(),
                nis: vec![Vec::new(); z.len()],
                gate: 0.0,
            }
        } else {
            associator
                .individual_view(&frame, &feats)
                .map_err(|source| SimError::Assoc { step, source })?
        };
        explained += metrics::explain_frame(&assoc.decisions, &truth, &outcomes, &origins, &feats, &view);
        for (d, t) in assoc.decisions.iter().zip(&truth) {
            if *d == Decision::New {
                origins.push(*t);
            }
        }

        for (d, t) in assoc.decisions.iter().zip(&truth) {
            if *d == Decision::New {
                features_created += 1;
                clutter_created += usize::from(t.is_none());
            }
        }

        let u0: Reading = clock.start();
        let added = update_and_augment(&mut ekf, sensor, &assoc.decisions, &z, &mut pairs);
        let gone = added.as_ref().ok().map(|_| {
            let missed = if manager.policy() == landmarks::Policy::None {
                Vec::new()
            } else {
                landmarks::missed(
                    &ekf.frame(&z, sensor),
                    &assoc.decisions,
                    n_before,
                    0.0,
                    &slam.landmarks,
                )
            };
            let gone = manager.frame(scan, &assoc.decisions, |j| {
                missed.get(j).copied().unwrap_or(false)
            });
            ekf.remove_landmarks(&gone);
            gone
        });
        let dt_update = u0.to(&clock.stop());
        let added = added.map_err(|source| SimError::Ekf { step, source })?;
        if let Some((k, j)) = added.iter().enumerate().find(|&(k, &j)| j != n_before + k) {
            return Err(bad(format!(
                "the EKF gave index {j} to new feature {}",
                n_before + k
            )));
        }
        removed += origins.remove(&gone.unwrap_or_default());
        scan += 1;
        if eval.check_health {
            ekf.check_health(1e-9)
                .map_err(|source| SimError::Health { step, source })?;
        }
        let step_time = predict_assoc.plus(&dt_update);
        slam_time = slam_time.plus(&step_time);
        assoc_time = assoc_time.plus(&dt_assoc);
        counts += step_counts;

        let est_pose = ekf.pose();
        let P_pose = ekf.P().fixed_view::<3, 3>(0, 0).into_owned();
        steps.push(StepRecord {
            step,
            assoc_time: dt_assoc.wall,
            assoc_cpu: dt_assoc.cpu,
            step_time: step_time.wall,
            step_cpu: step_time.cpu,
            preempted: step_time.cpu.map(|_| step_time.preempted()),
            budget_hit: assoc.diag.budget_hit,
            nodes: assoc.diag.nodes,
            work: assoc.diag.work,
            counts: step_counts,
            measurements: z.len(),
            map_size: ekf.n_landmarks(),
            true_pose: last.true_pose,
            est_pose,
            P_pose,
            nees: metrics::nees(&last.true_pose, &est_pose, &P_pose),
            jc,
        });
    }
    if aborted_at.is_none() && sim.finish() == Finish::StepLimit {
        return Err(SimError::StepLimit(sim_cfg.max_control_steps));
    }
    let map = (0..ekf.n_landmarks())
        .map(|j| MapFeature {
            estimate: ekf.landmark(j),
            origin: origins.origin(j).flatten(),
        })
        .collect();
    Ok(RunResult {
        method: associator.name().to_string(),
        seed,
        control_steps,
        steps,
        counts,
        slam_time: slam_time.wall,
        assoc_time: assoc_time.wall,
        slam_cpu: slam_time.cpu,
        assoc_cpu: assoc_time.cpu,
        duplicates: origins.duplicates(),
        duplicated_landmarks: origins.duplicated_landmarks(),
        clutter_features: origins.clutter_features(),
        landmarks_seen: seen.iter().filter(|s| **s).count(),
        features_created,
        clutter_created,
        removed,
        explained,
        aborted_at,
        map,
        jc_models: eval.jc_models.clone(),
    })
}
