//! The MAT 5 reader: every numeric class and storage type, both byte orders, the small
//! data element format, the real aa3 files, and clear rejection of what it cannot read.

mod common;

use std::path::Path;

use common::{class, victoria_park_dir, MatWriter, Storage};
use vpslam::data::matlab::{self, parse_numeric, parse_variables, MatClass};
use vpslam::data::{list_variables, read_numeric, DataError};

const F: &str = "fixture.mat";

#[test]
fn every_class_and_storage_round_trips_in_both_byte_orders() {
    let cases: &[(u8, Storage, &[f64], MatClass)] = &[
        (
            class::DOUBLE,
            Storage::Double,
            &[0.5, -1.25e300, 3.0, 7.0, -0.0, 1e-300],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::Int8,
            &[-128.0, 127.0, 0.0, 1.0, -1.0, 5.0],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::UInt8,
            &[0.0, 255.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::Int16,
            &[-32768.0, 32767.0, 0.0, 1.0, 2.0, 3.0],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::UInt16,
            &[65535.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::Int32,
            &[-2147483648.0, 2147483647.0, 21940.0, 0.0, 1.0, 2.0],
            MatClass::Double,
        ),
        (
            class::DOUBLE,
            Storage::UInt32,
            &[4294967295.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::Double,
        ),
        (
            class::SINGLE,
            Storage::Single,
            &[0.5, -2.0, 1267650600228229401496703205376.0, 0.0, 3.0, 4.0],
            MatClass::Single,
        ),
        (
            class::INT8,
            Storage::Int8,
            &[-128.0, 127.0, 0.0, 1.0, 2.0, 3.0],
            MatClass::Int8,
        ),
        (
            class::UINT8,
            Storage::UInt8,
            &[255.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::UInt8,
        ),
        (
            class::INT16,
            Storage::Int16,
            &[-32768.0, 32767.0, 0.0, 1.0, 2.0, 3.0],
            MatClass::Int16,
        ),
        (
            class::UINT16,
            Storage::UInt16,
            &[65535.0, 8191.0, 8192.0 + 50.0, 2.0, 3.0, 4.0],
            MatClass::UInt16,
        ),
        (
            class::INT32,
            Storage::Int32,
            &[-2147483648.0, 2147483647.0, 973.0, 0.0, 1.0, 2.0],
            MatClass::Int32,
        ),
        (
            class::UINT32,
            Storage::UInt32,
            &[4294967295.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::UInt32,
        ),
        (
            class::INT64,
            Storage::Int64,
            &[-9007199254740992.0, 9007199254740992.0, 0.0, 1.0, 2.0, 3.0],
            MatClass::Int64,
        ),
        (
            class::UINT64,
            Storage::UInt64,
            &[9007199254740992.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            MatClass::UInt64,
        ),
    ];
    for big in [false, true] {
        for (k, &(cls, storage, values, want_class)) in cases.iter().enumerate() {
            let mut w = MatWriter::new(big);
            w.variable("other", class::DOUBLE, 1, 1, Storage::Double, &[42.0]);
            w.variable(&format!("v{k}"), cls, 2, 3, storage, values);
            let bytes = w.finish();
            let a = parse_numeric(&bytes, Path::new(F), &format!("v{k}")).unwrap();
            assert_eq!(
                (a.rows, a.cols, a.class),
                (2, 3, want_class),
                "case {k} big={big}"
            );
            assert_eq!(a.data, values, "case {k} big={big}");
            // Column-major: element (1, 2) is the last one.
            assert_eq!(a.get(1, 2), values[5]);
            assert_eq!(a.get(1, 0), values[1]);
        }
    }
}

#[test]
fn small_data_elements() {
    // Name and data of ≤ 4 bytes go in the compact tag: one int32, two uint16, four int8.
    let mut w = MatWriter::new(false);
    w.variable("a", class::INT32, 1, 1, Storage::Int32, &[-7.0]);
    w.variable("bb", class::UINT16, 1, 2, Storage::UInt16, &[1.0, 65535.0]);
    w.variable(
        "cccc",
        class::DOUBLE,
        2,
        2,
        Storage::Int8,
        &[-1.0, 2.0, -3.0, 4.0],
    );
    w.variable("e", class::DOUBLE, 0, 0, Storage::Double, &[]);
    let bytes = w.finish();
    let file = Path::new(F);
    assert_eq!(parse_numeric(&bytes, file, "a").unwrap().data, vec![-7.0]);
    assert_eq!(
        parse_numeric(&bytes, file, "bb").unwrap().data,
        vec![1.0, 65535.0]
    );
    assert_eq!(
        parse_numeric(&bytes, file, "cccc").unwrap().data,
        vec![-1.0, 2.0, -3.0, 4.0]
    );
    assert!(parse_numeric(&bytes, file, "e").unwrap().data.is_empty());
    let names: Vec<String> = parse_variables(&bytes, file)
        .unwrap()
        .into_iter()
        .map(|v| v.name)
        .collect();
    assert_eq!(names, ["a", "bb", "cccc", "e"]);
}

#[test]
fn real_aa3_files() {
    let dir = victoria_park_dir();
    let vars = list_variables(&dir.join("aa3_dr.mat")).unwrap();
    let names: Vec<&str> = vars.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["steering", "speed", "time"]);
    assert!(vars
        .iter()
        .all(|v| v.dims == [61_945, 1] && v.class == MatClass::Double && !v.complex));
    // `time` is class double stored as miINT32 milliseconds.
    let time = read_numeric(&dir.join("aa3_dr.mat"), "time").unwrap();
    assert_eq!((time.rows, time.cols), (61_945, 1));
    assert_eq!(&time.data[..3], &[21_940.0, 21_965.0, 21_990.0]);
    let t = read_numeric(&dir.join("aa3_gpsx.mat"), "timeGps").unwrap();
    assert_eq!(t.data.len(), 4_466);
    assert!(t.data.iter().all(|v| v.fract() == 0.0));
    let dr = matlab::read_dr(&dir.join("aa3_dr.mat")).unwrap();
    assert_eq!(dr[0].time, 21.94);
}

fn reject(bytes: &[u8], name: &str, needle: &str) {
    let e = parse_numeric(bytes, Path::new(F), name).unwrap_err().to_string();
    assert!(e.contains(needle), "{e}");
}

#[test]
fn unsupported_variables_are_rejected_clearly() {
    let complex_flag = 0x0800;
    let mut w = MatWriter::new(false);
    let data = w.encode(Storage::Double, &[1.0, 2.0]);
    w.raw_variable("z", class::DOUBLE as u32 | complex_flag, &[2, 1], 9, &data, false);
    reject(
        &w.finish(),
        "z",
        "variable `z`: is complex, expected a real array",
    );

    for (cls, what) in [(class::CELL, "cell"), (class::SPARSE, "sparse"), (2, "struct")] {
        let mut w = MatWriter::new(false);
        let data = w.encode(Storage::Double, &[1.0]);
        w.raw_variable("c", cls as u32, &[1, 1], 9, &data, false);
        reject(
            &w.finish(),
            "c",
            &format!("is a {what} array, expected a numeric array"),
        );
    }

    let mut w = MatWriter::new(false);
    let data = w.encode(Storage::Double, &[1.0; 8]);
    w.raw_variable("n", class::DOUBLE as u32, &[2, 2, 2], 9, &data, false);
    reject(&w.finish(), "n", "has 3 dimensions, expected 2");

    // Declared 2×2 but holding 3 values.
    let mut w = MatWriter::new(false);
    let data = w.encode(Storage::Double, &[1.0; 3]);
    w.raw_variable("s", class::DOUBLE as u32, &[2, 2], 9, &data, false);
    reject(
        &w.finish(),
        "s",
        "2×2 needs 4 values, the data holds 24 bytes of 8-byte values",
    );

    // A compressed element (MATLAB 7 default).
    let mut w = MatWriter::new(false);
    w.raw(&[15, 0, 0, 0, 8, 0, 0, 0, 0x78, 0x9c, 1, 2, 3, 4, 5, 6]);
    let bytes = w.finish();
    reject(&bytes, "x", "compressed variable (miCOMPRESSED");
    let e = parse_variables(&bytes, Path::new(F)).unwrap_err();
    assert!(matches!(e, DataError::Mat { offset: 128, .. }), "{e}");
}

#[test]
fn map_files_in_either_orientation() {
    let d = tempfile::tempdir().unwrap();
    let mut w = MatWriter::new(false);
    w.variable(
        "lm",
        class::DOUBLE,
        2,
        3,
        Storage::Double,
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
    );
    w.variable("wp", class::DOUBLE, 2, 2, Storage::Int16, &[0.0, 0.0, 10.0, -5.0]);
    let p = d.path().join("m.mat");
    std::fs::write(&p, w.finish()).unwrap();
    let (lm, wp) = vpslam::data::read_map_mat(&p).unwrap();
    assert_eq!(lm, vec![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]);
    assert_eq!(wp, vec![[0.0, 0.0], [10.0, -5.0]]);
    // N×2 (one point per row) is accepted too; 3×3 is not.
    let mut w = MatWriter::new(true);
    w.variable(
        "lm",
        class::DOUBLE,
        3,
        2,
        Storage::Double,
        &[1.0, 3.0, 5.0, 2.0, 4.0, 6.0],
    );
    w.variable("wp", class::DOUBLE, 3, 3, Storage::Double, &[0.0; 9]);
    std::fs::write(&p, w.finish()).unwrap();
    let e = vpslam::data::read_map_mat(&p).unwrap_err().to_string();
    assert!(e.ends_with("variable `wp`: is 3×3, expected 2×N (x; y)"), "{e}");
    let lm = vpslam::data::maps::parse_map_mat(&std::fs::read(&p).unwrap(), &p);
    assert!(lm.is_err());

    let p = d.path().join("m.csv");
    std::fs::write(&p, "x,y\n1.5,2\n -3 , 4e1\n").unwrap();
    assert_eq!(
        vpslam::data::read_map_csv(&p).unwrap(),
        vec![[1.5, 2.0], [-3.0, 40.0]]
    );
    std::fs::write(&p, "a,b\n1,2\n").unwrap();
    let e = vpslam::data::read_map_csv(&p).unwrap_err().to_string();
    assert!(
        e.ends_with("m.csv:1: expected a header with columns `x` and `y`, found `a,b`"),
        "{e}"
    );
    std::fs::write(&p, "x,y\n1,2\n3,nan\n").unwrap();
    let e = vpslam::data::read_map_csv(&p).unwrap_err().to_string();
    assert!(
        e.ends_with("m.csv:3: y: expected a finite number, found `nan`"),
        "{e}"
    );
}
