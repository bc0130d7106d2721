//! The compressed EKF (Guivant & Nebot, "Optimization of the simultaneous localization and
//! map-building algorithm for real-time implementation", IEEE T-RA 17(3), 2001): the same
//! estimate as the full EKF, with the work of a step confined to a local area.
//!
//! The state splits into the **area** `A` (the pose and the landmarks within
//! `max_range + 2·margin` of the vehicle when the area began, plus those created since) and
//! the rest `B`. While the vehicle stays within `margin` of where the area began, every
//! landmark within `max_range + margin` of it is in `A` (OCDJCBB's local region reaches
//! `max_range + d`: the margin must be at least `d`), and each step updates only `x_A`, `P_AA` (in O(k·n_A²))
//! and three auxiliary matrices over the area as it began (`A⁰`):
//!
//! - prediction: `φ_v ← F_x φ_v` (the pose rows);
//! - update with `W_φ = L⁻¹ H φ` (`L Lᵀ = S`, `H` non-zero only in `A`):
//!   `φ ← φ − Wᵀ W_φ` (that is `(I − K H) φ`), `ψ ← ψ + W_φᵀ W_φ`, `θ ← θ + W_φᵀ L⁻¹ ν`;
//! - a new landmark's rows: `φ_f = G_x φ_v`.
//!
//! Then `P_AB = φ P_{A⁰B}`, `P_BB = P⁰_BB − P_{BA⁰} ψ P_{A⁰B}` and `x_B = x⁰_B + P_{BA⁰} θ`
//! hold exactly (in exact arithmetic) — the **global update** that brings the whole map up
//! to date, done when the vehicle leaves the area (then a new one begins around it), when a
//! pairing reaches outside the area, and on [`Compressed::sync`] (before any output that
//! needs the whole map). Removing a landmark of `B` needs none: no other entry's formula
//! reads it, and what is recorded of it (its estimate and 2×2 block) is current or, for the
//! block, brought up to date first ([`Compressed::refresh`]).
//! A global update does `x_B` and `P_AB` (O(n_{A⁰}²·n_B)) at once, and of `P_BB`'s
//! O(n_{A⁰}·n_B²) term the rows of the landmarks entering the new area; the rest — between
//! two landmarks that stay outside, and their own blocks, which the next area reads only
//! through [`Compressed::refresh`] — is applied in shares over the steps after it
//! ([`Compressed::keep_area`]).
//!
//! Between global updates [`Compressed::global`] holds the whole state with every entry an
//! individual compatibility test reads current or, for a landmark of `B` no test can pair,
//! a bound: the pose, `x_B` and `P_vB` are current (`x_B += P_{BA⁰} W_φᵀ e`,
//! `P_vB −= (W_v W_φ) P_{A⁰B}`: O(n_{A⁰}·n_B) an update; the prediction turns `P_vB` as the
//! full EKF does), and so are the area's entries. The 2×2 blocks `P_jj` of `B`'s landmarks
//! are brought up to date on demand, `P_jj = P⁰_jj − P_{jA⁰} ψ P_{A⁰j}` (O(n_{A⁰}²) each,
//! [`Compressed::refresh`]); until then a block holds an older value, which the updates
//! since can only have lowered, so its NIS is a lower bound of the current one.
//! [`Compressed::prepare_tests`], before each association, refreshes every block whose bound
//! could make it a candidate or a measurement's nearest feature, and the landmarks near the
//! vehicle — by the area's construction, seldom any: keeping every block current instead
//! cost O(k·n_{A⁰}·n_B) an update, the largest product of a local step. Only the covariances
//! between two landmarks not both in the area (`P_AB` off the pose, `P_BB` off the diagonal
//! blocks) are otherwise as of the last global update.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::{Ekf, EkfError};
use crate::assoc::linear::EkfModel;
use crate::assoc::{gating, JointModel};
use crate::model::{MotionModel, RangeBearing};

/// The largest individual gate a confidence below 1 gives: `χ²(2, 1 − 2⁻⁵³) = 106 ln 2`
/// (about 73.5), the χ² quantile of the largest `f64` below 1.
pub const WIDEST_GATE: f64 = 106.0 * std::f64::consts::LN_2;

/// How the filter keeps its covariance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum EkfMode {
    /// Every step updates the whole covariance: O(k·n²).
    #[default]
    Full,
    /// The compressed EKF: a step updates the local area, O(k·n_A²); the whole map is
    /// brought up to date on leaving the area (the same estimate).
    Compressed,
}

/// The `[ekf]` table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EkfConfig {
    /// `full` (the default) or `compressed`.
    pub mode: EkfMode,
    /// Compressed: the area holds the landmarks within the sensor's range plus twice this
    /// (m) of where it began, and the vehicle leaves it after moving this far, so that every
    /// landmark within range + this of the vehicle is in it. At least OCDJCBB's
    /// compensation distance `d` (its local region reaches range + d). Default 10.
    pub area_margin_m: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        EkfConfig {
            mode: EkfMode::Full,
            area_margin_m: 10.0,
        }
    }
}

impl EkfConfig {
    /// Checks the values; the error names the field.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(self.area_margin_m.is_finite() && self.area_margin_m > 0.0) {
            return Err((
                "ekf.area_margin_m",
                format!(
                    "must be a positive number of metres, found {}",
                    self.area_margin_m
                ),
            ));
        }
        Ok(())
    }
}

/// What the compressed filter did (deterministic counts).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CompressedStats {
    /// Global updates done, and of those forced by a pairing outside the area.
    pub global_updates: u64,
    pub forced_by_pairing: u64,
    /// Landmarks removed from outside the area (no global update needed).
    pub removed_outside: u64,
}

/// The compressed EKF: the whole filter as of the last global update, the local area's
/// filter, and the auxiliary matrices.
#[derive(Clone, Debug)]
pub struct Compressed {
    /// The whole state; the area's entries are kept current after every operation.
    global: Ekf,
    /// `[pose, the area's landmarks…]`, compact.
    local: Ekf,
    /// Global landmark index of each local landmark, ascending.
    area: Vec<usize>,
    /// Global landmark indices outside the area, ascending.
    outside: Vec<usize>,
    /// `P_{A⁰B}`: rows the area's state entries when it began, columns `B`'s.
    pab0: DMatrix<f64>,
    /// `x_B` when the area began (the whole state keeps its current value).
    xb0: Vec<f64>,
    /// `φ` (local dimension × dim A⁰), `ψ` (dim A⁰ square, symmetric: only its lower
    /// triangle is kept, mirrored when the global update hands it on), `θ` (dim A⁰).
    phi: DMatrix<f64>,
    psi: DMatrix<f64>,
    theta: DVector<f64>,
    /// Whether `φ, ψ, θ` changed since the area began.
    dirty: bool,
    /// The last global update's `P_BB` term, applied over the steps after it.
    pending: Option<Pending>,
    /// The closed area's `φ` and `P_{A⁰B}` between a global update and the area after it.
    closing: Option<Closing>,
    /// The entries of `P_{A⁰B}` between the landmarks that stayed in the area and those
    /// that stayed outside, formed over the steps after the global update.
    deferred: Option<Deferred>,
    /// Per landmark (global index), for those outside the area: `P_jj` when the area began,
    /// if known (`base_ok`; otherwise the pending term still holds it), and whether the
    /// whole state's block is current (`current`; otherwise it is an older value, never
    /// smaller: see [`Compressed::prepare_tests`]).
    base: Vec<Matrix2<f64>>,
    base_ok: Vec<bool>,
    current: Vec<bool>,
    /// Steps (calls of [`Compressed::keep_area`]) in the current area and the last one.
    area_steps: usize,
    last_area_steps: usize,
    /// Where the vehicle was when the area began.
    centre: Vector2<f64>,
    /// The sensor's reach (m) and the margin (m): the area holds the landmarks within
    /// `reach + 2·margin` of `centre`, and the vehicle may move `margin` from it.
    reach: f64,
    margin: f64,
    stats: CompressedStats,
}

impl Compressed {
    /// The compressed filter of `ekf` (the whole state, current), for a sensor reaching
    /// `reach` m, with areas of `reach + 2·margin` m that the vehicle leaves after `margin` m.
    pub fn new(ekf: Ekf, reach: f64, margin: f64) -> Compressed {
        let mut c = Compressed {
            local: ekf.clone(),
            global: ekf,
            area: Vec::new(),
            outside: Vec::new(),
            pab0: DMatrix::zeros(0, 0),
            xb0: Vec::new(),
            phi: DMatrix::zeros(0, 0),
            psi: DMatrix::zeros(0, 0),
            theta: DVector::zeros(0),
            dirty: false,
            pending: None,
            closing: None,
            deferred: None,
            base: Vec::new(),
            base_ok: Vec::new(),
            current: Vec::new(),
            area_steps: 0,
            last_area_steps: 0,
            centre: Vector2::zeros(),
            reach,
            margin,
            stats: CompressedStats::default(),
        };
        c.begin_area(&[]);
        c
    }

    /// The whole filter: the area, the pose, every estimate and `P_vB` current; the blocks of
    /// the landmarks outside the area current or older (never smaller: see
    /// [`Compressed::prepare_tests`]); the covariances between two landmarks not both in the
    /// area as of the last global update.
    pub fn global(&self) -> &Ekf {
        &self.global
    }

    pub fn stats(&self) -> CompressedStats {
        self.stats
    }

    /// Landmarks in the local area (the pose is always in it).
    pub fn area_size(&self) -> usize {
        self.area.len()
    }

    /// Brings the whole state up to date (a global update when anything changed since the
    /// last one); the area begins again around the vehicle. Whether it did one.
    pub fn sync(&mut self) -> bool {
        if !self.dirty && self.deferred.is_none() {
            self.finish_pending();
            return false;
        }
        self.global_update();
        self.finish_pending();
        self.begin_area_with(&[], false);
        true
    }

    /// Called before each step: a global update and a new area when the vehicle has moved
    /// more than `margin` from where the area began. Whether it did one.
    ///
    /// A global update applies `P_BB −= P_{BA⁰} ψ P_{A⁰B}` (the O(n_A⁰·n_B²) part) at once
    /// only to the rows of the landmarks that enter the new area; the rest — covariances
    /// between two landmarks outside it, which nothing reads until the next global update —
    /// is applied in equal shares over the next calls, in as many as half the last area's
    /// steps (at most [`SPREAD_MAX`]), and whatever is left before the next global update
    /// or [`Compressed::sync`]. The schedule depends only on the step count: the same inputs
    /// give the same bits.
    pub fn keep_area(&mut self) -> bool {
        let p = self.local.pose();
        self.area_steps += 1;
        if (p.xy() - self.centre).norm() <= self.margin {
            self.advance_pending();
            if let Some(d) = &mut self.deferred {
                if d.advance(&self.outside, &mut self.pab0, false) {
                    self.deferred = None;
                }
            }
            return false;
        }
        self.global_update();
        self.begin_area(&[]);
        true
    }

    /// One share of the pending `P_BB` term (see [`Compressed::keep_area`]).
    fn advance_pending(&mut self) {
        if let Some(p) = &mut self.pending {
            if p.advance(&mut self.global, &mut self.base, &mut self.base_ok, false) {
                self.pending = None;
            }
        }
    }

    /// All that is left of the pending `P_BB` term: the whole state is then current.
    fn finish_pending(&mut self) {
        if let Some(mut p) = self.pending.take() {
            p.advance(&mut self.global, &mut self.base, &mut self.base_ok, true);
        }
    }

    /// Prediction: the local filter's, and `φ_v ← F_x φ_v`. O(n_A).
    pub fn predict(&mut self, model: &dyn MotionModel, u: &Vector2<f64>, Q: &Matrix2<f64>, dt: f64) {
        let (Fx, _) = model.jacobians(&self.local.pose(), u, dt);
        self.local.predict(model, u, Q, dt);
        let rows = Fx * self.phi.rows(0, 3);
        self.phi.rows_mut(0, 3).copy_from(&rows);
        // P_vB ← F P_vB, as the full EKF turns it (every odometry sample: no allocation).
        for g in self.outside.iter().flat_map(|&j| [3 + 2 * j, 4 + 2 * j]) {
            let v = Fx * self.global.P.fixed_view::<3, 1>(0, g);
            self.global.P.fixed_view_mut::<3, 1>(0, g).copy_from(&v);
            self.global
                .P
                .fixed_view_mut::<1, 3>(g, 0)
                .copy_from(&v.transpose());
        }
        self.dirty = true;
        self.sync_pose();
    }

    /// The batch update with pairs `(global landmark index, measurement)`. A pairing with
    /// a landmark outside the area first brings the whole state up to date and begins an
    /// area that holds it. O(k·n_A²) otherwise.
    pub fn update(&mut self, sensor: &RangeBearing, pairs: &[(usize, Vector2<f64>)]) -> Result<(), EkfError> {
        if pairs.is_empty() {
            return Ok(());
        }
        let n = self.global.n_landmarks();
        if let Some(&(j, _)) = pairs.iter().find(|(j, _)| *j >= n) {
            return Err(EkfError::UnknownLandmark { index: j, n });
        }
        if pairs.iter().any(|(j, _)| self.area.binary_search(j).is_err()) {
            let extra: Vec<usize> = pairs.iter().map(|(j, _)| *j).collect();
            self.global_update();
            self.begin_area(&extra);
            self.stats.forced_by_pairing += 1;
        }
        let local: Vec<(usize, Vector2<f64>)> = pairs
            .iter()
            .map(|(j, z)| (self.area.binary_search(j).unwrap_or_default(), *z))
            .collect();
        let Some(super::UpdateParts { Linv, e }) = self.local.update_parts(sensor, &local)? else {
            return Ok(());
        };
        let super::LastUpdate { Wt, Hx, Hl, col } = self.local.last_update();
        let d = self.local.dim();
        let K = 2 * local.len();
        let n0 = self.phi.ncols();
        // H φ, 2k × n0: block t = Hx_t φ_v + Hl_t φ_{f_t}.
        let mut Hphi = DMatrix::zeros(K, n0);
        for t in 0..local.len() {
            let b = Hx[t] * self.phi.rows(0, 3) + Hl[t] * self.phi.rows(col[t], 2);
            Hphi.rows_mut(2 * t, 2).copy_from(&b);
        }
        let Wphi = super::dense::lower_mul(&Linv, &Hphi);
        let Wt_cols = Wt;
        let Wt = nalgebra::DMatrixView::from_slice(Wt, d, K);
        // What an individual test reads of B, kept current: `x_B += P_{BA⁰} W_φᵀ e` and
        // `P_vB −= (W_v W_φ) P_{A⁰B}`, O(k·n_{A⁰}·(k + 3) + n_{A⁰}·n_B). B's own blocks
        // `P_jj` fall behind (older values, never smaller): [`Compressed::refresh`] brings
        // one up to date when a test could read it.
        if !self.outside.is_empty() {
            let v = super::dense::tr_mul_vec(&Wphi, &e);
            let mut dxb = super::dense::tr_mul_vec(&self.pab0, &v);
            let Wv = Wt.rows(0, 3) * &Wphi;
            let mut dPvb = super::dense::mul(&Wv, &self.pab0);
            if let Some(d) = &self.deferred {
                d.add_to(&v, &Wv, &self.outside, &mut dxb, &mut dPvb);
            }
            for (l, &j) in self.outside.iter().enumerate() {
                let g = 3 + 2 * j;
                self.global.x[g] += dxb[2 * l];
                self.global.x[g + 1] += dxb[2 * l + 1];
                self.current[j] = false;
                for r in 0..3 {
                    for c in 0..2 {
                        self.global.P[(r, g + c)] -= dPvb[(r, 2 * l + c)];
                        self.global.P[(g + c, r)] = self.global.P[(r, g + c)];
                    }
                }
            }
        }
        super::dense::add_mul_slice(&mut self.phi, -1.0, Wt_cols, d, K, &Wphi);
        super::dense::add_gram_lower(&mut self.psi, &Wphi);
        self.theta.gemv_tr(1.0, &Wphi, &e, 1.0);
        self.dirty = true;
        self.sync_all();
        self.refresh_near();
        Ok(())
    }

    /// Brings the blocks `P_jj` of the landmarks `js` (global indices) outside the area up to
    /// date, `P_jj = P⁰_jj − P_jA⁰ ψ P_A⁰j` (O(n_A⁰²) each; the term pending from the last
    /// global update first, where it still holds the base). Landmarks in the area, and
    /// blocks already current, are left as they are.
    pub fn refresh(&mut self, js: &[usize]) {
        for &j in js {
            let Ok(l) = self.outside.binary_search(&j) else {
                continue;
            };
            if self.current[j] {
                continue;
            }
            if !self.base_ok[j] {
                let p = self.pending.as_mut().expect("an unknown base is pending");
                self.base[j] = p.take_diag(j);
                self.base_ok[j] = true;
            }
            if let Some(d) = &mut self.deferred {
                d.form_landmark(j, &self.outside, &mut self.pab0);
            }
            let cols = self.pab0.columns(2 * l, 2).into_owned();
            let D = cols.tr_mul(&super::dense::sym_lower_mul(&self.psi, &cols));
            let block = less(&self.base[j], D[(0, 0)], D[(1, 0)], D[(1, 1)]);
            let g = 3 + 2 * j;
            self.global.P.fixed_view_mut::<2, 2>(g, g).copy_from(&block);
            self.current[j] = true;
        }
    }

    /// Refreshes the blocks of the landmarks outside the area whose estimate lies within
    /// `reach + margin` of the vehicle (what a test of visibility or a local region reads;
    /// by the area's construction, seldom any).
    fn refresh_near(&mut self) {
        let p = self.global.pose().xy();
        let r = self.reach + self.margin;
        let near: Vec<usize> = self
            .outside
            .iter()
            .copied()
            .filter(|&j| !self.current[j] && (self.global.landmark(j) - p).norm() <= r)
            .collect();
        self.refresh(&near);
    }

    /// Before a frame's association: makes current every block outside the area that an
    /// individual compatibility test of measurements `z` could read.
    ///
    /// A block outside the area that is not current is an older value: the updates since
    /// only subtracted positive semi-definite terms from it, so its innovation covariance
    /// `S` is at least the current one and its NIS at most the current NIS — a lower bound.
    /// Refreshed are the landmarks within `reach + margin` of the vehicle, and every one
    /// whose lower bound, for some measurement, is within `max(gate, WIDEST_GATE, m_i)`,
    /// where `m_i` is the smallest (exact) NIS of measurement `i` over the area. Every pair
    /// left stale then has a NIS above any individual gate and above the measurement's
    /// smallest NIS: no test's candidates, smallest NIS or nearest feature depend on it.
    /// When a model cannot be formed (a feature on the sensor), everything is refreshed and
    /// the association reports the error. Deterministic: it depends only on the state.
    pub fn prepare_tests(&mut self, z: &[Vector2<f64>], sensor: &RangeBearing, gate: f64) {
        self.refresh_near();
        let stale: Vec<usize> = self
            .outside
            .iter()
            .copied()
            .filter(|&j| !self.current[j])
            .collect();
        if stale.is_empty() || z.is_empty() {
            return;
        }
        let frame = self.global.frame(z, sensor);
        let (Ok(inside), Ok(outside)) = (EkfModel::new(&frame, &self.area), EkfModel::new(&frame, &stale))
        else {
            self.refresh(&stale);
            return;
        };
        let floor = gate.max(WIDEST_GATE);
        let mut limit: Vec<f64> = Vec::with_capacity(z.len());
        for zi in z {
            // A block that is not positive definite fails the association anyway: refresh
            // all (an infinite limit).
            let m = (0..inside.len())
                .map(|l| {
                    gating::nis2(&inside.innovation(zi, l), &inside.s_block(l, l)).unwrap_or(f64::INFINITY)
                })
                .try_fold(f64::INFINITY, |m, d| (d < f64::INFINITY).then_some(m.min(d)))
                .unwrap_or(f64::INFINITY);
            // Rounding: the bound is computed with other operands than the exact NIS.
            limit.push(m.max(floor) * (1.0 + 1e-9) + 1e-9);
        }
        let wanted: Vec<usize> = (0..outside.len())
            .filter(|&l| {
                let S = outside.s_block(l, l);
                z.iter()
                    .zip(&limit)
                    .any(|(zi, &lim)| gating::nis2(&outside.innovation(zi, l), &S).map_or(true, |d| d <= lim))
            })
            .map(|l| stale[l])
            .collect();
        self.refresh(&wanted);
    }

    /// Adds a landmark from measurement `z` (it joins the area); its global index.
    pub fn augment(&mut self, sensor: &RangeBearing, z: &Vector2<f64>) -> usize {
        let (Gx, _) = sensor.inverse_jacobians(&self.local.pose(), z);
        self.local.augment(sensor, z);
        let j = self.global.augment(sensor, z);
        self.area.push(j);
        self.base.push(Matrix2::zeros());
        self.base_ok.push(true);
        self.current.push(true);
        let rows = Gx * self.phi.rows(0, 3);
        let r = self.phi.nrows();
        self.phi = std::mem::replace(&mut self.phi, DMatrix::zeros(0, 0)).insert_rows(r, 2, 0.0);
        self.phi.rows_mut(r, 2).copy_from(&rows);
        self.dirty = true;
        // Only the new landmark's rows and columns changed.
        let idx = self.area_indices();
        let (lx, lP) = (self.local.x(), self.local.P());
        let l = idx.len() - 2;
        for (k, &gk) in idx.iter().enumerate() {
            for t in l..l + 2 {
                let gt = idx[t];
                self.global.P[(gt, gk)] = lP[(t, k)];
                self.global.P[(gk, gt)] = lP[(k, t)];
            }
        }
        self.global.x[idx[l]] = lx[l];
        self.global.x[idx[l + 1]] = lx[l + 1];
        j
    }

    /// Removes the landmarks `js` (ascending global indices): from the area's filter and
    /// `φ`'s rows, or from `B` (its columns of `P_{A⁰B}`), and from the whole state. The
    /// estimates and 2×2 blocks of every landmark are current before, wherever it is.
    pub fn remove_landmarks(&mut self, js: &[usize]) {
        if js.is_empty() {
            return;
        }
        let mut local_js = Vec::new();
        let mut phi_rows = Vec::new();
        let mut b_cols = Vec::new();
        let mut b_landmarks = Vec::new();
        for &j in js {
            if let Ok(l) = self.area.binary_search(&j) {
                local_js.push(l);
                phi_rows.extend([3 + 2 * l, 4 + 2 * l]);
            } else if let Ok(b) = self.outside.binary_search(&j) {
                b_cols.extend([2 * b, 2 * b + 1]);
                b_landmarks.push(b);
                self.stats.removed_outside += 1;
            }
        }
        self.local.remove_landmarks(&local_js);
        self.phi = std::mem::replace(&mut self.phi, DMatrix::zeros(0, 0)).remove_rows_at(&phi_rows);
        self.pab0 = std::mem::replace(&mut self.pab0, DMatrix::zeros(0, 0)).remove_columns_at(&b_cols);
        for &b in b_landmarks.iter().rev() {
            self.xb0.drain(2 * b..2 * b + 2);
        }
        self.global.remove_landmarks(js);
        if let Some(p) = &mut self.pending {
            p.remove_landmarks(js);
        }
        if let Some(d) = &mut self.deferred {
            d.remove_landmarks(js);
        }
        for &j in js.iter().rev() {
            self.base.remove(j);
            self.base_ok.remove(j);
            self.current.remove(j);
        }
        let shift = |list: &mut Vec<usize>| {
            list.retain(|j| js.binary_search(j).is_err());
            for j in list.iter_mut() {
                *j -= js.partition_point(|r| r < j);
            }
        };
        shift(&mut self.area);
        shift(&mut self.outside);
    }

    /// State indices of the area's entries, in local order.
    fn area_indices(&self) -> Vec<usize> {
        let mut idx = vec![0, 1, 2];
        idx.extend(self.area.iter().flat_map(|&j| [3 + 2 * j, 4 + 2 * j]));
        idx
    }

    fn outside_indices(&self) -> Vec<usize> {
        self.outside
            .iter()
            .flat_map(|&j| [3 + 2 * j, 4 + 2 * j])
            .collect()
    }

    /// The pose entries of the local filter into the whole state.
    fn sync_pose(&mut self) {
        let idx = self.area_indices();
        let (lx, lP) = (self.local.x(), self.local.P());
        for r in 0..3 {
            self.global.x[r] = lx[r];
            for (c, &gc) in idx.iter().enumerate() {
                self.global.P[(r, gc)] = lP[(r, c)];
                self.global.P[(gc, r)] = lP[(c, r)];
            }
        }
    }

    /// Every entry of the local filter into the whole state.
    fn sync_all(&mut self) {
        let idx = self.area_indices();
        let lx = self.local.x();
        for (r, &gr) in idx.iter().enumerate() {
            self.global.x[gr] = lx[r];
        }
        let (ld, lld) = (self.global.P.nrows(), self.local.P.nrows());
        let (gP, lP) = (self.global.P.as_mut_slice(), self.local.P.as_slice());
        for (c, &gc) in idx.iter().enumerate() {
            let (dst, src) = (&mut gP[gc * ld..(gc + 1) * ld], &lP[c * lld..c * lld + idx.len()]);
            for (&v, &gr) in src.iter().zip(&idx) {
                dst[gr] = v;
            }
        }
    }

    /// `x_B = x⁰_B + P_{BA⁰} θ` and the area's entries from the local filter, at once;
    /// `P_AB = φ P_{A⁰B}` when the next area begins ([`Compressed::begin_area_with`]: at once
    /// where it reads it, the rest formed over the steps after); `P_BB −= P_{BA⁰} ψ P_{A⁰B}`
    /// becomes the pending term (see [`Compressed::keep_area`]). What is still pending or
    /// deferred from the last global update is applied first.
    fn global_update(&mut self) {
        self.finish_pending();
        if let Some(mut d) = self.deferred.take() {
            d.advance(&self.outside, &mut self.pab0, true);
        }
        if !self.dirty {
            return;
        }
        self.stats.global_updates += 1;
        let b = self.outside_indices();
        if !b.is_empty() {
            let dx = self.pab0.tr_mul(&self.theta);
            for (c, &g) in b.iter().enumerate() {
                self.global.x[g] = self.xb0[c] + dx[c];
            }
            let shares = (self.last_area_steps.max(self.area_steps) / 2).clamp(1, SPREAD_MAX);
            let bases = self
                .outside
                .iter()
                .map(|&j| {
                    debug_assert!(self.base_ok[j], "a closing area's bases are known");
                    self.current[j] = false;
                    self.base[j]
                })
                .collect();
            let pab0 = Arc::new(std::mem::replace(&mut self.pab0, DMatrix::zeros(0, 0)));
            self.closing = Some(Closing {
                phi: std::mem::replace(&mut self.phi, DMatrix::zeros(0, 0)),
                pab0: Arc::clone(&pab0),
                area: self.area.clone(),
                outside: self.outside.clone(),
                shares,
            });
            let mut psi = std::mem::replace(&mut self.psi, DMatrix::zeros(0, 0));
            super::dense::mirror_lower(&mut psi);
            self.pending = Some(Pending::new(
                pab0,
                psi,
                self.outside.iter().map(|&j| Some(j)).collect(),
                bases,
                shares,
            ));
        }
        self.sync_all();
        self.dirty = false;
    }

    /// `P_AB = φ P_{A⁰B}` of the closed area `c`, for the area `area` about to begin: at
    /// once the rows of the landmarks leaving the area (they join `P_BB`) and the columns
    /// of those entering it (the new area's filter reads them); the rows of the landmarks
    /// staying in it, in the columns of those staying outside — the new `P_{A⁰B}`'s largest
    /// block, which only the next global update reads whole — deferred when `defer`, else
    /// at once. The pose rows are the whole state's (kept current).
    fn close_area(&mut self, c: &Closing, area: &[usize], defer: bool) -> Option<Deferred> {
        let state = |j: usize| [3 + 2 * j, 4 + 2 * j];
        let (mut stay_rows, mut stay_pos, mut left_rows, mut left_state) = (vec![], vec![], vec![], vec![]);
        for (q, &j) in c.area.iter().enumerate() {
            match area.binary_search(&j) {
                Ok(p) => {
                    stay_rows.extend([3 + 2 * q, 4 + 2 * q]);
                    stay_pos.extend([3 + 2 * p, 4 + 2 * p]);
                }
                Err(_) => {
                    left_rows.extend([3 + 2 * q, 4 + 2 * q]);
                    left_state.extend(state(j));
                }
            }
        }
        let (mut enter_cols, mut enter_state, mut staying) = (vec![], vec![], vec![]);
        for (l, &j) in c.outside.iter().enumerate() {
            if area.binary_search(&j).is_ok() {
                enter_cols.extend([2 * l, 2 * l + 1]);
                enter_state.extend(state(j));
            } else {
                staying.push((l, Some(j)));
            }
        }
        let b_state: Vec<usize> = c.outside.iter().flat_map(|&j| state(j)).collect();
        let stay_state: Vec<usize> = c
            .area
            .iter()
            .filter(|j| area.binary_search(j).is_ok())
            .flat_map(|&j| state(j))
            .collect();
        let mut put = |rows: &[usize], cols: &[usize], M: &DMatrix<f64>| {
            for (cc, &gc) in cols.iter().enumerate() {
                for (rr, &gr) in rows.iter().enumerate() {
                    self.global.P[(gr, gc)] = M[(rr, cc)];
                    self.global.P[(gc, gr)] = M[(rr, cc)];
                }
            }
        };
        if !left_rows.is_empty() {
            let M = super::dense::mul(&c.phi.select_rows(&left_rows), &c.pab0);
            put(&left_state, &b_state, &M);
        }
        let phi_stay = c.phi.select_rows(&stay_rows);
        if !enter_cols.is_empty() && !stay_rows.is_empty() {
            let M = super::dense::mul(&phi_stay, &c.pab0.select_columns(&enter_cols));
            put(&stay_state, &enter_state, &M);
        }
        if stay_rows.is_empty() || staying.is_empty() {
            return None;
        }
        if !defer {
            let cols: Vec<usize> = staying.iter().flat_map(|&(l, _)| [2 * l, 2 * l + 1]).collect();
            let cols_state: Vec<usize> = staying
                .iter()
                .flat_map(|&(_, j)| state(j.expect("staying")))
                .collect();
            let M = super::dense::mul(&phi_stay, &c.pab0.select_columns(&cols));
            put(&stay_state, &cols_state, &M);
            return None;
        }
        Some(
            Deferred {
                phi_rows: phi_stay,
                rows: stay_pos,
                pab0: Arc::clone(&c.pab0),
                cols: staying,
                per_share: 0,
            }
            .with_shares(c.shares),
        )
    }

    /// Begins an area around the vehicle: the landmarks within `reach + 2·margin`, and
    /// `extra`; the closed area's `P_AB` deferred where it can be.
    fn begin_area(&mut self, extra: &[usize]) {
        self.begin_area_with(extra, true);
    }

    /// [`Compressed::begin_area`], deferring the closed area's block of `P_AB` when `defer`
    /// (otherwise the whole state is current after it, as [`Compressed::sync`] needs).
    fn begin_area_with(&mut self, extra: &[usize], defer: bool) {
        let p = self.global.pose();
        let radius = self.reach + 2.0 * self.margin;
        let n = self.global.n_landmarks();
        let mut area: Vec<usize> = (0..n)
            .filter(|&j| (self.global.landmark(j) - p.xy()).norm() <= radius)
            .chain(extra.iter().copied().filter(|&j| j < n))
            .collect();
        area.sort_unstable();
        area.dedup();
        self.outside = (0..n).filter(|j| area.binary_search(j).is_err()).collect();
        if let Some(p) = &mut self.pending {
            p.enter(&area, &mut self.global);
        }
        let deferred = match self.closing.take() {
            Some(c) => self.close_area(&c, &area, defer),
            None => None,
        };
        self.area = area;
        let a = self.area_indices();
        let b = self.outside_indices();
        let (gx, gP) = (self.global.x(), self.global.P());
        let x = DVector::from_iterator(a.len(), a.iter().map(|&i| gx[i]));
        let P = DMatrix::from_fn(a.len(), a.len(), |r, c| gP[(a[r], a[c])]);
        self.pab0 = DMatrix::from_fn(a.len(), b.len(), |r, c| gP[(a[r], b[c])]);
        if let Some(d) = &deferred {
            // Not yet formed: zero (the deferred term adds them where they are read).
            for &(_, j) in &d.cols {
                let l = self.outside.binary_search(&j.expect("staying")).expect("outside");
                for &r in &d.rows {
                    self.pab0[(r, 2 * l)] = 0.0;
                    self.pab0[(r, 2 * l + 1)] = 0.0;
                }
            }
        }
        self.deferred = deferred;
        self.xb0 = b.iter().map(|&i| gx[i]).collect();
        // The bases of the landmarks outside: their blocks now, unless the pending term
        // still holds them (then the whole state's block is an older value).
        self.base.resize(n, Matrix2::zeros());
        self.base_ok.resize(n, true);
        self.current.resize(n, true);
        for &j in &self.outside {
            let undone = self.pending.as_ref().is_some_and(|p| p.holds_diag(j));
            self.base_ok[j] = !undone;
            self.current[j] = !undone;
            if !undone {
                self.base[j] = gP.fixed_view::<2, 2>(3 + 2 * j, 3 + 2 * j).into_owned();
            }
        }
        self.local = Ekf::from_parts(x, P).expect("the area's state has the pose and whole landmarks");
        self.local.set_downdate(super::Downdate::Blocked);
        self.phi = DMatrix::identity(a.len(), a.len());
        self.psi = DMatrix::zeros(a.len(), a.len());
        self.theta = DVector::zeros(a.len());
        self.dirty = false;
        self.centre = p.xy();
        self.last_area_steps = self.area_steps;
        self.area_steps = 0;
    }
}

/// A landmark's own block `b − D`, given `D`'s lower triangle `d00, d10, d11` (the products
/// that form `D` need not be bit-symmetric; the block is).
fn less(b: &Matrix2<f64>, d00: f64, d10: f64, d11: f64) -> Matrix2<f64> {
    let off = b[(1, 0)] - d10;
    Matrix2::new(b[(0, 0)] - d00, off, off, b[(1, 1)] - d11)
}

/// At most this many steps share a global update's pending `P_BB` term.
pub const SPREAD_MAX: usize = 32;

/// A closed area's `φ` and `P_{A⁰B}`, from its global update to the next area's start.
#[derive(Clone, Debug)]
struct Closing {
    phi: DMatrix<f64>,
    pab0: Arc<DMatrix<f64>>,
    /// Its landmarks (`φ`'s rows after the pose) and those outside it (`P_{A⁰B}`'s column
    /// pairs), global indices.
    area: Vec<usize>,
    outside: Vec<usize>,
    /// Steps the deferred block may be spread over.
    shares: usize,
}

/// The block of a new area's `P_{A⁰B}` between the landmarks that stayed in the area and
/// those that stayed outside, `φ_rows P_{A⁰B, old}` of the closed area: zero in `P_{A⁰B}`
/// until formed, a share of column pairs a step (or one pair on demand); whatever reads
/// `P_{A⁰B}` before adds the term ([`Deferred::add_to`]).
/// Forming it at the global update was the largest product there (O(n_A⁰²·n_B)).
#[derive(Clone, Debug)]
struct Deferred {
    /// The closed area's `φ`, its rows of the staying landmarks, and their rows in the new
    /// `P_{A⁰B}`.
    phi_rows: DMatrix<f64>,
    rows: Vec<usize>,
    /// The closed area's `P_{A⁰B}`.
    pab0: Arc<DMatrix<f64>>,
    /// The column pairs not yet formed: in the old `P_{A⁰B}`, and the landmark (global
    /// index; `None` once formed or removed).
    cols: Vec<(usize, Option<usize>)>,
    /// Column pairs a share forms.
    per_share: usize,
}

impl Deferred {
    fn with_shares(mut self, shares: usize) -> Deferred {
        self.per_share = self.cols.len().div_ceil(shares.max(1)).max(1);
        self
    }

    /// Forms the pairs `which` (indices into `cols`) into `pab0`, whose column pairs are
    /// those of `outside`.
    fn form(&mut self, which: &[usize], outside: &[usize], pab0: &mut DMatrix<f64>) {
        if which.is_empty() {
            return;
        }
        let old: Vec<usize> = which
            .iter()
            .flat_map(|&t| [2 * self.cols[t].0, 2 * self.cols[t].0 + 1])
            .collect();
        let M = super::dense::mul(&self.phi_rows, &self.pab0.select_columns(&old));
        for (k, &t) in which.iter().enumerate() {
            let j = self.cols[t].1.take().expect("a pair not yet formed");
            let l = outside.binary_search(&j).expect("a deferred landmark is outside");
            for (rr, &r) in self.rows.iter().enumerate() {
                pab0[(r, 2 * l)] = M[(rr, 2 * k)];
                pab0[(r, 2 * l + 1)] = M[(rr, 2 * k + 1)];
            }
        }
    }

    /// Forms the next share (everything with `all`); whether all is formed.
    fn advance(&mut self, outside: &[usize], pab0: &mut DMatrix<f64>, all: bool) -> bool {
        let which: Vec<usize> = (0..self.cols.len())
            .filter(|&t| self.cols[t].1.is_some())
            .take(if all { usize::MAX } else { self.per_share })
            .collect();
        self.form(&which, outside, pab0);
        self.cols.iter().all(|c| c.1.is_none())
    }

    /// Forms landmark `j`'s pair, if it is deferred.
    fn form_landmark(&mut self, j: usize, outside: &[usize], pab0: &mut DMatrix<f64>) {
        if let Some(t) = self.cols.iter().position(|c| c.1 == Some(j)) {
            self.form(&[t], outside, pab0);
        }
    }

    /// `dx_B += P_{A⁰B}ᵀ v` and `dP_vB += W_v P_{A⁰B}` (`W_v`: 3 × dim A⁰) over the pairs not
    /// yet formed: `[vᵀ; W_v]` restricted to the staying rows, times `φ_rows`, times the
    /// old `P_{A⁰B}` (one product, 4 rows).
    fn add_to(
        &self,
        v: &DVector<f64>,
        Wv: &DMatrix<f64>,
        outside: &[usize],
        dx: &mut DVector<f64>,
        dP: &mut DMatrix<f64>,
    ) {
        let lhs = DMatrix::from_fn(4, self.rows.len(), |r, c| {
            if r == 0 {
                v[self.rows[c]]
            } else {
                Wv[(r - 1, self.rows[c])]
            }
        });
        let Q = super::dense::mul(&super::dense::mul(&lhs, &self.phi_rows), &self.pab0);
        for &(old, j) in &self.cols {
            let Some(j) = j else { continue };
            let l = outside.binary_search(&j).expect("a deferred landmark is outside");
            for c in 0..2 {
                dx[2 * l + c] += Q[(0, 2 * old + c)];
                for r in 0..3 {
                    dP[(r, 2 * l + c)] += Q[(r + 1, 2 * old + c)];
                }
            }
        }
    }

    /// The filter removed the landmarks `js` (ascending global indices).
    fn remove_landmarks(&mut self, js: &[usize]) {
        for (_, slot) in &mut self.cols {
            *slot = slot
                .filter(|j| js.binary_search(j).is_err())
                .map(|j| j - js.partition_point(|r| *r < j));
        }
    }
}

/// A global update's `P_BB −= P_{BA⁰} ψ P_{A⁰B}` over the landmarks that stayed outside
/// the new area (off their diagonal blocks, which were kept current), applied a share of
/// columns at a time. Until it is done those entries of the whole state are stale; nothing
/// reads them before the next global update.
#[derive(Clone, Debug)]
struct Pending {
    /// `P_{A⁰B}` and `ψ` of the area the global update closed.
    pab0: Arc<DMatrix<f64>>,
    psi: DMatrix<f64>,
    /// The global index of each column pair's landmark; `None` once it entered the new
    /// area (its rows applied at once) or was removed.
    landmarks: Vec<Option<usize>>,
    /// Each landmark's block `P_jj` when the closed area began, and whether its own term
    /// `P_jA⁰ ψ P_A⁰j` is still to apply (the new area's base for it).
    bases: Vec<Matrix2<f64>>,
    diag_undone: Vec<bool>,
    /// The next column pair to apply.
    next: usize,
    /// Multiply–adds a share does (the whole term's over the shares).
    per_share: f64,
}

impl Pending {
    fn new(
        pab0: Arc<DMatrix<f64>>,
        psi: DMatrix<f64>,
        landmarks: Vec<Option<usize>>,
        bases: Vec<Matrix2<f64>>,
        shares: usize,
    ) -> Pending {
        let mut p = Pending {
            pab0,
            psi,
            diag_undone: vec![true; landmarks.len()],
            landmarks,
            bases,
            next: 0,
            per_share: 0.0,
        };
        let total: f64 = (0..p.landmarks.len()).map(|l| p.cost(l)).sum();
        p.per_share = total / shares as f64;
        p
    }

    /// Multiply–adds of column pair `l`: `ψ P_{A⁰l}` and the rows from it down.
    fn cost(&self, l: usize) -> f64 {
        let n0 = self.pab0.nrows() as f64;
        2.0 * n0 * (n0 + (self.pab0.ncols() - 2 * l) as f64)
    }

    /// Whether landmark `j`'s own block still waits for its term.
    fn holds_diag(&self, j: usize) -> bool {
        self.slot(j).is_some_and(|l| self.diag_undone[l])
    }

    fn slot(&self, j: usize) -> Option<usize> {
        self.landmarks.iter().position(|&s| s == Some(j))
    }

    /// Landmark `j`'s block as of the global update, `P_jj − P_jA⁰ ψ P_A⁰j` (O(n_A⁰²)),
    /// taken out of the pending term (its share will not apply it again).
    fn take_diag(&mut self, j: usize) -> Matrix2<f64> {
        let l = self.slot(j).expect("a pending landmark");
        debug_assert!(self.diag_undone[l]);
        self.diag_undone[l] = false;
        let cols = self.pab0.columns(2 * l, 2);
        let D = cols.tr_mul(&(&self.psi * cols));
        less(&self.bases[l], D[(0, 0)], D[(1, 0)], D[(1, 1)])
    }

    /// The covariance entry of column `c` (a state index of the whole filter), if pending.
    fn state_index(&self, c: usize) -> Option<usize> {
        self.landmarks[c / 2].map(|j| 3 + 2 * j + c % 2)
    }

    /// Applies the next share (all that is left with `all`) to `ekf`'s covariance; whether
    /// the term is then done.
    fn advance(&mut self, ekf: &mut Ekf, base: &mut [Matrix2<f64>], base_ok: &mut [bool], all: bool) -> bool {
        let m = self.landmarks.len();
        let l0 = self.next;
        let mut l1 = l0;
        let mut work = 0.0;
        while l1 < m && (all || work < self.per_share) {
            work += self.cost(l1);
            l1 += 1;
        }
        if l1 > l0 {
            let (c0, w) = (2 * l0, 2 * (l1 - l0));
            let M = super::dense::mul_cols(&self.psi, &self.pab0, c0, w);
            // Rows c0.. of P_{BA⁰} ψ P_{A⁰B} in columns c0..c0 + w.
            let D = super::dense::tr_mul_rows_from(&self.pab0, c0, &M);
            for cc in 0..w {
                let c = c0 + cc;
                let Some(gc) = self.state_index(c) else { continue };
                // Each pair of distinct landmarks once (r > c), mirrored.
                for r in (2 * (c / 2) + 2)..2 * m {
                    let Some(gr) = self.state_index(r) else { continue };
                    let v = ekf.P[(gr, gc)] - D[(r - c0, cc)];
                    ekf.P[(gr, gc)] = v;
                    ekf.P[(gc, gr)] = v;
                }
            }
            // The landmarks' own blocks, from their bases: the next area's bases.
            for l in l0..l1 {
                let Some(j) = self.landmarks[l] else { continue };
                if !std::mem::replace(&mut self.diag_undone[l], false) {
                    continue;
                }
                let r = 2 * l - c0;
                let block = less(&self.bases[l], D[(r, r)], D[(r + 1, r)], D[(r + 1, r + 1)]);
                ekf.P
                    .fixed_view_mut::<2, 2>(3 + 2 * j, 3 + 2 * j)
                    .copy_from(&block);
                base[j] = block;
                base_ok[j] = true;
            }
        }
        self.next = l1;
        l1 == m
    }

    /// The landmarks of `area` (the new area's global indices, ascending) still pending: their
    /// rows applied at once (the new area's filter reads them), then no longer pending.
    fn enter(&mut self, area: &[usize], ekf: &mut Ekf) {
        let entering: Vec<usize> = (0..self.landmarks.len())
            .filter(|&l| self.landmarks[l].is_some_and(|j| area.binary_search(&j).is_ok()))
            .collect();
        if entering.is_empty() {
            return;
        }
        let rows: Vec<usize> = entering.iter().flat_map(|&l| [2 * l, 2 * l + 1]).collect();
        let A = self.pab0.select_columns(&rows);
        let T = super::dense::tr_mul(&A, &self.psi);
        let E = super::dense::mul(&T, &self.pab0);
        for (i, &r) in rows.iter().enumerate() {
            let lr = r / 2;
            let gr = self.state_index(r).expect("an entering landmark is pending");
            // Its own block, from its base (the new area's filter starts from it).
            if r % 2 == 1 {
                let block = less(&self.bases[lr], E[(i - 1, r - 1)], E[(i, r - 1)], E[(i, r)]);
                ekf.P.fixed_view_mut::<2, 2>(gr - 1, gr - 1).copy_from(&block);
                self.diag_undone[lr] = false;
            }
            for c in 0..self.pab0.ncols() {
                let lc = c / 2;
                // Between two entering landmarks: once (from the later one's rows).
                if lc == lr || (lc > lr && entering.binary_search(&lc).is_ok()) {
                    continue;
                }
                let Some(gc) = self.state_index(c) else { continue };
                let v = ekf.P[(gr, gc)] - E[(i, c)];
                ekf.P[(gr, gc)] = v;
                ekf.P[(gc, gr)] = v;
            }
        }
        for l in entering {
            self.landmarks[l] = None;
        }
    }

    /// The filter removed the landmarks `js` (ascending global indices).
    fn remove_landmarks(&mut self, js: &[usize]) {
        for slot in &mut self.landmarks {
            *slot = slot
                .filter(|j| js.binary_search(j).is_err())
                .map(|j| j - js.partition_point(|r| *r < j));
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};

    use super::*;
    use crate::model::{BearingConvention, VictoriaPark};

    /// A drive through a grid of trees: the same predictions, updates (true
    /// associations), new landmarks and removals for the full and the compressed filter.
    #[test]
    fn at_every_step_the_synced_estimate_is_the_full_filters() {
        let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 20.0);
        let model = VictoriaPark::default();
        let Q = Matrix2::from_diagonal(&Vector2::new(0.05, 0.0005));
        // The drive is a circle of about 35 m radius (left turn) through a grid of 144.
        let trees: Vec<Vector2<f64>> = (0..12)
            .flat_map(|i| {
                (0..12).map(move |k| Vector2::new(8.0 * f64::from(i) - 40.0, 8.0 * f64::from(k) - 10.0))
            })
            .collect();
        let start = Ekf::new(Vector3::zeros(), Matrix3::from_diagonal_element(1e-4));
        let mut full = start.clone();
        let mut cekf = Compressed::new(start, sensor.max_range, 5.0);
        // Ground truth: which tree each landmark is.
        let mut tree_of: Vec<usize> = Vec::new();
        let mut truth = Vector3::new(0.0, 0.0, 0.0);
        let u = Vector2::new(3.0, 0.08);
        // Over a whole turn: landmarks met again enter new areas while a term is pending.
        const STEPS: usize = 480;
        let mut compared = 0;
        let mut pending_seen = false;
        let mut refreshed_far = 0;
        let mut deferred_seen = false;
        for step in 0..STEPS {
            for _ in 0..4 {
                full.predict(&model, &u, &Q, 0.05);
                cekf.predict(&model, &u, &Q, 0.05);
                truth = model.predict(&truth, &u, 0.05);
            }
            if cekf.keep_area() {
                area_rows_agree(&full, &cekf, step);
                deferred_seen |= cekf.deferred.is_some();
                compared += 1;
            }
            let mut pairs = Vec::new();
            let mut new = Vec::new();
            for (t, tree) in trees.iter().enumerate() {
                let z = sensor.predict(&truth, tree);
                if z.x > sensor.max_range || z.y.abs() > 1.4 {
                    continue;
                }
                // Deterministic "noise".
                let z = z + Vector2::new(
                    0.05 * ((t * 7 + step) as f64).sin(),
                    0.003 * ((t + 3 * step) as f64).cos(),
                );
                match tree_of.iter().position(|&k| k == t) {
                    Some(j) => pairs.push((j, z)),
                    None => new.push((t, z)),
                }
            }
            // Before the association: what an individual test of the frame's measurements
            // reads is the full filter's, here with a measurement of the farthest landmark
            // (outside the area: its block must be brought up to date for it).
            let mut z: Vec<Vector2<f64>> = pairs.iter().map(|p| p.1).chain(new.iter().map(|n| n.1)).collect();
            if let Some(far) = farthest(&full) {
                z.push(sensor.predict(&full.pose(), &full.landmark(far)) + Vector2::new(0.3, 0.01));
                cekf.prepare_tests(&z, &sensor, gating::chi2_quantile(0.99, 2));
                if cekf.outside.binary_search(&far).is_ok() {
                    assert!(
                        cekf.current[far],
                        "step {step}: the far landmark's block was refreshed"
                    );
                    refreshed_far += 1;
                }
            }
            tests_agree(&full, cekf.global(), &z, &sensor, step);
            full.update(&sensor, &pairs).expect("full update");
            cekf.update(&sensor, &pairs).expect("compressed update");
            // Outside the area the blocks may be older, never smaller; refreshed, the full
            // filter's.
            older_blocks_bound_the_full(&full, cekf.global(), step);
            let mut refreshed = cekf.clone();
            let all: Vec<usize> = (0..full.n_landmarks()).collect();
            refreshed.refresh(&all);
            individual_entries_agree(&full, refreshed.global(), step);
            // Whatever is pending, a sync brings every entry to the full filter's.
            pending_seen |= cekf.pending.is_some();
            let mut synced = cekf.clone();
            synced.sync();
            compare(&full, synced.global(), step);
            for (t, z) in new {
                let a = full.augment(&sensor, &z);
                let b = cekf.augment(&sensor, &z);
                assert_eq!(a, b);
                tree_of.push(t);
            }
            // Now and then a landmark leaves the map: one far away, or one near.
            if step % 37 == 36 && full.n_landmarks() > 10 {
                let p = full.pose().xy();
                let far = farthest(&full).expect("landmarks");
                let near = (0..full.n_landmarks())
                    .min_by(|&a, &b| {
                        (full.landmark(a) - p)
                            .norm()
                            .total_cmp(&(full.landmark(b) - p).norm())
                    })
                    .expect("landmarks");
                let mut js = vec![far.min(near), far.max(near)];
                js.dedup();
                // What is recorded of a removed landmark is current (the step refreshes it).
                cekf.refresh(&js);
                individual_entries_agree_for(&full, cekf.global(), &js, step);
                full.remove_landmarks(&js);
                cekf.remove_landmarks(&js);
                for &j in js.iter().rev() {
                    tree_of.remove(j);
                }
            }
        }
        cekf.sync();
        compare(&full, cekf.global(), STEPS);
        let s = cekf.stats();
        assert!(
            compared >= 5 && s.global_updates >= 5,
            "{compared} area changes, {s:?}"
        );
        assert!(s.removed_outside > 0, "a far landmark was removed: {s:?}");
        assert!(
            pending_seen,
            "global updates left a P_BB term for the steps after them"
        );
        assert!(cekf.pending.is_none(), "sync applies what is pending");
        assert!(deferred_seen, "a new area's P_A0B was partly deferred");
        assert!(cekf.deferred.is_none(), "sync forms what is deferred");
        assert!(
            refreshed_far > 100,
            "a far landmark's block was refreshed for a test: {refreshed_far}"
        );
        assert!(cekf.area_size() < full.n_landmarks(), "the area is local");
    }

    fn farthest(full: &Ekf) -> Option<usize> {
        let p = full.pose().xy();
        (0..full.n_landmarks()).max_by(|&a, &b| {
            (full.landmark(a) - p)
                .norm()
                .total_cmp(&(full.landmark(b) - p).norm())
        })
    }

    /// The individual test over the whole map gives the full filter's candidates and
    /// smallest NIS (to rounding).
    fn tests_agree(full: &Ekf, cekf: &Ekf, z: &[Vector2<f64>], sensor: &RangeBearing, step: usize) {
        let gate = gating::chi2_quantile(0.99, 2);
        let test = |e: &Ekf| {
            let frame = e.frame(z, sensor);
            gating::individual(&EkfModel::all(&frame).expect("model"), z, gate).expect("PD")
        };
        let (a, b) = (test(full), test(cekf));
        let close = |x: f64, y: f64| x == y || (x - y).abs() <= 1e-9 * x.abs().max(1.0);
        for (i, (ca, cb)) in a.candidates.iter().zip(&b.candidates).enumerate() {
            let (ja, jb): (Vec<usize>, Vec<usize>) =
                (ca.iter().map(|c| c.j).collect(), cb.iter().map(|c| c.j).collect());
            assert_eq!(ja, jb, "step {step}: measurement {i}'s candidates");
            for (x, y) in ca.iter().zip(cb) {
                assert!(
                    close(x.nis, y.nis),
                    "step {step}: NIS {} against {}",
                    x.nis,
                    y.nis
                );
            }
            assert!(
                close(a.min_nis[i], b.min_nis[i]),
                "step {step}: measurement {i}'s smallest NIS {} against {}",
                a.min_nis[i],
                b.min_nis[i]
            );
        }
    }

    /// Every landmark's own block is at least the full filter's (the difference positive
    /// semi-definite, to rounding).
    fn older_blocks_bound_the_full(full: &Ekf, cekf: &Ekf, step: usize) {
        let scale = full.P().amax().max(1e-300);
        for j in 0..full.n_landmarks() {
            let g = 3 + 2 * j;
            let D = cekf.P().fixed_view::<2, 2>(g, g) - full.P().fixed_view::<2, 2>(g, g);
            let (a, b, d) = (D[(0, 0)], 0.5 * (D[(0, 1)] + D[(1, 0)]), D[(1, 1)]);
            let tol = 1e-9 * scale;
            assert!(
                a >= -tol && d >= -tol && a * d - b * b >= -tol * (a.abs() + d.abs() + tol),
                "step {step}: landmark {j}'s block is below the full filter's by {D}"
            );
        }
    }

    fn individual_entries_agree_for(full: &Ekf, cekf: &Ekf, js: &[usize], step: usize) {
        let scale = full.P().amax().max(1e-300);
        for &j in js {
            let g = 3 + 2 * j;
            let d = (full.P().view((g, g), (2, 2)) - cekf.P().view((g, g), (2, 2))).amax();
            assert!(
                d <= 1e-9 * scale,
                "step {step}: landmark {j}'s block differs by {d:e}"
            );
        }
    }

    /// Between global updates: the state, the pose rows and every landmark's own block (what
    /// an individual compatibility test reads) are the full filter's.
    fn individual_entries_agree(full: &Ekf, cekf: &Ekf, step: usize) {
        assert_eq!(full.dim(), cekf.dim(), "step {step}");
        let scale = full.P().amax().max(1e-300);
        let dx = (full.x() - cekf.x()).amax();
        assert!(
            dx <= 1e-9 * full.x().amax().max(1.0),
            "step {step}: x differs by {dx:e}"
        );
        let (fP, cP) = (full.P(), cekf.P());
        for c in 0..full.dim() {
            for r in 0..3 {
                let d = (fP[(r, c)] - cP[(r, c)]).abs();
                assert!(d <= 1e-9 * scale, "step {step}: P[{r},{c}] differs by {d:e}");
            }
        }
        for j in 0..full.n_landmarks() {
            let g = 3 + 2 * j;
            let d = (fP.view((g, g), (2, 2)) - cP.view((g, g), (2, 2))).amax();
            assert!(
                d <= 1e-9 * scale,
                "step {step}: landmark {j}'s block differs by {d:e}"
            );
        }
    }

    /// Right after a global update, the new area's filter and `P_{A⁰B}` (formed, with part of
    /// it deferred and part of `P_BB` pending) are the full filter's; the deferred block
    /// was zero in it until formed.
    fn area_rows_agree(full: &Ekf, cekf: &Compressed, step: usize) {
        let fP = full.P();
        let scale = fP.amax().max(1e-300);
        let (a, b) = (cekf.area_indices(), cekf.outside_indices());
        for (r, &gr) in a.iter().enumerate() {
            for (c, &gc) in a.iter().enumerate() {
                let d = (fP[(gr, gc)] - cekf.local.P()[(r, c)]).abs();
                assert!(
                    d <= 1e-9 * scale,
                    "step {step}: area entry ({gr}, {gc}) differs by {d:e}"
                );
            }
        }
        let mut formed = cekf.clone();
        if let Some(mut d) = formed.deferred.take() {
            for &(_, j) in &d.cols {
                let l = formed
                    .outside
                    .binary_search(&j.expect("deferred"))
                    .expect("outside");
                for &r in &d.rows {
                    assert_eq!(
                        formed.pab0[(r, 2 * l)],
                        0.0,
                        "step {step}: a deferred entry is zero"
                    );
                }
            }
            assert!(d.advance(&formed.outside, &mut formed.pab0, true));
        }
        for (r, &gr) in a.iter().enumerate() {
            for (c, &gc) in b.iter().enumerate() {
                let d = (fP[(gr, gc)] - formed.pab0[(r, c)]).abs();
                assert!(
                    d <= 1e-9 * scale,
                    "step {step}: P_A0B ({gr}, {gc}) differs by {d:e}"
                );
            }
        }
    }

    fn compare(full: &Ekf, cekf: &Ekf, step: usize) {
        assert_eq!(full.dim(), cekf.dim(), "step {step}");
        let scale = full.P().amax().max(1e-300);
        let dP = (full.P() - cekf.P()).amax();
        assert!(
            dP <= 1e-9 * scale,
            "step {step}: P differs by {dP:e} (scale {scale:e})"
        );
        let xs = full.x().amax().max(1.0);
        let dx = (full.x() - cekf.x()).amax();
        assert!(dx <= 1e-9 * xs, "step {step}: x differs by {dx:e}");
    }
}
