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
}

impl JcModel {
    /// Every model available in this build.
    pub const ALL: &'static [JcModel] = &[JcModel::EkfJc];

    /// Name for reports and CSV columns.
    pub fn name(self) -> &'static str {
        match self {
            JcModel::EkfJc => "ekf-jc",
        }
    }

    /// The model over map features `features` of `frame` (local index = position).
    pub fn build<'a>(
        self,
        frame: &Frame<'a>,
        features: &[usize],
    ) -> Result<Box<dyn JointModel + 'a>, AssocError> {
        Ok(match self {
            JcModel::EkfJc => Box::new(EkfModel::new(frame, features)?),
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
