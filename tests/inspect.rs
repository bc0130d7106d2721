//! Exit codes of `vpslam inspect` (the real binary): 0 when every file present reads and a
//! set is complete; 2 when a file present cannot be read or no set is complete, with the
//! inventory still printed (text or `--json`) and one line on stderr naming the problem.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::Value;

mod common;
use common::vpslam;

fn base_detections() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/base/detections")
}

/// A copy of the corpus's small, complete detections set.
fn detections_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    for name in ["inputs.dat", "measurements.dat", "gps.dat"] {
        fs::copy(base_detections().join(name), dir.path().join(name)).expect("copy");
    }
    dir
}

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn inspect(dir: &Path, json: bool) -> Run {
    let mut cmd = vpslam();
    cmd.arg("inspect").arg("--data").arg(dir);
    if json {
        cmd.arg("--json");
    }
    let o = cmd.output().expect("runs");
    Run {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Exit 2, the inventory on stdout, one `error:` line on stderr holding every fragment.
fn assert_input_error(r: &Run, fragments: &[&str]) -> String {
    let all = format!("{}{}", r.stdout, r.stderr);
    assert!(!all.contains("panicked at"), "panic:\n{all}");
    assert_eq!(r.code, Some(2), "exit code:\n{all}");
    assert!(
        r.stdout.starts_with("data folder "),
        "no inventory on stdout:\n{all}"
    );
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "stderr should be one line:\n{}", r.stderr);
    assert!(lines[0].starts_with("error: "), "{}", r.stderr);
    for f in fragments {
        assert!(lines[0].contains(f), "stderr lacks `{f}`:\n{}", r.stderr);
    }
    lines[0].to_string()
}

#[test]
fn complete_readable_folder_exits_0() {
    let dir = detections_folder();
    for json in [false, true] {
        let r = inspect(dir.path(), json);
        assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
        assert!(r.stderr.trim().is_empty(), "{}", r.stderr);
    }
    let r = inspect(dir.path(), false);
    assert!(
        r.stdout.contains("detections set: complete, used by default"),
        "{}",
        r.stdout
    );
}

#[test]
fn unreadable_file_and_no_complete_set_exits_2_after_the_inventory() {
    let dir = detections_folder();
    let gps = dir.path().join("gps.dat");
    fs::write(&gps, b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR").expect("write");
    let r = inspect(dir.path(), false);
    let line = assert_input_error(
        &r,
        &[
            &format!("error: {}:1:1:", gps.display()),
            "time: expected a number",
            "no complete set: load will fail",
        ],
    );
    assert!(!line.contains("more files"), "{line}");
    // The inventory still reports what it could read and where the error is.
    assert!(
        r.stdout.contains("inputs.dat") && r.stdout.contains("7 samples"),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("detections set: unreadable (see errors)"),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("no complete set: load will fail"),
        "{}",
        r.stdout
    );

    // --json: the whole inventory as JSON on stdout, then the same exit and message.
    let j = inspect(dir.path(), true);
    assert_eq!(j.code, Some(2));
    assert_eq!(j.stderr, r.stderr);
    let v: Value = serde_json::from_str(&j.stdout).expect("stdout is the JSON inventory");
    assert_eq!(v["selected"], Value::Null);
    let files = v["sets"][0]["files"].as_array().expect("files");
    assert_eq!(files.len(), 3);
    assert!(files[0]["error"].is_null() && files[0]["summary"]["records"] == 7);
    let e = files[2]["error"].as_str().expect("gps.dat error");
    assert!(e.starts_with(&gps.display().to_string()), "{e}");
}

#[test]
fn every_file_with_errors_is_counted() {
    let dir = detections_folder();
    fs::write(dir.path().join("gps.dat"), "0.0 nan 1.0\n").expect("write");
    fs::write(dir.path().join("inputs.dat"), "").expect("write");
    let r = inspect(dir.path(), false);
    assert_input_error(
        &r,
        &[
            "inputs.dat: empty file",
            "(and 1 more files with errors)",
            "no complete set: load will fail",
        ],
    );
}

#[test]
fn unreadable_file_of_another_set_is_an_error_even_beside_a_complete_set() {
    let dir = detections_folder();
    let gps_txt = dir.path().join("GPS.txt");
    fs::write(&gps_txt, "0.000\t1.0\n").expect("write");
    let r = inspect(dir.path(), false);
    assert_input_error(
        &r,
        &[
            &format!("error: {}:1:", gps_txt.display()),
            "expected 3 columns",
            "load would use the complete detections set",
        ],
    );
    assert!(
        r.stdout.contains("detections set: complete, used by default"),
        "{}",
        r.stdout
    );
}

#[test]
fn no_complete_set_exits_2() {
    // Files missing: the set is named with what it lacks.
    let dir = detections_folder();
    fs::remove_file(dir.path().join("gps.dat")).expect("rm");
    let r = inspect(dir.path(), false);
    assert_input_error(&r, &["no complete data set: detections set lacks gps.dat"]);
    assert!(r.stdout.contains("incomplete, missing gps.dat"), "{}", r.stdout);

    // No dataset file at all.
    let empty = tempfile::tempdir().expect("tempdir");
    let r = inspect(empty.path(), false);
    assert_input_error(&r, &["no Victoria Park files found"]);
    let j = inspect(empty.path(), true);
    assert_eq!(j.code, Some(2));
    let v: Value = serde_json::from_str(&j.stdout).expect("JSON inventory");
    assert_eq!(v["sets"].as_array().map(Vec::len), Some(0));
}
