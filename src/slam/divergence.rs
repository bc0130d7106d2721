//! A divergence detector from the filter's own evidence — no ground truth needed.
//!
//! A filter that has lost its pose expects to see landmarks where there are none and sees
//! trees it cannot explain. The evidence, per scan: the **chances** — established
//! landmarks (matched at least `min_hits` times) predicted visible whose scan is
//! conclusive (matched, or missed: no unpaired measurement near, [`crate::landmarks`]) —
//! and of those the **misses**. A healthy filter misses about `1 − P_D` of its chances; a
//! diverged one nearly all of them. Over the last `window_frames` scans, with at least
//! `min_chances` chances, the detector raises an alarm when the share missed reaches
//! `miss_share`; the onset is the first alarmed scan. Driving into unmapped ground gives no
//! chances, so it raises none.
//!
//! A second test, off by default, is the filter's consistency test on the pairings: over
//! the same window, the sum of their individual NIS against `χ²(2N, nis_confidence)`; the
//! largest windowed NIS per degree of freedom is reported either way.
//!
//! A third test, off by default, is on what the update did to the pose: the correction
//! `c = x⁺ − x⁻` of the vehicle's pose by each scan's update has, for a consistent filter,
//! the covariance `C = P⁻_vv − P⁺_vv` (`K S Kᵀ`, the pose block), so `cᵀ C⁺ c` is χ² with
//! the rank of `C` degrees of freedom. Over the window, their sum against `χ²(Σ rank,
//! correction_confidence)`; the largest windowed sum per degree of freedom is reported
//! either way. It is the part of the pairings' NIS that moved the pose: wrong pairings that
//! drag the vehicle weigh in it with three degrees of freedom a scan instead of two per
//! pairing.
//!
//! The fourth statistic is the loop closure's: a **revisit** is an established landmark
//! predicted visible again after `revisit_gap_frames` scans out of view; it succeeds when
//! it is matched within its first conclusive scans in view (matched, or no unpaired
//! measurement near it, as the miss test counts them), fails when it is not, and is
//! dropped (no verdict) when it leaves the view before. A filter that drifted with its own
//! map meets its old landmarks where they are not. The scans a revisit is given are at least
//! `revisit_scans` — misses at a revisit's start are not independent: a landmark comes
//! back into view at the edge of the sensor's reach or behind others — and at least the
//! `t` with `(1 − p)ᵗ ≤ revisit_miss_probability` for the landmark's own detection rate
//! `p` (scans matched over scans in view before the revisit), so that a landmark seen one
//! scan in five is not held to a tree seen every scan. Once a landmark has failed a
//! revisit, its later revisits are not counted: a tree hidden from one side fails every
//! revisit from that side, and would count against a healthy filter again and again. Over
//! the last `revisit_window_frames` scans, with at least `min_revisits` revisits, the share
//! that failed is reported (largest windowed value), and from `revisit_share` it raises
//! the alarm (off by default; at 0.5 it catches most of the simulator's divergences, and
//! raises false alarms on the real log under the `existence` policy: docs/methods.md).
//!
//! The thresholds are set a priori (no GPS, no ground truth was used to choose them) and
//! judged against ground truth in the simulator's study tables and against the divergence
//! verdict of `vpslam compare --runs`. As measured (docs/methods.md) the miss test raises
//! no false alarm but misses the divergences of dense and clutter-filled maps, and neither
//! the NIS test nor the pose-correction test separates them; the revisit test catches most
//! of the simulator's, and none of the real log's under injected clutter.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The `[divergence]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DivergenceConfig {
    /// Scans the evidence is summed over. Default 25 (about 5 s on Victoria Park).
    pub window_frames: usize,
    /// Fewest chances in the window for a verdict. Default 10.
    pub min_chances: u32,
    /// The share of chances missed that raises the alarm. Default 0.85.
    pub miss_share: f64,
    /// A landmark counts once matched this many times. Default 3.
    pub min_hits: u32,
    /// The second test, on the pairings' NIS: over the same window, with at least
    /// `min_pairings` pairings, the alarm is raised when the sum of their individual NIS
    /// (EKF model, predicted state) exceeds `χ²(2N, nis_confidence)` for N pairings — the
    /// filter's consistency test. The pairings are the method's, those the update gate
    /// then rejects included. Default 1: the test is off (measured on the simulator's
    /// clutter runs, docs/methods.md, at 0.999 it alarmed 3 of 43 diverged runs and 27 of
    /// 207 healthy ones); the largest windowed NIS per degree of freedom is reported
    /// either way.
    pub nis_confidence: f64,
    /// Fewest pairings in the window for the NIS test. Default 20.
    pub min_pairings: u32,
    /// The third test, on the pose corrections: the alarm is raised when the window's sum
    /// of `cᵀ C⁺ c` exceeds `χ²(Σ rank C, correction_confidence)`. Default 1: the test is
    /// off; the largest windowed sum per degree of freedom is reported either way.
    pub correction_confidence: f64,
    /// Scans out of view after which a landmark seen again is a revisit. Default 50.
    pub revisit_gap_frames: usize,
    /// The fewest scans in view within which a revisit must be matched. Default 10 (2 s on
    /// Victoria Park and in the simulator).
    pub revisit_scans: u32,
    /// A revisit is given at least the scans in which a landmark of its detection rate is
    /// missed every time with at most this probability. Default 0.05.
    pub revisit_miss_probability: f64,
    /// Scans the revisits are counted over. Default 250.
    pub revisit_window_frames: usize,
    /// Fewest revisits in the window for a verdict. Default 10.
    pub min_revisits: u32,
    /// The share of failed revisits that raises the alarm. Default 1: never (the test is
    /// off; 0.5, most of the window's revisits failed, is the value measured in
    /// docs/methods.md: it catches most of the simulator's divergences, and alarms on a
    /// third of the healthy real-log runs under the `existence` policy).
    pub revisit_share: f64,
}

impl Default for DivergenceConfig {
    fn default() -> Self {
        DivergenceConfig {
            window_frames: 25,
            min_chances: 10,
            miss_share: 0.85,
            min_hits: 3,
            nis_confidence: 1.0,
            min_pairings: 20,
            correction_confidence: 1.0,
            revisit_gap_frames: 50,
            revisit_scans: 10,
            revisit_miss_probability: 0.05,
            revisit_window_frames: 250,
            min_revisits: 10,
            revisit_share: 1.0,
        }
    }
}

impl DivergenceConfig {
    /// Checks the values; the error names the field.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if self.window_frames == 0 {
            return Err(("divergence.window_frames", "must be at least 1".into()));
        }
        if !(self.miss_share > 0.0 && self.miss_share <= 1.0) {
            return Err((
                "divergence.miss_share",
                format!("must lie in (0, 1], found {}", self.miss_share),
            ));
        }
        if !(self.nis_confidence > 0.0 && self.nis_confidence <= 1.0) {
            return Err((
                "divergence.nis_confidence",
                format!("must lie in (0, 1], found {}", self.nis_confidence),
            ));
        }
        if self.revisit_scans == 0 {
            return Err(("divergence.revisit_scans", "must be at least 1".into()));
        }
        if !(self.revisit_miss_probability > 0.0 && self.revisit_miss_probability < 1.0) {
            return Err((
                "divergence.revisit_miss_probability",
                format!("must lie in (0, 1), found {}", self.revisit_miss_probability),
            ));
        }
        if !(self.revisit_share > 0.0 && self.revisit_share <= 1.0) {
            return Err((
                "divergence.revisit_share",
                format!("must lie in (0, 1], found {}", self.revisit_share),
            ));
        }
        if !(self.correction_confidence > 0.0 && self.correction_confidence <= 1.0) {
            return Err((
                "divergence.correction_confidence",
                format!("must lie in (0, 1], found {}", self.correction_confidence),
            ));
        }
        Ok(())
    }
}

/// One scan's evidence.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Evidence {
    /// Established landmarks predicted visible in a conclusive scan, and of those missed.
    pub chances: u32,
    pub misses: u32,
    /// The sum of the pairings' individual NIS, and their number.
    pub nis_sum: f64,
    pub pairings: u32,
    /// The update's pose correction `cᵀ C⁺ c` and the rank of `C` ([`pose_correction`]).
    pub correction: f64,
    pub correction_dof: u32,
}

/// An established landmark predicted visible in a scan: its id, whether it was matched, and
/// whether the scan is conclusive for it (matched, or no unpaired measurement near its
/// prediction: [`crate::landmarks::missed`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InView {
    pub id: u64,
    pub matched: bool,
    pub conclusive: bool,
}

/// A landmark's record in the revisit test.
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    /// The last scan it was in view.
    last: usize,
    /// Scans in view, and of those matched.
    in_view: u32,
    matched: u32,
    /// Whether a revisit of it ever failed: then its later ones are not evidence (a
    /// landmark hidden from one side fails every revisit from that side).
    failed: bool,
}

/// What the detector said about a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DivergenceReport {
    /// The first alarmed scan (0-based), if any.
    pub onset_frame: Option<usize>,
    /// Scans alarmed.
    pub frames_alarmed: usize,
    /// The largest windowed miss share with enough chances.
    pub max_miss_share: f64,
    /// The first scan the NIS test alarmed (also counted in `onset_frame`).
    #[serde(default)]
    pub nis_onset_frame: Option<usize>,
    /// The largest windowed NIS per degree of freedom (`Σ NIS / 2N`) with enough pairings:
    /// about 1 for a consistent filter.
    #[serde(default)]
    pub max_nis_per_dof: f64,
    /// The first scan the pose-correction test alarmed (also counted in `onset_frame`).
    #[serde(default)]
    pub correction_onset_frame: Option<usize>,
    /// The largest windowed pose correction per degree of freedom (`Σ cᵀ C⁺ c / Σ rank`),
    /// with at least `min_pairings` degrees of freedom: about 1 for a consistent filter.
    #[serde(default)]
    pub max_correction_per_dof: f64,
    /// The first scan the revisit test alarmed (also counted in `onset_frame`).
    #[serde(default)]
    pub revisit_onset_frame: Option<usize>,
    /// Revisits resolved in the run, and of those failed.
    #[serde(default)]
    pub revisits: u32,
    #[serde(default)]
    pub revisits_failed: u32,
    /// The largest windowed share of failed revisits, with at least `min_revisits`.
    #[serde(default)]
    pub max_revisit_failure_share: f64,
}

impl std::ops::AddAssign for Evidence {
    fn add_assign(&mut self, e: Evidence) {
        self.chances += e.chances;
        self.misses += e.misses;
        self.nis_sum += e.nis_sum;
        self.pairings += e.pairings;
        self.correction += e.correction;
        self.correction_dof += e.correction_dof;
    }
}

impl std::ops::SubAssign for Evidence {
    fn sub_assign(&mut self, e: Evidence) {
        self.chances -= e.chances;
        self.misses -= e.misses;
        self.nis_sum -= e.nis_sum;
        self.pairings -= e.pairings;
        self.correction -= e.correction;
        self.correction_dof -= e.correction_dof;
    }
}

impl DivergenceReport {
    pub fn alarmed(&self) -> bool {
        self.onset_frame.is_some()
    }
}

/// The detector of one run.
#[derive(Clone, Debug, Default)]
pub struct Monitor {
    cfg: DivergenceConfig,
    window: VecDeque<Evidence>,
    sum: Evidence,
    /// `χ²(2N, nis_confidence)` by N, filled as needed.
    nis_gate: Vec<f64>,
    /// `χ²(d, correction_confidence)` by d, filled as needed.
    correction_gate: Vec<f64>,
    /// Per landmark id: when it was last in view, and how often matched.
    seen: HashMap<u64, Seen>,
    /// Revisits under way: id → (scans in view left, whether it counts).
    pending: HashMap<u64, (u32, bool)>,
    /// Resolved revisits by scan: (scan, failed) in the revisit window.
    revisit_window: VecDeque<(usize, bool)>,
    revisit_failed: u32,
    report: DivergenceReport,
}

impl Monitor {
    pub fn new(cfg: &DivergenceConfig) -> Monitor {
        Monitor {
            cfg: cfg.clone(),
            ..Monitor::default()
        }
    }

    /// Scan `index` with its evidence; whether the alarm is up.
    pub fn frame(&mut self, index: usize, e: Evidence) -> bool {
        self.window.push_back(e);
        self.sum += e;
        while self.window.len() > self.cfg.window_frames {
            if let Some(old) = self.window.pop_front() {
                self.sum -= old;
            }
        }
        let misses = self.misses_alarm();
        let nis = self.nis_alarm();
        if nis {
            self.report.nis_onset_frame.get_or_insert(index);
        }
        let correction = self.correction_alarm();
        if correction {
            self.report.correction_onset_frame.get_or_insert(index);
        }
        let revisit = self.revisit_alarm(index);
        if revisit {
            self.report.revisit_onset_frame.get_or_insert(index);
        }
        let alarm = misses || nis || correction || revisit;
        if alarm {
            self.report.frames_alarmed += 1;
            self.report.onset_frame.get_or_insert(index);
        }
        alarm
    }

    fn misses_alarm(&mut self) -> bool {
        let s = &self.sum;
        if s.chances < self.cfg.min_chances.max(1) {
            return false;
        }
        let share = f64::from(s.misses) / f64::from(s.chances);
        self.report.max_miss_share = self.report.max_miss_share.max(share);
        share >= self.cfg.miss_share
    }

    fn nis_alarm(&mut self) -> bool {
        let n = self.sum.pairings;
        if n < self.cfg.min_pairings.max(1) {
            return false;
        }
        // The running sum can drift below 0 by rounding when the window empties.
        let sum = self.sum.nis_sum.max(0.0);
        let per_dof = sum / (2.0 * f64::from(n));
        self.report.max_nis_per_dof = self.report.max_nis_per_dof.max(per_dof);
        if self.cfg.nis_confidence >= 1.0 {
            return false;
        }
        let n = n as usize;
        while self.nis_gate.len() <= n {
            let k = self.nis_gate.len();
            self.nis_gate.push(crate::assoc::gating::chi2_quantile(
                self.cfg.nis_confidence,
                2 * k,
            ));
        }
        sum > self.nis_gate[n]
    }

    /// Scan `index`'s established landmarks in view, before [`Monitor::frame`] of the same
    /// scan: starts, resolves and drops revisits.
    pub fn in_view(&mut self, index: usize, seen: &[InView]) {
        for v in seen {
            let record = self.seen.entry(v.id).or_default();
            let before = *record;
            record.last = index;
            record.in_view += 1;
            record.matched += u32::from(v.matched);
            if before.in_view > 0 && index.saturating_sub(before.last) >= self.cfg.revisit_gap_frames {
                let rate = f64::from(before.matched) / f64::from(before.in_view);
                let scans = self.revisit_scans(rate);
                self.pending.insert(v.id, (scans, !before.failed));
            }
            let Some((left, counts)) = self.pending.get_mut(&v.id) else {
                continue;
            };
            // A scan with an unpaired measurement near the landmark says nothing either way.
            if !v.conclusive {
                continue;
            }
            *left -= 1;
            if v.matched || *left == 0 {
                let counts = *counts;
                self.pending.remove(&v.id);
                if let Some(r) = self.seen.get_mut(&v.id) {
                    r.failed |= !v.matched;
                }
                if counts {
                    self.revisit_window.push_back((index, !v.matched));
                    self.revisit_failed += u32::from(!v.matched);
                    self.report.revisits += 1;
                    self.report.revisits_failed += u32::from(!v.matched);
                }
            }
        }
        // A revisit whose landmark left the view (or the map) before its verdict is dropped.
        let seen = &self.seen;
        self.pending
            .retain(|id, _| seen.get(id).is_some_and(|r| r.last == index));
    }

    /// The scans a revisit of a landmark matched in a share `rate` of its scans in view is
    /// given: at least `revisit_scans`, and enough that it is missed in all of them with at
    /// most `revisit_miss_probability` (scans in view are far fewer than `u32::MAX`).
    fn revisit_scans(&self, rate: f64) -> u32 {
        let least = self.cfg.revisit_scans.max(1);
        let miss = (1.0 - rate).clamp(0.0, 1.0);
        let t = (self.cfg.revisit_miss_probability.ln() / miss.ln()).ceil();
        if t.is_finite() && t > f64::from(least) {
            t.min(1e6) as u32
        } else if miss >= 1.0 {
            u32::MAX
        } else {
            least
        }
    }

    fn revisit_alarm(&mut self, index: usize) -> bool {
        while let Some(&(k, failed)) = self.revisit_window.front() {
            if index.saturating_sub(k) < self.cfg.revisit_window_frames {
                break;
            }
            self.revisit_window.pop_front();
            self.revisit_failed -= u32::from(failed);
        }
        let n = self.revisit_window.len() as u32;
        if n < self.cfg.min_revisits.max(1) {
            return false;
        }
        let share = f64::from(self.revisit_failed) / f64::from(n);
        self.report.max_revisit_failure_share = self.report.max_revisit_failure_share.max(share);
        self.cfg.revisit_share < 1.0 && share >= self.cfg.revisit_share
    }

    fn correction_alarm(&mut self) -> bool {
        let d = self.sum.correction_dof;
        if d < self.cfg.min_pairings.max(1) {
            return false;
        }
        let sum = self.sum.correction.max(0.0);
        self.report.max_correction_per_dof = self.report.max_correction_per_dof.max(sum / f64::from(d));
        if self.cfg.correction_confidence >= 1.0 {
            return false;
        }
        let d = d as usize;
        while self.correction_gate.len() <= d {
            let k = self.correction_gate.len();
            self.correction_gate.push(crate::assoc::gating::chi2_quantile(
                self.cfg.correction_confidence,
                k,
            ));
        }
        sum > self.correction_gate[d]
    }

    pub fn report(&self) -> DivergenceReport {
        self.report
    }
}

/// The update's correction of the pose, `c = x⁺ − x⁻` (heading wrapped), against its
/// covariance for a consistent filter, `C = P⁻_vv − P⁺_vv`: `(cᵀ C⁺ c, rank C)`, with the
/// directions whose variance the update reduced by less than 10⁻⁹ of `P⁻_vv`'s trace left
/// out (a scan without pairings gives `(0, 0)`).
pub fn pose_correction(
    before: &Vector3<f64>,
    P_before: &Matrix3<f64>,
    after: &Vector3<f64>,
    P_after: &Matrix3<f64>,
) -> (f64, u32) {
    let mut c = after - before;
    c.z = crate::geometry::wrap_angle(c.z);
    let C = P_before - P_after;
    let C = (C + C.transpose()) * 0.5;
    let tol = 1e-9 * P_before.trace().abs();
    if tol.is_nan() || tol <= 0.0 || !c.iter().all(|v| v.is_finite()) {
        return (0.0, 0);
    }
    let eig = C.symmetric_eigen();
    let (mut q, mut rank) = (0.0, 0u32);
    for (k, &l) in eig.eigenvalues.iter().enumerate() {
        if l > tol {
            let u = eig.eigenvectors.column(k).dot(&c);
            q += u * u / l;
            rank += 1;
        }
    }
    (q, rank)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn misses(chances: u32, misses: u32) -> Evidence {
        Evidence {
            chances,
            misses,
            ..Evidence::default()
        }
    }

    #[test]
    fn a_healthy_share_of_misses_raises_nothing_nearly_all_missed_does() {
        let mut m = Monitor::new(&DivergenceConfig::default());
        // Four chances a scan, a third missed.
        for k in 0..100 {
            assert!(!m.frame(k, misses(3, u32::from(k % 3 == 0))));
        }
        assert!(!m.report().alarmed());
        for k in 100..130 {
            m.frame(k, misses(3, 3));
        }
        let r = m.report();
        assert!(r.alarmed());
        // The window holds a third of misses at first: the share reaches 0.85 some scans in.
        let onset = r.onset_frame.unwrap_or(0);
        assert!(onset > 100 && onset < 125, "{onset}");
    }

    fn pairings(pairings: u32, nis_sum: f64) -> Evidence {
        Evidence {
            pairings,
            nis_sum,
            ..Evidence::default()
        }
    }

    #[test]
    fn the_nis_test_alarms_on_inconsistent_pairings_when_it_is_on() {
        let on = DivergenceConfig {
            nis_confidence: 0.999,
            ..DivergenceConfig::default()
        };
        for cfg in [DivergenceConfig::default(), on.clone()] {
            let mut m = Monitor::new(&cfg);
            // Four pairings a scan with their expected NIS, 2 each.
            for k in 0..100 {
                assert!(!m.frame(k, pairings(4, 8.0)));
            }
            assert!((m.report().max_nis_per_dof - 1.0).abs() < 1e-9);
            // Then three times the expected NIS.
            for k in 100..140 {
                m.frame(k, pairings(4, 24.0));
            }
            let r = m.report();
            assert!((r.max_nis_per_dof - 3.0).abs() < 1e-9, "{r:?}");
            if cfg == on {
                // χ²(200, 0.999) ≈ 267: the window's sum passes it some scans in.
                let onset = r.nis_onset_frame.expect("alarmed");
                assert!(onset > 100 && onset < 115, "{onset}");
                assert_eq!(r.onset_frame, Some(onset));
            } else {
                assert!(!r.alarmed(), "{r:?}");
            }
        }
    }

    #[test]
    fn too_few_chances_give_no_verdict() {
        let mut m = Monitor::new(&DivergenceConfig::default());
        for k in 0..100 {
            assert!(!m.frame(k, misses(u32::from(k % 10 == 0), 0)));
        }
        for k in 100..200 {
            // Unmapped ground: nothing expected, nothing missed.
            assert!(!m.frame(k, misses(0, 0)));
        }
        assert_eq!(m.report(), DivergenceReport::default());
    }

    #[test]
    fn the_pose_correction_is_chi_square_with_the_rank_for_a_consistent_update() {
        use nalgebra::Matrix2x3;
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        // A prior on the pose and one range-bearing-like pairing (2 rows, so C has rank 2),
        // then two pairings (rank 3): under the model, E[cᵀ C⁺ c] is the rank.
        let P = Matrix3::new(0.5, 0.1, 0.02, 0.1, 0.4, -0.01, 0.02, -0.01, 0.03);
        let H1 = Matrix2x3::new(0.8, 0.6, 0.0, -0.03, 0.04, -1.0);
        let H2 = Matrix2x3::new(-0.6, 0.8, 0.0, 0.05, 0.06, -1.0);
        let R = nalgebra::Matrix2::new(0.04, 0.0, 0.0, 0.002);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut normal = |n: usize| -> Vec<f64> { (0..n).map(|_| StandardNormal.sample(&mut rng)).collect() };
        let Lp = P.cholesky().expect("SPD").l();
        let Lr = R.cholesky().expect("SPD").l();
        for (hs, rank) in [(vec![H1], 2u32), (vec![H1, H2], 3)] {
            let m = 2 * hs.len();
            let mut H = nalgebra::DMatrix::zeros(m, 3);
            let mut Rm = nalgebra::DMatrix::zeros(m, m);
            for (k, h) in hs.iter().enumerate() {
                H.view_mut((2 * k, 0), (2, 3)).copy_from(h);
                Rm.view_mut((2 * k, 2 * k), (2, 2)).copy_from(&R);
            }
            let Pd = nalgebra::DMatrix::from_column_slice(3, 3, P.as_slice());
            let S = &H * &Pd * H.transpose() + &Rm;
            let K = &Pd * H.transpose() * S.clone().try_inverse().expect("S");
            let Pa = &Pd - &K * &H * &Pd;
            let Pa = Matrix3::from_column_slice(Pa.as_slice());
            let x0 = Vector3::new(10.0, -4.0, 3.1);
            let draws = 4000;
            let mut sum = 0.0;
            for _ in 0..draws {
                let e = Lp * Vector3::from_column_slice(&normal(3));
                let mut v = nalgebra::DVector::zeros(m);
                for k in 0..hs.len() {
                    let w = Lr * nalgebra::Vector2::from_column_slice(&normal(2));
                    v.rows_mut(2 * k, 2).copy_from(&w);
                }
                let nu = &H * nalgebra::DVector::from_column_slice(e.as_slice()) + v;
                let c = &K * nu;
                let after = x0 + Vector3::from_column_slice(c.as_slice());
                let (q, r) = pose_correction(&x0, &P, &after, &Pa);
                assert_eq!(r, rank);
                sum += q;
            }
            let mean = sum / f64::from(draws);
            // χ²(r) has variance 2r: the mean of 4 000 is within 0.15 of r at 5σ.
            assert!((mean - f64::from(rank)).abs() < 0.15, "rank {rank}: mean {mean}");
            // The heading wraps: the same correction across ±π gives the same statistic.
            let c = Vector3::new(0.1, -0.2, 0.05);
            let (a, _) = pose_correction(&x0, &P, &(x0 + c), &Pa);
            let wrapped = Vector3::new(x0.x + c.x, x0.y + c.y, x0.z + c.z - 2.0 * std::f64::consts::PI);
            let (b, _) = pose_correction(&x0, &P, &wrapped, &Pa);
            assert!((a - b).abs() < 1e-9 * a.max(1.0), "{a} {b}");
        }
        // No pairings: the update changed nothing, and nothing is tested.
        assert_eq!(
            pose_correction(&Vector3::zeros(), &P, &Vector3::zeros(), &P),
            (0.0, 0)
        );
    }

    #[test]
    fn the_correction_test_alarms_on_corrections_beyond_the_covariance_when_it_is_on() {
        let on = DivergenceConfig {
            correction_confidence: 0.999,
            ..DivergenceConfig::default()
        };
        let corrections = |q: f64| Evidence {
            correction: q,
            correction_dof: 3,
            ..Evidence::default()
        };
        for cfg in [DivergenceConfig::default(), on.clone()] {
            let mut m = Monitor::new(&cfg);
            for k in 0..100 {
                assert!(!m.frame(k, corrections(3.0)));
            }
            assert!((m.report().max_correction_per_dof - 1.0).abs() < 1e-9);
            for k in 100..140 {
                m.frame(k, corrections(9.0));
            }
            let r = m.report();
            assert!((r.max_correction_per_dof - 3.0).abs() < 1e-9, "{r:?}");
            if cfg == on {
                // χ²(75, 0.999) ≈ 118: the window's sum passes it some scans in.
                let onset = r.correction_onset_frame.expect("alarmed");
                assert!(onset > 100 && onset < 115, "{onset}");
                assert_eq!(r.onset_frame, Some(onset));
            } else {
                assert!(!r.alarmed(), "{r:?}");
            }
        }
    }

    fn view(ids: &[u64], matched: bool) -> Vec<InView> {
        ids.iter()
            .map(|&id| InView {
                id,
                matched,
                conclusive: true,
            })
            .collect()
    }

    #[test]
    fn revisits_matched_pass_unmatched_fail_and_most_failed_raise_the_alarm() {
        let cfg = DivergenceConfig {
            revisit_share: 0.5,
            ..DivergenceConfig::default()
        };
        let mut m = Monitor::new(&cfg);
        let ids: Vec<u64> = (0..12).collect();
        // A first lap: twelve landmarks in view for 20 scans, matched. No revisit yet.
        let mut k = 0;
        for _ in 0..20 {
            m.in_view(k, &view(&ids, true));
            assert!(!m.frame(k, Evidence::default()));
            k += 1;
        }
        assert_eq!(m.report().revisits, 0);
        // Out of view for the gap, then back and matched at once: twelve revisits passed.
        k += cfg.revisit_gap_frames;
        for _ in 0..3 {
            m.in_view(k, &view(&ids, true));
            assert!(!m.frame(k, Evidence::default()));
            k += 1;
        }
        let r = m.report();
        assert_eq!((r.revisits, r.revisits_failed), (12, 0));
        assert_eq!(r.max_revisit_failure_share, 0.0);
        // Gone again; back, and matched only on the last of their ten scans: still passes.
        // Scans with an unpaired measurement near them (inconclusive) do not count.
        k += cfg.revisit_gap_frames;
        for s in 0..cfg.revisit_scans {
            let mut v = view(&ids, s + 1 == cfg.revisit_scans);
            m.in_view(k, &v);
            assert!(!m.frame(k, Evidence::default()));
            k += 1;
            if s == 4 {
                for x in &mut v {
                    x.conclusive = false;
                    x.matched = false;
                }
                for _ in 0..20 {
                    m.in_view(k, &v);
                    k += 1;
                }
            }
        }
        assert_eq!((m.report().revisits, m.report().revisits_failed), (24, 0));
        // A drifted filter: back in view, never matched. After ten scans they fail, and
        // the window (24 passed, 12 failed … then the passes age out) reaches the share.
        k += cfg.revisit_gap_frames;
        let start = k;
        for _ in 0..cfg.revisit_window_frames {
            m.in_view(k, &view(&ids, false));
            m.frame(k, Evidence::default());
            k += 1;
        }
        let r = m.report();
        assert_eq!((r.revisits, r.revisits_failed), (36, 12));
        let onset = r.revisit_onset_frame.expect("alarmed");
        assert!(onset >= start + cfg.revisit_scans as usize - 1, "{onset} {start}");
        assert_eq!(r.onset_frame, Some(onset));
        assert!((r.max_revisit_failure_share - 1.0).abs() < 1e-12, "{r:?}");
        // Having failed once, their later revisits are followed but no longer counted.
        k += cfg.revisit_gap_frames;
        for _ in 0..cfg.revisit_scans {
            m.in_view(k, &view(&ids, false));
            m.frame(k, Evidence::default());
            k += 1;
        }
        assert_eq!((m.report().revisits, m.report().revisits_failed), (36, 12));
    }

    #[test]
    fn a_revisit_that_leaves_the_view_before_its_verdict_is_dropped() {
        let cfg = DivergenceConfig::default();
        let mut m = Monitor::new(&cfg);
        m.in_view(0, &view(&[1, 2], true));
        let k = cfg.revisit_gap_frames;
        // Both come back unmatched; 1 leaves the view after three scans, 2 stays.
        for s in 0..cfg.revisit_scans as usize {
            let ids: &[u64] = if s < 3 { &[1, 2] } else { &[2] };
            m.in_view(k + s, &view(ids, false));
        }
        let r = m.report();
        assert_eq!((r.revisits, r.revisits_failed), (1, 1));
        // Landmark 1 back later, matched: a new revisit that passes.
        m.in_view(k + 200, &view(&[1], true));
        assert_eq!((m.report().revisits, m.report().revisits_failed), (2, 1));
    }

    #[test]
    fn the_revisit_test_is_off_by_default() {
        let cfg = DivergenceConfig::default();
        let mut m = Monitor::new(&cfg);
        let ids: Vec<u64> = (0..12).collect();
        m.in_view(0, &view(&ids, true));
        m.frame(0, Evidence::default());
        for k in cfg.revisit_gap_frames..cfg.revisit_gap_frames + 30 {
            m.in_view(k, &view(&ids, false));
            m.frame(k, Evidence::default());
        }
        let r = m.report();
        assert_eq!(r.revisits_failed, 12);
        assert_eq!(r.max_revisit_failure_share, 1.0);
        assert!(!r.alarmed());
    }
}
