//! One behavioural suite stamped onto every association method by `assoc_suite!`.
//!
//! Every case is a state-form frame (pose, map, covariance, measurements) run through
//! `assoc::build(name, &cfg)`, so the same cases apply to any method that takes a frame,
//! and each asserts only what any correct method must do. Maps are laid out in front of
//! the sensor and within its range so that local-region methods see them.

#![allow(non_snake_case)]

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};
use vpslam::assoc::problem::StateProblem;
use vpslam::assoc::{build, AssocConfig, Association, Decision};
use vpslam::model::{BearingConvention, RangeBearing};

/// Builds a frame: estimated pose `est` with covariance `P_vv`, landmarks `map` (each with
/// variance `lm_var`, uncorrelated), and the exact observations, from the true pose
/// `truth`, of the points `seen` (map landmarks or points not in the map).
pub fn frame(
    est: Vector3<f64>,
    P_vv: Matrix3<f64>,
    truth: Vector3<f64>,
    map: &[Vector2<f64>],
    lm_var: f64,
    seen: &[Vector2<f64>],
) -> StateProblem {
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.5f64.to_radians(), 40.0);
    let d = 3 + 2 * map.len();
    let mut x = DVector::zeros(d);
    x.fixed_rows_mut::<3>(0).copy_from(&est);
    for (j, f) in map.iter().enumerate() {
        x[3 + 2 * j] = f.x;
        x[4 + 2 * j] = f.y;
    }
    let mut P = DMatrix::identity(d, d) * lm_var;
    P.fixed_view_mut::<3, 3>(0, 0).copy_from(&P_vv);
    let z = seen.iter().map(|f| sensor.predict(&truth, f)).collect();
    StateProblem {
        x,
        P,
        z,
        sensor,
        cfg: AssocConfig::default(),
    }
}

/// A well-separated map in front of a sensor at the origin heading +y (φ = π/2): a grid
/// 6 m apart, 8 to 26 m ahead, one row staggered.
pub fn grid_map() -> Vec<Vector2<f64>> {
    let mut m = Vec::new();
    for row in 0..4 {
        for col in 0..5 {
            let stagger = if row % 2 == 1 { 3.0 } else { 0.0 };
            m.push(Vector2::new(
                -12.0 + 6.0 * col as f64 + stagger,
                8.0 + 6.0 * row as f64,
            ));
        }
    }
    m
}

pub fn heading_y() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)
}

pub fn small_pose_cov() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(0.05, 0.05, 0.0005))
}

pub fn matched(a: &Association) -> Vec<Option<usize>> {
    a.decisions
        .iter()
        .map(|d| match d {
            Decision::Matched(j) => Some(*j),
            _ => None,
        })
        .collect()
}

pub fn no_feature_twice(a: &Association) -> bool {
    let mut js: Vec<usize> = matched(a).into_iter().flatten().collect();
    let k = js.len();
    js.sort_unstable();
    js.dedup();
    js.len() == k
}

pub fn run(name: &str, p: &StateProblem) -> Association {
    let assoc = build(name, &p.cfg).expect("known method");
    let a = assoc.associate(&p.frame()).expect("association succeeds");
    assert_eq!(
        a.decisions.len(),
        p.z.len(),
        "{name}: one decision per measurement"
    );
    assert!(
        no_feature_twice(&a),
        "{name}: a feature used twice: {:?}",
        a.decisions
    );
    assert_eq!(
        a.diag.pairings,
        matched(&a).iter().flatten().count(),
        "{name}: pairings diagnostic"
    );
    a
}

macro_rules! assoc_suite {
    ($module:ident, $name:expr) => {
        mod $module {
            use super::*;

            const NAME: &str = $name;

            #[test]
            fn exact_observations_of_a_known_map_are_all_matched_correctly() {
                let map = grid_map();
                let p = frame(heading_y(), small_pose_cov(), heading_y(), &map, 0.01, &map);
                let a = run(NAME, &p);
                let expected: Vec<Option<usize>> = (0..map.len()).map(Some).collect();
                assert_eq!(matched(&a), expected);
                // Exact observations: zero for a linearised model; a sigma-point prediction is
                // biased by the curvature of h, which here is far below any NIS of note.
                assert!(
                    a.diag.joint_nis < 0.1,
                    "exact observations: joint NIS {}",
                    a.diag.joint_nis
                );
            }

            #[test]
            fn a_subset_in_shuffled_order_is_matched_correctly() {
                let map = grid_map();
                let order = [7usize, 2, 13, 0, 18, 9, 4];
                let seen: Vec<Vector2<f64>> = order.iter().map(|&j| map[j]).collect();
                let p = frame(
                    heading_y(),
                    small_pose_cov(),
                    heading_y(),
                    &map,
                    0.01,
                    &seen,
                );
                let a = run(NAME, &p);
                assert_eq!(
                    matched(&a),
                    order.iter().map(|&j| Some(j)).collect::<Vec<_>>()
                );
            }

            #[test]
            fn a_small_pose_error_is_absorbed() {
                // The vehicle is 0.4 m right of and 0.3 m behind its estimate, 1° off.
                let map = grid_map();
                let truth = Vector3::new(0.4, -0.3, std::f64::consts::FRAC_PI_2 + 1f64.to_radians());
                let P_vv = Matrix3::from_diagonal(&Vector3::new(0.25, 0.25, 3f64.to_radians().powi(2)));
                let seen: Vec<Vector2<f64>> = [1usize, 6, 8, 12, 15, 17].iter().map(|&j| map[j]).collect();
                let p = frame(heading_y(), P_vv, truth, &map, 0.01, &seen);
                let a = run(NAME, &p);
                assert_eq!(
                    matched(&a),
                    vec![Some(1), Some(6), Some(8), Some(12), Some(15), Some(17)]
                );
            }

            #[test]
            fn unseen_landmarks_among_known_ones_are_new() {
                let map = grid_map();
                // Two points in range but off the grid, 8 m and more from any landmark (NIS in
                // the hundreds, beyond any reasonable noise threshold).
                let fresh = [Vector2::new(-25.0, 15.0), Vector2::new(22.0, 30.0)];
                let seen = vec![map[0], fresh[0], map[11], fresh[1], map[3]];
                let p = frame(
                    heading_y(),
                    small_pose_cov(),
                    heading_y(),
                    &map,
                    0.01,
                    &seen,
                );
                let a = run(NAME, &p);
                assert_eq!(matched(&a), vec![Some(0), None, Some(11), None, Some(3)]);
                assert_eq!(a.decisions[1], Decision::New);
                assert_eq!(a.decisions[3], Decision::New);
            }

            #[test]
            fn nothing_compatible_leaves_everything_new() {
                let map = grid_map();
                // Far from every landmark (more than 10 m) but in front and in range.
                let seen = [
                    Vector2::new(-30.0, 20.0),
                    Vector2::new(30.0, 25.0),
                    Vector2::new(25.0, 5.0),
                ];
                let p = frame(
                    heading_y(),
                    small_pose_cov(),
                    heading_y(),
                    &map,
                    0.01,
                    &seen,
                );
                let a = run(NAME, &p);
                assert_eq!(a.decisions, vec![Decision::New; 3]);
                assert_eq!(a.diag.pairings, 0);
                assert_eq!(a.diag.joint_nis, 0.0);
            }

            #[test]
            fn empty_map_leaves_everything_new() {
                let seen = [Vector2::new(0.0, 10.0), Vector2::new(5.0, 15.0)];
                let p = frame(heading_y(), small_pose_cov(), heading_y(), &[], 0.01, &seen);
                let a = run(NAME, &p);
                assert_eq!(a.decisions, vec![Decision::New; 2]);
            }

            #[test]
            fn zero_measurements_give_no_decisions() {
                let map = grid_map();
                let p = frame(heading_y(), small_pose_cov(), heading_y(), &map, 0.01, &[]);
                let a = run(NAME, &p);
                assert!(a.decisions.is_empty());
                assert_eq!(a.diag.pairings, 0);
            }

            #[test]
            fn two_measurements_competing_for_one_feature_pair_at_most_once() {
                let map = vec![Vector2::new(0.0, 12.0), Vector2::new(10.0, 20.0)];
                // Both 0.15 m from landmark 0, on either side; nothing else near.
                let seen = [Vector2::new(-0.15, 12.0), Vector2::new(0.15, 12.0)];
                let p = frame(
                    heading_y(),
                    small_pose_cov(),
                    heading_y(),
                    &map,
                    0.01,
                    &seen,
                );
                let a = run(NAME, &p);
                let m = matched(&a);
                assert!(
                    m.iter().filter(|j| **j == Some(0)).count() <= 1,
                    "{:?}",
                    a.decisions
                );
                assert!(!m.contains(&Some(1)), "{:?}", a.decisions);
            }

            #[test]
            fn deterministic() {
                let map = grid_map();
                let truth = Vector3::new(0.8, 0.5, std::f64::consts::FRAC_PI_2 - 0.02);
                let P_vv = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.001));
                let seen: Vec<Vector2<f64>> = map.iter().step_by(2).copied().collect();
                let p = frame(heading_y(), P_vv, truth, &map, 0.04, &seen);
                assert_eq!(run(NAME, &p), run(NAME, &p));
            }

            #[test]
            fn diagnostics_are_filled() {
                let map = grid_map();
                let seen = vec![map[5], map[6], Vector2::new(-30.0, 20.0)];
                let p = frame(
                    heading_y(),
                    small_pose_cov(),
                    heading_y(),
                    &map,
                    0.01,
                    &seen,
                );
                let a = run(NAME, &p);
                assert_eq!(a.diag.individual_nis.len(), 3);
                assert!(
                    a.diag.individual_nis[0] < 0.01,
                    "{:?}",
                    a.diag.individual_nis
                );
                assert!(a.diag.individual_nis[2] > 100.0);
                assert!(a.diag.groups >= 1);
                assert!(a.diag.local_features >= 2 && a.diag.local_features <= map.len());
            }
        }
    };
}

assoc_suite!(icnn, "icnn");
assoc_suite!(scnn, "scnn");
assoc_suite!(jcbb, "jcbb");
assoc_suite!(ocdjcbb, "ocdjcbb");
assoc_suite!(ocdjcbb_wide, "ocdjcbb-wide");
assoc_suite!(ocdjcbb_noregion, "ocdjcbb-noregion");
assoc_suite!(ocdjcbb_nogroup, "ocdjcbb-nogroup");
assoc_suite!(ocdjcbb_ekf, "ocdjcbb-ekf");
assoc_suite!(ocdjcbb_blockdiag, "ocdjcbb-blockdiag");
assoc_suite!(ocdjcbb_noaug, "ocdjcbb-noaug");
