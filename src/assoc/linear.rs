//! The EKF (linearised) joint model and the incremental joint NIS shared by the searches.
//!
//! [`EkfModel`] linearises `h` at the predicted state, as classic JCBB does (Neira & Tardós
//! 2001; Eq. 5 of the OCDJCBB paper): for feature `j`, `H_j` is non-zero only in the pose
//! columns (`Hx_j`, 2×3) and in the columns of `f_j` (`Hl_j`, 2×2), so block `(j, l)` of
//! `S = H P Hᵀ + R` is
//!
//! ```text
//! S_jl = Hx_j P_vv Hx_lᵀ + Hx_j P_vl Hl_lᵀ + Hl_j P_jv Hx_lᵀ + Hl_j P_jl Hl_lᵀ (+ R if j = l)
//! ```
//!
//! computed in O(1) from per-feature precomputations, never forming `H P Hᵀ`.
//!
//! [`JointNis`] keeps the lower Cholesky factor `L` of `S_H` and `y = L⁻¹ ν_H` for a growing
//! hypothesis `H`, so that adding a pairing costs O(k²) and the joint NIS is `D = |y|²`
//! (Eq. 3) without any O(k³) inverse.

use nalgebra::{DMatrixView, Matrix2, Matrix2x3, Matrix3x2, Vector2, Vector3};

use super::{AssocError, Frame, JointModel};
use crate::geometry::wrap_angle;

/// Landmarks closer to the sensor than this (m) make the range-bearing Jacobians singular.
const MIN_RANGE: f64 = 1e-9;

/// The linearised joint model of a state-form [`Frame`] over a subset of its map features.
///
/// Per feature it precomputes `ẑ_j`, `Hx_j`, `Hl_j`, `T_j = Hx_j P_vv + Hl_j P_jv` (2×3),
/// `W_j = P_vj Hl_jᵀ` (3×2) and the diagonal block `S_jj`; an off-diagonal block is then
/// `S_jl = T_j Hx_lᵀ + Hx_j W_l + Hl_j P_jl Hl_lᵀ`.
#[derive(Clone, Debug)]
pub struct EkfModel<'a> {
    P: DMatrixView<'a, f64>,
    features: Vec<usize>,
    zhat: Vec<Vector2<f64>>,
    Hx: Vec<Matrix2x3<f64>>,
    Hl: Vec<Matrix2<f64>>,
    T: Vec<Matrix2x3<f64>>,
    W: Vec<Matrix3x2<f64>>,
    S_diag: Vec<Matrix2<f64>>,
}

impl<'a> EkfModel<'a> {
    /// The model of map features `features` (map indices, any order, no repeats) of `frame`.
    ///
    /// Errors: an index out of range or repeated, a state/covariance size mismatch, a non-finite
    /// prediction, or a landmark on top of the sensor (range below 1e-9 m, where the
    /// Jacobians are undefined).
    pub fn new(frame: &Frame<'a>, features: &[usize]) -> Result<EkfModel<'a>, AssocError> {
        frame.check_shape()?;
        let n_map = frame.n_features();
        let k = features.len();
        let pose = Vector3::new(frame.x[0], frame.x[1], frame.x[2]);
        let P = frame.P;
        let P_vv = P.fixed_view::<3, 3>(0, 0).into_owned();
        let R = frame.sensor.R;
        let offset = frame.sensor.convention.offset();
        let mut m = EkfModel {
            P,
            features: Vec::with_capacity(k),
            zhat: Vec::with_capacity(k),
            Hx: Vec::with_capacity(k),
            Hl: Vec::with_capacity(k),
            T: Vec::with_capacity(k),
            W: Vec::with_capacity(k),
            S_diag: Vec::with_capacity(k),
        };
        let mut seen = vec![false; n_map];
        for &f in features {
            if f >= n_map {
                return Err(AssocError::Invalid(format!(
                    "feature index {f} out of range: the map has {n_map} features"
                )));
            }
            if std::mem::replace(&mut seen[f], true) {
                return Err(AssocError::Invalid(format!("feature index {f} listed twice")));
            }
            let c = 3 + 2 * f;
            let lm = Vector2::new(frame.x[c], frame.x[c + 1]);
            // `sensor.predict` and `sensor.jacobians` share dx, dy, q and r = √q (the same
            // expressions, so the same bits as calling them; `(lm − pose).norm()` is √(0 + q)
            // = r as well).
            let dx = lm.x - pose.x;
            let dy = lm.y - pose.y;
            let q = dx * dx + dy * dy;
            let range = q.sqrt();
            if range.is_nan() || range < MIN_RANGE {
                return Err(AssocError::Invalid(format!(
                    "feature {f} at ({}, {}) lies on the sensor (range {range:e} m): \
                     the observation Jacobian is undefined",
                    lm.x, lm.y
                )));
            }
            let zhat = Vector2::new(range, wrap_angle(dy.atan2(dx) - pose.z + offset));
            let r = range;
            let Hl = Matrix2::new(dx / r, dy / r, -dy / q, dx / q);
            let Hx = Matrix2x3::new(-dx / r, -dy / r, 0.0, dy / q, -dx / q, -1.0);
            let (P_jv, P_vj, P_jj) = blocks(&P, c);
            let T = Hx * P_vv + Hl * P_jv;
            let W = P_vj * Hl.transpose();
            let S = T * Hx.transpose() + Hx * W + Hl * P_jj * Hl.transpose() + R;
            if !(zhat.iter().all(|v| v.is_finite()) && S.iter().all(|v| v.is_finite())) {
                return Err(AssocError::Invalid(format!(
                    "feature {f}: non-finite predicted measurement or innovation covariance"
                )));
            }
            m.features.push(f);
            m.zhat.push(zhat);
            m.Hx.push(Hx);
            m.Hl.push(Hl);
            m.T.push(T);
            m.W.push(W);
            m.S_diag.push(S);
        }
        Ok(m)
    }

    /// The model of every map feature of `frame`, in map order (local index = map index).
    pub fn all(frame: &Frame<'a>) -> Result<EkfModel<'a>, AssocError> {
        let n = if frame.x.len() >= 3 { frame.n_features() } else { 0 };
        let features: Vec<usize> = (0..n).collect();
        EkfModel::new(frame, &features)
    }

    /// `Hx_j` (2×3), the Jacobian of `h` with respect to the pose, for local feature `j`.
    pub fn hx(&self, j: usize) -> &Matrix2x3<f64> {
        &self.Hx[j]
    }

    /// `Hl_j` (2×2), the Jacobian of `h` with respect to the landmark, for local feature `j`.
    pub fn hl(&self, j: usize) -> &Matrix2<f64> {
        &self.Hl[j]
    }
}

/// `P_jv` (2×3), `P_vj` (3×2) and `P_jj` (2×2) of the landmark whose first state index is
/// `c`, read column by column.
#[inline]
fn blocks(P: &DMatrixView<'_, f64>, c: usize) -> (Matrix2x3<f64>, Matrix3x2<f64>, Matrix2<f64>) {
    let (c0, c1) = (P.column(c), P.column(c + 1));
    let (v0, v1, v2) = (P.column(0), P.column(1), P.column(2));
    (
        Matrix2x3::new(v0[c], v1[c], v2[c], v0[c + 1], v1[c + 1], v2[c + 1]),
        Matrix3x2::new(c0[0], c1[0], c0[1], c1[1], c0[2], c1[2]),
        Matrix2::new(c0[c], c1[c], c0[c + 1], c1[c + 1]),
    )
}

impl JointModel for EkfModel<'_> {
    fn len(&self) -> usize {
        self.features.len()
    }
    fn feature(&self, j: usize) -> usize {
        self.features[j]
    }
    fn zhat(&self, j: usize) -> Vector2<f64> {
        self.zhat[j]
    }
    fn s_block(&self, j: usize, l: usize) -> Matrix2<f64> {
        if j == l {
            return self.S_diag[j];
        }
        let cj = 3 + 2 * self.features[j];
        let cl = 3 + 2 * self.features[l];
        let P_jl = self.P.fixed_view::<2, 2>(cj, cl).into_owned();
        self.T[j] * self.Hx[l].transpose()
            + self.Hx[j] * self.W[l]
            + self.Hl[j] * P_jl * self.Hl[l].transpose()
    }
    fn angular(&self) -> [bool; 2] {
        [false, true]
    }
}

/// Joint NIS of a growing hypothesis, by an incrementally extended Cholesky factor.
///
/// Holds the lower-triangular `L` with `L Lᵀ = S_H` (the joint innovation covariance of
/// the pairings pushed so far, in push order) and `y = L⁻¹ ν_H`; then `D = νᵀ S⁻¹ ν = |y|²`.
/// [`JointNis::push`] appends the two rows of a new pairing in O(k²) (forward substitution
/// against the existing factor, then a 2×2 Cholesky of the Schur complement);
/// [`JointNis::pop`] removes the last pairing in O(1). All buffers are allocated once, for
/// up to `capacity` pairings.
///
/// [`JointNis::push_keyed`] keeps each pairing's two rows of `L` between pushes: entry `c`
/// of a pairing's row depends only on the pairings at positions up to `c / 2`, so when the
/// same pairing is pushed again after a depth-first search has changed only the pairings
/// from position `p` on, the entries before `2p` are reused and the rest computed as
/// [`JointNis::push`] computes them, in the same order: the result is the same to the bit,
/// in O(k·(k − p)) instead of O(k²).
#[derive(Clone, Debug)]
pub struct JointNis {
    cap: usize,
    /// Row-major `(2·cap)²`; row `r` holds `L[r][0..=r]`.
    L: Vec<f64>,
    y: Vec<f64>,
    /// `D` after each push (`D[0] = 0`).
    D: Vec<f64>,
    /// Local feature index of each pushed pairing.
    feats: Vec<usize>,
    /// Scratch: the two new rows of `S` against the existing pairings.
    row: Vec<f64>,
    /// Pushes so far (never reset), and the value it had when each position was pushed.
    clock: u64,
    pushed_at: Vec<u64>,
    /// The rows of [`JointNis::push_keyed`]'s pairings.
    cache: RowCache,
}

/// Per key of [`JointNis::push_keyed`]: the pairing's two rows of `L`, and the running
/// Schur-complement and `L⁻¹ν` sums at each position, as last computed.
#[derive(Clone, Debug, Default)]
struct RowCache {
    /// The clock when the rows were computed.
    stamp: Vec<u64>,
    /// The number of pairings they were computed against (0: nothing kept).
    len: Vec<usize>,
    /// The pairing's feature and innovation: a key pushed with others is not reused.
    feat: Vec<usize>,
    nu: Vec<Vector2<f64>>,
    /// `2·(2·cap)` per key: the entries of row a, then those of row b.
    rows: Vec<f64>,
    /// `5·(cap + 1)` per key: `(s00, s10, s11, ya, yb)` before position `p`'s columns.
    sums: Vec<f64>,
}

/// The running sums of [`JointNis::push`]: the Schur complement's three entries and `L⁻¹ν`'s
/// two, before any column is subtracted.
const SUMS: usize = 5;

impl JointNis {
    /// An empty hypothesis with room for `capacity` pairings.
    pub fn new(capacity: usize) -> Self {
        let d = 2 * capacity;
        JointNis {
            cap: capacity,
            L: vec![0.0; d * d],
            y: vec![0.0; d],
            D: vec![0.0; capacity + 1],
            feats: Vec::with_capacity(capacity),
            row: vec![0.0; 2 * d],
            clock: 0,
            pushed_at: vec![0; capacity],
            cache: RowCache::default(),
        }
    }

    /// Number of pairings it has room for.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Number of pairings pushed.
    pub fn len(&self) -> usize {
        self.feats.len()
    }

    pub fn is_empty(&self) -> bool {
        self.feats.is_empty()
    }

    /// Joint NIS of the pairings pushed so far (0 when there is none).
    pub fn nis(&self) -> f64 {
        self.D[self.feats.len()]
    }

    /// Local feature indices of the pushed pairings, in push order.
    pub fn features(&self) -> &[usize] {
        &self.feats
    }

    /// Removes every pairing.
    pub fn clear(&mut self) {
        self.feats.clear();
    }

    /// Removes the last pairing (no-op when empty).
    pub fn pop(&mut self) {
        self.feats.pop();
    }

    /// Appends the pairing of innovation `nu` with local feature `j` of `model` and
    /// returns the new joint NIS. On error the hypothesis is left unchanged.
    ///
    /// Errors: the capacity is exhausted, or the extended `S` is not positive definite
    /// (the Schur complement of the new 2×2 block is not PD or not finite).
    pub fn push(&mut self, model: &dyn JointModel, nu: &Vector2<f64>, j: usize) -> Result<f64, AssocError> {
        self.extend(model, nu, j, None)
    }

    /// [`JointNis::push`], keeping the pairing's rows under `key` for its next push: the
    /// same pairing (feature `j`, innovation `nu`) must come with the same key within one
    /// search of one `model`, and keys may be any small integers (storage grows to the
    /// largest). Rows kept under a key are reused only as far as the pairings they were
    /// computed against are still in place, and only for the same `j` and `nu`; the answer
    /// is [`JointNis::push`]'s to the bit.
    pub fn push_keyed(
        &mut self,
        model: &dyn JointModel,
        nu: &Vector2<f64>,
        j: usize,
        key: usize,
    ) -> Result<f64, AssocError> {
        self.extend(model, nu, j, Some(key))
    }

    /// Positions of the current hypothesis whose entries of `key`'s rows are still valid.
    fn reusable(&self, key: usize, nu: &Vector2<f64>, j: usize) -> usize {
        let c = &self.cache;
        if key >= c.len.len() || c.feat[key] != j || c.nu[key] != *nu {
            return 0;
        }
        // `pushed_at` increases along the stack: a position pushed after the rows were
        // computed holds another pairing, and so may every position after it.
        let upto = c.len[key].min(self.feats.len());
        let stamp = c.stamp[key];
        self.pushed_at[..upto].partition_point(|&t| t <= stamp)
    }

    fn grow_cache(&mut self, key: usize) {
        let c = &mut self.cache;
        if key < c.len.len() {
            return;
        }
        let keys = (key + 1).max(2 * c.len.len());
        let stride = 2 * self.cap;
        c.stamp.resize(keys, 0);
        c.len.resize(keys, 0);
        c.feat.resize(keys, usize::MAX);
        c.nu.resize(keys, Vector2::zeros());
        c.rows.resize(keys * 2 * stride, 0.0);
        c.sums.resize(keys * SUMS * (self.cap + 1), 0.0);
    }

    fn extend(
        &mut self,
        model: &dyn JointModel,
        nu: &Vector2<f64>,
        j: usize,
        key: Option<usize>,
    ) -> Result<f64, AssocError> {
        let k = self.feats.len();
        if k >= self.cap {
            return Err(AssocError::Invalid(format!(
                "joint NIS capacity of {} pairings exceeded",
                self.cap
            )));
        }
        let stride = 2 * self.cap;
        let n = 2 * k;
        let (a, b) = (n, n + 1);
        // Positions whose columns are kept, and where the key's storage is.
        let keep = key.map_or(0, |key| self.reusable(key, nu, j));
        if let Some(key) = key {
            self.grow_cache(key);
        }
        let (ra, rb) = (a * stride, b * stride);
        let n0 = 2 * keep;
        if let Some(key) = key {
            let kept = &self.cache.rows[key * 2 * stride..(key + 1) * 2 * stride];
            self.L[ra..ra + n0].copy_from_slice(&kept[..n0]);
            self.L[rb..rb + n0].copy_from_slice(&kept[stride..stride + n0]);
        }
        // New rows of S against the existing pairings: row[0][c], row[1][c] for c ≥ n0.
        for (t, &f) in self.feats.iter().enumerate().skip(keep) {
            let blk = model.s_block(j, f);
            self.row[2 * t] = blk[(0, 0)];
            self.row[2 * t + 1] = blk[(0, 1)];
            self.row[stride + 2 * t] = blk[(1, 0)];
            self.row[stride + 2 * t + 1] = blk[(1, 1)];
        }
        // Forward substitution: L21 = S21 L11⁻ᵀ, written straight into rows a and b of L.
        {
            let (top, bottom) = self.L.split_at_mut(a * stride);
            let (row_a, rest) = bottom.split_at_mut(stride);
            let row_b = &mut rest[..stride];
            forward_rows(
                top,
                stride,
                &self.row[..n],
                &self.row[stride..stride + n],
                row_a,
                row_b,
                n0,
            );
        }
        // Schur complement of the new 2×2 block and its Cholesky factor, and L⁻¹ν: running
        // sums over the columns, resumed where the kept ones end.
        let sums_at = |key: usize, p: usize| (key * (self.cap + 1) + p) * SUMS;
        let [mut s00, mut s10, mut s11, mut ya, mut yb] = match key {
            Some(key) if keep > 0 => {
                let o = sums_at(key, keep);
                let v = &self.cache.sums[o..o + SUMS];
                [v[0], v[1], v[2], v[3], v[4]]
            }
            _ => {
                let S22 = model.s_block(j, j);
                [
                    S22[(0, 0)],
                    0.5 * (S22[(1, 0)] + S22[(0, 1)]),
                    S22[(1, 1)],
                    nu.x,
                    nu.y,
                ]
            }
        };
        if let Some(key) = key {
            if keep == 0 {
                let o = sums_at(key, 0);
                self.cache.sums[o..o + SUMS].copy_from_slice(&[s00, s10, s11, ya, yb]);
            }
        }
        for t in n0..n {
            let (la, lb) = (self.L[ra + t], self.L[rb + t]);
            s00 -= la * la;
            s10 -= lb * la;
            s11 -= lb * lb;
            ya -= la * self.y[t];
            yb -= lb * self.y[t];
            if let Some(key) = key {
                if t % 2 == 1 {
                    let o = sums_at(key, t / 2 + 1);
                    self.cache.sums[o..o + SUMS].copy_from_slice(&[s00, s10, s11, ya, yb]);
                }
            }
        }
        if let Some(key) = key {
            let kept = &mut self.cache.rows[key * 2 * stride..(key + 1) * 2 * stride];
            kept[n0..n].copy_from_slice(&self.L[ra + n0..ra + n]);
            kept[stride + n0..stride + n].copy_from_slice(&self.L[rb + n0..rb + n]);
            let c = &mut self.cache;
            c.stamp[key] = self.clock;
            c.len[key] = k;
            c.feat[key] = j;
            c.nu[key] = *nu;
        }
        if !(s00 > 0.0 && s00.is_finite()) {
            return Err(not_pd(k, j, s00));
        }
        let l00 = s00.sqrt();
        let l10 = s10 / l00;
        let d11 = s11 - l10 * l10;
        if !(d11 > 0.0 && d11.is_finite()) {
            return Err(not_pd(k, j, d11));
        }
        let l11 = d11.sqrt();
        self.L[ra + a] = l00;
        self.L[rb + a] = l10;
        self.L[rb + b] = l11;
        let y0 = ya / l00;
        let y1 = (yb - l10 * y0) / l11;
        if !(y0.is_finite() && y1.is_finite()) {
            return Err(AssocError::Invalid(format!(
                "non-finite innovation for local feature {j}"
            )));
        }
        self.y[a] = y0;
        self.y[b] = y1;
        self.D[k + 1] = self.D[k] + y0 * y0 + y1 * y1;
        self.feats.push(j);
        self.clock += 1;
        self.pushed_at[k] = self.clock;
        Ok(self.D[k + 1])
    }
}

/// Entries `n0..n` (`n = s_a.len()`) of the two rows `x` solving `x L11ᵀ = s` for the
/// lower-triangular `L11` held in the rows of `l` (row `c` from `c·stride`), with entries
/// `..n0` of `x_a` and `x_b` given. Entry `c` is `(s[c] − Σ_{t<c} x[t]·L[c][t]) / L[c][c]`,
/// its terms subtracted in the order `t = 0, 1, …`. Four columns are taken at once so that
/// eight running sums, not two, share the loop over `t`: the same operations on every
/// entry, in the same order, so the same bits as one column at a time, without waiting on
/// one subtraction's latency per term.
fn forward_rows(
    l: &[f64],
    stride: usize,
    s_a: &[f64],
    s_b: &[f64],
    x_a: &mut [f64],
    x_b: &mut [f64],
    n0: usize,
) {
    const W: usize = 4;
    let n = s_a.len();
    let mut c0 = n0;
    while c0 + W <= n {
        let rows: [&[f64]; W] =
            std::array::from_fn(|q| &l[(c0 + q) * stride..(c0 + q) * stride + c0 + q + 1]);
        let mut sa: [f64; W] = std::array::from_fn(|q| s_a[c0 + q]);
        let mut sb: [f64; W] = std::array::from_fn(|q| s_b[c0 + q]);
        {
            let [mut a0, mut a1, mut a2, mut a3] = sa;
            let [mut b0, mut b1, mut b2, mut b3] = sb;
            let x = x_a[..c0].iter().zip(&x_b[..c0]);
            let r = rows[0][..c0]
                .iter()
                .zip(&rows[1][..c0])
                .zip(rows[2][..c0].iter().zip(&rows[3][..c0]));
            for ((&xa, &xb), ((&l0, &l1), (&l2, &l3))) in x.zip(r) {
                a0 -= xa * l0;
                b0 -= xb * l0;
                a1 -= xa * l1;
                b1 -= xb * l1;
                a2 -= xa * l2;
                b2 -= xb * l2;
                a3 -= xa * l3;
                b3 -= xb * l3;
            }
            sa = [a0, a1, a2, a3];
            sb = [b0, b1, b2, b3];
        }
        for q in 0..W {
            for t in c0..c0 + q {
                let lq = rows[q][t];
                sa[q] -= x_a[t] * lq;
                sb[q] -= x_b[t] * lq;
            }
            let d = rows[q][c0 + q];
            x_a[c0 + q] = sa[q] / d;
            x_b[c0 + q] = sb[q] / d;
        }
        c0 += W;
    }
    for c in c0..n {
        let lc = &l[c * stride..c * stride + c + 1];
        let (mut sa, mut sb) = (s_a[c], s_b[c]);
        for ((xa, xb), l) in x_a[..c].iter().zip(&x_b[..c]).zip(&lc[..c]) {
            sa -= xa * l;
            sb -= xb * l;
        }
        x_a[c] = sa / lc[c];
        x_b[c] = sb / lc[c];
    }
}

fn not_pd(k: usize, j: usize, pivot: f64) -> AssocError {
    AssocError::NotPositiveDefinite(format!(
        "joint innovation covariance loses positive definiteness when pairing {} adds local \
         feature {j} (pivot {pivot:e})",
        k + 1
    ))
}

/// Joint NIS `νᵀ S⁻¹ ν` of the pairings `pairs[i] = Some(j)` (measurement `i` with local
/// feature `j`), computed directly with a dense Cholesky of the stacked `S`: the
/// reference for [`JointNis`] and the way to score a finished hypothesis.
pub fn joint_nis_direct(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    pairs: &[Option<usize>],
) -> Result<f64, AssocError> {
    let idx: Vec<(usize, usize)> = pairs
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.map(|j| (i, j)))
        .collect();
    let k = idx.len();
    if k == 0 {
        return Ok(0.0);
    }
    let mut S = nalgebra::DMatrix::<f64>::zeros(2 * k, 2 * k);
    let mut nu = nalgebra::DVector::<f64>::zeros(2 * k);
    for (s, &(i, j)) in idx.iter().enumerate() {
        let v = model.innovation(&z[i], j);
        nu[2 * s] = v.x;
        nu[2 * s + 1] = v.y;
        for (t, &(_, l)) in idx.iter().enumerate() {
            S.fixed_view_mut::<2, 2>(2 * s, 2 * t)
                .copy_from(&model.s_block(j, l));
        }
    }
    let chol = nalgebra::Cholesky::new(S).ok_or_else(|| {
        AssocError::NotPositiveDefinite(format!("joint innovation covariance of {k} pairings"))
    })?;
    Ok(nu.dot(&chol.solve(&nu)))
}

/// [`super::Associator::individual_view`] with the EKF model over `features` (every
/// feature considered) and gate `gate`.
pub fn ekf_view(
    frame: &Frame<'_>,
    features: &[usize],
    gate: f64,
) -> Result<super::IndividualView, AssocError> {
    let model = EkfModel::new(frame, features)?;
    let nis = frame
        .z
        .iter()
        .map(|z| {
            (0..features.len())
                .map(|k| {
                    super::gating::nis2(&model.innovation(z, k), &model.s_block(k, k))
                        .unwrap_or(f64::INFINITY)
                })
                .collect()
        })
        .collect();
    Ok(super::IndividualView {
        considered: vec![true; features.len()],
        nis,
        gate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BearingConvention, RangeBearing};
    use approx::assert_relative_eq;
    use nalgebra::{DMatrix, DVector};

    /// A random-looking but fixed SPD covariance for pose + `n` landmarks.
    fn spd(n: usize, seed: u64) -> DMatrix<f64> {
        let d = 3 + 2 * n;
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let A = DMatrix::from_fn(d, d, |_, _| next());
        &A * A.transpose() * 0.5 + DMatrix::identity(d, d) * 0.05
    }

    fn state(n: usize) -> DVector<f64> {
        let mut x = DVector::zeros(3 + 2 * n);
        x[0] = 1.0;
        x[1] = -0.5;
        x[2] = 0.4;
        for j in 0..n {
            x[3 + 2 * j] = 4.0 + 3.0 * (j as f64).cos() * (j as f64 + 1.0);
            x[4 + 2 * j] = 2.0 + 2.5 * (j as f64 * 1.7).sin() * (j as f64 + 1.0);
        }
        x
    }

    /// Dense `H P Hᵀ + R` over the listed features, the definition the model must match.
    fn dense_S(x: &DVector<f64>, P: &DMatrix<f64>, s: &RangeBearing, feats: &[usize]) -> DMatrix<f64> {
        let d = x.len();
        let k = feats.len();
        let pose = Vector3::new(x[0], x[1], x[2]);
        let mut H = DMatrix::zeros(2 * k, d);
        for (t, &f) in feats.iter().enumerate() {
            let lm = Vector2::new(x[3 + 2 * f], x[4 + 2 * f]);
            let (Hx, Hl) = s.jacobians(&pose, &lm);
            H.view_mut((2 * t, 0), (2, 3)).copy_from(&Hx);
            H.view_mut((2 * t, 3 + 2 * f), (2, 2)).copy_from(&Hl);
        }
        let mut S = &H * P * H.transpose();
        for t in 0..k {
            let mut b = S.view_mut((2 * t, 2 * t), (2, 2));
            b += s.R;
        }
        S
    }

    #[test]
    fn blocks_match_dense_h_p_ht() {
        let n = 6;
        let x = state(n);
        let P = spd(n, 7);
        let sensor = RangeBearing::new(BearingConvention::Laser, 0.3, 0.03, 50.0);
        let z: Vec<Vector2<f64>> = vec![];
        let frame = Frame {
            x: x.rows(0, x.len()),
            P: P.view((0, 0), (P.nrows(), P.ncols())),
            z: &z,
            sensor: &sensor,
        };
        let feats = [4, 1, 5, 0];
        let m = EkfModel::new(&frame, &feats).expect("valid frame");
        let S = dense_S(&x, &P, &sensor, &feats);
        for j in 0..feats.len() {
            assert_eq!(m.feature(j), feats[j]);
            for l in 0..feats.len() {
                let b: Matrix2<f64> = S.fixed_view::<2, 2>(2 * j, 2 * l).into_owned();
                assert_relative_eq!(m.s_block(j, l), b, epsilon = 1e-12, max_relative = 1e-10);
            }
        }
        let all = EkfModel::all(&frame).expect("valid frame");
        assert_eq!(all.len(), n);
        assert_eq!(all.angular(), [false, true]);
    }

    #[test]
    fn model_is_bit_for_bit_the_textbook_construction() {
        // The first implementation: sensor.predict / sensor.jacobians and owned P blocks.
        let s = crate::slam::synthetic::scene(60, 5, 40.0, 21);
        let z: Vec<Vector2<f64>> = vec![];
        for sensor in [
            s.sensor.clone(),
            RangeBearing::new(BearingConvention::Vehicle, 0.2, 0.01, 30.0),
        ] {
            let frame = s.ekf.frame(&z, &sensor);
            let feats: Vec<usize> = (0..60).rev().step_by(3).collect();
            let m = EkfModel::new(&frame, &feats).expect("valid");
            let P = frame.P;
            let pose = Vector3::new(frame.x[0], frame.x[1], frame.x[2]);
            let P_vv = P.fixed_view::<3, 3>(0, 0).into_owned();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let mut T = Vec::new();
            let mut W = Vec::new();
            for (j, &f) in feats.iter().enumerate() {
                let c = 3 + 2 * f;
                let lm = Vector2::new(frame.x[c], frame.x[c + 1]);
                let zhat = sensor.predict(&pose, &lm);
                let (Hx, Hl) = sensor.jacobians(&pose, &lm);
                let P_jv = P.fixed_view::<2, 3>(c, 0).into_owned();
                let P_vj = P.fixed_view::<3, 2>(0, c).into_owned();
                let P_jj = P.fixed_view::<2, 2>(c, c).into_owned();
                T.push(Hx * P_vv + Hl * P_jv);
                W.push(P_vj * Hl.transpose());
                let S = T[j] * Hx.transpose() + Hx * W[j] + Hl * P_jj * Hl.transpose() + sensor.R;
                assert_eq!(bits(m.zhat(j).as_slice()), bits(zhat.as_slice()));
                assert_eq!(bits(m.hx(j).as_slice()), bits(Hx.as_slice()));
                assert_eq!(bits(m.hl(j).as_slice()), bits(Hl.as_slice()));
                assert_eq!(bits(m.s_block(j, j).as_slice()), bits(S.as_slice()));
                assert!((lm - pose.xy()).norm().to_bits() == zhat.x.to_bits());
            }
            for j in 0..feats.len() {
                for l in 0..feats.len() {
                    if j == l {
                        continue;
                    }
                    let (cj, cl) = (3 + 2 * feats[j], 3 + 2 * feats[l]);
                    let P_jl = P.fixed_view::<2, 2>(cj, cl).into_owned();
                    let want =
                        T[j] * m.hx(l).transpose() + m.hx(j) * W[l] + m.hl(j) * P_jl * m.hl(l).transpose();
                    assert_eq!(bits(m.s_block(j, l).as_slice()), bits(want.as_slice()));
                }
            }
        }
    }

    #[test]
    fn landmark_on_sensor_and_bad_index_are_errors() {
        let mut x = state(2);
        x[5] = x[0];
        x[6] = x[1];
        let P = spd(2, 3);
        let sensor = RangeBearing::new(BearingConvention::Vehicle, 0.3, 0.03, 50.0);
        let z: Vec<Vector2<f64>> = vec![];
        let frame = Frame {
            x: x.rows(0, x.len()),
            P: P.view((0, 0), (7, 7)),
            z: &z,
            sensor: &sensor,
        };
        assert!(matches!(EkfModel::new(&frame, &[1]), Err(AssocError::Invalid(_))));
        assert!(EkfModel::new(&frame, &[0]).is_ok());
        assert!(matches!(EkfModel::new(&frame, &[2]), Err(AssocError::Invalid(_))));
        assert!(matches!(
            EkfModel::new(&frame, &[0, 0]),
            Err(AssocError::Invalid(_))
        ));
    }

    proptest::proptest! {
        /// The blocked forward substitution gives the one-column-at-a-time loop's entries to
        /// the bit, whatever the size, the entries given and the block remainder.
        #[test]
        fn forward_rows_is_the_plain_loop_to_the_bit(n in 0usize..23, given in 0usize..23, seed in 0u64..1000) {
            let n0 = given.min(n);
            let stride = 24;
            let mut s = seed.wrapping_add(1);
            let mut next = || {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
            };
            let mut l = vec![0.0; stride * stride];
            for r in 0..n {
                for c in 0..r {
                    l[r * stride + c] = next();
                }
                l[r * stride + r] = 0.5 + next().abs();
            }
            let s_a: Vec<f64> = (0..n).map(|_| next()).collect();
            let s_b: Vec<f64> = (0..n).map(|_| next()).collect();
            let start: Vec<f64> = (0..stride).map(|_| next()).collect();
            let (mut xa, mut xb) = (start.clone(), start.clone());
            forward_rows(&l, stride, &s_a, &s_b, &mut xa, &mut xb, n0);
            let (mut ya, mut yb) = (start.clone(), start);
            for c in n0..n {
                let (mut sa, mut sb) = (s_a[c], s_b[c]);
                for t in 0..c {
                    sa -= ya[t] * l[c * stride + t];
                    sb -= yb[t] * l[c * stride + t];
                }
                ya[c] = sa / l[c * stride + c];
                yb[c] = sb / l[c * stride + c];
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            proptest::prop_assert_eq!(bits(&xa), bits(&ya));
            proptest::prop_assert_eq!(bits(&xb), bits(&yb));
        }

        /// `push_keyed` gives `push`'s answers to the bit over any depth-first-like sequence
        /// of pushes and pops, across a `clear` and a change of model (the rows kept from
        /// the first model must not be reused), and with a key reused for another pairing.
        #[test]
        fn keyed_push_is_push_to_the_bit(
            ops in proptest::collection::vec((0usize..8, 0usize..10, 0u8..4), 1..120),
            split in 0usize..120,
        ) {
            let n = 10;
            let x = state(n);
            let sensor = RangeBearing::new(BearingConvention::Laser, 0.3, 0.03, 50.0);
            let z: Vec<Vector2<f64>> = (0..8)
                .map(|i| Vector2::new(4.0 + i as f64, 0.25 * i as f64 - 0.9))
                .collect();
            let (P1, P2) = (spd(n, 5), spd(n, 6));
            let f1 = Frame {
                x: x.rows(0, x.len()),
                P: P1.view((0, 0), (P1.nrows(), P1.ncols())),
                z: &z,
                sensor: &sensor,
            };
            let f2 = Frame {
                P: P2.view((0, 0), (P2.nrows(), P2.ncols())),
                ..f1
            };
            let m1 = EkfModel::all(&f1).expect("valid frame");
            let m2 = EkfModel::all(&f2).expect("valid frame");
            let (mut plain, mut keyed) = (JointNis::new(6), JointNis::new(6));
            for (step, &(i, j, op)) in ops.iter().enumerate() {
                let m = if step < split { &m1 } else { &m2 };
                if step == split {
                    plain.clear();
                    keyed.clear();
                }
                if op == 0 {
                    plain.pop();
                    keyed.pop();
                } else {
                    let nu = m.innovation(&z[i], j);
                    // op 3: the key of another pairing (a misuse the cache must survive).
                    let key = if op == 3 { 3 } else { i * n + j };
                    let a = plain.push(m, &nu, j).map(f64::to_bits).map_err(|e| e.to_string());
                    let b = keyed.push_keyed(m, &nu, j, key).map(f64::to_bits).map_err(|e| e.to_string());
                    proptest::prop_assert_eq!(a, b);
                }
                proptest::prop_assert_eq!(plain.nis().to_bits(), keyed.nis().to_bits());
                proptest::prop_assert_eq!(plain.features(), keyed.features());
            }
        }
    }

    #[test]
    fn incremental_nis_matches_direct_and_pops() {
        let n = 6;
        let x = state(n);
        let P = spd(n, 11);
        let sensor = RangeBearing::new(BearingConvention::Laser, 0.3, 0.03, 50.0);
        let z: Vec<Vector2<f64>> = (0..4)
            .map(|i| Vector2::new(5.0 + i as f64, 0.3 * i as f64 - 0.2))
            .collect();
        let frame = Frame {
            x: x.rows(0, x.len()),
            P: P.view((0, 0), (P.nrows(), P.ncols())),
            z: &z,
            sensor: &sensor,
        };
        let m = EkfModel::all(&frame).expect("valid frame");
        let pairs = [Some(3), None, Some(0), Some(5)];
        let mut jn = JointNis::new(4);
        let mut partial = vec![None; 4];
        for (i, p) in pairs.iter().enumerate() {
            if let Some(j) = *p {
                let d = jn.push(&m, &m.innovation(&z[i], j), j).expect("PD");
                partial[i] = Some(j);
                let direct = joint_nis_direct(&m, &z, &partial).expect("PD");
                assert_relative_eq!(d, direct, max_relative = 1e-9);
            }
        }
        assert_eq!(jn.len(), 3);
        let full = jn.nis();
        jn.pop();
        partial[3] = None;
        assert_relative_eq!(
            jn.nis(),
            joint_nis_direct(&m, &z, &partial).expect("PD"),
            max_relative = 1e-9
        );
        let again = jn.push(&m, &m.innovation(&z[3], 5), 5).expect("PD");
        assert_eq!(again, full);
    }

    /// A model whose S is singular once both features are in: pushing the second must fail.
    struct Singular;
    impl JointModel for Singular {
        fn len(&self) -> usize {
            2
        }
        fn feature(&self, j: usize) -> usize {
            j
        }
        fn zhat(&self, _j: usize) -> Vector2<f64> {
            Vector2::zeros()
        }
        fn s_block(&self, _j: usize, _l: usize) -> Matrix2<f64> {
            Matrix2::identity()
        }
        fn angular(&self) -> [bool; 2] {
            [false, false]
        }
    }

    #[test]
    fn non_pd_extension_is_an_error_and_leaves_state() {
        let mut jn = JointNis::new(2);
        let v = Vector2::new(1.0, 2.0);
        assert_relative_eq!(jn.push(&Singular, &v, 0).expect("PD"), 5.0);
        assert!(matches!(
            jn.push(&Singular, &v, 1),
            Err(AssocError::NotPositiveDefinite(_))
        ));
        assert_eq!(jn.len(), 1);
        assert_relative_eq!(jn.nis(), 5.0);
        assert!(jn.push(&Singular, &v, 1).is_err());
        let mut full = JointNis::new(1);
        full.push(&Singular, &v, 0).expect("PD");
        assert!(matches!(full.push(&Singular, &v, 1), Err(AssocError::Invalid(_))));
    }
}

/// Hand-made frames shared by the unit tests of the associators.
#[cfg(test)]
pub(crate) mod fixtures {
    use crate::assoc::Frame;
    use crate::model::{BearingConvention, RangeBearing};
    use nalgebra::{DMatrix, DVector, Vector2, Vector3};

    /// An owned state-form problem.
    pub(crate) struct Owned {
        pub x: DVector<f64>,
        pub P: DMatrix<f64>,
        pub z: Vec<Vector2<f64>>,
        pub sensor: RangeBearing,
    }

    impl Owned {
        pub(crate) fn frame(&self) -> Frame<'_> {
            Frame {
                x: self.x.rows(0, self.x.len()),
                P: self.P.view((0, 0), (self.P.nrows(), self.P.ncols())),
                z: &self.z,
                sensor: &self.sensor,
            }
        }
    }

    /// Estimated pose `est`, map `map`, covariance `diag(pose_var, lm_var…)`, and exact
    /// observations of `seen` (map indices) from the true pose `truth`.
    pub(crate) fn owned(
        est: Vector3<f64>,
        truth: Vector3<f64>,
        map: &[Vector2<f64>],
        pose_var: Vector3<f64>,
        lm_var: f64,
        seen: &[Vector2<f64>],
        sensor: RangeBearing,
    ) -> Owned {
        let d = 3 + 2 * map.len();
        let mut x = DVector::zeros(d);
        x.fixed_rows_mut::<3>(0).copy_from(&est);
        for (j, f) in map.iter().enumerate() {
            x[3 + 2 * j] = f.x;
            x[4 + 2 * j] = f.y;
        }
        let mut P = DMatrix::identity(d, d) * lm_var;
        for k in 0..3 {
            P[(k, k)] = pose_var[k];
        }
        let z = seen.iter().map(|f| sensor.predict(&truth, f)).collect();
        Owned { x, P, z, sensor }
    }

    /// The ambiguous frame. The pose estimate is (0, 0, 0) with σ = 1 m in x and y; the
    /// vehicle truly is at (0, 1.5, 0). It sees `f1 = (10, 3)` and `f2 = (10, −3)`, which
    /// therefore appear 1.5 m low, right next to the decoys `g1 = (10, 2.1)` (0.6 m from
    /// where f1 appears) and `g2 = (10, −5.1)` (0.6 m from where f2 appears). Each
    /// measurement individually prefers its decoy, but the decoy pairing needs opposite
    /// offsets (−0.6 m and +0.6 m) that no single pose error explains, while the true
    /// pairing is one common 1.5 m shift. Map order: `[g1, f1, f2, g2]`; the right answer
    /// is measurement 0 → feature 1, measurement 1 → feature 2.
    pub(crate) fn ambiguous() -> Owned {
        let map = [
            Vector2::new(10.0, 2.1),
            Vector2::new(10.0, 3.0),
            Vector2::new(10.0, -3.0),
            Vector2::new(10.0, -5.1),
        ];
        owned(
            Vector3::zeros(),
            Vector3::new(0.0, 1.5, 0.0),
            &map,
            Vector3::new(1.0, 1.0, 1e-6),
            0.05 * 0.05,
            &[map[1], map[2]],
            RangeBearing::new(BearingConvention::Vehicle, 0.05, 0.005, 30.0),
        )
    }

    /// One feature at (10, 0) seen from the origin, and two measurements near it:
    /// measurement 0 is 0.3 m off, measurement 1 exactly on it.
    pub(crate) fn competing() -> Owned {
        let map = [Vector2::new(10.0, 0.0)];
        owned(
            Vector3::zeros(),
            Vector3::zeros(),
            &map,
            Vector3::new(0.04, 0.04, 1e-4),
            0.01,
            &[Vector2::new(10.0, 0.3), map[0]],
            RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 30.0),
        )
    }

    /// Two features, both measurements 20 m away from either.
    pub(crate) fn nothing_compatible() -> Owned {
        let map = [Vector2::new(10.0, 0.0), Vector2::new(0.0, 10.0)];
        owned(
            Vector3::zeros(),
            Vector3::zeros(),
            &map,
            Vector3::new(0.01, 0.01, 1e-4),
            0.01,
            &[Vector2::new(-20.0, 0.0), Vector2::new(0.0, -20.0)],
            RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 30.0),
        )
    }
}
