//! Evaluation: GPS alignment and errors, timing statistics, the timing audit, the
//! comparison table, association metrics against ground truth (simulator), and
//! trajectories in the TUM format for evo.

pub mod audit;
pub mod compare;
pub mod diff;
pub mod gps;
pub mod metrics;
pub mod stats;
pub mod tum;
