//! EKF-SLAM. TODO(helper-ekf): implement.

use nalgebra::{DMatrixView, DVectorView, Matrix2, Matrix3, Vector2, Vector3};

use crate::assoc::Frame;
use crate::model::{MotionModel, RangeBearing};

/// Numerical failures of the filter.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EkfError {
    #[error("innovation covariance of the update is not positive definite")]
    NotPositiveDefinite,
}

/// EKF-SLAM state `[x, y, φ, x_1, y_1, …]` with full covariance.
#[derive(Clone, Debug)]
pub struct Ekf {}

impl Ekf {
    pub fn new(pose: Vector3<f64>, P0: Matrix3<f64>) -> Self {
        let _ = (pose, P0);
        todo!()
    }
    pub fn pose(&self) -> Vector3<f64> {
        todo!()
    }
    pub fn n_landmarks(&self) -> usize {
        todo!()
    }
    pub fn landmark(&self, j: usize) -> Vector2<f64> {
        let _ = j;
        todo!()
    }
    pub fn x(&self) -> DVectorView<'_, f64> {
        todo!()
    }
    pub fn P(&self) -> DMatrixView<'_, f64> {
        todo!()
    }
    /// The state-form association problem of measurements `z` at the current state.
    pub fn frame<'a>(&'a self, z: &'a [Vector2<f64>], sensor: &'a RangeBearing) -> Frame<'a> {
        Frame {
            x: self.x(),
            P: self.P(),
            z,
            sensor,
        }
    }
    /// Prediction with control `u`, control noise `Q` (2×2), over `dt` seconds. O(n).
    pub fn predict(&mut self, model: &dyn MotionModel, u: &Vector2<f64>, Q: &Matrix2<f64>, dt: f64) {
        let _ = (model, u, Q, dt);
        todo!()
    }
    /// Batch update with pairs `(landmark index, measurement)`. O(k·n²).
    pub fn update(&mut self, sensor: &RangeBearing, pairs: &[(usize, Vector2<f64>)]) -> Result<(), EkfError> {
        let _ = (sensor, pairs);
        todo!()
    }
    /// Adds a landmark initialised from measurement `z`, with full cross-covariances;
    /// returns its index.
    pub fn augment(&mut self, sensor: &RangeBearing, z: &Vector2<f64>) -> usize {
        let _ = (sensor, z);
        todo!()
    }
    pub fn check_health(&self, tol: f64) -> Result<(), EkfError> {
        let _ = tol;
        todo!()
    }
    /// Removes landmark `j` (its rows and columns); later indices shift down by one.
    pub fn remove_landmark(&mut self, j: usize) {
        let _ = j;
        todo!()
    }
}
