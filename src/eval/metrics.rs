//! Association metrics against ground truth (the paper's Eqs. 23–27), vehicle NEES and the
//! calibration of the joint-compatibility test.
//!
//! Everything here is a pure function of the decisions, the ground truth of the
//! measurements and the origins of the map features, so it can be checked on scripted
//! sequences.
//!
//! Classification of one measurement with true landmark `t` (`None` for clutter) and
//! decision `d`, given the map before this frame's new features are added:
//!
//! | decision | truth | outcome |
//! |---|---|---|
//! | `Matched(j)` | feature `j` was created from `t` | TP |
//! | `Matched(j)` | feature `j` was created from another landmark or from clutter, or the measurement is clutter | FP |
//! | `New` / `Rejected` | `t` is not in the map yet, or the measurement is clutter | TN |
//! | `New` / `Rejected` | `t` is already in the map | FN |
//!
//! The rates divide by the total number of decisions, as the paper does (Eqs. 23–26:
//! `TPR = TP / (TP + TN + FP + FN)` etc.), so `TPR + TNR + FPR + FNR = 1`; the association
//! accuracy is `AA = (TP + TN) / (TP + TN + FP + FN)` (Eq. 27).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::assoc::cdt::{CdtConfig, CdtModel, CovarianceMode};
use crate::assoc::gating::chi2_quantile;
use crate::assoc::linear::{joint_nis_direct, EkfModel};
use crate::assoc::{AssocError, Decision, Frame, JointModel};
use crate::geometry::wrap_angle;

/// Errors of the bookkeeping: decisions that do not fit the frame or the map.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    #[error("{decisions} decisions for {measurements} measurements")]
    DecisionCount { decisions: usize, measurements: usize },
    #[error("measurement {measurement} matched to feature {feature}, but the map has {n_features} features")]
    FeatureOutOfRange {
        measurement: usize,
        feature: usize,
        n_features: usize,
    },
    #[error("feature {feature} is matched by measurements {first} and {second}")]
    DoubleMatch {
        feature: usize,
        first: usize,
        second: usize,
    },
    #[error("joint model: {0}")]
    Assoc(#[from] AssocError),
}

/// The outcome of one association decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Correct pairing.
    TP,
    /// Correctly left unpaired (new landmark or clutter).
    TN,
    /// Wrong pairing.
    FP,
    /// Missed pairing: left unpaired although its landmark is in the map.
    FN,
}

/// Counts of the four outcomes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub tp: u64,
    pub tn: u64,
    pub fp: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
}

impl Counts {
    /// Number of decisions counted.
    pub fn total(&self) -> u64 {
        self.tp + self.tn + self.fp + self.fn_
    }
    /// Adds one outcome.
    pub fn add(&mut self, o: Outcome) {
        match o {
            Outcome::TP => self.tp += 1,
            Outcome::TN => self.tn += 1,
            Outcome::FP => self.fp += 1,
            Outcome::FN => self.fn_ += 1,
        }
    }
    /// The rates of Eqs. 23–27; all zero when nothing was counted.
    pub fn rates(&self) -> Rates {
        let n = self.total();
        if n == 0 {
            return Rates::default();
        }
        let n = n as f64;
        Rates {
            tpr: self.tp as f64 / n,
            tnr: self.tn as f64 / n,
            fpr: self.fp as f64 / n,
            fnr: self.fn_ as f64 / n,
            aa: (self.tp + self.tn) as f64 / n,
        }
    }
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, o: Counts) {
        self.tp += o.tp;
        self.tn += o.tn;
        self.fp += o.fp;
        self.fn_ += o.fn_;
    }
}

impl FromIterator<Outcome> for Counts {
    fn from_iter<I: IntoIterator<Item = Outcome>>(iter: I) -> Self {
        let mut c = Counts::default();
        for o in iter {
            c.add(o);
        }
        c
    }
}

/// TPR, TNR, FPR, FNR (Eqs. 23–26, each over all decisions) and AA (Eq. 27).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Rates {
    pub tpr: f64,
    pub tnr: f64,
    pub fpr: f64,
    pub fnr: f64,
    pub aa: f64,
}

/// Which true landmark (or clutter) each map feature was created from, in feature order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapOrigins {
    features: Vec<Option<usize>>,
    /// For each true landmark in the map, its features in creation order.
    by_landmark: BTreeMap<usize, Vec<usize>>,
}

impl MapOrigins {
    /// An empty map.
    pub fn new() -> Self {
        MapOrigins::default()
    }
    /// Number of map features.
    pub fn len(&self) -> usize {
        self.features.len()
    }
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
    /// Origin of feature `j`: `Some(Some(t))` landmark `t`, `Some(None)` clutter.
    pub fn origin(&self, j: usize) -> Option<Option<usize>> {
        self.features.get(j).copied()
    }
    /// Origins of all features, in feature order.
    pub fn origins(&self) -> &[Option<usize>] {
        &self.features
    }
    /// Whether landmark `t` has a feature.
    pub fn contains(&self, t: usize) -> bool {
        self.by_landmark.contains_key(&t)
    }
    /// The first (oldest) feature created from landmark `t`.
    pub fn first_feature(&self, t: usize) -> Option<usize> {
        self.by_landmark.get(&t).and_then(|v| v.first().copied())
    }
    /// Appends a feature created from a measurement with truth `origin`; returns its index.
    pub fn push(&mut self, origin: Option<usize>) -> usize {
        let j = self.features.len();
        self.features.push(origin);
        if let Some(t) = origin {
            self.by_landmark.entry(t).or_default().push(j);
        }
        j
    }
    /// Removes features `js` (strictly ascending), as landmark management removes them
    /// from the filter; later features shift down. Returns what the removed features were.
    pub fn remove(&mut self, js: &[usize]) -> Removed {
        let mut out = Removed::default();
        for &j in js.iter().rev() {
            if j >= self.features.len() {
                continue;
            }
            match self.features.remove(j) {
                None => out.clutter += 1,
                Some(t) => {
                    let list = self.by_landmark.entry(t).or_default();
                    if list.len() > 1 {
                        out.duplicate += 1;
                    } else {
                        out.landmark += 1;
                    }
                    list.pop();
                }
            }
        }
        self.by_landmark.clear();
        for (j, o) in self.features.iter().enumerate() {
            if let Some(t) = *o {
                self.by_landmark.entry(t).or_default().push(j);
            }
        }
        out
    }

    /// Duplicate features: over all landmarks, features beyond the first.
    pub fn duplicates(&self) -> usize {
        self.by_landmark.values().map(|v| v.len() - 1).sum()
    }
    /// Landmarks with two or more features.
    pub fn duplicated_landmarks(&self) -> usize {
        self.by_landmark.values().filter(|v| v.len() > 1).count()
    }
    /// Features created from clutter.
    pub fn clutter_features(&self) -> usize {
        self.features.iter().filter(|o| o.is_none()).count()
    }
}

/// What landmark management removed, by the origin of the features.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Removed {
    /// Features created from clutter.
    pub clutter: u64,
    /// Features of a landmark that had another feature (duplicates).
    pub duplicate: u64,
    /// A landmark's only feature (the landmark left the map).
    pub landmark: u64,
}

impl Removed {
    pub fn total(&self) -> u64 {
        self.clutter + self.duplicate + self.landmark
    }
}

impl std::ops::AddAssign for Removed {
    fn add_assign(&mut self, o: Removed) {
        self.clutter += o.clutter;
        self.duplicate += o.duplicate;
        self.landmark += o.landmark;
    }
}

/// Classifies each decision of a frame (see the module docs) against the map *before* the
/// frame's new features are added.
///
/// Errors: a decision count that differs from the measurement count, a match to a feature
/// that does not exist, or two measurements matched to one feature.
pub fn classify(
    decisions: &[Decision],
    truth: &[Option<usize>],
    origins: &MapOrigins,
) -> Result<Vec<Outcome>, MetricsError> {
    if decisions.len() != truth.len() {
        return Err(MetricsError::DecisionCount {
            decisions: decisions.len(),
            measurements: truth.len(),
        });
    }
    let mut matched_by: BTreeMap<usize, usize> = BTreeMap::new();
    let mut out = Vec::with_capacity(decisions.len());
    for (i, (d, t)) in decisions.iter().zip(truth).enumerate() {
        let o = match *d {
            Decision::Matched(j) => {
                let Some(fo) = origins.origin(j) else {
                    return Err(MetricsError::FeatureOutOfRange {
                        measurement: i,
                        feature: j,
                        n_features: origins.len(),
                    });
                };
                if let Some(first) = matched_by.insert(j, i) {
                    return Err(MetricsError::DoubleMatch {
                        feature: j,
                        first,
                        second: i,
                    });
                }
                match (t, fo) {
                    (Some(t), Some(f)) if *t == f => Outcome::TP,
                    _ => Outcome::FP,
                }
            }
            Decision::New | Decision::Rejected => match t {
                Some(t) if origins.contains(*t) => Outcome::FN,
                _ => Outcome::TN,
            },
        };
        out.push(o);
    }
    Ok(out)
}

/// Scores one frame and then records its `New` decisions as features, in measurement
/// order (the order an EKF-SLAM augments them). Returns the frame's counts.
pub fn score_frame(
    decisions: &[Decision],
    truth: &[Option<usize>],
    origins: &mut MapOrigins,
) -> Result<Counts, MetricsError> {
    let counts: Counts = classify(decisions, truth, origins)?.into_iter().collect();
    for (d, t) in decisions.iter().zip(truth) {
        if *d == Decision::New {
            origins.push(*t);
        }
    }
    Ok(counts)
}

/// Why measurements were left unpaired although their landmark was in the map (false
/// negatives), each FN counted once, under the first cause that applies in this order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FnCauses {
    /// No feature of its landmark was considered: outside the local region (Eq. 7).
    pub outside_region: u64,
    /// Every considered feature of its landmark is individually incompatible (NIS above the
    /// gate), and the measurement became a new feature (a duplicate).
    pub individually_incompatible: u64,
    /// Individually incompatible with its landmark's features, and rejected as noise by
    /// the augmented threshold (`G_d < m ≤ G_a`, or compatible with another feature).
    pub rejected_as_noise: u64,
    /// Compatible with a feature of its landmark, but every such feature was paired with
    /// another measurement of the frame (by another group, or within the same search).
    pub feature_taken: u64,
    /// Compatible with a free feature of its landmark, but the chosen hypothesis leaves it
    /// unpaired: lost in the joint test.
    pub lost_joint_test: u64,
}

impl FnCauses {
    pub fn total(&self) -> u64 {
        self.outside_region
            + self.individually_incompatible
            + self.rejected_as_noise
            + self.feature_taken
            + self.lost_joint_test
    }
}

impl std::ops::AddAssign for FnCauses {
    fn add_assign(&mut self, o: FnCauses) {
        self.outside_region += o.outside_region;
        self.individually_incompatible += o.individually_incompatible;
        self.rejected_as_noise += o.rejected_as_noise;
        self.feature_taken += o.feature_taken;
        self.lost_joint_test += o.lost_joint_test;
    }
}

/// What kind of wrong pairing each false positive is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FpCauses {
    /// A real measurement paired with a feature of another landmark.
    pub wrong_landmark: u64,
    /// A clutter measurement paired with a feature.
    pub clutter_matched: u64,
    /// A real measurement paired with a feature created from clutter.
    pub clutter_feature: u64,
}

impl FpCauses {
    pub fn total(&self) -> u64 {
        self.wrong_landmark + self.clutter_matched + self.clutter_feature
    }
}

impl std::ops::AddAssign for FpCauses {
    fn add_assign(&mut self, o: FpCauses) {
        self.wrong_landmark += o.wrong_landmark;
        self.clutter_matched += o.clutter_matched;
        self.clutter_feature += o.clutter_feature;
    }
}

/// The outcomes of a frame explained: [`FnCauses`], [`FpCauses`], and the true positives
/// that went to a duplicate feature of the right landmark (correct by Eq. 23, but a sign
/// of a split landmark).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Explained {
    pub fn_causes: FnCauses,
    pub fp_causes: FpCauses,
    pub tp_duplicate: u64,
}

impl std::ops::AddAssign for Explained {
    fn add_assign(&mut self, o: Explained) {
        self.fn_causes += o.fn_causes;
        self.fp_causes += o.fp_causes;
        self.tp_duplicate += o.tp_duplicate;
    }
}

/// The features whose view [`explain_frame`] needs: every feature of the landmarks of the
/// measurements that are false negatives (ascending), given the frame's `outcomes`.
pub fn features_to_explain(
    outcomes: &[Outcome],
    truth: &[Option<usize>],
    origins: &MapOrigins,
) -> Vec<usize> {
    let mut out: Vec<usize> = outcomes
        .iter()
        .zip(truth)
        .filter(|(o, _)| **o == Outcome::FN)
        .filter_map(|(_, t)| *t)
        .flat_map(|t| origins.by_landmark.get(&t).into_iter().flatten().copied())
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// Explains a frame's outcomes (from [`classify`], against the map before its new
/// features): the cause of every FN and the kind of every FP (see [`FnCauses`],
/// [`FpCauses`]). `view` is the method's view of the features `features`
/// ([`features_to_explain`]), measurement by measurement.
pub fn explain_frame(
    decisions: &[Decision],
    truth: &[Option<usize>],
    outcomes: &[Outcome],
    origins: &MapOrigins,
    features: &[usize],
    view: &crate::assoc::IndividualView,
) -> Explained {
    let mut e = Explained::default();
    let taken: std::collections::BTreeSet<usize> = decisions
        .iter()
        .filter_map(|d| match d {
            Decision::Matched(j) => Some(*j),
            _ => None,
        })
        .collect();
    for (i, ((d, t), o)) in decisions.iter().zip(truth).zip(outcomes).enumerate() {
        match o {
            Outcome::TP => {
                if let (Decision::Matched(j), Some(t)) = (d, t) {
                    if origins.first_feature(*t) != Some(*j) {
                        e.tp_duplicate += 1;
                    }
                }
            }
            Outcome::FP => {
                let Decision::Matched(j) = d else { continue };
                match (t, origins.origin(*j).flatten()) {
                    (None, _) => e.fp_causes.clutter_matched += 1,
                    (Some(_), None) => e.fp_causes.clutter_feature += 1,
                    (Some(_), Some(_)) => e.fp_causes.wrong_landmark += 1,
                }
            }
            Outcome::FN => {
                let Some(t) = t else { continue };
                let own: Vec<(usize, usize)> = origins
                    .by_landmark
                    .get(t)
                    .into_iter()
                    .flatten()
                    .filter_map(|&j| features.binary_search(&j).ok().map(|k| (j, k)))
                    .collect();
                let considered: Vec<(usize, usize)> =
                    own.iter().copied().filter(|&(_, k)| view.considered[k]).collect();
                let c = &mut e.fn_causes;
                if considered.is_empty() {
                    c.outside_region += 1;
                    continue;
                }
                let compatible: Vec<usize> = considered
                    .iter()
                    .filter(|&&(_, k)| {
                        view.nis
                            .get(i)
                            .and_then(|r| r.get(k))
                            .is_some_and(|&v| v <= view.gate)
                    })
                    .map(|&(j, _)| j)
                    .collect();
                if compatible.is_empty() {
                    if *d == Decision::Rejected {
                        c.rejected_as_noise += 1;
                    } else {
                        c.individually_incompatible += 1;
                    }
                } else if compatible.iter().all(|j| taken.contains(j)) {
                    c.feature_taken += 1;
                } else {
                    c.lost_joint_test += 1;
                }
            }
            Outcome::TN => {}
        }
    }
    e
}

/// The ground-truth hypothesis of a frame: `(measurement, feature)` for every measurement
/// whose true landmark is in the map, paired with that landmark's first feature.
pub fn true_hypothesis(truth: &[Option<usize>], origins: &MapOrigins) -> Vec<(usize, usize)> {
    truth
        .iter()
        .enumerate()
        .filter_map(|(i, t)| t.and_then(|t| origins.first_feature(t)).map(|j| (i, j)))
        .collect()
}

/// Vehicle NEES `eᵀ P⁻¹ e` with `e = true − estimate` (heading wrapped); `None` when `P`
/// is not positive definite (e.g. the exactly known start pose).
pub fn nees(true_pose: &Vector3<f64>, est_pose: &Vector3<f64>, P: &Matrix3<f64>) -> Option<f64> {
    let mut e = true_pose - est_pose;
    e.z = wrap_angle(e.z);
    let chol = nalgebra::Cholesky::new(*P)?;
    let v = e.dot(&chol.solve(&e));
    v.is_finite().then_some(v)
}

/// Acceptance bands for a 3-dof NEES.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct NeesBands {
    /// Two-sided 95% band `[χ²₃(0.025), χ²₃(0.975)]` ≈ [0.216, 9.348].
    pub two_sided: (f64, f64),
    /// One-sided bound `χ²₃(0.95)` ≈ 7.815.
    pub one_sided: f64,
}

impl Default for NeesBands {
    fn default() -> Self {
        NeesBands {
            two_sided: (chi2_quantile(0.025, 3), chi2_quantile(0.975, 3)),
            one_sided: chi2_quantile(0.95, 3),
        }
    }
}

/// Summary of a sequence of NEES values of a consistent filter's 3-dof pose error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct NeesSummary {
    /// Values summarised (steps where the NEES was defined).
    pub count: u64,
    /// Mean NEES (3 for a consistent filter).
    pub mean: f64,
    /// Share inside the two-sided 95% band (0.95 for a consistent filter).
    pub share_two_sided_95: f64,
    /// Share at or below `χ²₃(0.95)` (0.95 for a consistent filter).
    pub share_below_95: f64,
}

impl NeesSummary {
    /// Summarises `values` in the given order (summation order is part of the result).
    pub fn of(values: impl IntoIterator<Item = f64>, bands: &NeesBands) -> NeesSummary {
        let (mut n, mut sum, mut inside, mut below) = (0u64, 0.0, 0u64, 0u64);
        for v in values {
            n += 1;
            sum += v;
            if v >= bands.two_sided.0 && v <= bands.two_sided.1 {
                inside += 1;
            }
            if v <= bands.one_sided {
                below += 1;
            }
        }
        if n == 0 {
            return NeesSummary::default();
        }
        let nf = n as f64;
        NeesSummary {
            count: n,
            mean: sum / nf,
            share_two_sided_95: inside as f64 / nf,
            share_below_95: below as f64 / nf,
        }
    }
}

/// A joint model whose calibration is evaluated: does its joint-compatibility test accept
/// the true hypothesis?
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JcModel {
    /// EKF joint compatibility: `h` linearised at the predicted state
    /// ([`crate::assoc::linear::EkfModel`], Neira & Tardós 2001; Eq. 5 of the paper).
    EkfJc,
    /// Central-difference joint compatibility over the joint covariance of the pose and the
    /// paired features ([`crate::assoc::cdt::CdtModel`] with [`CovarianceMode::Joint`]).
    CdjcJoint,
    /// Central-difference joint compatibility with the paper's block-diagonal covariance
    /// `blockdiag(P_V, P_F1, …)` (Eq. 9; [`CovarianceMode::BlockDiagonal`]).
    CdjcBlockDiagonal,
}

impl JcModel {
    /// Every model available in this build.
    pub const ALL: &'static [JcModel] = &[JcModel::EkfJc, JcModel::CdjcJoint, JcModel::CdjcBlockDiagonal];

    /// Name for reports and CSV columns.
    pub fn name(self) -> &'static str {
        match self {
            JcModel::EkfJc => "ekf-jc",
            JcModel::CdjcJoint => "cdjc-joint",
            JcModel::CdjcBlockDiagonal => "cdjc-block-diagonal",
        }
    }

    /// The model over map features `features` of `frame` (local index = position). The
    /// central-difference models use the default step `h = √3`.
    pub fn build<'a>(
        self,
        frame: &Frame<'a>,
        features: &[usize],
    ) -> Result<Box<dyn JointModel + 'a>, AssocError> {
        Ok(match self {
            JcModel::EkfJc => Box::new(EkfModel::new(frame, features)?),
            JcModel::CdjcJoint => Box::new(CdtModel::new(
                frame,
                features,
                &CdtConfig {
                    covariance: CovarianceMode::Joint,
                    ..CdtConfig::default()
                },
            )?),
            JcModel::CdjcBlockDiagonal => Box::new(CdtModel::new(
                frame,
                features,
                &CdtConfig {
                    covariance: CovarianceMode::BlockDiagonal,
                    ..CdtConfig::default()
                },
            )?),
        })
    }
}

/// Result of testing the true hypothesis of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct JcCheck {
    /// Pairings in the true hypothesis.
    pub k: usize,
    /// Its joint NIS `D_true` (Eq. 3).
    pub nis: f64,
    /// `χ²(2k, confidence)`.
    pub threshold: f64,
    /// `D_true ≤ threshold`.
    pub accepted: bool,
}

/// Tests the true hypothesis of `frame` (ground truth `truth`, map `origins`) with
/// `model` at `confidence`; `None` when no measurement's landmark is in the map yet.
pub fn check_true_hypothesis(
    model: JcModel,
    frame: &Frame<'_>,
    truth: &[Option<usize>],
    origins: &MapOrigins,
    confidence: f64,
) -> Result<Option<JcCheck>, MetricsError> {
    if truth.len() != frame.z.len() {
        return Err(MetricsError::DecisionCount {
            decisions: truth.len(),
            measurements: frame.z.len(),
        });
    }
    let hyp = true_hypothesis(truth, origins);
    if hyp.is_empty() {
        return Ok(None);
    }
    let features: Vec<usize> = hyp.iter().map(|&(_, j)| j).collect();
    let jm = model.build(frame, &features)?;
    let mut pairs = vec![None; frame.z.len()];
    for (local, &(i, _)) in hyp.iter().enumerate() {
        pairs[i] = Some(local);
    }
    let nis = joint_nis_direct(jm.as_ref(), frame.z, &pairs)?;
    let k = hyp.len();
    let threshold = chi2_quantile(confidence, 2 * k);
    Ok(Some(JcCheck {
        k,
        nis,
        threshold,
        accepted: nis <= threshold,
    }))
}

/// Share of accepted true hypotheses among the frames that had one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct JcSummary {
    /// Frames with a non-empty true hypothesis.
    pub tested: u64,
    /// Of those, accepted by the test.
    pub accepted: u64,
    /// `accepted / tested` (0 when nothing was tested); `confidence` for a calibrated test.
    pub share: f64,
}

impl JcSummary {
    pub fn of<'c>(checks: impl IntoIterator<Item = &'c JcCheck>) -> JcSummary {
        let (mut tested, mut accepted) = (0u64, 0u64);
        for c in checks {
            tested += 1;
            accepted += u64::from(c.accepted);
        }
        JcSummary {
            tested,
            accepted,
            share: if tested == 0 {
                0.0
            } else {
                accepted as f64 / tested as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BearingConvention, RangeBearing};
    use approx::assert_relative_eq;
    use nalgebra::{DMatrix, DVector, Vector2};
    use Decision::{Matched, New, Rejected};

    /// A scripted sequence with every outcome, clutter and a duplicate feature; the expected
    /// outcomes are worked out by hand from the definitions in the module docs.
    #[test]
    fn scripted_sequence_counts_every_outcome() {
        let mut map = MapOrigins::new();
        // Frame 1, empty map: landmarks 0 and 1 and one clutter, all new.
        let f1 = classify(&[New, New, New], &[Some(0), Some(1), None], &map);
        assert_eq!(f1, Ok(vec![Outcome::TN, Outcome::TN, Outcome::TN]));
        let c1 = score_frame(&[New, New, New], &[Some(0), Some(1), None], &mut map);
        assert_eq!(
            c1,
            Ok(Counts {
                tp: 0,
                tn: 3,
                fp: 0,
                fn_: 0
            })
        );
        // Map: f0 ← 0, f1 ← 1, f2 ← clutter.
        assert_eq!(map.origins(), &[Some(0), Some(1), None]);

        // Frame 2: 0 → f0 (TP); 1 → f2, the clutter feature (FP); landmark 2 new (TN);
        // a clutter measurement matched to f1 (FP).
        let d2 = [Matched(0), Matched(2), New, Matched(1)];
        let t2 = [Some(0), Some(1), Some(2), None];
        assert_eq!(
            classify(&d2, &t2, &map),
            Ok(vec![Outcome::TP, Outcome::FP, Outcome::TN, Outcome::FP])
        );
        assert_eq!(
            score_frame(&d2, &t2, &mut map),
            Ok(Counts {
                tp: 1,
                tn: 1,
                fp: 2,
                fn_: 0
            })
        );
        // f3 ← 2.

        // Frame 3: landmark 0 declared new although in the map (FN, creates duplicate f4);
        // 2 rejected although in the map (FN); 1 matched to f0 of landmark 0 (FP);
        // landmark 3 rejected, not in the map (TN); a rejected clutter (TN).
        let d3 = [New, Rejected, Matched(0), Rejected, Rejected];
        let t3 = [Some(0), Some(2), Some(1), Some(3), None];
        assert_eq!(
            classify(&d3, &t3, &map),
            Ok(vec![
                Outcome::FN,
                Outcome::FN,
                Outcome::FP,
                Outcome::TN,
                Outcome::TN
            ])
        );
        assert_eq!(
            score_frame(&d3, &t3, &mut map),
            Ok(Counts {
                tp: 0,
                tn: 2,
                fp: 1,
                fn_: 2
            })
        );

        // Frame 4: landmark 0 matched to its duplicate f4: still a correct pairing.
        assert_eq!(
            score_frame(&[Matched(4)], &[Some(0)], &mut map),
            Ok(Counts {
                tp: 1,
                tn: 0,
                fp: 0,
                fn_: 0
            })
        );

        assert_eq!(map.origins(), &[Some(0), Some(1), None, Some(2), Some(0)]);
        assert_eq!(map.duplicates(), 1);
        assert_eq!(map.duplicated_landmarks(), 1);
        assert_eq!(map.clutter_features(), 1);
        assert_eq!(map.first_feature(0), Some(0));

        let mut total = Counts::default();
        for c in [
            Counts {
                tp: 0,
                tn: 3,
                fp: 0,
                fn_: 0,
            },
            Counts {
                tp: 1,
                tn: 1,
                fp: 2,
                fn_: 0,
            },
            Counts {
                tp: 0,
                tn: 2,
                fp: 1,
                fn_: 2,
            },
            Counts {
                tp: 1,
                tn: 0,
                fp: 0,
                fn_: 0,
            },
        ] {
            total += c;
        }
        assert_eq!(total.total(), 13);
        let r = total.rates();
        assert_relative_eq!(r.tpr, 2.0 / 13.0);
        assert_relative_eq!(r.tnr, 6.0 / 13.0);
        assert_relative_eq!(r.fpr, 3.0 / 13.0);
        assert_relative_eq!(r.fnr, 2.0 / 13.0);
        assert_relative_eq!(r.aa, 8.0 / 13.0);
        assert_relative_eq!(r.tpr + r.tnr + r.fpr + r.fnr, 1.0, epsilon = 1e-12);
        assert_eq!(Counts::default().rates(), Rates::default());
    }

    #[test]
    fn classify_rejects_answers_that_do_not_fit() {
        let mut map = MapOrigins::new();
        map.push(Some(0));
        map.push(Some(1));
        assert!(matches!(
            classify(&[New], &[Some(0), Some(1)], &map),
            Err(MetricsError::DecisionCount {
                decisions: 1,
                measurements: 2
            })
        ));
        assert!(matches!(
            classify(&[Matched(2)], &[Some(0)], &map),
            Err(MetricsError::FeatureOutOfRange { feature: 2, .. })
        ));
        assert!(matches!(
            classify(&[Matched(1), Matched(1)], &[Some(0), Some(1)], &map),
            Err(MetricsError::DoubleMatch {
                feature: 1,
                first: 0,
                second: 1
            })
        ));
        // A failed frame leaves the map alone.
        assert!(score_frame(
            &[Matched(1), New, Matched(1)],
            &[Some(1), Some(5), None],
            &mut map
        )
        .is_err());
        assert_eq!(map.len(), 2);
    }

    #[test]
    fn true_hypothesis_pairs_known_landmarks_with_their_first_feature() {
        let mut map = MapOrigins::new();
        for o in [Some(4), None, Some(7), Some(4)] {
            map.push(o);
        }
        assert_eq!(
            true_hypothesis(&[Some(4), None, Some(9), Some(7)], &map),
            vec![(0, 0), (3, 2)]
        );
        assert!(true_hypothesis(&[None, Some(1)], &map).is_empty());
    }

    #[test]
    fn nees_known_answers() {
        let P = Matrix3::from_diagonal(&Vector3::new(1.0, 4.0, 0.01));
        let est = Vector3::new(0.0, 0.0, 0.0);
        let v = nees(&Vector3::new(1.0, 2.0, 0.1), &est, &P);
        assert_relative_eq!(v.unwrap_or(f64::NAN), 3.0, epsilon = 1e-12);
        // The heading error wraps: π − 0.05 against −π + 0.05 is 0.1 apart, not 2π − 0.1.
        let P = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.01));
        let v = nees(
            &Vector3::new(0.0, 0.0, std::f64::consts::PI - 0.05),
            &Vector3::new(0.0, 0.0, -std::f64::consts::PI + 0.05),
            &P,
        );
        assert_relative_eq!(v.unwrap_or(f64::NAN), 1.0, epsilon = 1e-9);
        assert_eq!(nees(&est, &est, &Matrix3::zeros()), None);
    }

    #[test]
    fn nees_summary_counts_band_membership() {
        let bands = NeesBands::default();
        assert_relative_eq!(bands.two_sided.0, 0.2158, epsilon = 1e-4);
        assert_relative_eq!(bands.two_sided.1, 9.3484, epsilon = 1e-4);
        assert_relative_eq!(bands.one_sided, 7.8147, epsilon = 1e-4);
        let s = NeesSummary::of([0.1, 1.0, 3.0, 8.0, 10.0], &bands);
        assert_eq!(s.count, 5);
        assert_relative_eq!(s.mean, 22.1 / 5.0);
        assert_relative_eq!(s.share_two_sided_95, 3.0 / 5.0);
        assert_relative_eq!(s.share_below_95, 3.0 / 5.0);
        assert_eq!(NeesSummary::of([], &bands), NeesSummary::default());
    }

    /// One landmark straight ahead at 10 m with a diagonal covariance: by hand,
    /// `Hx = [[−1, 0, 0], [0, −0.1, −1]]`, `Hl = [[1, 0], [0, 0.1]]`, so
    /// `S = diag(px + pl + σr², 0.01 px + pφ + 0.01 pl + σb²)`.
    #[test]
    fn true_hypothesis_test_known_answer_for_every_model() {
        let (px, pphi, pl, sr, sb) = (0.04, 0.001, 0.09, 0.1, 0.02);
        let x = DVector::from_vec(vec![0.0, 0.0, 0.0, 10.0, 0.0]);
        let P = DMatrix::from_diagonal(&DVector::from_vec(vec![px, px, pphi, pl, pl]));
        let sensor = RangeBearing::new(BearingConvention::Vehicle, sr, sb, 30.0);
        let s11 = px + pl + sr * sr;
        let s22 = 0.01 * px + pphi + 0.01 * pl + sb * sb;
        let mut origins = MapOrigins::new();
        origins.push(Some(3));
        for (dr, db) in [(0.3, 0.05), (1.5, 0.2)] {
            let z = [Vector2::new(10.0 + dr, db), Vector2::new(5.0, 0.3)];
            let frame = Frame {
                x: x.as_view(),
                P: P.as_view(),
                z: &z,
                sensor: &sensor,
            };
            let expected = dr * dr / s11 + db * db / s22;
            let truth = [Some(3), None];
            let chk = check_true_hypothesis(JcModel::EkfJc, &frame, &truth, &origins, 0.99);
            let chk = chk.ok().flatten().unwrap_or(JcCheck {
                k: 0,
                nis: f64::NAN,
                threshold: 0.0,
                accepted: false,
            });
            assert_eq!(chk.k, 1);
            assert_relative_eq!(chk.nis, expected, max_relative = 1e-9);
            assert_relative_eq!(chk.threshold, 9.2103, epsilon = 1e-4);
            assert_eq!(chk.accepted, expected <= 9.2103);
            // The central-difference models agree to second order on this nearly linear case.
            for m in [JcModel::CdjcJoint, JcModel::CdjcBlockDiagonal] {
                let c = check_true_hypothesis(m, &frame, &truth, &origins, 0.99);
                let nis = c.ok().flatten().map_or(f64::NAN, |c| c.nis);
                assert_relative_eq!(nis, expected, max_relative = 0.02);
            }
            // Nothing to test when no measured landmark is in the map.
            let none = check_true_hypothesis(JcModel::EkfJc, &frame, &[Some(8), None], &origins, 0.99);
            assert_eq!(none, Ok(None));
        }
    }

    #[test]
    fn jc_summary_shares() {
        let c = |accepted| JcCheck {
            k: 2,
            nis: 1.0,
            threshold: 13.3,
            accepted,
        };
        let s = JcSummary::of(&[c(true), c(false), c(true), c(true)]);
        assert_eq!((s.tested, s.accepted), (4, 3));
        assert_relative_eq!(s.share, 0.75);
        assert_eq!(JcSummary::of(&[]), JcSummary::default());
    }
}
