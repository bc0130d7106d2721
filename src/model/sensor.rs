//! Range-bearing observation model.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

use crate::geometry::wrap_angle;

/// Where bearing zero points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BearingConvention {
    /// Victoria Park laser frame: 0 = right, π/2 = straight ahead, π = left.
    #[default]
    Laser,
    /// Bearing relative to the heading: 0 = straight ahead (the simulator's).
    Vehicle,
}

impl BearingConvention {
    /// The bearing a landmark straight ahead has.
    pub fn offset(self) -> f64 {
        match self {
            BearingConvention::Laser => FRAC_PI_2,
            BearingConvention::Vehicle => 0.0,
        }
    }
}

/// Range-bearing sensor: `z = [√(Δx² + Δy²), atan2(Δy, Δx) − φ + offset]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeBearing {
    pub convention: BearingConvention,
    /// Measurement noise covariance `R = diag(σr², σθ²)`.
    pub R: Matrix2<f64>,
    /// Effective sensor range r (m), used by the local association region.
    pub max_range: f64,
}

impl RangeBearing {
    pub fn new(convention: BearingConvention, sigma_range: f64, sigma_bearing: f64, max_range: f64) -> Self {
        RangeBearing {
            convention,
            R: Matrix2::new(sigma_range * sigma_range, 0.0, 0.0, sigma_bearing * sigma_bearing),
            max_range,
        }
    }

    /// Predicted measurement of landmark `lm` from `pose`, bearing wrapped to (−π, π].
    pub fn predict(&self, pose: &Vector3<f64>, lm: &Vector2<f64>) -> Vector2<f64> {
        let dx = lm.x - pose.x;
        let dy = lm.y - pose.y;
        Vector2::new(
            (dx * dx + dy * dy).sqrt(),
            wrap_angle(dy.atan2(dx) - pose.z + self.convention.offset()),
        )
    }

    /// Jacobians of [`Self::predict`] with respect to the pose (2×3) and the landmark (2×2).
    /// Undefined (non-finite) when the landmark sits on the sensor.
    pub fn jacobians(&self, pose: &Vector3<f64>, lm: &Vector2<f64>) -> (Matrix2x3<f64>, Matrix2<f64>) {
        let dx = lm.x - pose.x;
        let dy = lm.y - pose.y;
        let q = dx * dx + dy * dy;
        let r = q.sqrt();
        let Hl = Matrix2::new(dx / r, dy / r, -dy / q, dx / q);
        let Hx = Matrix2x3::new(-dx / r, -dy / r, 0.0, dy / q, -dx / q, -1.0);
        (Hx, Hl)
    }

    /// Landmark position from a measurement taken at `pose` (the inverse observation model).
    pub fn inverse(&self, pose: &Vector3<f64>, z: &Vector2<f64>) -> Vector2<f64> {
        let a = pose.z + z.y - self.convention.offset();
        Vector2::new(pose.x + z.x * a.cos(), pose.y + z.x * a.sin())
    }

    /// Jacobians of [`Self::inverse`] with respect to the pose (2×3) and the measurement (2×2).
    pub fn inverse_jacobians(&self, pose: &Vector3<f64>, z: &Vector2<f64>) -> (Matrix2x3<f64>, Matrix2<f64>) {
        let a = pose.z + z.y - self.convention.offset();
        let (s, c) = a.sin_cos();
        let Gx = Matrix2x3::new(1.0, 0.0, -z.x * s, 0.0, 1.0, z.x * c);
        let Gz = Matrix2::new(c, -z.x * s, s, z.x * c);
        (Gx, Gz)
    }

    /// Innovation `z − ẑ` with the bearing wrapped to (−π, π].
    pub fn innovation(z: &Vector2<f64>, zhat: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(z.x - zhat.x, wrap_angle(z.y - zhat.y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn laser_convention_straight_ahead_is_half_pi() {
        let s = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 30.0);
        let pose = Vector3::new(1.0, 2.0, 0.3);
        let lm = Vector2::new(1.0 + 10.0 * 0.3f64.cos(), 2.0 + 10.0 * 0.3f64.sin());
        let z = s.predict(&pose, &lm);
        assert_relative_eq!(z.x, 10.0, epsilon = 1e-12);
        assert_relative_eq!(z.y, FRAC_PI_2, epsilon = 1e-12);
        let v = RangeBearing::new(BearingConvention::Vehicle, 0.1, 0.01, 30.0);
        assert_relative_eq!(v.predict(&pose, &lm).y, 0.0, epsilon = 1e-12);
    }

    #[test]
    fn inverse_round_trips_and_jacobians_match_finite_differences() {
        for conv in [BearingConvention::Laser, BearingConvention::Vehicle] {
            let s = RangeBearing::new(conv, 0.1, 0.01, 30.0);
            let pose = Vector3::new(-3.0, 4.0, 2.9);
            let lm = Vector2::new(5.0, -7.0);
            let z = s.predict(&pose, &lm);
            assert_relative_eq!(s.inverse(&pose, &z), lm, epsilon = 1e-9);
            let (Hx, Hl) = s.jacobians(&pose, &lm);
            let e = 1e-6;
            for k in 0..3 {
                let mut p = pose;
                p[k] += e;
                let d = RangeBearing::innovation(&s.predict(&p, &lm), &z) / e;
                assert_relative_eq!(Hx.column(k).into_owned(), d, epsilon = 1e-5);
            }
            for k in 0..2 {
                let mut l = lm;
                l[k] += e;
                let d = RangeBearing::innovation(&s.predict(&pose, &l), &z) / e;
                assert_relative_eq!(Hl.column(k).into_owned(), d, epsilon = 1e-5);
            }
            let (Gx, Gz) = s.inverse_jacobians(&pose, &z);
            for k in 0..3 {
                let mut p = pose;
                p[k] += e;
                let d = (s.inverse(&p, &z) - lm) / e;
                assert_relative_eq!(Gx.column(k).into_owned(), d, epsilon = 1e-5);
            }
            for k in 0..2 {
                let mut zz = z;
                zz[k] += e;
                let d = (s.inverse(&pose, &zz) - lm) / e;
                assert_relative_eq!(Gz.column(k).into_owned(), d, epsilon = 1e-5);
            }
        }
    }
}
