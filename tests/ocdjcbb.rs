//! OCDJCBB: local region (Eq. 7), OPTICS grouping (Table I), central-difference joint model
//! (Eqs. 8–19), augmented threshold (3.4) and the combination of groups.
#![allow(non_snake_case)]

use std::collections::BTreeSet;
use std::f64::consts::{FRAC_PI_2, PI};

use approx::assert_relative_eq;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use vpslam::assoc::cdt::{self, CdtConfig, CdtModel, CovarianceMode};
use vpslam::assoc::gating::chi2_quantile;
use vpslam::assoc::linear::EkfModel;
use vpslam::assoc::ocdjcbb::{AugmentedThreshold, Ocdjcbb, OcdjcbbConfig, Variant};
use vpslam::assoc::optics::{self, GroupingConfig};
use vpslam::assoc::region;
use vpslam::assoc::{AssocConfig, AssocError, Associator, Decision, Frame, JointModel, METHOD_NAMES};
use vpslam::geometry::wrap_angle;
use vpslam::model::{BearingConvention, RangeBearing};

// ---------------------------------------------------------------------------------------
// Fixtures

struct Owned {
    x: DVector<f64>,
    P: DMatrix<f64>,
    z: Vec<Vector2<f64>>,
    sensor: RangeBearing,
}

impl Owned {
    fn frame(&self) -> Frame<'_> {
        Frame {
            x: self.x.as_view(),
            P: self.P.as_view(),
            z: &self.z,
            sensor: &self.sensor,
        }
    }
}

fn state(pose: [f64; 3], lms: &[[f64; 2]]) -> DVector<f64> {
    let mut x = pose.to_vec();
    for l in lms {
        x.extend_from_slice(l);
    }
    DVector::from_vec(x)
}

/// An EKF-SLAM-like covariance: pose error `e_v ~ N(0, Pv)`, each landmark
/// `f_j = (its mean) + e_v.xy + φ-lever·e_v.φ + e_j` with `e_j ~ N(0, σl² I)`, so the
/// landmarks are correlated with the pose and with each other.
fn slam_covariance(x: &DVector<f64>, Pv: &nalgebra::Matrix3<f64>, sigma_l: f64) -> DMatrix<f64> {
    let n = (x.len() - 3) / 2;
    let dim = 3 + 2 * n;
    let mut J = DMatrix::zeros(dim, 3 + 2 * n);
    for r in 0..3 {
        J[(r, r)] = 1.0;
    }
    for j in 0..n {
        let (dx, dy) = (x[3 + 2 * j] - x[0], x[4 + 2 * j] - x[1]);
        let r = 3 + 2 * j;
        J[(r, 0)] = 1.0;
        J[(r + 1, 1)] = 1.0;
        J[(r, 2)] = -dy;
        J[(r + 1, 2)] = dx;
        J[(r, r)] = 1.0;
        J[(r + 1, r + 1)] = 1.0;
    }
    let mut Sigma = DMatrix::zeros(dim, dim);
    Sigma.view_mut((0, 0), (3, 3)).copy_from(Pv);
    for k in 3..dim {
        Sigma[(k, k)] = sigma_l * sigma_l;
    }
    let P = &J * Sigma * J.transpose();
    (&P + P.transpose()) * 0.5
}

fn sample_gaussian(rng: &mut ChaCha8Rng, mean: &DVector<f64>, P: &DMatrix<f64>) -> DVector<f64> {
    let L = P.clone().cholesky().expect("test covariance is PD").l();
    let n = DVector::from_fn(mean.len(), |_, _| rng.sample::<f64, _>(StandardNormal));
    mean + L * n
}

fn cfg_with(f: impl FnOnce(&mut OcdjcbbConfig)) -> AssocConfig {
    let mut c = AssocConfig::default();
    f(&mut c.ocdjcbb);
    c
}

fn variant(name: &str) -> Variant {
    Variant::from_name(name).unwrap_or_else(|| panic!("unknown variant {name}"))
}

fn ocd_names() -> Vec<&'static str> {
    METHOD_NAMES
        .iter()
        .copied()
        .filter(|n| n.starts_with("ocdjcbb"))
        .collect()
}

fn matched_features(d: &[Decision]) -> Vec<usize> {
    d.iter()
        .filter_map(|x| match x {
            Decision::Matched(j) => Some(*j),
            _ => None,
        })
        .collect()
}

fn assert_no_feature_twice(d: &[Decision]) {
    let m = matched_features(d);
    let s: BTreeSet<usize> = m.iter().copied().collect();
    assert_eq!(s.len(), m.len(), "a feature is used twice: {d:?}");
}

// ---------------------------------------------------------------------------------------
// Local region, Eq. 7

fn region_of(pose: [f64; 3], lms: &[[f64; 2]], r: f64, d: f64) -> Vec<usize> {
    region_rear(pose, lms, r, d, 0.0)
}

fn region_rear(pose: [f64; 3], lms: &[[f64; 2]], r: f64, d: f64, rear: f64) -> Vec<usize> {
    let x = state(pose, lms);
    let o = Owned {
        P: DMatrix::identity(x.len(), x.len()),
        x,
        z: vec![],
        sensor: RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, r),
    };
    region::local_features(&o.frame(), r, d, rear)
}

#[test]
fn region_inside_behind_beyond_corners_and_boundary() {
    // Sensor at (10, 5) heading φ = 0.4; r = 30, d = 5: radius 35.
    let (x0, y0, phi) = (10.0, 5.0, 0.4);
    let at = |dist: f64, ang: f64| [x0 + dist * (phi + ang).cos(), y0 + dist * (phi + ang).sin()];
    let lms = [
        at(20.0, 0.0),              // 0 inside, straight ahead
        at(20.0, PI),               // 1 behind
        at(36.0, 0.0),              // 2 beyond r + d
        at(34.0, 1.2),              // 3 inside, off to the left
        at(34.0, -1.2),             // 4 inside, off to the right
        [x0 + 30.0, y0 + 30.0],     // 5 box corner: inside the box, outside the circle
        [x0 + 34.9, y0 + 0.5],      // 6 inside the box and circle, ahead
        at(10.0, FRAC_PI_2 + 1e-6), // 7 just behind the dividing line
        at(10.0, FRAC_PI_2 - 1e-6), // 8 just ahead of it
        [x0 + 35.0, y0],            // 9 on the box edge and circle: excluded (strict)
        at(35.0 - 1e-9, 0.0),       // 10 just inside the circle
        at(35.0 + 1e-9, 0.0),       // 11 just outside
        at(34.0, 2.0),              // 12 in the circle but behind
    ];
    assert_eq!(region_of([x0, y0, phi], &lms, 30.0, 5.0), vec![0, 3, 4, 6, 8, 10]);
    // d widens the region: with d = 0 only features within 30 m stay.
    assert_eq!(region_of([x0, y0, phi], &lms, 30.0, 0.0), vec![0, 8]);
    // On the dividing line exactly (projection 0, heading along +x): excluded.
    assert!(region_of([x0, y0, 0.0], &[[x0, y0 + 10.0], [x0, y0 - 10.0]], 30.0, 5.0).is_empty());
    // On the edge of the box (|dx| = r + d) but off the circle: excluded.
    assert!(region_of([x0, y0, 0.0], &[[x0 + 35.0, y0 + 1.0]], 30.0, 5.0).is_empty());
}

#[test]
fn region_is_the_laser_field_of_view_widened_by_d() {
    // With the laser convention a feature is in the region iff its predicted range is
    // < r + d and its predicted bearing is in (0, π); vehicle convention: (−π/2, π/2).
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for conv in [BearingConvention::Laser, BearingConvention::Vehicle] {
        let sensor = RangeBearing::new(conv, 0.1, 0.01, 20.0);
        let pose = Vector3::new(3.0, -2.0, 2.5);
        let lms: Vec<[f64; 2]> = (0..400)
            .map(|_| [rng.random_range(-30.0..36.0), rng.random_range(-34.0..30.0)])
            .collect();
        let got = region_of([pose.x, pose.y, pose.z], &lms, 20.0, 4.0);
        let want: Vec<usize> = (0..lms.len())
            .filter(|&j| {
                let z = sensor.predict(&pose, &Vector2::new(lms[j][0], lms[j][1]));
                let b = wrap_angle(z.y - conv.offset());
                z.x < 24.0 && b > -FRAC_PI_2 && b < FRAC_PI_2
            })
            .collect();
        assert_eq!(got, want, "{conv:?}");
    }
}

proptest! {
    #[test]
    fn region_matches_brute_force_half_disc(
        pose in (-50.0..50.0f64, -50.0..50.0f64, -4.0..4.0f64),
        lms in proptest::collection::vec((-100.0..100.0f64, -100.0..100.0f64), 0..60),
        r in 0.0..60.0f64,
        d in 0.0..10.0f64,
        rear in prop_oneof![Just(0.0f64), 0.0..10.0f64],
    ) {
        let lm: Vec<[f64; 2]> = lms.iter().map(|&(a, b)| [a, b]).collect();
        let got = region_rear([pose.0, pose.1, pose.2], &lm, r, d, rear);
        let want: Vec<usize> = (0..lm.len()).filter(|&j| {
            let (dx, dy) = (lm[j][0] - pose.0, lm[j][1] - pose.1);
            dx * pose.2.cos() + dy * pose.2.sin() > -rear && dx.hypot(dy) < r + d
        }).collect();
        // The box test is implied by the circle test; hypot and the squared form may
        // disagree only within rounding of the boundary.
        for j in got.iter().chain(&want) {
            let (dx, dy) = (lm[*j][0] - pose.0, lm[*j][1] - pose.1);
            let on_edge = (dx.hypot(dy) - (r + d)).abs() < 1e-9
                || (dx * pose.2.cos() + dy * pose.2.sin() + rear).abs() < 1e-9;
            prop_assert!(on_edge || (got.contains(j) == want.contains(j)));
        }
        // A margin only adds features: Eq. 7's region is a subset.
        let eq7 = region_of([pose.0, pose.1, pose.2], &lm, r, d);
        prop_assert!(eq7.iter().all(|j| got.contains(j)));
    }
}

// ---------------------------------------------------------------------------------------
// Grouping, Table I

fn blob(cx: f64, cy: f64, n: usize, spread: f64, rng: &mut ChaCha8Rng) -> Vec<Vector2<f64>> {
    (0..n)
        .map(|_| {
            Vector2::new(
                cx + spread * rng.random_range(-1.0..1.0),
                cy + spread * rng.random_range(-1.0..1.0),
            )
        })
        .collect()
}

/// The partition as a set of sets of point labels.
fn partition(groups: &[Vec<usize>], label: &[usize]) -> BTreeSet<BTreeSet<usize>> {
    groups
        .iter()
        .map(|g| g.iter().map(|&i| label[i]).collect())
        .collect()
}

fn assert_is_partition(groups: &[Vec<usize>], m: usize) {
    let mut seen = vec![0; m];
    for g in groups {
        assert!(!g.is_empty(), "empty group in {groups:?}");
        for &i in g {
            seen[i] += 1;
        }
    }
    assert!(
        seen.iter().all(|&c| c == 1),
        "not a partition of 0..{m}: {groups:?}"
    );
}

#[test]
fn three_clusters_and_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut pts = Vec::new();
    pts.extend(blob(10.0, 0.0, 5, 0.6, &mut rng)); // 0..5
    pts.extend(blob(0.0, 20.0, 6, 0.6, &mut rng)); // 5..11
    pts.extend(blob(-15.0, 5.0, 4, 0.6, &mut rng)); // 11..15
    pts.push(Vector2::new(30.0, 30.0)); // 15 isolated
    pts.push(Vector2::new(-30.0, -25.0)); // 16 isolated
    pts.push(Vector2::new(25.0, -20.0)); // 17 isolated
    let g = optics::group(&pts, &GroupingConfig::default());
    assert_is_partition(&g.groups, pts.len());
    assert!(g.has_noise_group);
    assert_eq!(g.groups.len(), 4, "{g:?}");
    assert_eq!(g.groups[3], vec![15, 16, 17]);
    let want: BTreeSet<BTreeSet<usize>> = [
        (0..5).collect(),
        (5..11).collect(),
        (11..15).collect(),
        (15..18).collect(),
    ]
    .into_iter()
    .collect();
    let id: Vec<usize> = (0..pts.len()).collect();
    assert_eq!(partition(&g.groups, &id), want);
    // ε lies between the blob scale and the gap, and the reachability plot separates
    // the clusters: within a cluster reachability ≤ ε, each cluster starts undefined.
    assert!(g.eps >= 1.0 && g.eps < 10.0, "eps {}", g.eps);
    assert_eq!(g.order.len(), 15);
    let starts = g
        .order
        .iter()
        .filter(|&&p| g.reachability[p].is_infinite())
        .count();
    assert_eq!(starts, 3);
    for &p in &g.order {
        assert!(g.reachability[p].is_infinite() || g.reachability[p] <= g.eps);
    }
    for i in 15..18 {
        assert!(g.reachability[i].is_infinite() && g.core_distance[i].is_infinite());
    }
    let labels = g.labels(pts.len());
    for (i, l) in labels.iter().enumerate() {
        match i {
            0..=14 => assert!(l.is_some_and(|c| g.groups[c].contains(&i))),
            _ => assert_eq!(*l, None),
        }
    }
}

#[test]
fn grouping_edge_cases() {
    let cfg = GroupingConfig::default();
    let g = optics::group(&[], &cfg);
    assert!(g.groups.is_empty() && g.order.is_empty());
    let g = optics::group(&[Vector2::new(3.0, 4.0)], &cfg);
    assert_eq!(g.groups, vec![vec![0]]);
    assert!(g.has_noise_group);
    let g = optics::group(&[Vector2::new(3.0, 4.0), Vector2::new(3.1, 4.0)], &cfg);
    assert_eq!(
        g.groups,
        vec![vec![0, 1]],
        "fewer than MinPts points: one (noise) group"
    );
    // All in one tight cluster.
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pts = blob(5.0, 5.0, 9, 0.8, &mut rng);
    let g = optics::group(&pts, &cfg);
    assert_eq!(g.groups, vec![(0..9).collect::<Vec<_>>()]);
    assert!(!g.has_noise_group);
    // All noise: far apart, further than the ceiling of ε.
    let pts: Vec<Vector2<f64>> = (0..6).map(|k| Vector2::new(40.0 * k as f64, 0.0)).collect();
    let g = optics::group(&pts, &cfg);
    assert_eq!(g.groups, vec![(0..6).collect::<Vec<_>>()]);
    assert!(g.has_noise_group && g.order.is_empty());
    // A non-finite point is noise and does not disturb the rest.
    let mut pts = blob(0.0, 0.0, 4, 0.3, &mut rng);
    pts.push(Vector2::new(f64::NAN, 1.0));
    let g = optics::group(&pts, &cfg);
    assert_eq!(g.groups, vec![vec![0, 1, 2, 3], vec![4]]);
}

#[test]
fn grouping_from_measurements_uses_sensor_plane_geometry() {
    // Two trees close in the plane but far apart in bearing index terms are one group;
    // a wrap of the laser bearing does not matter.
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 50.0);
    let pose = Vector3::new(0.0, 0.0, 0.0);
    let lms = [
        [20.0, 0.0],
        [20.5, 0.6],
        [19.6, -0.5],
        [0.5, 25.0],
        [-0.2, 24.4],
        [0.4, 24.0],
    ];
    let z: Vec<Vector2<f64>> = lms
        .iter()
        .map(|l| sensor.predict(&pose, &Vector2::new(l[0], l[1])))
        .collect();
    let pts = optics::sensor_points(&z, sensor.convention);
    for (p, l) in pts.iter().zip(&lms) {
        assert_relative_eq!(p.norm(), Vector2::new(l[0], l[1]).norm(), epsilon = 1e-9);
    }
    let g = optics::group(&pts, &GroupingConfig::default());
    assert_eq!(g.groups, vec![vec![0, 1, 2], vec![3, 4, 5]]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn grouping_is_a_partition_and_invariant_to_permutation(
        pts in proptest::collection::vec((-30.0..30.0f64, -30.0..30.0f64), 0..40),
        seed in 0u64..1000,
        min_pts in 1usize..5,
        xi in proptest::option::of(0.1..0.9f64),
    ) {
        let pts: Vec<Vector2<f64>> = pts.iter().map(|&(a, b)| Vector2::new(a, b)).collect();
        let cfg = GroupingConfig { min_pts, xi, ..GroupingConfig::default() };
        let g = optics::group(&pts, &cfg);
        assert_is_partition(&g.groups, pts.len());
        // Same input, same output.
        prop_assert_eq!(&optics::group(&pts, &cfg), &g);
        // Permuted input: the same partition of the points.
        let mut perm: Vec<usize> = (0..pts.len()).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for i in (1..perm.len()).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let permuted: Vec<Vector2<f64>> = perm.iter().map(|&i| pts[i]).collect();
        let gp = optics::group(&permuted, &cfg);
        let id: Vec<usize> = (0..pts.len()).collect();
        prop_assert_eq!(partition(&gp.groups, &perm), partition(&g.groups, &id));
        prop_assert_eq!(gp.eps, g.eps);
    }
}

// ---------------------------------------------------------------------------------------
// Central-difference transform

#[test]
fn cdt_is_exact_on_a_linear_model() {
    // y_k = A [pose; f_k] + b with a full (correlated) covariance: CDJC equals EKF-JC,
    // ẑ = A x̄ + b and C Cᵀ + D Dᵀ = H P Hᵀ, for any h > 1.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 4;
    let L = 3 + 2 * n;
    let mean = DVector::from_fn(L, |_, _| rng.random_range(-5.0..5.0));
    let B = DMatrix::from_fn(L, L, |_, _| rng.random_range(-1.0..1.0));
    let P = &B * B.transpose() + DMatrix::identity(L, L) * 0.05;
    let A = nalgebra::Matrix2x5::from_fn(|_, _| rng.random_range(-2.0..2.0));
    let b = Vector2::new(0.7, -1.3);
    let g = |p: &Vector3<f64>, f: &Vector2<f64>| A * nalgebra::Vector5::new(p.x, p.y, p.z, f.x, f.y) + b;
    let mut H = DMatrix::zeros(2 * n, L);
    for k in 0..n {
        for r in 0..2 {
            for c in 0..3 {
                H[(2 * k + r, c)] = A[(r, c)];
            }
            for c in 0..2 {
                H[(2 * k + r, 3 + 2 * k + c)] = A[(r, 3 + c)];
            }
        }
    }
    let want = &H * &P * H.transpose();
    let root = cdt::sqrt_psd(&P).expect("PD");
    for h in [3f64.sqrt(), 1.2, 4.0] {
        let t = cdt::transform(&mean, &root, h, [false, false], g);
        let S = &t.M * t.M.transpose();
        assert_relative_eq!(S, want, epsilon = 1e-9, max_relative = 1e-10);
        let y = &H * &mean;
        for k in 0..n {
            assert_relative_eq!(
                t.zhat[k],
                Vector2::new(y[2 * k], y[2 * k + 1]) + b,
                epsilon = 1e-10
            );
        }
    }
    // Any square root gives the same answer for a linear model: the eigen root.
    let eig = P.clone().symmetric_eigen();
    let mut root = eig.eigenvectors.clone();
    for c in 0..L {
        root.column_mut(c).scale_mut(eig.eigenvalues[c].sqrt());
    }
    let t = cdt::transform(&mean, &root, 3f64.sqrt(), [false, false], g);
    assert_relative_eq!(&t.M * t.M.transpose(), want, epsilon = 1e-9, max_relative = 1e-10);
}

/// A frame around a pose with landmarks at the given (range, world angle) from it.
fn polar_frame(
    pose: [f64; 3],
    polar: &[(f64, f64)],
    Pv: nalgebra::Matrix3<f64>,
    sigma_l: f64,
    sensor: RangeBearing,
) -> Owned {
    let lms: Vec<[f64; 2]> = polar
        .iter()
        .map(|&(r, a)| {
            [
                pose[0] + r * (pose[2] + a).cos(),
                pose[1] + r * (pose[2] + a).sin(),
            ]
        })
        .collect();
    let x = state(pose, &lms);
    let P = slam_covariance(&x, &Pv, sigma_l);
    Owned {
        x,
        P,
        z: vec![],
        sensor,
    }
}

fn ekf_joint_S(frame: &Frame<'_>, feats: &[usize], block_diagonal: bool) -> DMatrix<f64> {
    let n = feats.len();
    let pose = Vector3::new(frame.x[0], frame.x[1], frame.x[2]);
    let idx: Vec<usize> = (0..3)
        .chain(feats.iter().flat_map(|&j| [3 + 2 * j, 4 + 2 * j]))
        .collect();
    let L = idx.len();
    let mut H = DMatrix::zeros(2 * n, L);
    for (k, &j) in feats.iter().enumerate() {
        let lm = Vector2::new(frame.x[3 + 2 * j], frame.x[4 + 2 * j]);
        let (Hx, Hl) = frame.sensor.jacobians(&pose, &lm);
        H.view_mut((2 * k, 0), (2, 3)).copy_from(&Hx);
        H.view_mut((2 * k, 3 + 2 * k), (2, 2)).copy_from(&Hl);
    }
    let block = |r: usize| if r < 3 { 0 } else { 1 + (r - 3) / 2 };
    let Pa = DMatrix::from_fn(L, L, |r, c| {
        if block_diagonal && block(r) != block(c) {
            0.0
        } else {
            frame.P[(idx[r], idx[c])]
        }
    });
    let mut S = &H * Pa * H.transpose();
    for k in 0..n {
        let mut b = S.view_mut((2 * k, 2 * k), (2, 2));
        b += frame.sensor.R;
    }
    S
}

#[test]
fn cdt_model_tends_to_ekf_for_small_uncertainty() {
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 40.0);
    let Pv = nalgebra::Matrix3::new(1e-6, 2e-7, 0.0, 2e-7, 1e-6, 1e-8, 0.0, 1e-8, 1e-8);
    let o = polar_frame(
        [2.0, 1.0, 0.7],
        &[(12.0, 0.3), (20.0, -0.4), (8.0, 1.0)],
        Pv,
        1e-3,
        sensor,
    );
    let f = o.frame();
    for mode in [CovarianceMode::Joint, CovarianceMode::BlockDiagonal] {
        let cfg = CdtConfig {
            covariance: mode,
            ..CdtConfig::default()
        };
        let m = CdtModel::new(&f, &[0, 1, 2], &cfg).expect("PD");
        let want = ekf_joint_S(&f, &[0, 1, 2], mode == CovarianceMode::BlockDiagonal);
        assert_relative_eq!(m.S().clone(), want, epsilon = 1e-10, max_relative = 1e-6);
        for j in 0..3 {
            let lm = Vector2::new(f.x[3 + 2 * j], f.x[4 + 2 * j]);
            let zh = f.sensor.predict(&Vector3::new(2.0, 1.0, 0.7), &lm);
            assert_relative_eq!(m.zhat(j), zh, epsilon = 1e-6);
        }
    }
    // And the EKF model of the crate agrees with the direct formula.
    let e = EkfModel::new(&f, &[0, 1, 2]).expect("valid");
    let want = ekf_joint_S(&f, &[0, 1, 2], false);
    for j in 0..3 {
        for l in 0..3 {
            assert_relative_eq!(
                e.s_block(j, l),
                want.fixed_view::<2, 2>(2 * j, 2 * l).into_owned(),
                epsilon = 1e-12
            );
        }
    }
}

/// KL(N(μ0, S0) ‖ N(μ1, S1)), bearing components of μ differences wrapped.
fn kl(mu0: &DVector<f64>, S0: &DMatrix<f64>, mu1: &DVector<f64>, S1: &DMatrix<f64>) -> f64 {
    let k = mu0.len();
    let c1 = S1.clone().cholesky().expect("PD");
    let c0 = S0.clone().cholesky().expect("PD");
    let mut d = mu1 - mu0;
    for i in (1..k).step_by(2) {
        d[i] = wrap_angle(d[i]);
    }
    let tr = (c1.solve(S0)).trace();
    let q = d.dot(&c1.solve(&d));
    let ld1: f64 = 2.0 * c1.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
    let ld0: f64 = 2.0 * c0.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
    0.5 * (tr + q - k as f64 + ld1 - ld0)
}

#[test]
fn cdt_is_closer_than_ekf_to_monte_carlo_far_from_linear() {
    // Large pose uncertainty (1 m, 0.25 rad) and close landmarks (3–6 m).
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.05, 0.005, 40.0);
    let Pv = nalgebra::Matrix3::new(1.0, 0.2, 0.05, 0.2, 0.8, -0.05, 0.05, -0.05, 0.0625);
    let o = polar_frame(
        [0.0, 0.0, 0.3],
        &[(3.0, 0.2), (4.5, -0.5), (6.0, 0.9)],
        Pv,
        0.3,
        sensor,
    );
    let f = o.frame();
    let feats = [0, 1, 2];
    let n = feats.len();

    // Monte Carlo of z = h(x) + v: bearings unwrapped around the prediction at the mean.
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let Lc = o.P.clone().cholesky().expect("PD").l();
    let pose0 = Vector3::new(o.x[0], o.x[1], o.x[2]);
    let z0: Vec<Vector2<f64>> = (0..n)
        .map(|k| {
            f.sensor
                .predict(&pose0, &Vector2::new(o.x[3 + 2 * k], o.x[4 + 2 * k]))
        })
        .collect();
    let samples = 200_000;
    let mut sum = DVector::zeros(2 * n);
    let mut sum2 = DMatrix::zeros(2 * n, 2 * n);
    let mut y = DVector::zeros(2 * n);
    for _ in 0..samples {
        let e = DVector::from_fn(o.x.len(), |_, _| rng.sample::<f64, _>(StandardNormal));
        let x = &o.x + &Lc * e;
        let pose = Vector3::new(x[0], x[1], x[2]);
        for k in 0..n {
            let zk = f.sensor.predict(&pose, &Vector2::new(x[3 + 2 * k], x[4 + 2 * k]));
            let v: Vector2<f64> = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            y[2 * k] = zk.x + 0.05 * v.x;
            y[2 * k + 1] = z0[k].y + wrap_angle(zk.y - z0[k].y) + 0.005 * v.y;
        }
        sum += &y;
        sum2 += &y * y.transpose();
    }
    let mean_mc = &sum / samples as f64;
    let S_mc =
        (&sum2 / samples as f64 - &mean_mc * mean_mc.transpose()) * (samples as f64 / (samples as f64 - 1.0));

    let cd = CdtModel::new(&f, &feats, &CdtConfig::default()).expect("PD");
    let mean_cd = DVector::from_iterator(2 * n, (0..n).flat_map(|k| [cd.zhat(k).x, cd.zhat(k).y]));
    let ek = EkfModel::new(&f, &feats).expect("valid");
    let mean_ek = DVector::from_iterator(2 * n, (0..n).flat_map(|k| [ek.zhat(k).x, ek.zhat(k).y]));
    let S_ek = ekf_joint_S(&f, &feats, false);

    // Relative Frobenius error in the metric of S_mc, and KL divergence with the means.
    let w = S_mc
        .clone()
        .cholesky()
        .expect("PD")
        .l()
        .try_inverse()
        .expect("invertible");
    let rel = |S: &DMatrix<f64>| (&w * (S - &S_mc) * w.transpose()).norm();
    let (e_cd, e_ek) = (rel(cd.S()), rel(&S_ek));
    let (kl_cd, kl_ek) = (
        kl(&mean_mc, &S_mc, &mean_cd, cd.S()),
        kl(&mean_mc, &S_mc, &mean_ek, &S_ek),
    );
    assert!(e_cd < 0.5 * e_ek && e_cd < 0.25, "CDT {e_cd} vs EKF {e_ek}");
    assert!(kl_cd < 0.1 * kl_ek, "KL: CDT {kl_cd} vs EKF {kl_ek}");
    // The EKF is clearly wrong here (this is a strongly nonlinear case)...
    assert!(e_ek > 0.3, "EKF error {e_ek}: case not nonlinear enough");
    // ... and the range bias of the mean is captured by the transform (second order).
    for k in 0..n {
        let bias_mc = mean_mc[2 * k] - z0[k].x;
        assert!(bias_mc > 0.05, "range bias {bias_mc}");
        assert!((cd.zhat(k).x - mean_mc[2 * k]).abs() < 0.3 * bias_mc);
    }
}

#[test]
fn joint_transform_blocks_agree_with_individual_transforms_where_they_must() {
    let sensor = RangeBearing::new(BearingConvention::Vehicle, 0.3, 0.02, 40.0);
    let Pv = nalgebra::Matrix3::new(0.5, 0.1, 0.02, 0.1, 0.4, 0.01, 0.02, 0.01, 0.02);
    let o = polar_frame(
        [1.0, 2.0, -0.4],
        &[(5.0, 0.1), (7.0, -0.6), (9.0, 0.5)],
        Pv,
        0.4,
        sensor,
    );
    let f = o.frame();
    // Joint covariance: the first feature's block only sees the Cholesky columns of the
    // pose and itself, the same as its own 5-D transform.
    let joint = CdtModel::new(&f, &[0, 1, 2], &CdtConfig::default()).expect("PD");
    let ind = cdt::individual(&f, &[0, 1, 2], &CdtConfig::default()).expect("PD");
    assert_relative_eq!(joint.s_block(0, 0), ind[0].1, epsilon = 1e-12);
    assert_relative_eq!(joint.zhat(0), ind[0].0, epsilon = 1e-12);
    // Block-diagonal covariance: every block equals the individual transform.
    let bd = CdtConfig {
        covariance: CovarianceMode::BlockDiagonal,
        ..CdtConfig::default()
    };
    let joint = CdtModel::new(&f, &[0, 1, 2], &bd).expect("PD");
    let ind = cdt::individual(&f, &[0, 1, 2], &bd).expect("PD");
    for (k, (zhat, S)) in ind.iter().enumerate() {
        assert_relative_eq!(joint.s_block(k, k), *S, epsilon = 1e-12);
        assert_relative_eq!(joint.zhat(k), *zhat, epsilon = 1e-12);
    }
    // Symmetric and positive definite.
    let S = joint.S().clone();
    assert_eq!(S, S.transpose());
    assert!(S.cholesky().is_some());
}

#[test]
fn bearing_wrap_around_is_handled() {
    // A landmark almost straight behind in the vehicle convention (bearing ≈ π): the sigma
    // points fall on both sides of the ±π cut. Turning the sensor by π changes no relative
    // geometry and shifts every bearing by π, so S must be the same and ẑ shifted.
    let sensor = RangeBearing::new(BearingConvention::Vehicle, 0.1, 0.01, 40.0);
    let Pv = nalgebra::Matrix3::new(0.04, 0.01, 0.0, 0.01, 0.04, 0.0, 0.0, 0.0, 0.01);
    let behind = polar_frame(
        [0.0, 0.0, 0.0],
        &[(10.0, PI - 1e-3), (6.0, PI - 0.2)],
        Pv,
        0.1,
        sensor,
    );
    let mut ahead = Owned {
        x: behind.x.clone(),
        P: behind.P.clone(),
        z: vec![],
        sensor: behind.sensor.clone(),
    };
    ahead.x[2] = PI;
    for mode in [CovarianceMode::Joint, CovarianceMode::BlockDiagonal] {
        let cfg = CdtConfig {
            covariance: mode,
            ..CdtConfig::default()
        };
        let mb = CdtModel::new(&behind.frame(), &[0, 1], &cfg).expect("PD");
        let ma = CdtModel::new(&ahead.frame(), &[0, 1], &cfg).expect("PD");
        assert_relative_eq!(
            mb.S().clone(),
            ma.S().clone(),
            epsilon = 1e-12,
            max_relative = 1e-9
        );
        for k in 0..2 {
            assert!(ma.zhat(k).y.abs() < 0.3);
            assert_relative_eq!(wrap_angle(mb.zhat(k).y - ma.zhat(k).y - PI), 0.0, epsilon = 1e-12);
        }
        // And the bearing variance is of the order of the EKF's, not of (2π)².
        let ekf = ekf_joint_S(&behind.frame(), &[0, 1], mode == CovarianceMode::BlockDiagonal);
        assert!((mb.S()[(1, 1)] - ekf[(1, 1)]).abs() < 0.2 * ekf[(1, 1)]);
    }
}

#[test]
fn cdt_errors_on_indefinite_covariance_and_accepts_singular_psd() {
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 40.0);
    let x = state([0.0, 0.0, 0.0], &[[5.0, 5.0], [-3.0, 6.0]]);
    // Zero pose covariance (start-up) with independent landmarks: singular, fine.
    let mut P = DMatrix::zeros(7, 7);
    for k in 3..7 {
        P[(k, k)] = 0.01;
    }
    let o = Owned {
        x: x.clone(),
        P: P.clone(),
        z: vec![],
        sensor: sensor.clone(),
    };
    let m = CdtModel::new(&o.frame(), &[0, 1], &CdtConfig::default()).expect("PSD is accepted");
    let ekf = ekf_joint_S(&o.frame(), &[0, 1], false);
    assert!((m.S() - &ekf).norm() < 0.01 * ekf.norm(), "{} vs {ekf}", m.S());
    // Indefinite: a correlation larger than the variances allow.
    let mut bad = P;
    bad[(0, 0)] = 1.0;
    bad[(3, 0)] = 5.0;
    bad[(0, 3)] = 5.0;
    let o = Owned {
        x,
        P: bad,
        z: vec![],
        sensor,
    };
    let e = CdtModel::new(&o.frame(), &[0], &CdtConfig::default());
    assert!(matches!(e, Err(AssocError::NotPositiveDefinite(_))), "{e:?}");
    let a = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"));
    let o = Owned {
        z: vec![Vector2::new(7.0, 0.8)],
        ..o
    };
    assert!(a.associate(&o.frame()).is_err());
    assert!(CdtModel::new(&o.frame(), &[5], &CdtConfig::default()).is_err());
}

// ---------------------------------------------------------------------------------------
// Associator

/// A sensor observing a jittered grid of landmarks; returns the frame (measurements of
/// the visible true landmarks, shuffled) and the true feature of each measurement.
/// `noisy = false`: truth is the filter's mean and the measurements are exact;
/// `noisy = true`: truth is drawn from the filter's covariance and the measurements
/// carry sensor noise.
fn grid_world(seed: u64, conv: BearingConvention, noisy: bool) -> (Owned, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut lms = Vec::new();
    for i in 0..9 {
        for j in 0..9 {
            lms.push([
                -40.0 + 10.0 * i as f64 + rng.random_range(-2.0..2.0),
                -40.0 + 10.0 * j as f64 + rng.random_range(-2.0..2.0),
            ]);
        }
    }
    let pose = [1.0, -2.0, 0.6];
    let x = state(pose, &lms);
    let Pv = nalgebra::Matrix3::new(0.09, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 0.0004);
    let P = slam_covariance(&x, &Pv, 0.15);
    let truth = if noisy {
        sample_gaussian(&mut rng, &x, &P)
    } else {
        x.clone()
    };
    let sensor = RangeBearing::new(conv, 0.1, 0.01, 30.0);
    let tp = Vector3::new(truth[0], truth[1], truth[2]);
    let mut z = Vec::new();
    let mut who = Vec::new();
    for k in 0..lms.len() {
        let lm = Vector2::new(truth[3 + 2 * k], truth[4 + 2 * k]);
        let zk = sensor.predict(&tp, &lm);
        let b = wrap_angle(zk.y - conv.offset());
        if zk.x < 30.0 && b.abs() < FRAC_PI_2 - 0.05 {
            let v = if noisy {
                Vector2::new(
                    0.1 * rng.sample::<f64, _>(StandardNormal),
                    0.01 * rng.sample::<f64, _>(StandardNormal),
                )
            } else {
                Vector2::zeros()
            };
            z.push(Vector2::new(zk.x + v.x, wrap_angle(zk.y + v.y)));
            who.push(k);
        }
    }
    // Shuffle the measurement order.
    let mut perm: Vec<usize> = (0..z.len()).collect();
    for i in (1..perm.len()).rev() {
        perm.swap(i, rng.random_range(0..=i));
    }
    let z = perm.iter().map(|&i| z[i]).collect();
    let who = perm.iter().map(|&i| who[i]).collect();
    (Owned { x, P, z, sensor }, who)
}

#[test]
fn every_variant_matches_observations_of_a_known_map() {
    for name in ocd_names() {
        let a = Ocdjcbb::new(AssocConfig::default(), variant(name));
        assert_eq!(a.name(), name);
        let (mut total, mut correct) = (0, 0);
        for seed in 0..6 {
            for conv in [BearingConvention::Laser, BearingConvention::Vehicle] {
                for noisy in [false, true] {
                    let (o, who) = grid_world(seed, conv, noisy);
                    assert!(o.z.len() >= 5);
                    let r = a.associate(&o.frame()).unwrap_or_else(|e| panic!("{name}: {e}"));
                    let want: Vec<Decision> = who.iter().map(|&k| Decision::Matched(k)).collect();
                    if noisy {
                        // Consistent innovations exceed the 0.99 gates now and then, but
                        // a measurement is never paired with the wrong feature.
                        for (d, &k) in r.decisions.iter().zip(&who) {
                            assert!(
                                !matches!(d, Decision::Matched(j) if *j != k),
                                "{name} seed {seed}: {d:?} for {k}"
                            );
                        }
                        total += who.len();
                        correct += r.decisions.iter().zip(&want).filter(|(a, b)| a == b).count();
                    } else {
                        assert_eq!(r.decisions, want, "{name} seed {seed} {conv:?}");
                        assert_eq!(r.diag.pairings, o.z.len());
                    }
                    assert!(r.diag.groups >= 1);
                    assert!(r.diag.joint_nis >= 0.0);
                    assert_eq!(r.diag.individual_nis.len(), o.z.len());
                    if name == "ocdjcbb-noregion" {
                        assert_eq!(r.diag.local_features, 81);
                    } else {
                        assert!(r.diag.local_features < 81 && r.diag.local_features >= o.z.len());
                    }
                    if name == "ocdjcbb-nogroup" {
                        assert_eq!(r.diag.groups, 1);
                    }
                    // Deterministic.
                    assert_eq!(a.associate(&o.frame()).expect("ok"), r);
                }
            }
        }
        assert!(correct as f64 >= 0.95 * total as f64, "{name}: {correct}/{total}");
    }
}

#[test]
fn empty_map_zero_measurements_and_nothing_in_the_region() {
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 30.0);
    let z = vec![Vector2::new(10.0, 1.0), Vector2::new(12.0, 2.0)];
    for name in ocd_names() {
        let a = Ocdjcbb::new(AssocConfig::default(), variant(name));
        let o = Owned {
            x: state([0.0, 0.0, 0.0], &[]),
            P: DMatrix::identity(3, 3) * 0.1,
            z: z.clone(),
            sensor: sensor.clone(),
        };
        let r = a.associate(&o.frame()).expect("ok");
        assert_eq!(r.decisions, vec![Decision::New, Decision::New], "{name}");
        assert_eq!(r.diag.individual_nis, vec![f64::INFINITY; 2]);
        assert_eq!(
            (
                r.diag.groups,
                r.diag.local_features,
                r.diag.nodes,
                r.diag.pairings
            ),
            (0, 0, 0, 0)
        );
        let o = Owned {
            z: vec![],
            ..grid_world(1, BearingConvention::Laser, false).0
        };
        let r = a.associate(&o.frame()).expect("ok");
        assert!(r.decisions.is_empty() && r.diag.individual_nis.is_empty());
        assert_eq!(r.diag.pairings, 0);
    }
    // Map only behind the sensor: the region is empty, everything new (full variant), but
    // without the region the measurements are tested against it.
    let x = state([0.0, 0.0, 0.0], &[[-10.0, 1.0], [-12.0, -3.0]]);
    let o = Owned {
        P: slam_covariance(&x, &nalgebra::Matrix3::identity(), 0.1),
        x,
        z: vec![Vector2::new(10.0, FRAC_PI_2)],
        sensor,
    };
    let r = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"))
        .associate(&o.frame())
        .expect("ok");
    assert_eq!(r.decisions, vec![Decision::New]);
    assert_eq!(r.diag.local_features, 0);
    let r = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb-noregion"))
        .associate(&o.frame())
        .expect("ok");
    assert_eq!(r.diag.local_features, 2);
    assert!(r.diag.individual_nis[0].is_finite());
}

/// A measurement at individual NIS `target` from feature `j` (with the individual CDT).
fn at_nis(f: &Frame<'_>, j: usize, target: f64, dir: Vector2<f64>) -> Vector2<f64> {
    let (zhat, S) = cdt::individual(f, &[j], &CdtConfig::default()).expect("PD")[0];
    let L = S.cholesky().expect("PD").l();
    let u = dir.normalize() * target.sqrt();
    let v = L * u;
    Vector2::new(zhat.x + v.x, wrap_angle(zhat.y + v.y))
}

fn nis_of(f: &Frame<'_>, j: usize, z: &Vector2<f64>) -> f64 {
    let (zhat, S) = cdt::individual(f, &[j], &CdtConfig::default()).expect("PD")[0];
    let v = RangeBearing::innovation(z, &zhat);
    v.dot(&(S.try_inverse().expect("PD") * v))
}

#[test]
fn augmented_threshold_separates_matched_noise_and_new() {
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 40.0);
    let x = state([0.0, 0.0, 0.0], &[[15.0, 0.0], [10.0, 18.0]]);
    let P = slam_covariance(
        &x,
        &nalgebra::Matrix3::new(0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 1e-4),
        0.1,
    );
    let mut o = Owned {
        x,
        P,
        z: vec![],
        sensor,
    };
    let f = o.frame();
    assert_eq!(region::local_features(&f, 40.0, 5.0, 0.0), vec![0, 1]);
    let z_match = at_nis(&f, 0, 2.0, Vector2::new(1.0, 1.0));
    let z_noise = at_nis(&f, 1, 16.0, Vector2::new(1.0, -0.5));
    let z_new = at_nis(&f, 1, 60.0, Vector2::new(0.0, 1.0));
    // Make sure the nearest feature is the one we built from.
    assert!(nis_of(&f, 0, &z_noise) > 60.0 && nis_of(&f, 0, &z_new) > 60.0);
    o.z = vec![z_match, z_noise, z_new];
    let full = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"));
    let r = full.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        vec![Decision::Matched(0), Decision::Rejected, Decision::New]
    );
    assert_relative_eq!(r.diag.individual_nis[0], 2.0, epsilon = 1e-9);
    assert_relative_eq!(r.diag.individual_nis[1], 16.0, epsilon = 1e-9);
    assert_relative_eq!(r.diag.individual_nis[2], 60.0, epsilon = 1e-9);
    assert_eq!(r.diag.pairings, 1);
    assert_relative_eq!(r.diag.joint_nis, 2.0, epsilon = 1e-6);
    // Without the augmented threshold: new.
    let noaug = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb-noaug"));
    let r = noaug.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        vec![Decision::Matched(0), Decision::New, Decision::New]
    );
    // G_a as a confidence: χ²(2, 0.9) = 4.6 < G_d: everything unpaired beyond the gate is new.
    let low = Ocdjcbb::new(
        cfg_with(|c| c.augmented_threshold = AugmentedThreshold::Confidence(0.9)),
        variant("ocdjcbb"),
    );
    let r = low.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        vec![Decision::Matched(0), Decision::New, Decision::New]
    );
    // G_a raised to NIS 100: the far one is noise too.
    let high = Ocdjcbb::new(
        cfg_with(|c| c.augmented_threshold = AugmentedThreshold::Nis(100.0)),
        variant("ocdjcbb"),
    );
    let r = high.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        vec![Decision::Matched(0), Decision::Rejected, Decision::Rejected]
    );
}

#[test]
fn compatible_but_lost_in_the_joint_test_is_rejected() {
    // One feature, two measurements inside its gate: one is paired, the other is close
    // to a known feature (NIS < G_d) and so rejected, not mapped as a duplicate.
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 40.0);
    let x = state([0.0, 0.0, 0.0], &[[15.0, 0.0]]);
    let P = slam_covariance(
        &x,
        &nalgebra::Matrix3::new(0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 1e-4),
        0.1,
    );
    let mut o = Owned {
        x,
        P,
        z: vec![],
        sensor,
    };
    let f = o.frame();
    o.z = vec![
        at_nis(&f, 0, 5.0, Vector2::new(1.0, 0.0)),
        at_nis(&f, 0, 1.0, Vector2::new(-1.0, 0.3)),
    ];
    for name in ocd_names() {
        let r = Ocdjcbb::new(AssocConfig::default(), variant(name))
            .associate(&o.frame())
            .expect("ok");
        let want = if name == "ocdjcbb-noaug" {
            Decision::New
        } else {
            Decision::Rejected
        };
        assert_eq!(r.decisions, vec![want, Decision::Matched(0)], "{name}");
    }
}

/// Two clusters of measurements in the sensor plane, each with one measurement inside
/// the gate of a shared feature f* between them (module docs: the larger group wins).
fn contested(extra_in_a: bool) -> Owned {
    let sensor = RangeBearing::new(BearingConvention::Vehicle, 0.5, 0.01, 40.0);
    let pt = |r: f64, b: f64| [r * b.cos(), r * b.sin()];
    // Features: 0 = f* at range 11.2, A: 1, 2 (range 10, ±0.04), B: 3, 4 (12.4, ±0.04),
    // 5 = B's fourth, 6 = A's fourth.
    let lms = [
        pt(11.2, 0.0),
        pt(10.0, -0.04),
        pt(10.0, 0.04),
        pt(12.4, -0.04),
        pt(12.4, 0.04),
        pt(12.6, 0.08),
        pt(9.8, 0.08),
    ];
    let x = state([0.0, 0.0, 0.0], &lms);
    let P = slam_covariance(
        &x,
        &nalgebra::Matrix3::new(1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-8),
        0.01,
    );
    let mut z = vec![
        Vector2::new(10.0, -0.04), // a1 → 1
        Vector2::new(10.0, 0.04),  // a2 → 2
        Vector2::new(10.2, 0.0),   // a3: gate of f* only
        Vector2::new(12.2, 0.0),   // b1: gate of f* only
        Vector2::new(12.4, -0.04), // b2 → 3
        Vector2::new(12.4, 0.04),  // b3 → 4
    ];
    if extra_in_a {
        z.push(Vector2::new(9.8, 0.08)); // a4 → 6
    } else {
        z.push(Vector2::new(12.6, 0.08)); // b4 → 5
    }
    Owned { x, P, z, sensor }
}

#[test]
fn groups_claiming_one_feature_larger_group_wins() {
    let cfg = cfg_with(|c| {
        c.grouping.eps_min = 1.0;
        c.grouping.eps_max = 1.0;
    });
    let a = Ocdjcbb::new(cfg.clone(), variant("ocdjcbb"));
    // Check the premise: a3 and b1 are each compatible with f* only.
    let o = contested(true);
    let f = o.frame();
    let gd = chi2_quantile(0.99, 2);
    for (i, zi) in o.z.iter().enumerate() {
        let compat: Vec<usize> = (0..7).filter(|&j| nis_of(&f, j, zi) <= gd).collect();
        match i {
            2 | 3 => assert_eq!(compat, vec![0], "measurement {i}"),
            _ => assert!(!compat.contains(&0), "measurement {i}: {compat:?}"),
        }
    }
    let g = optics::group(
        &optics::sensor_points(&o.z, o.sensor.convention),
        &cfg.ocdjcbb.grouping,
    );
    assert_eq!(g.groups, vec![vec![0, 1, 2, 6], vec![3, 4, 5]]);

    // A (4 measurements) is searched first and keeps f*; b1 is rejected.
    let r = a.associate(&f).expect("ok");
    use Decision::{Matched, Rejected};
    assert_eq!(
        r.decisions,
        vec![
            Matched(1),
            Matched(2),
            Matched(0),
            Rejected,
            Matched(3),
            Matched(4),
            Matched(6)
        ]
    );
    assert_eq!(r.diag.groups, 2);
    assert_no_feature_twice(&r.decisions);

    // B (4 measurements) first: b1 keeps f*, a3 is rejected.
    let o = contested(false);
    let r = a.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        vec![
            Matched(1),
            Matched(2),
            Rejected,
            Matched(0),
            Matched(3),
            Matched(4),
            Matched(5)
        ]
    );
    assert_no_feature_twice(&r.decisions);

    // Without grouping one search decides, and still pairs f* once.
    let r = Ocdjcbb::new(cfg, variant("ocdjcbb-nogroup"))
        .associate(&o.frame())
        .expect("ok");
    assert_eq!(r.diag.groups, 1);
    assert_eq!(r.diag.pairings, 6);
    assert_no_feature_twice(&r.decisions);
}

#[test]
fn clutter_and_permutations_on_random_frames() {
    // Random frames with clutter: no feature twice, every variant; permuting the
    // measurements permutes the decisions.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for seed in 0..8 {
        let (mut o, _) = grid_world(100 + seed, BearingConvention::Laser, true);
        for _ in 0..4 {
            o.z.push(Vector2::new(
                rng.random_range(2.0..30.0),
                rng.random_range(0.1..3.0),
            ));
        }
        let mut perm: Vec<usize> = (0..o.z.len()).collect();
        for i in (1..perm.len()).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let permuted = Owned {
            z: perm.iter().map(|&i| o.z[i]).collect(),
            x: o.x.clone(),
            P: o.P.clone(),
            sensor: o.sensor.clone(),
        };
        for name in ocd_names() {
            let a = Ocdjcbb::new(AssocConfig::default(), variant(name));
            let r = a.associate(&o.frame()).expect("ok");
            assert_no_feature_twice(&r.decisions);
            let rp = a.associate(&permuted.frame()).expect("ok");
            let back: Vec<Decision> = perm.iter().map(|&i| r.decisions[i]).collect();
            assert_eq!(rp.decisions, back, "{name} seed {seed}");
        }
    }
}

#[test]
fn invalid_configuration_is_an_error() {
    let (o, _) = grid_world(3, BearingConvention::Laser, false);
    type Edit = Box<dyn Fn(&mut OcdjcbbConfig)>;
    let cases: Vec<Edit> = vec![
        Box::new(|c| c.compensation_distance = f64::NAN),
        Box::new(|c| c.cdt.h = 0.5),
        Box::new(|c| c.grouping.eps_min = 20.0),
        Box::new(|c| c.grouping.xi = Some(1.5)),
        Box::new(|c| c.augmented_threshold = AugmentedThreshold::Confidence(0.0)),
        Box::new(|c| c.augmented_threshold = AugmentedThreshold::Nis(-1.0)),
    ];
    for f in cases {
        let a = Ocdjcbb::new(cfg_with(f), variant("ocdjcbb"));
        assert!(matches!(a.associate(&o.frame()), Err(AssocError::Invalid(_))));
    }
    // Mismatched P.
    let bad = Owned {
        P: DMatrix::identity(5, 5),
        ..o
    };
    let a = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"));
    assert!(matches!(a.associate(&bad.frame()), Err(AssocError::Invalid(_))));
}

#[test]
fn block_diagonal_mode_changes_s_only_through_the_dropped_cross_terms() {
    // With correlations P_vf ≠ 0 the joint and block-diagonal S differ; the ablation
    // variant uses the latter; the config can select it for the full variant as well.
    let (o, _) = grid_world(4, BearingConvention::Laser, false);
    let f = o.frame();
    let joint = CdtModel::new(&f, &[40, 41], &CdtConfig::default()).expect("PD");
    let bd = CdtModel::new(
        &f,
        &[40, 41],
        &CdtConfig {
            covariance: CovarianceMode::BlockDiagonal,
            ..CdtConfig::default()
        },
    )
    .expect("PD");
    let diff: Matrix2<f64> = joint.s_block(0, 0) - bd.s_block(0, 0);
    assert!(diff.norm() > 1e-3 * joint.s_block(0, 0).norm());
    let a = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb-blockdiag"));
    let b = Ocdjcbb::new(
        cfg_with(|c| c.cdt.covariance = CovarianceMode::BlockDiagonal),
        variant("ocdjcbb"),
    );
    assert_eq!(a.associate(&f).expect("ok"), b.associate(&f).expect("ok"));
}

#[test]
fn ekf_with_block_diagonal_covariance_custom_variant() {
    // Not a named variant, but the switches combine: EKF linearisation with Eq. 9's
    // block-diagonal covariance.
    let custom = Variant {
        central_difference: false,
        block_diagonal: true,
        ..variant("ocdjcbb")
    };
    let a = Ocdjcbb::new(AssocConfig::default(), custom);
    assert_eq!(a.name(), "ocdjcbb-custom");
    let (o, who) = grid_world(2, BearingConvention::Laser, false);
    let r = a.associate(&o.frame()).expect("ok");
    assert_eq!(
        r.decisions,
        who.iter().map(|&k| Decision::Matched(k)).collect::<Vec<_>>()
    );
    // Its individual NIS uses Hx P_vv Hxᵀ + Hl P_jj Hlᵀ + R (cross terms dropped).
    let (mut o, _) = grid_world(2, BearingConvention::Laser, false);
    let local = region::local_features(&o.frame(), 30.0, 5.0, 0.0);
    let j = local[0];
    let pose = Vector3::new(o.x[0], o.x[1], o.x[2]);
    let lm = Vector2::new(o.x[3 + 2 * j], o.x[4 + 2 * j]);
    let zhat = o.sensor.predict(&pose, &lm);
    o.z = vec![Vector2::new(zhat.x + 0.3, zhat.y)];
    let r = a.associate(&o.frame()).expect("ok");
    let got = r.diag.individual_nis[0];
    let nearest = local
        .iter()
        .map(|&k| {
            let lm = Vector2::new(o.x[3 + 2 * k], o.x[4 + 2 * k]);
            let (Hx, Hl) = o.sensor.jacobians(&pose, &lm);
            let c = 3 + 2 * k;
            let S = Hx * o.P.fixed_view::<3, 3>(0, 0) * Hx.transpose()
                + Hl * o.P.fixed_view::<2, 2>(c, c) * Hl.transpose()
                + o.sensor.R;
            let v = RangeBearing::innovation(&o.z[0], &o.sensor.predict(&pose, &lm));
            v.dot(&(S.try_inverse().expect("PD") * v))
        })
        .fold(f64::INFINITY, f64::min);
    assert_relative_eq!(got, nearest, max_relative = 1e-9);
}

#[test]
fn invalid_sensor_range_is_an_error_when_the_region_is_used() {
    let (mut o, _) = grid_world(1, BearingConvention::Laser, false);
    o.sensor.max_range = f64::NAN;
    let a = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"));
    assert!(matches!(a.associate(&o.frame()), Err(AssocError::Invalid(_))));
    let b = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb-noregion"));
    assert!(b.associate(&o.frame()).is_ok());
}

#[test]
fn wide_variant_keeps_a_feature_just_behind_the_sensor() {
    // A feature estimated 0.3 m behind the line through the sensor, 12 m to its left
    // (laser bearing ≈ π): Eq. 7 leaves its feature out, so `ocdjcbb` cannot pair the measurement and,
    // with nothing else near, calls it new (a duplicate); `ocdjcbb-wide` (rear margin d = 5 m)
    // pairs it.
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 40.0);
    let x = state([0.0, 0.0, 0.0], &[[-0.3, 12.0], [20.0, 3.0]]);
    let P = slam_covariance(
        &x,
        &nalgebra::Matrix3::new(0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 1e-4),
        0.1,
    );
    let pose = Vector3::new(0.0, 0.0, 0.0);
    // Measured from the true tree at (0.02, 12): laser bearing just below π.
    let z: Vec<Vector2<f64>> = [[0.02, 12.0], [20.0, 3.0]]
        .iter()
        .map(|l| sensor.predict(&pose, &Vector2::new(l[0], l[1])))
        .collect();
    let o = Owned { x, P, z, sensor };
    let plain = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb"));
    let wide = Ocdjcbb::new(AssocConfig::default(), variant("ocdjcbb-wide"));
    assert_eq!(plain.local_features(&o.frame()), vec![1]);
    assert_eq!(wide.local_features(&o.frame()), vec![0, 1]);
    let a = plain.associate(&o.frame()).expect("ok");
    assert_eq!(a.decisions, vec![Decision::New, Decision::Matched(1)]);
    let b = wide.associate(&o.frame()).expect("ok");
    assert_eq!(b.decisions, vec![Decision::Matched(0), Decision::Matched(1)]);
    // The configured margin does the same for the plain variant.
    let mut cfg = AssocConfig::default();
    cfg.ocdjcbb.rear_margin = 1.0;
    let c = Ocdjcbb::new(cfg, variant("ocdjcbb"));
    assert_eq!(c.associate(&o.frame()).expect("ok").decisions, b.decisions);
}

#[test]
fn the_anytime_limit_stops_the_searches_and_says_so() {
    use vpslam::slam::synthetic;
    // A crowded frame: 40 measurements among 400 landmarks within 20 m, with a loose
    // individual gate, so the interpretation tree is large.
    let s = synthetic::scene(400, 40, 20.0, 5);
    let z = s.z.clone();
    let frame = Frame {
        x: s.ekf.x(),
        P: s.ekf.P(),
        z: &z,
        sensor: &s.sensor,
    };
    let cfg = AssocConfig {
        individual_confidence: 0.9999,
        ..AssocConfig::default()
    };
    for name in ["jcbb", "ocdjcbb-nogroup"] {
        let a = vpslam::assoc::build(name, &cfg).expect("method");
        let free = a.associate(&frame).expect("exhaustive");
        assert!(
            !free.diag.search_stopped,
            "{name}: an exhaustive search is not stopped"
        );
        assert!(
            free.diag.nodes > 64,
            "{name}: {} nodes, too easy a frame",
            free.diag.nodes
        );
        // A budget that is already spent: the search stops at its first check (every 64
        // joint tests) with the best hypothesis so far.
        let stopped = a.associate_until(&frame, &|| true).expect("stopped");
        assert!(stopped.diag.search_stopped, "{name}");
        assert!(
            stopped.diag.nodes <= 64 * stopped.diag.groups.max(1) as u64,
            "{name}: {}",
            stopped.diag.nodes
        );
        assert!(stopped.diag.pairings <= free.diag.pairings);
        assert_eq!(stopped.decisions.len(), z.len());
        // A budget never spent changes nothing.
        let never = a.associate_until(&frame, &|| false).expect("full");
        assert_eq!(never.decisions, free.decisions);
        assert!(!never.diag.search_stopped);
    }
}
