//! EKF-SLAM with a full covariance.
//!
//! Notation: state `x = [x_v; f_1 … f_n]` with pose `x_v = [x, y, φ]` (of the sensor) and
//! landmarks `f_j = [x_j, y_j]`; covariance `P` with blocks `P_vv` (3×3), `P_vm` (3×2n),
//! `P_mm`. Motion `x_v' = f(x_v, u)` with Jacobians `Fx`, `Fu` and control noise `Q`;
//! observation `z = h(x_v, f_j)` (range, bearing) with Jacobians `Hx` (2×3), `Hl` (2×2)
//! and noise `R`; inverse observation `f = g(x_v, z)` with Jacobians `Gx`, `Gz`.
//!
//! Costs: [`Ekf::predict`] O(n), [`Ekf::update`] O(k·n²) for k pairs,
//! [`Ekf::augment`] O(n) amortised, [`Ekf::remove_landmark`] O(n²).
//!
//! `x` and `P` are stored with spare capacity (grown by doubling) so that adding a landmark
//! does not reallocate `P`; [`Ekf::x`] and [`Ekf::P`] return views of the used part.
//!
//! ```
//! use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
//! use vpslam::ekf::Ekf;
//! use vpslam::model::{BearingConvention, RangeBearing, VictoriaPark};
//!
//! let sensor = RangeBearing::new(BearingConvention::Laser, 0.3, 0.02, 30.0);
//! let mut ekf = Ekf::new(Vector3::zeros(), Matrix3::zeros());
//! let j = ekf.augment(&sensor, &Vector2::new(10.0, 1.5)); // a tree 10 m away
//! let Q = Matrix2::from_diagonal(&Vector2::new(0.1, 0.001));
//! ekf.predict(&VictoriaPark::default(), &Vector2::new(2.0, 0.0), &Q, 0.5);
//! let zhat = sensor.predict(&ekf.pose(), &ekf.landmark(j));
//! ekf.update(&sensor, &[(j, zhat + Vector2::new(0.1, 0.0))])?;
//! ekf.check_health(1e-9)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use nalgebra::{
    Cholesky, DMatrix, DMatrixView, DMatrixViewMut, DVector, DVectorView, Matrix2, Matrix2x3, Matrix3,
    Vector2, Vector3,
};

pub mod compressed;
mod dense;
mod gram;

use crate::assoc::Frame;
use crate::geometry::wrap_angle;
use crate::model::{MotionModel, RangeBearing};

/// Landmarks closer to the sensor than this (m) make the observation Jacobians singular.
const MIN_RANGE: f64 = 1e-9;

/// Room for this many landmarks is reserved by [`Ekf::new`].
const INITIAL_LANDMARKS: usize = 32;

/// Numerical failures of the filter and invalid requests.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EkfError {
    #[error("innovation covariance of the update is not positive definite")]
    NotPositiveDefinite,
    #[error("landmark index {index} out of range: the map has {n} landmarks")]
    UnknownLandmark { index: usize, n: usize },
    #[error("landmark {index} lies on the sensor: the observation Jacobian is undefined")]
    LandmarkOnSensor { index: usize },
    #[error(
        "state of length {x} with covariance {rows}×{cols}: expected 3 + 2n and a matching square covariance"
    )]
    BadDimensions { x: usize, rows: usize, cols: usize },
}

/// What [`Ekf::check_health`] found wrong.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HealthError {
    #[error("state x[{index}] is not finite ({value})")]
    NonFiniteState { index: usize, value: f64 },
    #[error("covariance P[({i}, {j})] is not finite ({value})")]
    NonFiniteCovariance { i: usize, j: usize, value: f64 },
    #[error(
        "covariance is not symmetric at ({i}, {j}): {a} vs {b} (relative asymmetry {relative:e} > {tol:e})"
    )]
    Asymmetric {
        i: usize,
        j: usize,
        a: f64,
        b: f64,
        relative: f64,
        tol: f64,
    },
    #[error("covariance is not positive semi-definite: Cholesky of P + εI fails with ε = {eps:e} (trace {trace:e})")]
    NotPositiveSemiDefinite { eps: f64, trace: f64 },
}

/// EKF-SLAM state `[x, y, φ, x_1, y_1, …]` with full covariance.
#[derive(Clone, Debug)]
pub struct Ekf {
    /// Length = capacity; the first `dim` entries are the state.
    x: DVector<f64>,
    /// Capacity × capacity; the top-left `dim × dim` block is the covariance.
    P: DMatrix<f64>,
    dim: usize,
    /// Buffers of [`Ekf::update`], kept between calls (no numerical state).
    ws: UpdateWorkspace,
    /// How the update's downdate `P − Wᵀ W` runs (the same bits whichever).
    downdate: Downdate,
}

/// How [`Ekf::update`] computes `P ← P − Wᵀ W`. `Full` and `Symmetric` give the same bits
/// (nalgebra's gemm's); `Blocked` does not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Downdate {
    /// The whole matrix, every entry computed, in column strips swept by the AVX-512
    /// kernel where the CPU has it (nalgebra's gemm otherwise); with `parallel`, the strips
    /// split between two threads from 2000 state entries on, when called from outside a
    /// rayon pool. The default, parallel: the fastest measured (docs/performance.md).
    Full { parallel: bool },
    /// The lower triangle computed and mirrored (half the flops; three quarters of the
    /// memory traffic in principle), with `parallel` as for `Full`. Measured slower than
    /// `Full` on this project's machine: reproducing gemm's bits forces 8 × 8 tiles whose
    /// mirrored stores are scattered over 8 columns each.
    Symmetric { parallel: bool },
    /// The lower triangle through faer's blocked kernel, then mirrored: half the flops at
    /// the blocked kernel's speed, but not gemm's bits (exactly symmetric all the same);
    /// `L⁻¹` and `Wᵀ = (P Hᵀ) L⁻ᵀ` through faer's triangular kernels too.
    /// The compressed EKF's local filter uses it: its estimate is the full filter's to
    /// rounding, not to the bit, whatever the downdate.
    Blocked,
}

impl Default for Downdate {
    fn default() -> Self {
        Downdate::Full { parallel: true }
    }
}

/// What [`Ekf::update_parts`] returns: `L⁻¹` (2k × 2k, `L Lᵀ = S`) and `e = L⁻¹ ν`.
pub(crate) struct UpdateParts {
    pub Linv: DMatrix<f64>,
    pub e: DVector<f64>,
}

/// The last update's `Wᵀ` (d × 2k, column-major) and the non-zero blocks of its `H`.
pub(crate) struct LastUpdate<'a> {
    pub Wt: &'a [f64],
    pub Hx: &'a [Matrix2x3<f64>],
    pub Hl: &'a [Matrix2<f64>],
    /// The state index of each pair's landmark's first coordinate.
    pub col: &'a [usize],
}

/// Scratch of [`Ekf::update`]: grown to the largest update seen, never shrunk.
#[derive(Clone, Debug, Default)]
struct UpdateWorkspace {
    Hx: Vec<Matrix2x3<f64>>,
    Hl: Vec<Matrix2<f64>>,
    /// State index of the first coordinate of each paired landmark.
    col: Vec<usize>,
    /// `P Hᵀ`, d × 2k, column-major.
    PHt: Vec<f64>,
    /// `Wᵀ = P Hᵀ L⁻ᵀ`, d × 2k, column-major.
    Wt: Vec<f64>,
    /// `W`, 2k × d, column-major.
    W: Vec<f64>,
    /// Packed copy of `Wᵀ` for the downdate kernel.
    pack: Vec<f64>,
}

impl Ekf {
    /// A map-less filter at `pose` (heading wrapped) with pose covariance `P0`.
    pub fn new(pose: Vector3<f64>, P0: Matrix3<f64>) -> Self {
        let cap = 3 + 2 * INITIAL_LANDMARKS;
        let mut x = DVector::zeros(cap);
        x[0] = pose.x;
        x[1] = pose.y;
        x[2] = wrap_angle(pose.z);
        let mut P = DMatrix::zeros(cap, cap);
        P.fixed_view_mut::<3, 3>(0, 0).copy_from(&P0);
        Ekf {
            x,
            P,
            dim: 3,
            ws: UpdateWorkspace::default(),
            downdate: Downdate::default(),
        }
    }

    /// A filter with the given state `[pose, landmarks…]` and covariance.
    pub fn from_parts(x: DVector<f64>, P: DMatrix<f64>) -> Result<Self, EkfError> {
        let d = x.len();
        if d < 3 || (d - 3) % 2 != 0 || P.nrows() != d || P.ncols() != d {
            return Err(EkfError::BadDimensions {
                x: d,
                rows: P.nrows(),
                cols: P.ncols(),
            });
        }
        let mut e = Ekf {
            x,
            P,
            dim: d,
            ws: UpdateWorkspace::default(),
            downdate: Downdate::default(),
        };
        e.x[2] = wrap_angle(e.x[2]);
        Ok(e)
    }

    /// Chooses how the update's downdate runs (the results are the same bits).
    pub fn set_downdate(&mut self, d: Downdate) {
        self.downdate = d;
    }

    pub fn pose(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }

    pub fn n_landmarks(&self) -> usize {
        (self.dim - 3) / 2
    }

    /// Dimension of the state, `3 + 2n`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Position of landmark `j`.
    ///
    /// # Panics
    /// If `j >= n_landmarks()`.
    pub fn landmark(&self, j: usize) -> Vector2<f64> {
        assert!(j < self.n_landmarks(), "landmark {j} out of range");
        Vector2::new(self.x[3 + 2 * j], self.x[4 + 2 * j])
    }

    /// The state `x` (a view of the used part of the storage).
    pub fn x(&self) -> DVectorView<'_, f64> {
        self.x.rows(0, self.dim)
    }

    /// The covariance `P` (a view of the used part of the storage).
    pub fn P(&self) -> DMatrixView<'_, f64> {
        self.P.view((0, 0), (self.dim, self.dim))
    }

    /// The state-form association problem of measurements `z` at the current state.
    pub fn frame<'a>(&'a self, z: &'a [Vector2<f64>], sensor: &'a RangeBearing) -> Frame<'a> {
        Frame {
            x: self.x(),
            P: self.P(),
            z,
            sensor,
        }
    }

    /// Makes room for `extra` more state entries, doubling the capacity when needed.
    fn reserve(&mut self, extra: usize) {
        let need = self.dim + extra;
        let cap = self.x.len();
        if need <= cap {
            return;
        }
        // Grow by a quarter (at least 32 landmarks): the copy is O(n²) but happens once per
        // growth, so O(n) per added landmark amortised, and the storage stays within 1.56×
        // of P's size (doubling would allow 4×: 2.3 GB for 5000 landmarks).
        let new_cap = need.max(cap + (cap / 4).max(2 * INITIAL_LANDMARKS));
        let d = self.dim;
        let mut x = DVector::zeros(new_cap);
        x.rows_mut(0, d).copy_from(&self.x.rows(0, d));
        let mut P = DMatrix::zeros(new_cap, new_cap);
        P.view_mut((0, 0), (d, d)).copy_from(&self.P.view((0, 0), (d, d)));
        self.x = x;
        self.P = P;
    }

    /// Prediction with control `u`, control noise `Q` (2×2), over `dt` seconds. O(n):
    /// `x_v ← f(x_v, u)`, `P_vv ← Fx P_vv Fxᵀ + Fu Q Fuᵀ`, `P_vm ← Fx P_vm` (and `P_mv` its
    /// transpose); `P_mm` is not touched. `Fx`, `Fu` are evaluated at the prior pose.
    pub fn predict(&mut self, model: &dyn MotionModel, u: &Vector2<f64>, Q: &Matrix2<f64>, dt: f64) {
        let pose = self.pose();
        let (Fx, Fu) = model.jacobians(&pose, u, dt);
        let new_pose = model.predict(&pose, u, dt);
        self.x[0] = new_pose.x;
        self.x[1] = new_pose.y;
        self.x[2] = wrap_angle(new_pose.z);
        let P_vv: Matrix3<f64> = self.P.fixed_view::<3, 3>(0, 0).into_owned();
        let mut P_vv = Fx * P_vv * Fx.transpose() + Fu * Q * Fu.transpose();
        P_vv = (P_vv + P_vv.transpose()) * 0.5;
        self.P.fixed_view_mut::<3, 3>(0, 0).copy_from(&P_vv);
        for c in 3..self.dim {
            let v = Fx * self.P.fixed_view::<3, 1>(0, c);
            self.P.fixed_view_mut::<3, 1>(0, c).copy_from(&v);
            self.P.fixed_view_mut::<1, 3>(c, 0).copy_from(&v.transpose());
        }
    }

    /// Batch update with pairs `(landmark index, measurement)`, all of one frame at once.
    ///
    /// Stacked innovation `ν` (bearings wrapped), `H` with row block `t` non-zero only in the
    /// pose columns and those of its landmark, `S = H P Hᵀ + R` (2k×2k), and with the
    /// Cholesky factor `L Lᵀ = S` and `W = L⁻¹ (P Hᵀ)ᵀ`: `x ← x + Wᵀ L⁻¹ ν` (that is
    /// `x + K ν`, `K = P Hᵀ S⁻¹`) and `P ← P − Wᵀ W` (that is `P − K S Kᵀ`; standard form,
    /// not Joseph). `P Hᵀ` is formed from the sparsity of `H` in O(k·n); the whole update is
    /// O(k·n²), one pass over `P`. The d × 2k intermediates live in buffers reused from one
    /// update to the next.
    ///
    /// Errors leave the state untouched: an unknown landmark index, a landmark on the
    /// sensor, or `S` not positive definite (or not finite).
    pub fn update(&mut self, sensor: &RangeBearing, pairs: &[(usize, Vector2<f64>)]) -> Result<(), EkfError> {
        self.update_parts(sensor, pairs).map(|_| ())
    }

    /// [`Ekf::update`], returning what the compressed filter accumulates: `L⁻¹` (2k × 2k)
    /// and `e = L⁻¹ ν`; `None` for no pairs. The update's `Wᵀ = P Hᵀ L⁻ᵀ` (of the `P`
    /// before the update) and `H` stay readable through [`Ekf::last_update`].
    pub(crate) fn update_parts(
        &mut self,
        sensor: &RangeBearing,
        pairs: &[(usize, Vector2<f64>)],
    ) -> Result<Option<UpdateParts>, EkfError> {
        let k = pairs.len();
        if k == 0 {
            return Ok(None);
        }
        let d = self.dim;
        let K = 2 * k;
        let n = self.n_landmarks();
        let pose = self.pose();
        let ws = &mut self.ws;
        ws.Hx.clear();
        ws.Hl.clear();
        ws.col.clear();
        let mut nu = DVector::zeros(K);
        for (t, (j, z)) in pairs.iter().enumerate() {
            if *j >= n {
                return Err(EkfError::UnknownLandmark { index: *j, n });
            }
            let lm = Vector2::new(self.x[3 + 2 * j], self.x[4 + 2 * j]);
            let range = (lm - pose.xy()).norm();
            if range.is_nan() || range < MIN_RANGE {
                return Err(EkfError::LandmarkOnSensor { index: *j });
            }
            let v = RangeBearing::innovation(z, &sensor.predict(&pose, &lm));
            nu[2 * t] = v.x;
            nu[2 * t + 1] = v.y;
            let (hx, hl) = sensor.jacobians(&pose, &lm);
            ws.Hx.push(hx);
            ws.Hl.push(hl);
            ws.col.push(3 + 2 * j);
        }
        let P = self.P.view((0, 0), (d, d));
        // P Hᵀ, d × 2k: column block t = P[:, v] Hx_tᵀ + P[:, f_t] Hl_tᵀ.
        ws.PHt.resize(d * K, 0.0);
        let mut PHt = DMatrixViewMut::from_slice(&mut ws.PHt[..d * K], d, K);
        for t in 0..k {
            let mut blk = PHt.columns_mut(2 * t, 2);
            blk.gemm(1.0, &P.columns(0, 3), &ws.Hx[t].transpose(), 0.0);
            blk.gemm(1.0, &P.columns(ws.col[t], 2), &ws.Hl[t].transpose(), 1.0);
        }
        // S = H (P Hᵀ) + R, block (s, t) from the pose rows and landmark rows of P Hᵀ.
        let mut S = DMatrix::zeros(K, K);
        for s in 0..k {
            for t in 0..k {
                let mut b: Matrix2<f64> = ws.Hx[s] * PHt.fixed_view::<3, 2>(0, 2 * t)
                    + ws.Hl[s] * PHt.fixed_view::<2, 2>(ws.col[s], 2 * t);
                if s == t {
                    b += sensor.R;
                }
                S.fixed_view_mut::<2, 2>(2 * s, 2 * t).copy_from(&b);
            }
        }
        let S = (&S + S.transpose()) * 0.5;
        if !S.iter().all(|v| v.is_finite()) {
            return Err(EkfError::NotPositiveDefinite);
        }
        let chol = Cholesky::new(S).ok_or(EkfError::NotPositiveDefinite)?;
        let L = chol.l_dirty();
        // L⁻¹ explicitly (2k × 2k, cheap) so that W = L⁻¹ (P Hᵀ)ᵀ is one GEMM instead of d
        // small triangular solves. `Blocked`: both through faer's triangular kernels.
        let blocked = self.downdate == Downdate::Blocked;
        let Linv = if blocked {
            dense::inv_lower(L)
        } else {
            let mut Linv = DMatrix::identity(K, K);
            if !L.solve_lower_triangular_mut(&mut Linv) {
                return Err(EkfError::NotPositiveDefinite);
            }
            Linv
        };
        ws.Wt.resize(d * K, 0.0);
        if blocked {
            let PHt = faer::MatRef::from_column_major_slice(&ws.PHt[..d * K], d, K);
            dense::mul_tr_lower_into(&mut ws.Wt, PHt, &Linv);
        } else {
            let mut Wt = DMatrixViewMut::from_slice(&mut ws.Wt[..d * K], d, K);
            Wt.gemm(1.0, &PHt, &Linv.transpose(), 0.0);
        }
        ws.W.resize(K * d, 0.0);
        let mut W = DMatrixViewMut::from_slice(&mut ws.W[..K * d], K, d);
        DMatrixView::from_slice(&ws.Wt[..d * K], d, K).transpose_to(&mut W);
        let e = &Linv * nu;
        if !(ws.Wt[..d * K].iter().all(|v| v.is_finite()) && e.iter().all(|v| v.is_finite())) {
            return Err(EkfError::NotPositiveDefinite);
        }
        // Nothing can fail from here on.
        let W = DMatrixView::from_slice(&ws.W[..K * d], K, d);
        let dx = W.tr_mul(&e);
        let mut xs = self.x.rows_mut(0, d);
        xs += dx;
        self.x[2] = wrap_angle(self.x[2]);
        // P − Wᵀ W keeps P exactly symmetric: entry (r, c) and (c, r) accumulate the same
        // products in the same order (tested bit for bit below), so no O(n²)
        // re-symmetrisation pass is needed. `gram` gives nalgebra's gemm result bit for bit.
        let ld = self.P.nrows();
        let (P, Wt, W) = (self.P.as_mut_slice(), &ws.Wt[..d * K], &ws.W[..K * d]);
        match self.downdate {
            Downdate::Full { parallel } => gram::sub_gram(P, ld, d, Wt, W, K, &mut ws.pack, parallel),
            Downdate::Symmetric { parallel } => {
                gram::sub_gram_sym(P, ld, d, Wt, W, K, &mut ws.pack, parallel)
            }
            Downdate::Blocked => dense::sub_gram_lower(P, ld, d, Wt, K),
        }
        Ok(Some(UpdateParts { Linv, e }))
    }

    /// The last update's `Wᵀ` (d × 2k, column-major, of the state before it) and the
    /// non-zero blocks of its `H`: per pair `Hx` (2×3, pose columns), `Hl` (2×2) and the
    /// state index of its landmark's first coordinate.
    pub(crate) fn last_update(&self) -> LastUpdate<'_> {
        let k = self.ws.col.len();
        LastUpdate {
            Wt: &self.ws.Wt[..self.dim * 2 * k],
            Hx: &self.ws.Hx,
            Hl: &self.ws.Hl,
            col: &self.ws.col,
        }
    }

    /// Adds a landmark initialised from measurement `z` with full cross-covariances and
    /// returns its index: `f = g(x_v, z)`, `P_ff = Gx P_vv Gxᵀ + Gz R Gzᵀ`,
    /// `P_f· = Gx P_v·`. O(n) (amortised: the storage doubles when full).
    pub fn augment(&mut self, sensor: &RangeBearing, z: &Vector2<f64>) -> usize {
        self.reserve(2);
        let d = self.dim;
        let pose = self.pose();
        let lm = sensor.inverse(&pose, z);
        let (Gx, Gz) = sensor.inverse_jacobians(&pose, z);
        for c in 0..d {
            let v = Gx * self.P.fixed_view::<3, 1>(0, c);
            self.P.fixed_view_mut::<2, 1>(d, c).copy_from(&v);
            self.P.fixed_view_mut::<1, 2>(c, d).copy_from(&v.transpose());
        }
        let P_vv: Matrix3<f64> = self.P.fixed_view::<3, 3>(0, 0).into_owned();
        let P_ff = Gx * P_vv * Gx.transpose() + Gz * sensor.R * Gz.transpose();
        let P_ff = (P_ff + P_ff.transpose()) * 0.5;
        self.P.fixed_view_mut::<2, 2>(d, d).copy_from(&P_ff);
        self.x[d] = lm.x;
        self.x[d + 1] = lm.y;
        self.dim += 2;
        (d - 3) / 2
    }

    /// Removes landmark `j` (its rows and columns); later indices shift down by one.
    ///
    /// # Panics
    /// If `j >= n_landmarks()`.
    pub fn remove_landmark(&mut self, j: usize) {
        self.remove_landmarks(&[j]);
    }

    /// Removes the landmarks `js` (strictly ascending) in one pass over `P` from the first
    /// removed entry on, moving runs of kept entries in place (block copies: O(n²) bytes
    /// moved, nothing before the first removed landmark touched); the others keep their
    /// order and shift down.
    ///
    /// # Panics
    /// If `js` is not strictly ascending or holds an index `>= n_landmarks()`.
    pub fn remove_landmarks(&mut self, js: &[usize]) {
        if js.is_empty() {
            return;
        }
        let n = self.n_landmarks();
        assert!(
            js.windows(2).all(|w| w[0] < w[1]) && js.last().is_some_and(|&j| j < n),
            "landmarks to remove {js:?} must be ascending and below {n}"
        );
        let d = self.dim;
        // Kept state indices, in order, as runs `(to, from, len)` of consecutive entries;
        // everything before the first removed entry stays where it is.
        let first = 3 + 2 * js[0];
        let mut runs: Vec<(usize, usize, usize)> = Vec::with_capacity(js.len() + 1);
        let mut to = first;
        let mut from = first;
        for &j in js {
            let gap = 3 + 2 * j;
            if gap > from {
                runs.push((to, from, gap - from));
                to += gap - from;
            }
            from = gap + 2;
        }
        if d > from {
            runs.push((to, from, d - from));
            to += d - from;
        }
        let kept = to;
        // Column-major with stride `cap`: a source is never behind its destination (in a
        // column's rows, and across columns), so moving columns in ascending order, each
        // by runs, is an in-place forward copy. Columns before `first` keep their rows
        // before `first`; a moved column takes them whole from its source column.
        let cap = self.P.nrows();
        let P = self.P.as_mut_slice();
        for c in 0..first {
            for &(to, from, len) in &runs {
                P.copy_within(c * cap + from..c * cap + from + len, c * cap + to);
            }
        }
        for &(tc, fc, len) in &runs {
            for k in 0..len {
                let (c, sc) = (tc + k, fc + k);
                P.copy_within(sc * cap..sc * cap + first, c * cap);
                for &(to, from, len) in &runs {
                    P.copy_within(sc * cap + from..sc * cap + from + len, c * cap + to);
                }
            }
        }
        let x = self.x.as_mut_slice();
        for &(to, from, len) in &runs {
            x.copy_within(from..from + len, to);
        }
        self.dim = kept;
    }

    /// Checks the filter: every number finite, `P` symmetric (`|P_ij − P_ji| ≤ tol · s_ij`
    /// with `s_ij = max(√(P_ii P_jj), |P_ij|, |P_ji|)`), and `P` positive semi-definite
    /// (a Cholesky factorisation of `P + εI` succeeds, `ε = max(tol, f64::EPSILON) ·
    /// trace(P) / dim`, at least the smallest positive f64 so that a zero `P` passes). O(n³) (the factorisation): meant for debugging runs.
    pub fn check_health(&self, tol: f64) -> Result<(), HealthError> {
        let d = self.dim;
        if let Some((index, &value)) = self.x.rows(0, d).iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(HealthError::NonFiniteState { index, value });
        }
        let P = self.P();
        for c in 0..d {
            for r in 0..d {
                let value = P[(r, c)];
                if !value.is_finite() {
                    return Err(HealthError::NonFiniteCovariance { i: r, j: c, value });
                }
            }
        }
        for c in 0..d {
            for r in (c + 1)..d {
                let (a, b) = (P[(r, c)], P[(c, r)]);
                let scale = (P[(r, r)] * P[(c, c)]).abs().sqrt().max(a.abs()).max(b.abs());
                let relative = if scale > 0.0 { (a - b).abs() / scale } else { 0.0 };
                if relative > tol {
                    return Err(HealthError::Asymmetric {
                        i: r,
                        j: c,
                        a,
                        b,
                        relative,
                        tol,
                    });
                }
            }
        }
        let trace = P.trace();
        let eps = (tol.max(f64::EPSILON) * trace / d as f64).max(f64::MIN_POSITIVE);
        let mut A = P.into_owned();
        for i in 0..d {
            A[(i, i)] += eps;
        }
        if trace.is_nan() || trace < 0.0 || Cholesky::new(A).is_none() {
            return Err(HealthError::NotPositiveSemiDefinite { eps, trace });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BearingConvention, VictoriaPark};
    use approx::assert_relative_eq;

    fn sensor() -> RangeBearing {
        RangeBearing::new(BearingConvention::Laser, 0.3, 0.02, 50.0)
    }

    fn filter_with(n: usize) -> Ekf {
        let mut e = Ekf::new(
            Vector3::new(1.0, 2.0, 0.3),
            Matrix3::from_diagonal(&Vector3::new(0.1, 0.2, 0.01)),
        );
        for j in 0..n {
            let z = Vector2::new(5.0 + j as f64, -1.0 + 0.1 * j as f64);
            assert_eq!(e.augment(&sensor(), &z), j);
        }
        e
    }

    /// The update as first written (plain nalgebra products, fresh allocations): the
    /// optimised [`Ekf::update`] must reproduce it bit for bit.
    fn reference_update(
        f: &mut Ekf,
        sensor: &RangeBearing,
        pairs: &[(usize, Vector2<f64>)],
    ) -> Result<(), EkfError> {
        let k = pairs.len();
        if k == 0 {
            return Ok(());
        }
        let d = f.dim;
        let n = f.n_landmarks();
        let pose = f.pose();
        let mut Hx: Vec<Matrix2x3<f64>> = Vec::with_capacity(k);
        let mut Hl: Vec<Matrix2<f64>> = Vec::with_capacity(k);
        let mut col: Vec<usize> = Vec::with_capacity(k);
        let mut nu = DVector::zeros(2 * k);
        for (t, (j, z)) in pairs.iter().enumerate() {
            if *j >= n {
                return Err(EkfError::UnknownLandmark { index: *j, n });
            }
            let lm = f.landmark(*j);
            let range = (lm - pose.xy()).norm();
            if range.is_nan() || range < MIN_RANGE {
                return Err(EkfError::LandmarkOnSensor { index: *j });
            }
            let v = RangeBearing::innovation(z, &sensor.predict(&pose, &lm));
            nu[2 * t] = v.x;
            nu[2 * t + 1] = v.y;
            let (hx, hl) = sensor.jacobians(&pose, &lm);
            Hx.push(hx);
            Hl.push(hl);
            col.push(3 + 2 * j);
        }
        let P = f.P.view((0, 0), (d, d));
        // P Hᵀ, d × 2k: column block t = P[:, v] Hx_tᵀ + P[:, f_t] Hl_tᵀ.
        let mut PHt = DMatrix::zeros(d, 2 * k);
        for t in 0..k {
            let mut blk = PHt.columns_mut(2 * t, 2);
            blk.gemm(1.0, &P.columns(0, 3), &Hx[t].transpose(), 0.0);
            blk.gemm(1.0, &P.columns(col[t], 2), &Hl[t].transpose(), 1.0);
        }
        // S = H (P Hᵀ) + R, block (s, t) from the pose rows and landmark rows of P Hᵀ.
        let mut S = DMatrix::zeros(2 * k, 2 * k);
        for s in 0..k {
            for t in 0..k {
                let mut b: Matrix2<f64> =
                    Hx[s] * PHt.fixed_view::<3, 2>(0, 2 * t) + Hl[s] * PHt.fixed_view::<2, 2>(col[s], 2 * t);
                if s == t {
                    b += sensor.R;
                }
                S.fixed_view_mut::<2, 2>(2 * s, 2 * t).copy_from(&b);
            }
        }
        let S = (&S + S.transpose()) * 0.5;
        if !S.iter().all(|v| v.is_finite()) {
            return Err(EkfError::NotPositiveDefinite);
        }
        let chol = Cholesky::new(S).ok_or(EkfError::NotPositiveDefinite)?;
        let L = chol.l_dirty();
        // L⁻¹ explicitly (2k × 2k, cheap) so that W = L⁻¹ (P Hᵀ)ᵀ is one GEMM instead of d
        // small triangular solves.
        let mut Linv = DMatrix::identity(2 * k, 2 * k);
        if !L.solve_lower_triangular_mut(&mut Linv) {
            return Err(EkfError::NotPositiveDefinite);
        }
        let Wt = &PHt * Linv.transpose();
        let W = Wt.transpose();
        let e = &Linv * nu;
        if !(W.iter().all(|v| v.is_finite()) && e.iter().all(|v| v.is_finite())) {
            return Err(EkfError::NotPositiveDefinite);
        }
        // Nothing can fail from here on.
        let dx = W.tr_mul(&e);
        let mut xs = f.x.rows_mut(0, d);
        xs += dx;
        f.x[2] = wrap_angle(f.x[2]);
        let mut Pm = f.P.view_mut((0, 0), (d, d));
        // P − Wᵀ W keeps P exactly symmetric: entry (r, c) and (c, r) accumulate the same
        // products in the same order (tested bit for bit below), so no O(n²)
        // re-symmetrisation pass is needed. `gram` gives nalgebra's gemm result bit for bit.
        Pm.gemm(-1.0, &Wt, &W, 1.0);
        Ok(())
    }

    #[test]
    fn update_matches_the_reference_bit_for_bit() {
        // k = 1, 2 take nalgebra's small-product path (2k ≤ 5), k ≥ 3 matrixmultiply; tiny
        // maps (d ≤ 5) take the small path whatever k.
        for (n, seed) in [
            (1usize, 1u64),
            (2, 2),
            (3, 3),
            (8, 4),
            (41, 5),
            (130, 6),
            (333, 7),
        ] {
            let s = crate::slam::synthetic::scene(n, 14, 25.0, seed);
            for k in 1..=s.z.len().min(14) {
                let pairs: Vec<(usize, Vector2<f64>)> =
                    s.truth.iter().copied().zip(s.z.iter().copied()).take(k).collect();
                let mut a = s.ekf.clone();
                let mut b = s.ekf.clone();
                // Twice, so that the second update runs on reused (dirty) buffers.
                for _ in 0..2 {
                    a.update(&s.sensor, &pairs).expect("PD");
                    reference_update(&mut b, &s.sensor, &pairs).expect("PD");
                }
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(a.x().as_slice()),
                    bits(b.x().as_slice()),
                    "x, n = {n}, k = {k}"
                );
                let (pa, pb) = (a.P().into_owned(), b.P().into_owned());
                assert_eq!(bits(pa.as_slice()), bits(pb.as_slice()), "P, n = {n}, k = {k}");
            }
        }
    }

    #[test]
    fn the_blocked_downdate_is_the_update_to_rounding_and_symmetric() {
        for (n, seed) in [(2usize, 2u64), (41, 5), (333, 7)] {
            let s = crate::slam::synthetic::scene(n, 14, 25.0, seed);
            let pairs: Vec<(usize, Vector2<f64>)> =
                s.truth.iter().copied().zip(s.z.iter().copied()).collect();
            let mut a = s.ekf.clone();
            let mut b = s.ekf.clone();
            b.set_downdate(Downdate::Blocked);
            for _ in 0..2 {
                a.update(&s.sensor, &pairs).expect("PD");
                b.update(&s.sensor, &pairs).expect("PD");
            }
            let (pa, pb) = (a.P(), b.P());
            assert!((pa - pb).amax() <= 1e-12 * pa.amax(), "n = {n}");
            assert!((a.x() - b.x()).amax() <= 1e-12 * a.x().amax(), "n = {n}");
            assert_eq!(pb, pb.transpose(), "n = {n}: exactly symmetric");
        }
    }

    #[test]
    fn covariance_stays_exactly_symmetric_on_large_maps() {
        // Large enough for the blocked GEMM kernels: symmetry must hold bit for bit.
        let s = crate::slam::synthetic::scene(300, 12, 60.0, 5);
        let mut e = s.ekf.clone();
        let model = crate::model::VictoriaPark::default();
        let Q = Matrix2::new(0.64, 0.0, 0.0, 1e-3);
        let pairs: Vec<(usize, Vector2<f64>)> = s.truth.iter().copied().zip(s.z.iter().copied()).collect();
        for k in 0..20 {
            e.predict(&model, &Vector2::new(2.0, 0.01), &Q, 0.025);
            e.update(&s.sensor, &pairs).expect("update");
            if k % 5 == 0 {
                e.augment(&s.sensor, &Vector2::new(12.0 + k as f64, 1.0));
            }
            let P = e.P();
            for c in 0..e.dim() {
                for r in 0..c {
                    assert_eq!(
                        P[(r, c)].to_bits(),
                        P[(c, r)].to_bits(),
                        "P[{r},{c}] after step {k}"
                    );
                }
            }
        }
    }

    #[test]
    fn augment_places_landmark_by_inverse_model_with_cross_covariance() {
        let s = sensor();
        let mut e = filter_with(0);
        let z = Vector2::new(10.0, std::f64::consts::FRAC_PI_2);
        e.augment(&s, &z);
        // Straight ahead along the heading 0.3.
        assert_relative_eq!(
            e.landmark(0),
            Vector2::new(1.0 + 10.0 * 0.3f64.cos(), 2.0 + 10.0 * 0.3f64.sin()),
            epsilon = 1e-12
        );
        let (Gx, Gz) = s.inverse_jacobians(&Vector3::new(1.0, 2.0, 0.3), &z);
        let P_vv: Matrix3<f64> = e.P().fixed_view::<3, 3>(0, 0).into_owned();
        let P_ff: Matrix2<f64> = e.P().fixed_view::<2, 2>(3, 3).into_owned();
        let P_fv: Matrix2x3<f64> = e.P().fixed_view::<2, 3>(3, 0).into_owned();
        assert_relative_eq!(
            P_ff,
            Gx * P_vv * Gx.transpose() + Gz * s.R * Gz.transpose(),
            epsilon = 1e-12
        );
        assert_relative_eq!(P_fv, Gx * P_vv, epsilon = 1e-12);
        assert_eq!(e.P(), e.P().transpose());
    }

    #[test]
    fn storage_grows_past_initial_capacity() {
        let e = filter_with(INITIAL_LANDMARKS + 5);
        assert_eq!(e.n_landmarks(), INITIAL_LANDMARKS + 5);
        assert_eq!(e.x().len(), e.dim());
        assert_eq!(e.P().nrows(), e.dim());
        // Same numbers as a filter that never had to grow.
        let mut big = Ekf::from_parts(DVector::zeros(3), DMatrix::zeros(3, 3)).expect("dims");
        big.x[0] = 1.0;
        big.x[1] = 2.0;
        big.x[2] = 0.3;
        big.P
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::from_diagonal(&Vector3::new(0.1, 0.2, 0.01)));
        for j in 0..INITIAL_LANDMARKS + 5 {
            big.augment(&sensor(), &Vector2::new(5.0 + j as f64, -1.0 + 0.1 * j as f64));
        }
        assert_eq!(big.P(), e.P());
        assert_eq!(big.x(), e.x());
    }

    #[test]
    fn remove_landmark_deletes_rows_and_columns() {
        let mut e = filter_with(4);
        let before = e.P().into_owned();
        let xb = e.x().into_owned();
        e.remove_landmark(1);
        let keep: Vec<usize> = (0..11).filter(|i| *i != 5 && *i != 6).collect();
        assert_eq!(e.n_landmarks(), 3);
        for (r, &sr) in keep.iter().enumerate() {
            assert_eq!(e.x()[r], xb[sr]);
            for (c, &sc) in keep.iter().enumerate() {
                assert_eq!(e.P()[(r, c)], before[(sr, sc)]);
            }
        }
        e.remove_landmark(2);
        assert_eq!(e.n_landmarks(), 2);
        assert_eq!(e.landmark(1), Vector2::new(xb[7], xb[8]));
    }

    proptest::proptest! {
        /// Removal by runs in place keeps exactly the kept entries, in order, whatever the
        /// landmarks removed and however far the storage reaches beyond the state.
        #[test]
        fn removal_keeps_exactly_the_kept_entries(
            n in 1usize..40,
            mask in proptest::collection::vec(proptest::bool::weighted(0.3), 40),
        ) {
            let mut e = filter_with(n);
            let d = e.dim;
            for c in 0..d {
                e.x[c] = c as f64;
                for r in 0..d {
                    e.P[(r, c)] = (r * 1000 + c) as f64;
                }
            }
            let js: Vec<usize> = (0..n).filter(|&j| mask[j]).collect();
            let keep: Vec<usize> = (0..d).filter(|&i| i < 3 || !mask[(i - 3) / 2]).collect();
            e.remove_landmarks(&js);
            proptest::prop_assert_eq!(e.dim, keep.len());
            for (c, &sc) in keep.iter().enumerate() {
                proptest::prop_assert_eq!(e.x[c], sc as f64);
                for (r, &sr) in keep.iter().enumerate() {
                    proptest::prop_assert_eq!(e.P[(r, c)], (sr * 1000 + sc) as f64);
                }
            }
        }
    }

    #[test]
    fn removing_several_landmarks_at_once_equals_one_by_one() {
        let mut a = filter_with(9);
        let mut b = a.clone();
        a.remove_landmarks(&[0, 3, 4, 8]);
        for j in [8, 4, 3, 0] {
            b.remove_landmark(j);
        }
        assert_eq!(a.x(), b.x());
        assert_eq!(a.P(), b.P());
        assert_eq!(a.n_landmarks(), 5);
        // The state can grow again afterwards.
        let j = a.augment(&sensor(), &Vector2::new(7.0, 0.2));
        assert_eq!(j, 5);
        a.check_health(1e-9).expect("healthy");
    }

    #[test]
    fn update_reduces_uncertainty_and_moves_towards_measurement() {
        let s = sensor();
        let mut e = filter_with(2);
        let pose = e.pose();
        let zhat = s.predict(&pose, &e.landmark(0));
        let z = zhat + Vector2::new(0.5, 0.0);
        let tr = e.P().trace();
        e.update(&s, &[(0, z)]).expect("PD");
        assert!(e.P().trace() < tr);
        let after = s.predict(&e.pose(), &e.landmark(0));
        assert!((after.x - z.x).abs() < 0.5);
        e.check_health(1e-9).expect("healthy");
    }

    #[test]
    fn failing_update_leaves_state_untouched() {
        let s = RangeBearing::new(BearingConvention::Laser, 0.0, 0.0, 50.0);
        let mut e = Ekf::from_parts(
            DVector::from_vec(vec![0.0, 0.0, 0.0, 10.0, 0.0]),
            DMatrix::zeros(5, 5),
        )
        .expect("dims");
        let (x0, P0) = (e.x().into_owned(), e.P().into_owned());
        assert_eq!(
            e.update(&s, &[(0, Vector2::new(9.0, 0.0))]),
            Err(EkfError::NotPositiveDefinite)
        );
        assert_eq!(
            e.update(&s, &[(3, Vector2::new(9.0, 0.0))]),
            Err(EkfError::UnknownLandmark { index: 3, n: 1 })
        );
        assert_eq!(e.x(), x0);
        assert_eq!(e.P(), P0);
        let mut on = Ekf::from_parts(DVector::zeros(5), DMatrix::identity(5, 5)).expect("dims");
        assert_eq!(
            on.update(&sensor(), &[(0, Vector2::new(1.0, 0.0))]),
            Err(EkfError::LandmarkOnSensor { index: 0 })
        );
        assert!(Ekf::from_parts(DVector::zeros(4), DMatrix::zeros(4, 4)).is_err());
    }

    #[test]
    fn predict_moves_pose_and_keeps_health() {
        let mut e = filter_with(3);
        let lm = e.P().view((3, 3), (6, 6)).into_owned();
        let Q = Matrix2::from_diagonal(&Vector2::new(0.8 * 0.8, 0.03 * 0.03));
        e.predict(&VictoriaPark::default(), &Vector2::new(2.0, 0.0), &Q, 0.5);
        assert_relative_eq!(e.pose().x, 1.0 + 0.3f64.cos(), epsilon = 1e-12);
        assert_eq!(e.P().view((3, 3), (6, 6)), lm);
        e.check_health(1e-12).expect("healthy");
    }

    #[test]
    fn health_check_catches_asymmetry_nan_and_indefiniteness() {
        let e = filter_with(1);
        e.check_health(1e-12).expect("healthy");
        let mut a = e.clone();
        a.P[(0, 3)] += 1e-3;
        assert!(matches!(
            a.check_health(1e-9),
            Err(HealthError::Asymmetric { .. })
        ));
        let mut b = e.clone();
        b.P[(4, 4)] = f64::NAN;
        assert!(matches!(
            b.check_health(1e-9),
            Err(HealthError::NonFiniteCovariance { i: 4, j: 4, .. })
        ));
        let mut c = e.clone();
        c.x[1] = f64::INFINITY;
        assert!(matches!(
            c.check_health(1e-9),
            Err(HealthError::NonFiniteState { index: 1, .. })
        ));
        let mut d = e.clone();
        d.P[(1, 1)] = -1.0;
        assert!(matches!(
            d.check_health(1e-9),
            Err(HealthError::NotPositiveSemiDefinite { .. })
        ));
    }
}
