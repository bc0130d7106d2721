//! `vpslam stress` and `vpslam merge` end to end: the outputs, sharding merged equal to one
//! run, thread-count independence, bad input.

use std::fs;
use std::path::Path;

use predicates::prelude::*;
use serde_json::Value;

mod common;
use common::{read_json, vpslam};

/// A small study: the embedded map, one loop, two axes of two values.
fn study(dir: &Path) -> Vec<String> {
    let cfg = dir.join("one-loop.toml");
    fs::write(&cfg, "[sim]\nloops = 1\n").expect("config");
    [
        "stress",
        "--map",
        "embedded",
        "--axis",
        "clutter=0,1",
        "--axis",
        "pd=1,0.8",
        "--assoc",
        "ocdjcbb,jcbb",
        "--runs",
        "2",
        "--quiet",
        "--config",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([cfg.display().to_string()])
    .collect()
}

/// `summary.json` without what is measured time.
fn without_times(mut v: Value) -> Value {
    if let Some(points) = v["points"].as_array_mut() {
        for p in points {
            let o = p.as_object_mut().expect("point object");
            for k in [
                "assoc_ms",
                "step_ms",
                "assoc_cpu_ms",
                "step_cpu_ms",
                "over_budget_steps",
                "over_budget_assoc_steps",
                "run_wall_s",
            ] {
                o.remove(k);
            }
        }
    }
    v
}

#[test]
fn shards_merged_equal_one_run_and_threads_do_not_matter() {
    let dir = tempfile::tempdir().expect("tempdir");
    let base = study(dir.path());
    let whole = dir.path().join("whole");
    vpslam()
        .args(&base)
        .args(["--threads", "2", "--out"])
        .arg(&whole)
        .assert()
        .success();
    let s = read_json(&whole.join("summary.json"));
    // 4 points × 2 methods, each with the keys simulate uses.
    let points = s["points"].as_array().expect("points");
    assert_eq!(points.len(), 8);
    for p in points {
        for k in [
            "axes",
            "method",
            "aa",
            "map_size",
            "landmarks_seen",
            "assoc_ms",
            "step_ms",
            "over_budget_steps",
        ] {
            assert!(p.get(k).is_some(), "point lacks {k}: {p}");
        }
        assert_eq!(p["runs"], 2);
        assert!(p["axes"]["clutter"].is_number() && p["axes"]["pd"].is_number());
        let aa = p["aa"].as_f64().expect("aa");
        assert!(aa > 0.8 && aa <= 1.0, "{p}");
    }
    // Clutter adds true negatives (every spurious detection left unpaired is one), and
    // landmark management (on by default) keeps the spurious features out of the map.
    for m in ["ocdjcbb", "jcbb"] {
        let at = |c: f64, pd: f64| {
            points
                .iter()
                .find(|p| p["method"] == m && p["axes"]["clutter"] == c && p["axes"]["pd"] == pd)
                .expect("point")
        };
        let tn = |p: &Value| p["counts"]["tn"].as_u64().expect("tn");
        assert!(tn(at(1.0, 1.0)) > tn(at(0.0, 1.0)) + 100, "{m}");
        for pd in [1.0, 0.8] {
            let p = at(1.0, pd);
            let (map, seen) = (
                p["map_size"].as_f64().expect("map"),
                p["landmarks_seen"].as_f64().expect("seen"),
            );
            assert!(
                map < 1.3 * seen,
                "{m} at clutter 1, pd {pd}: map {map} for {seen} seen"
            );
        }
    }
    assert_eq!(
        s["frontier"].as_array().map(Vec::len),
        Some(4),
        "2 axes × 2 methods"
    );
    for f in [
        "tables.md",
        "points.csv",
        "runs.csv",
        "config.toml",
        "plots/frontier_clutter.png",
        "plots/frontier_pd.svg",
        "plots/aa_clutter.png",
        "plots/map_pd.png",
    ] {
        assert!(whole.join(f).is_file(), "{f}");
    }
    let tables = fs::read_to_string(whole.join("tables.md")).expect("tables");
    assert!(tables.contains("## Along clutter (pd = 1)") && tables.contains("budget frontier"));

    // Three shards, merged.
    let mut shards = Vec::new();
    for k in 1..=3 {
        let d = dir.path().join(format!("shard{k}"));
        vpslam()
            .args(&base)
            .args(["--threads", "1", "--shard", &format!("{k}/3"), "--out"])
            .arg(&d)
            .assert()
            .success();
        assert!(d.join("partial.json").is_file());
        assert!(
            !d.join("summary.json").exists(),
            "a shard writes only its partial result"
        );
        shards.push(d);
    }
    let merged = dir.path().join("merged");
    vpslam()
        .arg("merge")
        .args(&shards)
        .args(["--quiet", "--out"])
        .arg(&merged)
        .assert()
        .success();
    assert_eq!(
        without_times(read_json(&merged.join("summary.json"))),
        without_times(s.clone()),
        "3 shards merged give the unsharded study (times aside)"
    );
    // runs.csv without its time columns.
    let strip = |p: &Path| -> Vec<String> {
        let text = fs::read_to_string(p).expect("runs.csv");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let keep: Vec<usize> = (0..header.len())
            .filter(|&k| {
                !(header[k].contains("_ms")
                    || header[k].ends_with("_s")
                    || header[k].starts_with("over_budget"))
            })
            .collect();
        text.lines()
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                keep.iter().map(|&k| f[k]).collect::<Vec<_>>().join(",")
            })
            .collect()
    };
    assert_eq!(strip(&merged.join("runs.csv")), strip(&whole.join("runs.csv")));

    // Merge errors: a missing shard, a shard twice, a shard of another study, not a shard.
    let other = dir.path().join("other");
    vpslam()
        .args(&base)
        .args(["--seed", "9", "--shard", "3/3", "--out"])
        .arg(&other)
        .assert()
        .success();
    let cases: Vec<(Vec<&Path>, &str)> = vec![
        (vec![&shards[0], &shards[1]], "shard 3/3 is missing"),
        (vec![&shards[0], &shards[1], &shards[1]], "is also in"),
        (vec![&shards[0], &shards[1], &other], "another study"),
        (vec![&shards[0], &whole], "partial.json: no such file"),
    ];
    for (dirs, says) in cases {
        let out = dir.path().join("bad-merge");
        vpslam()
            .arg("merge")
            .args(dirs)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2)
            .stdout(predicate::str::is_empty())
            .stderr(predicate::str::contains(says));
        assert!(!out.exists(), "nothing written for {says}");
    }
}

#[test]
fn bad_axes_and_shards_are_exit_2_naming_the_argument() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("out");
    for (args, says) in [
        (&["--axis", "densty=1,2"][..], "unknown axis `densty`"),
        (&["--axis", "clutter="][..], "an empty value"),
        (&["--axis", "clutter=a"][..], "`a` is not a number"),
        (&["--axis", "clutter=-2"][..], "clutter must be"),
        (&["--axis", "pd=0"][..], "pd must be a probability"),
        (&["--axis", "pd=1.2"][..], "pd must be a probability"),
        (&["--axis", "density=2", "--axis", "density=4"][..], "given twice"),
        (&["--axis", "clutter=1", "--shard", "4/3"][..], "--shard 4/3"),
        (&["--axis", "clutter=1", "--shard", "0/0"][..], "--shard 0/0"),
        (&["--axis", "clutter=1", "--shard", "x"][..], "--shard x"),
        (&["--axis", "clutter=1", "--runs", "0"][..], "--runs"),
        (&["--axis", "clutter=1", "--assoc", "jcbbb"][..], "jcbbb"),
    ] {
        vpslam()
            .args(["stress", "--map", "embedded", "--quiet"])
            .args(args)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2)
            .stdout(predicate::str::is_empty())
            .stderr(predicate::str::contains(says));
        assert!(!out.exists(), "{args:?}");
    }
}
