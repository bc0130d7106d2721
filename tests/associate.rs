//! `vpslam associate` on hand-made single-frame problems.

use assert_cmd::Command;
use predicates::prelude::*;
use serde_json::{json, Value};

fn run(problem: &Value, method: &str) -> assert_cmd::assert::Assert {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("p.json");
    std::fs::write(&p, problem.to_string()).expect("write");
    let a = Command::cargo_bin("vpslam")
        .expect("bin")
        .args(["associate", "--assoc", method, "--problem"])
        .arg(&p)
        .assert();
    drop(dir);
    a
}

fn answer(problem: &Value, method: &str) -> Value {
    let out = run(problem, method).success().get_output().stdout.clone();
    serde_json::from_slice(&out).expect("json answer")
}

/// Two well-separated features, observed in swapped order, plus one far measurement.
fn predictions_problem() -> Value {
    json!({
        "observations": [[10.1, 0.52], [20.0, -0.3], [50.0, 2.0]],
        "predictions": [[20.2, -0.31], [10.0, 0.5]],
        "innovation_covariance": [
            [0.5, 0.0, 0.01, 0.0],
            [0.0, 0.01, 0.0, 0.001],
            [0.01, 0.0, 0.5, 0.0],
            [0.0, 0.001, 0.0, 0.01]
        ],
        "angular": [false, true]
    })
}

#[test]
fn predictions_form_every_baseline() {
    for m in ["icnn", "scnn", "jcbb"] {
        let a = answer(&predictions_problem(), m);
        assert_eq!(a["method"], m);
        assert_eq!(a["associations"], json!([1, 0, null]), "{m}: {a}");
        assert_eq!(a["decisions"], json!(["matched", "matched", "new"]), "{m}: {a}");
        assert_eq!(a["pairings"], 2);
        assert!(a["micros"].as_f64().is_some_and(|t| t >= 0.0));
        assert!(a["joint_nis"].as_f64().is_some_and(|d| d > 0.0 && d < 13.28));
    }
}

#[test]
fn state_form_for_ocdjcbb_and_jcbb() {
    // Laser convention: bearing π/2 straight ahead. Pose at the origin facing +x.
    let (lm1, lm2) = ([10.0, 0.0], [15.0, 5.0]);
    let obs = |l: [f64; 2]| {
        json!([
            (l[0] * l[0] + l[1] * l[1]).sqrt(),
            l[1].atan2(l[0]) + std::f64::consts::FRAC_PI_2
        ])
    };
    let mut cov = vec![vec![0.0; 7]; 7];
    for (k, row) in cov.iter_mut().enumerate() {
        row[k] = if k < 3 { 0.01 } else { 0.05 };
    }
    let p = json!({
        "pose": [0.0, 0.0, 0.0],
        "landmarks": [lm1, lm2],
        "covariance": cov,
        "observations": [obs(lm2), obs(lm1), [8.0, 0.2]],
        "R": [[0.01, 0.0], [0.0, 0.0003]],
        "bearing_convention": "laser",
        "max_range": 30.0
    });
    for m in ["jcbb", "ocdjcbb"] {
        let a = answer(&p, m);
        assert_eq!(a["associations"][0], 1, "{m}: {a}");
        assert_eq!(a["associations"][1], 0, "{m}: {a}");
        assert_eq!(a["associations"][2], Value::Null, "{m}: {a}");
    }
}

#[test]
fn bad_problems_are_exit_2_with_a_reason() {
    let mut p = predictions_problem();
    p["innovation_covariance"][0][2] = json!(0.3);
    run(&p, "jcbb")
        .code(2)
        .stderr(predicate::str::contains("symmetric"));
    let mut p = predictions_problem();
    p["predictions"] = json!([[1.0, 2.0, 3.0]]);
    run(&p, "jcbb")
        .code(2)
        .stderr(predicate::str::contains("predictions"));
    run(&predictions_problem(), "ocdjcbb")
        .code(2)
        .stderr(predicate::str::contains("state form"));
    run(&predictions_problem(), "nosuch")
        .code(2)
        .stderr(predicate::str::contains("nosuch"));
    let mut p = predictions_problem();
    p["innovation_covariance"] = json!([
        [1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0]
    ]);
    run(&p, "jcbb")
        .code(2)
        .stderr(predicate::str::contains("positive definite"));
}
