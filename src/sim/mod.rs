//! Bailey-style SLAM simulator with association ground truth (the paper's Section 4).
//!
//! The simulation follows Tim Bailey's `ekfslam_v1` (OpenSLAM), which the paper builds on:
//! a vehicle follows way points with a bicycle model (Eq. 21) and noise-free controls; the
//! filter receives the controls with fresh Gaussian noise at every control step; every
//! `observe_every`-th control step the vehicle measures range and bearing (Eq. 22) to every
//! landmark in its forward half-disc. Each measurement carries the index of the landmark it
//! came from, which is the ground truth the association metrics (Eqs. 23–27, see
//! [`crate::eval::metrics`]) are computed against.
//!
//! Differences from Bailey's MATLAB, all deliberate:
//! - Observations are scheduled with an integer step counter, every 8th control step:
//!   exactly 5 Hz. Bailey accumulates `dt = 0.025` in a float and observes when the sum
//!   reaches 0.2 s; in double precision eight steps sum to 0.19999999999999998, so his code
//!   actually observes every 9th step (4.44 Hz).
//! - Noisy bearings are wrapped to (−π, π].
//! - Optional clutter (false detections) and missed detections, both off by default as in the
//!   paper.
//!
//! Layout:
//! - [`SimConfig`]: the paper's Table II, Bailey's defaults where the paper is silent.
//! - [`map`]: [`SimMap`] (landmarks and way points), CSV loader, the embedded default map.
//! - [`simulator`]: the [`Simulator`] stepper yielding one [`SimStep`] per control step.
//! - [`run`]: one EKF-SLAM run against ground truth ([`run_once`]).
//! - [`montecarlo`]: many runs of several methods in parallel ([`monte_carlo`]; any
//!   [`crate::assoc::Associator`], e.g. one written outside this crate, with
//!   [`monte_carlo_with`]).
//!
//! ```
//! use std::time::Duration;
//! use vpslam::assoc::{build, AssocConfig};
//! use vpslam::sim::{run_once, EvalConfig, FakeClock, SimConfig, SimMap, Simulator, SlamParams};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let map = SimMap::from_arrays(
//!     "square",
//!     &[[15.0, 5.0], [25.0, -5.0], [35.0, 15.0], [25.0, 35.0], [5.0, 25.0], [-5.0, 10.0]],
//!     &[[30.0, 0.0], [30.0, 30.0], [0.0, 30.0], [0.0, 0.0]],
//! )?;
//! let cfg = SimConfig { loops: 1, ..SimConfig::default() };
//!
//! // The simulator alone: one step per control period, a scan every 8th.
//! let mut scans = 0;
//! for step in Simulator::new(&map, &cfg, 7)? {
//!     if let Some(obs) = &step.observations {
//!         scans += 1;
//!         assert!(obs.iter().all(|o| o.z.x < cfg.max_range && o.landmark.is_some()));
//!     }
//! }
//! assert!(scans > 100);
//!
//! // A whole EKF-SLAM run with JCBB, scored against the ground truth.
//! let jcbb = build("jcbb", &AssocConfig::default())?;
//! let clock = FakeClock::new(Duration::from_micros(1));
//! let slam = SlamParams::from_sim(&cfg);
//! let run = run_once(&map, &cfg, &slam, &EvalConfig::default(), jcbb.as_ref(), 7.into(), &clock)?;
//! assert_eq!(run.steps.len(), scans);
//! assert!(run.counts.rates().aa > 0.9);
//! # Ok(())
//! # }
//! ```

pub mod map;
pub mod montecarlo;
pub mod report;
pub mod run;
pub mod simulator;
pub mod stress;
pub mod stress_report;

use serde::{Deserialize, Serialize};

use crate::assoc::AssocError;
use crate::ekf::EkfError;
use crate::eval::metrics::MetricsError;
use crate::model::SteeringForm;

pub use map::SimMap;
pub use montecarlo::{monte_carlo, monte_carlo_with, Method, StudyConfig, StudyResult};
pub use run::{
    run_once, run_once_until, Clock, EvalConfig, FakeClock, MonotonicClock, RunResult, SlamParams,
};
pub use simulator::{RunSeed, SimObservation, SimStep, Simulator};

/// In which order the measurements of one scan are listed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationOrder {
    /// Real detections in landmark index order (what Bailey's `get_visible_landmarks`
    /// returns), then clutter in the order it was drawn. The default.
    #[default]
    LandmarkIndex,
    /// All measurements (real and clutter) sorted by measured bearing, right to left, as a
    /// scanning sensor would report them; ties by range.
    Bearing,
}

/// Simulator parameters. `Default` is the paper's Table II, with Bailey's `ekfslam_v1`
/// defaults where the paper is silent. Angles are given in degrees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Vehicle speed V (m/s). Table II: 3.
    pub speed: f64,
    /// Maximum steering angle (deg). Table II: 30.
    pub max_steering_deg: f64,
    /// Maximum steering rate (deg/s). Bailey: 20 (the paper is silent).
    pub max_steering_rate_deg: f64,
    /// Wheel base L (m). Table II: 2.25 (Bailey uses 4).
    pub wheel_base: f64,
    /// Steering-to-yaw-rate form, used by both truth and filter. Default
    /// [`SteeringForm::Sin`], Bailey's `vehicle_model`; the paper's Eq. 21 writes `tan`.
    pub steering: SteeringForm,
    /// Control noise σV (m/s). Table II: 0.3.
    pub sigma_speed: f64,
    /// Control noise σG (deg). Table II: 3.
    pub sigma_steering_deg: f64,
    /// Observation noise σr (m). Table II: 0.1.
    pub sigma_range: f64,
    /// Observation noise σb (deg). Table II: 1.
    pub sigma_bearing_deg: f64,
    /// Control period Δt (s). Table II: 40 Hz, 0.025 s.
    pub dt: f64,
    /// Observe every this many control steps. 8 gives Table II's 5 Hz exactly (see the
    /// module docs for why Bailey's MATLAB observes every 9th).
    pub observe_every: usize,
    /// Maximum sensor range (m). Table II: 30.
    pub max_range: f64,
    /// A way point counts as reached within this distance (m). Bailey: 1.
    pub waypoint_radius: f64,
    /// Loops of the way-point list. Bailey: 2.
    pub loops: usize,
    /// Start pose `[x, y, φ]` (m, m, rad). Paper: (0, 0, 0).
    pub start_pose: [f64; 3],
    /// Mean number of clutter measurements per scan (Poisson), uniform in area over the
    /// field of view (the forward half-disc), at most 1000. Default 0: off, as in the paper.
    pub clutter_mean: f64,
    /// Probability that a visible landmark is detected. Default 1: no misses, as in the paper.
    pub detection_probability: f64,
    /// Order of the measurements of a scan. Default: landmark index order (Bailey's).
    pub observation_order: ObservationOrder,
    /// Safety limit on control steps: a way point inside the vehicle's turning circle can be
    /// orbited forever. Default 1 000 000 (almost 7 h of simulated driving); the two loops of
    /// the example maps take about 16 000.
    pub max_control_steps: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            speed: 3.0,
            max_steering_deg: 30.0,
            max_steering_rate_deg: 20.0,
            wheel_base: 2.25,
            steering: SteeringForm::Sin,
            sigma_speed: 0.3,
            sigma_steering_deg: 3.0,
            sigma_range: 0.1,
            sigma_bearing_deg: 1.0,
            dt: 0.025,
            observe_every: 8,
            max_range: 30.0,
            waypoint_radius: 1.0,
            loops: 2,
            start_pose: [0.0, 0.0, 0.0],
            clutter_mean: 0.0,
            detection_probability: 1.0,
            observation_order: ObservationOrder::LandmarkIndex,
            max_control_steps: 1_000_000,
        }
    }
}

impl SimConfig {
    /// Maximum steering angle in radians.
    pub fn max_steering(&self) -> f64 {
        self.max_steering_deg.to_radians()
    }
    /// Maximum steering rate in rad/s.
    pub fn max_steering_rate(&self) -> f64 {
        self.max_steering_rate_deg.to_radians()
    }
    /// Control noise σG in radians.
    pub fn sigma_steering(&self) -> f64 {
        self.sigma_steering_deg.to_radians()
    }
    /// Observation noise σb in radians.
    pub fn sigma_bearing(&self) -> f64 {
        self.sigma_bearing_deg.to_radians()
    }

    /// Checks every parameter; the error names the field and what is wrong.
    pub fn validate(&self) -> Result<(), SimError> {
        let positive = [
            ("speed", self.speed),
            ("max_steering_deg", self.max_steering_deg),
            ("max_steering_rate_deg", self.max_steering_rate_deg),
            ("wheel_base", self.wheel_base),
            ("dt", self.dt),
            ("max_range", self.max_range),
            ("waypoint_radius", self.waypoint_radius),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::InvalidConfig(format!(
                    "`{name}` must be a finite number > 0, found {v}"
                )));
            }
        }
        let non_negative = [
            ("sigma_speed", self.sigma_speed),
            ("sigma_steering_deg", self.sigma_steering_deg),
            ("sigma_range", self.sigma_range),
            ("sigma_bearing_deg", self.sigma_bearing_deg),
            ("clutter_mean", self.clutter_mean),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::InvalidConfig(format!(
                    "`{name}` must be a finite number ≥ 0, found {v}"
                )));
            }
        }
        if self.clutter_mean > 1000.0 {
            return Err(SimError::InvalidConfig(format!(
                "`clutter_mean` above 1000 per scan is surely a mistake, found {}",
                self.clutter_mean
            )));
        }
        if self.max_steering_deg >= 90.0 {
            return Err(SimError::InvalidConfig(format!(
                "`max_steering_deg` must be below 90, found {}",
                self.max_steering_deg
            )));
        }
        if !(0.0..=1.0).contains(&self.detection_probability) {
            return Err(SimError::InvalidConfig(format!(
                "`detection_probability` must be in [0, 1], found {}",
                self.detection_probability
            )));
        }
        if self.observe_every == 0 {
            return Err(SimError::InvalidConfig(
                "`observe_every` must be at least 1".into(),
            ));
        }
        if self.loops == 0 {
            return Err(SimError::InvalidConfig("`loops` must be at least 1".into()));
        }
        if self.max_control_steps == 0 {
            return Err(SimError::InvalidConfig(
                "`max_control_steps` must be at least 1".into(),
            ));
        }
        if self.start_pose.iter().any(|v| !v.is_finite()) {
            return Err(SimError::InvalidConfig(format!(
                "`start_pose` must be finite, found {:?}",
                self.start_pose
            )));
        }
        Ok(())
    }
}

/// Errors of the simulator, a SLAM run or a study.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulator configuration: {0}")]
    InvalidConfig(String),
    #[error("invalid map: {0}")]
    InvalidMap(String),
    #[error("{path}: {message}")]
    MapFile { path: String, message: String },
    #[error(
        "the vehicle did not finish its way-point loops within {0} control steps \
         (is a way point inside the turning circle? raise `max_control_steps` otherwise)"
    )]
    StepLimit(usize),
    #[error("association failed at control step {step}: {source}")]
    Assoc { step: usize, source: AssocError },
    #[error("associator `{method}` at control step {step}: {message}")]
    BadAssociation {
        method: String,
        step: usize,
        message: String,
    },
    #[error("EKF failed at control step {step}: {source}")]
    Ekf { step: usize, source: EkfError },
    #[error("health check failed at control step {step}: {source}")]
    Health {
        step: usize,
        source: crate::ekf::HealthError,
    },
    #[error("metrics at control step {step}: {source}")]
    Metrics { step: usize, source: MetricsError },
    #[error("thread pool: {0}")]
    ThreadPool(String),
    #[error("{0}")]
    Export(String),
}
