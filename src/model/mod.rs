//! Vehicle motion models and the range-bearing sensor.
//!
//! Both motion models act on a planar pose `[x, y, φ]` with control `u = [v, α]`
//! (speed in m/s, steering angle in rad) and provide analytic Jacobians
//! `Fx = ∂f/∂x` (3×3) and `Fu = ∂f/∂u` (3×2) for the EKF prediction.

mod motion;
mod sensor;

pub use motion::{Bicycle, MotionModel, SteeringForm, VictoriaPark};
pub use sensor::{BearingConvention, RangeBearing};
