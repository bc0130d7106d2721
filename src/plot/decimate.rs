//! Thinning of long series before drawing, in pixel space, so that what is drawn looks
//! the same as the full series while a 70 000-point trajectory never becomes a 70 000-point
//! SVG path.

use std::collections::HashSet;

/// An affine map from data to figure pixels (`px = (x − x0)·sx`), one per axis.
#[derive(Clone, Copy, Debug)]
pub struct ToPx {
    /// Data x at pixel 0.
    pub x0: f64,
    /// Pixels per data unit along x.
    pub sx: f64,
    /// Data y at pixel 0.
    pub y0: f64,
    /// Pixels per data unit along y (its sign does not matter here).
    pub sy: f64,
}

impl ToPx {
    fn px(&self, p: (f64, f64)) -> (f64, f64) {
        ((p.0 - self.x0) * self.sx, (p.1 - self.y0) * self.sy)
    }
}

/// The runs of finite points of `points`: a non-finite point breaks a line.
pub fn segments(points: &[(f64, f64)]) -> Vec<&[(f64, f64)]> {
    points
        .split(|p| !(p.0.is_finite() && p.1.is_finite()))
        .filter(|s| !s.is_empty())
        .collect()
}

/// Thins a line. For x non-decreasing it keeps, per pixel column, the first, lowest,
/// highest and last point in their order (the M4 rule of Jugel et al. 2014: the drawn
/// line is the same as the full one's at this width, spikes included). Otherwise (paths)
/// it drops points closer than `tol_px` pixels to the last one kept, then simplifies by
/// Douglas–Peucker with `tol_px / 2`, so that no dropped point is farther than
/// `1.5·tol_px` pixels from the drawn polyline. Endpoints are always kept.
pub fn thin_line(seg: &[(f64, f64)], m: &ToPx, tol_px: f64) -> Vec<(f64, f64)> {
    if seg.len() <= 4 {
        return seg.to_vec();
    }
    if seg.windows(2).all(|w| w[0].0 <= w[1].0) {
        envelope(seg, m)
    } else {
        douglas_peucker(&simplify(seg, m, tol_px), m, tol_px / 2.0)
    }
}

/// Douglas–Peucker (1973) in pixel space, iterative; keeps the first and last point.
fn douglas_peucker(seg: &[(f64, f64)], m: &ToPx, tol_px: f64) -> Vec<(f64, f64)> {
    let n = seg.len();
    if n <= 2 {
        return seg.to_vec();
    }
    let q: Vec<(f64, f64)> = seg.iter().map(|&p| m.px(p)).collect();
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0usize, n - 1)];
    while let Some((a, b)) = stack.pop() {
        if b <= a + 1 {
            continue;
        }
        let (ax, ay) = q[a];
        let (dx, dy) = (q[b].0 - ax, q[b].1 - ay);
        let len = dx.hypot(dy);
        let (mut worst, mut at) = (-1.0, a);
        for (k, &(x, y)) in q.iter().enumerate().take(b).skip(a + 1) {
            let d = if len > 0.0 {
                ((x - ax) * dy - (y - ay) * dx).abs() / len
            } else {
                (x - ax).hypot(y - ay)
            };
            if d > worst {
                worst = d;
                at = k;
            }
        }
        if worst > tol_px {
            keep[at] = true;
            stack.push((a, at));
            stack.push((at, b));
        }
    }
    seg.iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(p, _)| *p)
        .collect()
}

fn envelope(seg: &[(f64, f64)], m: &ToPx) -> Vec<(f64, f64)> {
    let mut keep: Vec<usize> = Vec::new();
    let mut start = 0;
    while start < seg.len() {
        let col = (m.px(seg[start]).0).floor();
        let mut end = start + 1;
        while end < seg.len() && (m.px(seg[end]).0).floor() == col {
            end += 1;
        }
        let (mut lo, mut hi) = (start, start);
        for k in start..end {
            if seg[k].1 < seg[lo].1 {
                lo = k;
            }
            if seg[k].1 > seg[hi].1 {
                hi = k;
            }
        }
        let mut group = [start, lo, hi, end - 1];
        group.sort_unstable();
        for k in group {
            if keep.last() != Some(&k) {
                keep.push(k);
            }
        }
        start = end;
    }
    keep.into_iter().map(|k| seg[k]).collect()
}

fn simplify(seg: &[(f64, f64)], m: &ToPx, tol_px: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(seg.len().min(8192));
    out.push(seg[0]);
    let mut last = m.px(seg[0]);
    let tol2 = tol_px * tol_px;
    for &p in &seg[1..seg.len() - 1] {
        let q = m.px(p);
        if (q.0 - last.0).powi(2) + (q.1 - last.1).powi(2) >= tol2 {
            out.push(p);
            last = q;
        }
    }
    out.push(seg[seg.len() - 1]);
    out
}

/// Thins markers: keeps the first finite point of each `cell_px`-pixel cell, in order.
pub fn thin_markers(points: &[(f64, f64)], m: &ToPx, cell_px: f64) -> Vec<(f64, f64)> {
    let mut seen: HashSet<(i64, i64)> = HashSet::new();
    points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .filter(|&p| {
            let q = m.px(p);
            seen.insert(((q.0 / cell_px).floor() as i64, (q.1 / cell_px).floor() as i64))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const UNIT: ToPx = ToPx {
        x0: 0.0,
        sx: 1.0,
        y0: 0.0,
        sy: 1.0,
    };

    #[test]
    fn segments_split_at_non_finite_points() {
        let p = [
            (0.0, 0.0),
            (1.0, 1.0),
            (f64::NAN, 0.0),
            (2.0, 2.0),
            (3.0, f64::INFINITY),
        ];
        let s = segments(&p);
        assert_eq!(s, vec![&p[0..2], &p[3..4]]);
        assert!(segments(&[]).is_empty());
    }

    #[test]
    fn envelope_keeps_extremes_and_endpoints() {
        // 1000 points over 10 pixel columns with one spike: at most 4 points per column,
        // and the spike, the minimum, the first and the last survive.
        let mut p: Vec<(f64, f64)> = (0..1000)
            .map(|k| (k as f64 / 100.0, (k as f64 * 0.37).sin()))
            .collect();
        p[517].1 = 50.0;
        p[733].1 = -7.0;
        let t = thin_line(&p, &UNIT, 0.5);
        assert!(t.len() <= 40, "{} points", t.len());
        for q in [p[0], p[517], p[733], p[999]] {
            assert!(t.contains(&q), "{q:?} dropped");
        }
        // Order is preserved.
        assert!(t.windows(2).all(|w| w[0].0 <= w[1].0));
        // Per column, the extremes equal those of the full series.
        for col in 0..10 {
            let inside = |v: &&(f64, f64)| v.0.floor() as i32 == col;
            let full: Vec<f64> = p.iter().filter(inside).map(|v| v.1).collect();
            let thin: Vec<f64> = t.iter().filter(inside).map(|v| v.1).collect();
            let max = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
            let min = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
            assert_eq!(max(&full), max(&thin));
            assert_eq!(min(&full), min(&thin));
        }
    }

    #[test]
    fn paths_drop_only_sub_pixel_steps() {
        // A circle of radius 100 px sampled 70 000 times: the thinned path keeps both
        // endpoints, no two kept points are closer than the tolerance (but the last), and
        // every dropped point is within the tolerance of a kept one.
        let n = 70_000;
        let p: Vec<(f64, f64)> = (0..=n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU;
                (100.0 * a.cos(), 100.0 * a.sin())
            })
            .collect();
        let t = thin_line(&p, &UNIT, 0.5);
        assert_eq!(t.first(), p.first());
        assert_eq!(t.last(), p.last());
        assert!(t.len() < 200, "{}", t.len());
        // Every original point is within the tolerance of the thinned polyline (a chord
        // of the circle: its distance to the centre is at least 100 px − sagitta).
        let dist = |p: (f64, f64), a: (f64, f64), b: (f64, f64)| {
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let l2 = dx * dx + dy * dy;
            let u = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0);
            (p.0 - a.0 - u * dx).hypot(p.1 - a.1 - u * dy)
        };
        for (k, &q) in p.iter().enumerate().step_by(97) {
            let d = t.windows(2).map(|w| dist(q, w[0], w[1])).fold(f64::MAX, f64::min);
            assert!(d <= 0.5 + 1e-9, "point {k} is {d} px off");
        }
    }

    #[test]
    fn douglas_peucker_keeps_corners() {
        // An L of many collinear points reduces to its three corners.
        let mut p: Vec<(f64, f64)> = (0..=50).map(|k| (k as f64, 0.0)).collect();
        p.extend((1..=50).map(|k| (50.0, k as f64)));
        assert_eq!(
            douglas_peucker(&p, &UNIT, 0.25),
            vec![(0.0, 0.0), (50.0, 0.0), (50.0, 50.0)]
        );
    }

    #[test]
    fn markers_are_deduplicated_per_cell() {
        let p = [(0.1, 0.1), (0.2, 0.3), (1.5, 0.2), (f64::NAN, 1.0), (0.9, 0.9)];
        assert_eq!(thin_markers(&p, &UNIT, 1.0), vec![(0.1, 0.1), (1.5, 0.2)]);
    }
}
