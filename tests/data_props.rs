//! Property tests: no parser panics on arbitrary bytes or on mutated valid input, and
//! what parses is finite and ordered.

mod common;

use std::path::Path;

use common::{class, MatWriter, Storage};
use proptest::prelude::*;
use vpslam::data::{ascii, detections, maps, matlab, DataError};
use vpslam::detect::{detect, BEAMS};

/// Every text and MAT entry point on the same bytes; returns how many accepted them.
fn all_parsers(bytes: &[u8]) -> usize {
    let f = Path::new("f");
    let mut ok = 0;
    let mut count = |r: Result<(), DataError>| ok += r.is_ok() as usize;
    count(ascii::parse_sensors_manager(bytes, f).map(|_| ()));
    count(ascii::parse_drs(bytes, f).map(|v| assert!(v.windows(2).all(|w| w[0].time <= w[1].time))));
    count(ascii::parse_gps(bytes, f).map(|v| assert!(v.iter().all(|g| g.x.is_finite() && g.y.is_finite()))));
    count(ascii::parse_laser(bytes, f).map(|_| ()));
    count(detections::parse_inputs(bytes, f).map(|v| assert!(v.iter().all(|o| o.speed.is_finite()))));
    count(
        detections::parse_measurements(bytes, f)
            .map(|v| assert!(v.iter().all(|fr| !fr.detections.is_empty()))),
    );
    count(detections::parse_gps(bytes, f).map(|_| ()));
    count(matlab::parse_variables(bytes, f).map(|_| ()));
    count(matlab::parse_numeric(bytes, f, "x").map(|_| ()));
    count(matlab::parse_dr(bytes, f).map(|_| ()));
    count(matlab::parse_gpsx(bytes, f).map(|_| ()));
    count(matlab::parse_laser(bytes, f).map(|_| ()));
    count(maps::parse_map_mat(bytes, f).map(|_| ()));
    count(maps::parse_map_csv(bytes, f).map(|_| ()));
    ok
}

const VALID_LINES: &[&str] = &[
    "0.973\t 0.000\t-0.0011\r\n",
    "     0.852   20.46202    0.88575    0.35404\n",
    "0.852\t3\t1\r\n",
    "     0.000     -2.023     -1.923\n",
];

/// A valid small MAT-file to mutate.
fn valid_mat() -> Vec<u8> {
    let mut w = MatWriter::new(false);
    w.variable("x", class::DOUBLE, 2, 2, Storage::Int32, &[1.0, 2.0, 3.0, 4.0]);
    w.variable("time", class::DOUBLE, 3, 1, Storage::Int32, &[1.0, 2.0, 3.0]);
    w.variable("speed", class::DOUBLE, 3, 1, Storage::Double, &[1.0, 2.0, 3.0]);
    w.variable("steering", class::DOUBLE, 3, 1, Storage::Int8, &[1.0, 2.0, 3.0]);
    w.variable("TLsr", class::UINT32, 1, 1, Storage::UInt32, &[5.0]);
    w.variable(
        "LASER",
        class::UINT16,
        1,
        BEAMS,
        Storage::UInt16,
        &[1000.0; BEAMS],
    );
    w.variable("lm", class::DOUBLE, 2, 1, Storage::Double, &[1.0, 2.0]);
    w.variable("wp", class::DOUBLE, 2, 1, Storage::Double, &[1.0, 2.0]);
    w.finish()
}

#[derive(Clone, Debug)]
enum Mutation {
    Replace(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Truncate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Replace(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::Delete),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

fn apply(mut bytes: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        let n = bytes.len().max(1);
        match *m {
            Mutation::Replace(i, b) if !bytes.is_empty() => bytes[i % n] = b,
            Mutation::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), b),
            Mutation::Delete(i) if !bytes.is_empty() => {
                bytes.remove(i % n);
            }
            Mutation::Truncate(i) => bytes.truncate(i % (bytes.len() + 1)),
            _ => {}
        }
    }
    bytes
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        all_parsers(&bytes);
    }

    #[test]
    fn arbitrary_mat_bodies_never_panic(body in proptest::collection::vec(any::<u8>(), 0..512), big in any::<bool>()) {
        // A valid header makes the element parser do the work.
        let mut bytes = MatWriter::new(big).finish();
        bytes.extend_from_slice(&body);
        all_parsers(&bytes);
    }

    #[test]
    fn mutated_valid_lines_never_panic(
        which in 0..VALID_LINES.len(),
        repeat in 1usize..6,
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let text = VALID_LINES[which].repeat(repeat);
        let bytes = apply(text.into_bytes(), &mutations);
        all_parsers(&bytes);
    }

    #[test]
    fn mutated_laser_lines_never_panic(mutations in proptest::collection::vec(mutation(), 1..8)) {
        let line = format!("0.852\t{}\r\n", vec!["12.34"; BEAMS].join("\t"));
        let bytes = apply(line.into_bytes(), &mutations);
        let _ = ascii::parse_laser(&bytes[..], Path::new("LASER.txt"));
    }

    #[test]
    fn mutated_mat_files_never_panic(mutations in proptest::collection::vec(mutation(), 1..6)) {
        let bytes = apply(valid_mat(), &mutations);
        all_parsers(&bytes);
    }

    #[test]
    fn detector_never_panics_and_emits_plausible_trees(
        ranges in proptest::collection::vec(prop_oneof![Just(81.91), 0.0f64..80.0], BEAMS)
    ) {
        for d in detect(&ranges).unwrap() {
            // Step 7 bounds the segment's first range, not the middle beams' (step 9 uses
            // those), so a tree can come out nearer than MIN_RANGE, but never at or behind
            // the sensor.
            prop_assert!(d.range > 0.0 && d.range < vpslam::detect::MAX_RANGE + 1.0);
            prop_assert!(d.bearing > vpslam::detect::EDGE_MARGIN && d.bearing < std::f64::consts::PI);
            prop_assert!(d.diameter > 0.0 && d.diameter.is_finite());
        }
    }

    #[test]
    fn formatted_rows_parse_back(rows in proptest::collection::vec((0.0f64..2000.0, -10.0f64..10.0, -1.0f64..1.0), 1..50)) {
        let mut rows = rows;
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
        let text: String = rows.iter().map(|(t, v, s)| format!("{t:10.3} {v:10.3} {s:10.4}\n")).collect();
        let parsed = detections::parse_inputs(text.as_bytes(), Path::new("inputs.dat")).unwrap();
        prop_assert_eq!(parsed.len(), rows.len());
        for (p, (t, v, s)) in parsed.iter().zip(&rows) {
            prop_assert!((p.time - t).abs() <= 5e-4 + 1e-9 && (p.speed - v).abs() <= 5e-4 + 1e-9 && (p.steering - s).abs() <= 5e-5 + 1e-9);
        }
    }
}

#[test]
fn the_valid_fixtures_are_valid() {
    // Guards the mutation tests: their seeds must parse before mutation.
    assert_eq!(matlab::parse_dr(&valid_mat(), Path::new("f")).unwrap().len(), 3);
    assert_eq!(
        matlab::parse_laser(&valid_mat(), Path::new("f")).unwrap().len(),
        1
    );
    assert!(maps::parse_map_mat(&valid_mat(), Path::new("f")).is_ok());
    assert!(ascii::parse_drs(VALID_LINES[0].as_bytes(), Path::new("f")).is_ok());
    assert!(detections::parse_measurements(VALID_LINES[1].as_bytes(), Path::new("f")).is_ok());
    assert!(ascii::parse_sensors_manager(VALID_LINES[2].as_bytes(), Path::new("f")).is_ok());
}
