//! The MAT 5 reader on arbitrary bytes, through every entry point (variables, one
//! numeric variable, `aa3_dr`, `aa3_gpsx`, `aa3_lsr2`, simulator maps). When the first
//! byte is odd, the rest follows a valid 128-byte header (little- or big-endian by bit
//! 1), so the fuzzer spends its time on data elements rather than on finding the header.
//! Never panic; what parses is finite and time-ordered; errors name the file.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use vpslam::data::{maps, matlab, DataError};
use vpslam::detect::BEAMS;

fn header(big: bool) -> Vec<u8> {
    let mut h = b"MATLAB 5.0 MAT-file, vpslam fuzz".to_vec();
    h.resize(124, b' ');
    if big {
        h.extend_from_slice(&[0x01, 0x00, b'M', b'I']);
    } else {
        h.extend_from_slice(&[0x00, 0x01, b'I', b'M']);
    }
    h
}

fn check_err(e: &DataError) {
    let m = e.to_string();
    assert!(m.starts_with("f.mat"), "{m}");
}

fuzz_target!(|data: &[u8]| {
    let bytes: Vec<u8> = match data.first() {
        Some(&b) if b & 1 == 1 => {
            let mut v = header(b & 2 == 2);
            v.extend_from_slice(&data[1..]);
            v
        }
        _ => data.to_vec(),
    };
    let f = Path::new("f.mat");
    match matlab::parse_variables(&bytes, f) {
        Ok(vars) => {
            for v in &vars {
                if let Ok(a) = matlab::parse_numeric(&bytes, f, &v.name) {
                    assert_eq!(a.data.len(), a.rows * a.cols);
                }
            }
        }
        Err(e) => check_err(&e),
    }
    match matlab::parse_dr(&bytes, f) {
        Ok(v) => {
            assert!(v.windows(2).all(|w| w[0].time <= w[1].time));
            assert!(v.iter().all(|o| o.time.is_finite() && o.speed.is_finite() && o.steering.is_finite()));
        }
        Err(e) => check_err(&e),
    }
    match matlab::parse_gpsx(&bytes, f) {
        Ok(v) => assert!(v.iter().all(|g| g.time.is_finite() && g.x.is_finite() && g.y.is_finite())),
        Err(e) => check_err(&e),
    }
    let mut scans = 0;
    let r = matlab::for_each_scan(&bytes, f, |_, t, ranges| {
        assert!(t.is_finite());
        assert_eq!(ranges.len(), BEAMS);
        assert!(ranges.iter().all(|r| (0.0..=81.91).contains(r)));
        scans += 1;
        Ok(())
    });
    match r {
        Ok(n) => assert_eq!(n, scans),
        Err(e) => check_err(&e),
    }
    if let Err(e) = matlab::parse_laser(&bytes, f) {
        check_err(&e);
    }
    match maps::parse_map_mat(&bytes, f) {
        Ok((lm, wp)) => assert!(lm.iter().chain(&wp).all(|p| p[0].is_finite() && p[1].is_finite())),
        Err(e) => check_err(&e),
    }
});
