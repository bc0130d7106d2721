//! One EKF-SLAM step, the same for the Victoria Park replay and the simulator.
//!
//! The step at a scan reads like the paper: the driver predicts to the scan's time
//! ([`Slam::predict`]), then [`Slam::step`]:
//!
//! 1. **associate** the scan's measurements with the predicted map (timed; under the
//!    anytime limit [`Params::time_limit`] and the driver's own [`Stop`]);
//! 2. **check** the answer fits the frame (one decision per measurement, every match to an
//!    existing feature, no feature twice: a method written outside this crate may get
//!    this wrong, and the filter must not be corrupted by it);
//! 3. **update** with the pairings (one batch) and **augment** the map with the new
//!    landmarks, in measurement order;
//! 4. **manage** the landmarks ([`crate::landmarks`]): remove those the policy gives up;
//! 5. **check the covariance's health** when asked.
//!
//! What differs between the drivers hangs off the step: [`Hooks`] see the predicted state
//! before and after the association (the simulator scores every decision there against
//! ground truth; the replay's observers dump the problem), outside the step's timed spans;
//! the [`StepOutcome`] says what the step did (the association, its timing, the landmark
//! ids of the measurements, the landmarks removed) for the driver's records.

pub mod divergence;
pub mod synthetic;

use std::convert::Infallible;
use std::time::Duration;

use nalgebra::{DMatrixView, Matrix2, Matrix3, Vector2, Vector3};

use crate::assoc::linear::EkfModel;
use crate::assoc::JointModel;
use crate::assoc::{AssocError, Association, Associator, Decision, Frame, Stop};
use crate::clock::{Clock, Reading, Span};
use crate::ekf::compressed::{Compressed, EkfConfig, EkfMode};
use crate::ekf::{Ekf, EkfError, HealthError};
use crate::landmarks::{self, existence, Candidates, LandmarkConfig, Manager, Track};
use crate::model::{MotionModel, RangeBearing};
use divergence::{DivergenceConfig, DivergenceReport, Monitor};

/// The filter's models and noise, and the settings of its step.
#[derive(Clone, Debug, PartialEq)]
pub struct Params<M> {
    /// Motion model.
    pub model: M,
    /// Control noise covariance `Q` (2×2, of the control `[v, α]`).
    pub Q: Matrix2<f64>,
    /// Sensor model: bearing convention, `R = diag(σr², σb²)`, range.
    pub sensor: RangeBearing,
    /// Initial pose covariance.
    pub P0: Matrix3<f64>,
    /// Anytime limit of each association, on the step's clock. `None`: no limit.
    pub time_limit: Option<Duration>,
    /// The NIS beyond which a pairing is rejected before the update
    /// ([`crate::assoc::AssocConfig::update_gate`], as `χ²(2, ·)`). `None`: none is.
    pub update_gate: Option<f64>,
    /// Landmark management.
    pub landmarks: LandmarkConfig,
    /// Measurements closer than this (m) are not used, so a feature predicted closer is
    /// not expected to be seen (landmark management's negative evidence).
    pub min_range: f64,
    /// Check the covariance's health after every step (symmetric within 1e-9 relative,
    /// positive semi-definite, finite); a failure ends the step with an error. It costs an
    /// O(n³) Cholesky per step.
    pub check_health: bool,
    /// The divergence detector.
    pub divergence: DivergenceConfig,
    /// The full or the compressed EKF.
    pub ekf: EkfConfig,
}

/// Sees the step at the predicted state, outside its timed spans. Both calls default to
/// doing nothing; an error ends the step ([`StepError::Hook`]) before the filter changes.
pub trait Hooks {
    type Error;
    /// Before the association.
    fn predicted(&mut self, frame: &Frame<'_>) -> Result<(), Self::Error> {
        let _ = frame;
        Ok(())
    }
    /// After the association (its answer checked), before the update.
    fn associated(&mut self, frame: &Frame<'_>, association: &Association) -> Result<(), Self::Error> {
        let _ = (frame, association);
        Ok(())
    }
}

/// No hooks.
impl Hooks for () {
    type Error = Infallible;
}

/// Why a step failed. The filter is unchanged unless the failure is the update's
/// ([`StepError::Ekf`]) or the health check's.
#[derive(Debug, thiserror::Error)]
pub enum StepError<E> {
    #[error("association failed: {0}")]
    Assoc(AssocError),
    /// The associator's answer does not fit the frame.
    #[error("{0}")]
    Answer(String),
    #[error("update failed: {0}")]
    Ekf(EkfError),
    #[error("health check failed: {0}")]
    Health(HealthError),
    #[error("{0}")]
    Hook(E),
}

/// A landmark that landmark management removed in a step, as it was just before.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RemovedLandmark {
    /// Its index in the state after the step's new landmarks were added.
    pub index: usize,
    pub id: u64,
    /// Estimate `[x, y]` and covariance `[σxx, σxy, σyy]`.
    pub position: [f64; 2],
    pub covariance: [f64; 3],
}

/// What one step did.
#[derive(Clone, Debug)]
pub struct StepOutcome {
    /// The associator's answer, at the predicted state, with the update gate's rejections
    /// ([`Params::update_gate`]: those pairings are `Rejected` and left out of
    /// `diag.pairings`; `diag.joint_nis` is still the method's).
    pub association: Association,
    /// Pairings the update gate rejected.
    pub gate_rejected: usize,
    /// The association call.
    pub assoc: Span,
    /// The update, augmentation, landmark management and health check (and the compressed
    /// EKF's work at the step's start: the global update when it leaves the area, else a
    /// share of the last one's pending term).
    pub update: Span,
    /// The clock's reading at the end of the step.
    pub end: Reading,
    /// Map features in the state at the update (n: the update costs O(k·n²)).
    pub update_n: usize,
    /// Per measurement, the `id` of the landmark it was matched to or created as (`None`
    /// when rejected).
    pub measurement_ids: Vec<Option<u64>>,
    /// Per measurement, whether it went to a landmark candidate outside the filter
    /// (policy `existence`: the association made it new, the filter left it out; its
    /// decision in [`StepOutcome::association`] is `Rejected`). Empty under other policies.
    pub deferred: Vec<bool>,
    /// The landmarks removed, in ascending state order.
    pub removed: Vec<RemovedLandmark>,
    /// The divergence detector's alarm is up after this step.
    pub alarm: bool,
    /// The compressed filter brought the whole map up to date in this step (always false
    /// for the full EKF).
    pub global_update: bool,
}

/// The full EKF, or the compressed one around it (one per run: the size of the variants
/// does not matter).
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
enum Filter {
    Full(Ekf),
    Compressed(Box<Compressed>),
}

impl Filter {
    fn ekf(&self) -> &Ekf {
        match self {
            Filter::Full(e) => e,
            Filter::Compressed(c) => c.global(),
        }
    }

    fn predict(&mut self, model: &dyn MotionModel, u: &Vector2<f64>, Q: &Matrix2<f64>, dt: f64) {
        match self {
            Filter::Full(e) => e.predict(model, u, Q, dt),
            Filter::Compressed(c) => c.predict(model, u, Q, dt),
        }
    }

    fn update(&mut self, sensor: &RangeBearing, pairs: &[(usize, Vector2<f64>)]) -> Result<(), EkfError> {
        match self {
            Filter::Full(e) => e.update(sensor, pairs),
            Filter::Compressed(c) => c.update(sensor, pairs),
        }
    }

    fn augment(&mut self, sensor: &RangeBearing, z: &Vector2<f64>) -> usize {
        match self {
            Filter::Full(e) => e.augment(sensor, z),
            Filter::Compressed(c) => c.augment(sensor, z),
        }
    }

    fn remove_landmarks(&mut self, js: &[usize]) {
        match self {
            Filter::Full(e) => e.remove_landmarks(js),
            Filter::Compressed(c) => c.remove_landmarks(js),
        }
    }

    /// Global updates so far (0 for the full EKF).
    fn global_updates(&self) -> u64 {
        match self {
            Filter::Full(_) => 0,
            Filter::Compressed(c) => c.stats().global_updates,
        }
    }
}

/// The filter and the bookkeeping around it: the EKF, a landmark track and an `id` per
/// feature (ids are given out from 0 in creation order and never reused).
#[derive(Clone, Debug)]
pub struct Slam<M> {
    params: Params<M>,
    filter: Filter,
    manager: Manager,
    /// Landmark candidates outside the state (policy `existence`).
    candidates: Candidates,
    /// The divergence detector.
    monitor: Monitor,
    ids: Vec<u64>,
    next_id: u64,
    /// Steps done (the landmark manager's frame index).
    steps: usize,
    /// Reused buffer of the update's pairings.
    pairs: Vec<(usize, Vector2<f64>)>,
}

impl<M: MotionModel> Slam<M> {
    /// A filter at pose `start` with covariance `params.P0` and an empty map.
    pub fn new(params: Params<M>, start: Vector3<f64>) -> Self {
        Slam {
            filter: {
                let ekf = Ekf::new(start, params.P0);
                match params.ekf.mode {
                    EkfMode::Full => Filter::Full(ekf),
                    EkfMode::Compressed => Filter::Compressed(Box::new(Compressed::new(
                        ekf,
                        params.sensor.max_range,
                        params.ekf.area_margin_m,
                    ))),
                }
            },
            manager: Manager::for_sensor(&params.landmarks, params.min_range, params.sensor.max_range),
            candidates: Candidates::default(),
            monitor: Monitor::new(&params.divergence),
            params,
            ids: Vec::new(),
            next_id: 0,
            steps: 0,
            pairs: Vec::new(),
        }
    }

    /// Prediction over `dt` seconds with control `u` (O(n)).
    pub fn predict(&mut self, u: &Vector2<f64>, dt: f64) {
        self.filter.predict(&self.params.model, u, &self.params.Q, dt);
    }

    /// One step with the scan's measurements `z` (`[range, bearing]`): associate (timed,
    /// stopped by the anytime limit or by `abort`), check the answer, update and augment,
    /// manage the landmarks, check the health.
    pub fn step<H: Hooks>(
        &mut self,
        z: &[Vector2<f64>],
        associator: &dyn Associator,
        clock: &dyn Clock,
        abort: &dyn Stop,
        hooks: &mut H,
    ) -> Result<StepOutcome, StepError<H::Error>> {
        let global_before = self.filter.global_updates();
        // The compressed EKF's global update on leaving the area, or a share of the last
        // one's pending term, is part of the step: timed into its update span.
        let leave = match &mut self.filter {
            Filter::Compressed(c) => {
                let g0 = clock.start();
                c.keep_area();
                c.prepare_tests(z, &self.params.sensor, associator.individual_gate());
                Some(g0.to(&clock.stop()))
            }
            Filter::Full(_) => None,
        };
        let frame = self.filter.ekf().frame(z, &self.params.sensor);
        hooks.predicted(&frame).map_err(StepError::Hook)?;
        let scene =
            (self.manager.policy() == landmarks::Policy::Existence).then(|| self.manager.model().scene());
        let (association, assoc) = associate(
            &frame,
            associator,
            scene.as_ref(),
            clock,
            self.params.time_limit,
            abort,
        );
        let mut association = association.map_err(StepError::Assoc)?;
        check_answer(&association, z.len(), self.filter.ekf().n_landmarks()).map_err(StepError::Answer)?;

        // Existence: the association's new landmarks are born as candidates first, and the
        // matched landmarks' likelihoods are taken at the predicted state (timed as part of
        // the update; the clock is read only when there is such work).
        let (deferred, likelihoods, births) = if self.manager.policy() == landmarks::Policy::Existence {
            let u0 = clock.start();
            let deferred = births(
                &mut self.candidates,
                &self.params,
                self.manager.model(),
                self.steps,
                &frame,
                &mut association.decisions,
            );
            let likelihoods = match_likelihoods(&frame, &association.decisions);
            (deferred, likelihoods, Some(u0.to(&clock.stop())))
        } else {
            (Vec::new(), Vec::new(), None)
        };
        hooks.associated(&frame, &association).map_err(StepError::Hook)?;

        let u0 = clock.start();
        // The pairings' NIS (the detector's evidence) and the update gate, at the predicted
        // state, as the update's first work (the hooks above saw the method's answer).
        let pairing_nis = pairing_nis(&frame, &association.decisions, self.params.update_gate);
        for &i in &pairing_nis.beyond_gate {
            association.decisions[i] = Decision::Rejected;
        }
        let gate_rejected = pairing_nis.beyond_gate.len();
        association.diag.pairings = association.diag.pairings.saturating_sub(gate_rejected);
        let update_n = self.filter.ekf().n_landmarks();
        let before = pose_and_covariance(self.filter.ekf());
        let measurement_ids = self.update_and_augment(z, &association.decisions)?;
        // What the update did to the pose (augmentation leaves it), for the detector.
        let after = pose_and_covariance(self.filter.ekf());
        let correction = divergence::pose_correction(&before.0, &before.1, &after.0, &after.1);
        let (removed, alarm) = self.manage_landmarks(
            z,
            &association.decisions,
            update_n,
            &likelihoods,
            &pairing_nis,
            correction,
        );
        self.steps += 1;
        if self.params.check_health {
            if let Filter::Compressed(c) = &mut self.filter {
                c.sync();
            }
            self.filter.ekf().check_health(1e-9).map_err(StepError::Health)?;
        }
        let global_update = self.filter.global_updates() > global_before;
        let end = clock.stop();
        Ok(StepOutcome {
            association,
            assoc,
            update: {
                let update = match births {
                    Some(b) => b.plus(&u0.to(&end)),
                    None => u0.to(&end),
                };
                match leave {
                    Some(g) => g.plus(&update),
                    None => update,
                }
            },
            end,
            update_n,
            measurement_ids,
            deferred,
            removed,
            alarm,
            global_update,
            gate_rejected,
        })
    }

    /// Landmark candidates outside the filter (policy `existence`).
    pub fn candidates(&self) -> &Candidates {
        &self.candidates
    }

    /// One batch update with the pairings, then one augmentation per `New` decision in
    /// measurement order. Returns, per measurement, the id of the landmark it was matched
    /// to or created as.
    fn update_and_augment<E>(
        &mut self,
        z: &[Vector2<f64>],
        decisions: &[Decision],
    ) -> Result<Vec<Option<u64>>, StepError<E>> {
        self.pairs.clear();
        self.pairs
            .extend(decisions.iter().zip(z).filter_map(|(d, zi)| match d {
                Decision::Matched(j) => Some((*j, *zi)),
                _ => None,
            }));
        let mut ids: Vec<Option<u64>> = decisions
            .iter()
            .map(|d| match d {
                Decision::Matched(j) => self.ids.get(*j).copied(),
                _ => None,
            })
            .collect();
        self.filter
            .update(&self.params.sensor, &self.pairs)
            .map_err(StepError::Ekf)?;
        for ((d, zi), id) in decisions.iter().zip(z).zip(ids.iter_mut()) {
            if *d == Decision::New {
                self.filter.augment(&self.params.sensor, zi);
                self.ids.push(self.next_id);
                *id = Some(self.next_id);
                self.next_id += 1;
            }
        }
        Ok(ids)
    }

    /// Landmark management after the update: removes the features the policy gives up,
    /// and feeds the divergence detector the scan's evidence (whether its alarm is up).
    /// `old` is the number of features before the step's new ones; `likelihoods` the
    /// matched features' (policy `existence`).
    fn manage_landmarks(
        &mut self,
        z: &[Vector2<f64>],
        decisions: &[Decision],
        old: usize,
        likelihoods: &[(usize, f64)],
        pairing_nis: &PairingNis,
        correction: (f64, u32),
    ) -> (Vec<RemovedLandmark>, bool) {
        let frame = self.filter.ekf().frame(z, &self.params.sensor);
        // Predicted visible once, for the misses and the detector's revisits alike.
        let visible = landmarks::visible(&frame, old, self.params.min_range, &self.params.landmarks);
        let missed = landmarks::missed_among(&frame, decisions, old, &visible, &self.params.landmarks);
        // Which of the `old` features a measurement was matched to, for the detector.
        let mut matched = vec![false; old];
        for d in decisions {
            if let Decision::Matched(j) = *d {
                if let Some(m) = matched.get_mut(j) {
                    *m = true;
                }
            }
        }
        let seen = self.landmarks_in_view(&visible, &matched, &missed);
        self.monitor.in_view(self.steps, &seen);
        let alarm = self.divergence_evidence(&matched, &missed, pairing_nis, correction);
        let likelihood = |j: usize| likelihoods.iter().find(|(k, _)| *k == j).map_or(0.0, |(_, g)| *g);
        let remove = self.manager.frame_with(
            self.steps,
            decisions,
            |j| missed.get(j).copied().unwrap_or(false),
            likelihood,
        );
        if remove.is_empty() {
            return (Vec::new(), alarm);
        }
        if let Filter::Compressed(c) = &mut self.filter {
            c.refresh(&remove);
        }
        let ekf = self.filter.ekf();
        let P = ekf.P();
        let gone = remove
            .iter()
            .map(|&j| {
                let m = ekf.landmark(j);
                RemovedLandmark {
                    index: j,
                    id: self.ids[j],
                    position: [m.x, m.y],
                    covariance: landmark_covariance(&P, j),
                }
            })
            .collect();
        self.filter.remove_landmarks(&remove);
        for &j in remove.iter().rev() {
            self.ids.remove(j);
        }
        (gone, alarm)
    }

    /// The established landmarks predicted visible after the update, whether matched, and
    /// whether the scan is conclusive for them (`missed`: no unpaired measurement near) —
    /// the detector's revisits.
    fn landmarks_in_view(
        &self,
        visible: &[usize],
        matched: &[bool],
        missed: &[bool],
    ) -> Vec<divergence::InView> {
        let tracks = self.manager.tracks();
        visible
            .iter()
            .filter(|&&j| {
                j < matched.len()
                    && tracks
                        .get(j)
                        .is_some_and(|t| t.hits >= self.params.divergence.min_hits)
            })
            .map(|&j| divergence::InView {
                id: self.ids[j],
                matched: matched[j],
                conclusive: matched[j] || missed.get(j).copied().unwrap_or(false),
            })
            .collect()
    }

    /// The scan's chances and misses of established landmarks, its pairings' NIS and the
    /// update's pose correction, into the detector.
    fn divergence_evidence(
        &mut self,
        matched: &[bool],
        missed: &[bool],
        pairing_nis: &PairingNis,
        correction: (f64, u32),
    ) -> bool {
        let (mut chances, mut misses) = (0u32, 0u32);
        for (j, t) in self.manager.tracks().iter().enumerate().take(missed.len()) {
            if t.hits >= self.params.divergence.min_hits && (matched[j] || missed[j]) {
                chances += 1;
                misses += u32::from(!matched[j]);
            }
        }
        self.monitor.frame(
            self.steps,
            divergence::Evidence {
                chances,
                misses,
                nis_sum: pairing_nis.sum,
                pairings: pairing_nis.pairings,
                correction: correction.0,
                correction_dof: correction.1,
            },
        )
    }

    /// What the divergence detector said so far.
    pub fn divergence(&self) -> DivergenceReport {
        self.monitor.report()
    }

    /// The filter.
    pub fn ekf(&self) -> &Ekf {
        self.filter.ekf()
    }

    /// Brings the whole state up to date: with the compressed EKF, a global update (the
    /// landmarks outside the local area are otherwise as of the last one); nothing to do
    /// for the full EKF. Call it before reading the whole map (the final map, outputs).
    /// Whether it did a global update.
    pub fn sync(&mut self) -> bool {
        match &mut self.filter {
            Filter::Full(_) => false,
            Filter::Compressed(c) => c.sync(),
        }
    }

    /// The compressed filter's counts (`None` for the full EKF).
    pub fn compressed_stats(&self) -> Option<crate::ekf::compressed::CompressedStats> {
        match &self.filter {
            Filter::Full(_) => None,
            Filter::Compressed(c) => Some(c.stats()),
        }
    }

    /// The `id` of each feature, in state order.
    pub fn ids(&self) -> &[u64] {
        &self.ids
    }

    /// The landmark track of each feature, in state order.
    pub fn tracks(&self) -> &[Track] {
        self.manager.tracks()
    }

    pub fn params(&self) -> &Params<M> {
        &self.params
    }

    /// The sensor model.
    pub fn sensor(&self) -> &RangeBearing {
        &self.params.sensor
    }
}

/// The candidates' part of scan `index` (policy `existence`); returns the deferred mask.
fn births<M>(
    candidates: &mut Candidates,
    p: &Params<M>,
    model: &existence::ExistenceModel,
    index: usize,
    frame: &Frame<'_>,
    decisions: &mut [Decision],
) -> Vec<bool> {
    let pose = Vector3::new(frame.x[0], frame.x[1], frame.x[2]);
    let visible =
        |lm: &Vector2<f64>| landmarks::predicted_visible(&p.sensor, p.min_range, &p.landmarks, &pose, lm);
    candidates
        .frame(index, frame, decisions, model, &p.landmarks, visible)
        .deferred
}

/// Per matched feature `j`, the likelihood `N(z; ẑ_j, S_j)` of its measurement at the
/// predicted state (the individual EKF model).
fn match_likelihoods(frame: &Frame<'_>, decisions: &[Decision]) -> Vec<(usize, f64)> {
    let Some((pairs, model)) = matched_model(frame, decisions) else {
        return Vec::new();
    };
    pairs
        .iter()
        .enumerate()
        .map(|(l, &(i, j))| {
            let v = model.innovation(&frame.z[i], l);
            (j, existence::likelihood(&v, &model.s_block(l, l)))
        })
        .collect()
}

/// The frame's pairings and the individual EKF model of their features at the predicted
/// state (feature `l` of the model is the `l`-th pairing's; a hypothesis pairs each
/// feature once). `None` when the model cannot be built.
fn matched_model<'a>(
    frame: &Frame<'a>,
    decisions: &[Decision],
) -> Option<(Vec<(usize, usize)>, EkfModel<'a>)> {
    let pairs = crate::assoc::matched_pairs(decisions);
    let features: Vec<usize> = pairs.iter().map(|p| p.1).collect();
    let model = EkfModel::new(frame, &features).ok()?;
    Some((pairs, model))
}

/// `[σxx, σxy, σyy]` of landmark `j` in `P`.
pub fn landmark_covariance(P: &DMatrixView<'_, f64>, j: usize) -> [f64; 3] {
    let k = 3 + 2 * j;
    [P[(k, k)], P[(k, k + 1)], P[(k + 1, k + 1)]]
}

/// The association of `frame`, timed, stopped when `abort` says so or the budget is spent.
fn associate(
    frame: &Frame<'_>,
    associator: &dyn Associator,
    scene: Option<&crate::assoc::lr::Scene>,
    clock: &dyn Clock,
    budget: Option<Duration>,
    abort: &dyn Stop,
) -> (Result<Association, AssocError>, Span) {
    let a0 = clock.start();
    let a = match budget {
        Some(b) => {
            let stop = || abort.stop() || clock.now().saturating_sub(a0.wall) > b;
            associator.associate_in(frame, scene, &stop)
        }
        None => associator.associate_in(frame, scene, abort),
    };
    let a1 = clock.stop();
    (a, a0.to(&a1))
}

/// Checks that an associator's answer fits the frame: one decision per measurement, every
/// match to an existing feature, no feature twice.
pub fn check_answer(a: &Association, m: usize, n: usize) -> Result<(), String> {
    if a.decisions.len() != m {
        return Err(format!("{} decisions for {m} measurements", a.decisions.len()));
    }
    let mut used = vec![false; n];
    for (i, d) in a.decisions.iter().enumerate() {
        if let Decision::Matched(j) = *d {
            if j >= n {
                return Err(format!(
                    "measurement {i} matched to feature {j}, but the map has {n} features"
                ));
            }
            if std::mem::replace(&mut used[j], true) {
                return Err(format!("feature {j} is matched twice"));
            }
        }
    }
    Ok(())
}

/// The individual NIS of the frame's pairings under the EKF model at the predicted state
/// (for the divergence detector, and the update gate `gate` if any; a pairing whose NIS
/// cannot be computed is left out).
fn pairing_nis(frame: &Frame<'_>, decisions: &[Decision], gate: Option<f64>) -> PairingNis {
    let mut out = PairingNis::default();
    let Some((pairs, model)) = matched_model(frame, decisions) else {
        return out;
    };
    for (l, &(i, _)) in pairs.iter().enumerate() {
        let nis = crate::assoc::gating::nis2(&model.innovation(&frame.z[i], l), &model.s_block(l, l));
        if let Some(v) = nis.ok().filter(|v| v.is_finite()) {
            out.sum += v;
            out.pairings += 1;
            if gate.is_some_and(|g| v > g) {
                out.beyond_gate.push(i);
            }
        }
    }
    out
}

/// The vehicle's pose and its covariance block.
fn pose_and_covariance(ekf: &Ekf) -> (Vector3<f64>, Matrix3<f64>) {
    (ekf.pose(), ekf.P().fixed_view::<3, 3>(0, 0).into_owned())
}

/// [`pairing_nis`]: the sum of the pairings' NIS, their number, and the measurements whose
/// pairing is beyond the update gate.
#[derive(Default)]
struct PairingNis {
    sum: f64,
    pairings: u32,
    beyond_gate: Vec<usize>,
}
