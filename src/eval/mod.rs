//! Evaluation: GPS alignment and errors, timing statistics, the timing audit.

pub mod audit;
pub mod compare;
pub mod gps;
pub mod stats;
