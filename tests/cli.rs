//! End-to-end tests of the `vpslam` binary on a cut of the real dataset.
//!
//! The dataset comes from `data/victoria-park/`, which `./data-fetch.sh --from
//! ../shared/data/victoria-park` fills (as `.ci/run` does).

use std::fs;
use std::path::{Path, PathBuf};

use predicates::prelude::*;
use serde_json::Value;

mod common;
use common::{cut, read_json, victoria_park_dir, vpslam};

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
        "data_dir",
        "work",
        "search_stopped_steps",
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
    #[cfg(target_os = "linux")]
    for key in ["assoc_cpu_ms", "step_cpu_ms"] {
        assert!(
            s[key]["max"].as_f64().is_some_and(
                |v| v >= 0.0 && v <= s[key.replace("_cpu", "")]["max"].as_f64().unwrap_or(0.0) + 1e-3
            ),
            "{key}: {}",
            s[key]
        );
    }
    assert!(s["work"]["nodes"]["total"].as_u64().is_some_and(|n| n > 0));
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
            "step_ms",
            "assoc_cpu_ms",
            "step_cpu_ms",
            "assoc_ctx_switches",
            "ctx_switches",
            "assoc_preempted",
            "preempted",
            "search_stopped",
            "gating_tests",
            "nodes",
            "tree_nodes",
            "cdt_transforms",
            "cdt_dim_sum",
            "cdt_dim_max",
            "update_k",
            "update_n",
            "divergence_alarm",
            "global_update",
            "gate_rejected"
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
        // CPU time (Linux): never more than the wall time of the same span (the CPU
        // interval is read inside the wall one), and a step costs at least its association.
        #[cfg(target_os = "linux")]
        {
            assert!(f("assoc_cpu_ms") <= f("assoc_ms") + 1e-3, "{row:?}");
            assert!(f("step_cpu_ms") <= f("step_ms") + 1e-3, "{row:?}");
            assert!(f("step_cpu_ms") >= f("assoc_cpu_ms"));
            let switched = u("ctx_switches") > 0;
            let flagged = row[col("preempted")] == "true";
            assert!(!switched || flagged, "a switched-out step is flagged: {row:?}");
        }
        // The work counters: JCBB tests every measurement against every feature.
        assert_eq!(u("gating_tests"), u("measurements") * u("update_n"));
        assert_eq!(u("update_k"), u("matched"));
        assert!(u("tree_nodes") >= u("nodes"));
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
    // The work counters are deterministic too (everything from `search_stopped` on).
    let work = |p: PathBuf| -> Vec<String> {
        let (h, rows) = csv_rows(&p);
        let k = h
            .iter()
            .position(|c| c == "search_stopped")
            .expect("search_stopped column");
        rows.into_iter().map(|r| r[k..].join(",")).collect()
    };
    assert_eq!(
        work(out.path().join("a/steps.csv")),
        work(out.path().join("b/steps.csv"))
    );
    assert_eq!(
        fs::read(out.path().join("a/decisions.csv")).expect("a"),
        fs::read(out.path().join("b/decisions.csv")).expect("b"),
        "decisions.csv differs"
    );
}

#[test]
fn decisions_csv_has_one_row_per_measurement_and_names_landmarks() {
    let data = cut(80.0);
    let out = tempfile::tempdir().expect("tempdir");
    for policy in ["none", "quality"] {
        let run = out.path().join(policy);
        vpslam()
            .args(["replay", "--quiet", "--landmarks", policy, "--data"])
            .arg(data.path())
            .arg("--out")
            .arg(&run)
            .assert()
            .success();
        let (h, rows) = csv_rows(&run.join("decisions.csv"));
        assert_eq!(
            h,
            [
                "frame",
                "time",
                "measurement",
                "range",
                "bearing",
                "decision",
                "landmark",
                "nis",
                "injected"
            ]
        );
        // The log as recorded: nothing injected.
        assert!(rows.iter().all(|r| r[8] == "false"));
        let s = read_json(&run.join("summary.json"));
        assert_eq!(rows.len() as u64, s["measurements_used"].as_u64().expect("used"));
        let (_, map) = csv_rows(&run.join("map.csv"));
        let mapped: std::collections::BTreeSet<&str> = map.iter().map(|r| r[0].as_str()).collect();
        // Every landmark is created once, by a `new` row, before any match to it.
        let mut created = std::collections::BTreeSet::new();
        for r in &rows {
            match r[5].as_str() {
                "matched" => assert!(created.contains(r[6].as_str()), "matched before created: {r:?}"),
                "new" => assert!(created.insert(r[6].as_str()), "created twice: {r:?}"),
                "rejected" => assert!(r[6].is_empty(), "{r:?}"),
                d => panic!("decision {d}"),
            }
        }
        assert_eq!(created.len() as u64, s["new"].as_u64().expect("new"));
        // The final map holds created landmarks less those removed.
        assert!(mapped.iter().all(|id| created.contains(id)));
        let removed = s["landmarks_removed"].as_u64().expect("removed");
        assert_eq!(mapped.len() as u64 + removed, created.len() as u64, "{policy}");
        if policy == "none" {
            assert_eq!(removed, 0);
        }
    }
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
    // The deterministic gate on work: no frame of this cut needs 10⁶ nodes; every frame
    // with a pairing tests at least one.
    vpslam()
        .args(["audit", "--max-nodes", "1000000"])
        .arg(&run)
        .assert()
        .success();
    vpslam()
        .args(["audit", "--max-nodes", "0"])
        .arg(&run)
        .assert()
        .code(1)
        .stdout(predicate::str::contains("FAIL on work"));
    // Bad arguments: exit 2, one line, nothing on stdout.
    for args in [&["--clock", "gpu"][..], &["--retime", "0"][..]] {
        vpslam()
            .arg("audit")
            .args(args)
            .arg(&run)
            .assert()
            .code(2)
            .stdout(predicate::str::is_empty());
    }
}

#[cfg(target_os = "linux")]
#[test]
fn audit_on_cpu_time_and_retime() {
    let data = cut(60.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("jcbb");
    vpslam()
        .args(["replay", "--assoc", "jcbb", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    let a = vpslam()
        .args([
            "audit", "--clock", "cpu", "--retime", "3", "--repeat", "5", "--json",
        ])
        .arg(&run)
        .assert()
        .success();
    let v: Value = serde_json::from_slice(&a.get_output().stdout).expect("JSON");
    let r = &v[0];
    assert_eq!(r["clock"], "cpu");
    assert!(r["assoc_cpu_ms"]["max"].as_f64().is_some());
    let rt = r["retimed"].as_array().expect("retimed");
    assert_eq!(rt.len(), 3);
    let (_, steps) = csv_rows(&run.join("steps.csv"));
    let mut prev = f64::INFINITY;
    for x in rt {
        for key in ["frame", "recorded_ms", "recorded_cpu_ms", "median_ms", "min_ms"] {
            assert!(x.get(key).is_some_and(|v| !v.is_null()), "{key} in {x}");
        }
        assert_eq!(x["repeat"], 5);
        assert_eq!(
            x["rebuilt_exactly"], true,
            "the rebuilt frame is the recorded one: {x}"
        );
        assert!(x["min_ms"].as_f64() <= x["median_ms"].as_f64());
        // The slowest frames by CPU time, slowest first, and their recorded times are the
        // run's.
        let k = x["frame"].as_u64().expect("frame") as usize;
        let cpu = x["recorded_cpu_ms"].as_f64().expect("cpu");
        assert!(cpu <= prev);
        prev = cpu;
        assert_eq!(
            format!("{}", x["recorded_ms"]),
            steps[k][8],
            "recorded wall time of frame {k}"
        );
    }
    // The run's data folder is gone: --retime says which, --data points elsewhere.
    let moved = tempfile::tempdir().expect("tempdir");
    let run2 = moved.path().join("jcbb");
    fs::create_dir(&run2).expect("mkdir");
    for f in ["steps.csv", "summary.json", "config.toml"] {
        fs::copy(run.join(f), run2.join(f)).expect("copy");
    }
    let mut s = read_json(&run2.join("summary.json"));
    s["data_dir"] = Value::from("/nonexistent/vpslam-data");
    fs::write(run2.join("summary.json"), s.to_string()).expect("write");
    vpslam()
        .args(["audit", "--retime", "1"])
        .arg(&run2)
        .assert()
        .code(2)
        .stdout(predicate::str::is_empty())
        .stderr(predicate::str::contains("/nonexistent/vpslam-data").and(predicate::str::contains("--data")));
    vpslam()
        .args(["audit", "--retime", "1", "--repeat", "2", "--data"])
        .arg(data.path())
        .arg(&run2)
        .assert()
        .success()
        .stdout(predicate::str::contains("exact"));
    fs::remove_file(run2.join("config.toml")).expect("rm");
    vpslam()
        .args(["audit", "--retime", "1", "--data"])
        .arg(data.path())
        .arg(&run2)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("config.toml"));
}

#[test]
fn audit_of_a_run_folder_without_cpu_columns() {
    // steps.csv as vpslam 0.1 wrote it.
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("old");
    fs::create_dir(&run).expect("mkdir");
    fs::write(
        run.join("steps.csv"),
        "time,measurements,map_features,local_features,groups,matched,new,rejected,assoc_ms,step_ms\n\
         0.1,3,3,3,1,0,3,0,0.02,0.1\n0.3,3,3,3,1,3,0,0,0.03,0.2\n",
    )
    .expect("write");
    vpslam().arg("audit").arg(&run).assert().success();
    vpslam()
        .args(["audit", "--clock", "wall"])
        .arg(&run)
        .assert()
        .success()
        .stdout(predicate::str::contains("no CPU times"));
    vpslam()
        .args(["audit", "--clock", "cpu"])
        .arg(&run)
        .assert()
        .code(2)
        .stdout(predicate::str::is_empty())
        .stderr(
            predicate::str::contains("has no CPU times").and(predicate::str::contains("replay it again")),
        );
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

/// Without the `rerun` feature the flags exist and say, in one line, how to build them.
#[cfg(not(feature = "rerun"))]
#[test]
fn rerun_flags_without_the_feature_say_how_to_build_it() {
    let out = tempfile::tempdir().expect("tempdir");
    for cmd in ["replay", "compare"] {
        vpslam()
            .args([cmd, "--data", "/nonexistent/vp", "--out"])
            .arg(out.path().join("r"))
            .arg("--rerun")
            .arg(out.path().join("x.rrd"))
            .assert()
            .code(2)
            .stderr(predicate::str::contains("cargo build --release --features rerun"))
            .stderr(predicate::function(|s: &str| s.lines().count() == 1));
    }
    assert!(
        fs::read_dir(out.path()).expect("ls").next().is_none(),
        "nothing written"
    );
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
    let shared = victoria_park_dir();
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
    let vp = victoria_park_dir();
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

/// The data folder's satellite image (`./data-fetch.sh --satellite`, or `--set all`).
fn satellite_png() -> PathBuf {
    let p = victoria_park_dir().join("satellite/VictoriaParkSatellite.png");
    assert!(
        p.is_file(),
        "{} is missing: run `./data-fetch.sh --satellite --from ../shared/data/victoria-park` first",
        p.display()
    );
    p
}

#[test]
fn maps_over_the_satellite_image_and_the_canopy_share() {
    let data = cut(120.0); // a data folder without satellite/
    let out = tempfile::tempdir().expect("tempdir");
    let (with, without) = (out.path().join("with"), out.path().join("without"));
    let o = vpslam()
        .args(["replay", "--quiet", "--data"])
        .arg(data.path())
        .arg("--satellite")
        .arg(satellite_png())
        .arg("--out")
        .arg(&with)
        .output()
        .expect("runs");
    assert!(
        o.status.success() && o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let s = read_json(&with.join("summary.json"));
    let share = s["canopy_share"].as_f64().expect("canopy_share");
    let random = s["canopy_share_random"].as_f64().expect("canopy_share_random");
    assert!(
        (0.0..=1.0).contains(&share) && (0.0..=1.0).contains(&random),
        "{share} {random}"
    );

    // Without the image (the cut has no satellite/): no canopy fields, one note on stderr.
    let o = vpslam()
        .args(["replay", "--quiet", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&without)
        .output()
        .expect("runs");
    assert!(o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("note: satellite image ") && stderr.contains("no such file"),
        "{stderr}"
    );
    let s = read_json(&without.join("summary.json"));
    assert!(
        s.get("canopy_share").is_none() && s.get("canopy_share_random").is_none(),
        "{s}"
    );

    // Plots of both (a summary without the fields reads as before), over the image…
    let plots = out.path().join("plots");
    vpslam()
        .arg("plot")
        .arg(&with)
        .arg(&without)
        .arg("--satellite")
        .arg(satellite_png())
        .arg("--out")
        .arg(&plots)
        .assert()
        .success()
        .stderr("");
    let svg = fs::read_to_string(plots.join("map_ocdjcbb.svg")).expect("svg");
    assert_eq!(svg.matches("<image").count(), 1);
    // …and plain, with a note, when the default image is not there.
    let plain = out.path().join("plain");
    vpslam()
        .arg("plot")
        .arg(&with)
        .arg("--data")
        .arg(data.path())
        .arg("--out")
        .arg(&plain)
        .assert()
        .success()
        .stderr(predicate::str::starts_with("note: satellite image "));
    let svg = fs::read_to_string(plain.join("map_ocdjcbb.svg")).expect("svg");
    assert_eq!(svg.matches("<image").count(), 0);
    vpslam()
        .arg("plot")
        .arg(&with)
        .args(["--no-satellite", "--out"])
        .arg(out.path().join("none"))
        .assert()
        .success()
        .stderr("");

    // `canopy` scores saved runs the same way; its fit never does worse than the start.
    let o = vpslam()
        .arg("canopy")
        .arg(&with)
        .arg(&without)
        .arg("--satellite")
        .arg(satellite_png())
        .args(["--fit", "--json"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j[0]["canopy_share"].as_f64(), Some(share));
    assert_eq!(j[0]["canopy_share_random"].as_f64(), Some(random));
    assert_eq!(j[1]["canopy_share"].as_f64(), Some(share), "same map, same share");
    let fit = &j[0]["fit"];
    let (given, best) = (
        fit["given"]["mean_distance_m"].as_f64().expect("given"),
        fit["best"]["mean_distance_m"].as_f64().expect("best"),
    );
    assert!(best <= given, "{fit}");
    assert_eq!(fit["rotation_profile"].as_array().map(Vec::len), Some(11));

    // compare: the canopy columns.
    let cmp = out.path().join("cmp");
    vpslam()
        .args(["compare", "--assoc", "ocdjcbb,jcbb", "--quiet", "--data"])
        .arg(data.path())
        .arg("--satellite")
        .arg(satellite_png())
        .arg("--out")
        .arg(&cmp)
        .assert()
        .success();
    let md = fs::read_to_string(cmp.join("comparison.md")).expect("md");
    let header = md
        .lines()
        .filter(|l| l.starts_with("| method |"))
        .nth(1)
        .expect("the details table");
    let col = header
        .split(" | ")
        .position(|c| c == "on canopy (random)")
        .expect("canopy column");
    let row = md
        .lines()
        .filter(|l| l.starts_with("| ocdjcbb |"))
        .nth(1)
        .expect("row");
    assert_eq!(
        row.split(" | ").nth(col),
        Some(format!("{share:.3} ({random:.3})").as_str()),
        "{row}"
    );
    let j = read_json(&cmp.join("comparison.json"));
    assert_eq!(j[0]["canopy_share"].as_f64(), Some(share));
}

#[test]
fn bad_satellite_input_is_exit_2_and_writes_nothing() {
    let data = cut(30.0);
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().join("run");
    vpslam()
        .args(["replay", "--quiet", "--no-satellite", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    let garbage = dir.path().join("garbage.png");
    fs::write(&garbage, b"not a PNG").expect("write");
    let square = dir.path().join("square.png");
    {
        let f = fs::File::create(&square).expect("create");
        let mut e = png::Encoder::new(f, 10, 10);
        e.set_color(png::ColorType::Rgb);
        e.write_header()
            .expect("header")
            .write_image_data(&[0; 300])
            .expect("data");
    }
    let missing = dir.path().join("missing.png");
    let cases: [(&Path, &str); 3] = [
        (&missing, "no such file"),
        (&garbage, "not a readable PNG image"),
        (
            &square,
            "the image is 10×10 px, but the georeference [plot.satellite] is for 580×446 px",
        ),
    ];
    for (png, what) in cases {
        for cmd in ["plot", "replay"] {
            let out = dir.path().join(format!("out-{cmd}"));
            let mut c = vpslam();
            if cmd == "plot" {
                c.arg("plot").arg(&run);
            } else {
                c.args(["replay", "--quiet", "--data"]).arg(data.path());
            }
            c.arg("--satellite")
                .arg(png)
                .arg("--out")
                .arg(&out)
                .assert()
                .code(2)
                .stderr(predicate::str::starts_with(format!(
                    "error: --satellite {}: {what}",
                    png.display()
                )));
            assert!(!out.exists(), "{cmd} {}: wrote {}", png.display(), out.display());
        }
    }
    // The same from the configuration, and its checks.
    for (toml, what) in [
        (
            format!("[plot.satellite]\nfile = \"{}\"\n", missing.display()),
            "plot.satellite.file",
        ),
        (
            "[plot.satellite]\nfade = 1.5\n".to_string(),
            "plot.satellite.fade: must be in [0, 1)",
        ),
        (
            "[plot.satellite]\nextent = [1.0, 0.0, 0.0, 1.0]\n".to_string(),
            "plot.satellite.extent",
        ),
        (
            "[plot.satellite]\nrotation = -7.0\n".to_string(),
            "unknown field `rotation`",
        ),
        ("[canopy]\ntolerance_m = -1.0\n".to_string(), "canopy.tolerance_m"),
    ] {
        let cfg = dir.path().join("c.toml");
        fs::write(&cfg, toml).expect("write");
        let out = dir.path().join("out-cfg");
        vpslam()
            .arg("plot")
            .arg(&run)
            .arg("--config")
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(what));
        assert!(!out.exists());
    }
    // `canopy` needs the image, default or not.
    vpslam()
        .arg("canopy")
        .arg(&run)
        .arg("--data")
        .arg(data.path())
        .assert()
        .code(2)
        .stderr(predicate::str::contains("data-fetch.sh --satellite"));
}

#[test]
fn diff_finds_where_two_runs_part_and_checks_the_covariance() {
    let data = cut(120.0);
    let out = tempfile::tempdir().expect("tempdir");
    for m in ["ocdjcbb", "ocdjcbb-blockdiag"] {
        vpslam()
            .args(["replay", "--quiet", "--landmarks", "none", "--assoc", m, "--data"])
            .arg(data.path())
            .arg("--out")
            .arg(out.path().join(m))
            .assert()
            .success();
    }
    let report = out.path().join("diff");
    vpslam()
        .args(["diff", "--covariance", "--json", "--out"])
        .arg(&report)
        .arg(out.path().join("ocdjcbb"))
        .arg(out.path().join("ocdjcbb-blockdiag"))
        .assert()
        .success();
    let d = read_json(&report.join("diff.json"));
    let used = read_json(&out.path().join("ocdjcbb/summary.json"))["measurements_used"].as_u64();
    assert_eq!(
        d["compared"].as_u64(),
        used,
        "every measurement of the same data compared"
    );
    assert!(d["differing"].as_u64() >= d["pairing_differences"].as_u64());
    // The covariance check saw every pairing the block-diagonal run made.
    let c = &d["covariance"];
    let (_, steps) = csv_rows(&out.path().join("ocdjcbb-blockdiag/steps.csv"));
    let matched: u64 = steps.iter().map(|r| r[5].parse::<u64>().expect("matched")).sum();
    assert_eq!(c["pairings"].as_u64(), Some(matched));
    // Eq. 9 only widens the individual gate: nothing passes under the joint covariance alone.
    assert_eq!(c["joint_only"].as_u64(), Some(0));
    for f in [
        "diff.md",
        "covariance.csv",
        "plots/diff_error.png",
        "plots/diff_covariance.svg",
    ] {
        assert!(report.join(f).is_file(), "{f}");
    }
    // A run against itself: nothing differs.
    let a = vpslam()
        .args(["diff", "--json"])
        .arg(out.path().join("ocdjcbb"))
        .arg(out.path().join("ocdjcbb"))
        .assert()
        .success();
    let same: Value = serde_json::from_slice(&a.get_output().stdout).expect("JSON");
    assert_eq!(same["differing"], 0);
    assert_eq!(same["max_separation"], 0.0);
    // Not a run folder: exit 2, nothing written.
    vpslam()
        .args(["diff", "--out"])
        .arg(out.path().join("nothing"))
        .arg(out.path().join("ocdjcbb"))
        .arg(data.path())
        .assert()
        .code(2)
        .stdout(predicate::str::is_empty());
    assert!(!out.path().join("nothing").exists());
}
