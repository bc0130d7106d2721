//! Clutter-aware hypothesis scores: `jcbb-lr` and `gnn-lr`.
//!
//! The paper's methods and its baselines maximise the number of pairings; none of them
//! knows that a scan holds clutter. Multi-hypothesis and random-finite-set trackers score a
//! hypothesis by its likelihood against the alternative that every measurement is clutter
//! or a new landmark and every landmark went undetected. With detection probability `P_D`,
//! clutter and birth densities `λ_c`, `λ_b` (per m·rad of measurement space) and the
//! Gaussian likelihood `g_ij = N(ν_ij; 0, S_jj)` of measurement `i` from feature `j`, a
//! hypothesis `H` scores
//!
//! ```text
//! L(H) = Σ_{(i,j) ∈ H} w_ij,   w_ij = ln P_D g_ij − ln (1 − P_D) − ln (λ_c + λ_b)
//!      = ln(P_D / (1 − P_D)) − ln(λ_c + λ_b) − ln 2π − ½ ln det S_jj − ½ NIS_ij
//! ```
//!
//! (the log of the ratio of `H`'s likelihood to the empty hypothesis's). A pairing whose
//! weight is not positive is less likely than "clutter or new, and the landmark missed" and
//! is never made.
//!
//! - **`jcbb-lr`**: JCBB's interpretation tree and joint gate, `D_H ≤ χ²(2k, joint
//!   confidence)` on every partial hypothesis as Neira & Tardós require, but the best
//!   hypothesis is the one of highest `L(H)` instead of the most pairings. The bound is
//!   admissible: the score so far plus, for every later measurement, its best positive
//!   weight; the answer is the exact maximiser (of equal scores, the first found in the
//!   search order).
//! - **`gnn-lr`**: the same score as a global assignment without the joint gate (global
//!   nearest neighbour with likelihood-ratio weights), solved exactly by the same branch
//!   and bound.
//!
//! The densities come from the step's [`Scene`] when the landmark policy estimates them
//! (`existence`, from the filter's own evidence), else from [`LrConfig`] over the sensor's
//! field of view (`[0, max_range]` × π rad). Unpaired measurements are `New` (or `Rejected`
//! per [`AssocConfig::baseline_new_nis`]), as for JCBB; the landmark policy decides what a
//! new one becomes.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::gating::{self, CachedQuantile, Chi2Table, Compat};
use super::jcbb::{check_compat, out_of_limits, table_for, whole_frame_association, Hypothesis, CACHED_DOF};
use super::linear::{EkfModel, JointNis};
use super::{AssocConfig, AssocError, Association, Associator, Frame, JointModel, Never, Stop};

/// What a clutter-aware score needs to know of the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scene {
    /// Probability that a landmark in view is detected.
    pub detection_probability: f64,
    /// False detections per m·rad.
    pub clutter_density: f64,
    /// New landmarks per m·rad.
    pub birth_density: f64,
}

/// The `[assoc.lr]` table: the scene assumed when the landmark policy does not estimate
/// it. Defaults: those of `[landmarks]` (`P_D` 0.7, 0.5 clutter and 0.05 new landmarks
/// per frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LrConfig {
    pub detection_probability: f64,
    pub clutter_per_frame: f64,
    pub birth_per_frame: f64,
}

impl Default for LrConfig {
    fn default() -> Self {
        LrConfig {
            detection_probability: 0.7,
            clutter_per_frame: 0.5,
            birth_per_frame: 0.05,
        }
    }
}

impl LrConfig {
    /// Checks the values; the error names the field.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let pd = self.detection_probability;
        if !(pd > 0.0 && pd < 1.0) {
            return Err((
                "lr.detection_probability",
                format!("must lie in (0, 1), found {pd}"),
            ));
        }
        for (field, v) in [
            ("lr.clutter_per_frame", self.clutter_per_frame),
            ("lr.birth_per_frame", self.birth_per_frame),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((field, format!("must be a finite rate >= 0, found {v}")));
            }
        }
        if self.clutter_per_frame + self.birth_per_frame <= 0.0 {
            return Err((
                "lr.clutter_per_frame",
                "clutter and birth rates cannot both be 0 (every pairing would be certain)".into(),
            ));
        }
        Ok(())
    }

    /// The scene over a field of view of `max_range` m × π rad.
    pub fn scene(&self, max_range: f64) -> Scene {
        let volume = (max_range * std::f64::consts::PI).max(f64::MIN_POSITIVE);
        Scene {
            detection_probability: self.detection_probability,
            clutter_density: self.clutter_per_frame / volume,
            birth_density: self.birth_per_frame / volume,
        }
    }
}

impl Scene {
    /// The constant part of every weight: `ln(P_D / (1 − P_D)) − ln(λ_c + λ_b) − ln 2π`.
    pub fn offset(&self) -> f64 {
        let pd = self.detection_probability.clamp(1e-6, 1.0 - 1e-6);
        let density = (self.clutter_density + self.birth_density).max(f64::MIN_POSITIVE);
        (pd / (1.0 - pd)).ln() - density.ln() - (2.0 * std::f64::consts::PI).ln()
    }
}

/// Weight `w_ij` of a pairing with individual NIS `nis` and innovation covariance
/// determinant `det_s`, given the scene's [`Scene::offset`].
pub fn weight(offset: f64, nis: f64, det_s: f64) -> f64 {
    offset - 0.5 * det_s.ln() - 0.5 * nis
}

/// Per measurement, its candidates with a positive weight, best first (ties by feature).
pub fn weighted_candidates(model: &dyn JointModel, compat: &Compat, scene: &Scene) -> Vec<Vec<(usize, f64)>> {
    let offset = scene.offset();
    // Only the gated candidates' blocks: a frame has few of them, the map many features.
    compat
        .candidates
        .iter()
        .map(|cands| {
            let mut w: Vec<(usize, f64)> = cands
                .iter()
                .filter_map(|c| {
                    let det = model.s_block(c.j, c.j).determinant();
                    (det > 0.0).then(|| (c.j, weight(offset, c.nis, det)))
                })
                .filter(|&(_, w)| w > 0.0)
                .collect();
            w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            w
        })
        .collect()
}

/// The hypothesis of highest score `L(H)` over the weighted candidates, every partial
/// hypothesis jointly compatible (`D ≤ chi2.get(2k)`) when `chi2` is given. Measurements
/// are searched fewest candidates first (ties by index). Stops after `max_nodes`
/// extensions, or when `stop` says so, with the best found so far. Also returns the score.
pub fn search(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    scene: &Scene,
    chi2: Option<&Chi2Table>,
    max_nodes: Option<u64>,
    stop: &dyn Stop,
) -> Result<(Hypothesis, f64), AssocError> {
    check_compat(model, z, compat)?;
    let m = z.len();
    let cands = weighted_candidates(model, compat, scene);
    let mut order: Vec<usize> = (0..m).filter(|&i| !cands[i].is_empty()).collect();
    order.sort_by_key(|&i| (cands[i].len(), i));
    let mut bound = vec![0.0; order.len() + 1];
    for p in (0..order.len()).rev() {
        bound[p] = bound[p + 1] + cands[order[p]][0].1;
    }
    let mut s = LrSearch {
        model,
        z,
        cands: &cands,
        order: &order,
        bound: &bound,
        thresholds: chi2.map(|t| (0..=order.len()).map(|k| t.get(2 * k)).collect()),
        max_nodes: max_nodes.unwrap_or(u64::MAX),
        stop,
        jn: JointNis::new(order.len().max(1)),
        used: vec![false; model.len()],
        cur: vec![None; m],
        best: vec![None; m],
        best_score: 0.0,
        best_d: 0.0,
        nodes: 0,
        tree_nodes: 0,
        stopped: false,
    };
    s.descend(0, 0.0)?;
    // The joint NIS of the answer (already known when the joint gate was applied).
    let joint_nis = if s.thresholds.is_some() {
        s.best_d
    } else {
        let mut jn = JointNis::new(m.max(1));
        for (i, p) in s.best.iter().enumerate() {
            if let Some(j) = *p {
                jn.push(model, &model.innovation(&z[i], j), j)?;
            }
        }
        jn.nis()
    };
    Ok((
        Hypothesis {
            pairs: s.best,
            joint_nis,
            nodes: s.nodes,
            tree_nodes: s.tree_nodes,
            stopped: s.stopped,
        },
        s.best_score,
    ))
}

struct LrSearch<'m> {
    model: &'m dyn JointModel,
    z: &'m [Vector2<f64>],
    cands: &'m [Vec<(usize, f64)>],
    order: &'m [usize],
    /// `bound[p]`: the sum of the best weights of `order[p..]`.
    bound: &'m [f64],
    /// `χ²(2k)` for k = 0..=pairings possible; `None`: no joint gate.
    thresholds: Option<Vec<f64>>,
    max_nodes: u64,
    stop: &'m dyn Stop,
    jn: JointNis,
    used: Vec<bool>,
    cur: Vec<Option<usize>>,
    best: Vec<Option<usize>>,
    best_score: f64,
    best_d: f64,
    nodes: u64,
    tree_nodes: u64,
    stopped: bool,
}

impl LrSearch<'_> {
    fn better(&self, score: f64, d: f64) -> bool {
        score > self.best_score || (score == self.best_score && d < self.best_d)
    }

    fn descend(&mut self, p: usize, score: f64) -> Result<(), AssocError> {
        self.tree_nodes += 1;
        let d = if self.thresholds.is_some() {
            self.jn.nis()
        } else {
            0.0
        };
        if p == self.order.len() {
            if self.better(score, d) {
                self.best.copy_from_slice(&self.cur);
                self.best_score = score;
                self.best_d = d;
            }
            return Ok(());
        }
        let i = self.order[p];
        let rest = self.bound[p + 1];
        for &(j, w) in &self.cands[i] {
            if self.used[j] {
                continue;
            }
            // Candidates are best first: once one cannot beat the best, none after can.
            if score + w + rest <= self.best_score {
                break;
            }
            self.stopped = self.stopped || out_of_limits(self.nodes, self.max_nodes, self.stop);
            if self.stopped {
                return Ok(());
            }
            self.nodes += 1;
            let admitted = match &self.thresholds {
                Some(t) => {
                    let k = self.jn.len();
                    let nu = self.model.innovation(&self.z[i], j);
                    let d = self.jn.push(self.model, &nu, j)?;
                    if d <= t[k + 1] {
                        true
                    } else {
                        self.jn.pop();
                        false
                    }
                }
                None => true,
            };
            if admitted {
                self.used[j] = true;
                self.cur[i] = Some(j);
                self.descend(p + 1, score + w)?;
                self.cur[i] = None;
                self.used[j] = false;
                if self.thresholds.is_some() {
                    self.jn.pop();
                }
                if self.stopped {
                    return Ok(());
                }
            }
        }
        // Measurement `i` unpaired.
        if score + rest > self.best_score || (score + rest == self.best_score && d < self.best_d) {
            self.descend(p + 1, score)?;
        }
        Ok(())
    }
}

/// `jcbb-lr` (with the joint gate) or `gnn-lr` (without) over the whole map.
pub struct LrAssociator {
    pub cfg: AssocConfig,
    joint: bool,
    chi2: Chi2Table,
    gate: CachedQuantile,
}

impl LrAssociator {
    /// `jcbb-lr` (`joint`) or `gnn-lr`.
    pub fn new(cfg: AssocConfig, joint: bool) -> Self {
        let chi2 = Chi2Table::new(cfg.joint_confidence, CACHED_DOF);
        let gate = CachedQuantile::new(cfg.individual_confidence, 2);
        LrAssociator {
            cfg,
            joint,
            chi2,
            gate,
        }
    }
}

impl Associator for LrAssociator {
    fn name(&self) -> &str {
        if self.joint {
            "jcbb-lr"
        } else {
            "gnn-lr"
        }
    }
    fn individual_gate(&self) -> f64 {
        self.gate.get(self.cfg.individual_confidence)
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        self.associate_in(frame, None, &Never)
    }
    fn associate_until(&self, frame: &Frame<'_>, stop: &dyn Stop) -> Result<Association, AssocError> {
        self.associate_in(frame, None, stop)
    }
    fn associate_in(
        &self,
        frame: &Frame<'_>,
        scene: Option<&Scene>,
        stop: &dyn Stop,
    ) -> Result<Association, AssocError> {
        let model = EkfModel::all(frame)?;
        let gate = self.gate.get(self.cfg.individual_confidence);
        let compat = gating::individual(&model, frame.z, gate)?;
        let scene = scene
            .copied()
            .unwrap_or_else(|| self.cfg.lr.scene(frame.sensor.max_range));
        let chi2 = table_for(&self.chi2, self.cfg.joint_confidence, frame.z.len());
        let (h, _) = search(
            &model,
            frame.z,
            &compat,
            &scene,
            self.joint.then_some(chi2.as_ref()),
            self.cfg.jcbb_max_nodes,
            stop,
        )?;
        Ok(whole_frame_association(&model, &h, &compat, &self.cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::linear::fixtures;
    use crate::assoc::Decision::{Matched, New};

    fn scene() -> Scene {
        LrConfig::default().scene(80.0)
    }

    /// Every one-to-one assignment of the weighted candidates, scored; the best (jointly
    /// compatible when `chi2` is given, every partial hypothesis in measurement order
    /// being a subset whose joint NIS only grows, so the full set's test suffices for the
    /// final one but the search tests each prefix as JCBB does).
    fn brute_force(
        model: &dyn JointModel,
        z: &[Vector2<f64>],
        compat: &Compat,
        chi2: Option<&Chi2Table>,
    ) -> f64 {
        let cands = weighted_candidates(model, compat, &scene());
        let m = z.len();
        let mut best = 0.0f64;
        let mut cur = vec![None; m];
        fn rec(
            i: usize,
            cands: &[Vec<(usize, f64)>],
            cur: &mut Vec<Option<usize>>,
            best: &mut f64,
            model: &dyn JointModel,
            z: &[Vector2<f64>],
            chi2: Option<&Chi2Table>,
        ) {
            if i == cands.len() {
                let mut jn = JointNis::new(z.len().max(1));
                let mut score = 0.0;
                for (k, p) in cur.iter().enumerate() {
                    if let Some(j) = *p {
                        let d = jn.push(model, &model.innovation(&z[k], j), j).expect("PD");
                        if let Some(t) = chi2 {
                            if d > t.get(2 * jn.len()) {
                                return;
                            }
                        }
                        score += cands[k].iter().find(|c| c.0 == j).map_or(0.0, |c| c.1);
                    }
                }
                *best = best.max(score);
                return;
            }
            rec(i + 1, cands, cur, best, model, z, chi2);
            for &(j, _) in &cands[i] {
                if cur.contains(&Some(j)) {
                    continue;
                }
                cur[i] = Some(j);
                rec(i + 1, cands, cur, best, model, z, chi2);
                cur[i] = None;
            }
        }
        rec(0, &cands, &mut cur, &mut best, model, z, chi2);
        best
    }

    #[test]
    fn weights_fall_with_the_nis_and_a_denser_clutter() {
        let s = scene();
        assert!(weight(s.offset(), 1.0, 0.01) > weight(s.offset(), 4.0, 0.01));
        let dense = LrConfig {
            clutter_per_frame: 50.0,
            ..LrConfig::default()
        }
        .scene(80.0);
        assert!(dense.offset() < s.offset());
        // ln(P_D/(1−P_D)) − ln λ − ln 2π, by hand.
        let pd: f64 = 0.7;
        let lam = 0.55 / (80.0 * std::f64::consts::PI);
        let want = (pd / (1.0 - pd)).ln() - lam.ln() - (2.0 * std::f64::consts::PI).ln();
        assert!((s.offset() - want).abs() < 1e-12);
    }

    #[test]
    fn the_search_finds_the_best_score_of_every_fixture() {
        for o in [
            fixtures::ambiguous(),
            fixtures::competing(),
            fixtures::nothing_compatible(),
        ] {
            let frame = o.frame();
            let model = EkfModel::all(&frame).expect("valid");
            let compat = gating::individual(&model, &o.z, gating::chi2_quantile(0.99, 2)).expect("PD");
            let chi2 = Chi2Table::new(0.99, 8);
            for joint in [Some(&chi2), None] {
                let (h, score) =
                    search(&model, &o.z, &compat, &scene(), joint, None, &Never).expect("search");
                let want = brute_force(&model, &o.z, &compat, joint);
                assert!((score - want).abs() < 1e-9, "{score} vs {want}");
                assert!(!h.stopped);
            }
        }
    }

    #[test]
    fn ambiguous_frame_jointly_and_greedily() {
        let o = fixtures::ambiguous();
        let a = LrAssociator::new(AssocConfig::default(), true)
            .associate(&o.frame())
            .expect("jcbb-lr");
        assert_eq!(a.decisions, vec![Matched(1), Matched(2)]);
        let n = fixtures::nothing_compatible();
        let a = LrAssociator::new(AssocConfig::default(), false)
            .associate(&n.frame())
            .expect("gnn-lr");
        assert_eq!(a.decisions, vec![New, New]);
        assert_eq!(a.diag.nodes, 0);
    }

    #[test]
    fn heavy_clutter_makes_a_poor_pairing_not_worth_it() {
        // The competing fixture's nearer pairing is made with little clutter; with a clutter
        // density so high that no likelihood beats it, nothing is paired.
        let o = fixtures::competing();
        let frame = o.frame();
        let model = EkfModel::all(&frame).expect("valid");
        let compat = gating::individual(&model, &o.z, gating::chi2_quantile(0.99, 2)).expect("PD");
        let (h, _) = search(&model, &o.z, &compat, &scene(), None, None, &Never).expect("search");
        assert_eq!(h.pairings(), 1);
        let flooded = Scene {
            clutter_density: 1e9,
            ..scene()
        };
        let (h, score) = search(&model, &o.z, &compat, &flooded, None, None, &Never).expect("search");
        assert_eq!(h.pairings(), 0);
        assert_eq!(score, 0.0);
    }
}
