//! EKF (first-order) joint model: `ẑ_j = h(x_v, f_j)`, `S = H P Hᵀ + R`, built from a
//! [`super::Frame`] for a subset of map features. TODO(helper-ekf): implement.
