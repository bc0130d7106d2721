//! Data association: one trait, one file per method.
//!
//! Notation. At a laser frame the filter holds `x = [x_v; f_1 … f_n]` with covariance `P`;
//! the frame brings measurements `z_1 … z_m` (range, bearing). For feature `j`,
//! `ẑ_j = h(x_v, f_j)` and `H_j = ∂h/∂x`. A hypothesis pairs measurement `i` with at most
//! one feature and each feature with at most one measurement. Its joint innovation
//! `ν = [z_i − ẑ_j]` (bearings wrapped) has covariance `S = H P Hᵀ + R` (Eq. 5 of the OCDJCBB
//! paper) and joint NIS `D = νᵀ S⁻¹ ν` (Eq. 3), compared with `χ²(2k, confidence)` for k
//! pairings.
//!
//! Methods:
//! - [`icnn`]: individual compatibility nearest neighbour.
//! - [`scnn`]: sequential compatibility nearest neighbour.
//! - [`jcbb`]: joint compatibility branch and bound (Neira & Tardós 2001).
//! - [`ocdjcbb`]: the paper's method (local region, OPTICS grouping, central-difference
//!   joint compatibility, augmented threshold).
//!
//! The shared machinery: [`JointModel`] gives predicted measurements and blocks of the
//! joint innovation covariance, [`gating`] builds the individual-compatibility table and the
//! χ² quantiles. [`explain`] tells, for one frame, why each measurement got its decision.

pub mod cdt;
pub mod explain;
pub mod gating;
pub mod icnn;
pub mod jcbb;
pub mod linear;
pub mod lr;
pub mod ocdjcbb;
pub mod optics;
pub mod problem;
pub mod region;
pub mod scnn;

use nalgebra::{DMatrixView, DVectorView, Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::model::RangeBearing;

/// What became of one measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decision {
    /// Paired with map feature (landmark) index `j` (0-based, in state order).
    Matched(usize),
    /// Not paired: a newly seen landmark, to be added to the map.
    New,
    /// Not paired: treated as noise (spurious detection) and dropped.
    Rejected,
}

/// Diagnostics an associator reports for one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Diagnostics {
    /// Per measurement, its smallest individual NIS over the features it was tested
    /// against (`f64::INFINITY` when there were none).
    pub individual_nis: Vec<f64>,
    /// Joint NIS of the chosen hypothesis (0 when it has no pairing).
    pub joint_nis: f64,
    /// Number of pairings in the chosen hypothesis.
    pub pairings: usize,
    /// Interpretation-tree nodes explored (joint-compatibility tests made).
    pub nodes: u64,
    /// Number of measurement groups searched separately (1 for whole-frame methods).
    pub groups: usize,
    /// Map features considered (the local region for OCDJCBB, the whole map otherwise).
    pub local_features: usize,
    /// Deterministic counts of the work done (the same on any machine).
    pub work: Work,
    /// The search was stopped by a time limit or a node cap before it was exhaustive;
    /// the answer is the best hypothesis found until then.
    pub search_stopped: bool,
}

/// Deterministic work counters of one association: the same on any machine, so methods
/// can be compared on a noisy shared machine and a frame's cost projected to other
/// hardware. [`Diagnostics::nodes`] counts the interpretation-tree nodes tested for joint
/// compatibility, each one joint-NIS extension (an O(k²) update of the Cholesky factor of
/// `S` for a hypothesis of k pairings).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Work {
    /// Individual compatibility tests: (measurement, feature) pairs whose NIS was evaluated
    /// against the gate.
    pub gating_tests: u64,
    /// Interpretation-tree nodes visited, the "unpaired" branches included (≥ `nodes`).
    pub tree_nodes: u64,
    /// Central-difference transforms (OCDJCBB: one per local feature, L = 5, and one per
    /// searched group, L = 3 + 2N).
    pub cdt_transforms: u64,
    /// Sum of the dimensions L of those transforms (a transform costs O(L²) sigma points
    /// through the model and O(L³) for the square root).
    pub cdt_dim_sum: u64,
    /// Largest L of one transform.
    pub cdt_dim_max: u64,
}

impl Work {
    /// Adds the counts of `o`.
    pub fn add(&mut self, o: &Work) {
        self.gating_tests += o.gating_tests;
        self.tree_nodes += o.tree_nodes;
        self.cdt_transforms += o.cdt_transforms;
        self.cdt_dim_sum += o.cdt_dim_sum;
        self.cdt_dim_max = self.cdt_dim_max.max(o.cdt_dim_max);
    }

    /// Records one central-difference transform of dimension `l`.
    pub fn transform(&mut self, l: usize) {
        self.cdt_transforms += 1;
        self.cdt_dim_sum += l as u64;
        self.cdt_dim_max = self.cdt_dim_max.max(l as u64);
    }
}

/// Asked now and then during a search: should it stop and return the best hypothesis
/// found so far? The associators never read a clock; the caller (the replay, the
/// simulator) passes a deadline built on its injected clock.
pub trait Stop {
    fn stop(&self) -> bool;
}

/// Never stops: an exhaustive search.
pub struct Never;

impl Stop for Never {
    fn stop(&self) -> bool {
        false
    }
}

impl<F: Fn() -> bool> Stop for F {
    fn stop(&self) -> bool {
        self()
    }
}

/// The answer for one frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Association {
    /// One decision per measurement, in measurement order.
    pub decisions: Vec<Decision>,
    pub diag: Diagnostics,
}

/// The pairings `(measurement, feature)` among `decisions`, in measurement order.
pub fn matched_pairs(decisions: &[Decision]) -> Vec<(usize, usize)> {
    decisions
        .iter()
        .enumerate()
        .filter_map(|(i, d)| match d {
            Decision::Matched(j) => Some((i, *j)),
            _ => None,
        })
        .collect()
}

/// A state-form association problem: the predicted EKF-SLAM state at a laser frame.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// `[x, y, φ, x_1, y_1, …, x_n, y_n]` (pose of the sensor, then landmarks).
    pub x: DVectorView<'a, f64>,
    /// Covariance of `x`, (3 + 2n)².
    pub P: DMatrixView<'a, f64>,
    /// The frame's measurements `[range, bearing]`.
    pub z: &'a [Vector2<f64>],
    /// Sensor model (bearing convention, `R`, range).
    pub sensor: &'a RangeBearing,
}

impl Frame<'_> {
    /// Number of map features.
    pub fn n_features(&self) -> usize {
        (self.x.len() - 3) / 2
    }

    /// Checks that `x` has length 3 + 2n and `P` is (3 + 2n)².
    pub fn check_shape(&self) -> Result<(), AssocError> {
        let dim = self.x.len();
        if dim < 3 || (dim - 3) % 2 != 0 {
            return Err(AssocError::Invalid(format!(
                "state has length {dim}; expected 3 + 2n (pose, then n landmarks)"
            )));
        }
        if self.P.nrows() != dim || self.P.ncols() != dim {
            return Err(AssocError::Invalid(format!(
                "covariance is {}×{}; expected {dim}×{dim} to match the state",
                self.P.nrows(),
                self.P.ncols()
            )));
        }
        Ok(())
    }
}

/// Errors of association (numerical failures; bad problems are caught when parsing).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AssocError {
    #[error("innovation covariance is not positive definite ({0})")]
    NotPositiveDefinite(String),
    #[error("unknown association method `{0}` (known: {known})", known = METHOD_NAMES.join(", "))]
    UnknownMethod(String),
    #[error("{0}")]
    Invalid(String),
}

/// A data-association method.
pub trait Associator: Send + Sync {
    /// The method's name as given to `--assoc`.
    fn name(&self) -> &str;
    /// Associates the frame's measurements with the map.
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError>;

    /// [`Associator::associate`] with an anytime limit: a method with a search (JCBB,
    /// OCDJCBB) asks `stop` now and then and, when it says so, returns the best hypothesis
    /// found so far with [`Diagnostics::search_stopped`] set. Methods without a search ignore
    /// it (the default).
    fn associate_until(&self, frame: &Frame<'_>, stop: &dyn Stop) -> Result<Association, AssocError> {
        let _ = stop;
        self.associate(frame)
    }

    /// [`Associator::associate_until`] given what the landmark policy knows of the scene
    /// (detection probability, clutter and birth densities, estimated from the filter's own
    /// evidence; `None` when the policy does not estimate them). Only the clutter-aware
    /// methods ([`lr`]) use it; the default ignores it.
    fn associate_in(
        &self,
        frame: &Frame<'_>,
        scene: Option<&lr::Scene>,
        stop: &dyn Stop,
    ) -> Result<Association, AssocError> {
        let _ = scene;
        self.associate_until(frame, stop)
    }

    /// How the method's own individual test sees map features `features` for the frame's
    /// measurements: whether it considers each (the local region), their individual NIS
    /// under its model, and its gate. Used to explain decisions (why a measurement was
    /// lost), outside any timing. The default is the EKF model over the whole map with the
    /// gate [`Associator::individual_gate`]; a method with its own model or region
    /// overrides it.
    fn individual_view(&self, frame: &Frame<'_>, features: &[usize]) -> Result<IndividualView, AssocError> {
        linear::ekf_view(frame, features, self.individual_gate())
    }

    /// The individual gate of the default [`Associator::individual_view`]: `χ²(2, 0.99)`
    /// unless the method gates at its own confidence.
    fn individual_gate(&self) -> f64 {
        gating::chi2_quantile(0.99, 2)
    }
}

/// What [`Associator::individual_view`] reports.
#[derive(Clone, Debug, PartialEq)]
pub struct IndividualView {
    /// Per feature asked, whether the method considers it at this frame (e.g. it lies in
    /// OCDJCBB's local region).
    pub considered: Vec<bool>,
    /// `nis[i][k]`: individual NIS of measurement `i` with feature `features[k]` under the
    /// method's model (∞ where the model cannot predict it).
    pub nis: Vec<Vec<f64>>,
    /// The method's individual gate: a pairing needs `nis ≤ gate`.
    pub gate: f64,
}

/// Predicted measurements of a set of candidate features and blocks of their joint
/// innovation covariance. Indices `j, l` are local to the model (`0..len()`);
/// [`JointModel::feature`] maps them to map-feature indices.
pub trait JointModel {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Map-feature index of local feature `j`.
    fn feature(&self, j: usize) -> usize;
    /// Predicted measurement of local feature `j`.
    fn zhat(&self, j: usize) -> Vector2<f64>;
    /// Block `(j, l)` of the joint innovation covariance; `R` is included when `j == l`.
    fn s_block(&self, j: usize, l: usize) -> Matrix2<f64>;
    /// Which components of a measurement are angles (wrapped in innovations).
    fn angular(&self) -> [bool; 2];
    /// Innovation `z − ẑ_j`, angular components wrapped to (−π, π].
    fn innovation(&self, z: &Vector2<f64>, j: usize) -> Vector2<f64> {
        let mut v = z - self.zhat(j);
        for (k, ang) in self.angular().iter().enumerate() {
            if *ang {
                v[k] = crate::geometry::wrap_angle(v[k]);
            }
        }
        v
    }
}

/// Association parameters shared by all methods. `Default` gives the paper's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssocConfig {
    /// Confidence of the individual gate χ²(2, ·) (the association gate G_d). Paper: 0.99.
    pub individual_confidence: f64,
    /// Confidence of the joint test χ²(2k, ·). Paper: 0.99.
    pub joint_confidence: f64,
    /// For ICNN, SCNN and JCBB: an unpaired measurement whose smallest individual NIS over the
    /// map is below this value is rejected as noise instead of becoming a new landmark.
    /// `None` (the default, the paper's protocol for the baselines): every unpaired
    /// measurement is new.
    pub baseline_new_nis: Option<f64>,
    /// SCNN: process measurements in a seeded random order instead of the given order.
    pub scnn_shuffle_seed: Option<u64>,
    /// JCBB (and each OCDJCBB group search): stop after this many interpretation-tree
    /// nodes and return the best hypothesis found so far (`None`: exhaustive, the default).
    pub jcbb_max_nodes: Option<u64>,
    /// The bound JCBB's search (and each OCDJCBB group search) prunes with. Both are exact:
    /// the answer is the same, only the nodes tested differ ([`jcbb::Bound`]).
    pub jcbb_bound: jcbb::Bound,
    /// The order JCBB's search (and each OCDJCBB group search) takes the measurements in
    /// ([`jcbb::Order`]). Default: as given, the paper's.
    pub jcbb_order: jcbb::Order,
    /// Anytime limit of one frame's association (ms): JCBB's search and OCDJCBB's group
    /// searches return the best hypothesis found so far when it runs out, and the step
    /// records that the search was stopped. `None` (the default): no time limit. Measured
    /// on the caller's clock, so a result with a limit depends on the machine. (Named apart
    /// from the real-time budget a step is audited against, 214 ms; its earlier name
    /// `time_budget_ms` is still read.)
    #[serde(alias = "time_budget_ms")]
    pub time_limit_ms: Option<f64>,
    /// The filter's own gate on the method's answer: before the update, a pairing whose
    /// individual NIS under the EKF model at the predicted state exceeds `χ²(2, this)` is
    /// rejected instead (the EKF update is linear, and a pairing beyond its gate corrects
    /// the state by more than the model can carry). `None` (the default, the paper's
    /// protocol): every pairing the method makes is applied. At `individual_confidence`
    /// (0.99) it affects only methods whose own model differs from the update's:
    /// OCDJCBB's central-difference test admits pairings the EKF finds far outside its
    /// gate; below it, every method's pairings near the gate are rejected too.
    pub update_gate: Option<f64>,
    /// OCDJCBB's own parameters.
    pub ocdjcbb: ocdjcbb::OcdjcbbConfig,
    /// The scene `jcbb-lr` and `gnn-lr` assume when the landmark policy does not estimate
    /// it ([`lr`]).
    pub lr: lr::LrConfig,
}

impl Default for AssocConfig {
    fn default() -> Self {
        AssocConfig {
            individual_confidence: 0.99,
            joint_confidence: 0.99,
            baseline_new_nis: None,
            scnn_shuffle_seed: None,
            jcbb_max_nodes: None,
            jcbb_bound: jcbb::Bound::default(),
            jcbb_order: jcbb::Order::default(),
            time_limit_ms: None,
            update_gate: None,
            ocdjcbb: ocdjcbb::OcdjcbbConfig::default(),
            lr: lr::LrConfig::default(),
        }
    }
}

impl AssocConfig {
    /// [`AssocConfig::update_gate`] as the NIS it admits, `χ²(2, update_gate)`.
    pub fn update_gate_nis(&self) -> Option<f64> {
        self.update_gate.map(|c| gating::chi2_quantile(c, 2))
    }

    /// Checks every value is in range; on failure returns the field (as in TOML/JSON,
    /// e.g. `joint_confidence`, `ocdjcbb.compensation_distance`) and what is wrong.
    /// Used by the TOML configuration and by the JSON problems' overrides.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, v) in [
            ("individual_confidence", self.individual_confidence),
            ("joint_confidence", self.joint_confidence),
        ] {
            if !(v > 0.0 && v < 1.0) {
                return Err((field, format!("must be a probability in (0, 1), found {v}")));
            }
        }
        if let Some(g) = self.baseline_new_nis {
            if !(g.is_finite() && g > 0.0) {
                return Err(("baseline_new_nis", format!("must be a positive NIS, found {g}")));
            }
        }
        if self.jcbb_max_nodes == Some(0) {
            return Err((
                "jcbb_max_nodes",
                "must be at least 1 (omit it for an exhaustive search)".to_string(),
            ));
        }
        if let Some(c) = self.update_gate {
            if !(c > 0.0 && c < 1.0) {
                return Err(("update_gate", format!("must lie in (0, 1), found {c}")));
            }
        }
        if let Some(t) = self.time_limit_ms {
            if !(t.is_finite() && t > 0.0) {
                return Err((
                    "time_limit_ms",
                    format!("must be a positive number of milliseconds, found {t}"),
                ));
            }
        }
        let d = self.ocdjcbb.compensation_distance;
        if !(d.is_finite() && d >= 0.0) {
            return Err((
                "ocdjcbb.compensation_distance",
                format!("must be a finite distance >= 0 (m), found {d}"),
            ));
        }
        let m = self.ocdjcbb.rear_margin;
        if !(m.is_finite() && m >= 0.0) {
            return Err((
                "ocdjcbb.rear_margin",
                format!("must be a finite distance >= 0 (m), found {m}"),
            ));
        }
        self.lr.check()?;
        // The rest of OCDJCBB's parameters (grouping, CDT step, augmented threshold).
        if let Err(e) = self.ocdjcbb.validate() {
            return Err(("ocdjcbb", e.to_string()));
        }
        Ok(())
    }
}

/// The names `--assoc` accepts.
pub const METHOD_NAMES: &[&str] = &[
    "icnn",
    "scnn",
    "jcbb",
    "ocdjcbb",
    "ocdjcbb-wide",
    "ocdjcbb-noregion",
    "ocdjcbb-nogroup",
    "ocdjcbb-ekf",
    "ocdjcbb-blockdiag",
    "ocdjcbb-noaug",
    "jcbb-lr",
    "gnn-lr",
];

/// Builds the associator called `name` (one of [`METHOD_NAMES`]) with `cfg`.
pub fn build(name: &str, cfg: &AssocConfig) -> Result<Box<dyn Associator>, AssocError> {
    let lower = name.trim().to_ascii_lowercase();
    Ok(match lower.as_str() {
        "icnn" => Box::new(icnn::Icnn::new(cfg.clone())),
        "scnn" => Box::new(scnn::Scnn::new(cfg.clone())),
        "jcbb" => Box::new(jcbb::Jcbb::new(cfg.clone())),
        "jcbb-lr" => Box::new(lr::LrAssociator::new(cfg.clone(), true)),
        "gnn-lr" => Box::new(lr::LrAssociator::new(cfg.clone(), false)),
        _ => match ocdjcbb::Variant::from_name(&lower) {
            Some(v) => Box::new(ocdjcbb::Ocdjcbb::new(cfg.clone(), v)),
            None => return Err(AssocError::UnknownMethod(name.to_string())),
        },
    })
}
