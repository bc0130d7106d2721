//! Joint compatibility branch and bound (Neira & Tardós 2001, "Data association in
//! stochastic mapping using the joint compatibility test", IEEE T-RA 17(6)).
//!
//! The interpretation tree is searched depth first over the measurements in order. At
//! measurement `i` each individually compatible feature (ascending individual NIS) not yet
//! used is tried; a node is kept only if the extended hypothesis is jointly compatible,
//! `D = νᵀ S⁻¹ ν ≤ χ²(2k, joint confidence)` (Eq. 3 of the OCDJCBB paper). The null
//! branch (measurement `i` unpaired) is explored last. `D` is extended incrementally with
//! [`JointNis`] (O(k²) per node, less where the node's pairing is met again under the same
//! first pairings: [`JointNis::push_keyed`]).

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::gating::{self, CachedQuantile, Chi2Table, Compat};
use super::linear::{EkfModel, JointNis};
use super::{
    AssocConfig, AssocError, Association, Associator, Decision, Diagnostics, Frame, JointModel, Never, Stop,
    Work,
};

/// The best hypothesis of a branch-and-bound search.
#[derive(Clone, Debug, PartialEq)]
pub struct Hypothesis {
    /// Per measurement, the local feature index in the model it is paired with.
    pub pairs: Vec<Option<usize>>,
    /// Joint NIS of the pairings (0 when there is none).
    pub joint_nis: f64,
    /// Interpretation-tree nodes tested for joint compatibility (joint-NIS extensions).
    pub nodes: u64,
    /// Interpretation-tree nodes visited: those tested (`nodes`) and the "unpaired"
    /// branches explored.
    pub tree_nodes: u64,
    /// The search stopped early (node cap or [`Stop`]): the best hypothesis found so far.
    pub stopped: bool,
}

impl Hypothesis {
    pub fn pairings(&self) -> usize {
        self.pairs.iter().filter(|p| p.is_some()).count()
    }
}

/// Branch and bound over the measurements of `z` with the individually compatible
/// candidates of `compat`: the hypothesis with the most jointly compatible pairings
/// (`D ≤ chi2.get(2k)`), ties broken by lowest joint NIS.
///
/// As in Neira & Tardós, the search space is the interpretation tree: every partial
/// hypothesis on the path (pairings added in measurement order) must itself be jointly
/// compatible. The bound: a branch is explored only if the pairings it already has plus the
/// number of later measurements with at least one candidate can beat the best hypothesis;
/// when that bound only *equals* the best number of pairings, the branch is still explored
/// if its joint NIS is below the best one (`D` never decreases down a branch), so the result
/// is the exact lowest-NIS hypothesis among those with the most pairings (classic JCBB, with a
/// strict `>` bound, may return a same-size hypothesis with a higher NIS).
///
/// `bound` says how "at most this many more pairings" is computed ([`Bound`]): both
/// bounds are exact upper bounds, so the answer is the same with either; the matching prunes
/// where measurements compete for the same features, and bounds the joint NIS of the
/// branches that tie on pairings (see [`Bound::Matching`]).
///
/// `nodes` counts joint-compatibility tests. With `max_nodes = Some(c)` the search stops
/// after `c` tests and returns the best hypothesis found so far; so it does when `stop`
/// (asked every [`STOP_CHECK_EVERY`] tests) says so. Errors when a block of `S`
/// makes the extended Cholesky factor non-positive-definite, or when `compat` does not
/// match `z` / `model`.
pub fn search(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    chi2: &Chi2Table,
    max_nodes: Option<u64>,
    bound: Bound,
) -> Result<Hypothesis, AssocError> {
    search_with(
        model,
        z,
        compat,
        chi2,
        Limits {
            max_nodes,
            bound,
            order: Order::Given,
        },
        &Never,
        &mut SearchScratch::default(),
    )
}

/// How the search bounds the pairings a branch can still add (`assoc.jcbb_bound`).
///
/// Both are upper bounds, so the search returns the same hypothesis with either (the
/// exact lowest-NIS one among those with the most pairings, the first in the tree's order
/// when two tie exactly); they differ in the nodes it tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Bound {
    /// Neira & Tardós's: the later measurements that have at least one candidate. It
    /// ignores that candidates are shared: eight measurements whose candidates are the same
    /// three features count eight.
    Count,
    /// A maximum bipartite matching between the later measurements and the candidate
    /// features not yet used on the branch (augmenting paths on the individually compatible
    /// graph, computed only where it can prune and only as far as it must), which is never
    /// larger than `count` and is the most pairings the individual gate allows. A branch
    /// that can at best tie the best on pairings is also bounded on its joint NIS: it must
    /// pair every *private* measurement (one candidate, which no other measurement has), so
    /// its end has at least the joint NIS of those pairings with its own, and it is pruned
    /// when that is above the best's.
    #[default]
    Matching,
}

/// The order in which the search takes the measurements (`assoc.jcbb_order`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Order {
    /// As given (the scan's order): Neira & Tardós's search.
    #[default]
    Given,
    /// Fewest individually compatible candidates first, ties by the smallest individual
    /// NIS, then the given order: the tree branches least near its root.
    FewestCandidates,
}

/// What limits one search: the node cap (`None`: exhaustive), the bound it prunes with
/// and the order of the measurements.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Limits {
    pub max_nodes: Option<u64>,
    pub bound: Bound,
    pub order: Order,
}

impl Limits {
    /// The limits `cfg` sets: `jcbb_max_nodes` and `jcbb_bound`.
    pub fn of(cfg: &AssocConfig) -> Limits {
        Limits {
            max_nodes: cfg.jcbb_max_nodes,
            bound: cfg.jcbb_bound,
            order: cfg.jcbb_order,
        }
    }
}

/// The search asks its [`Stop`] once every this many joint-compatibility tests (a test
/// costs well under a microsecond; asking may read a clock).
pub const STOP_CHECK_EVERY: u64 = 64;

/// Whether a search that has made `nodes` extensions must stop: the node cap is reached,
/// or `stop` (asked once every [`STOP_CHECK_EVERY`] extensions) says so.
pub(crate) fn out_of_limits(nodes: u64, max_nodes: u64, stop: &dyn Stop) -> bool {
    nodes >= max_nodes || (nodes % STOP_CHECK_EVERY == STOP_CHECK_EVERY - 1 && stop.stop())
}

/// Buffers of [`search_with`], reused from one search to the next.
#[derive(Clone, Debug, Default)]
pub struct SearchScratch {
    rem: Vec<usize>,
    thresholds: Vec<f64>,
    jn: Option<JointNis>,
    used: Vec<bool>,
    cur: Vec<Option<usize>>,
    matcher: Matcher,
    private: Vec<bool>,
    feature_rows: Vec<u32>,
    keys: Vec<usize>,
    blocks: BlockStore,
    forced: Option<JointNis>,
    /// With [`Order::FewestCandidates`]: search position → measurement, and the
    /// measurements and their candidates in that order.
    perm: Vec<usize>,
    z: Vec<Vector2<f64>>,
    compat: Compat,
}

/// [`search`] with reused buffers (only the returned hypothesis is allocated).
pub fn search_with(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    chi2: &Chi2Table,
    limits: Limits,
    stop: &dyn Stop,
    scratch: &mut SearchScratch,
) -> Result<Hypothesis, AssocError> {
    check_compat(model, z, compat)?;
    if limits.order == Order::FewestCandidates {
        let mut zp = std::mem::take(&mut scratch.z);
        let mut cp = std::mem::take(&mut scratch.compat);
        let mut perm = std::mem::take(&mut scratch.perm);
        perm.clear();
        perm.extend(0..z.len());
        let key = |i: usize| {
            (
                compat.candidates[i].len(),
                compat.candidates[i].first().map_or(f64::INFINITY, |c| c.nis),
            )
        };
        perm.sort_by(|&a, &b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.cmp(&kb.0).then(ka.1.total_cmp(&kb.1)).then(a.cmp(&b))
        });
        zp.clear();
        zp.extend(perm.iter().map(|&i| z[i]));
        cp.candidates.resize_with(z.len(), Vec::new);
        cp.candidates.truncate(z.len());
        for (row, &i) in cp.candidates.iter_mut().zip(&perm) {
            row.clear();
            row.extend_from_slice(&compat.candidates[i]);
        }
        cp.min_nis.clear();
        cp.min_nis.extend(perm.iter().map(|&i| compat.min_nis[i]));
        cp.tests = compat.tests;
        let given = Limits {
            order: Order::Given,
            ..limits
        };
        let r = search_with(model, &zp, &cp, chi2, given, stop, scratch);
        let r = r.map(|mut h| {
            let mut pairs = vec![None; z.len()];
            for (p, &i) in perm.iter().enumerate() {
                pairs[i] = h.pairs[p];
            }
            h.pairs = pairs;
            h
        });
        (scratch.z, scratch.compat, scratch.perm) = (zp, cp, perm);
        return r;
    }
    let cached = CachedBlocks::new(model, compat, std::mem::take(&mut scratch.blocks));
    let r = search_blocks(&cached, z, compat, chi2, limits, stop, scratch);
    scratch.blocks = cached.into_store();
    r
}

/// [`search_with`] over the model the search reads (its blocks cached), in the given order.
fn search_blocks(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    chi2: &Chi2Table,
    limits: Limits,
    stop: &dyn Stop,
    scratch: &mut SearchScratch,
) -> Result<Hypothesis, AssocError> {
    let m = z.len();
    let rem = &mut scratch.rem;
    rem.clear();
    rem.resize(m + 1, 0);
    for i in (0..m).rev() {
        rem[i] = rem[i + 1] + usize::from(!compat.candidates[i].is_empty());
    }
    scratch.thresholds.clear();
    scratch.thresholds.extend((0..=m).map(|k| chi2.get(2 * k)));
    // Each candidate pairing's key for `JointNis::push_keyed`: its position in the table.
    scratch.keys.clear();
    scratch.keys.extend(compat.candidates.iter().scan(0, |next, c| {
        let first = *next;
        *next += c.len();
        Some(first)
    }));
    let jn = match scratch.jn.take() {
        Some(mut jn) if jn.capacity() >= m => {
            jn.clear();
            jn
        }
        _ => JointNis::new(m),
    };
    scratch.used.clear();
    scratch.used.resize(model.len(), false);
    scratch.cur.clear();
    scratch.cur.resize(m, None);
    scratch.matcher.reset(model.len());
    let forced = forced_pairings(model, z, compat, limits.bound, scratch);
    let mut s = Search {
        model,
        z,
        compat,
        thresholds: &scratch.thresholds,
        rem: &scratch.rem,
        max_nodes: limits.max_nodes.unwrap_or(u64::MAX),
        bound: limits.bound,
        stop,
        jn,
        used: &mut scratch.used,
        cur: &mut scratch.cur,
        matcher: &mut scratch.matcher,
        private: &scratch.private,
        keys: &scratch.keys,
        forced,
        skipped_private: 0,
        best: vec![None; m],
        best_k: 0,
        best_d: 0.0,
        nodes: 0,
        tree_nodes: 0,
        stopped: false,
    };
    let r = s.descend(0);
    let (best, best_d, nodes, tree_nodes, stopped) =
        (s.best, s.best_d, s.nodes, s.tree_nodes + s.nodes, s.stopped);
    scratch.jn = Some(s.jn);
    scratch.forced = s.forced;
    r?;
    Ok(Hypothesis {
        pairs: best,
        joint_nis: best_d,
        nodes,
        tree_nodes,
        stopped,
    })
}

/// Buffers of [`CachedBlocks`], kept between searches.
#[derive(Clone, Debug, Default)]
struct BlockStore {
    /// Per local feature of the model: its index among the candidate features, or `NO_SLOT`.
    slot: Vec<u32>,
    /// `width²` blocks, row-major by slot pair, and the search that wrote each.
    blocks: Vec<Matrix2<f64>>,
    stamps: Vec<u32>,
    search: u32,
}

const NO_SLOT: u32 = u32::MAX;

/// The model as one search reads it: each off-diagonal block `S_jl` between two candidate
/// features is computed once, on first use, and then read from a table of the candidates
/// alone. The search reads the same block many times, and on a large map the model's
/// covariance is far bigger than the cache. The block kept is the model's own value, so
/// the search's arithmetic, and its answer, are the same to the bit.
struct CachedBlocks<'m> {
    model: &'m dyn JointModel,
    width: usize,
    store: std::cell::RefCell<BlockStore>,
}

impl<'m> CachedBlocks<'m> {
    fn new(model: &'m dyn JointModel, compat: &Compat, mut store: BlockStore) -> Self {
        store.slot.clear();
        store.slot.resize(model.len(), NO_SLOT);
        let mut width = 0u32;
        for c in compat.candidates.iter().flatten() {
            if store.slot[c.j] == NO_SLOT {
                store.slot[c.j] = width;
                width += 1;
            }
        }
        let width = width as usize;
        if store.stamps.len() < width * width {
            store.stamps.resize(width * width, 0);
            store.blocks.resize(width * width, Matrix2::zeros());
        }
        if store.search == u32::MAX {
            store.stamps.fill(0);
            store.search = 0;
        }
        store.search += 1;
        CachedBlocks {
            model,
            width,
            store: std::cell::RefCell::new(store),
        }
    }

    fn into_store(self) -> BlockStore {
        self.store.into_inner()
    }
}

impl JointModel for CachedBlocks<'_> {
    fn len(&self) -> usize {
        self.model.len()
    }
    fn feature(&self, j: usize) -> usize {
        self.model.feature(j)
    }
    fn zhat(&self, j: usize) -> Vector2<f64> {
        self.model.zhat(j)
    }
    fn s_block(&self, j: usize, l: usize) -> Matrix2<f64> {
        if j == l {
            return self.model.s_block(j, l);
        }
        let mut store = self.store.borrow_mut();
        let (a, b) = (store.slot[j], store.slot[l]);
        if a == NO_SLOT || b == NO_SLOT {
            return self.model.s_block(j, l);
        }
        let e = a as usize * self.width + b as usize;
        if store.stamps[e] != store.search {
            store.blocks[e] = self.model.s_block(j, l);
            store.stamps[e] = store.search;
        }
        store.blocks[e]
    }
    fn angular(&self) -> [bool; 2] {
        self.model.angular()
    }
    fn innovation(&self, z: &Vector2<f64>, j: usize) -> Vector2<f64> {
        self.model.innovation(z, j)
    }
}

/// Checks that `compat` was built for `z` against `model`.
pub(crate) fn check_compat(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
) -> Result<(), AssocError> {
    if compat.candidates.len() != z.len() {
        return Err(AssocError::Invalid(format!(
            "compatibility table has {} rows for {} measurements",
            compat.candidates.len(),
            z.len()
        )));
    }
    let n = model.len();
    if let Some(c) = compat.candidates.iter().flatten().find(|c| c.j >= n) {
        return Err(AssocError::Invalid(format!(
            "candidate feature {} out of range: the model has {n} features",
            c.j
        )));
    }
    Ok(())
}

/// Relative margin of [`Search::tie_pruned`]: a tie is pruned only when the bound passes
/// the best joint NIS by more than the rounding of two Cholesky extensions can explain.
const TIE_MARGIN: f64 = 1e-7;

/// Marks the private measurements of `compat` in `scratch.private` (one candidate, which no
/// other measurement has) and, with [`Bound::Matching`] and a measurement that is not
/// private, returns the joint NIS of their pairings, pushed in measurement order
/// ([`Search::forced`]); `None` when there is nothing to prune with or a pairing does not fit.
fn forced_pairings(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    bound: Bound,
    scratch: &mut SearchScratch,
) -> Option<JointNis> {
    let rows = &mut scratch.feature_rows;
    rows.clear();
    rows.resize(model.len(), 0);
    for c in compat.candidates.iter().flatten() {
        rows[c.j] = rows[c.j].saturating_add(1);
    }
    scratch.private.clear();
    scratch.private.extend(
        compat
            .candidates
            .iter()
            .map(|cands| cands.len() == 1 && rows[cands[0].j] == 1),
    );
    let branching = compat
        .candidates
        .iter()
        .zip(&scratch.private)
        .any(|(c, &p)| !c.is_empty() && !p);
    if bound != Bound::Matching || !branching {
        return None;
    }
    let mut f = match scratch.forced.take() {
        Some(mut f) if f.capacity() >= z.len() => {
            f.clear();
            f
        }
        _ => JointNis::new(z.len()),
    };
    for (i, cands) in compat.candidates.iter().enumerate() {
        if scratch.private[i] {
            let j = cands[0].j;
            f.push(model, &model.innovation(&z[i], j), j).ok()?;
        }
    }
    Some(f)
}

/// State of one search; every buffer is allocated once, before the search.
struct Search<'m> {
    model: &'m dyn JointModel,
    z: &'m [Vector2<f64>],
    compat: &'m Compat,
    /// `χ²(2k)` for k = 0..=m.
    thresholds: &'m [f64],
    /// `rem[i]`: measurements in `i..m` with at least one candidate.
    rem: &'m [usize],
    max_nodes: u64,
    bound: Bound,
    stop: &'m dyn Stop,
    jn: JointNis,
    used: &'m mut [bool],
    cur: &'m mut [Option<usize>],
    matcher: &'m mut Matcher,
    /// Per measurement: it has one candidate, and no other measurement has that feature
    /// as a candidate ([`forced_pairings`]).
    private: &'m [bool],
    /// Per measurement, the key of its first candidate pairing: rows of `L` are kept per
    /// pairing ([`JointNis::push_keyed`]).
    keys: &'m [usize],
    /// With [`Bound::Matching`]: the joint NIS of every private measurement's pairing and
    /// the branch's other pairings (`None`: not kept).
    forced: Option<JointNis>,
    /// Private measurements the branch left unpaired.
    skipped_private: usize,
    best: Vec<Option<usize>>,
    best_k: usize,
    best_d: f64,
    nodes: u64,
    tree_nodes: u64,
    stopped: bool,
}

impl Search<'_> {
    /// Can a branch holding `k` pairings with joint NIS `d`, at most `extra` more to come,
    /// still beat the best hypothesis?
    fn promising(&self, k: usize, extra: usize, d: f64) -> bool {
        let bound = k + extra;
        bound > self.best_k || (bound == self.best_k && d < self.best_d && !self.tie_pruned())
    }

    /// Whether a branch that can only tie the best on pairings is sure to end with a
    /// larger joint NIS. Such a branch must pair every later measurement in a maximum
    /// matching, and every private measurement is in each one (its feature is no other's
    /// and unused), so its final pairings hold those of [`Search::forced`]; the joint NIS
    /// of a superset is never smaller. The margin keeps a branch whose end would tie the
    /// best within rounding.
    fn tie_pruned(&self) -> bool {
        match &self.forced {
            Some(f) if self.skipped_private == 0 => f.nis() > self.best_d * (1.0 + TIE_MARGIN),
            _ => false,
        }
    }

    /// At most how many pairings the measurements after `i` can still add to a branch
    /// holding `k`, as far as the decisions at the current best need to know it: with the
    /// matching bound, the matching is computed only when `k` does not already beat the
    /// best, and only up to one more than the best needs (`cached` keeps it for the node;
    /// the features used on the branch do not change within a node, the best may grow).
    fn extra(&mut self, i: usize, k: usize, cached: &mut Option<(usize, bool)>) -> usize {
        let count = self.rem[i + 1];
        if self.bound == Bound::Count || k > self.best_k {
            return count;
        }
        let need = self.best_k - k;
        if let Some((v, exact)) = *cached {
            if exact || v > need {
                return v;
            }
        }
        let cap = need + 1;
        let v = self.matcher.max_matching(self.compat, self.used, i + 1, cap);
        *cached = Some((v, v < cap));
        v
    }

    fn descend(&mut self, i: usize) -> Result<(), AssocError> {
        let m = self.z.len();
        let k = self.jn.len();
        if i == m {
            let d = self.jn.nis();
            if k > self.best_k || (k == self.best_k && d < self.best_d) {
                self.best.copy_from_slice(self.cur);
                self.best_k = k;
                self.best_d = d;
            }
            return Ok(());
        }
        let mut cached = None;
        let compat = self.compat;
        if !compat.candidates[i].is_empty() && k + 1 + self.extra(i, k, &mut cached) >= self.best_k {
            for (c, cand) in compat.candidates[i].iter().enumerate() {
                let key = self.keys[i] + c;
                if self.used[cand.j] {
                    continue;
                }
                self.stopped = self.stopped || out_of_limits(self.nodes, self.max_nodes, self.stop);
                if self.stopped {
                    return Ok(());
                }
                self.nodes += 1;
                let nu = self.model.innovation(&self.z[i], cand.j);
                let d = self.jn.push_keyed(self.model, &nu, cand.j, key)?;
                if d <= self.thresholds[k + 1] {
                    let extra = self.extra(i, k, &mut cached);
                    let forced = self.push_forced(i, &nu, cand.j, key);
                    if self.promising(k + 1, extra, d) {
                        self.used[cand.j] = true;
                        self.cur[i] = Some(cand.j);
                        let r = self.descend(i + 1);
                        self.used[cand.j] = false;
                        self.cur[i] = None;
                        r?;
                    }
                    if forced {
                        if let Some(f) = &mut self.forced {
                            f.pop();
                        }
                    }
                }
                self.jn.pop();
            }
        }
        if !self.stopped {
            let extra = self.extra(i, k, &mut cached);
            let skips = usize::from(self.private[i]);
            self.skipped_private += skips;
            let r = if self.promising(k, extra, self.jn.nis()) {
                // The "unpaired" branch: a node of the tree without a joint test.
                self.tree_nodes += 1;
                self.descend(i + 1)
            } else {
                Ok(())
            };
            self.skipped_private -= skips;
            r?;
        }
        Ok(())
    }

    /// Adds the pairing of measurement `i` (not private: a private one is there already)
    /// with feature `j` to [`Search::forced`] while the branch keeps it; true if it did.
    /// A pairing it cannot take (its `S` not positive definite with the others) drops the
    /// bound for the rest of the search: the bound only prunes, the answer is the same.
    fn push_forced(&mut self, i: usize, nu: &Vector2<f64>, j: usize, key: usize) -> bool {
        if self.private[i] || self.skipped_private > 0 {
            return false;
        }
        let Some(f) = &mut self.forced else {
            return false;
        };
        if f.push_keyed(self.model, nu, j, key).is_ok() {
            true
        } else {
            self.forced = None;
            false
        }
    }
}

/// Maximum bipartite matching between measurements and features (Kuhn's augmenting
/// paths), for [`Bound::Matching`]; its buffers are kept between searches.
#[derive(Clone, Debug, Default)]
struct Matcher {
    /// Per feature, the measurement it is matched to ([`FREE`]: none).
    mate: Vec<usize>,
    /// Per feature, the augmenting search that last visited it.
    seen: Vec<u32>,
    stamp: u32,
}

const FREE: usize = usize::MAX;

impl Matcher {
    fn reset(&mut self, features: usize) {
        self.mate.clear();
        self.mate.resize(features, FREE);
        self.seen.clear();
        self.seen.resize(features, 0);
        self.stamp = 0;
    }

    /// The size of a maximum matching between the measurements `from..` of `compat` and
    /// their candidates not `used`, or `cap` if it is at least `cap`.
    fn max_matching(&mut self, compat: &Compat, used: &[bool], from: usize, cap: usize) -> usize {
        let cands = &compat.candidates[from.min(compat.candidates.len())..];
        for c in cands.iter().flatten() {
            self.mate[c.j] = FREE;
        }
        let mut size = 0;
        for (r, row) in cands.iter().enumerate() {
            if size >= cap {
                break;
            }
            if row.is_empty() {
                continue;
            }
            // Most rows find a free feature at once; only the others search for a path.
            if let Some(c) = row.iter().find(|c| !used[c.j] && self.mate[c.j] == FREE) {
                self.mate[c.j] = r;
                size += 1;
                continue;
            }
            if self.stamp == u32::MAX {
                self.seen.fill(0);
                self.stamp = 0;
            }
            self.stamp += 1;
            if augment(r, cands, used, &mut self.mate, &mut self.seen, self.stamp) {
                size += 1;
            }
        }
        size.min(cap)
    }
}

/// Looks for an augmenting path from row `r` (Kuhn): true if `r` could be matched, the
/// matching along the path flipped.
fn augment(
    r: usize,
    cands: &[Vec<gating::Candidate>],
    used: &[bool],
    mate: &mut [usize],
    seen: &mut [u32],
    stamp: u32,
) -> bool {
    for c in &cands[r] {
        if used[c.j] || seen[c.j] == stamp {
            continue;
        }
        seen[c.j] = stamp;
        if mate[c.j] == FREE || augment(mate[c.j], cands, used, mate, seen, stamp) {
            mate[c.j] = r;
            return true;
        }
    }
    false
}

/// Turns a hypothesis into one decision per measurement: `Matched(map index)` for a
/// pairing; for an unpaired measurement `New`, or `Rejected` when `baseline_new_nis =
/// Some(g)` and its smallest individual NIS over the model (`compat.min_nis`) is below `g`.
pub fn decide(
    model: &dyn JointModel,
    h: &Hypothesis,
    compat: &Compat,
    baseline_new_nis: Option<f64>,
) -> Vec<Decision> {
    h.pairs
        .iter()
        .enumerate()
        .map(|(i, p)| match *p {
            Some(j) => Decision::Matched(model.feature(j)),
            None => match baseline_new_nis {
                Some(g) if compat.min_nis.get(i).is_some_and(|&d| d < g) => Decision::Rejected,
                _ => Decision::New,
            },
        })
        .collect()
}

/// The [`Association`] of a whole-frame method (one group, the model's features as the
/// local map): the decisions of [`decide`] (unpaired measurements `New`, or `Rejected`
/// per [`AssocConfig::baseline_new_nis`]) and the diagnostics of `h` and `compat`. A method
/// written outside this crate that builds a [`Hypothesis`] over an
/// [`EkfModel`] can answer with it.
pub fn whole_frame_association(
    model: &dyn JointModel,
    h: &Hypothesis,
    compat: &Compat,
    cfg: &AssocConfig,
) -> Association {
    Association {
        decisions: decide(model, h, compat, cfg.baseline_new_nis),
        diag: Diagnostics {
            individual_nis: compat.min_nis.clone(),
            joint_nis: h.joint_nis,
            pairings: h.pairings(),
            nodes: h.nodes,
            groups: 1,
            local_features: model.len(),
            work: Work {
                gating_tests: compat.tests,
                tree_nodes: h.tree_nodes,
                ..Work::default()
            },
            search_stopped: h.stopped,
        },
    }
}

/// Degrees of freedom of χ² quantiles cached by the associators (64 pairings).
pub(crate) const CACHED_DOF: usize = 128;

/// A χ² table for `confidence`: `cached` if it matches, else a fresh one.
pub(crate) fn table_for(cached: &Chi2Table, confidence: f64, m: usize) -> std::borrow::Cow<'_, Chi2Table> {
    if cached.confidence() == confidence {
        std::borrow::Cow::Borrowed(cached)
    } else {
        std::borrow::Cow::Owned(Chi2Table::new(confidence, 2 * m))
    }
}

/// JCBB over the whole map: the EKF joint model of every map feature, individual gate
/// `χ²(2, individual_confidence)`, joint test `χ²(2k, joint_confidence)`, node cap
/// `jcbb_max_nodes`; unpaired measurements are `New` (or `Rejected`, see
/// [`AssocConfig::baseline_new_nis`]).
pub struct Jcbb {
    pub cfg: AssocConfig,
    chi2: Chi2Table,
    gate: CachedQuantile,
}

impl Jcbb {
    pub fn new(cfg: AssocConfig) -> Self {
        let chi2 = Chi2Table::new(cfg.joint_confidence, CACHED_DOF);
        let gate = CachedQuantile::new(cfg.individual_confidence, 2);
        Jcbb { cfg, chi2, gate }
    }
}

impl Associator for Jcbb {
    fn name(&self) -> &str {
        "jcbb"
    }
    fn individual_gate(&self) -> f64 {
        self.gate.get(self.cfg.individual_confidence)
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        self.associate_until(frame, &Never)
    }
    fn associate_until(&self, frame: &Frame<'_>, stop: &dyn Stop) -> Result<Association, AssocError> {
        let model = EkfModel::all(frame)?;
        let gate = self.gate.get(self.cfg.individual_confidence);
        let compat = gating::individual(&model, frame.z, gate)?;
        let chi2 = table_for(&self.chi2, self.cfg.joint_confidence, frame.z.len());
        let h = search_with(
            &model,
            frame.z,
            &compat,
            &chi2,
            Limits::of(&self.cfg),
            stop,
            &mut SearchScratch::default(),
        )?;
        Ok(whole_frame_association(&model, &h, &compat, &self.cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::linear::fixtures;
    use crate::assoc::Decision::{Matched, New, Rejected};
    use nalgebra::Matrix2;

    fn run(o: &fixtures::Owned, cfg: AssocConfig) -> Association {
        Jcbb::new(cfg)
            .associate(&o.frame())
            .expect("association succeeds")
    }

    #[test]
    fn ambiguous_frame_is_resolved_jointly() {
        let o = fixtures::ambiguous();
        // The decoys are individually nearer: the premise of the case.
        let model = EkfModel::all(&o.frame()).expect("valid");
        let compat = gating::individual(&model, &o.z, gating::chi2_quantile(0.99, 2)).expect("PD");
        assert_eq!(compat.candidates[0][0].j, 0);
        assert_eq!(compat.candidates[1][0].j, 3);
        let a = run(&o, AssocConfig::default());
        assert_eq!(a.decisions, vec![Matched(1), Matched(2)]);
        assert_eq!(a.diag.pairings, 2);
        assert!(a.diag.joint_nis <= gating::chi2_quantile(0.99, 4));
        assert_eq!(a.diag.groups, 1);
        assert_eq!(a.diag.local_features, 4);
        assert_eq!(a.diag.individual_nis, compat.min_nis);
        assert!(a.diag.nodes >= 2);
    }

    /// The cached model gives the model's own blocks, bit for bit, for every pair, in two
    /// searches in a row over different candidate sets sharing one store (a block kept from
    /// the first must not answer for the second).
    #[test]
    fn cached_blocks_are_the_models_blocks() {
        let o = fixtures::ambiguous();
        let frame = o.frame();
        let model = EkfModel::all(&frame).expect("valid");
        let compat = gating::individual(&model, &o.z, gating::chi2_quantile(0.99, 2)).expect("PD");
        let mut narrow = compat.clone();
        narrow.candidates[1].clear();
        let mut store = BlockStore::default();
        for c in [&compat, &narrow, &compat] {
            let cached = CachedBlocks::new(&model, c, store);
            for _ in 0..2 {
                for j in 0..model.len() {
                    for l in 0..model.len() {
                        let (a, b) = (cached.s_block(j, l), model.s_block(j, l));
                        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "block ({j}, {l})");
                    }
                }
            }
            store = cached.into_store();
        }
    }

    #[test]
    fn nothing_compatible_gives_all_new_without_search() {
        let o = fixtures::nothing_compatible();
        let a = run(&o, AssocConfig::default());
        assert_eq!(a.decisions, vec![New, New]);
        assert_eq!(a.diag.nodes, 0);
        assert_eq!(a.diag.joint_nis, 0.0);
        assert!(a.diag.individual_nis.iter().all(|d| *d > 100.0));
    }

    #[test]
    fn competing_measurements_get_the_feature_once_the_nearer_wins() {
        let o = fixtures::competing();
        let a = run(&o, AssocConfig::default());
        assert_eq!(a.decisions, vec![New, Matched(0)]);
        assert_eq!(a.diag.pairings, 1);
    }

    #[test]
    fn baseline_new_nis_rejects_near_misses() {
        let o = fixtures::competing();
        let cfg = AssocConfig {
            baseline_new_nis: Some(1e6),
            ..AssocConfig::default()
        };
        assert_eq!(run(&o, cfg).decisions, vec![Rejected, Matched(0)]);
        let far = fixtures::nothing_compatible();
        let cfg = AssocConfig {
            baseline_new_nis: Some(10.0),
            ..AssocConfig::default()
        };
        assert_eq!(run(&far, cfg).decisions, vec![New, New]);
    }

    #[test]
    fn node_cap_returns_best_so_far() {
        let o = fixtures::ambiguous();
        let full = run(&o, AssocConfig::default());
        let capped = run(
            &o,
            AssocConfig {
                jcbb_max_nodes: Some(1),
                ..AssocConfig::default()
            },
        );
        assert_eq!(capped.diag.nodes, 1);
        assert!(capped.diag.pairings <= full.diag.pairings);
        assert!(full.diag.nodes > 1);
    }

    /// Every block is the identity: `S` of two pairings is singular.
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
    fn non_pd_joint_covariance_is_an_error() {
        let z = [Vector2::new(0.1, 0.0), Vector2::new(0.0, 0.1)];
        let compat = gating::individual(&Singular, &z, 9.0).expect("PD blocks");
        let chi2 = Chi2Table::new(0.99, 4);
        let r = search(&Singular, &z, &compat, &chi2, None, Bound::Matching);
        assert!(matches!(r, Err(AssocError::NotPositiveDefinite(_))));
    }

    #[test]
    fn mismatched_compat_is_an_error() {
        let z = [Vector2::new(0.1, 0.0)];
        let compat = Compat::default();
        let chi2 = Chi2Table::new(0.99, 4);
        assert!(matches!(
            search(&Singular, &z, &compat, &chi2, None, Bound::Matching),
            Err(AssocError::Invalid(_))
        ));
    }
}
