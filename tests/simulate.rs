//! `vpslam simulate` end to end: outputs, the paper's tables, thread-count independence.

use std::fs;
use std::path::Path;

use assert_cmd::Command;
use predicates::prelude::*;
use serde_json::Value;

fn simulate(out: &Path, threads: &str, extra: &[&str]) {
    Command::cargo_bin("vpslam")
        .expect("bin")
        .args([
            "simulate",
            "--map",
            "embedded",
            "--runs",
            "3",
            "--assoc",
            "ocdjcbb,jcbb,scnn",
            "--quiet",
            "--threads",
            threads,
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

/// Drops the columns that are measured times.
fn strip_times(csv_text: &str) -> Vec<String> {
    let mut lines = csv_text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&k| !(header[k].ends_with("_s") || header[k].contains("_ms")))
        .collect();
    csv_text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter()
                .map(|&k| f.get(k).copied().unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Two studies' `runs.csv` and `steps.csv` agree in everything but measured times.
fn assert_same_results(a: &Path, b: &Path, why: &str) {
    for f in ["runs.csv", "steps.csv"] {
        let ta = fs::read_to_string(a.join(f)).expect("a");
        let tb = fs::read_to_string(b.join(f)).expect("b");
        assert_eq!(strip_times(&ta), strip_times(&tb), "{f} {why}");
    }
}

#[test]
fn simulate_writes_tables_plots_and_is_thread_independent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (a, b) = (dir.path().join("t1"), dir.path().join("t2"));
    simulate(&a, "1", &[]);
    simulate(&b, "2", &[]);
    let s: Value =
        serde_json::from_str(&fs::read_to_string(a.join("summary.json")).expect("summary")).expect("json");
    let methods = s["methods"].as_array().expect("methods");
    assert_eq!(methods.len(), 3);
    // Three runs: the claims come with the small-sample caveat.
    let tables = fs::read_to_string(a.join("tables.md")).expect("tables.md");
    let claims = tables
        .split("## The paper's claims")
        .nth(1)
        .expect("the claims section");
    assert!(
        claims.contains("*A small sample:* 3 runs per method."),
        "{claims}"
    );
    for m in methods {
        for k in ["tpr", "tnr", "fpr", "fnr", "aa"] {
            let v = m[k].as_f64().expect(k);
            assert!((0.0..=1.0).contains(&v), "{k} = {v}");
        }
        let sum: f64 = ["tpr", "tnr", "fpr", "fnr"]
            .iter()
            .map(|k| m[*k].as_f64().unwrap_or(0.0))
            .sum();
        assert!((sum - 1.0).abs() < 1e-9, "rates add up to one: {sum}");
        assert!(
            (m["aa"].as_f64().unwrap_or(0.0)
                - m["tpr"].as_f64().unwrap_or(0.0)
                - m["tnr"].as_f64().unwrap_or(0.0))
            .abs()
                < 1e-12
        );
        assert!(m["aa"].as_f64().is_some_and(|v| v > 0.95), "{m}");
        for k in ["x", "y", "heading"] {
            assert!(m["pose_error"][k]
                .as_f64()
                .is_some_and(|v| v.is_finite() && v >= 0.0));
        }
        assert!(m["cpu_s"]["slam"]
            .as_f64()
            .is_some_and(|v| v >= m["cpu_s"]["assoc"].as_f64().unwrap_or(f64::MAX)));
        assert_eq!(m["jc_calibration"].as_array().map(Vec::len), Some(3));
    }
    let tables = fs::read_to_string(a.join("tables.md")).expect("tables");
    for t in [
        "Table III",
        "Table IV",
        "Table V",
        "Table VI",
        "62.661",
        "0.9911",
        "claims",
        "holds",
    ] {
        assert!(tables.contains(t), "tables.md lacks {t}");
    }
    for p in [
        "fig5_assoc_time",
        "fig6_assoc_performance",
        "fig7_map",
        "fig8_pose_error",
    ] {
        for ext in ["png", "svg"] {
            assert!(
                a.join("plots").join(format!("{p}.{ext}")).is_file(),
                "missing {p}.{ext}"
            );
        }
    }
    // Everything but measured times is identical whatever the thread count.
    assert_same_results(&a, &b, "depends on the thread count");
}

#[test]
fn simulate_rejects_bad_input() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("o");
    let run = |args: &[&str]| {
        Command::cargo_bin("vpslam")
            .expect("bin")
            .arg("simulate")
            .args(args)
            .arg("--out")
            .arg(&out)
            .assert()
    };
    run(&["--map", "nosuch"])
        .code(2)
        .stderr(predicate::str::contains("unknown map"));
    run(&["--map", "densemap", "--maps-dir", "/nonexistent"])
        .code(2)
        .stderr(predicate::str::contains("data-fetch.sh --maps"));
    run(&["--assoc", "nosuch"])
        .code(2)
        .stderr(predicate::str::contains("unknown association method"));
    run(&["--runs", "0"]).code(2);
    run(&["--detection-probability", "1.5"]).code(2);
    let cfg = dir.path().join("c.toml");
    fs::write(&cfg, "[sim]\nspeed = 3.0\nbogus = 1\n").expect("write");
    run(&["--config", cfg.to_str().expect("utf-8")])
        .code(2)
        .stderr(predicate::str::contains("c.toml:"));
    assert!(!out.exists());
}

#[test]
fn simulate_reads_bailey_maps_and_checks_health() {
    let maps = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/simulator");
    assert!(
        maps.join("example_densemap.mat").is_file(),
        "run ./data-fetch.sh --maps first"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("d");
    Command::cargo_bin("vpslam")
        .expect("bin")
        .args([
            "simulate",
            "--map",
            "densemap",
            "--runs",
            "1",
            "--assoc",
            "ocdjcbb",
            "--no-jc",
            "--check-health",
            "--quiet",
            "--maps-dir",
        ])
        .arg(&maps)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let s: Value =
        serde_json::from_str(&fs::read_to_string(out.join("summary.json")).expect("summary")).expect("json");
    assert_eq!(s["landmarks"], 135);
    assert_eq!(s["map"], "densemap");
}

#[test]
fn simulate_reads_the_divergence_table_and_reports_the_pairings_nis() {
    let dir = tempfile::tempdir().expect("tempdir");
    let column = |out: &Path, name: &str| -> Vec<String> {
        let mut rdr = csv::Reader::from_path(out.join("runs.csv")).expect("runs.csv");
        let header = rdr.headers().expect("header").clone();
        let col = header.iter().position(|h| h == name).expect(name);
        rdr.records().map(|r| r.expect("row")[col].to_string()).collect()
    };
    let numbers = |out: &Path, name: &str| -> Vec<f64> {
        column(out, name)
            .iter()
            .map(|v| v.parse().expect("number"))
            .collect()
    };
    let alarms = |out: &Path| -> (usize, Vec<f64>) {
        (
            column(out, "alarm_at_step")
                .iter()
                .filter(|v| !v.is_empty())
                .count(),
            numbers(out, "max_nis_per_dof"),
        )
    };
    let plain = dir.path().join("plain");
    simulate(&plain, "2", &["--no-jc"]);
    let (none, nis) = alarms(&plain);
    // The updates' pose corrections are consistent with their covariance too: the
    // windowed χ² per degree of freedom peaks a little above 1.
    let corrections = numbers(&plain, "max_correction_per_dof");
    for v in &corrections {
        assert!(*v > 0.8 && *v < 2.0, "{corrections:?}");
    }
    // The embedded map's loop brings its landmarks back into view: every run has revisits,
    // and a healthy filter matches most of them (the revisit test's statistics are
    // reported with the test off, its default).
    let revisits = numbers(&plain, "revisits");
    let failed = numbers(&plain, "revisits_failed");
    assert!(revisits.iter().all(|r| *r >= 5.0), "{revisits:?}");
    for (r, f) in revisits.iter().zip(&failed) {
        assert!(f / r < 0.5, "{failed:?} of {revisits:?}");
    }
    assert_eq!(
        none, 0,
        "the default detector raises nothing on the clean embedded map"
    );
    // The filter is consistent here: its pairings' windowed NIS per degree of freedom
    // stays near 1 (a window's mean over ≥ 20 pairings peaks a little above).
    for v in &nis {
        assert!(*v > 0.8 && *v < 2.0, "{nis:?}");
    }
    // The NIS test at a confidence of 0.5 fails about every other window of a
    // consistent filter: every run alarms.
    let cfg = dir.path().join("d.toml");
    fs::write(&cfg, "[divergence]\nnis_confidence = 0.5\n").expect("write");
    let on = dir.path().join("on");
    simulate(&on, "2", &["--no-jc", "--config", cfg.to_str().expect("utf-8")]);
    let (alarmed, nis_on) = alarms(&on);
    assert_eq!(alarmed, nis_on.len());
    assert_eq!(nis_on, nis, "the test does not change the filter");
    // The revisit test turned on at its documented 0.5 raises nothing on these healthy
    // runs, and changes nothing else.
    fs::write(&cfg, "[divergence]\nrevisit_share = 0.5\n").expect("write");
    let rev = dir.path().join("rev");
    simulate(&rev, "2", &["--no-jc", "--config", cfg.to_str().expect("utf-8")]);
    let (alarmed, nis_rev) = alarms(&rev);
    assert_eq!(alarmed, 0);
    assert_eq!(nis_rev, nis);
    assert_eq!(numbers(&rev, "revisits_failed"), failed);
    // The pose-correction test at 0.5 likewise alarms every run, and changes nothing else.
    fs::write(&cfg, "[divergence]\ncorrection_confidence = 0.5\n").expect("write");
    let corr = dir.path().join("corr");
    simulate(&corr, "2", &["--no-jc", "--config", cfg.to_str().expect("utf-8")]);
    let (alarmed, nis_corr) = alarms(&corr);
    assert_eq!(alarmed, nis_corr.len());
    assert_eq!(nis_corr, nis);
    assert_eq!(numbers(&corr, "max_correction_per_dof"), corrections);

    // The consistency verdict (ground truth): a consistent filter's NEES never stays above
    // χ²(3, 0.999) for 10 s, but stays above χ²(3, 0.01) = 0.115 for that long in every run.
    let set = |v: &[String]| v.iter().filter(|c| !c.is_empty()).count();
    assert_eq!(set(&column(&plain, "inconsistent_at_step")), 0);
    fs::write(&cfg, "[eval]\ninconsistent_confidence = 0.01\n").expect("write");
    let strict = dir.path().join("strict");
    simulate(
        &strict,
        "2",
        &["--no-jc", "--config", cfg.to_str().expect("utf-8")],
    );
    assert_eq!(set(&column(&strict, "inconsistent_at_step")), nis.len());
    assert_eq!(
        numbers(&strict, "max_nis_per_dof"),
        nis,
        "a verdict changes no estimate"
    );
    // Scored against it, every run failed and none of them alarmed.
    let summary: Value =
        serde_json::from_str(&fs::read_to_string(strict.join("summary.json")).expect("summary"))
            .expect("json");
    for m in summary["methods"].as_array().expect("methods") {
        assert_eq!(m["detector_failed"]["diverged"], m["runs"], "{m}");
        assert_eq!(m["detector_failed"]["hits"], 0, "{m}");
        assert_eq!(m["detector_failed"]["missed"], m["runs"], "{m}");
    }
    let tables = fs::read_to_string(strict.join("tables.md")).expect("tables.md");
    assert!(
        tables.contains("Against a failure — diverged, or inconsistent"),
        "{tables}"
    );
    // Out-of-range values are refused, naming the key, and nothing is written.
    for (text, key) in [
        (
            "[eval]\ninconsistent_confidence = 1.5\n",
            "eval.inconsistent_confidence",
        ),
        (
            "[divergence]\nnis_confidence = 1.5\n",
            "divergence.nis_confidence",
        ),
        ("[eval]\njc_confidence = 0\n", "eval.jc_confidence"),
        ("[eval]\ndiverged_m = -5\n", "eval.diverged_m"),
        ("[eval]\ndiverged_s = nan\n", "eval.diverged_s"),
    ] {
        fs::write(&cfg, text).expect("write");
        Command::cargo_bin("vpslam")
            .expect("bin")
            .args(["simulate", "--map", "embedded", "--runs", "1", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(dir.path().join("bad"))
            .assert()
            .code(2)
            .stderr(predicate::str::contains(key));
        assert!(!dir.path().join("bad").exists());
    }
}

/// A study's `config.toml` holds every table it ran with — the command line's overrides and
/// the methods' `[assoc]` among them — and, passed back with `--config`, reproduces it.
#[test]
fn simulate_config_record_reproduces_the_study() {
    let dir = tempfile::tempdir().expect("tempdir");
    let given = dir.path().join("given.toml");
    fs::write(
        &given,
        "[assoc]\njoint_confidence = 0.95\n\n[assoc.ocdjcbb]\nrear_margin = 1.5\n",
    )
    .expect("write");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let given_arg = given.to_str().expect("utf-8");
    simulate(
        &a,
        "2",
        &[
            "--config",
            given_arg,
            "--clutter",
            "1",
            "--update-gate",
            "0.99",
            "--landmarks",
            "misses",
        ],
    );
    let record = a.join("config.toml");
    let text = fs::read_to_string(&record).expect("config.toml");
    let t: toml::Table = text.parse().expect("config.toml is TOML");
    assert_eq!(t["assoc"]["joint_confidence"].as_float(), Some(0.95));
    assert_eq!(t["assoc"]["ocdjcbb"]["rear_margin"].as_float(), Some(1.5));
    assert_eq!(t["assoc"]["update_gate"].as_float(), Some(0.99));
    assert_eq!(t["sim"]["clutter_mean"].as_float(), Some(1.0));
    assert_eq!(t["landmarks"]["policy"].as_str(), Some("misses"));
    for table in ["eval", "ekf", "divergence"] {
        assert!(t.contains_key(table), "config.toml lacks [{table}]");
    }
    assert!(text.starts_with("# "), "the header names the command");
    assert!(text.contains("runs 3, seed 1"), "the header names runs and seed");
    simulate(&b, "1", &["--config", record.to_str().expect("utf-8")]);
    assert_same_results(&a, &b, "differs when replayed from config.toml");
    let body = |p: &Path| {
        fs::read_to_string(p)
            .expect("config.toml")
            .lines()
            .filter(|l| !l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(
        body(&record),
        body(&b.join("config.toml")),
        "the record is a fixed point"
    );
}
