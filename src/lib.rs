//! # vpslam
//!
//! EKF-SLAM on the Sydney Victoria Park dataset with a choice of data-association
//! methods (OCDJCBB, JCBB, SCNN, ICNN), a per-step timing audit against the 214 ms
//! laser period, evaluation against GPS, and the simulation study of the OCDJCBB paper.
//!
//! Layout, one folder per concept:
//! - [`data`]: parsers for the three distributions of the dataset, merged into one
//!   time-ordered [`data::Event`] stream.
//! - [`detect`]: the ACFR tree detector for raw laser scans.
//! - [`model`]: vehicle motion models and the range-bearing sensor.
//! - [`ekf`]: the EKF-SLAM state, prediction, batch update and landmark initialisation.
//! - [`assoc`]: the [`assoc::Associator`] trait and one file per method.
//! - [`sim`]: Bailey-style simulator with association ground truth.
//! - [`eval`]: GPS alignment, statistics, association metrics, timing audit.
//! - [`plot`]: plots of runs.
//! - [`cli`]: the command-line front end (the binary only calls [`cli::run`]).
//!
//! Notation (as in the papers): `x` state, `P` covariance, `z` measurement,
//! `ẑ` predicted measurement, `H` observation Jacobian, `R` measurement noise,
//! `S = H P Hᵀ + R` innovation covariance, NIS = `νᵀ S⁻¹ ν`.
#![allow(non_snake_case)]
#![warn(clippy::unwrap_used)]

pub mod assoc;
pub mod cli;
pub mod clock;
pub mod config;
pub mod data;
pub mod detect;
pub mod ekf;
pub mod eval;
pub mod geometry;
pub mod landmarks;
pub mod model;
pub mod output;
pub mod plot;
pub mod replay;
pub mod sim;
