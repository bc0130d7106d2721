//! Grouping the measurements of a frame with OPTICS (Section 3.3, Table I of the paper).
//!
//! The measurements are turned into points of the sensor plane (`r cos b`, `r sin b`
//! with the bearing convention's offset removed; only relative geometry matters) and
//! split into groups that OCDJCBB associates separately:
//!
//! 1. **ε from the k-distance curve (Table I, step 3).** For every point its
//!    `MinPts`-distance: the distance to its `MinPts`-th nearest point, counting the point
//!    itself as the first (the convention of Ester et al. 1996 and Ankerst et al. 1999, so
//!    with `MinPts = 3` it is the distance to the second nearest *other* point). Sorted
//!    ascending this is the k-distance curve. The knee is the point farthest *below* the
//!    chord from the first to the last point of the curve, with both axes scaled to
//!    [0, 1] (the "kneedle" rule); ε is the k-distance at the knee. Without a convex knee
//!    (fewer than three points on the curve, a flat curve or one that is nowhere below
//!    its chord) the curve shows no density contrast and ε is its largest value. ε is then
//!    clamped to `[eps_min, eps_max]`. With fewer than `MinPts` points there is no curve
//!    and ε is reported as 0: no point can be dense.
//! 2. **Noise (steps 4–5).** A point is *core* when at least `MinPts` points (itself
//!    included) lie within ε (distance ≤ ε); a point that is not core and has no core point
//!    within ε is *noise*. All noise points form one group.
//! 3. **OPTICS (step 6)** on the remaining points with generating distance ε: core
//!    distance = `MinPts`-distance among the remaining points if ≤ ε (else undefined, `∞`),
//!    reachability of `o` from `p` = `max(core(p), d(p, o))`, the next point is the
//!    unprocessed seed of smallest reachability. A new expansion starts, when the seeds run
//!    out, from the unprocessed point of smallest core distance (the densest one), so that
//!    border points are always reached from their own cluster.
//! 4. **Valleys (step 7).** Walking the ordering, a new cluster starts at every point whose
//!    reachability is undefined (> ε): with this rule alone the clusters are exactly the
//!    DBSCAN(ε, MinPts) clusters (ExtractDBSCAN-Clustering, Ankerst et al. 1999 §4.2).
//!    Optionally (`xi = Some(ξ)`) a cluster also starts at a ξ-steep upward point, where
//!    the reachability rises by a factor of at least `1/(1 − ξ)` over its predecessor's
//!    and by at least `xi_min_rise` metres (smaller rises are never taken as a
//!    separation).
//! 5. **Groups (step 8):** the `n` clusters in the order they appear in the ordering, then
//!    the noise group (omitted when empty): `n + 1` groups. Indices within a group are
//!    ascending.
//!
//! Ties are broken by the points' coordinates (then input index), never by input position
//! alone, so a permutation of the input permutes the indices but not the partition.
//! Non-finite points go to the noise group and take no part in the density estimate.
//!
//! Why not petal-clustering: its `Optics` (0.10) keeps the ordering, reachability and core
//! distances private, computes the core distance as the nearest-neighbour distance
//! whatever `min_samples` is, keeps the *larger* of two reachabilities instead of the
//! smaller, treats a reachability of exactly 0 as undefined, and builds a ball tree and a
//! rayon job per call: for the 5–40 points of a laser frame an O(m²) scan over a distance
//! matrix is both simpler and faster.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;

use crate::model::BearingConvention;

/// Parameters of the grouping. `Default` gives the values used by OCDJCBB.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroupingConfig {
    /// MinPts, counting the point itself (values below 1 act as 1). Default 3: the paper
    /// gives no value; with 3 every cluster holds at least three measurements, the fewest
    /// whose joint test constrains the whole sensor pose (x, y, φ) beyond what two
    /// individual gates already do, while the 4 that Ester et al. suggest for 2-D data
    /// would leave most Victoria Park frames (about 7 trees each) with no cluster at all.
    pub min_pts: usize,
    /// Floor of ε (m). Default 1.0: two measurements closer than the range noise of the
    /// paper's Victoria Park setting (σr = 1.5 m) cannot be told apart and are never
    /// separated.
    pub eps_min: f64,
    /// Ceiling of ε (m). Default 10: trees further apart than this in the sensor plane
    /// are weakly coupled through the pose only; a larger ε merges whole frames into one
    /// group and the grouping saves nothing.
    pub eps_max: f64,
    /// ξ of the optional steep-up cut (0 < ξ < 1), `None` (default): clusters are the
    /// DBSCAN(ε, MinPts) clusters.
    pub xi: Option<f64>,
    /// Smallest rise of reachability (m) the steep-up cut acts on. Default 1.0, the same
    /// reasoning as `eps_min`.
    pub xi_min_rise: f64,
}

impl Default for GroupingConfig {
    fn default() -> Self {
        GroupingConfig {
            min_pts: 3,
            eps_min: 1.0,
            eps_max: 10.0,
            xi: None,
            xi_min_rise: 1.0,
        }
    }
}

/// The groups of a frame with the data of the reachability plot (for diagnostics).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Grouping {
    /// The groups: clusters in ordering order, then the noise group; indices ascending.
    pub groups: Vec<Vec<usize>>,
    /// Whether the last group is the noise group.
    pub has_noise_group: bool,
    /// ε used (m), see the module docs.
    pub eps: f64,
    /// OPTICS ordering of the non-noise points (input indices).
    pub order: Vec<usize>,
    /// Per input point, its reachability distance (`∞` when undefined: the first point of
    /// each expansion, and noise points). The plot is `reachability[order[k]]` over `k`.
    pub reachability: Vec<f64>,
    /// Per input point, its OPTICS core distance among the non-noise points (`∞` when
    /// undefined or for noise points).
    pub core_distance: Vec<f64>,
    /// Per input point, its `MinPts`-distance among all points (the k-distance curve
    /// unsorted; `∞` when there are fewer than `MinPts` points).
    pub k_distance: Vec<f64>,
}

impl Grouping {
    /// Cluster label per input point: `Some(g)` for group `g` of [`Self::groups`] when it
    /// is a cluster, `None` for noise points.
    pub fn labels(&self, m: usize) -> Vec<Option<usize>> {
        let mut out = vec![None; m];
        let clusters = self.groups.len() - usize::from(self.has_noise_group);
        for (g, members) in self.groups.iter().take(clusters).enumerate() {
            for &i in members {
                if i < m {
                    out[i] = Some(g);
                }
            }
        }
        out
    }
}

/// Cartesian points in the sensor plane of range-bearing measurements `[r, b]`, with the
/// convention's offset removed (x straight ahead, y to the left).
pub fn sensor_points(z: &[Vector2<f64>], convention: BearingConvention) -> Vec<Vector2<f64>> {
    let mut out = Vec::with_capacity(z.len());
    sensor_points_into(z, convention, &mut out);
    out
}

/// [`sensor_points`] appended to `out`.
pub fn sensor_points_into(z: &[Vector2<f64>], convention: BearingConvention, out: &mut Vec<Vector2<f64>>) {
    let off = convention.offset();
    out.extend(z.iter().map(|zi| {
        let (s, c) = (zi.y - off).sin_cos();
        Vector2::new(zi.x * c, zi.x * s)
    }));
}

/// Lexicographic order of points by (x, y), then index: the tie-breaker.
fn geo_cmp(p: &[Vector2<f64>], a: usize, b: usize) -> Ordering {
    p[a].x
        .total_cmp(&p[b].x)
        .then(p[a].y.total_cmp(&p[b].y))
        .then(a.cmp(&b))
}

/// `k`-th smallest value (0-based) of `row` over the indices in `members`, using `buf`.
fn kth_distance(row: &[f64], members: &[usize], k: usize, buf: &mut Vec<f64>) -> f64 {
    buf.clear();
    buf.extend(members.iter().map(|&j| row[j]));
    if k >= buf.len() {
        return f64::INFINITY;
    }
    let (_, v, _) = buf.select_nth_unstable_by(k, f64::total_cmp);
    *v
}

/// ε from the sorted k-distance curve (module docs, step 1), before clamping.
fn knee(curve: &[f64]) -> f64 {
    let n = curve.len();
    let (first, last) = (curve[0], curve[n - 1]);
    let span = last - first;
    if n < 3 || span <= 1e-12 * last.abs().max(1.0) {
        return last;
    }
    let mut best = (0.0, last);
    for (i, &d) in curve.iter().enumerate() {
        let below = i as f64 / (n - 1) as f64 - (d - first) / span;
        if below > best.0 {
            best = (below, d);
        }
    }
    best.1
}

/// Groups points per Table I (see the module docs).
pub fn group(points: &[Vector2<f64>], cfg: &GroupingConfig) -> Grouping {
    let mut out = Grouping::default();
    group_into(points, cfg, &mut out, &mut GroupScratch::default());
    out
}

/// Buffers of [`group_into`], reused from one frame to the next.
#[derive(Clone, Debug, Default)]
pub struct GroupScratch {
    finite: Vec<usize>,
    is_finite: Vec<bool>,
    dist: Vec<f64>,
    buf: Vec<f64>,
    curve: Vec<f64>,
    core: Vec<bool>,
    rest: Vec<usize>,
    processed: Vec<bool>,
    /// Spare group vectors, kept for reuse.
    spare: Vec<Vec<usize>>,
}

/// [`group`] into `out`, reusing its vectors and `scratch` (no allocation once they
/// have grown to the frame size). Same result as [`group`].
pub fn group_into(
    points: &[Vector2<f64>],
    cfg: &GroupingConfig,
    out: &mut Grouping,
    scratch: &mut GroupScratch,
) {
    let min_pts = cfg.min_pts.max(1);
    scratch.measure(points);
    // Step 3: k-distance curve and ε.
    let eps = scratch.eps(points.len(), min_pts, cfg, &mut out.k_distance);
    // Steps 4–5: core and noise points. Last frame's groups are recycled; the noise group
    // is built in one of them.
    scratch.spare.append(&mut out.groups);
    let mut noise = scratch.spare.pop().unwrap_or_default();
    scratch.split_noise(points.len(), eps, &out.k_distance, &mut noise);
    // Step 6: OPTICS on the rest, generating distance ε.
    scratch.optics(points, eps, min_pts, out);
    // Step 7: clusters from the valleys of the reachability plot.
    scratch.clusters(cfg, out);
    // Step 8.
    let has_noise_group = !noise.is_empty();
    if has_noise_group {
        out.groups.push(noise);
    } else {
        scratch.spare.push(noise);
    }
    out.has_noise_group = has_noise_group;
    out.eps = eps;
}

impl GroupScratch {
    /// The finite points among `points` and the distance matrix (`m × m`, row by row;
    /// 0 where a point is not finite).
    fn measure(&mut self, points: &[Vector2<f64>]) {
        let m = points.len();
        let (finite, is_finite, dist) = (&mut self.finite, &mut self.is_finite, &mut self.dist);
        finite.clear();
        finite.extend((0..m).filter(|&i| points[i].x.is_finite() && points[i].y.is_finite()));
        is_finite.clear();
        is_finite.resize(m, false);
        for &i in finite.iter() {
            is_finite[i] = true;
        }
        dist.clear();
        dist.resize(m * m, 0.0);
        for (a, &i) in finite.iter().enumerate() {
            for &j in &finite[a + 1..] {
                let d = (points[i] - points[j]).norm();
                dist[i * m + j] = d;
                dist[j * m + i] = d;
            }
        }
    }

    /// Step 3: every finite point's `MinPts`-distance into `k_distance` (`∞` for the
    /// others), and ε from their sorted curve, clamped (module docs, step 1).
    fn eps(&mut self, m: usize, min_pts: usize, cfg: &GroupingConfig, k_distance: &mut Vec<f64>) -> f64 {
        let (finite, dist, buf, curve) = (&self.finite, &self.dist, &mut self.buf, &mut self.curve);
        let row = |i: usize| &dist[i * m..(i + 1) * m];
        k_distance.clear();
        k_distance.resize(m, f64::INFINITY);
        for &i in finite.iter() {
            k_distance[i] = kth_distance(row(i), finite, min_pts - 1, buf);
        }
        curve.clear();
        curve.extend(finite.iter().map(|&i| k_distance[i]).filter(|d| d.is_finite()));
        curve.sort_by(f64::total_cmp);
        if curve.is_empty() {
            0.0
        } else {
            // Ceiling first, then floor (no panic on a floor above the ceiling or NaN).
            let e = knee(curve);
            let e = if e > cfg.eps_max { cfg.eps_max } else { e };
            if e < cfg.eps_min {
                cfg.eps_min
            } else {
                e
            }
        }
    }

    /// Steps 4–5: the core points (at least `MinPts` points within `eps`), and the split
    /// of the finite points into the rest (core, or within `eps` of a core point) and
    /// `noise`, which also gets the non-finite points (ascending).
    fn split_noise(&mut self, m: usize, eps: f64, k_distance: &[f64], noise: &mut Vec<usize>) {
        let (finite, is_finite, dist) = (&self.finite, &self.is_finite, &self.dist);
        let (core, rest) = (&mut self.core, &mut self.rest);
        let row = |i: usize| &dist[i * m..(i + 1) * m];
        core.clear();
        core.extend((0..m).map(|i| k_distance[i] <= eps));
        rest.clear();
        noise.clear();
        noise.extend((0..m).filter(|&i| !is_finite[i]));
        for &i in finite.iter() {
            if core[i] || finite.iter().any(|&j| core[j] && row(i)[j] <= eps) {
                rest.push(i);
            } else {
                noise.push(i);
            }
        }
        noise.sort_unstable();
    }

    /// Step 6: OPTICS on the rest with generating distance `eps`: their core distances,
    /// the ordering and the reachabilities, into `out`.
    fn optics(&mut self, points: &[Vector2<f64>], eps: f64, min_pts: usize, out: &mut Grouping) {
        let m = points.len();
        let (rest, dist, buf, processed) = (&self.rest, &self.dist, &mut self.buf, &mut self.processed);
        let row = |i: usize| &dist[i * m..(i + 1) * m];
        let core_distance = &mut out.core_distance;
        core_distance.clear();
        core_distance.resize(m, f64::INFINITY);
        for &i in rest.iter() {
            let cd = kth_distance(row(i), rest, min_pts - 1, buf);
            if cd <= eps {
                core_distance[i] = cd;
            }
        }
        let reachability = &mut out.reachability;
        reachability.clear();
        reachability.resize(m, f64::INFINITY);
        processed.clear();
        processed.resize(m, false);
        let order = &mut out.order;
        order.clear();
        while order.len() < rest.len() {
            // Next: the seed of smallest reachability, or else the densest unprocessed point.
            let next = rest
                .iter()
                .copied()
                .filter(|&i| !processed[i] && reachability[i].is_finite())
                .min_by(|&a, &b| {
                    reachability[a]
                        .total_cmp(&reachability[b])
                        .then(geo_cmp(points, a, b))
                })
                .or_else(|| {
                    rest.iter().copied().filter(|&i| !processed[i]).min_by(|&a, &b| {
                        core_distance[a]
                            .total_cmp(&core_distance[b])
                            .then(geo_cmp(points, a, b))
                    })
                });
            let Some(p) = next else { break };
            processed[p] = true;
            order.push(p);
            let cd = core_distance[p];
            if cd.is_finite() {
                for &o in rest.iter() {
                    let d = row(p)[o];
                    if !processed[o] && d <= eps {
                        let r = cd.max(d);
                        if r < reachability[o] {
                            reachability[o] = r;
                        }
                    }
                }
            }
        }
    }

    /// Step 7: the clusters of `out`'s ordering, split where the reachability is
    /// undefined (or, with ξ, rises steeply), into `out.groups` (indices ascending).
    fn clusters(&mut self, cfg: &GroupingConfig, out: &mut Grouping) {
        let (order, reachability, groups) = (&out.order, &out.reachability, &mut out.groups);
        for (k, &p) in order.iter().enumerate() {
            let r = reachability[p];
            let steep = match (cfg.xi, k) {
                (Some(xi), k) if k > 0 && r.is_finite() => {
                    let prev = reachability[order[k - 1]];
                    prev.is_finite() && r - prev >= cfg.xi_min_rise && r * (1.0 - xi) >= prev
                }
                _ => false,
            };
            match groups.last_mut() {
                Some(g) if r.is_finite() && !steep => g.push(p),
                _ => {
                    let mut g = self.spare.pop().unwrap_or_default();
                    g.clear();
                    g.push(p);
                    groups.push(g);
                }
            }
        }
        for g in groups.iter_mut() {
            g.sort_unstable();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reused_buffers_give_the_fresh_result() {
        let mut st = 3u64;
        let mut next = || {
            st = st
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut out, mut scratch) = (Grouping::default(), GroupScratch::default());
        for m in [7usize, 0, 1, 12, 3, 25, 2, 9] {
            let mut pts: Vec<Vector2<f64>> = (0..m)
                .map(|_| Vector2::new(30.0 * next(), 10.0 * next()))
                .collect();
            if m > 4 {
                pts[3] = Vector2::new(f64::NAN, 1.0);
            }
            for xi in [None, Some(0.3)] {
                let cfg = GroupingConfig {
                    xi,
                    ..GroupingConfig::default()
                };
                group_into(&pts, &cfg, &mut out, &mut scratch);
                assert_eq!(out, group(&pts, &cfg), "m = {m}");
            }
        }
    }

    #[test]
    fn knee_of_a_convex_curve_is_the_elbow() {
        // Flat at 1 then shooting up: the elbow is the last flat point.
        assert_eq!(knee(&[1.0, 1.0, 1.1, 1.2, 8.0, 20.0]), 1.2);
        // Flat: no contrast, the largest value.
        assert_eq!(knee(&[2.0, 2.0, 2.0, 2.0]), 2.0);
        // Concave: nowhere below the chord.
        assert_eq!(knee(&[1.0, 9.0, 10.0, 10.0]), 10.0);
        assert_eq!(knee(&[3.0]), 3.0);
    }

    #[test]
    fn sensor_points_remove_the_convention_offset() {
        let z = [Vector2::new(2.0, std::f64::consts::FRAC_PI_2)];
        let p = sensor_points(&z, BearingConvention::Laser);
        assert!((p[0] - Vector2::new(2.0, 0.0)).norm() < 1e-12);
        let p = sensor_points(&[Vector2::new(2.0, 0.0)], BearingConvention::Vehicle);
        assert!((p[0] - Vector2::new(2.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn xi_splits_a_valley_at_a_steep_rise() {
        // Two tight blobs 3 m apart with ε forced to cover the gap: one DBSCAN cluster,
        // two with the steep-up cut, one again when the rise is below `xi_min_rise`.
        let mut pts = Vec::new();
        for k in 0..4 {
            pts.push(Vector2::new(0.1 * k as f64, 0.0));
            pts.push(Vector2::new(3.0 + 0.1 * k as f64, 0.0));
        }
        let cfg = GroupingConfig {
            eps_min: 4.0,
            eps_max: 4.0,
            ..GroupingConfig::default()
        };
        let g = group(&pts, &cfg);
        assert_eq!(g.eps, 4.0);
        assert_eq!(g.groups, vec![vec![0, 1, 2, 3, 4, 5, 6, 7]]);
        let xi = GroupingConfig {
            xi: Some(0.5),
            ..cfg.clone()
        };
        let g = group(&pts, &xi);
        assert_eq!(g.groups, vec![vec![0, 2, 4, 6], vec![1, 3, 5, 7]], "{g:?}");
        let high = GroupingConfig {
            xi_min_rise: 3.0,
            ..xi
        };
        assert_eq!(group(&pts, &high).groups.len(), 1);
    }
}
