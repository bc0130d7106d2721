//! Why one frame's association went the way it did: the local region, the groups, each
//! measurement's candidates and the reason for its decision, as plain numbers (what
//! `vpslam frame` draws and prints with `--json`).
//!
//! The explanation is rebuilt beside the association with the same public pieces the
//! associators are made of, never inside them (their hot paths are untouched):
//!
//! - **OCDJCBB and its variants** ([`super::ocdjcbb`]): the local region of Eq. 7
//!   ([`Ocdjcbb::local_features`], with the variant's rear margin); the individual table
//!   of every measurement against every local feature with the variant's per-feature
//!   model ([`Ocdjcbb::predictions`]: the central-difference transform with `L = 5`, or
//!   the EKF for `ocdjcbb-ekf`), the gate `G_d` and the smallest NIS `m_i` of Section 3.4;
//!   the OPTICS groups ([`optics::group`] on [`optics::sensor_points`]) and the order they
//!   are searched in ([`ocdjcbb::search_order`]). An unpaired measurement is then
//!   explained by the rule of step 5 of [`super::ocdjcbb`]: **new** when `m_i > G_a`;
//!   rejected as **noise** when `G_d < m_i ≤ G_a`; when `m_i ≤ G_d` it had individually
//!   compatible local features, and it was **lost to an earlier group** when every one of
//!   them had been paired by a group searched before its own (the feature is no longer a
//!   candidate of its group), else **lost in the joint test** of its own group (its
//!   group's best jointly compatible hypothesis leaves it unpaired, or pairs its features
//!   with other measurements of the group).
//! - **The baselines** (ICNN, SCNN, JCBB): the whole map with the EKF model, one group;
//!   an unpaired measurement is **new** (with no individually compatible feature), **new
//!   though compatible** (left unpaired by the joint search: a likely duplicate landmark),
//!   or rejected **below `baseline_new_nis`** when that is set.
//!
//! The reasons are checked against the association's decisions: an answer the rule cannot
//! explain (another method's, or a changed configuration's) is an error, not a guess.
//!
//! Indices are 0-based: measurement `i` of the frame (as in `decisions.csv`), feature `j`
//! in state order, group `g` in the grouping's order (clusters, then the noise group).

use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use super::gating;
use super::linear::EkfModel;
use super::ocdjcbb::{self, Ocdjcbb, Variant};
use super::optics::{self, Grouping};
use super::problem::DecisionKind;
use super::region;
use super::{AssocConfig, AssocError, Association, Decision, Frame, JointModel};
use crate::model::RangeBearing;

/// One frame explained.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Explanation {
    /// The method (as given to `--assoc`, lower case).
    pub method: String,
    /// The predicted sensor pose `[x, y, φ]` the association ran at.
    pub pose: [f64; 3],
    /// Its 3×3 covariance (rows of `P`'s pose block).
    pub pose_covariance: [[f64; 3]; 3],
    /// The sensor range r (`sensor.max_range`, m; `None`: unlimited).
    pub sensor_range: Option<f64>,
    /// The local association region (OCDJCBB with the region; `None`: the whole map).
    pub region: Option<Region>,
    /// `G_d = χ²(2, individual_confidence)`, the individual gate.
    pub gate: f64,
    /// `G_a`, the augmented threshold (OCDJCBB with it switched on).
    pub augmented_threshold: Option<f64>,
    /// The baselines' `baseline_new_nis`, when set.
    pub baseline_new_nis: Option<f64>,
    /// ε of the OPTICS grouping (m; OCDJCBB with grouping, when groups were formed).
    pub grouping_eps: Option<f64>,
    /// Map features the association considered.
    pub local_features: usize,
    /// Interpretation-tree nodes tested, pairings, joint NIS (sum over groups), and
    /// whether a time limit or node cap stopped a search (the association's diagnostics).
    pub nodes: u64,
    pub pairings: usize,
    pub joint_nis: f64,
    pub search_stopped: bool,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    /// The groups searched separately, in the grouping's order.
    pub groups: Vec<Group>,
    pub measurements: Vec<Measurement>,
    /// Every map feature of the state, in state order.
    pub features: Vec<Feature>,
}

/// The local region of Eq. 7: the disc of radius `r + d` about the sensor, cut by the line
/// `rear_margin` behind it (0: the open half disc ahead, as in the paper).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Region {
    /// Sensor range r (m).
    pub r: f64,
    /// Compensation distance d (m).
    pub d: f64,
    /// `r + d` (m).
    pub radius: f64,
    pub rear_margin: f64,
    /// The sensor position and heading φ the region is drawn about.
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

impl Region {
    /// Whether `(x, y)` lies in the region (the test the association uses).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (s, c) = self.heading.sin_cos();
        region::in_region(
            &Vector3::new(self.x, self.y, self.heading),
            c,
            s,
            self.radius,
            self.rear_margin,
            &Vector2::new(x, y),
        )
    }

    /// The region's boundary as a closed polygon of about `n` points: the arc of the
    /// circle on the near side of the cut, closed by the cut's chord (the whole circle
    /// when the margin reaches past it).
    pub fn outline(&self, n: usize) -> Vec<(f64, f64)> {
        let n = n.max(8);
        // The arc spans ±α about the heading, cos α = −margin / radius.
        let alpha = if self.rear_margin >= self.radius {
            std::f64::consts::PI
        } else {
            (-self.rear_margin / self.radius).clamp(-1.0, 1.0).acos()
        };
        let mut pts: Vec<(f64, f64)> = (0..=n)
            .map(|k| {
                let a = self.heading - alpha + 2.0 * alpha * k as f64 / n as f64;
                (self.x + self.radius * a.cos(), self.y + self.radius * a.sin())
            })
            .collect();
        if let Some(&first) = pts.first() {
            pts.push(first);
        }
        pts
    }
}

/// A group of measurements searched on its own (OCDJCBB), or the whole frame (baselines,
/// `ocdjcbb-nogroup`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Group {
    pub index: usize,
    /// Measurement indices, ascending.
    pub members: Vec<usize>,
    /// The noise group of Table I (points neither core nor near a core point).
    pub noise: bool,
    /// Position in the search order (0 first): clusters by decreasing size, noise last.
    pub search_rank: usize,
    /// The features offered to its joint search: its members' individually compatible
    /// features not paired by an earlier group.
    pub candidates: Vec<usize>,
    /// Pairings it made.
    pub pairings: usize,
}

/// What became of one measurement, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Measurement {
    pub index: usize,
    pub range: f64,
    pub bearing: f64,
    /// Its position projected from the predicted pose (the inverse observation model).
    pub x: f64,
    pub y: f64,
    /// Its group (`None` when no groups were formed: no local features).
    pub group: Option<usize>,
    pub decision: DecisionKind,
    /// The feature it was paired with, and that feature's landmark id.
    pub feature: Option<usize>,
    pub landmark: Option<u64>,
    /// Its individual NIS with that feature.
    pub nis: Option<f64>,
    /// Its smallest individual NIS over the features considered (`None`: none), and the
    /// feature that has it.
    pub min_nis: Option<f64>,
    pub nearest: Option<usize>,
    /// Its individually compatible features (NIS ≤ `G_d`), by increasing NIS.
    pub candidates: Vec<Candidate>,
    pub reason: Reason,
}

/// An individually compatible feature of a measurement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Candidate {
    pub feature: usize,
    pub nis: f64,
    /// The measurement of an earlier group that was paired with this feature before the
    /// measurement's own group was searched (OCDJCBB; `None`: still free then).
    pub taken_earlier_by: Option<usize>,
}

/// Why a measurement got its decision (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Paired in its group's jointly compatible hypothesis.
    Matched,
    /// New: farther than the threshold from every feature considered (OCDJCBB: `m > G_a`;
    /// the baselines and `ocdjcbb-noaug`: no individually compatible feature).
    New,
    /// New although individually compatible with a feature: left unpaired by the joint
    /// search (the baselines, `ocdjcbb-noaug`).
    NewThoughCompatible,
    /// Rejected as noise: `G_d < m ≤ G_a` (OCDJCBB).
    Noise,
    /// Rejected: `m ≤ G_d`, a compatible feature was still free, but its group's joint
    /// test left the measurement unpaired (OCDJCBB).
    LostInJointTest,
    /// Rejected: `m ≤ G_d`, but every compatible feature had been paired by an earlier
    /// group (OCDJCBB).
    LostToEarlierGroup,
    /// Rejected: smallest NIS below `baseline_new_nis` (the baselines).
    BelowBaselineNis,
}

/// One map feature.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Feature {
    pub index: usize,
    /// Its id in `map.csv` and `decisions.csv`, when known.
    pub landmark: Option<u64>,
    pub x: f64,
    pub y: f64,
    /// `[σxx, σxy, σyy]` of its position.
    pub covariance: [f64; 3],
    /// Considered by the association (inside the local region; every feature without it).
    pub local: bool,
    /// The measurement paired with it in this frame.
    pub matched_by: Option<usize>,
}

/// Runs method `method` (any name of [`super::METHOD_NAMES`]) with `cfg` on `frame` and explains
/// the answer. `ids`: the landmark id of each feature in state order, when known.
pub fn explain(
    frame: &Frame<'_>,
    method: &str,
    cfg: &AssocConfig,
    ids: Option<&[u64]>,
) -> Result<Explanation, AssocError> {
    let a = super::build(method, cfg)?.associate(frame)?;
    explain_answer(frame, method, cfg, &a, ids)
}

/// Explains `association`, the answer of `method` with `cfg` on `frame` (e.g. the one a
/// replay recorded). An answer the method's rules cannot give is an error.
pub fn explain_answer(
    frame: &Frame<'_>,
    method: &str,
    cfg: &AssocConfig,
    association: &Association,
    ids: Option<&[u64]>,
) -> Result<Explanation, AssocError> {
    frame.check_shape()?;
    let name = method.trim().to_ascii_lowercase();
    let n = frame.n_features();
    let m = frame.z.len();
    if let Some(ids) = ids {
        if ids.len() != n {
            return Err(AssocError::Invalid(format!(
                "{} landmark ids for {n} map features",
                ids.len()
            )));
        }
    }
    if association.decisions.len() != m {
        return Err(AssocError::Invalid(format!(
            "{} decisions for {m} measurements",
            association.decisions.len()
        )));
    }
    let mut matched_by = vec![None; n];
    for (i, d) in association.decisions.iter().enumerate() {
        if let Decision::Matched(j) = *d {
            if j >= n {
                return Err(AssocError::Invalid(format!(
                    "measurement {i} matched to feature {j}, but the map has {n} features"
                )));
            }
            if matched_by[j].replace(i).is_some() {
                return Err(AssocError::Invalid(format!("feature {j} is matched twice")));
            }
        }
    }
    let x = &frame.x;
    let pose = Vector3::new(x[0], x[1], x[2]);
    let mut ex = Explanation {
        method: name.clone(),
        pose: [x[0], x[1], x[2]],
        pose_covariance: [0, 1, 2].map(|r| [0, 1, 2].map(|c| frame.P[(r, c)])),
        sensor_range: Some(frame.sensor.max_range).filter(|r| r.is_finite()),
        region: None,
        gate: gating::chi2_quantile(cfg.individual_confidence, 2),
        augmented_threshold: None,
        baseline_new_nis: None,
        grouping_eps: None,
        local_features: association.diag.local_features,
        nodes: association.diag.nodes,
        pairings: association.diag.pairings,
        joint_nis: association.diag.joint_nis,
        search_stopped: association.diag.search_stopped,
        matched: 0,
        new: 0,
        rejected: 0,
        groups: Vec::new(),
        measurements: Vec::with_capacity(m),
        features: (0..n)
            .map(|j| {
                let k = 3 + 2 * j;
                Feature {
                    index: j,
                    landmark: ids.map(|ids| ids[j]),
                    x: x[k],
                    y: x[k + 1],
                    covariance: [frame.P[(k, k)], frame.P[(k, k + 1)], frame.P[(k + 1, k + 1)]],
                    local: false,
                    matched_by: matched_by[j],
                }
            })
            .collect(),
    };
    for (i, zi) in frame.z.iter().enumerate() {
        let p = frame.sensor.inverse(&pose, zi);
        let (decision, feature) = match association.decisions[i] {
            Decision::Matched(j) => (DecisionKind::Matched, Some(j)),
            Decision::New => (DecisionKind::New, None),
            Decision::Rejected => (DecisionKind::Rejected, None),
        };
        ex.measurements.push(Measurement {
            index: i,
            range: zi.x,
            bearing: zi.y,
            x: p.x,
            y: p.y,
            group: None,
            decision,
            feature,
            landmark: feature.and_then(|j| ex.features[j].landmark),
            nis: None,
            min_nis: None,
            nearest: None,
            candidates: Vec::new(),
            reason: Reason::Matched,
        });
    }
    match Variant::from_name(&name) {
        Some(v) => explain_ocdjcbb(frame, &Ocdjcbb::new(cfg.clone(), v), association, &mut ex)?,
        None if matches!(name.as_str(), "icnn" | "scnn" | "jcbb" | "jcbb-lr" | "gnn-lr") => {
            explain_baseline(frame, cfg, association, &mut ex)?
        }
        None => return Err(AssocError::UnknownMethod(method.to_string())),
    }
    for me in &ex.measurements {
        match me.decision {
            DecisionKind::Matched => ex.matched += 1,
            DecisionKind::New => ex.new += 1,
            DecisionKind::Rejected => ex.rejected += 1,
        }
    }
    Ok(ex)
}

/// The smallest NIS and its feature, and the compatible features with their NIS.
type Scanned = (Option<(f64, usize)>, Vec<(usize, f64)>);

/// The NIS table of measurement `z` against `count` features: `nis(l)` for local index `l`.
/// Returns the smallest value and where it is (first on ties), and the compatible ones.
fn scan(
    count: usize,
    gate: f64,
    mut nis: impl FnMut(usize) -> Result<f64, AssocError>,
) -> Result<Scanned, AssocError> {
    let mut best: Option<(f64, usize)> = None;
    let mut compat = Vec::new();
    for l in 0..count {
        let d = nis(l)?;
        if best.is_none_or(|(b, _)| d < b) {
            best = Some((d, l));
        }
        if d <= gate {
            compat.push((l, d));
        }
    }
    compat.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    Ok((best, compat))
}

fn inconsistent(i: usize, what: &str) -> AssocError {
    AssocError::Invalid(format!(
        "measurement {i}: the answer cannot come from this method and configuration ({what})"
    ))
}

fn explain_ocdjcbb(
    frame: &Frame<'_>,
    assoc: &Ocdjcbb,
    association: &Association,
    ex: &mut Explanation,
) -> Result<(), AssocError> {
    let v = assoc.variant;
    let ocfg = &assoc.cfg.ocdjcbb;
    ex.gate = assoc.gate();
    ex.augmented_threshold = v.augmented_threshold.then_some(assoc.augmented_threshold());
    if v.local_region {
        ex.region = Some(Region {
            r: frame.sensor.max_range,
            d: ocfg.compensation_distance,
            radius: frame.sensor.max_range + ocfg.compensation_distance,
            rear_margin: assoc.rear_margin(),
            x: ex.pose[0],
            y: ex.pose[1],
            heading: ex.pose[2],
        });
    }
    let tables = LocalTables::of(frame, assoc, association, ex)?;
    let searched = search_groups(frame, assoc, association, &tables, ex)?;
    ocdjcbb_reasons(assoc, association, &searched, ex)
}

/// What OCDJCBB associated a frame with: the local features and each measurement's
/// individually compatible ones.
struct LocalTables {
    /// The local features (local index → feature).
    local: Vec<usize>,
    /// Feature → local index.
    local_of: Vec<Option<usize>>,
    /// Per measurement: compatible local features (local index, NIS), by increasing NIS.
    compat: Vec<Vec<(usize, f64)>>,
}

impl LocalTables {
    /// The local features of `frame` (marked local in `ex`) and the individual NIS table
    /// with the variant's model: each measurement's smallest NIS, nearest feature, NIS
    /// with its paired feature and compatible features. Errors: a pairing outside the
    /// local region.
    fn of(
        frame: &Frame<'_>,
        assoc: &Ocdjcbb,
        association: &Association,
        ex: &mut Explanation,
    ) -> Result<LocalTables, AssocError> {
        let z = frame.z;
        let m = z.len();
        let local = assoc.local_features(frame);
        let mut local_of = vec![None; frame.n_features()];
        for (l, &j) in local.iter().enumerate() {
            local_of[j] = Some(l);
            ex.features[j].local = true;
        }
        for (i, d) in association.decisions.iter().enumerate() {
            if let Decision::Matched(j) = *d {
                if local_of[j].is_none() {
                    return Err(inconsistent(
                        i,
                        &format!("feature {j} is not in the local region"),
                    ));
                }
            }
        }
        let searched = m > 0 && !local.is_empty();
        let ind = if searched {
            assoc.predictions(frame, &local)?
        } else {
            Vec::new()
        };
        let g_d = assoc.gate();
        let mut compat: Vec<Vec<(usize, f64)>> = Vec::with_capacity(m);
        for (i, zi) in z.iter().enumerate() {
            let (best, c) = scan(ind.len(), g_d, |l| {
                let (zhat, S) = &ind[l];
                gating::nis2(&RangeBearing::innovation(zi, zhat), S)
            })?;
            let me = &mut ex.measurements[i];
            me.min_nis = best.map(|b| b.0);
            me.nearest = best.map(|b| local[b.1]);
            if let Some(j) = me.feature {
                me.nis = local_of[j].and_then(|l| {
                    let (zhat, S) = &ind[l];
                    gating::nis2(&RangeBearing::innovation(zi, zhat), S).ok()
                });
            }
            compat.push(c);
        }
        Ok(LocalTables {
            local,
            local_of,
            compat,
        })
    }
}

/// Where the group searches left each measurement.
struct Searched {
    /// Its group.
    group_of: Vec<Option<usize>>,
    /// Every compatible feature of it had been paired by a group searched before its own.
    lost_earlier: Vec<bool>,
}

/// The groups of the frame (OPTICS, or the whole frame without grouping) into `ex`,
/// replayed in search order: each group's candidates (its members' compatible features
/// not yet paired), its pairings, and its members' candidates with who took them
/// earlier. Nothing is searched without measurements or local features. Errors: a
/// feature paired by two groups.
fn search_groups(
    frame: &Frame<'_>,
    assoc: &Ocdjcbb,
    association: &Association,
    t: &LocalTables,
    ex: &mut Explanation,
) -> Result<Searched, AssocError> {
    let m = frame.z.len();
    let (local, local_of, compat) = (&t.local, &t.local_of, &t.compat);
    let mut s = Searched {
        group_of: vec![None; m],
        lost_earlier: vec![false; m],
    };
    if m == 0 || local.is_empty() {
        return Ok(s);
    }
    // `taken[l]`: the measurement that paired local feature l.
    let mut taken: Vec<Option<usize>> = vec![None; local.len()];
    let grouping = frame_grouping(frame, assoc, ex);
    let mut order = Vec::new();
    ocdjcbb::search_order(&grouping, &mut order);
    ex.groups = group_entries(&grouping, &order);
    for &g in &order {
        let members = &grouping.groups[g];
        let mut cands: Vec<usize> = Vec::new();
        for &i in members {
            s.group_of[i] = Some(g);
            let c = &compat[i];
            for &(l, _) in c {
                if taken[l].is_none() {
                    cands.push(local[l]);
                }
            }
            s.lost_earlier[i] = !c.is_empty() && c.iter().all(|&(l, _)| taken[l].is_some());
            ex.measurements[i].candidates = c
                .iter()
                .map(|&(l, nis)| Candidate {
                    feature: local[l],
                    nis,
                    taken_earlier_by: taken[l],
                })
                .collect();
        }
        cands.sort_unstable();
        cands.dedup();
        let mut pairings = 0;
        for &i in members {
            if let Decision::Matched(j) = association.decisions[i] {
                if let Some(l) = local_of[j] {
                    if taken[l].is_some() {
                        return Err(inconsistent(
                            i,
                            &format!("feature {j} was paired by an earlier group"),
                        ));
                    }
                    taken[l] = Some(i);
                }
                pairings += 1;
            }
        }
        ex.groups[g].candidates = cands;
        ex.groups[g].pairings = pairings;
    }
    Ok(s)
}

/// The groups OCDJCBB searches the frame's measurements in: OPTICS's (its ε noted in
/// `ex`), or the whole frame as one without grouping.
fn frame_grouping(frame: &Frame<'_>, assoc: &Ocdjcbb, ex: &mut Explanation) -> Grouping {
    if assoc.variant.grouping {
        let g = optics::group(
            &optics::sensor_points(frame.z, frame.sensor.convention),
            &assoc.cfg.ocdjcbb.grouping,
        );
        ex.grouping_eps = Some(g.eps);
        g
    } else {
        Grouping {
            groups: vec![(0..frame.z.len()).collect()],
            ..Grouping::default()
        }
    }
}

/// The explanation's entries of the groups of `grouping`, searched in `order`, before
/// their search.
fn group_entries(grouping: &Grouping, order: &[usize]) -> Vec<Group> {
    let clusters = grouping.groups.len() - usize::from(grouping.has_noise_group);
    grouping
        .groups
        .iter()
        .enumerate()
        .map(|(g, members)| Group {
            index: g,
            members: members.clone(),
            noise: g >= clusters,
            search_rank: order.iter().position(|&o| o == g).unwrap_or(g),
            candidates: Vec::new(),
            pairings: 0,
        })
        .collect()
}

/// Each measurement's group and the reason for its decision by step 5's rule (see the
/// module docs). Errors: a decision the rule cannot give.
fn ocdjcbb_reasons(
    assoc: &Ocdjcbb,
    association: &Association,
    s: &Searched,
    ex: &mut Explanation,
) -> Result<(), AssocError> {
    let augmented = assoc.variant.augmented_threshold;
    let (g_d, g_a) = (assoc.gate(), assoc.augmented_threshold());
    for (i, me) in ex.measurements.iter_mut().enumerate() {
        me.group = s.group_of[i];
        let min = me.min_nis.unwrap_or(f64::INFINITY);
        me.reason = match association.decisions[i] {
            Decision::Matched(_) => Reason::Matched,
            Decision::New if !augmented => {
                if me.candidates.is_empty() {
                    Reason::New
                } else {
                    Reason::NewThoughCompatible
                }
            }
            Decision::New if min > g_a && min > g_d => Reason::New,
            Decision::New => return Err(inconsistent(i, "new, but its smallest NIS is not above G_a")),
            Decision::Rejected if !augmented => {
                return Err(inconsistent(i, "rejected without the augmented threshold"))
            }
            Decision::Rejected if min > g_d && min <= g_a => Reason::Noise,
            Decision::Rejected if min <= g_d && s.lost_earlier[i] => Reason::LostToEarlierGroup,
            Decision::Rejected if min <= g_d => Reason::LostInJointTest,
            Decision::Rejected => return Err(inconsistent(i, "rejected, but its smallest NIS is above G_a")),
        };
    }
    Ok(())
}

fn explain_baseline(
    frame: &Frame<'_>,
    cfg: &AssocConfig,
    association: &Association,
    ex: &mut Explanation,
) -> Result<(), AssocError> {
    let g_d = ex.gate;
    ex.baseline_new_nis = cfg.baseline_new_nis;
    let model = EkfModel::all(frame)?;
    let n = model.len();
    for f in ex.features.iter_mut() {
        f.local = true;
    }
    let m = frame.z.len();
    // One group, the whole frame (as the diagnostics count it, measurements or not).
    ex.groups.push(Group {
        index: 0,
        members: (0..m).collect(),
        noise: false,
        search_rank: 0,
        candidates: Vec::new(),
        pairings: 0,
    });
    let mut all_cands = Vec::new();
    for (i, zi) in frame.z.iter().enumerate() {
        let nis = |j: usize| gating::nis2(&model.innovation(zi, j), &model.s_block(j, j));
        let (best, c) = scan(n, g_d, nis)?;
        let me = &mut ex.measurements[i];
        me.group = Some(0);
        me.min_nis = best.map(|b| b.0);
        me.nearest = best.map(|b| model.feature(b.1));
        me.nis = me.feature.and_then(|j| nis(j).ok());
        me.candidates = c
            .iter()
            .map(|&(j, nis)| Candidate {
                feature: model.feature(j),
                nis,
                taken_earlier_by: None,
            })
            .collect();
        all_cands.extend(me.candidates.iter().map(|c| c.feature));
        let min = me.min_nis.unwrap_or(f64::INFINITY);
        let below = cfg.baseline_new_nis.is_some_and(|g| min < g);
        me.reason = match association.decisions[i] {
            Decision::Matched(_) => Reason::Matched,
            Decision::New if below => {
                return Err(inconsistent(i, "new, but its NIS is below baseline_new_nis"))
            }
            Decision::New if me.candidates.is_empty() => Reason::New,
            Decision::New => Reason::NewThoughCompatible,
            Decision::Rejected if below => Reason::BelowBaselineNis,
            Decision::Rejected => return Err(inconsistent(i, "rejected, but not below baseline_new_nis")),
        };
    }
    if let Some(g) = ex.groups.first_mut() {
        all_cands.sort_unstable();
        all_cands.dedup();
        g.candidates = all_cands;
        g.pairings = association
            .decisions
            .iter()
            .filter(|d| matches!(d, Decision::Matched(_)))
            .count();
    }
    Ok(())
}

impl Explanation {
    /// How feature `j` is named: `L<id>` with its landmark id (as in `map.csv`), else
    /// `f<j>` (its index in the state).
    pub fn feature_label(&self, j: usize) -> String {
        match self.features.get(j).and_then(|f| f.landmark) {
            Some(id) => format!("L{id}"),
            None => format!("f{j}"),
        }
    }

    /// The group's name: `g<index>`, `noise` for the noise group.
    pub fn group_label(&self, g: usize) -> String {
        match self.groups.get(g) {
            Some(gr) if gr.noise => "noise".to_string(),
            _ => format!("g{g}"),
        }
    }

    /// One line on what became of measurement `i` and why, with the numbers.
    pub fn describe(&self, i: usize) -> String {
        let Some(me) = self.measurements.get(i) else {
            return String::new();
        };
        let nearest = || match (me.nearest, me.min_nis) {
            (Some(j), Some(d)) => format!("NIS {} to {}", num(d), self.feature_label(j)),
            _ => "no feature considered".to_string(),
        };
        let first = me.candidates.first();
        let cand = || match first {
            Some(c) => format!("{} (NIS {})", self.feature_label(c.feature), num(c.nis)),
            None => "–".to_string(),
        };
        let g_a = self.augmented_threshold.unwrap_or(f64::NAN);
        match me.reason {
            Reason::Matched => match (me.feature, me.nis) {
                (Some(j), Some(d)) => format!("matched {} (NIS {})", self.feature_label(j), num(d)),
                (Some(j), None) => format!("matched {}", self.feature_label(j)),
                _ => "matched".to_string(),
            },
            Reason::New if self.augmented_threshold.is_some() => match me.min_nis {
                Some(_) => format!("new: {} > G_a {}", nearest(), num(g_a)),
                None => "new: no local feature".to_string(),
            },
            Reason::New => match me.min_nis {
                Some(_) => format!("new: nothing within G_d {} ({})", num(self.gate), nearest()),
                None => "new: no feature to test".to_string(),
            },
            Reason::NewThoughCompatible => {
                format!(
                    "new, though compatible with {}: left unpaired by the joint search",
                    cand()
                )
            }
            Reason::Noise => format!(
                "rejected as noise: G_d {} < {} ≤ G_a {}",
                num(self.gate),
                nearest(),
                num(g_a)
            ),
            Reason::LostInJointTest => format!(
                "rejected: compatible with {}, lost in the joint test of {}",
                cand(),
                match me.group {
                    Some(g) if self.groups.get(g).is_some_and(|gr| gr.noise) => "the noise group".to_string(),
                    Some(g) => self.group_label(g),
                    None => "its group".to_string(),
                }
            ),
            Reason::LostToEarlierGroup => {
                let by: Vec<String> = me
                    .candidates
                    .iter()
                    .filter_map(|c| {
                        c.taken_earlier_by.map(|k| {
                            let g = self.measurements[k]
                                .group
                                .map_or_else(String::new, |g| format!(" of {}", self.group_label(g)));
                            format!("{} to m{k}{g}", self.feature_label(c.feature))
                        })
                    })
                    .collect();
                format!(
                    "rejected: compatible, lost to an earlier group ({})",
                    by.join(", ")
                )
            }
            Reason::BelowBaselineNis => format!(
                "rejected: {} < baseline_new_nis {}",
                nearest(),
                num(self.baseline_new_nis.unwrap_or(f64::NAN))
            ),
        }
    }
}

/// A NIS or threshold for reading: about 3 significant digits.
fn num(v: f64) -> String {
    let a = v.abs();
    if !v.is_finite() || v == 0.0 {
        format!("{v}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else if a >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.1e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::linear::fixtures;
    use crate::assoc::METHOD_NAMES;

    #[test]
    fn region_outline_is_the_half_disc_or_more() {
        let r = Region {
            r: 30.0,
            d: 5.0,
            radius: 35.0,
            rear_margin: 0.0,
            x: 1.0,
            y: 2.0,
            heading: 0.3,
        };
        let pts = r.outline(64);
        // Every arc point at the radius, on or ahead of the line through the sensor.
        let (s, c) = r.heading.sin_cos();
        for &(px, py) in &pts {
            let (dx, dy) = (px - r.x, py - r.y);
            assert!((dx.hypot(dy) - 35.0).abs() < 1e-9);
            assert!(dx * c + dy * s > -1e-9);
        }
        assert_eq!(pts.first(), pts.last());
        // With a margin, the chord lies `margin` behind the sensor.
        let wide = Region {
            rear_margin: 5.0,
            ..r
        };
        let p0 = wide.outline(16)[0];
        assert!((((p0.0 - r.x) * c + (p0.1 - r.y) * s) + 5.0).abs() < 1e-9);
        assert!(wide.contains(r.x - 4.0 * c, r.y - 4.0 * s));
        assert!(!r.contains(r.x - 4.0 * c, r.y - 4.0 * s));
    }

    #[test]
    fn every_method_explains_its_own_answer_of_the_fixtures() {
        for o in [
            fixtures::ambiguous(),
            fixtures::competing(),
            fixtures::nothing_compatible(),
        ] {
            for &method in METHOD_NAMES {
                let cfg = AssocConfig::default();
                let ex = explain(&o.frame(), method, &cfg, None).unwrap_or_else(|e| panic!("{method}: {e}"));
                let a = crate::assoc::build(method, &cfg)
                    .and_then(|a| a.associate(&o.frame()))
                    .unwrap_or_else(|e| panic!("{method}: {e}"));
                assert_eq!(ex.measurements.len(), a.decisions.len());
                for (me, (d, nis)) in ex
                    .measurements
                    .iter()
                    .zip(a.decisions.iter().zip(&a.diag.individual_nis))
                {
                    assert_eq!(
                        me.feature,
                        if let Decision::Matched(j) = d {
                            Some(*j)
                        } else {
                            None
                        }
                    );
                    // The smallest NIS is the association's own (∞ ↔ none).
                    assert_eq!(me.min_nis.unwrap_or(f64::INFINITY), *nis, "{method}");
                    assert!(!ex.describe(me.index).is_empty());
                }
            }
        }
    }

    #[test]
    fn an_answer_the_rules_cannot_give_is_an_error() {
        let o = fixtures::nothing_compatible();
        let cfg = AssocConfig::default();
        let mut a = crate::assoc::build("jcbb", &cfg)
            .and_then(|a| a.associate(&o.frame()))
            .expect("solves");
        a.decisions[0] = Decision::Rejected;
        assert!(explain_answer(&o.frame(), "jcbb", &cfg, &a, None).is_err());
        assert!(explain_answer(&o.frame(), "nope", &cfg, &a, None).is_err());
        a.decisions.pop();
        assert!(explain_answer(&o.frame(), "jcbb", &cfg, &a, None).is_err());
    }
}
