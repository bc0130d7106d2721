//! The compressed EKF (`ekf.mode = "compressed"`): on the full Victoria Park log every
//! method makes the full EKF's decisions and ends with its path and map (to 1e-6 m), the
//! global updates are marked per frame, and in the simulator a study comes out the same.

mod common;

use std::time::Duration;

use common::victoria_park_dir;
use vpslam::assoc::AssocConfig;
use vpslam::clock::FakeClock;
use vpslam::config::Config;
use vpslam::data::Dataset;
use vpslam::ekf::compressed::EkfMode;
use vpslam::replay::{replay, ReplayOptions, ReplayResult};
use vpslam::sim::map::{generate_dense_map, EmbeddedMapSpec};
use vpslam::sim::montecarlo::{monte_carlo, StudyConfig};
use vpslam::sim::SimConfig;

fn run(data: &Dataset, method: &str, mode: EkfMode) -> ReplayResult {
    let mut cfg = Config::default();
    cfg.ekf.mode = mode;
    let clock = FakeClock::new(Duration::from_micros(5));
    replay(
        data,
        method,
        &cfg,
        &ReplayOptions::default(),
        &clock,
        &mut |_, _| {},
    )
    .expect("replay")
}

#[test]
fn on_the_full_log_the_compressed_filter_is_the_full_one() {
    let data = vpslam::data::load(&victoria_park_dir(), None).expect("data");
    for method in ["ocdjcbb", "jcbb", "scnn"] {
        let full = run(&data, method, EkfMode::Full);
        let cekf = run(&data, method, EkfMode::Compressed);
        assert_eq!(full.decisions.len(), cekf.decisions.len(), "{method}");
        for (a, b) in full.decisions.iter().zip(&cekf.decisions) {
            assert_eq!(
                (a.frame, a.measurement, a.decision, a.landmark),
                (b.frame, b.measurement, b.decision, b.landmark),
                "{method}: decided differently"
            );
        }
        assert_eq!(full.trajectory.len(), cekf.trajectory.len(), "{method}");
        for (a, b) in full.trajectory.iter().zip(&cekf.trajectory) {
            let d = (a.x - b.x).abs().max((a.y - b.y).abs());
            assert!(d < 1e-6, "{method}: path {d} m apart at t = {}", a.time);
        }
        assert_eq!(full.map.len(), cekf.map.len(), "{method}");
        for (a, b) in full.map.iter().zip(&cekf.map) {
            assert_eq!(a.id, b.id, "{method}");
            let d = (a.x - b.x).abs().max((a.y - b.y).abs());
            assert!(d < 1e-6, "{method}: landmark {} {d} m apart", a.id);
        }
        // The divergence detector reads the filter after each update (the pose correction)
        // and the map in view (revisits): the compressed filter gives it the same evidence.
        let (a, b) = (&full.summary.divergence.report, &cekf.summary.divergence.report);
        assert_eq!(
            (a.revisits, a.revisits_failed, a.onset_frame),
            (b.revisits, b.revisits_failed, b.onset_frame),
            "{method}"
        );
        assert!(a.revisits > 100, "{method}: {a:?}");
        for (x, y) in [
            (a.max_correction_per_dof, b.max_correction_per_dof),
            (a.max_nis_per_dof, b.max_nis_per_dof),
            (a.max_revisit_failure_share, b.max_revisit_failure_share),
        ] {
            assert!(
                x > 0.0 && (x - y).abs() <= 1e-6 * x,
                "{method}: {a:?} against {b:?}"
            );
        }
        let g = cekf.steps.iter().filter(|s| s.global_update).count();
        assert!(
            g > 100 && g < cekf.steps.len() / 5,
            "{method}: {g} global updates"
        );
        assert!(
            full.steps.iter().all(|s| !s.global_update),
            "{method}: the full EKF has none"
        );
    }
}

#[test]
fn a_simulated_study_is_the_same_with_the_compressed_filter() {
    let map = generate_dense_map(&EmbeddedMapSpec {
        n_waypoints: 8,
        semi_axes: (60.0, 40.0),
        n_landmarks: 120,
        ..EmbeddedMapSpec::default()
    })
    .expect("map");
    let study = |mode: EkfMode| {
        let mut cfg = StudyConfig {
            sim: SimConfig {
                loops: 1,
                ..SimConfig::default()
            },
            runs: 2,
            threads: 1,
            ..StudyConfig::default()
        };
        cfg.ekf.mode = mode;
        let clock = FakeClock::new(Duration::from_micros(3));
        monte_carlo(&map, &cfg, &[("jcbb", AssocConfig::default())], &clock, &|_| {}).expect("study")
    };
    let (full, cekf) = (study(EkfMode::Full), study(EkfMode::Compressed));
    for (a, b) in full.rows.iter().zip(&cekf.rows) {
        assert_eq!(a.counts, b.counts, "run {}", a.run);
        assert_eq!(a.map_size, b.map_size, "run {}", a.run);
        assert!((a.pose_error.x - b.pose_error.x).abs() < 1e-6, "run {}", a.run);
        assert!(
            (a.nees.mean - b.nees.mean).abs() < 1e-6 * a.nees.mean.max(1.0),
            "run {}",
            a.run
        );
    }
}

#[test]
fn a_margin_below_ocdjcbbs_compensation_distance_is_refused() {
    let err = Config::from_toml_str("[ekf]\nmode = \"compressed\"\narea_margin_m = 2.0\n", "c.toml")
        .expect_err("2 m < d = 5 m");
    let text = err.to_string();
    assert!(
        text.contains("c.toml") && text.contains("ekf.area_margin_m"),
        "{text}"
    );
    let err = Config::from_toml_str("[ekf]\narea_margin_m = -1.0\n", "c.toml").expect_err("negative");
    assert!(err.to_string().contains("ekf.area_margin_m"), "{err}");
    let out = common::vpslam()
        .args(["replay", "--ekf", "sideways"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("sideways"));
}
