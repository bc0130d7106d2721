//! The replay configuration: every parameter of the Victoria Park pipeline in one
//! serde-(de)serializable struct, loadable from TOML. `Default` gives the paper's values
//! (Section 5) where the paper gives them; the rest is documented field by field.

use std::path::Path;

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};

use crate::assoc::AssocConfig;
pub use crate::data::perturb::PerturbConfig;
pub use crate::data::satellite::{CanopyConfig, SatelliteConfig};
pub use crate::eval::gps::GpsConfig;
pub use crate::eval::protocol::EvaluationConfig;
pub use crate::landmarks::LandmarkConfig;
use crate::model::{BearingConvention, RangeBearing, VictoriaPark};
pub use crate::slam::divergence::DivergenceConfig;

/// Errors loading or validating a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}:{column}: {message}")]
    Parse {
        file: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{file}: {field}: {message}")]
    Invalid {
        file: String,
        field: String,
        message: String,
    },
    /// [`ConfigError::Invalid`] located in the text: line and column of the value.
    #[error("{file}:{line}:{column}: {field}: {message}")]
    InvalidAt {
        file: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
}

/// Noise of the Victoria Park filter. Paper (Section 5): σv = 0.8 m/s, σG = 1.8°,
/// σr = 1.5 m, σθ = 2.8°.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Standard deviation of the encoder speed (m/s).
    pub sigma_speed: f64,
    /// Standard deviation of the steering angle (degrees).
    pub sigma_steering_deg: f64,
    /// Standard deviation of the range (m).
    pub sigma_range: f64,
    /// Standard deviation of the bearing (degrees).
    pub sigma_bearing_deg: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            sigma_speed: 0.8,
            sigma_steering_deg: 1.8,
            sigma_range: 1.5,
            sigma_bearing_deg: 2.8,
        }
    }
}

impl NoiseConfig {
    /// Control noise `Q = diag(σv², σG²)`.
    pub fn Q(&self) -> Matrix2<f64> {
        let g = self.sigma_steering_deg.to_radians();
        Matrix2::new(self.sigma_speed.powi(2), 0.0, 0.0, g * g)
    }
}

/// Which detections the filter uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Detections farther than this (m) are ignored, and it is the sensor range r of the
    /// local association region (Eq. 7). The paper does not give it for Victoria Park;
    /// 40 m keeps the trunks whose position the laser resolves well (the detector reports
    /// up to 75 m).
    pub max_range: f64,
    /// Detections closer than this (m) are ignored.
    pub min_range: f64,
    /// A calibration of the laser, taken off every detection before the filter sees it (and
    /// before the range limits): a bias common to every range (m) and to every bearing
    /// (deg, the laser's yaw against the vehicle's axis), such as `vpslam smooth
    /// --range-bias estimate --bearing-bias estimate` finds. `decisions.csv` records the
    /// detections with it taken off. Default 0: the detections as recorded.
    pub range_bias_m: f64,
    pub bearing_bias_deg: f64,
    /// How long before its stamp each laser scan was taken (s): the frames are replayed at
    /// their stamp minus this, among the odometry ([`crate::data::Dataset::with_laser_delay`]),
    /// such as `vpslam smooth --laser-delay estimate` finds. `decisions.csv` and the
    /// trajectory record the delayed times. Default 0: the stamps as recorded.
    pub laser_delay_s: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            max_range: 40.0,
            min_range: 1.0,
            range_bias_m: 0.0,
            bearing_bias_deg: 0.0,
            laser_delay_s: 0.0,
        }
    }
}

/// Plot settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PlotConfig {
    pub satellite: SatelliteConfig,
}

/// Everything the Victoria Park replay needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub vehicle: VictoriaPark,
    pub noise: NoiseConfig,
    pub sensor: SensorConfig,
    pub assoc: AssocConfig,
    pub landmarks: LandmarkConfig,
    pub gps: GpsConfig,
    /// Perturbation of the log (clutter, field of view, missed detections, noise).
    pub perturb: PerturbConfig,
    /// The protocol the run is scored under.
    pub evaluation: EvaluationConfig,
    /// The divergence detector.
    pub divergence: DivergenceConfig,
    /// The full or the compressed EKF.
    pub ekf: crate::ekf::compressed::EkfConfig,
    pub plot: PlotConfig,
    pub canopy: CanopyConfig,
}

impl Config {
    /// The range-bearing sensor of the Victoria Park laser.
    pub fn sensor_model(&self) -> RangeBearing {
        RangeBearing::new(
            BearingConvention::Laser,
            self.noise.sigma_range,
            self.noise.sigma_bearing_deg.to_radians(),
            self.sensor.max_range,
        )
    }

    /// Parses a TOML configuration (`file` names it in errors) and validates it.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
            ConfigError::Parse {
                file: file.to_string(),
                line,
                column,
                // One line: toml's messages may continue on a second (`expected …`).
                message: e.message().trim().replace('\n', "; "),
            }
        })?;
        match cfg.validate(file) {
            Err(ConfigError::Invalid { file, field, message }) => match value_position(text, &field) {
                Some((line, column)) => Err(ConfigError::InvalidAt {
                    file,
                    line,
                    column,
                    field,
                    message,
                }),
                None => Err(ConfigError::Invalid { file, field, message }),
            },
            other => other.map(|()| cfg),
        }
    }

    /// Reads and validates a TOML configuration file.
    pub fn from_toml_file(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ConfigError::Io {
            file: file.clone(),
            source,
        })?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let valid = e.utf8_error().valid_up_to();
            // The prefix up to `valid` is UTF-8 by definition.
            let before = String::from_utf8_lossy(&e.as_bytes()[..valid]);
            let (line, column) = line_col(&before, before.len());
            ConfigError::Parse {
                file: file.clone(),
                line,
                column,
                message: "not UTF-8 text (a configuration is a TOML file)".into(),
            }
        })?;
        Config::from_toml_str(&text, &file)
    }

    /// The configuration as TOML (what `config.toml` of a run holds).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialize configuration: {e}\n"))
    }

    /// Checks every value is in range; the error names the field.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let bad = |field: &str, message: String| {
            Err(ConfigError::Invalid {
                file: file.to_string(),
                field: field.to_string(),
                message,
            })
        };
        let positive = [
            ("vehicle.wheel_base", self.vehicle.L),
            ("noise.sigma_speed", self.noise.sigma_speed),
            ("noise.sigma_steering_deg", self.noise.sigma_steering_deg),
            ("noise.sigma_range", self.noise.sigma_range),
            ("noise.sigma_bearing_deg", self.noise.sigma_bearing_deg),
            ("sensor.max_range", self.sensor.max_range),
            ("gps.max_speed", self.gps.max_speed),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("must be a positive finite number, found {v}"));
            }
        }
        for (field, v) in [
            ("vehicle.encoder_offset", self.vehicle.H),
            ("vehicle.laser_ahead", self.vehicle.a),
            ("vehicle.laser_left", self.vehicle.b),
            ("sensor.min_range", self.sensor.min_range),
            ("gps.min_dt", self.gps.min_dt),
            ("gps.reacquire_gap_s", self.gps.reacquire_gap_s),
            ("gps.reacquire_tolerance_m", self.gps.reacquire_tolerance_m),
        ] {
            if !v.is_finite() {
                return bad(field, format!("must be finite, found {v}"));
            }
        }
        for (field, v, limit) in [
            ("sensor.range_bias_m", self.sensor.range_bias_m, 10.0),
            ("sensor.bearing_bias_deg", self.sensor.bearing_bias_deg, 30.0),
            ("sensor.laser_delay_s", self.sensor.laser_delay_s, 1.0),
        ] {
            if !(v.is_finite() && v.abs() < limit) {
                return bad(
                    field,
                    format!("must be a finite number within ±{limit}, found {v}"),
                );
            }
        }
        if self.sensor.min_range < 0.0 || self.sensor.min_range >= self.sensor.max_range {
            return bad(
                "sensor.min_range",
                format!("must be in [0, max_range), found {}", self.sensor.min_range),
            );
        }
        if let Err((field, message)) = self.assoc.check() {
            return bad(&format!("assoc.{field}"), message);
        }
        for (field, v) in [
            ("gps.min_dt", self.gps.min_dt),
            ("gps.reacquire_gap_s", self.gps.reacquire_gap_s),
            ("gps.reacquire_tolerance_m", self.gps.reacquire_tolerance_m),
        ] {
            if v < 0.0 {
                return bad(field, format!("must be >= 0, found {v}"));
            }
        }
        if self.gps.reacquire_gap_s > 0.0 && self.gps.reacquire_confirm == 0 {
            return bad(
                "gps.reacquire_confirm",
                "must be at least 1 while the reacquisition rule is on (reacquire_gap_s > 0)".into(),
            );
        }
        if let Err((field, message)) = self.landmarks.check() {
            return bad(&format!("landmarks.{field}"), message);
        }
        if let Err((field, message)) = self.perturb.check() {
            return bad(field, message);
        }
        if let Err((field, message)) = self.evaluation.check() {
            return bad(field, message);
        }
        if let Err((field, message)) = self.divergence.check() {
            return bad(field, message);
        }
        if let Err((field, message)) = self.ekf.check() {
            return bad(field, message);
        }
        let d = self.assoc.ocdjcbb.compensation_distance;
        if self.ekf.mode == crate::ekf::compressed::EkfMode::Compressed && self.ekf.area_margin_m < d {
            return bad(
                "ekf.area_margin_m",
                format!(
                    "must be at least ocdjcbb.compensation_distance ({d} m) with the compressed EKF (OCDJCBB's local region reaches range + d), found {}",
                    self.ekf.area_margin_m
                ),
            );
        }
        let sat = &self.plot.satellite;
        if let Some(f) = &sat.file {
            if f.as_os_str().is_empty() {
                return bad(
                    "plot.satellite.file",
                    "must not be empty (leave it out for the data folder's copy)".into(),
                );
            }
        }
        if sat.pixels.iter().any(|&p| p == 0 || p > 100_000) {
            return bad(
                "plot.satellite.pixels",
                format!("must be two sizes in 1…100000 px, found {:?}", sat.pixels),
            );
        }
        if !(sat.rotation_deg.is_finite() && sat.rotation_deg.abs() <= 360.0) {
            return bad(
                "plot.satellite.rotation_deg",
                format!(
                    "must be a finite angle in [-360, 360] degrees, found {}",
                    sat.rotation_deg
                ),
            );
        }
        let [x0, x1, y0, y1] = sat.extent;
        if !(sat.extent.iter().all(|v| v.is_finite()) && x1 > x0 && y1 > y0) {
            return bad(
                "plot.satellite.extent",
                format!("must be finite [x_min, x_max, y_min, y_max] with x_min < x_max and y_min < y_max, found {:?}", sat.extent),
            );
        }
        if !(0.0..1.0).contains(&sat.fade) {
            return bad(
                "plot.satellite.fade",
                format!("must be in [0, 1), found {}", sat.fade),
            );
        }
        let c = &self.canopy;
        if !(c.tolerance_m.is_finite() && (0.0..=50.0).contains(&c.tolerance_m)) {
            return bad(
                "canopy.tolerance_m",
                format!("must be in [0, 50] m, found {}", c.tolerance_m),
            );
        }
        if c.random_points == 0 || c.random_points > 10_000_000 {
            return bad(
                "canopy.random_points",
                format!("must be in 1…10000000, found {}", c.random_points),
            );
        }
        Ok(())
    }
}

/// Line and column of the value of `field` (dotted path, e.g. `noise.sigma_range`) in
/// the TOML `text`, when it is written there.
fn value_position(text: &str, field: &str) -> Option<(usize, usize)> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let mut keys = field.split('.');
    let mut item = doc.get(keys.next()?)?;
    for key in keys {
        item = item.as_table_like()?.get(key)?;
    }
    Some(line_col(text, item.span()?.start))
}

/// 1-based line and column of byte offset `pos` in `text`.
pub fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let mut pos = pos.min(text.len());
    while !text.is_char_boundary(pos) {
        pos -= 1;
    }
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map(|l| l.chars().count()).unwrap_or(0) + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The anytime limit is written `time_limit_ms`, named apart from the real-time budget;
    /// a run folder's config.toml from before still reads, and a steps.csv or summary.json
    /// with the old `budget_hit` names too.
    #[test]
    fn the_anytime_limit_reads_under_its_old_name() {
        let cfg = Config::from_toml_str("[assoc]\ntime_budget_ms = 5.0\n", "old.toml").expect("old name");
        assert_eq!(cfg.assoc.time_limit_ms, Some(5.0));
        assert!(cfg.to_toml().contains("time_limit_ms = 5.0"));
        assert!(
            !cfg.to_toml().contains("budget"),
            "no budget in [assoc]: {}",
            cfg.to_toml()
        );
        let csv = "time,measurements,map_features,local_features,groups,matched,new,rejected,assoc_ms,step_ms,budget_hit\n1.5,3,10,4,1,2,1,0,0.1,0.2,true\n";
        let rows: Vec<crate::replay::StepRow> = csv::Reader::from_reader(csv.as_bytes())
            .deserialize()
            .collect::<Result<_, _>>()
            .expect("old steps.csv");
        assert!(rows[0].search_stopped);
        let mut json = serde_json::to_value(crate::replay::Summary::default()).expect("json");
        let m = json.as_object_mut().expect("object");
        let n = m.remove("search_stopped_steps").expect("new name written");
        m.insert("budget_hit_steps".into(), serde_json::json!(7));
        assert_eq!(n, serde_json::json!(0));
        let back: crate::replay::Summary = serde_json::from_value(json).expect("old summary.json");
        assert_eq!(back.search_stopped_steps, 7);
    }

    #[test]
    fn default_round_trips_through_toml() {
        let cfg = Config::default();
        let back = Config::from_toml_str(&cfg.to_toml(), "x.toml").expect("default config parses");
        assert_eq!(back, cfg);
    }

    #[test]
    fn unknown_key_is_an_error_with_position() {
        let e = Config::from_toml_str("[noise]\nsigma_sped = 1.0\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:2:1:"), "{e}");
        assert!(e.contains("sigma_sped"), "{e}");
    }

    #[test]
    fn wrong_type_and_out_of_range_are_errors() {
        let e = Config::from_toml_str("[noise]\nsigma_range = \"big\"\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:2:"), "{e}");
        let e = Config::from_toml_str("[noise]\nsigma_range = -1.0\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("noise.sigma_range"), "{e}");
        let e = Config::from_toml_str("[assoc]\njoint_confidence = 1.5\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("assoc.joint_confidence"), "{e}");
    }

    #[test]
    fn partial_file_keeps_defaults() {
        let cfg = Config::from_toml_str("[sensor]\nmax_range = 30.0\n", "c.toml").expect("parses");
        assert_eq!(cfg.sensor.max_range, 30.0);
        assert_eq!(cfg.noise, NoiseConfig::default());
    }
}
