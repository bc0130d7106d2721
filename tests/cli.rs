//! End-to-end tests of the `vpslam` binary on a cut of the real dataset.
//!
//! The dataset comes from `data/victoria-park/`, which `./data-fetch.sh --from
//! ../shared/data/victoria-park` fills (as `.ci/run` does).

use std::fs;
use std::path::{Path, PathBuf};

use assert_cmd::Command;
use predicates::prelude::*;
use serde_json::Value;

fn data_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/victoria-park");
    assert!(
        d.join("measurements.dat").exists(),
        "{} has no dataset: run `./data-fetch.sh --from ../shared/data/victoria-park` first",
        d.display()
    );
    d
}

/// The detections set cut to its first `seconds` of log time.
fn cut(seconds: f64) -> tempfile::TempDir {
    let src = data_dir();
    let dir = tempfile::tempdir().expect("tempdir");
    for name in ["inputs.dat", "measurements.dat", "gps.dat"] {
        let text = fs::read_to_string(src.join(name)).expect("read dataset file");
        let kept: String = text
            .lines()
            .filter(|l| {
                l.split_whitespace()
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t <= seconds)
            })
            .map(|l| format!("{l}\n"))
            .collect();
        fs::write(dir.path().join(name), kept).expect("write cut");
    }
    dir
}

fn vpslam() -> Command {
    Command::cargo_bin("vpslam").expect("binary built")
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(p).expect("read json")).expect("valid json")
}

fn csv_rows(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(p).expect("csv");
    let header = r.headers().expect("header").iter().map(str::to_string).collect();
    let rows = r
        .records()
        .map(|x| x.expect("record").iter().map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[test]
fn replay_writes_a_consistent_run_folder() {
    let data = cut(150.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    vpslam()
        .args(["replay", "--assoc", "jcbb", "--quiet", "--check-health", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    let s = read_json(&run.join("summary.json"));
    for key in [
        "assoc",
        "data_format",
        "scans",
        "odometry",
        "gps",
        "detections",
        "landmarks",
        "matched",
        "new",
        "rejected",
        "gps_error_m",
        "assoc_ms",
        "step_ms",
        "budget_ms",
        "over_budget_steps",
        "wall_s",
        "version",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}: {s}");
    }
    for key in ["total", "mean", "p50", "p95", "p99", "max"] {
        assert!(
            s["assoc_ms"][key].as_f64().is_some_and(|v| v >= 0.0),
            "assoc_ms.{key}"
        );
        assert!(
            s["step_ms"][key].as_f64().is_some_and(|v| v >= 0.0),
            "step_ms.{key}"
        );
    }
    let g = &s["gps_error_m"];
    for key in ["rmse", "max", "mean_abs_x", "mean_abs_y"] {
        assert!(
            g[key].as_f64().is_some_and(f64::is_finite),
            "gps_error_m.{key} = {}",
            g[key]
        );
    }
    assert!(g["fixes_used"].as_u64().is_some_and(|n| n > 10));
    assert_eq!(s["assoc"], "jcbb");
    assert_eq!(s["data_format"], "detections");

    let (header, steps) = csv_rows(&run.join("steps.csv"));
    assert_eq!(
        header,
        [
            "time",
            "measurements",
            "map_features",
            "local_features",
            "groups",
            "matched",
            "new",
            "rejected",
            "assoc_ms",
            "step_ms"
        ]
    );
    assert_eq!(steps.len() as u64, s["scans"].as_u64().expect("scans"));
    let col = |name: &str| header.iter().position(|h| h == name).expect("column");
    let (mut m, mut n, mut r, mut used) = (0u64, 0u64, 0u64, 0u64);
    let mut last_time = f64::NEG_INFINITY;
    for row in &steps {
        let u = |c: &str| row[col(c)].parse::<u64>().expect("integer");
        let f = |c: &str| row[col(c)].parse::<f64>().expect("number");
        assert_eq!(
            u("matched") + u("new") + u("rejected"),
            u("measurements"),
            "decisions add up per frame"
        );
        assert!(f("assoc_ms") >= 0.0 && f("step_ms") >= f("assoc_ms"));
        assert!(f("time") >= last_time);
        last_time = f("time");
        m += u("matched");
        n += u("new");
        r += u("rejected");
        used += u("measurements");
    }
    assert_eq!(m, s["matched"].as_u64().expect("matched"));
    assert_eq!(n, s["new"].as_u64().expect("new"));
    assert_eq!(r, s["rejected"].as_u64().expect("rejected"));
    assert!(used <= s["detections"].as_u64().expect("detections"));
    let (_, map) = csv_rows(&run.join("map.csv"));
    assert_eq!(map.len() as u64, s["landmarks"].as_u64().expect("landmarks"));
    for file in ["trajectory.csv", "map.csv", "steps.csv", "gps.csv", "config.toml"] {
        let text = fs::read_to_string(run.join(file)).expect(file);
        assert!(!text.to_lowercase().contains("nan"), "{file} has NaN");
    }
}

#[test]
fn two_replays_are_byte_identical() {
    let data = cut(100.0);
    let out = tempfile::tempdir().expect("tempdir");
    for k in ["a", "b"] {
        vpslam()
            .args(["replay", "--assoc", "ocdjcbb", "--quiet", "--data"])
            .arg(data.path())
            .arg("--out")
            .arg(out.path().join(k))
            .assert()
            .success();
    }
    for f in [
        "trajectory.csv",
        "map.csv",
        "gps.csv",
        "config.toml",
        "trajectory.tum",
        "gps.tum",
        "trajectory_at_gps.tum",
    ] {
        assert_eq!(
            fs::read(out.path().join("a").join(f)).expect("a"),
            fs::read(out.path().join("b").join(f)).expect("b"),
            "{f} differs"
        );
    }
    // Decision columns of steps.csv (everything but the two time columns).
    let strip = |p: PathBuf| -> Vec<String> {
        let (_, rows) = csv_rows(&p);
        rows.into_iter().map(|r| r[..8].join(",")).collect()
    };
    assert_eq!(
        strip(out.path().join("a/steps.csv")),
        strip(out.path().join("b/steps.csv"))
    );
}

#[test]
fn audit_reports_and_gates() {
    let data = cut(60.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("scnn");
    vpslam()
        .args(["replay", "--assoc", "scnn", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    vpslam()
        .arg("audit")
        .arg(&run)
        .assert()
        .success()
        .stdout(predicate::str::contains("PASS").and(predicate::str::contains("p99")));
    // A budget nobody can meet fails the audit with exit code 1 …
    vpslam()
        .args(["audit", "--budget-ms", "0.0000001"])
        .arg(&run)
        .assert()
        .code(1)
        .stdout(predicate::str::contains("FAIL"));
    // … unless enough steps over budget are allowed.
    vpslam()
        .args(["audit", "--budget-ms", "0.0000001", "--max-over", "100000"])
        .arg(&run)
        .assert()
        .success();
    vpslam()
        .args(["audit", "--on", "step", "--json"])
        .arg(&run)
        .assert()
        .success()
        .stdout(predicate::str::contains("\"over_budget\""));
    // Not a run folder: exit 2 naming the file.
    vpslam()
        .arg("audit")
        .arg(data.path())
        .assert()
        .code(2)
        .stderr(predicate::str::contains("steps.csv"));
}

#[test]
fn compare_writes_table_json_and_plots() {
    let data = cut(60.0);
    let out = tempfile::tempdir().expect("tempdir");
    vpslam()
        .args(["compare", "--assoc", "ocdjcbb,jcbb,scnn", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(out.path())
        .assert()
        .success();
    let md = fs::read_to_string(out.path().join("comparison.md")).expect("comparison.md");
    for m in ["ocdjcbb", "jcbb", "scnn"] {
        assert!(md.contains(&format!("| {m} |")), "{md}");
        assert!(out.path().join(m).join("summary.json").exists());
    }
    let j = read_json(&out.path().join("comparison.json"));
    assert_eq!(j.as_array().map(Vec::len), Some(3));
    let plots: Vec<String> = fs::read_dir(out.path().join("plots"))
        .expect("plots")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    for p in [
        "map_all.png",
        "assoc_time.png",
        "run_time.png",
        "gps_error.png",
        "map_size.png",
        "map_all.svg",
    ] {
        assert!(plots.iter().any(|x| x == p), "missing plot {p}: {plots:?}");
    }
}

#[test]
fn missing_data_folder_says_to_fetch() {
    let out = tempfile::tempdir().expect("tempdir");
    vpslam()
        .args(["replay", "--data", "/nonexistent/vp", "--out"])
        .arg(out.path().join("r"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("data-fetch.sh"));
    assert!(!out.path().join("r").exists());
}

#[test]
fn bad_config_is_exit_2_and_writes_nothing() {
    let data = cut(20.0);
    let out = tempfile::tempdir().expect("tempdir");
    let cfg = out.path().join("bad.toml");
    fs::write(&cfg, "[noise]\nsigma_range = -3.0\n").expect("write");
    vpslam()
        .args(["replay", "--data"])
        .arg(data.path())
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(out.path().join("r"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("noise.sigma_range"));
    assert!(!out.path().join("r").exists());
    vpslam()
        .args(["replay", "--assoc", "nosuch", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(out.path().join("r"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("unknown association method"));
}

#[test]
fn inspect_reports_every_set_and_missing_laser_files() {
    let shared = data_dir();
    vpslam()
        .args(["inspect", "--data"])
        .arg(&shared)
        .assert()
        .success()
        .stdout(
            predicate::str::contains("61945")
                .and(predicate::str::contains("52974"))
                .and(predicate::str::contains("4466"))
                .and(predicate::str::contains("missing LASER.txt"))
                .and(predicate::str::contains("missing aa3_lsr2.mat")),
        );
    let out = vpslam()
        .args(["inspect", "--json", "--data"])
        .arg(&shared)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: Value = serde_json::from_slice(&out).expect("json");
    assert_eq!(v["selected"], "detections");
}

#[test]
fn detect_reproduces_measurements_dat_rows() {
    // A laser sample file holds raw scans; the detector's rows must be exactly the
    // measurements.dat rows with the same times.
    let vp = data_dir();
    let truth = fs::read_to_string(vp.join("measurements.dat")).expect("measurements.dat");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("m.dat");
    vpslam()
        .arg("detect")
        .arg(vp.join("laser-samples/scans_08.txt"))
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let got = fs::read_to_string(&out).expect("detections");
    let times: std::collections::BTreeSet<&str> =
        got.lines().filter_map(|l| l.split_whitespace().next()).collect();
    assert!(!times.is_empty());
    let expected: Vec<&str> = truth
        .lines()
        .filter(|l| l.split_whitespace().next().is_some_and(|t| times.contains(t)))
        .collect();
    assert_eq!(got.lines().collect::<Vec<_>>(), expected);
}

#[test]
fn dumped_problems_replay_through_associate_with_the_same_decisions() {
    let data = cut(40.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("r");
    let dump = out.path().join("frames.jsonl");
    vpslam()
        .args(["replay", "--assoc", "jcbb", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .arg("--dump-problems")
        .arg(&dump)
        .assert()
        .success();
    let (header, steps) = csv_rows(&run.join("steps.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).expect("column");
    let with_measurements: Vec<&Vec<String>> =
        steps.iter().filter(|r| r[col("measurements")] != "0").collect();
    let answers = vpslam()
        .args(["associate", "--assoc", "jcbb", "--problem"])
        .arg(&dump)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let answers: Vec<Value> = String::from_utf8(answers)
        .expect("utf-8")
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(
        answers.len(),
        with_measurements.len(),
        "one problem per frame with measurements"
    );
    for (a, row) in answers.iter().zip(with_measurements) {
        let count = |kind: &str| {
            a["decisions"]
                .as_array()
                .expect("decisions")
                .iter()
                .filter(|d| *d == kind)
                .count()
        };
        assert_eq!(
            count("matched").to_string(),
            row[col("matched")],
            "frame at t = {}",
            row[col("time")]
        );
        assert_eq!(count("new").to_string(), row[col("new")]);
        assert_eq!(count("rejected").to_string(), row[col("rejected")]);
    }
}

#[test]
fn plot_draws_saved_runs_without_replaying() {
    let data = cut(30.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("icnn");
    vpslam()
        .args(["replay", "--assoc", "icnn", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    let plots = out.path().join("plots");
    vpslam()
        .arg("plot")
        .arg(&run)
        .arg("--out")
        .arg(&plots)
        .assert()
        .success();
    for p in [
        "map_icnn",
        "map_all",
        "assoc_time",
        "run_time",
        "gps_error",
        "map_size",
    ] {
        for ext in ["png", "svg"] {
            assert!(plots.join(format!("{p}.{ext}")).is_file(), "missing {p}.{ext}");
        }
    }
    // Not a run folder: exit 2, nothing written.
    let elsewhere = out.path().join("nothing");
    vpslam()
        .arg("plot")
        .arg(data.path())
        .arg("--out")
        .arg(&elsewhere)
        .assert()
        .code(2);
    assert!(!elsewhere.exists());
}
