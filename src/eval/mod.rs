//! Evaluation: GPS alignment and errors, timing statistics, the timing audit, the
//! comparison table, and association metrics against ground truth (simulator).

pub mod audit;
pub mod compare;
pub mod gps;
pub mod metrics;
pub mod stats;
