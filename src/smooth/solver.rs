//! Levenberg–Marquardt over a [`Graph`], each step a sparse Cholesky solve (faer's
//! supernodal `LLᵀ` with an AMD fill-reducing ordering computed once; single-threaded,
//! so the answer is the same on every run).
//!
//! At `x`: the whitened Jacobian `J` and residual `r` (a robust factor reweighted by `√w`,
//! IRLS), `H = JᵀJ`, `g = Jᵀr`; the step solves `(H + λ·I) δ = −g` (or `λ·diag(H)`), and
//! poses move by `x · Exp(δ)`, landmarks by `l + δ`. These are GTSAM's
//! `LevenbergMarquardtOptimizer`'s rules: a step is taken when the cost falls by more than
//! `min_model_fidelity` of what the linear model predicts, then `λ` is divided by
//! `lambda_factor`; otherwise `λ` is multiplied by it and the step solved again, up to
//! `lambda_max`. Following GTSAM's path step for step matters on a poorly initialised
//! graph (GTSAM's victoria_park.txt), whose cost has many local minima.
//!
//! It stops converged when an accepted step lowers the cost by at most
//! `relative_tolerance` of it (or `absolute_tolerance`); unconverged after
//! `max_iterations` linearisations or when no λ up to `lambda_max` gives a good step —
//! the best values found are returned either way.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, LltRegularization};
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};
use serde::Serialize;

use super::graph::{Cost, Graph, Values};
use super::se2;
use crate::geometry::wrap_angle;

/// Why a problem cannot be solved.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SolveError {
    #[error("factor {factor}: refers to {what} {index}, but the graph has {count}")]
    BadIndex {
        factor: String,
        what: &'static str,
        index: usize,
        count: usize,
    },
    #[error("singular problem: landmark {0} is not observed by any range-bearing factor")]
    UnobservedLandmark(usize),
    #[error(
        "singular problem: the gauge is free: pose {pose} and everything connected to it has no prior and no fixed pose (fix the start, or give it a prior)"
    )]
    FreeGauge { pose: usize },
    #[error("{factor}: information matrix is not symmetric positive definite")]
    BadInformation { factor: String },
    #[error("{factor}: the landmark sits on the pose (range 0): no bearing")]
    LandmarkOnPose { factor: String },
    #[error("singular problem: the information matrix is not positive definite at {variable} (a variable the factors do not determine)")]
    Singular { variable: String },
    #[error("{variable}: not a finite number in the initial values")]
    NotFinite { variable: String },
    #[error("sparse Cholesky: {0}")]
    Linear(String),
}

/// Solver settings. The defaults are GTSAM's `LevenbergMarquardtParams` but for the
/// stopping tolerances, which are tighter (GTSAM's 1e-5 stops far from the optimum on
/// Victoria Park).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolverOptions {
    /// Linearisations before giving up.
    pub max_iterations: usize,
    /// Converged when an accepted step lowers the cost by at most this share of it…
    pub relative_tolerance: f64,
    /// … or by at most this much.
    pub absolute_tolerance: f64,
    pub lambda_initial: f64,
    /// λ is divided by it after a good step and multiplied after a bad one.
    pub lambda_factor: f64,
    pub lambda_min: f64,
    /// Give up when no step is good enough with λ up to this.
    pub lambda_max: f64,
    /// A step is good when the cost falls by more than this share of the model's decrease.
    pub min_model_fidelity: f64,
    /// Damp with `λ·diag(H)` (clamped to [1e-6, 1e32]) instead of `λ·I`.
    pub diagonal_damping: bool,
}

impl Default for SolverOptions {
    fn default() -> Self {
        SolverOptions {
            max_iterations: 100,
            relative_tolerance: 1e-10,
            absolute_tolerance: 1e-10,
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_min: 0.0,
            lambda_max: 1e5,
            min_model_fidelity: 1e-3,
            diagonal_damping: false,
        }
    }
}

/// What the solver did.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveReport {
    /// The best values found.
    pub values: Values,
    pub initial_cost: Cost,
    pub final_cost: Cost,
    /// Linearisations (GTSAM's `iterations()` counts the same).
    pub iterations: usize,
    /// Linear solves, rejected steps included.
    pub solves: usize,
    pub converged: bool,
    /// Why it stopped, in words.
    pub stop: String,
    pub lambda: f64,
    /// Per range-bearing factor, the robust weight at the solution (1 without a kernel).
    pub weights: Vec<f64>,
    /// Unknowns and non-zeros of the Cholesky factor.
    pub unknowns: usize,
    pub factor_nonzeros: usize,
}

/// Where each variable's unknowns start (`None`: a fixed pose).
struct Layout {
    pose: Vec<Option<usize>>,
    landmark: Vec<usize>,
    n: usize,
}

impl Layout {
    fn new(g: &Graph) -> Layout {
        let mut n = 0;
        let pose = g
            .fixed
            .iter()
            .map(|&f| {
                (!f).then(|| {
                    n += 3;
                    n - 3
                })
            })
            .collect();
        let landmark = (0..g.landmarks.len())
            .map(|_| {
                n += 2;
                n - 2
            })
            .collect();
        Layout { pose, landmark, n }
    }

    /// The variable an unknown belongs to, for messages.
    fn name(&self, col: usize) -> String {
        for (i, p) in self.pose.iter().enumerate() {
            if let Some(o) = p {
                if (*o..o + 3).contains(&col) {
                    return format!("pose {i} ({})", ["x", "y", "θ"][col - o]);
                }
            }
        }
        for (l, o) in self.landmark.iter().enumerate() {
            if (*o..o + 2).contains(&col) {
                return format!("landmark {l} ({})", ["x", "y"][col - o]);
            }
        }
        format!("unknown {col}")
    }
}

/// The linear system's triplets in a fixed order (the pattern is the same at every
/// linearisation): the factors' blocks, then one diagonal entry per unknown for `λ·D`.
struct System {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    g: Vec<f64>,
    diag: Vec<f64>,
    weights: Vec<f64>,
}

impl System {
    fn push(&mut self, record: bool, r: usize, c: usize, v: f64) {
        if record {
            self.rows.push(r);
            self.cols.push(c);
        }
        self.vals.push(v);
    }

    /// Adds `AᵀB` of two whitened Jacobian blocks to the lower triangle, at unknowns `oa`
    /// (rows of the block) and `ob`.
    fn add_block<const M: usize, const A: usize, const B: usize>(
        &mut self,
        record: bool,
        oa: usize,
        Ja: &SMatrix<f64, M, A>,
        ob: usize,
        Jb: &SMatrix<f64, M, B>,
    ) {
        let H = Ja.transpose() * Jb;
        for a in 0..A {
            for b in 0..B {
                let (r, c) = (oa + a, ob + b);
                if oa == ob {
                    if r >= c {
                        self.push(record, r, c, H[(a, b)]);
                    }
                } else if oa > ob {
                    self.push(record, r, c, H[(a, b)]);
                } else {
                    self.push(record, c, r, H[(a, b)]);
                }
            }
        }
    }

    fn add_gradient<const M: usize, const A: usize>(
        &mut self,
        o: usize,
        J: &SMatrix<f64, M, A>,
        r: &SMatrix<f64, M, 1>,
    ) {
        let g = J.transpose() * r;
        for a in 0..A {
            self.g[o + a] += g[a];
        }
    }
}

/// Upper-triangular `W` with `WᵀW = information` (whitening: `‖W r‖² = rᵀ·info·r`).
fn sqrt_information(info: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if (info - info.transpose()).abs().max() > 1e-9 * info.abs().max() || !info.iter().all(|v| v.is_finite())
    {
        return None;
    }
    info.cholesky().map(|c| c.l().transpose())
}

/// Checks the graph before any solve: indices, information matrices, every landmark
/// observed, every connected part anchored by a fixed pose or a prior.
pub fn check(g: &Graph) -> Result<(), SolveError> {
    let (np, nl) = (g.poses.len(), g.landmarks.len());
    let bad = |factor: String, what, index, count| SolveError::BadIndex {
        factor,
        what,
        index,
        count,
    };
    if g.fixed.len() != np {
        return Err(SolveError::Linear(format!(
            "{} fixed flags for {np} poses",
            g.fixed.len()
        )));
    }
    for (i, p) in g.poses.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(SolveError::NotFinite {
                variable: format!("pose {i}"),
            });
        }
    }
    for (l, p) in g.landmarks.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(SolveError::NotFinite {
                variable: format!("landmark {l}"),
            });
        }
    }
    // Union-find over poses (0..np) and landmarks (np..np+nl).
    let mut parent: Vec<usize> = (0..np + nl).collect();
    fn root(p: &mut [usize], mut a: usize) -> usize {
        while p[a] != a {
            p[a] = p[p[a]];
            a = p[a];
        }
        a
    }
    let join = |p: &mut Vec<usize>, a: usize, b: usize| {
        let (ra, rb) = (root(p, a), root(p, b));
        if ra != rb {
            p[ra.max(rb)] = ra.min(rb);
        }
    };
    for (k, f) in g.between.iter().enumerate() {
        let name = || format!("odometry factor {k} ({} → {})", f.i, f.j);
        for idx in [f.i, f.j] {
            if idx >= np {
                return Err(bad(name(), "pose", idx, np));
            }
        }
        if sqrt_information(&f.information).is_none() {
            return Err(SolveError::BadInformation { factor: name() });
        }
        join(&mut parent, f.i, f.j);
    }
    let mut anchored = vec![false; np + nl];
    for (k, f) in g.priors.iter().enumerate() {
        let name = || format!("prior {k} (pose {})", f.i);
        if f.i >= np {
            return Err(bad(name(), "pose", f.i, np));
        }
        if sqrt_information(&f.information).is_none() {
            return Err(SolveError::BadInformation { factor: name() });
        }
        anchored[f.i] = true;
    }
    let mut observed = vec![false; nl];
    for (k, f) in g.range_bearing.iter().enumerate() {
        let name = || {
            format!(
                "range-bearing factor {k} (pose {} → landmark {})",
                f.pose, f.landmark
            )
        };
        if f.pose >= np {
            return Err(bad(name(), "pose", f.pose, np));
        }
        if f.landmark >= nl {
            return Err(bad(name(), "landmark", f.landmark, nl));
        }
        if !(f.sigma_range > 0.0
            && f.sigma_bearing > 0.0
            && f.sigma_range.is_finite()
            && f.sigma_bearing.is_finite())
        {
            return Err(SolveError::BadInformation { factor: name() });
        }
        observed[f.landmark] = true;
        join(&mut parent, f.pose, np + f.landmark);
    }
    if let Some(l) = observed.iter().position(|o| !o) {
        return Err(SolveError::UnobservedLandmark(l));
    }
    for (i, &f) in g.fixed.iter().enumerate() {
        if f {
            anchored[i] = true;
        }
    }
    let mut root_anchored = vec![false; np + nl];
    for (a, &yes) in anchored.iter().enumerate() {
        if yes {
            let r = root(&mut parent, a);
            root_anchored[r] = true;
        }
    }
    for i in 0..np {
        let r = root(&mut parent, i);
        if !root_anchored[r] && !g.fixed[i] {
            return Err(SolveError::FreeGauge { pose: i });
        }
    }
    Ok(())
}

/// The solver's state for one graph: the pattern, its symbolic factorisation, buffers.
struct Solver<'g> {
    g: &'g Graph,
    layout: Layout,
    between_w: Vec<Matrix3<f64>>,
    prior_w: Vec<Matrix3<f64>>,
    sys: System,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    chol: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    buffer: MemBuffer,
    /// Right-hand-side columns `buffer` can solve for at once (it holds the factorisation's
    /// scratch too).
    scratch_columns: usize,
    diagonal_damping: bool,
}

impl<'g> Solver<'g> {
    fn new(g: &'g Graph, v: &Values, diagonal_damping: bool) -> Result<Solver<'g>, SolveError> {
        check(g)?;
        let layout = Layout::new(g);
        let n = layout.n;
        let whiten = |info: &Matrix3<f64>| sqrt_information(info).unwrap_or_else(Matrix3::zeros);
        let between_w: Vec<_> = g.between.iter().map(|f| whiten(&f.information)).collect();
        let prior_w: Vec<_> = g.priors.iter().map(|f| whiten(&f.information)).collect();
        let mut sys = System {
            rows: Vec::new(),
            cols: Vec::new(),
            vals: Vec::new(),
            g: vec![0.0; n],
            diag: vec![0.0; n],
            weights: Vec::new(),
        };
        linearize(g, &layout, &between_w, &prior_w, &mut sys, v, true)?;
        let linear = |e: &dyn std::fmt::Debug| SolveError::Linear(format!("{e:?}"));
        let pairs: Vec<Pair<usize, usize>> = sys
            .rows
            .iter()
            .zip(&sys.cols)
            .map(|(&row, &col)| Pair { row, col })
            .collect();
        let (symbolic, argsort) =
            SymbolicSparseColMat::try_new_from_indices(n, n, &pairs).map_err(|e| linear(&e))?;
        let chol = factorize_symbolic_cholesky(
            symbolic.as_ref(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| linear(&e))?;
        let req = chol
            .factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())
            .or(chol.solve_in_place_scratch::<f64>(1, Par::Seq));
        let buffer = MemBuffer::try_new(req).map_err(|e| linear(&e))?;
        let l_values = vec![0.0; chol.len_val()];
        Ok(Solver {
            g,
            layout,
            between_w,
            prior_w,
            sys,
            symbolic,
            argsort,
            chol,
            l_values,
            buffer,
            scratch_columns: 1,
            diagonal_damping,
        })
    }

    fn linearize(&mut self, v: &Values) -> Result<(), SolveError> {
        linearize(
            self.g,
            &self.layout,
            &self.between_w,
            &self.prior_w,
            &mut self.sys,
            v,
            false,
        )
    }

    /// Solves `(H + λD) δ = −g` at the last linearisation; `Err(unknown)` when the damped
    /// matrix is not positive definite.
    fn solve(&mut self, lambda: f64) -> Result<Vec<f64>, usize> {
        self.factor(lambda)?;
        let mut rhs: Vec<f64> = self.sys.g.iter().map(|x| -x).collect();
        self.solve_factored(&mut rhs, 1);
        Ok(rhs)
    }

    /// Solves the last factorisation for the `k` columns of `x` (column-major, `n` rows
    /// each), in place; the scratch grows to `k` columns when it must.
    fn solve_factored(&mut self, x: &mut [f64], k: usize) {
        if k > self.scratch_columns {
            let req = self
                .chol
                .factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())
                .or(self.chol.solve_in_place_scratch::<f64>(k, Par::Seq));
            self.buffer = MemBuffer::new(req);
            self.scratch_columns = k;
        }
        LltRef::<usize, f64>::new(&self.chol, &self.l_values).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(x, self.layout.n, k),
            Par::Seq,
            MemStack::new(&mut self.buffer),
        );
    }

    /// Factors `H + λD` at the last linearisation into `l_values`; `Err(unknown)` when it
    /// is not positive definite.
    fn factor(&mut self, lambda: f64) -> Result<(), usize> {
        let n = self.layout.n;
        let base = self.sys.vals.len() - n;
        for c in 0..n {
            self.sys.vals[base + c] = lambda * self.damping(c);
        }
        let A = SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, &self.sys.vals)
            .map_err(|_| 0usize)?;
        let stack = MemStack::new(&mut self.buffer);
        self.chol
            .factorize_numeric_llt::<f64>(
                &mut self.l_values,
                A.as_ref(),
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map_err(|e| match e {
                LltError::NonPositivePivot { index } => self
                    .chol
                    .perm()
                    .map_or(index, |p| p.arrays().0.get(index).copied().unwrap_or(index)),
            })?;
        Ok(())
    }

    /// `D_cc`: the diagonal of `H` clamped to [1e-6, 1e32], or 1.
    fn damping(&self, c: usize) -> f64 {
        if self.diagonal_damping {
            self.sys.diag[c].clamp(1e-6, 1e32)
        } else {
            1.0
        }
    }

    /// Poses move by `x · Exp(δ)` (GTSAM's retraction), landmarks by `l + δ`.
    fn retract(&self, v: &Values, delta: &[f64]) -> Values {
        let mut out = v.clone();
        for (i, o) in self.layout.pose.iter().enumerate() {
            if let Some(o) = *o {
                out.poses[i] = se2::retract(&v.poses[i], &Vector3::new(delta[o], delta[o + 1], delta[o + 2]));
            }
        }
        for (l, &o) in self.layout.landmark.iter().enumerate() {
            out.landmarks[l] += Vector2::new(delta[o], delta[o + 1]);
        }
        out
    }
}

/// The whitened residual of between factor `f` (`W`: its whitening) at `v` and its
/// Jacobians in the retraction's tangent at poses `i` and `j`.
fn between_whitened(
    f: &super::graph::Between,
    W: &Matrix3<f64>,
    v: &Values,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (r, Ji, Jj) = se2::between_residual(&v.poses[f.i], &v.poses[f.j], &f.z);
    let Ji = Ji * se2::rotate3(v.poses[f.i].z);
    let Jj = Jj * se2::rotate3(v.poses[f.j].z);
    (W * r, W * Ji, W * Jj)
}

/// The whitened residual of range-bearing factor `f` (number `k`) at `v` and its
/// Jacobians at the pose and the landmark, all scaled by `√w`, and the robust weight `w`.
type RangeBearingRows = (Vector2<f64>, SMatrix<f64, 2, 3>, nalgebra::Matrix2<f64>, f64);

fn range_bearing_whitened(
    g: &Graph,
    k: usize,
    f: &super::graph::RangeBearing,
    v: &Values,
) -> Result<RangeBearingRows, SolveError> {
    let Some((h, Hx, Hl)) = se2::range_bearing(&v.poses[f.pose], &v.landmarks[f.landmark], g.bearing_offset)
    else {
        return Err(SolveError::LandmarkOnPose {
            factor: format!(
                "range-bearing factor {k} (pose {} → landmark {})",
                f.pose, f.landmark
            ),
        });
    };
    let s = Vector2::new(1.0 / f.sigma_range, 1.0 / f.sigma_bearing);
    let mut r = Vector2::new((h.x - f.range) * s.x, wrap_angle(h.y - f.bearing) * s.y);
    let mut Hx = Hx * se2::rotate3(v.poses[f.pose].z);
    let mut Hl = Hl;
    for row in 0..2 {
        Hx.row_mut(row).scale_mut(s[row]);
        Hl.row_mut(row).scale_mut(s[row]);
    }
    let w = g.kernel.map_or(1.0, |kern| kern.weight(r.norm()));
    if w != 1.0 {
        let sw = w.sqrt();
        r *= sw;
        Hx *= sw;
        Hl *= sw;
    }
    Ok((r, Hx, Hl, w))
}

/// Fills the system at `v` (`record`: also the pattern, on the first call).
#[allow(clippy::too_many_arguments)]
fn linearize(
    g: &Graph,
    lay: &Layout,
    between_w: &[Matrix3<f64>],
    prior_w: &[Matrix3<f64>],
    sys: &mut System,
    v: &Values,
    record: bool,
) -> Result<(), SolveError> {
    sys.vals.clear();
    sys.g.iter_mut().for_each(|x| *x = 0.0);
    sys.weights.clear();
    for (f, W) in g.between.iter().zip(between_w) {
        let (r, Ji, Jj) = between_whitened(f, W, v);
        let (oi, oj) = (lay.pose[f.i], lay.pose[f.j]);
        if let Some(oi) = oi {
            sys.add_block(record, oi, &Ji, oi, &Ji);
            sys.add_gradient(oi, &Ji, &r);
        }
        if let Some(oj) = oj {
            sys.add_block(record, oj, &Jj, oj, &Jj);
            sys.add_gradient(oj, &Jj, &r);
        }
        if let (Some(oi), Some(oj)) = (oi, oj) {
            sys.add_block(record, oi, &Ji, oj, &Jj);
        }
    }
    for (f, W) in g.priors.iter().zip(prior_w) {
        let (r, J) = se2::prior_residual(&v.poses[f.i], &f.z);
        if let Some(o) = lay.pose[f.i] {
            let J = J * se2::rotate3(v.poses[f.i].z);
            let (r, J) = (W * r, W * J);
            sys.add_block(record, o, &J, o, &J);
            sys.add_gradient(o, &J, &r);
        }
    }
    for (k, f) in g.range_bearing.iter().enumerate() {
        let (r, Hx, Hl, w) = range_bearing_whitened(g, k, f, v)?;
        sys.weights.push(w);
        let ol = lay.landmark[f.landmark];
        let op = lay.pose[f.pose];
        sys.add_block(record, ol, &Hl, ol, &Hl);
        sys.add_gradient(ol, &Hl, &r);
        if let Some(op) = op {
            sys.add_block(record, op, &Hx, op, &Hx);
            sys.add_gradient(op, &Hx, &r);
            sys.add_block(record, op, &Hx, ol, &Hl);
        }
    }
    // D = diag(H), from the lower-triangle entries just pushed.
    sys.diag.iter_mut().for_each(|x| *x = 0.0);
    let m = sys.vals.len();
    for k in 0..m {
        if sys.rows[k] == sys.cols[k] {
            sys.diag[sys.rows[k]] += sys.vals[k];
        }
    }
    for c in 0..lay.n {
        if record {
            sys.rows.push(c);
            sys.cols.push(c);
        }
        sys.vals.push(0.0);
    }
    Ok(())
}

/// Solves `g` from its values by Levenberg–Marquardt. Errors: a problem that is
/// singular or malformed ([`check`]); non-convergence is not an error (see
/// [`SolveReport::converged`]).
pub fn solve(g: &Graph, opts: &SolverOptions) -> Result<SolveReport, SolveError> {
    solve_from(g, g.values(), opts)
}

/// [`solve`] started from `v0` instead of the graph's own values (`initial_cost` is the
/// cost at `v0`).
pub fn solve_from(g: &Graph, v0: Values, opts: &SolverOptions) -> Result<SolveReport, SolveError> {
    if v0.poses.len() != g.poses.len() || v0.landmarks.len() != g.landmarks.len() {
        return Err(SolveError::Linear(format!(
            "starting values for {} poses and {} landmarks, the graph has {} and {}",
            v0.poses.len(),
            v0.landmarks.len(),
            g.poses.len(),
            g.landmarks.len()
        )));
    }
    let mut v = v0;
    let mut s = Solver::new(g, &v, opts.diagonal_damping)?;
    let n = s.layout.n;
    // A singular problem shows at λ = 0 at the start: name the unknown.
    if let Err(col) = s.solve(0.0) {
        return Err(SolveError::Singular {
            variable: s.layout.name(col),
        });
    }
    let initial_cost = g.cost(&v);
    let mut cost = initial_cost;
    let mut lambda = opts.lambda_initial;
    let (mut iterations, mut solves) = (0usize, 1usize);
    let mut converged = false;
    let mut stop = String::new();
    let mut fresh = true; // the system holds the linearisation at `v`
    'outer: while iterations < opts.max_iterations {
        if !fresh {
            s.linearize(&v)?;
        }
        fresh = false;
        iterations += 1;
        // Try λ, raising it until a step is good enough (GTSAM's `tryLambda` loop).
        loop {
            solves += 1;
            let mut accepted = None;
            if let Ok(delta) = s.solve(lambda) {
                // The undamped model's decrease: −(gᵀδ + ½δᵀHδ) = ½ δᵀ(λDδ − g).
                let mut model = 0.0;
                for (c, d) in delta.iter().enumerate() {
                    model += 0.5 * d * (lambda * s.damping(c) * d - s.sys.g[c]);
                }
                if model >= 0.0 {
                    let candidate = s.retract(&v, &delta);
                    let new_cost = g.cost(&candidate);
                    let actual = cost.total - new_cost.total;
                    let good = if model > f64::EPSILON * cost.total {
                        actual / model > opts.min_model_fidelity
                    } else {
                        actual >= 0.0
                    };
                    if good && new_cost.total.is_finite() {
                        accepted = Some((candidate, new_cost));
                    }
                }
            }
            match accepted {
                Some((candidate, new_cost)) => {
                    lambda = (lambda / opts.lambda_factor).max(opts.lambda_min);
                    let (old, decrease) = (cost.total, cost.total - new_cost.total);
                    v = candidate;
                    cost = new_cost;
                    if decrease <= opts.relative_tolerance * old || decrease <= opts.absolute_tolerance {
                        converged = true;
                        stop = format!(
                            "the last step lowered the cost by {decrease:.3e} (relative {:.3e})",
                            decrease / old
                        );
                        break 'outer;
                    }
                    break;
                }
                None => {
                    lambda *= opts.lambda_factor;
                    if lambda > opts.lambda_max {
                        stop = format!("no step lowers the cost with λ up to {:e}", opts.lambda_max);
                        break 'outer;
                    }
                }
            }
        }
    }
    if !converged && stop.is_empty() {
        stop = format!("still descending after {} iterations", opts.max_iterations);
    }
    // The weights at the solution.
    s.linearize(&v)?;
    Ok(SolveReport {
        values: v,
        initial_cost,
        final_cost: cost,
        iterations,
        solves,
        converged,
        stop,
        lambda,
        weights: s.sys.weights.clone(),
        unknowns: n,
        factor_nonzeros: s.l_values.len(),
    })
}

/// One group of residual rows at a solution: the odometry factors (three rows each), the
/// range rows or the bearing rows of the range-bearing factors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GroupFit {
    /// Residual rows, each counted with its robust weight (`Σ w`).
    pub rows: f64,
    /// `Σ w r²` of the whitened rows.
    pub weighted_sq: f64,
    /// `rows − tr(J_g H⁻¹ J_gᵀ)`: the rows less the unknowns they determine.
    pub redundancy: f64,
    /// The variance factor `Σ w r² / redundancy`: 1 when the group's σ are right.
    pub variance_factor: f64,
}

/// A Rademacher sign per (probe column, residual row), from SplitMix64: the same on
/// every run.
fn rademacher(col: usize, row: usize) -> f64 {
    let mut z =
        (col as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (row as u64).wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    if (z ^ (z >> 31)) & 1 == 0 {
        1.0
    } else {
        -1.0
    }
}

/// Adds `Jᵀz` of one factor's rows (`J` over unknowns starting at `o`) to `x`.
fn add_tr<const R: usize, const C: usize>(
    x: &mut [f64],
    o: Option<usize>,
    J: &SMatrix<f64, R, C>,
    z: &SMatrix<f64, R, 1>,
) {
    if let Some(o) = o {
        let jz = J.transpose() * z;
        for a in 0..C {
            x[o + a] += jz[a];
        }
    }
}

/// The odometry, range and bearing rows of `g` at `v` ([`GroupFit`]), the trace of each
/// group's hat matrix `J_g H⁻¹ J_gᵀ` estimated by Hutchinson's method: `probes`
/// Rademacher vectors `z` per group, `tr ≈ mean (J_gᵀz)ᵀ H⁻¹ (J_gᵀz)`, solved as one
/// block of right-hand sides on one Cholesky factorisation. Its relative error is about
/// `√(2/(probes·tr))`: a fraction of a percent with 16 probes on Victoria Park.
pub fn group_fits(g: &Graph, v: &Values, probes: usize) -> Result<[GroupFit; 3], SolveError> {
    let mut s = Solver::new(g, v, false)?;
    s.factor(0.0).map_err(|col| SolveError::Singular {
        variable: s.layout.name(col),
    })?;
    let n = s.layout.n;
    let probes = probes.max(1);
    let k = 3 * probes;
    let mut fits = [GroupFit::default(); 3];
    let mut b = vec![0.0; n * k];
    for (kf, (f, W)) in g.between.iter().zip(&s.between_w).enumerate() {
        let (r, Ji, Jj) = between_whitened(f, W, v);
        fits[0].rows += 3.0;
        fits[0].weighted_sq += r.norm_squared();
        for col in 0..probes {
            let z = Vector3::from_fn(|a, _| rademacher(col, 3 * kf + a));
            let x = &mut b[col * n..(col + 1) * n];
            add_tr(x, s.layout.pose[f.i], &Ji, &z);
            add_tr(x, s.layout.pose[f.j], &Jj, &z);
        }
    }
    for (kf, f) in g.range_bearing.iter().enumerate() {
        let (r, Hx, Hl, w) = range_bearing_whitened(g, kf, f, v)?;
        for row in 0..2 {
            let fit = &mut fits[1 + row];
            fit.rows += w;
            fit.weighted_sq += r[row] * r[row];
            for p in 0..probes {
                let col = (1 + row) * probes + p;
                let z = SMatrix::<f64, 1, 1>::new(rademacher(col, kf));
                let x = &mut b[col * n..(col + 1) * n];
                add_tr(
                    x,
                    Some(s.layout.landmark[f.landmark]),
                    &Hl.fixed_rows::<1>(row).into_owned(),
                    &z,
                );
                add_tr(
                    x,
                    s.layout.pose[f.pose],
                    &Hx.fixed_rows::<1>(row).into_owned(),
                    &z,
                );
            }
        }
    }
    let mut xs = b.clone();
    s.solve_factored(&mut xs, k);
    for (gi, fit) in fits.iter_mut().enumerate() {
        let trace: f64 = (gi * probes..(gi + 1) * probes)
            .map(|col| {
                let (bc, xc) = (&b[col * n..(col + 1) * n], &xs[col * n..(col + 1) * n]);
                bc.iter().zip(xc).map(|(u, w)| u * w).sum::<f64>()
            })
            .sum();
        fit.redundancy = fit.rows - trace / probes as f64;
        fit.variance_factor = fit.weighted_sq / fit.redundancy;
    }
    Ok(fits)
}
