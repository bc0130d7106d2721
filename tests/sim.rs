//! Simulator, SLAM run and Monte Carlo study: behaviour on hand-made cases and end to end.
//!
//! Tests on Bailey's maps read `data/simulator/` (filled by `./data-fetch.sh --maps`, or
//! `--maps --from ../shared/data/victoria-park` as CI does), else `$VPSLAM_SHARED` (the
//! folder holding `simulator/`, or one holding `data/`). They fail if neither has the maps.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::PathBuf;
use std::time::Duration;

use approx::assert_relative_eq;
use nalgebra::{Vector2, Vector3};

use vpslam::assoc::{build, AssocConfig};
use vpslam::clock::{FakeCpuClock, Tick};
use vpslam::eval::metrics::{Counts, JcModel};
use vpslam::landmarks::LandmarkConfig;
use vpslam::sim::map::{generate_dense_map, EmbeddedMapSpec};
use vpslam::sim::montecarlo::{monte_carlo, Progress, StudyConfig, StudyResult};
use vpslam::sim::run::{run_once, EvalConfig, FakeClock, RunResult, SlamParams};
use vpslam::sim::simulator::{visible_landmarks, Finish, RunSeed, Simulator};
use vpslam::sim::{ObservationOrder, SimConfig, SimError, SimMap};

fn data_dir() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut candidates = vec![root.join("data/simulator")];
    if let Some(dir) = std::env::var_os("VPSLAM_SHARED") {
        let dir = PathBuf::from(dir);
        candidates.push(dir.join("data/simulator"));
        candidates.push(dir.join("simulator"));
    }
    candidates
        .iter()
        .find(|d| d.join("example_webmap_landmarks.csv").is_file())
        .cloned()
        .unwrap_or_else(|| {
            panic!("Bailey's maps not found (tried {candidates:?}): run ./data-fetch.sh or set VPSLAM_SHARED")
        })
}

fn noiseless() -> SimConfig {
    SimConfig {
        sigma_speed: 0.0,
        sigma_steering_deg: 0.0,
        sigma_range: 0.0,
        sigma_bearing_deg: 0.0,
        ..SimConfig::default()
    }
}

fn map(landmarks: &[[f64; 2]], waypoints: &[[f64; 2]]) -> SimMap {
    SimMap::from_arrays("test", landmarks, waypoints).expect("valid hand-made map")
}

// ---------------------------------------------------------------- kinematics

#[test]
fn straight_line_with_zero_steering_reaches_expected_position() {
    let m = map(&[], &[[1000.0, 0.0]]);
    let cfg = noiseless();
    let sim = Simulator::new(&m, &cfg, 1).expect("simulator");
    let steps: Vec<_> = sim.take(400).collect();
    for s in &steps {
        assert_eq!(s.control_true, Vector2::new(3.0, 0.0));
    }
    let last = &steps[399].true_pose;
    assert_relative_eq!(last.x, 400.0 * 3.0 * 0.025, epsilon = 1e-9);
    assert_relative_eq!(last.y, 0.0);
    assert_relative_eq!(last.z, 0.0);
}

#[test]
fn steering_is_limited_by_rate_and_maximum() {
    // A way point straight to the left: the vehicle must turn hard.
    let m = map(&[], &[[0.0, 60.0]]);
    let cfg = noiseless();
    let mut sim = Simulator::new(&m, &cfg, 1).expect("simulator");
    let rate = 20f64.to_radians() * 0.025;
    let max = 30f64.to_radians();
    let mut prev = 0.0;
    let mut reached_max = false;
    for k in 0..400 {
        let s = sim.next_step().expect("running");
        let g = s.control_true.y;
        assert!((g - prev).abs() <= rate + 1e-12, "step {k}: rate exceeded");
        assert!(g.abs() <= max + 1e-12, "step {k}: |G| > 30°");
        if k < 60 {
            // Full-rate steering from zero: 0.5° per step.
            assert_relative_eq!(g, (k + 1) as f64 * rate, epsilon = 1e-12);
        }
        reached_max |= (g - max).abs() < 1e-12;
        prev = g;
    }
    assert!(reached_max, "a 90° turn must saturate the steering at 30°");
}

#[test]
fn waypoint_switches_within_the_radius_and_two_loops_then_stop() {
    let wps = [[40.0, 0.0], [40.0, 40.0], [0.0, 40.0], [0.0, 0.0]];
    let m = map(&[], &wps);
    let mut steps_per_loops = Vec::new();
    for loops in [1usize, 2] {
        let cfg = SimConfig { loops, ..noiseless() };
        let mut sim = Simulator::new(&m, &cfg, 1).expect("simulator");
        let mut before = sim.pose();
        let mut current = sim.waypoint();
        let mut visits = Vec::new();
        let mut n = 0;
        while let Some(s) = sim.next_step() {
            n += 1;
            let d = (Vector2::from(wps[current]) - before.xy()).norm();
            if sim.waypoint() != current {
                // Switched during this step: the pose before the step was within 1 m.
                assert!(d < 1.0, "switched away from way point {current} at {d} m");
                visits.push(current);
                current = sim.waypoint();
            } else {
                assert!(d >= 1.0, "way point {current} not taken at {d} m");
            }
            before = s.true_pose;
            assert!(n < 20_000, "did not stop");
        }
        assert_eq!(sim.finish(), Finish::Completed);
        let expected: Vec<usize> = (0..loops).flat_map(|_| 0..4).collect();
        assert_eq!(visits, expected, "{loops} loop(s)");
        assert!(
            before.xy().norm() < 1.0 + 0.075,
            "stops on reaching the last way point"
        );
        steps_per_loops.push(n);
    }
    // The second loop starts from the end of the first, not from the start pose.
    let (one, two) = (steps_per_loops[0], steps_per_loops[1]);
    assert!(
        two > one + one / 2 && two < 2 * one + 100,
        "{one} and {two} steps"
    );
}

#[test]
fn step_limit_stops_the_simulation_and_fails_the_run() {
    // A way point 2 m to the side lies inside the 4.5 m turning circle: orbited forever.
    let m = map(&[], &[[0.0, 2.0]]);
    let cfg = SimConfig {
        max_control_steps: 3000,
        ..noiseless()
    };
    let mut sim = Simulator::new(&m, &cfg, 1).expect("simulator");
    assert_eq!(sim.by_ref().count(), 3000);
    assert_eq!(sim.finish(), Finish::StepLimit);
    let jcbb = build("jcbb", &AssocConfig::default()).expect("jcbb");
    let res = run_once(
        &m,
        &cfg,
        &SlamParams::from_sim(&cfg),
        &EvalConfig::default(),
        jcbb.as_ref(),
        RunSeed::from(1),
        &FakeClock::new(Duration::ZERO),
    );
    assert!(matches!(res, Err(SimError::StepLimit(3000))), "{res:?}");
}

// ---------------------------------------------------------------- observations

#[test]
fn visibility_is_the_open_forward_half_disc() {
    let pose = Vector3::new(0.0, 0.0, 0.0);
    let lms = [
        Vector2::new(10.0, 0.0),   // 0: straight ahead
        Vector2::new(-5.0, 0.0),   // 1: behind
        Vector2::new(0.0, 5.0),    // 2: abeam (zero projection)
        Vector2::new(29.9, 0.0),   // 3: just inside the range
        Vector2::new(30.0, 0.0),   // 4: exactly at the range
        Vector2::new(30.1, 0.0),   // 5: beyond
        Vector2::new(20.0, 20.0),  // 6: 28.3 m at 45°
        Vector2::new(25.0, -20.0), // 7: 32 m at −39°
        Vector2::new(0.1, -29.0),  // 8: almost abeam on the right, inside
    ];
    let vis: Vec<usize> = visible_landmarks(&pose, &lms, 30.0).collect();
    assert_eq!(vis, vec![0, 3, 6, 8]);
    // Turned around, the vehicle sees only what was behind.
    // (Landmark 2, exactly abeam, is left out: there the rounding of sin π decides.)
    let back: Vec<usize> = visible_landmarks(&Vector3::new(0.0, 0.0, PI), &lms, 30.0)
        .filter(|&j| j != 2)
        .collect();
    assert_eq!(back, vec![1]);
}

#[test]
fn noiseless_observations_are_exact_range_and_bearing_with_truth() {
    let lms = [[10.0, 0.0], [-5.0, 1.0], [10.0, 10.0], [40.0, 0.0], [10.0, -3.0]];
    let m = map(&lms, &[[1000.0, 0.0]]);
    let cfg = SimConfig {
        observe_every: 1,
        ..noiseless()
    };
    let mut sim = Simulator::new(&m, &cfg, 1).expect("simulator");
    let s = sim.next_step().expect("step");
    let x = 0.075; // after one step at 3 m/s
    assert_relative_eq!(s.true_pose, Vector3::new(x, 0.0, 0.0), epsilon = 1e-12);
    let obs = s.observations.expect("observed every step");
    let truth: Vec<Option<usize>> = obs.iter().map(|o| o.landmark).collect();
    assert_eq!(truth, vec![Some(0), Some(2), Some(4)], "landmark index order");
    let expect = |lx: f64, ly: f64| Vector2::new(((lx - x).powi(2) + ly * ly).sqrt(), ly.atan2(lx - x));
    assert_relative_eq!(obs[0].z, expect(10.0, 0.0), epsilon = 1e-12);
    assert_relative_eq!(obs[1].z, expect(10.0, 10.0), epsilon = 1e-12);
    assert_relative_eq!(obs[2].z, expect(10.0, -3.0), epsilon = 1e-12);
    assert!(obs[2].z.y < 0.0, "right of the heading is a negative bearing");

    let by_bearing = SimConfig {
        observation_order: ObservationOrder::Bearing,
        ..cfg
    };
    let obs = Simulator::new(&m, &by_bearing, 1)
        .expect("simulator")
        .next_step()
        .and_then(|s| s.observations)
        .expect("observed");
    let truth: Vec<Option<usize>> = obs.iter().map(|o| o.landmark).collect();
    assert_eq!(truth, vec![Some(4), Some(0), Some(2)], "right to left");
}

#[test]
fn observations_every_eighth_step_exactly() {
    let m = map(&[[5.0, 0.0]], &[[1000.0, 0.0]]);
    let cfg = SimConfig::default();
    let observed: Vec<usize> = Simulator::new(&m, &cfg, 1)
        .expect("simulator")
        .take(80)
        .filter(|s| s.observations.is_some())
        .map(|s| s.step)
        .collect();
    assert_eq!(observed, vec![7, 15, 23, 31, 39, 47, 55, 63, 71, 79]);
}

/// A straight drive where ten landmarks stay ahead and in range for 300 scans.
fn always_visible() -> (SimMap, SimConfig) {
    let lms: Vec<[f64; 2]> = (0..10).map(|k| [29.0, -4.5 + k as f64]).collect();
    let cfg = SimConfig {
        observe_every: 1,
        max_control_steps: 300,
        ..SimConfig::default()
    };
    (map(&lms, &[[1000.0, 0.0]]), cfg)
}

#[test]
fn detection_probability_thins_detections() {
    let (m, base) = always_visible();
    let cfg = SimConfig {
        detection_probability: 0.7,
        ..base
    };
    let n: usize = Simulator::new(&m, &cfg, 3)
        .expect("simulator")
        .map(|s| s.observations.map_or(0, |o| o.len()))
        .sum();
    // 3000 Bernoulli(0.7) trials: standard deviation of the share 0.0084.
    let share = n as f64 / 3000.0;
    assert!((share - 0.7).abs() < 0.035, "detected share {share}");
    let none = SimConfig {
        detection_probability: 0.0,
        ..cfg
    };
    let n0: usize = Simulator::new(&m, &none, 3)
        .expect("simulator")
        .map(|s| s.observations.map_or(0, |o| o.len()))
        .sum();
    assert_eq!(n0, 0);
}

#[test]
fn clutter_is_poisson_with_the_configured_mean_inside_the_field_of_view() {
    let m = map(&[], &[[1000.0, 0.0]]);
    let cfg = SimConfig {
        clutter_mean: 3.0,
        observe_every: 1,
        max_control_steps: 4000,
        ..SimConfig::default()
    };
    let mut counts = Vec::new();
    for s in Simulator::new(&m, &cfg, 11).expect("simulator") {
        let obs = s.observations.expect("observed");
        for o in &obs {
            assert_eq!(o.landmark, None);
            assert!(o.z.x >= 0.0 && o.z.x < 30.0);
            assert!(o.z.y.abs() <= FRAC_PI_2);
        }
        counts.push(obs.len() as f64);
    }
    let n = counts.len() as f64;
    let mean = counts.iter().sum::<f64>() / n;
    let var = counts.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (n - 1.0);
    // Standard error of the mean √(3/4000) = 0.027; of the variance about 0.08.
    assert!((mean - 3.0).abs() < 0.11, "mean {mean}");
    assert!(
        (var - 3.0).abs() < 0.4,
        "variance {var} (Poisson: equal to the mean)"
    );
}

#[test]
fn noise_has_the_configured_spread_and_streams_are_independent() {
    let (m, base) = always_visible();
    let cfg = SimConfig {
        max_control_steps: 2000,
        ..base
    };
    let quiet = SimConfig {
        sigma_range: 0.0,
        sigma_bearing_deg: 0.0,
        ..cfg.clone()
    };
    let noisy: Vec<_> = Simulator::new(&m, &cfg, 5).expect("simulator").collect();
    let exact: Vec<_> = Simulator::new(&m, &quiet, 5).expect("simulator").collect();
    let (mut dv, mut dg, mut dr, mut db) = (vec![], vec![], vec![], vec![]);
    for (a, b) in noisy.iter().zip(&exact) {
        assert_eq!(a.true_pose, b.true_pose, "the truth does not depend on noise");
        assert_eq!(
            a.control_noisy, b.control_noisy,
            "control noise independent of observation noise"
        );
        dv.push(a.control_noisy.x - a.control_true.x);
        dg.push(a.control_noisy.y - a.control_true.y);
        let (oa, ob) = (a.observations.as_ref(), b.observations.as_ref());
        for (x, y) in oa.into_iter().flatten().zip(ob.into_iter().flatten()) {
            dr.push(x.z.x - y.z.x);
            db.push(x.z.y - y.z.y);
        }
    }
    let sd = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    assert!((sd(&dv) / 0.3 - 1.0).abs() < 0.05, "σV {}", sd(&dv));
    assert!((sd(&dg) / 3f64.to_radians() - 1.0).abs() < 0.05, "σG {}", sd(&dg));
    assert!((sd(&dr) / 0.1 - 1.0).abs() < 0.03, "σr {}", sd(&dr));
    assert!((sd(&db) / 1f64.to_radians() - 1.0).abs() < 0.03, "σb {}", sd(&db));

    // Switching clutter on changes neither the control nor the observation noise.
    let cluttered = SimConfig {
        clutter_mean: 2.0,
        ..cfg.clone()
    };
    for (a, b) in Simulator::new(&m, &cluttered, 5).expect("simulator").zip(&noisy) {
        assert_eq!(a.control_noisy, b.control_noisy);
        let real: Vec<_> = a
            .observations
            .into_iter()
            .flatten()
            .filter(|o| o.landmark.is_some())
            .collect();
        assert_eq!(real, b.observations.clone().unwrap_or_default());
    }
}

#[test]
fn runs_are_reproducible_and_distinct() {
    let m = SimMap::embedded();
    let cfg = SimConfig {
        max_control_steps: 500,
        ..SimConfig::default()
    };
    let run = |seed, run| -> Vec<_> {
        Simulator::new(&m, &cfg, RunSeed { seed, run })
            .expect("simulator")
            .collect()
    };
    assert_eq!(run(7, 3), run(7, 3));
    assert_ne!(run(7, 3), run(7, 4));
    assert_ne!(run(7, 3), run(8, 3));
}

#[test]
fn configuration_is_validated_and_strict() {
    let m = SimMap::embedded();
    for bad in [
        SimConfig {
            speed: 0.0,
            ..SimConfig::default()
        },
        SimConfig {
            dt: f64::NAN,
            ..SimConfig::default()
        },
        SimConfig {
            detection_probability: 1.5,
            ..SimConfig::default()
        },
        SimConfig {
            observe_every: 0,
            ..SimConfig::default()
        },
        SimConfig {
            clutter_mean: -1.0,
            ..SimConfig::default()
        },
        SimConfig {
            max_steering_deg: 95.0,
            ..SimConfig::default()
        },
    ] {
        assert!(matches!(
            Simulator::new(&m, &bad, 1),
            Err(SimError::InvalidConfig(_))
        ));
    }
    let parsed: SimConfig = toml::from_str("speed = 2.5\nobserve_every = 9\n").expect("valid toml");
    assert_eq!(
        parsed,
        SimConfig {
            speed: 2.5,
            observe_every: 9,
            ..SimConfig::default()
        }
    );
    assert!(
        toml::from_str::<SimConfig>("sped = 2.5\n").is_err(),
        "unknown fields are errors"
    );
}

// ---------------------------------------------------------------- maps

#[test]
fn bailey_maps_load_from_csv() {
    let dir = data_dir();
    let web = SimMap::load_bailey(&dir, "example_webmap").expect("webmap");
    let dense = SimMap::load_bailey(&dir, "example_densemap").expect("densemap");
    assert_eq!((web.landmarks.len(), web.waypoints.len()), (35, 17));
    assert_eq!((dense.landmarks.len(), dense.waypoints.len()), (135, 17));
    assert_eq!(web.waypoints, dense.waypoints);
    assert!(web.landmarks.iter().all(|l| dense.landmarks.contains(l)));
    let (lo, hi) = dense.bounds();
    assert!((hi.x - lo.x - 231.0).abs() < 1.0 && (hi.y - lo.y - 188.0).abs() < 1.0);
    assert!(matches!(
        SimMap::load_bailey(&dir, "no_such_map"),
        Err(SimError::MapFile { .. })
    ));
}

#[test]
fn embedded_map_gives_5_to_15_landmarks_per_scan() {
    let m = SimMap::embedded();
    let cfg = SimConfig::default();
    let mut seen = Vec::new();
    let mut n = 0;
    for s in Simulator::new(&m, &cfg, 1).expect("simulator") {
        n += 1;
        if s.observations.is_some() {
            seen.push(visible_landmarks(&s.true_pose, &m.landmarks, 30.0).count());
        }
    }
    let mean = seen.iter().sum::<usize>() as f64 / seen.len() as f64;
    assert!((5.0..=15.0).contains(&mean), "mean visible {mean}");
    assert!(seen.iter().all(|&k| k >= 1), "never blind");
    assert!(
        n > 10_000,
        "two loops of a ~240 m × 200 m region take minutes: {n} steps"
    );
}

// ---------------------------------------------------------------- SLAM runs

fn run_with(m: &SimMap, cfg: &SimConfig, method: &str, seed: u64) -> RunResult {
    let assoc = build(method, &AssocConfig::default()).expect("associator");
    run_once(
        m,
        cfg,
        &SlamParams::from_sim(cfg),
        &EvalConfig::default(),
        assoc.as_ref(),
        RunSeed { seed, run: 0 },
        &FakeClock::new(Duration::from_micros(1)),
    )
    .expect("run")
}

fn mean_abs_error(r: &RunResult) -> [f64; 3] {
    let n = r.steps.len() as f64;
    let mut e = [0.0; 3];
    for s in &r.steps {
        let d = s.est_pose - s.true_pose;
        e[0] += d.x.abs() / n;
        e[1] += d.y.abs() / n;
        e[2] += vpslam::geometry::wrap_angle(d.z).abs() / n;
    }
    e
}

/// Bookkeeping invariants every run must satisfy.
fn check_invariants(r: &RunResult) {
    let mut total = Counts::default();
    for s in &r.steps {
        assert_eq!(s.counts.total() as usize, s.measurements);
        total += s.counts;
    }
    assert_eq!(total, r.counts);
    let landmarks: std::collections::BTreeSet<usize> = r.map.iter().filter_map(|f| f.origin).collect();
    assert_eq!(r.map.len(), landmarks.len() + r.duplicates + r.clutter_features);
    assert_eq!(r.steps.last().map(|s| s.map_size), Some(r.map.len()));
    // Every false negative has one cause and every false positive one kind.
    assert_eq!(r.explained.fn_causes.total(), r.counts.fn_, "{:?}", r.explained);
    assert_eq!(r.explained.fp_causes.total(), r.counts.fp, "{:?}", r.explained);
    assert!(r.explained.tp_duplicate <= r.counts.tp);
}

#[test]
fn lost_measurements_have_causes_the_method_explains() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = SimConfig {
        clutter_mean: 1.0,
        loops: 1,
        ..SimConfig::default()
    };
    let ocd = run_with(&m, &cfg, "ocdjcbb", 5);
    let wide = run_with(&m, &cfg, "ocdjcbb-wide", 5);
    let jcbb = run_with(&m, &cfg, "jcbb", 5);
    for r in [&ocd, &wide, &jcbb] {
        check_invariants(r);
    }
    // Only a method with a local region loses measurements outside it, and widening the
    // region behind the sensor removes most of those.
    assert_eq!(jcbb.explained.fn_causes.outside_region, 0);
    assert!(ocd.explained.fn_causes.outside_region > 0, "{:?}", ocd.explained);
    assert!(wide.explained.fn_causes.outside_region < ocd.explained.fn_causes.outside_region);
    // The baselines never reject: an incompatible measurement becomes a (duplicate)
    // feature; OCDJCBB's augmented threshold rejects such measurements as noise.
    assert_eq!(jcbb.explained.fn_causes.rejected_as_noise, 0);
    assert!(ocd.explained.fn_causes.rejected_as_noise > 0);
    // With clutter in the map, some real measurements go to features made of clutter.
    assert!(jcbb.clutter_features > 0);
    assert!(jcbb.explained.fp_causes.total() > 0, "{:?}", jcbb.explained);
}

#[test]
fn jcbb_on_the_embedded_map_is_accurate() {
    let m = SimMap::embedded();
    let r = run_with(&m, &SimConfig::default(), "jcbb", 1);
    check_invariants(&r);
    let rates = r.counts.rates();
    assert!(rates.aa > 0.95, "AA {}", rates.aa);
    assert!(rates.fpr < 0.01, "FPR {}", rates.fpr);
    let e = mean_abs_error(&r);
    assert!(e[0] < 2.0 && e[1] < 2.0 && e[2] < 0.05, "mean |error| {e:?}");
    // The filter is consistent on this map: mean NEES near 3.
    let nees: Vec<f64> = r.steps.iter().filter_map(|s| s.nees).collect();
    let mean = nees.iter().sum::<f64>() / nees.len() as f64;
    assert!((1.5..6.0).contains(&mean), "mean NEES {mean}");
    // The EKF joint test accepts the true hypothesis about as often as its 99% confidence.
    let k = r
        .jc_models
        .iter()
        .position(|m| *m == JcModel::EkfJc)
        .expect("EKF-JC evaluated");
    let checks: Vec<_> = r.steps.iter().filter_map(|s| s.jc[k]).collect();
    let share = checks.iter().filter(|c| c.accepted).count() as f64 / checks.len() as f64;
    assert!(share > 0.95, "EKF-JC accepts the truth in {share} of the steps");
}

#[test]
fn jcbb_on_bailey_maps_is_accurate() {
    let dir = data_dir();
    let dense = SimMap::load_bailey(&dir, "example_densemap").expect("densemap");
    let r = run_with(&dense, &SimConfig::default(), "jcbb", 1);
    check_invariants(&r);
    assert!(r.counts.rates().aa > 0.95, "AA {}", r.counts.rates().aa);
    let e = mean_abs_error(&r);
    assert!(
        e[0] < 4.0 && e[1] < 4.0 && e[2] < 0.1,
        "densemap mean |error| {e:?}"
    );

    // The sparse webmap (about one landmark per scan) with Bailey's own 4 m wheel base.
    let web = SimMap::load_bailey(&dir, "example_webmap").expect("webmap");
    let cfg = SimConfig {
        wheel_base: 4.0,
        ..SimConfig::default()
    };
    let r = run_with(&web, &cfg, "jcbb", 1);
    check_invariants(&r);
    assert!(r.counts.rates().aa > 0.95, "AA {}", r.counts.rates().aa);
    let e = mean_abs_error(&r);
    assert!(
        e[0] < 2.5 && e[1] < 2.5 && e[2] < 0.05,
        "webmap mean |error| {e:?}"
    );
}

#[test]
fn landmark_management_keeps_clutter_out_of_the_map() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = SimConfig {
        clutter_mean: 1.0,
        detection_probability: 0.9,
        loops: 1,
        ..SimConfig::default()
    };
    let assoc = build("jcbb", &AssocConfig::default()).expect("jcbb");
    let run = |landmarks: LandmarkConfig| {
        run_once(
            &m,
            &cfg,
            &SlamParams {
                landmarks,
                ..SlamParams::from_sim(&cfg)
            },
            &EvalConfig::default(),
            assoc.as_ref(),
            RunSeed { seed: 3, run: 0 },
            &FakeClock::new(Duration::from_micros(1)),
        )
        .expect("run")
    };
    let paper = run(LandmarkConfig::paper());
    let managed = run(LandmarkConfig::default());
    for r in [&paper, &managed] {
        check_invariants(r);
        assert!(r.landmarks_seen <= m.landmarks.len() && r.landmarks_seen > 20);
        assert_eq!(
            r.features_created,
            r.map.len() + r.removed.total() as usize,
            "every feature is in the map or was removed"
        );
        assert!(r.clutter_created >= r.clutter_features);
    }
    assert_eq!(paper.removed.total(), 0);
    assert!(
        paper.map.len() as f64 > 2.0 * paper.landmarks_seen as f64,
        "clutter floods the map"
    );
    // Management removes the clutter (and the duplicates) and keeps the landmarks.
    assert!(managed.removed.clutter > 100, "{:?}", managed.removed);
    assert!(
        managed.clutter_features < 10,
        "{} clutter features",
        managed.clutter_features
    );
    assert!(
        (managed.map.len() as f64) < 1.25 * managed.landmarks_seen as f64,
        "map {} for {} landmarks seen: {:?}, {} duplicates, {} clutter",
        managed.map.len(),
        managed.landmarks_seen,
        managed.removed,
        managed.duplicates,
        managed.clutter_features
    );
    assert!(managed.counts.rates().aa > paper.counts.rates().aa);
    // The map's features are in step with the filter's.
    assert_eq!(managed.map.len(), managed.steps.last().map_or(0, |s| s.map_size));
}

#[test]
fn clutter_becomes_features_of_no_landmark() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = SimConfig {
        clutter_mean: 0.5,
        loops: 1,
        ..SimConfig::default()
    };
    let r = run_with(&m, &cfg, "jcbb", 2);
    check_invariants(&r);
    // Every unpaired measurement is a new feature for JCBB, so clutter enters the map; a
    // clutter measurement left unpaired is a true negative.
    assert!(r.clutter_features > 50, "{} clutter features", r.clutter_features);
    assert!(r.counts.tn as usize >= r.clutter_features);
    assert!(r.counts.rates().aa > 0.9, "AA {}", r.counts.rates().aa);
}

#[test]
fn timing_goes_through_the_injected_clock() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = SimConfig {
        loops: 1,
        ..SimConfig::default()
    };
    let assoc = build("scnn", &AssocConfig::default()).expect("scnn");
    let tick = Duration::from_millis(1);
    let r = run_once(
        &m,
        &cfg,
        &SlamParams::from_sim(&cfg),
        &EvalConfig::default(),
        assoc.as_ref(),
        RunSeed::from(1),
        &FakeClock::new(tick),
    )
    .expect("run");
    // Per scan the clock is read five times, a tick apart: before the predictions since
    // the previous scan, around the association, around the update. So the association
    // takes one tick, the step (predictions + association, then update) three.
    for s in &r.steps {
        assert_eq!(s.assoc_time, tick);
        assert_eq!(s.step_time, 3 * tick, "predictions and association + update");
        assert_eq!(s.assoc_cpu, None, "the fake clock has no CPU time");
        assert_eq!(s.preempted, None);
    }
    let obs = r.steps.len() as u32;
    assert_eq!(r.assoc_time, obs * tick);
    // Predictions after the last scan are one more span.
    let trailing = u32::from(r.steps.last().is_some_and(|s| s.step + 1 < r.control_steps));
    assert_eq!(r.slam_time, (3 * obs + trailing) * tick);
    assert_eq!(r.slam_cpu, None);
}

#[test]
fn cpu_time_and_preemption_come_from_the_clock() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = SimConfig {
        loops: 1,
        ..SimConfig::default()
    };
    let assoc = build("jcbb", &AssocConfig::default()).expect("jcbb");
    // Every reading: 1 ms of wall time, 1 ms of CPU; every sixth reading also 10 ms of
    // wall time off the CPU and one context switch.
    let ms = Duration::from_millis;
    let mut ticks = vec![
        Tick {
            wall: ms(1),
            cpu: ms(1),
            switches: 0
        };
        5
    ];
    ticks.push(Tick {
        wall: ms(11),
        cpu: ms(1),
        switches: 1,
    });
    let r = run_once(
        &m,
        &cfg,
        &SlamParams::from_sim(&cfg),
        &EvalConfig::default(),
        assoc.as_ref(),
        RunSeed::from(1),
        &FakeCpuClock::new(&ticks),
    )
    .expect("run");
    // Six readings per scan (around the predictions, the association and the update): the
    // sixth (closing the update) is the slow one, so every step takes 3 ms of CPU and 13 ms
    // of wall time and was switched out once.
    for s in &r.steps {
        assert_eq!(s.assoc_cpu, Some(ms(1)));
        assert_eq!(s.assoc_time, ms(1));
        assert_eq!(s.step_cpu, Some(ms(3)));
        assert_eq!(s.step_time, ms(13));
        assert_eq!(s.preempted, Some(true));
    }
    let obs = r.steps.len() as u32;
    assert_eq!(r.assoc_cpu, Some(obs * ms(1)));
    assert!(r.slam_cpu.expect("cpu") >= obs * ms(3));
    let t = vpslam::sim::montecarlo::timing(std::slice::from_ref(&r));
    assert_eq!(t.steps.preempted_steps, Some(obs as u64));
    assert!(t.steps.step_cpu_ms.expect("cpu").max < t.steps.step_ms.max);
}

// ---------------------------------------------------------------- Monte Carlo

fn small_spec() -> EmbeddedMapSpec {
    EmbeddedMapSpec {
        n_waypoints: 8,
        semi_axes: (35.0, 25.0),
        n_landmarks: 40,
        ..EmbeddedMapSpec::default()
    }
}

/// The result without timing and without the thread count it was computed with.
fn without_timing(mut r: StudyResult) -> StudyResult {
    r.config.threads = 0;
    for m in &mut r.methods {
        m.timing = Default::default();
        for s in &mut m.per_step {
            s.assoc_ms = 0.0;
        }
    }
    for row in &mut r.rows {
        row.slam_wall_s = 0.0;
        row.assoc_wall_s = 0.0;
        row.slam_cpu_s = None;
        row.assoc_cpu_s = None;
        row.assoc_ms_max = 0.0;
        row.assoc_cpu_ms_max = None;
    }
    r
}

#[test]
fn monte_carlo_is_independent_of_the_thread_count() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let methods = [("jcbb", AssocConfig::default()), ("scnn", AssocConfig::default())];
    let study = |threads| {
        let cfg = StudyConfig {
            sim: SimConfig {
                loops: 1,
                ..SimConfig::default()
            },
            runs: 3,
            seed: 42,
            threads,
            ..StudyConfig::default()
        };
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let progress = |p: &Progress<'_>| {
            assert!(p.done <= p.total && p.total == 6);
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let r = monte_carlo(
            &m,
            &cfg,
            &methods,
            &FakeClock::new(Duration::from_micros(3)),
            &progress,
        )
        .expect("study");
        assert_eq!(calls.into_inner(), 6);
        r
    };
    let one = study(1);
    let two = study(2);
    let (one, two) = (without_timing(one), without_timing(two));
    assert_eq!(
        serde_json::to_string(&one).expect("json"),
        serde_json::to_string(&two).expect("json")
    );

    // The summary is the sum of its rows, and run k is the plain run with seed (42, k).
    for (mi, ms) in one.methods.iter().enumerate() {
        let mut c = Counts::default();
        for row in one.rows.iter().filter(|r| r.method == ms.method) {
            c += row.counts;
        }
        assert_eq!(c, ms.counts);
        assert_eq!(ms.rates, c.rates());
        assert!(c.total() > 100);
        assert_eq!(ms.per_step.len(), one.rows[mi * 3].observation_steps);
        assert!(ms.per_step.iter().all(|s| s.runs == 3));
        let ex = ms.example.as_ref().expect("example run");
        assert_eq!(ex.true_path.len(), ex.est_path.len());
    }
    let cfg = SimConfig {
        loops: 1,
        ..SimConfig::default()
    };
    let assoc = build("scnn", &AssocConfig::default()).expect("scnn");
    let direct = run_once(
        &m,
        &cfg,
        &SlamParams {
            landmarks: StudyConfig::default().landmarks,
            ..SlamParams::from_sim(&cfg)
        },
        &EvalConfig::default(),
        assoc.as_ref(),
        RunSeed { seed: 42, run: 2 },
        &FakeClock::new(Duration::ZERO),
    )
    .expect("run");
    let row = one
        .rows
        .iter()
        .find(|r| r.method == "scnn" && r.run == 2)
        .expect("row");
    assert_eq!(row.counts, direct.counts);
    assert_eq!(row.map_size, direct.map.len());

    let csv = one.runs_csv().expect("csv");
    assert_eq!(csv.lines().count(), 1 + 6);
    assert!(csv.lines().next().is_some_and(|h| h.contains("jc_ekf-jc_share")));
    let steps = one.steps_csv().expect("csv");
    assert_eq!(
        steps.lines().count(),
        1 + one.methods.iter().map(|m| m.per_step.len()).sum::<usize>()
    );
}

/// A method written outside the crate: JCBB under another name, through the public trait.
struct External(Box<dyn vpslam::assoc::Associator>);

impl vpslam::assoc::Associator for External {
    fn name(&self) -> &str {
        "external"
    }
    fn associate(
        &self,
        frame: &vpslam::assoc::Frame<'_>,
    ) -> Result<vpslam::assoc::Association, vpslam::assoc::AssocError> {
        self.0.associate(frame)
    }
}

#[test]
fn monte_carlo_with_runs_an_external_associator_like_a_named_one() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let cfg = StudyConfig {
        sim: SimConfig {
            loops: 1,
            ..SimConfig::default()
        },
        runs: 2,
        seed: 5,
        threads: 2,
        ..StudyConfig::default()
    };
    let clock = FakeClock::new(Duration::from_micros(3));
    let named = monte_carlo(&m, &cfg, &[("jcbb", AssocConfig::default())], &clock, &|_| {}).expect("study");
    let external = External(build("jcbb", &AssocConfig::default()).expect("jcbb"));
    let names = std::sync::Mutex::new(Vec::new());
    let with = vpslam::sim::monte_carlo_with(
        &m,
        &cfg,
        &[vpslam::sim::Method::new(&external)],
        &clock,
        &|p: &Progress<'_>| names.lock().expect("lock").push(p.method.to_string()),
    )
    .expect("study");
    assert_eq!(names.into_inner().expect("lock"), ["external", "external"]);
    assert_eq!(with.methods[0].method, "external");
    assert!(with.rows.iter().all(|r| r.method == "external"));
    let rename = |r: StudyResult| {
        let mut r = without_timing(r);
        for s in &mut r.methods {
            s.method = "m".into();
        }
        for row in &mut r.rows {
            row.method = "m".into();
        }
        serde_json::to_string(&r).expect("json")
    };
    assert_eq!(rename(named), rename(with));
}

#[test]
fn monte_carlo_rejects_unknown_methods() {
    let m = generate_dense_map(&small_spec()).expect("valid spec");
    let res = monte_carlo(
        &m,
        &StudyConfig {
            runs: 1,
            ..StudyConfig::default()
        },
        &[("nearest", AssocConfig::default())],
        &FakeClock::new(Duration::ZERO),
        &|_: &Progress<'_>| {},
    );
    assert!(matches!(res, Err(SimError::InvalidConfig(_))));
}
