//! The SLAM step's own policies, whatever the association method: the update gate
//! (`[assoc] update_gate`), which rejects a pairing beyond the EKF's gate before the
//! update.

mod common;

use nalgebra::{Vector2, Vector3};
use vpslam::assoc::{AssocError, Association, Associator, Decision, Diagnostics, Frame, Never};
use vpslam::clock::MonotonicClock;
use vpslam::sim::run::SlamParams;
use vpslam::sim::SimConfig;
use vpslam::slam::Slam;

/// Answers every measurement with the same decision, whatever the frame.
struct Always(Decision);

impl Associator for Always {
    fn name(&self) -> &str {
        "always"
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        Ok(Association {
            decisions: vec![self.0; frame.z.len()],
            diag: Diagnostics::default(),
        })
    }
}

/// A filter with one landmark 10 m ahead, created by a first step.
fn one_landmark(update_gate: Option<f64>) -> Slam<vpslam::model::Bicycle> {
    let params = SlamParams {
        update_gate,
        ..SlamParams::from_sim(&SimConfig::default())
    };
    let mut slam = Slam::new(params, Vector3::zeros());
    slam.step(
        &[Vector2::new(10.0, 0.0)],
        &Always(Decision::New),
        &MonotonicClock::new(),
        &Never,
        &mut (),
    )
    .expect("step");
    slam
}

#[test]
fn the_update_gate_rejects_a_pairing_beyond_the_ekfs_gate_and_applies_the_others() {
    let gate = vpslam::assoc::gating::chi2_quantile(0.99, 2);
    let clock = MonotonicClock::new();
    // 10 m at 17°: about 3 m from the landmark, with σr 0.1 m and σb 1° far outside the gate.
    let far = [Vector2::new(10.0, 0.3)];
    let near = [Vector2::new(10.05, 0.005)];
    for (z, beyond) in [(far, true), (near, false)] {
        let mut plain = one_landmark(None);
        let mut gated = one_landmark(Some(gate));
        let before: Vec<f64> = gated.ekf().x().iter().copied().collect();
        let p = plain
            .step(&z, &Always(Decision::Matched(0)), &clock, &Never, &mut ())
            .expect("step");
        let g = gated
            .step(&z, &Always(Decision::Matched(0)), &clock, &Never, &mut ())
            .expect("step");
        // Without the gate the pairing is applied as the method made it.
        assert_eq!(p.association.decisions, vec![Decision::Matched(0)]);
        let after: Vec<f64> = gated.ekf().x().iter().copied().collect();
        if beyond {
            assert_eq!(g.association.decisions, vec![Decision::Rejected]);
            assert_eq!(before, after, "a rejected pairing leaves the state as it was");
            assert!((plain.ekf().landmark(0) - gated.ekf().landmark(0)).norm() > 0.1);
        } else {
            assert_eq!(g.association.decisions, vec![Decision::Matched(0)]);
            assert_eq!(
                plain.ekf().x().iter().copied().collect::<Vec<f64>>(),
                after,
                "a pairing inside the gate is applied as without it"
            );
        }
    }
}

/// `vpslam replay` of the first 50 frames with `--update-gate GATE` into `out`.
fn replay_gated(gate: &str, out: &std::path::Path) -> assert_cmd::assert::Assert {
    common::vpslam()
        .args([
            "replay",
            "--quiet",
            "--max-frames",
            "50",
            "--update-gate",
            gate,
            "--data",
        ])
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(out)
        .assert()
}

#[test]
fn replay_takes_the_update_gate_from_the_command_line_and_refuses_a_bad_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("g");
    replay_gated("0.99", &out).success();
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(out.join("config.toml")).expect("config.toml"))
            .expect("toml");
    assert_eq!(cfg["assoc"]["update_gate"].as_float(), Some(0.99));
    let bad = tmp.path().join("bad");
    replay_gated("1.5", &bad)
        .code(2)
        .stderr(predicates::str::contains("--update-gate: assoc.update_gate"));
    assert!(!bad.exists(), "nothing is written");
}

#[test]
fn steps_csv_counts_the_pairings_the_gate_rejected_under_clutter() {
    // PHD-SLAM 3.0's clutter, seed 3: OCDJCBB's central-difference test pairs detections
    // with features predicted next to the laser that the EKF finds far outside its gate
    // (docs/protocols.md); JCBB gates with the EKF's own model, so the gate leaves it alone.
    let tmp = tempfile::tempdir().expect("tempdir");
    let rejected_by_gate = |method: &str| -> u64 {
        let out = tmp.path().join(method);
        common::vpslam()
            .args([
                "replay",
                "--quiet",
                "--protocol",
                "phd-slam-3",
                "--landmarks",
                "quality",
            ])
            .args([
                "--seed",
                "3",
                "--update-gate",
                "0.99",
                "--assoc",
                method,
                "--data",
            ])
            .arg(common::victoria_park_dir())
            .arg("--out")
            .arg(&out)
            .assert()
            .success();
        let mut rdr = csv::Reader::from_path(out.join("steps.csv")).expect("steps.csv");
        let col = rdr
            .headers()
            .expect("header")
            .iter()
            .position(|h| h == "gate_rejected")
            .expect("gate_rejected column");
        rdr.records()
            .map(|r| r.expect("row")[col].parse::<u64>().expect("count"))
            .sum()
    };
    assert!(rejected_by_gate("ocdjcbb") > 0);
    assert_eq!(rejected_by_gate("jcbb"), 0);
}
