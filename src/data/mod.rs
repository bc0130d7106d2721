//! The Victoria Park dataset in its three distributions. TODO(helper-data): implement.

use std::path::PathBuf;

use serde::Serialize;

/// One odometry sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Odometry {
    /// Time (s).
    pub time: f64,
    /// Speed of the rear-left encoder wheel (m/s).
    pub speed: f64,
    /// Steering angle (rad).
    pub steering: f64,
}

/// One tree detection in the laser frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Detection {
    /// Range to the trunk centre (m).
    pub range: f64,
    /// Bearing (rad, laser frame: 0 right, π/2 ahead, π left).
    pub bearing: f64,
    /// Trunk diameter (m).
    pub diameter: f64,
}

/// One laser frame and the trees detected in it (possibly none).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LaserFrame {
    pub time: f64,
    pub detections: Vec<Detection>,
}

/// One GPS fix in local metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GpsFix {
    pub time: f64,
    pub x: f64,
    pub y: f64,
}

/// One event of the merged stream, in processing order.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Odometry(Odometry),
    Laser(LaserFrame),
    Gps(GpsFix),
}

/// Which distribution a data folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DataFormat {
    Detections,
    Ascii,
    Matlab,
}

/// A loaded dataset: the merged event stream.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub format: DataFormat,
    pub dir: PathBuf,
    pub events: Vec<Event>,
}

/// TEMPORARY signature placeholder until the data branch lands.
pub fn load(dir: &std::path::Path, format: Option<DataFormat>) -> anyhow::Result<Dataset> {
    let _ = (dir, format);
    todo!()
}
