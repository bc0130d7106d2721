//! The detections set parsers (`inputs.dat`, `measurements.dat`, `gps.dat`) on arbitrary
//! bytes: never panic; what parses is finite, time-ordered and (detections) inside the
//! laser's field of view; errors name the file.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use vpslam::data::{detections, DataError};

fn check_err(e: &DataError) {
    let m = e.to_string();
    assert!(m.starts_with("inputs.dat"), "error does not name the file: {m}");
}

fuzz_target!(|data: &[u8]| {
    let f = Path::new("inputs.dat");
    match detections::parse_inputs(data, f) {
        Ok(v) => {
            assert!(!v.is_empty());
            assert!(v.iter().all(|o| o.time.is_finite() && o.speed.is_finite() && o.steering.is_finite()));
            assert!(v.windows(2).all(|w| w[0].time <= w[1].time));
        }
        Err(e) => check_err(&e),
    }
    match detections::parse_measurements(data, f) {
        Ok(frames) => {
            assert!(!frames.is_empty());
            assert!(frames.iter().all(|fr| !fr.detections.is_empty() && fr.time.is_finite()));
            // Equal times are one frame, so frame times strictly increase.
            assert!(frames.windows(2).all(|w| w[0].time < w[1].time));
            for d in frames.iter().flat_map(|fr| &fr.detections) {
                assert!(d.range.is_finite() && d.range >= 0.0);
                assert!((0.0..=std::f64::consts::PI).contains(&d.bearing));
                assert!(d.diameter.is_finite() && d.diameter >= 0.0);
            }
        }
        Err(e) => check_err(&e),
    }
    match detections::parse_gps(data, f) {
        Ok(v) => {
            assert!(v.iter().all(|g| g.time.is_finite() && g.x.is_finite() && g.y.is_finite()));
            assert!(v.windows(2).all(|w| w[0].time <= w[1].time));
        }
        Err(e) => check_err(&e),
    }
});
