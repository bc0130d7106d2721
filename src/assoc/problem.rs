//! Single-frame association problems in JSON (the library side of `vpslam associate`).
//!
//! Two forms, told apart by their keys:
//!
//! - **Predictions form** (`icnn`, `scnn`, `jcbb` only), for problems with no SLAM state:
//!   ```json
//!   {"observations": [[z1, z2], …],          // m × 2
//!    "predictions": [[ẑ1, ẑ2], …],           // n × 2
//!    "innovation_covariance": [[…], …],      // 2n × 2n: H P Hᵀ with R on the diagonal blocks
//!    "angular": [false, true],               // optional, default [false, false]
//!    "individual_confidence": 0.99, "joint_confidence": 0.99}   // optional
//!   ```
//!   `angular` says which measurement components are angles (wrapped to (−π, π] in
//!   innovations); it defaults to no wrapping because this form is generic (any 2-D
//!   measurement), so a range-bearing problem must say `[false, true]`. Only d = 2 is
//!   supported.
//! - **State form** (every method), the predicted EKF-SLAM state of one laser frame:
//!   ```json
//!   {"pose": [x, y, φ], "landmarks": [[x, y], …],
//!    "covariance": [[…], …],                 // (3 + 2n)², pose then landmarks
//!    "observations": [[range, bearing], …],
//!    "R": [[σr², 0], [0, σb²]],
//!    "bearing_convention": "laser",          // optional: "laser" (default) or "vehicle"
//!    "max_range": 30.0}                      // optional, default: unlimited
//!   ```
//!
//! Both forms accept any [`AssocConfig`] field as a top-level override of the `cfg`
//! passed in (e.g. `"joint_confidence": 0.95`, `"jcbb_max_nodes": 10000`, nested
//! `"ocdjcbb": {…}` merged key by key). Any other key is an error.

use nalgebra::{DMatrix, DVector, Matrix2, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::gating::{self, Chi2Table};
use super::jcbb::{self, whole_frame_association, Hypothesis};
use super::{icnn, scnn, AssocConfig, AssocError, Association, Decision, Frame, JointModel, METHOD_NAMES};
use crate::model::{BearingConvention, RangeBearing};

/// Relative tolerance of the symmetry checks of the given matrices.
const SYMMETRY_TOL: f64 = 1e-9;

/// What is wrong with a problem.
#[derive(Debug, thiserror::Error)]
pub enum ProblemError {
    /// Not valid JSON (the message carries line and column).
    #[error("invalid JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("{field}: expected {expected}, found {found}")]
    Shape {
        field: String,
        expected: String,
        found: String,
    },
    #[error("{field} is not symmetric at ({i}, {j}): {a} vs {b}")]
    NotSymmetric {
        field: String,
        i: usize,
        j: usize,
        a: f64,
        b: f64,
    },
    #[error("{field} is not positive {kind}definite")]
    NotPositiveDefinite { field: String, kind: &'static str },
    #[error("{field}: non-finite number {value}")]
    NonFinite { field: String, value: f64 },
    #[error("unknown key `{key}` in the {form} form (allowed: {allowed})")]
    UnknownKey {
        key: String,
        form: &'static str,
        allowed: String,
    },
    #[error("missing key `{key}` of the {form} form")]
    MissingKey { key: String, form: &'static str },
    #[error(
        "cannot tell the form of the problem: expected a `predictions` key (predictions form) \
         or a `pose` key (state form)"
    )]
    UnknownForm,
    #[error("unknown association method `{0}` (known: {known})", known = METHOD_NAMES.join(", "))]
    UnknownMethod(String),
    #[error(
        "method `{0}` needs the state form (pose, landmarks, covariance); the predictions form \
         supports icnn, scnn and jcbb"
    )]
    NeedsStateForm(String),
    #[error("configuration override: {0}")]
    Config(serde_json::Error),
    /// A configuration override out of range (see [`AssocConfig::check`]).
    #[error("{field}: {message}")]
    InvalidConfig { field: &'static str, message: String },
    #[error(transparent)]
    Assoc(#[from] AssocError),
}

/// The answer to one problem.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProblemOutput {
    /// The method's name as given (trimmed, lower case).
    pub method: String,
    /// Per observation, the 0-based index of its prediction / landmark, or `null`.
    pub associations: Vec<Option<usize>>,
    /// Per observation, what became of it.
    pub decisions: Vec<DecisionKind>,
    pub pairings: usize,
    pub joint_nis: f64,
    pub nodes: u64,
    pub groups: usize,
    pub local_features: usize,
    /// Wall time of the association in µs; the library never fills it (no clocks), the
    /// CLI does.
    pub micros: Option<f64>,
}

/// A [`Decision`] without its index, as written in [`ProblemOutput::decisions`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecisionKind {
    Matched,
    New,
    Rejected,
}

/// A parsed problem, ready to be solved (possibly many times, e.g. for timing).
#[derive(Clone, Debug)]
pub enum Problem {
    Predictions(PredictionsProblem),
    State(StateProblem),
}

/// The predictions form; it is itself the [`JointModel`] (`s_block` = the given blocks).
#[derive(Clone, Debug)]
pub struct PredictionsProblem {
    pub z: Vec<Vector2<f64>>,
    pub zhat: Vec<Vector2<f64>>,
    /// The joint innovation covariance, 2n × 2n (symmetrised).
    pub S: DMatrix<f64>,
    pub angular: [bool; 2],
    pub cfg: AssocConfig,
}

impl JointModel for PredictionsProblem {
    fn len(&self) -> usize {
        self.zhat.len()
    }
    fn feature(&self, j: usize) -> usize {
        j
    }
    fn zhat(&self, j: usize) -> Vector2<f64> {
        self.zhat[j]
    }
    fn s_block(&self, j: usize, l: usize) -> Matrix2<f64> {
        self.S.fixed_view::<2, 2>(2 * j, 2 * l).into_owned()
    }
    fn angular(&self) -> [bool; 2] {
        self.angular
    }
}

/// The state form, owning what a [`Frame`] borrows.
#[derive(Clone, Debug)]
pub struct StateProblem {
    pub x: DVector<f64>,
    pub P: DMatrix<f64>,
    pub z: Vec<Vector2<f64>>,
    pub sensor: RangeBearing,
    pub cfg: AssocConfig,
}

impl StateProblem {
    pub fn frame(&self) -> Frame<'_> {
        Frame {
            x: self.x.rows(0, self.x.len()),
            P: self.P.view((0, 0), (self.P.nrows(), self.P.ncols())),
            z: &self.z,
            sensor: &self.sensor,
        }
    }
}

const PREDICTION_KEYS: &[&str] = &["observations", "predictions", "innovation_covariance", "angular"];
const STATE_KEYS: &[&str] = &[
    "pose",
    "landmarks",
    "covariance",
    "observations",
    "R",
    "bearing_convention",
    "max_range",
];

/// Parses and solves a problem with `method`; `cfg` is the configuration the problem's own
/// overrides apply to.
///
/// ```
/// use vpslam::assoc::{problem, AssocConfig};
/// // Two predictions 1 m apart with independent unit-variance innovations.
/// let json = r#"{
///     "observations": [[0.9, 0.1], [0.1, 0.0]],
///     "predictions": [[0.0, 0.0], [1.0, 0.0]],
///     "innovation_covariance": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
/// }"#;
/// let out = problem::solve_json(json, "jcbb", &AssocConfig::default())?;
/// assert_eq!(out.associations, vec![Some(1), Some(0)]);
/// # Ok::<(), problem::ProblemError>(())
/// ```
pub fn solve_json(json: &str, method: &str, cfg: &AssocConfig) -> Result<ProblemOutput, ProblemError> {
    solve(&parse(json, cfg)?, method)
}

/// Parses and validates a problem (see the module docs for the two forms).
pub fn parse(json: &str, cfg: &AssocConfig) -> Result<Problem, ProblemError> {
    let v: Value = serde_json::from_str(json)?;
    let Value::Object(obj) = v else {
        return Err(ProblemError::Shape {
            field: "problem".into(),
            expected: "a JSON object".into(),
            found: kind(&v).into(),
        });
    };
    let (form, keys): (&'static str, &[&str]) = if obj.contains_key("predictions") {
        ("predictions", PREDICTION_KEYS)
    } else if obj.contains_key("pose") {
        ("state", STATE_KEYS)
    } else {
        return Err(ProblemError::UnknownForm);
    };
    let base = match serde_json::to_value(cfg).map_err(ProblemError::Config)? {
        Value::Object(m) => m,
        _ => Map::new(),
    };
    let mut overrides = Map::new();
    for (k, val) in &obj {
        if keys.contains(&k.as_str()) {
            continue;
        }
        if base.contains_key(k) {
            overrides.insert(k.clone(), val.clone());
        } else {
            let mut allowed: Vec<&str> = keys.to_vec();
            allowed.extend(base.keys().map(String::as_str));
            return Err(ProblemError::UnknownKey {
                key: k.clone(),
                form,
                allowed: allowed.join(", "),
            });
        }
    }
    let mut merged = Value::Object(base);
    merge(&mut merged, Value::Object(overrides));
    let cfg: AssocConfig = serde_json::from_value(merged).map_err(ProblemError::Config)?;
    if let Err((field, message)) = cfg.check() {
        return Err(ProblemError::InvalidConfig { field, message });
    }
    if form == "predictions" {
        parse_predictions(&obj, cfg).map(Problem::Predictions)
    } else {
        parse_state(&obj, cfg).map(Problem::State)
    }
}

/// Solves a parsed problem with `method` (shorthand for `problem.solver(method)?.run()`).
pub fn solve(problem: &Problem, method: &str) -> Result<ProblemOutput, ProblemError> {
    problem.solver(method)?.run()
}

impl Problem {
    /// Sets up `method` for this problem: checks the method against the form and builds
    /// the associator (χ² tables and the like), so that [`Solver::run`] does the
    /// association and nothing else (time that call for `micros`).
    pub fn solver(&self, method: &str) -> Result<Solver<'_>, ProblemError> {
        let name = method.trim().to_ascii_lowercase();
        let kind = match self {
            Problem::State(p) => SolverKind::State(
                p,
                super::build(&name, &p.cfg).map_err(|e| match e {
                    AssocError::UnknownMethod(m) => ProblemError::UnknownMethod(m),
                    e => ProblemError::Assoc(e),
                })?,
            ),
            Problem::Predictions(p) => {
                if !matches!(name.as_str(), "icnn" | "scnn" | "jcbb") {
                    return Err(if METHOD_NAMES.contains(&name.as_str()) {
                        ProblemError::NeedsStateForm(name)
                    } else {
                        ProblemError::UnknownMethod(name)
                    });
                }
                SolverKind::Predictions {
                    p,
                    gate: gating::chi2_quantile(p.cfg.individual_confidence, 2),
                    chi2: Chi2Table::new(p.cfg.joint_confidence, 2 * p.z.len()),
                    order: scnn::order(p.z.len(), p.cfg.scnn_shuffle_seed),
                }
            }
        };
        Ok(Solver { name, kind })
    }
}

/// A problem with its method set up; see [`Problem::solver`].
pub struct Solver<'p> {
    name: String,
    kind: SolverKind<'p>,
}

enum SolverKind<'p> {
    State(&'p StateProblem, Box<dyn super::Associator>),
    Predictions {
        p: &'p PredictionsProblem,
        gate: f64,
        chi2: Chi2Table,
        order: Vec<usize>,
    },
}

impl Solver<'_> {
    /// Runs the association (`micros` is left `None`).
    pub fn run(&self) -> Result<ProblemOutput, ProblemError> {
        let a = match &self.kind {
            SolverKind::State(p, assoc) => assoc.associate(&p.frame())?,
            SolverKind::Predictions { p, gate, chi2, order } => {
                let p: &PredictionsProblem = p;
                let compat = gating::individual(p, &p.z, *gate)?;
                let h: Hypothesis = match self.name.as_str() {
                    "icnn" => icnn::solve(p, &p.z, &compat)?,
                    "scnn" => scnn::solve(p, &p.z, &compat, chi2, order)?,
                    _ => jcbb::search_with(
                        p,
                        &p.z,
                        &compat,
                        chi2,
                        jcbb::Limits::of(&p.cfg),
                        &super::Never,
                        &mut jcbb::SearchScratch::default(),
                    )?,
                };
                whole_frame_association(p, &h, &compat, &p.cfg)
            }
        };
        Ok(ProblemOutput::from_association(self.name.clone(), &a))
    }
}

impl ProblemOutput {
    /// The output for association `a` made by `method`.
    pub fn from_association(method: String, a: &Association) -> ProblemOutput {
        ProblemOutput {
            method,
            associations: a
                .decisions
                .iter()
                .map(|d| match d {
                    Decision::Matched(j) => Some(*j),
                    _ => None,
                })
                .collect(),
            decisions: a
                .decisions
                .iter()
                .map(|d| match d {
                    Decision::Matched(_) => DecisionKind::Matched,
                    Decision::New => DecisionKind::New,
                    Decision::Rejected => DecisionKind::Rejected,
                })
                .collect(),
            pairings: a.diag.pairings,
            joint_nis: a.diag.joint_nis,
            nodes: a.diag.nodes,
            groups: a.diag.groups,
            local_features: a.diag.local_features,
            micros: None,
        }
    }
}

/// Writes `frame` in the state form, with every field of `cfg` as an override when given,
/// so that [`solve_json`] on the result reproduces the association of `frame` with `cfg`.
/// Numbers are written in shortest round-trip form (exact). An infinite `max_range` is
/// omitted (unlimited is the default); a non-finite number elsewhere is written as `null`
/// and rejected on reading.
pub fn frame_to_json(frame: &Frame<'_>, cfg: Option<&AssocConfig>) -> Value {
    let mut obj = Map::new();
    if let Some(Value::Object(c)) = cfg.and_then(|c| serde_json::to_value(c).ok()) {
        obj.extend(c);
    }
    let x = frame.x;
    let n = if x.len() >= 3 { (x.len() - 3) / 2 } else { 0 };
    let num = |v: f64| serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number);
    let row = |vals: &mut dyn Iterator<Item = f64>| Value::Array(vals.map(num).collect());
    obj.insert("pose".into(), row(&mut (0..3.min(x.len())).map(|i| x[i])));
    obj.insert(
        "landmarks".into(),
        Value::Array(
            (0..n)
                .map(|j| row(&mut [x[3 + 2 * j], x[4 + 2 * j]].into_iter()))
                .collect(),
        ),
    );
    let P = frame.P;
    obj.insert(
        "covariance".into(),
        Value::Array(
            (0..P.nrows())
                .map(|r| row(&mut (0..P.ncols()).map(|c| P[(r, c)])))
                .collect(),
        ),
    );
    obj.insert(
        "observations".into(),
        Value::Array(frame.z.iter().map(|z| row(&mut [z.x, z.y].into_iter())).collect()),
    );
    let R = frame.sensor.R;
    obj.insert(
        "R".into(),
        Value::Array((0..2).map(|r| row(&mut (0..2).map(|c| R[(r, c)]))).collect()),
    );
    let conv = match frame.sensor.convention {
        BearingConvention::Laser => "laser",
        BearingConvention::Vehicle => "vehicle",
    };
    obj.insert("bearing_convention".into(), Value::String(conv.into()));
    if frame.sensor.max_range.is_finite() {
        obj.insert("max_range".into(), num(frame.sensor.max_range));
    }
    Value::Object(obj)
}

/// Deep merge: objects key by key, anything else replaced.
fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn shape(field: impl Into<String>, expected: impl Into<String>, found: impl Into<String>) -> ProblemError {
    ProblemError::Shape {
        field: field.into(),
        expected: expected.into(),
        found: found.into(),
    }
}

fn number(v: &Value, field: &str) -> Result<f64, ProblemError> {
    let x = v.as_f64().ok_or_else(|| shape(field, "a number", kind(v)))?;
    if !x.is_finite() {
        return Err(ProblemError::NonFinite {
            field: field.into(),
            value: x,
        });
    }
    Ok(x)
}

fn array<'v>(v: &'v Value, field: &str) -> Result<&'v Vec<Value>, ProblemError> {
    v.as_array().ok_or_else(|| shape(field, "an array", kind(v)))
}

fn vector(v: &Value, field: &str, len: Option<usize>) -> Result<Vec<f64>, ProblemError> {
    let a = array(v, field)?;
    if let Some(l) = len {
        if a.len() != l {
            return Err(shape(field, format!("{l} numbers"), format!("{}", a.len())));
        }
    }
    a.iter()
        .enumerate()
        .map(|(i, e)| number(e, &format!("{field}[{i}]")))
        .collect()
}

/// An array of rows of `cols` numbers each (`rows` of them when given).
fn rows(
    v: &Value,
    field: &str,
    rows: Option<usize>,
    cols: usize,
    what: &str,
) -> Result<Vec<Vec<f64>>, ProblemError> {
    let a = array(v, field)?;
    if let Some(r) = rows {
        if a.len() != r {
            return Err(shape(
                field,
                format!("{r} rows ({what})"),
                format!("{} rows", a.len()),
            ));
        }
    }
    a.iter()
        .enumerate()
        .map(|(i, row)| {
            let f = format!("{field}[{i}]");
            let r = array(row, &f)?;
            if r.len() != cols {
                return Err(shape(
                    &f,
                    format!("{cols} numbers ({what})"),
                    format!("{}", r.len()),
                ));
            }
            vector(row, &f, Some(cols))
        })
        .collect()
}

fn get<'v>(obj: &'v Map<String, Value>, key: &str, form: &'static str) -> Result<&'v Value, ProblemError> {
    obj.get(key).ok_or_else(|| ProblemError::MissingKey {
        key: key.into(),
        form,
    })
}

/// A square symmetric matrix of size `d` (symmetrised on return).
fn sym_matrix(v: &Value, field: &str, d: usize, what: &str) -> Result<DMatrix<f64>, ProblemError> {
    let r = rows(v, field, Some(d), d, what)?;
    let M = DMatrix::from_fn(d, d, |i, j| r[i][j]);
    for j in 0..d {
        for i in (j + 1)..d {
            let (a, b) = (M[(i, j)], M[(j, i)]);
            let scale = (M[(i, i)] * M[(j, j)]).abs().sqrt().max(a.abs()).max(b.abs());
            if (a - b).abs() > SYMMETRY_TOL * scale {
                return Err(ProblemError::NotSymmetric {
                    field: field.into(),
                    i,
                    j,
                    a,
                    b,
                });
            }
        }
    }
    Ok((&M + M.transpose()) * 0.5)
}

fn pairs(r: Vec<Vec<f64>>) -> Vec<Vector2<f64>> {
    r.into_iter().map(|v| Vector2::new(v[0], v[1])).collect()
}

fn parse_predictions(obj: &Map<String, Value>, cfg: AssocConfig) -> Result<PredictionsProblem, ProblemError> {
    const F: &str = "predictions";
    const D2: &str = "d = 2 is the only supported measurement dimension";
    let z = pairs(rows(get(obj, "observations", F)?, "observations", None, 2, D2)?);
    let zhat = pairs(rows(get(obj, "predictions", F)?, "predictions", None, 2, D2)?);
    let n = zhat.len();
    let S = sym_matrix(
        get(obj, "innovation_covariance", F)?,
        "innovation_covariance",
        2 * n,
        "2n × 2n for n predictions of dimension 2",
    )?;
    if nalgebra::Cholesky::new(S.clone()).is_none() {
        return Err(ProblemError::NotPositiveDefinite {
            field: "innovation_covariance".into(),
            kind: "",
        });
    }
    let angular = match obj.get("angular") {
        None => [false, false],
        Some(v) => {
            let a = array(v, "angular")?;
            if a.len() != 2 {
                return Err(shape("angular", "2 booleans", format!("{}", a.len())));
            }
            let b = |i: usize| {
                a[i].as_bool()
                    .ok_or_else(|| shape(format!("angular[{i}]"), "a boolean", kind(&a[i])))
            };
            [b(0)?, b(1)?]
        }
    };
    Ok(PredictionsProblem {
        z,
        zhat,
        S,
        angular,
        cfg,
    })
}

fn parse_state(obj: &Map<String, Value>, cfg: AssocConfig) -> Result<StateProblem, ProblemError> {
    const F: &str = "state";
    let pose = vector(get(obj, "pose", F)?, "pose", Some(3))?;
    let lms = rows(
        get(obj, "landmarks", F)?,
        "landmarks",
        None,
        2,
        "[x, y] per landmark",
    )?;
    let n = lms.len();
    let d = 3 + 2 * n;
    let P = sym_matrix(
        get(obj, "covariance", F)?,
        "covariance",
        d,
        "(3 + 2n)² for the pose and n landmarks",
    )?;
    let trace = P.trace();
    // The floor keeps an all-zero covariance (a filter before any motion) acceptable.
    let eps = (SYMMETRY_TOL * trace.abs() / d as f64).max(f64::MIN_POSITIVE);
    if nalgebra::Cholesky::new(&P + DMatrix::identity(d, d) * eps).is_none() {
        return Err(ProblemError::NotPositiveDefinite {
            field: "covariance".into(),
            kind: "semi-",
        });
    }
    let z = pairs(rows(
        get(obj, "observations", F)?,
        "observations",
        None,
        2,
        "[range, bearing] per observation",
    )?);
    let R = sym_matrix(get(obj, "R", F)?, "R", 2, "2 × 2")?;
    let R = Matrix2::new(R[(0, 0)], R[(0, 1)], R[(1, 0)], R[(1, 1)]);
    if nalgebra::Cholesky::new(R).is_none() {
        return Err(ProblemError::NotPositiveDefinite {
            field: "R".into(),
            kind: "",
        });
    }
    let convention = match obj.get("bearing_convention") {
        None => BearingConvention::Laser,
        Some(v) => match v.as_str() {
            Some("laser") => BearingConvention::Laser,
            Some("vehicle") => BearingConvention::Vehicle,
            Some(s) => {
                return Err(shape(
                    "bearing_convention",
                    "\"laser\" or \"vehicle\"",
                    format!("\"{s}\""),
                ))
            }
            None => return Err(shape("bearing_convention", "\"laser\" or \"vehicle\"", kind(v))),
        },
    };
    let max_range = match obj.get("max_range") {
        None => f64::INFINITY,
        Some(v) => {
            let r = number(v, "max_range")?;
            if r <= 0.0 {
                return Err(shape("max_range", "a positive number", format!("{r}")));
            }
            r
        }
    };
    let mut x = DVector::zeros(d);
    x.fixed_rows_mut::<3>(0)
        .copy_from(&Vector3::new(pose[0], pose[1], pose[2]));
    for (j, l) in lms.iter().enumerate() {
        x[3 + 2 * j] = l[0];
        x[4 + 2 * j] = l[1];
    }
    Ok(StateProblem {
        x,
        P,
        z,
        sensor: RangeBearing {
            convention,
            R,
            max_range,
        },
        cfg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::linear::{fixtures, EkfModel};
    use serde_json::json;

    /// The predictions form of a state-form frame, built from the EKF joint model.
    fn predictions_of(o: &fixtures::Owned) -> Value {
        let f = o.frame();
        let m = EkfModel::all(&f).expect("valid");
        let n = m.len();
        let S: Vec<Vec<f64>> = (0..2 * n)
            .map(|r| {
                (0..2 * n)
                    .map(|c| m.s_block(r / 2, c / 2)[(r % 2, c % 2)])
                    .collect()
            })
            .collect();
        json!({
            "observations": o.z.iter().map(|z| vec![z.x, z.y]).collect::<Vec<_>>(),
            "predictions": (0..n).map(|j| vec![m.zhat(j).x, m.zhat(j).y]).collect::<Vec<_>>(),
            "innovation_covariance": S,
            "angular": [false, true],
        })
    }

    #[test]
    fn state_form_round_trips_through_frame_to_json() {
        for o in [
            fixtures::ambiguous(),
            fixtures::competing(),
            fixtures::nothing_compatible(),
        ] {
            let cfg = AssocConfig {
                joint_confidence: 0.95,
                baseline_new_nis: Some(50.0),
                ..AssocConfig::default()
            };
            let text = frame_to_json(&o.frame(), Some(&cfg)).to_string();
            let Problem::State(p) = parse(&text, &AssocConfig::default()).expect("parses") else {
                panic!("state form expected");
            };
            assert_eq!(p.x, o.x);
            assert_eq!(p.P, o.P);
            assert_eq!(p.z, o.z);
            assert_eq!(p.sensor, o.sensor);
            assert_eq!(p.cfg, cfg);
            for method in ["icnn", "scnn", "jcbb"] {
                let out = solve_json(&text, method, &AssocConfig::default()).expect("solves");
                let direct = super::super::build(method, &cfg)
                    .expect("known")
                    .associate(&o.frame())
                    .expect("associates");
                assert_eq!(out, ProblemOutput::from_association(method.to_string(), &direct));
                assert_eq!(out.decisions.len(), o.z.len());
            }
        }
    }

    #[test]
    fn predictions_form_agrees_with_state_form() {
        let o = fixtures::ambiguous();
        let text = predictions_of(&o).to_string();
        let state = frame_to_json(&o.frame(), None).to_string();
        for method in ["icnn", "scnn", "jcbb"] {
            let a = solve_json(&text, method, &AssocConfig::default()).expect("solves");
            let b = solve_json(&state, method, &AssocConfig::default()).expect("solves");
            assert_eq!(a.associations, b.associations, "{method}");
            assert_eq!(a.decisions, b.decisions);
            assert!((a.joint_nis - b.joint_nis).abs() <= 1e-9 * (1.0 + b.joint_nis));
        }
        let j = solve_json(&text, "JCBB", &AssocConfig::default()).expect("solves");
        assert_eq!(j.method, "jcbb");
        assert_eq!(j.associations, vec![Some(1), Some(2)]);
        assert_eq!(j.decisions, vec![DecisionKind::Matched, DecisionKind::Matched]);
        assert_eq!(j.micros, None);
        let s = serde_json::to_value(&j).expect("serializes");
        assert_eq!(s["decisions"], json!(["matched", "matched"]));
        assert_eq!(s["associations"], json!([1, 2]));
    }

    #[test]
    fn overrides_apply() {
        let o = fixtures::competing();
        let mut v = frame_to_json(&o.frame(), None);
        v["baseline_new_nis"] = json!(1e6);
        let out = solve_json(&v.to_string(), "jcbb", &AssocConfig::default()).expect("solves");
        assert_eq!(out.decisions, vec![DecisionKind::Rejected, DecisionKind::Matched]);
        assert_eq!(out.associations, vec![None, Some(0)]);
        v["ocdjcbb"] = json!({"no_such_parameter": 1});
        let e = solve_json(&v.to_string(), "jcbb", &AssocConfig::default()).expect_err("unknown");
        assert!(matches!(e, ProblemError::Config(_)), "{e}");
        assert!(e.to_string().contains("no_such_parameter"), "{e}");
    }

    fn err(v: &Value, method: &str) -> String {
        solve_json(&v.to_string(), method, &AssocConfig::default())
            .expect_err("must fail")
            .to_string()
    }

    #[test]
    fn bad_problems_say_what_is_wrong() {
        let e = solve_json("{\"pose\": [1, 2,\n 3", "jcbb", &AssocConfig::default()).expect_err("syntax");
        assert!(e.to_string().contains("line 2"), "{e}");
        let good = frame_to_json(&fixtures::competing().frame(), None);
        let pred = predictions_of(&fixtures::ambiguous());

        let mut v = good.clone();
        v["covariance"][0][1] = json!(0.5);
        assert_eq!(err(&v, "jcbb"), "covariance is not symmetric at (1, 0): 0 vs 0.5");
        let mut v = good.clone();
        v["covariance"][0][0] = json!(-1.0);
        assert!(err(&v, "jcbb").contains("covariance is not positive semi-definite"));
        let mut v = good.clone();
        v["covariance"][2] = json!([0.0, 0.0]);
        assert!(err(&v, "jcbb").contains("covariance[2]: expected 5 numbers"));
        let mut v = good.clone();
        v["landmarks"] = json!([[1.0, 2.0], [3.0, 4.0]]);
        assert!(err(&v, "jcbb").contains("covariance: expected 7 rows"));
        let mut v = good.clone();
        v["pose"] = json!([1.0, "x", 0.0]);
        assert_eq!(err(&v, "jcbb"), "pose[1]: expected a number, found a string");
        let mut v = good.clone();
        v["colour"] = json!("red");
        assert!(err(&v, "jcbb").starts_with("unknown key `colour` in the state form"));
        let mut v = good.clone();
        v.as_object_mut().expect("object").remove("R");
        assert_eq!(err(&v, "jcbb"), "missing key `R` of the state form");
        let mut v = good.clone();
        v["R"] = json!([[1.0, 0.0], [0.0, -1.0]]);
        assert_eq!(err(&v, "jcbb"), "R is not positive definite");
        let mut v = good.clone();
        v["bearing_convention"] = json!("compass");
        assert!(err(&v, "jcbb").contains("bearing_convention"));
        assert!(err(&good, "nn").starts_with("unknown association method `nn`"));
        assert!(err(&json!({"observations": []}), "jcbb").starts_with("cannot tell the form"));

        assert!(err(&pred, "ocdjcbb").contains("needs the state form"));
        let mut v = pred.clone();
        v["pose"] = json!([0, 0, 0]);
        assert!(err(&v, "jcbb").starts_with("unknown key `pose` in the predictions form"));
        let mut v = pred.clone();
        v["observations"] = json!([[1.0, 2.0, 3.0]]);
        assert!(err(&v, "jcbb").contains("d = 2 is the only supported"));
        let mut v = pred.clone();
        v["innovation_covariance"][0][0] = json!(-5.0);
        assert!(err(&v, "jcbb").contains("innovation_covariance is not positive definite"));
        let mut v = pred.clone();
        v["angular"] = json!([true]);
        assert!(err(&v, "jcbb").contains("angular"));
    }

    #[test]
    fn empty_problems_are_fine() {
        let v = json!({"observations": [], "predictions": [], "innovation_covariance": []});
        let out = solve_json(&v.to_string(), "jcbb", &AssocConfig::default()).expect("solves");
        assert!(out.decisions.is_empty());
        let v = json!({"observations": [[5.0, 0.1]], "predictions": [], "innovation_covariance": []});
        let out = solve_json(&v.to_string(), "scnn", &AssocConfig::default()).expect("solves");
        assert_eq!(out.decisions, vec![DecisionKind::New]);
        let v = json!({"pose": [0, 0, 0], "landmarks": [], "covariance": [[0,0,0],[0,0,0],[0,0,0]],
                       "observations": [[5.0, 0.1]], "R": [[0.01, 0], [0, 0.001]]});
        let out = solve_json(&v.to_string(), "icnn", &AssocConfig::default()).expect("solves");
        assert_eq!(out.decisions, vec![DecisionKind::New]);
        assert_eq!(out.local_features, 0);
    }
}
