//! OCDJCBB: the paper's Section 3 (Fig. 3) as one [`Associator`] with each of its four parts
//! switchable.
//!
//! Per frame:
//!
//! 1. **Local region** ([`super::region`], Eq. 7): the map features in the half disc of
//!    radius `r + d` ahead of the sensor (`r = frame.sensor.max_range`,
//!    `d = compensation_distance`). Switched off (`ocdjcbb-noregion`): the whole map.
//! 2. **Individual compatibility** of every measurement with every local feature, with the
//!    model in use: one central-difference transform per feature of the pose and that
//!    feature ([`cdt::individual`], `L = 5`), or the EKF linearisation
//!    (`ocdjcbb-ekf`). Gate `G_d = χ²(2, individual_confidence)`. The smallest NIS of each
//!    measurement over the local map is kept for the augmented threshold.
//! 3. **Grouping** ([`super::optics`], Table I) of the measurements in the sensor plane.
//!    Switched off (`ocdjcbb-nogroup`): one group.
//! 4. **Per group**: the candidate features are the union of the individually compatible
//!    local features of its measurements, minus those already paired by an earlier group;
//!    one joint model over them ([`CdtModel`], Eqs. 8–19, or [`EkfModel`]); the
//!    individual table is recomputed with that model (so a lone pairing's joint NIS is its
//!    individual NIS) and [`jcbb::search`] finds the largest jointly compatible hypothesis
//!    (CDJC, Eq. 20).
//! 5. **Unpaired measurements** (Section 3.4), with `m_i` the smallest individual NIS of
//!    measurement `i` over the local map (`∞` for an empty one): `New` iff
//!    `m_i > max(G_a, G_d)`, else `Rejected` — noise when `G_d < m_i ≤ G_a` (the paper), and
//!    also when `m_i ≤ G_d`: the measurement is individually compatible with a known
//!    feature but lost in the joint test or to another group, so adding it would most
//!    likely duplicate that feature. Switched off (`ocdjcbb-noaug`): every unpaired
//!    measurement is `New`, as for the baselines.
//!
//! **Combining groups (no feature twice).** Groups are searched one after another in a
//! fixed order: the clusters by decreasing size (ties: the order of the OPTICS ordering),
//! then the noise group. Features paired by a group are removed from the candidates of
//! every later group before its search. Larger clusters go first because their joint test
//! carries the most evidence; the noise group (isolated measurements, where clutter is)
//! goes last. A measurement that loses its feature this way is unpaired and, being
//! individually compatible with it, `Rejected` by the augmented threshold.
//!
//! `jcbb_max_nodes` of [`AssocConfig`] caps the interpretation-tree nodes of each group's
//! search separately.
//!
//! **Diagnostics.** `individual_nis`: per measurement, the smallest individual NIS over the
//! local map; `joint_nis`: the sum over groups of each group's joint NIS (groups are
//! tested independently, as in the paper, so this is the NIS of the union with the
//! cross-group blocks of `S` set to zero); `pairings`, `nodes`: sums over groups;
//! `groups`: groups formed (0 when there are no measurements or no local features);
//! `local_features`: size of the local map.

use nalgebra::{DMatrix, DVector, Vector2};
use serde::{Deserialize, Serialize};

use super::cdt::{self, CdtConfig, CdtModel, CdtScratch, CovarianceMode, Individual};
use super::gating::{self, CachedQuantile, Chi2Table};
use super::jcbb;
use super::linear::EkfModel;
use super::optics::{self, GroupingConfig};
use super::region;
use super::{
    AssocConfig, AssocError, Association, Associator, Decision, Diagnostics, Frame, IndividualView,
    JointModel, Never, Stop, Work,
};
use crate::model::RangeBearing;

/// The augmented threshold `G_a` of Section 3.4.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AugmentedThreshold {
    /// A raw NIS value.
    Nis(f64),
    /// `χ²(2, confidence)`.
    Confidence(f64),
}

impl AugmentedThreshold {
    /// `G_a` as a NIS value.
    pub fn nis(&self) -> f64 {
        match *self {
            AugmentedThreshold::Nis(g) => g,
            AugmentedThreshold::Confidence(c) => gating::chi2_quantile(c, 2),
        }
    }
}

impl Default for AugmentedThreshold {
    /// NIS 25 (Mahalanobis distance 5, `χ²(2, 1 − e^{−12.5}) ≈ χ²(2, 0.9999963)`). The paper
    /// gives no value. A measurement farther than 5σ from every known feature is a new
    /// landmark with overwhelming confidence; one between the gate (3.03σ at 0.99) and 5σ
    /// is too far to be matched but close enough that mapping it would risk a duplicate
    /// landmark, so it is dropped as noise.
    fn default() -> Self {
        AugmentedThreshold::Nis(25.0)
    }
}

/// OCDJCBB parameters (the confidences of the individual gate and the joint test come from
/// [`AssocConfig`]). `Default` gives the values documented on each field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OcdjcbbConfig {
    /// How far behind the sensor (m) the local region reaches: a feature takes part when
    /// `(x_i − x_v)·cos θ + (y_i − y_v)·sin θ > −rear_margin` (and it lies inside the circle
    /// of radius `r + d`). Default 0: Eq. 7 as written, the open half disc ahead of the
    /// sensor. `ocdjcbb-wide` sets it to the compensation distance d.
    pub rear_margin: f64,
    /// Compensation distance d of the local region, Eq. 7 (m). Default 5: the paper gives
    /// no value; d must cover the position error of the predicted pose plus that of a
    /// landmark (a feature whose estimate lies just beyond `r` may be observed inside it),
    /// and a few metres is about 3σ of both in Victoria Park with the paper's noise. It
    /// costs little: the region's area grows with `(r + d)²`, 36% for r = 30 m.
    pub compensation_distance: f64,
    /// OPTICS grouping (Table I).
    pub grouping: GroupingConfig,
    /// Central-difference transform: `h` (default √3) and the covariance of the augmented
    /// state (default the joint `P`; `ocdjcbb-blockdiag` forces the paper's Eq. 9).
    pub cdt: CdtConfig,
    /// `G_a` (default NIS 25, see [`AugmentedThreshold::default`]).
    pub augmented_threshold: AugmentedThreshold,
}

impl Default for OcdjcbbConfig {
    fn default() -> Self {
        OcdjcbbConfig {
            rear_margin: 0.0,
            compensation_distance: 5.0,
            grouping: GroupingConfig::default(),
            cdt: CdtConfig::default(),
            augmented_threshold: AugmentedThreshold::default(),
        }
    }
}

impl OcdjcbbConfig {
    /// Checks the parameters; the message names the bad one.
    pub fn validate(&self) -> Result<(), AssocError> {
        let bad = |what: &str, v: f64| {
            AssocError::Invalid(format!("ocdjcbb: {what} must be finite and ≥ 0, got {v}"))
        };
        let d = self.compensation_distance;
        if !(d.is_finite() && d >= 0.0) {
            return Err(bad("compensation_distance", d));
        }
        if !(self.rear_margin.is_finite() && self.rear_margin >= 0.0) {
            return Err(bad("rear_margin", self.rear_margin));
        }
        let g = &self.grouping;
        for (what, v) in [
            ("grouping.eps_min", g.eps_min),
            ("grouping.eps_max", g.eps_max),
            ("grouping.xi_min_rise", g.xi_min_rise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(what, v));
            }
        }
        if g.eps_min > g.eps_max {
            return Err(AssocError::Invalid(format!(
                "ocdjcbb: grouping.eps_min ({}) exceeds grouping.eps_max ({})",
                g.eps_min, g.eps_max
            )));
        }
        if let Some(xi) = g.xi {
            if !(xi > 0.0 && xi < 1.0) {
                return Err(AssocError::Invalid(format!(
                    "ocdjcbb: grouping.xi must lie in (0, 1), got {xi}"
                )));
            }
        }
        self.cdt.validate()?;
        match self.augmented_threshold {
            AugmentedThreshold::Nis(v) if v.is_nan() || v < 0.0 => Err(AssocError::Invalid(format!(
                "ocdjcbb: augmented_threshold.nis must be ≥ 0, got {v}"
            ))),
            AugmentedThreshold::Confidence(c) if !(c > 0.0 && c <= 1.0) => Err(AssocError::Invalid(format!(
                "ocdjcbb: augmented_threshold.confidence must lie in (0, 1], got {c}"
            ))),
            _ => Ok(()),
        }
    }
}

/// Which parts of OCDJCBB are switched on (for ablations).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    pub local_region: bool,
    pub grouping: bool,
    pub central_difference: bool,
    /// Forces the block-diagonal covariance of Eq. 9 (for the CDT and, if chosen, the EKF
    /// model); otherwise `cdt.covariance` of the config decides.
    pub block_diagonal: bool,
    pub augmented_threshold: bool,
    /// Widens the local region behind the sensor by the compensation distance d
    /// (`rear_margin = d`, whatever the configured margin).
    pub wide: bool,
}

const FULL: Variant = Variant {
    local_region: true,
    grouping: true,
    central_difference: true,
    block_diagonal: false,
    augmented_threshold: true,
    wide: false,
};

const NAMED: [(&str, Variant); 7] = [
    ("ocdjcbb", FULL),
    ("ocdjcbb-wide", Variant { wide: true, ..FULL }),
    (
        "ocdjcbb-noregion",
        Variant {
            local_region: false,
            ..FULL
        },
    ),
    (
        "ocdjcbb-nogroup",
        Variant {
            grouping: false,
            ..FULL
        },
    ),
    (
        "ocdjcbb-ekf",
        Variant {
            central_difference: false,
            ..FULL
        },
    ),
    (
        "ocdjcbb-blockdiag",
        Variant {
            block_diagonal: true,
            ..FULL
        },
    ),
    (
        "ocdjcbb-noaug",
        Variant {
            augmented_threshold: false,
            ..FULL
        },
    ),
];

impl Variant {
    /// Parses `ocdjcbb` and its ablation names (see [`super::METHOD_NAMES`]).
    pub fn from_name(name: &str) -> Option<Variant> {
        NAMED.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }

    /// The name of a named variant, `"ocdjcbb-custom"` for any other combination.
    pub fn name(&self) -> &'static str {
        NAMED
            .iter()
            .find(|(_, v)| v == self)
            .map_or("ocdjcbb-custom", |(n, _)| n)
    }
}

/// The OCDJCBB associator.
pub struct Ocdjcbb {
    pub cfg: AssocConfig,
    pub variant: Variant,
    chi2: Chi2Table,
    /// `G_d` for the configured individual confidence.
    gate: CachedQuantile,
    /// `G_a` for a configured [`AugmentedThreshold::Confidence`] (unused for a raw NIS).
    augmented: CachedQuantile,
}

impl Ocdjcbb {
    pub fn new(cfg: AssocConfig, variant: Variant) -> Self {
        let chi2 = Chi2Table::new(cfg.joint_confidence, jcbb::CACHED_DOF);
        let gate = CachedQuantile::new(cfg.individual_confidence, 2);
        let augmented = match cfg.ocdjcbb.augmented_threshold {
            AugmentedThreshold::Confidence(c) => CachedQuantile::new(c, 2),
            AugmentedThreshold::Nis(_) => CachedQuantile::new(0.0, 2),
        };
        Ocdjcbb {
            cfg,
            variant,
            chi2,
            gate,
            augmented,
        }
    }

    /// `G_a` as a NIS value (what [`AugmentedThreshold::nis`] gives, without recomputing
    /// the quantile every frame).
    fn g_a(&self) -> f64 {
        match self.cfg.ocdjcbb.augmented_threshold {
            AugmentedThreshold::Nis(g) => g,
            AugmentedThreshold::Confidence(c) => self.augmented.get(c),
        }
    }

    /// The rear margin of the local region in use (m).
    pub fn rear_margin(&self) -> f64 {
        if self.variant.wide {
            self.cfg.ocdjcbb.compensation_distance
        } else {
            self.cfg.ocdjcbb.rear_margin
        }
    }

    fn covariance(&self) -> CovarianceMode {
        if self.variant.block_diagonal {
            CovarianceMode::BlockDiagonal
        } else {
            self.cfg.ocdjcbb.cdt.covariance
        }
    }

    fn cdt_config(&self) -> CdtConfig {
        CdtConfig {
            covariance: self.covariance(),
            ..self.cfg.ocdjcbb.cdt
        }
    }

    /// `(ẑ_j, S_jj)` of the map features `feats` with the model in use, into `out`.
    fn individual(
        &self,
        frame: &Frame<'_>,
        feats: &[usize],
        out: &mut Vec<Individual>,
        work: &mut Work,
    ) -> Result<(), AssocError> {
        if self.variant.central_difference {
            for _ in feats {
                work.transform(5);
            }
            return cdt::individual_into(frame, feats, &self.cdt_config(), out);
        }
        with_ekf(frame, feats, self.covariance(), |m| {
            out.clear();
            out.extend((0..m.len()).map(|j| (m.zhat(j), m.s_block(j, j))));
            Ok(())
        })
    }

    /// Joint search of measurements `z` against map features `feats` with the model in use.
    fn search(
        &self,
        frame: &Frame<'_>,
        feats: &[usize],
        z: &[Vector2<f64>],
        tests: &Tests<'_>,
        sc: &mut GroupScratch,
        work: &mut Work,
    ) -> Result<jcbb::Hypothesis, AssocError> {
        let Tests { gate, chi2, stop } = *tests;
        let limits = jcbb::Limits::of(&self.cfg);
        let GroupScratch {
            model,
            cdt,
            compat,
            search,
        } = sc;
        let mut run = |model: &dyn JointModel| {
            gating::individual_into(model, z, gate, compat)?;
            work.gating_tests += compat.tests;
            jcbb::search_with(model, z, compat, chi2, limits, stop, search)
        };
        let h = if self.variant.central_difference {
            model.rebuild(frame, feats, &self.cdt_config(), cdt)?;
            run(model)
        } else {
            with_ekf(frame, feats, self.covariance(), |m| run(m))
        }?;
        if self.variant.central_difference {
            work.transform(3 + 2 * feats.len());
        }
        work.tree_nodes += h.tree_nodes;
        Ok(h)
    }
}

/// The tests of a group's search: the individual gate, the joint χ² table and when to stop.
#[derive(Clone, Copy)]
struct Tests<'a> {
    gate: f64,
    chi2: &'a Chi2Table,
    stop: &'a dyn Stop,
}

/// Buffers of one frame's association, kept per thread between frames (the associator
/// is shared by reference, possibly across threads, so it cannot own them).
#[derive(Default)]
struct Scratch {
    local: Vec<usize>,
    ind: Vec<Individual>,
    /// Individually compatible local features, measurement `i`'s in
    /// `compat[start[i]..start[i + 1]]`.
    compat: Vec<usize>,
    start: Vec<usize>,
    pts: Vec<Vector2<f64>>,
    grouping: optics::Grouping,
    optics: optics::GroupScratch,
    order: Vec<usize>,
    used: Vec<bool>,
    cands: Vec<usize>,
    feats: Vec<usize>,
    zg: Vec<Vector2<f64>>,
    group: GroupScratch,
}

/// Buffers of one group's joint search.
#[derive(Default)]
struct GroupScratch {
    model: CdtModel,
    cdt: CdtScratch,
    compat: gating::Compat,
    search: jcbb::SearchScratch,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// Runs `f` on the EKF model of `feats` (local index `j` ↔ `feats[j]`), with the joint
/// covariance or its block-diagonal part.
fn with_ekf<T>(
    frame: &Frame<'_>,
    feats: &[usize],
    mode: CovarianceMode,
    f: impl FnOnce(&EkfModel<'_>) -> Result<T, AssocError>,
) -> Result<T, AssocError> {
    match mode {
        CovarianceMode::Joint => f(&EkfModel::new(frame, feats)?),
        CovarianceMode::BlockDiagonal => {
            let nf = frame.n_features();
            if let Some(&bad) = feats.iter().find(|&&j| j >= nf) {
                return Err(AssocError::Invalid(format!(
                    "feature {bad} is not in the map ({nf} features)"
                )));
            }
            let idx: Vec<usize> = (0..3)
                .chain(feats.iter().flat_map(|&j| [3 + 2 * j, 4 + 2 * j]))
                .collect();
            let L = idx.len();
            let x = DVector::from_iterator(L, idx.iter().map(|&i| frame.x[i]));
            let block = |r: usize| if r < 3 { 0 } else { 1 + (r - 3) / 2 };
            let P = DMatrix::from_fn(L, L, |r, c| {
                if block(r) == block(c) {
                    frame.P[(idx[r], idx[c])]
                } else {
                    0.0
                }
            });
            let sub = Frame {
                x: x.as_view(),
                P: P.as_view(),
                z: frame.z,
                sensor: frame.sensor,
            };
            let local: Vec<usize> = (0..feats.len()).collect();
            f(&EkfModel::new(&sub, &local)?)
        }
    }
}

/// The decision for an unpaired measurement whose smallest individual NIS over the local
/// map is `min_nis` (module docs, step 5).
pub fn unpaired_decision(min_nis: f64, g_d: f64, g_a: f64) -> Decision {
    if min_nis > g_a && min_nis > g_d {
        Decision::New
    } else {
        Decision::Rejected
    }
}

/// Order in which groups are searched: clusters by decreasing size (stable), noise last.
pub fn search_order(grouping: &optics::Grouping, order: &mut Vec<usize>) {
    let n = grouping.groups.len();
    let clusters = n - usize::from(grouping.has_noise_group);
    order.clear();
    order.extend(0..clusters);
    order.sort_by(|&a, &b| grouping.groups[b].len().cmp(&grouping.groups[a].len()));
    order.extend(clusters..n);
}

impl Associator for Ocdjcbb {
    fn name(&self) -> &str {
        self.variant.name()
    }

    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        self.associate_until(frame, &Never)
    }

    /// The local region (Eq. 7, with this variant's rear margin) and the individual model
    /// in use (central difference or EKF, joint or block-diagonal covariance), gate `G_d`.
    fn individual_view(&self, frame: &Frame<'_>, features: &[usize]) -> Result<IndividualView, AssocError> {
        let local = self.local_features(frame);
        let considered = features.iter().map(|j| local.binary_search(j).is_ok()).collect();
        let mut ind = Vec::new();
        self.individual(frame, features, &mut ind, &mut Work::default())?;
        let nis = frame
            .z
            .iter()
            .map(|z| {
                ind.iter()
                    .map(|(zhat, S)| {
                        gating::nis2(&RangeBearing::innovation(z, zhat), S).unwrap_or(f64::INFINITY)
                    })
                    .collect()
            })
            .collect();
        Ok(IndividualView {
            considered,
            nis,
            gate: self.gate.get(self.cfg.individual_confidence),
        })
    }

    fn associate_until(&self, frame: &Frame<'_>, stop: &dyn Stop) -> Result<Association, AssocError> {
        SCRATCH.with(|cell| match cell.try_borrow_mut() {
            Ok(mut sc) => self.associate_with(frame, stop, &mut sc),
            Err(_) => self.associate_with(frame, stop, &mut Scratch::default()),
        })
    }
}

impl Ocdjcbb {
    /// `(ẑ_j, S_jj)` (`R` included) of map features `feats` of `frame` with the model this
    /// variant gates with (the per-feature central-difference transform, or the EKF
    /// linearisation for `ocdjcbb-ekf`): the individual table behind the gate `G_d` and
    /// the augmented threshold, the same numbers the association uses.
    pub fn predictions(&self, frame: &Frame<'_>, feats: &[usize]) -> Result<Vec<Individual>, AssocError> {
        cdt::check_frame(frame)?;
        let mut out = Vec::with_capacity(feats.len());
        self.individual(frame, feats, &mut out, &mut Work::default())?;
        Ok(out)
    }

    /// `G_d`, the individual gate `χ²(2, individual_confidence)`, as a NIS value.
    pub fn gate(&self) -> f64 {
        self.gate.get(self.cfg.individual_confidence)
    }

    /// `G_a`, the augmented threshold of Section 3.4, as a NIS value.
    pub fn augmented_threshold(&self) -> f64 {
        self.g_a()
    }

    /// The map features of `frame` in the local region this variant uses (all of them
    /// without the region).
    pub fn local_features(&self, frame: &Frame<'_>) -> Vec<usize> {
        let mut out = Vec::new();
        self.local_into(frame, &mut out);
        out
    }

    fn local_into(&self, frame: &Frame<'_>, out: &mut Vec<usize>) {
        if self.variant.local_region {
            region::local_features_into(
                frame,
                frame.sensor.max_range,
                self.cfg.ocdjcbb.compensation_distance,
                self.rear_margin(),
                out,
            );
        } else {
            out.clear();
            out.extend(0..frame.n_features());
        }
    }

    fn associate_with(
        &self,
        frame: &Frame<'_>,
        stop: &dyn Stop,
        sc: &mut Scratch,
    ) -> Result<Association, AssocError> {
        let ocfg = &self.cfg.ocdjcbb;
        ocfg.validate()?;
        cdt::check_frame(frame)?;
        let z = frame.z;
        let m = z.len();
        let g_d = self.gate.get(self.cfg.individual_confidence);
        let g_a = self.g_a();
        let chi2 = jcbb::table_for(&self.chi2, self.cfg.joint_confidence, m);

        // 1. Local region.
        let radius = frame.sensor.max_range + ocfg.compensation_distance;
        if self.variant.local_region && (radius.is_nan() || radius <= 0.0) {
            return Err(AssocError::Invalid(format!(
                "ocdjcbb: the local region needs a positive sensor max_range, got {}",
                frame.sensor.max_range
            )));
        }
        let local = &mut sc.local;
        self.local_into(frame, local);
        let mut diag = Diagnostics {
            individual_nis: vec![f64::INFINITY; m],
            local_features: local.len(),
            ..Diagnostics::default()
        };
        let mut pairs: Vec<Option<usize>> = vec![None; m];

        if m > 0 && !local.is_empty() {
            // 2. Individual compatibility over the local map.
            self.individual(frame, local, &mut sc.ind, &mut diag.work)?;
            diag.work.gating_tests += (m * local.len()) as u64;
            sc.compat.clear();
            sc.start.clear();
            sc.start.push(0);
            for (i, zi) in z.iter().enumerate() {
                let mut best = f64::INFINITY;
                for (l, (zhat, S)) in sc.ind.iter().enumerate() {
                    let v = RangeBearing::innovation(zi, zhat);
                    let d = gating::nis2(&v, S)?;
                    best = best.min(d);
                    if d <= g_d {
                        sc.compat.push(l);
                    }
                }
                diag.individual_nis[i] = best;
                sc.start.push(sc.compat.len());
            }

            // 3. Grouping.
            let grouping = &mut sc.grouping;
            if self.variant.grouping {
                sc.pts.clear();
                optics::sensor_points_into(z, frame.sensor.convention, &mut sc.pts);
                optics::group_into(&sc.pts, &ocfg.grouping, grouping, &mut sc.optics);
            } else {
                *grouping = one_group(m);
            }
            diag.groups = grouping.groups.len();

            // 4. Per group, in search order; features paired earlier are not reused.
            sc.used.clear();
            sc.used.resize(local.len(), false);
            search_order(grouping, &mut sc.order);
            for &g in &sc.order {
                let members = &grouping.groups[g];
                let cands = &mut sc.cands;
                cands.clear();
                for &i in members {
                    cands.extend(
                        sc.compat[sc.start[i]..sc.start[i + 1]]
                            .iter()
                            .filter(|&&l| !sc.used[l]),
                    );
                }
                cands.sort_unstable();
                cands.dedup();
                if cands.is_empty() {
                    continue;
                }
                sc.feats.clear();
                sc.feats.extend(cands.iter().map(|&l| local[l]));
                sc.zg.clear();
                sc.zg.extend(members.iter().map(|&i| z[i]));
                let tests = Tests {
                    gate: g_d,
                    chi2: &chi2,
                    stop,
                };
                let h = self.search(frame, &sc.feats, &sc.zg, &tests, &mut sc.group, &mut diag.work)?;
                diag.search_stopped |= h.stopped;
                for (k, p) in h.pairs.iter().enumerate() {
                    if let Some(j) = *p {
                        sc.used[cands[j]] = true;
                        pairs[members[k]] = Some(sc.feats[j]);
                    }
                }
                diag.nodes += h.nodes;
                diag.joint_nis += h.joint_nis;
                diag.pairings += h.pairings();
            }
        }

        // 5. Decisions.
        let decisions = pairs
            .iter()
            .zip(&diag.individual_nis)
            .map(|(p, &nis)| match *p {
                Some(f) => Decision::Matched(f),
                None if self.variant.augmented_threshold => unpaired_decision(nis, g_d, g_a),
                None => Decision::New,
            })
            .collect();
        Ok(Association { decisions, diag })
    }
}

/// The trivial grouping: all measurements in one group.
fn one_group(m: usize) -> optics::Grouping {
    optics::Grouping {
        groups: vec![(0..m).collect()],
        has_noise_group: false,
        eps: 0.0,
        order: (0..m).collect(),
        reachability: vec![f64::INFINITY; m],
        core_distance: vec![f64::INFINITY; m],
        k_distance: vec![f64::INFINITY; m],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variant_names_round_trip() {
        for name in super::super::METHOD_NAMES
            .iter()
            .filter(|n| n.starts_with("ocdjcbb"))
        {
            let v = Variant::from_name(name).unwrap_or_else(|| panic!("{name}"));
            assert_eq!(v.name(), *name);
            assert_eq!(Ocdjcbb::new(AssocConfig::default(), v).name(), *name);
        }
        let odd = Variant {
            grouping: false,
            local_region: false,
            ..FULL
        };
        assert_eq!(odd.name(), "ocdjcbb-custom");
        assert!(Variant::from_name("ocdjcbb-x").is_none());
    }

    #[test]
    fn unpaired_rule() {
        let (gd, ga) = (9.21, 25.0);
        assert_eq!(unpaired_decision(f64::INFINITY, gd, ga), Decision::New);
        assert_eq!(unpaired_decision(30.0, gd, ga), Decision::New);
        assert_eq!(unpaired_decision(25.0, gd, ga), Decision::Rejected);
        assert_eq!(unpaired_decision(12.0, gd, ga), Decision::Rejected);
        assert_eq!(unpaired_decision(3.0, gd, ga), Decision::Rejected);
        // G_a below G_d: New needs both.
        assert_eq!(unpaired_decision(8.0, gd, 5.0), Decision::Rejected);
    }

    #[test]
    fn config_round_trips_and_rejects_unknown_fields() {
        let cfg = OcdjcbbConfig::default();
        let s = toml::to_string(&cfg).unwrap_or_else(|e| panic!("{e}"));
        let back: OcdjcbbConfig = toml::from_str(&s).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, cfg);
        let partial: OcdjcbbConfig =
            toml::from_str("compensation_distance = 2.0\n[augmented_threshold]\nconfidence = 0.999\n")
                .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(partial.compensation_distance, 2.0);
        assert!((partial.augmented_threshold.nis() - 13.8155).abs() < 1e-3);
        assert!(toml::from_str::<OcdjcbbConfig>("compensaton_distance = 2.0").is_err());
        let bad = OcdjcbbConfig {
            compensation_distance: -1.0,
            ..OcdjcbbConfig::default()
        };
        assert!(bad.validate().is_err());
        assert!(OcdjcbbConfig::default().validate().is_ok());
    }
}
