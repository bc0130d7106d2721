//! The records of a run folder (`steps.csv`, `trajectory.csv`, `map.csv`,
//! `summary.json`).

use serde::{Deserialize, Serialize};

use crate::assoc::Decision;
use crate::eval::gps::GpsErrors;
use crate::eval::stats::TimeStats;

/// One laser frame of `steps.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    pub time: f64,
    pub measurements: usize,
    pub map_features: usize,
    pub local_features: usize,
    pub groups: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    pub assoc_ms: f64,
    pub step_ms: f64,
}

/// One pose of `trajectory.csv`: the laser pose and its 3×3 covariance (upper triangle).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub phi: f64,
    pub p_xx: f64,
    pub p_xy: f64,
    pub p_xphi: f64,
    pub p_yy: f64,
    pub p_yphi: f64,
    pub p_phiphi: f64,
}

/// One landmark of `map.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapRow {
    pub id: u64,
    pub x: f64,
    pub y: f64,
    pub sxx: f64,
    pub sxy: f64,
    pub syy: f64,
    /// Times observed (the creating measurement included).
    pub observed: u32,
    /// Still tentative (landmark management on, not yet confirmed).
    pub tentative: bool,
}

/// Decisions of one or many frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionCounts {
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
}

impl DecisionCounts {
    pub fn of(decisions: &[Decision]) -> Self {
        let mut c = DecisionCounts::default();
        for d in decisions {
            match d {
                Decision::Matched(_) => c.matched += 1,
                Decision::New => c.new += 1,
                Decision::Rejected => c.rejected += 1,
            }
        }
        c
    }
    pub fn add(&mut self, o: &DecisionCounts) {
        self.matched += o.matched;
        self.new += o.new;
        self.rejected += o.rejected;
    }
    pub fn total(&self) -> usize {
        self.matched + self.new + self.rejected
    }
}

/// GPS errors as `summary.json` reports them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpsSummary {
    pub rmse: f64,
    pub max: f64,
    pub mean_abs_x: f64,
    pub mean_abs_y: f64,
    pub fixes_used: usize,
    pub outliers: usize,
}

impl From<GpsErrors> for GpsSummary {
    fn from(e: GpsErrors) -> Self {
        GpsSummary {
            rmse: e.rmse,
            max: e.max,
            mean_abs_x: e.mean_abs_x,
            mean_abs_y: e.mean_abs_y,
            fixes_used: e.fixes_used,
            outliers: e.outliers,
        }
    }
}

/// `summary.json` of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub assoc: String,
    /// Which distribution of the dataset was replayed (`detections`, `ascii`, `matlab`).
    pub data_format: String,
    /// Laser frames processed.
    pub scans: usize,
    pub odometry: usize,
    pub gps: usize,
    /// Detections in the processed frames (before the range limits).
    pub detections: usize,
    /// Detections inside the range limits: each gets one decision.
    pub measurements_used: usize,
    /// Final map size.
    pub landmarks: usize,
    /// Tentative landmarks removed by landmark management.
    pub landmarks_removed: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    /// Errors against GPS after the rigid fit (`null` when there were too few fixes).
    pub gps_error_m: Option<GpsSummary>,
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    pub budget_ms: f64,
    /// Steps whose association time exceeded the budget.
    pub over_budget_steps: usize,
    /// Steps whose whole step time exceeded the budget.
    pub over_budget_steps_step: usize,
    pub wall_s: f64,
    pub version: String,
    /// Share of the final map's landmarks on tree canopy in the satellite image
    /// (`vpslam::plot::satellite`); absent when the run was made without the image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_share: Option<f64>,
    /// The same share for random points over the bounding box of the landmarks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_share_random: Option<f64>,
}
