//! The local association region of OCDJCBB (Section 3.1, Eq. 7 of the paper).
//!
//! A map feature `(x_i, y_i)` takes part in the association of a frame iff, with the
//! sensor pose `(x_v, y_v, θ)`, the sensor range `r` and the compensation distance `d`,
//!
//! ```text
//! |x_i − x_v| < r + d,   |y_i − y_v| < r + d,                    (bounding box)
//! (x_i − x_v)·cos θ + (y_i − y_v)·sin θ > 0,                     (ahead of the sensor)
//! (x_i − x_v)² + (y_i − y_v)² < (r + d)²                         (inside the circle)
//! ```
//!
//! i.e. the open half disc of radius `r + d` ahead of the sensor (all inequalities
//! strict, as in Eq. 7).
//!
//! **Rear margin.** Eq. 7 cuts at the line through the sensor, so a feature estimated just
//! behind it is left out although a measurement at bearing ≈ 0 or π (beside the vehicle)
//! can come from it, given the pose and feature uncertainty; it is then re-added as a
//! duplicate. With a rear margin `m ≥ 0` the half-plane test becomes
//! `(x_i − x_v)·cos θ + (y_i − y_v)·sin θ > −m`: the disc cut by a line `m` behind the
//! sensor. `m = 0` is Eq. 7 as written.
//!
//! **Which heading.** The filter state holds the *laser* pose `[x, y, φ]`. With both bearing
//! conventions of [`crate::model::BearingConvention`] the sensor's "straight ahead" is the
//! world direction `φ`: in the Victoria Park laser frame straight ahead is bearing π/2,
//! and `bearing = atan2(Δy, Δx) − φ + π/2 = π/2` exactly when `atan2(Δy, Δx) = φ`; in the
//! vehicle convention straight ahead is bearing 0, again direction `φ`. So `θ = φ` (the
//! state's third component) and the half plane is the one the 180° laser scans.
//!
//! The bounding-box tests come first because they are the cheapest and reject most of a
//! large map; the whole selection is one O(n) pass over the state.

use nalgebra::{Vector2, Vector3};

use super::Frame;

/// Whether landmark `lm` lies in the local association region (Eq. 7) of a sensor at
/// `pose = [x, y, φ]` with radius `radius = r + d` and rear margin `rear` (0: Eq. 7).
#[inline]
pub fn in_region(
    pose: &Vector3<f64>,
    cos_phi: f64,
    sin_phi: f64,
    radius: f64,
    rear: f64,
    lm: &Vector2<f64>,
) -> bool {
    let dx = lm.x - pose.x;
    let dy = lm.y - pose.y;
    dx.abs() < radius
        && dy.abs() < radius
        && dx * cos_phi + dy * sin_phi > -rear
        && dx * dx + dy * dy < radius * radius
}

/// Indices (0-based, in state order, ascending) of the map features of `frame` inside the
/// local association region of Eq. 7 with sensor range `r` (usually
/// `frame.sensor.max_range`), compensation distance `d` and rear margin `rear` (0: Eq. 7
/// as written; see the module docs).
///
/// A non-finite or negative `r + d` selects nothing except that `+∞` selects the whole
/// half plane ahead (behind the margin).
pub fn local_features(frame: &Frame<'_>, r: f64, d: f64, rear: f64) -> Vec<usize> {
    let mut out = Vec::new();
    local_features_into(frame, r, d, rear, &mut out);
    out
}

/// [`local_features`] into `out` (cleared first), so that a caller can reuse the buffer.
pub fn local_features_into(frame: &Frame<'_>, r: f64, d: f64, rear: f64, out: &mut Vec<usize>) {
    out.clear();
    let radius = r + d;
    let n = frame.n_features();
    if n == 0 || radius.is_nan() || radius <= 0.0 {
        return;
    }
    let x = &frame.x;
    let pose = Vector3::new(x[0], x[1], x[2]);
    let (sin_phi, cos_phi) = pose.z.sin_cos();
    let lms = x.rows(3, 2 * n);
    for (j, lm) in lms.as_slice().chunks_exact(2).enumerate() {
        if in_region(&pose, cos_phi, sin_phi, radius, rear, &Vector2::new(lm[0], lm[1])) {
            out.push(j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BearingConvention, RangeBearing};
    use nalgebra::{DMatrix, DVector};

    fn select(pose: [f64; 3], lms: &[[f64; 2]], r: f64, d: f64) -> Vec<usize> {
        select_rear(pose, lms, r, d, 0.0)
    }

    fn select_rear(pose: [f64; 3], lms: &[[f64; 2]], r: f64, d: f64, rear: f64) -> Vec<usize> {
        let mut x = vec![pose[0], pose[1], pose[2]];
        for l in lms {
            x.extend_from_slice(l);
        }
        let x = DVector::from_vec(x);
        let P = DMatrix::<f64>::identity(x.len(), x.len());
        let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, r);
        let frame = Frame {
            x: x.as_view(),
            P: P.as_view(),
            z: &[],
            sensor: &sensor,
        };
        local_features(&frame, r, d, rear)
    }

    #[test]
    fn rear_margin_reaches_behind_the_sensor() {
        // Heading +x. Landmarks: abeam (on the line), 1 m behind, 4.9 m behind, 5.1 m
        // behind, 34 m behind (inside the margin's line but outside the circle).
        let lms = [[0.0, 10.0], [-1.0, 3.0], [-4.9, -2.0], [-5.1, 0.5], [-4.0, 34.9]];
        assert!(select_rear([0.0, 0.0, 0.0], &lms, 30.0, 5.0, 0.0).is_empty());
        assert_eq!(select_rear([0.0, 0.0, 0.0], &lms, 30.0, 5.0, 2.0), vec![0, 1]);
        assert_eq!(select_rear([0.0, 0.0, 0.0], &lms, 30.0, 5.0, 5.0), vec![0, 1, 2]);
        // Exactly at the margin is outside (strict, as Eq. 7).
        assert!(select_rear([0.0, 0.0, 0.0], &[[-5.0, 1.0]], 30.0, 5.0, 5.0).is_empty());
        // The margin turns with the heading: heading +y, landmark 3 m to −y.
        let up = [0.0, 0.0, std::f64::consts::FRAC_PI_2];
        assert!(select_rear(up, &[[0.5, -3.0]], 30.0, 5.0, 2.0).is_empty());
        assert_eq!(select_rear(up, &[[0.5, -3.0]], 30.0, 5.0, 5.0), vec![0]);
    }

    #[test]
    fn heading_rotates_the_half_plane() {
        // Landmark 10 m along +y: ahead for φ = π/2, behind for φ = −π/2, on the
        // dividing line (excluded, strict) for φ = 0.
        let lms = [[0.0, 10.0]];
        assert_eq!(
            select([0.0, 0.0, std::f64::consts::FRAC_PI_2], &lms, 30.0, 5.0),
            vec![0]
        );
        assert!(select([0.0, 0.0, -std::f64::consts::FRAC_PI_2], &lms, 30.0, 5.0).is_empty());
        assert!(select([0.0, 0.0, 0.0], &lms, 30.0, 5.0).is_empty());
    }

    #[test]
    fn empty_map_and_degenerate_radius() {
        assert!(select([0.0, 0.0, 0.0], &[], 30.0, 5.0).is_empty());
        assert!(select([0.0, 0.0, 0.0], &[[1.0, 0.0]], 0.0, 0.0).is_empty());
        assert!(select([0.0, 0.0, 0.0], &[[1.0, 0.0]], f64::NAN, 0.0).is_empty());
        assert_eq!(
            select([0.0, 0.0, 0.0], &[[1e9, 1.0]], f64::INFINITY, 0.0),
            vec![0]
        );
    }
}
