//! Motion models: the Victoria Park Ackermann model and the simulator's bicycle model.

use nalgebra::{Matrix3, Matrix3x2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::wrap_angle;

/// A discrete-time motion model `x' = f(x, u, Δt)` with analytic Jacobians.
pub trait MotionModel {
    /// The pose after `dt` seconds with control `u = [v, α]`; heading wrapped to (−π, π].
    fn predict(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> Vector3<f64>;
    /// `(Fx, Fu)`: Jacobians of [`MotionModel::predict`] with respect to pose and control.
    fn jacobians(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> (Matrix3<f64>, Matrix3x2<f64>);
}

/// The ACFR Victoria Park model. The state is the **laser** pose; the control is the
/// rear-left encoder speed `ve` and the steering angle `α`. The rear-axle centre speed is
/// `vc = ve / (1 − tan α · H / L)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VictoriaPark {
    /// Wheel base L (m).
    #[serde(rename = "wheel_base")]
    pub L: f64,
    /// Encoder wheel offset from the centre line H (m).
    #[serde(rename = "encoder_offset")]
    pub H: f64,
    /// Laser ahead of the rear axle a (m).
    #[serde(rename = "laser_ahead")]
    pub a: f64,
    /// Laser to the left of the centre line b (m).
    #[serde(rename = "laser_left")]
    pub b: f64,
}

impl Default for VictoriaPark {
    fn default() -> Self {
        VictoriaPark {
            L: 2.83,
            H: 0.76,
            a: 3.78,
            b: 0.50,
        }
    }
}

impl MotionModel for VictoriaPark {
    fn predict(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> Vector3<f64> {
        let (ve, alpha) = (u.x, u.y);
        let t = alpha.tan();
        let vc = ve / (1.0 - t * self.H / self.L);
        let w = vc * t / self.L;
        let (s, c) = pose.z.sin_cos();
        Vector3::new(
            pose.x + dt * (vc * c - w * (self.a * s + self.b * c)),
            pose.y + dt * (vc * s + w * (self.a * c - self.b * s)),
            wrap_angle(pose.z + dt * w),
        )
    }

    fn jacobians(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let (ve, alpha) = (u.x, u.y);
        let t = alpha.tan();
        let sec2 = 1.0 + t * t;
        let k = 1.0 / (1.0 - t * self.H / self.L);
        let vc = ve * k;
        let w = vc * t / self.L;
        let (s, c) = pose.z.sin_cos();
        let Fx = Matrix3::new(
            1.0,
            0.0,
            dt * (-vc * s - w * (self.a * c - self.b * s)),
            0.0,
            1.0,
            dt * (vc * c - w * (self.a * s + self.b * c)),
            0.0,
            0.0,
            1.0,
        );
        let dvc_dve = k;
        let dvc_da = ve * (self.H / self.L) * sec2 * k * k;
        let dw_dve = k * t / self.L;
        let dw_da = (dvc_da * t + vc * sec2) / self.L;
        let px = self.a * s + self.b * c;
        let py = self.a * c - self.b * s;
        let Fu = Matrix3x2::new(
            dt * (dvc_dve * c - dw_dve * px),
            dt * (dvc_da * c - dw_da * px),
            dt * (dvc_dve * s + dw_dve * py),
            dt * (dvc_da * s + dw_da * py),
            dt * dw_dve,
            dt * dw_da,
        );
        (Fx, Fu)
    }
}

/// How the bicycle model turns the steering angle into a yaw rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SteeringForm {
    /// `φ̇ = V·sin(G)/L`, as Bailey's simulator computes it (the default).
    #[default]
    Sin,
    /// `φ̇ = V·tan(G)/L`, as the paper's Eq. 21 writes it.
    Tan,
}

/// The simulator's bicycle model: `x += V·Δt·cos(φ+G)`, `y += V·Δt·sin(φ+G)`,
/// `φ += V·Δt·sin(G)/L` (or `tan(G)`, see [`SteeringForm`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bicycle {
    pub wheel_base: f64,
    pub steering: SteeringForm,
}

impl Default for Bicycle {
    fn default() -> Self {
        Bicycle {
            wheel_base: 2.25,
            steering: SteeringForm::Sin,
        }
    }
}

impl MotionModel for Bicycle {
    fn predict(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> Vector3<f64> {
        let (v, g) = (u.x, u.y);
        let yaw = match self.steering {
            SteeringForm::Sin => g.sin(),
            SteeringForm::Tan => g.tan(),
        };
        Vector3::new(
            pose.x + v * dt * (pose.z + g).cos(),
            pose.y + v * dt * (pose.z + g).sin(),
            wrap_angle(pose.z + v * dt * yaw / self.wheel_base),
        )
    }

    fn jacobians(&self, pose: &Vector3<f64>, u: &Vector2<f64>, dt: f64) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let (v, g) = (u.x, u.y);
        let (s, c) = (pose.z + g).sin_cos();
        let (yaw, dyaw) = match self.steering {
            SteeringForm::Sin => (g.sin(), g.cos()),
            SteeringForm::Tan => (g.tan(), 1.0 + g.tan() * g.tan()),
        };
        let Fx = Matrix3::new(1.0, 0.0, -v * dt * s, 0.0, 1.0, v * dt * c, 0.0, 0.0, 1.0);
        let Fu = Matrix3x2::new(
            dt * c,
            -v * dt * s,
            dt * s,
            v * dt * c,
            dt * yaw / self.wheel_base,
            v * dt * dyaw / self.wheel_base,
        );
        (Fx, Fu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn check_jacobians(m: &dyn MotionModel, pose: Vector3<f64>, u: Vector2<f64>, dt: f64) {
        let (Fx, Fu) = m.jacobians(&pose, &u, dt);
        let f0 = m.predict(&pose, &u, dt);
        let e = 1e-7;
        for k in 0..3 {
            let mut p = pose;
            p[k] += e;
            let mut d = m.predict(&p, &u, dt) - f0;
            d.z = wrap_angle(d.z);
            assert_relative_eq!(Fx.column(k).into_owned(), d / e, epsilon = 1e-5);
        }
        for k in 0..2 {
            let mut uu = u;
            uu[k] += e;
            let mut d = m.predict(&pose, &uu, dt) - f0;
            d.z = wrap_angle(d.z);
            assert_relative_eq!(Fu.column(k).into_owned(), d / e, epsilon = 1e-5);
        }
    }

    #[test]
    fn victoria_park_jacobians_match_finite_differences() {
        let m = VictoriaPark::default();
        check_jacobians(&m, Vector3::new(1.0, -2.0, 0.7), Vector2::new(3.1, 0.2), 0.025);
        check_jacobians(&m, Vector3::new(0.0, 0.0, -2.5), Vector2::new(1.0, -0.4), 0.1);
    }

    #[test]
    fn bicycle_jacobians_match_finite_differences() {
        for steering in [SteeringForm::Sin, SteeringForm::Tan] {
            let m = Bicycle {
                wheel_base: 2.25,
                steering,
            };
            check_jacobians(&m, Vector3::new(5.0, 1.0, 1.2), Vector2::new(3.0, 0.3), 0.025);
        }
    }

    #[test]
    fn victoria_park_straight_line_moves_laser_along_heading() {
        let m = VictoriaPark::default();
        let p = m.predict(&Vector3::new(0.0, 0.0, 0.5), &Vector2::new(2.0, 0.0), 1.0);
        assert_relative_eq!(
            p,
            Vector3::new(2.0 * 0.5f64.cos(), 2.0 * 0.5f64.sin(), 0.5),
            epsilon = 1e-12
        );
    }

    #[test]
    fn victoria_park_left_turn_turns_left() {
        let m = VictoriaPark::default();
        let p = m.predict(&Vector3::zeros(), &Vector2::new(2.0, 0.2), 0.5);
        assert!(p.z > 0.0);
        assert!(p.y > 0.0);
    }
}
