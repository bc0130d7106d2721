//! Trajectories in the TUM format, which evo (`evo_ape tum REF EST`) and most trajectory
//! tools read: one pose per line, `timestamp tx ty tz qx qy qz qw`, single spaces, `\n`
//! line ends, no header. A planar pose `(x, y, yaw)` is written with `z = 0` and the unit
//! quaternion of a rotation by `yaw` about z, `(0, 0, sin(yaw/2), cos(yaw/2))`.
//!
//! Numbers are printed in Rust's shortest round-trip form (`{}` of `f64`): reading the file
//! back as `f64` gives exactly the time and position written, and the same bytes come out
//! for the same poses.

use std::fmt::Write;

/// A planar pose at a time: position (m) and heading (rad, from the x axis).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarPose {
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// A pose that cannot be written (TUM readers reject `NaN` and `inf`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("pose {index} (t = {time}): {field} is {value}, expected a finite number")]
pub struct TumError {
    /// 0-based index of the pose.
    pub index: usize,
    pub time: f64,
    pub field: &'static str,
    pub value: f64,
}

/// The poses as the text of a TUM file.
///
/// ```
/// use vpslam::eval::tum::{format, PlanarPose};
///
/// let text = format(&[PlanarPose { time: 0.5, x: 1.25, y: -2.0, yaw: std::f64::consts::PI }])?;
/// assert_eq!(text, "0.5 1.25 -2 0 0 0 1 0.00000000000000006123233995736766\n");
/// # Ok::<(), vpslam::eval::tum::TumError>(())
/// ```
pub fn format(poses: &[PlanarPose]) -> Result<String, TumError> {
    let mut out = String::with_capacity(poses.len() * 80);
    for (index, p) in poses.iter().enumerate() {
        for (field, value) in [("time", p.time), ("x", p.x), ("y", p.y), ("yaw", p.yaw)] {
            if !value.is_finite() {
                return Err(TumError {
                    index,
                    time: p.time,
                    field,
                    value,
                });
            }
        }
        let (qz, qw) = (p.yaw / 2.0).sin_cos();
        // Writing to a String cannot fail.
        let _ = writeln!(out, "{} {} {} 0 0 0 {qz} {qw}", p.time, p.x, p.y);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn parse(line: &str) -> Vec<f64> {
        line.split(' ').map(|v| v.parse().unwrap()).collect()
    }

    #[test]
    fn round_trips_every_number_and_the_heading() {
        let poses: Vec<PlanarPose> = (0..200)
            .map(|k| {
                let k = k as f64;
                PlanarPose {
                    time: 0.1 * k + 1e-9,
                    x: (k * 0.37).sin() * 1e3 / 7.0,
                    y: -(k * 1.3).cos() / 3.0,
                    yaw: (k * 0.77) % 6.0 - 3.0,
                }
            })
            .collect();
        let text = format(&poses).unwrap();
        assert_eq!(text.lines().count(), poses.len());
        assert!(text.ends_with('\n') && !text.contains("  ") && !text.contains('e'));
        for (line, p) in text.lines().zip(&poses) {
            let v = parse(line);
            assert_eq!(v.len(), 8, "{line}");
            assert_eq!((v[0], v[1], v[2]), (p.time, p.x, p.y));
            assert_eq!((v[3], v[4], v[5]), (0.0, 0.0, 0.0));
            assert!((v[6].hypot(v[7]) - 1.0).abs() < 1e-15);
            let yaw = 2.0 * v[6].atan2(v[7]);
            assert!((yaw - p.yaw).abs() < 1e-14, "{yaw} vs {}", p.yaw);
        }
        assert_eq!(format(&poses).unwrap(), text);
    }

    #[test]
    fn non_finite_values_are_errors() {
        let ok = PlanarPose {
            time: 1.0,
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        };
        let bad = PlanarPose { y: f64::NAN, ..ok };
        let e = format(&[ok, bad]).unwrap_err();
        assert_eq!((e.index, e.field), (1, "y"));
        assert_eq!(
            e.to_string(),
            "pose 1 (t = 1): y is NaN, expected a finite number"
        );
        assert!(format(&[PlanarPose {
            time: f64::INFINITY,
            ..ok
        }])
        .is_err());
        assert_eq!(format(&[]).unwrap(), "");
    }
}
