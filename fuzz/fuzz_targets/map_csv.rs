//! The CSV map reader on arbitrary bytes: never panics; points are finite; errors name
//! the file.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use vpslam::data::maps;

fuzz_target!(|data: &[u8]| {
    match maps::parse_map_csv(data, Path::new("map.csv")) {
        Ok(points) => assert!(points.iter().all(|p| p[0].is_finite() && p[1].is_finite())),
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with("map.csv"), "{m}");
        }
    }
});
