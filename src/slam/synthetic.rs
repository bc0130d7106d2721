//! Synthetic association scenes for benchmarks, scaling sweeps and tests: a map of `n`
//! landmarks around a vehicle with an EKF-like correlated covariance, and `m` noisy
//! measurements of the visible landmarks nearest to the vehicle.

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::ekf::Ekf;
use crate::model::{BearingConvention, RangeBearing};

/// A synthetic scene: the filter state and one frame of measurements with their truth.
#[derive(Clone, Debug)]
pub struct Scene {
    pub ekf: Ekf,
    pub sensor: RangeBearing,
    pub z: Vec<Vector2<f64>>,
    /// The landmark each measurement came from.
    pub truth: Vec<usize>,
}

/// `n` landmarks uniform in a square of side `2·extent` around the vehicle (at the origin,
/// heading +x), pose standard deviations (0.3 m, 0.3 m, 1°) and landmark standard deviation
/// 0.3 m on top of the pose correlation; `m` measurements (laser convention, σ = 0.1 m,
/// 0.5°) of the nearest landmarks in front within 30 m (fewer if fewer are visible).
pub fn scene(n: usize, m: usize, extent: f64, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.5f64.to_radians(), 30.0);
    let pose = Vector3::new(0.0, 0.0, 0.0);
    let lms: Vec<Vector2<f64>> = (0..n)
        .map(|_| {
            Vector2::new(
                rng.random_range(-extent..extent),
                rng.random_range(-extent..extent),
            )
        })
        .collect();
    let (x, P) = pose_correlated(&sensor, &pose, &lms);
    let mut visible: Vec<(f64, usize)> = lms
        .iter()
        .enumerate()
        .filter(|(_, l)| l.x > 0.0 && l.norm() < 30.0 && l.norm() > 1.0)
        .map(|(j, l)| (l.norm(), j))
        .collect();
    visible.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let nr = Normal::new(0.0, 0.1).unwrap_or_else(|_| unreachable!("positive σ"));
    let nb = Normal::new(0.0, 0.5f64.to_radians()).unwrap_or_else(|_| unreachable!("positive σ"));
    let mut z = Vec::new();
    let mut truth = Vec::new();
    for &(_, j) in visible.iter().take(m) {
        let p = sensor.predict(&pose, &lms[j]);
        z.push(Vector2::new(p.x + nr.sample(&mut rng), p.y + nb.sample(&mut rng)));
        truth.push(j);
    }
    let ekf = Ekf::from_parts(x, P).unwrap_or_else(|_| unreachable!("dimensions are consistent"));
    Scene {
        ekf,
        sensor,
        z,
        truth,
    }
}

/// The state `[pose, landmarks]` with the vehicle at `pose` and the covariance `P = L Lᵀ`
/// of [`scene`]: the pose block with σ (0.3 m, 0.3 m, 1°), each landmark carrying the pose
/// error through the inverse observation model plus its own independent 0.3 m.
fn pose_correlated(
    sensor: &RangeBearing,
    pose: &Vector3<f64>,
    lms: &[Vector2<f64>],
) -> (DVector<f64>, DMatrix<f64>) {
    let sv = Matrix3::from_diagonal(&Vector3::new(0.3, 0.3, 1f64.to_radians()));
    let d = 3 + 2 * lms.len();
    let mut x = DVector::zeros(d);
    x.fixed_rows_mut::<3>(0).copy_from(pose);
    let mut L = DMatrix::zeros(d, d);
    L.view_mut((0, 0), (3, 3)).copy_from(&sv);
    for (j, lm) in lms.iter().enumerate() {
        let k = 3 + 2 * j;
        x[k] = lm.x;
        x[k + 1] = lm.y;
        let z = sensor.predict(pose, lm);
        let (Gx, _) = sensor.inverse_jacobians(pose, &z);
        L.view_mut((k, 0), (2, 3)).copy_from(&(Gx * sv));
        L[(k, k)] = 0.3;
        L[(k + 1, k + 1)] = 0.3;
    }
    let P = &L * L.transpose();
    (x, P)
}

/// A frame that ties on pairings everywhere, as densemap's copies make them: on a grid of
/// 4 m cells in front of the vehicle, `isolated` landmarks alone and `pairs` pairs of
/// landmarks 0.6 m apart, every one measured once, and `extra` more measurements between
/// the two of a pair (the pair's features are then wanted by three measurements). The
/// covariance is [`scene`]'s; measurement noise σ 0.05 m, 0.25°. Most measurements have a
/// candidate of their own and the pairs' have two, so the hypotheses with the most pairings
/// — each leaves `extra` measurements unpaired — are many and differ only in the pairs.
pub fn paired(isolated: usize, pairs: usize, extra: usize, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.5f64.to_radians(), 30.0);
    let pose = Vector3::zeros();
    // Cells ahead within 28 m, nearest first: (x, y) centres of 4 m cells.
    let mut cells: Vec<Vector2<f64>> = (0..7)
        .flat_map(|i| (-6..=6).map(move |k| Vector2::new(3.0 + 4.0 * i as f64, 4.0 * k as f64)))
        .filter(|c| c.norm() < 28.0)
        .collect();
    cells.sort_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.y.total_cmp(&b.y)));
    let jitter = |c: &Vector2<f64>, rng: &mut ChaCha8Rng| {
        c + Vector2::new(rng.random_range(-0.8..0.8), rng.random_range(-0.8..0.8))
    };
    let mut lms = Vec::new();
    let mut cell = cells.iter();
    for c in cell.by_ref().take(isolated) {
        lms.push(jitter(c, &mut rng));
    }
    let mut pair_at = Vec::new();
    for c in cell.take(pairs) {
        let a = jitter(c, &mut rng);
        let t = rng.random_range(0.0..std::f64::consts::PI);
        let off = 0.3 * Vector2::new(t.cos(), t.sin());
        pair_at.push((lms.len(), a));
        lms.push(a - off);
        lms.push(a + off);
    }
    let (x, P) = pose_correlated(&sensor, &pose, &lms);
    let nr = Normal::new(0.0, 0.05).unwrap_or_else(|_| unreachable!("positive σ"));
    let nb = Normal::new(0.0, 0.25f64.to_radians()).unwrap_or_else(|_| unreachable!("positive σ"));
    let measure = |p: &Vector2<f64>, rng: &mut ChaCha8Rng| {
        let h = sensor.predict(&pose, p);
        Vector2::new(h.x + nr.sample(rng), h.y + nb.sample(rng))
    };
    let mut z = Vec::new();
    let mut truth = Vec::new();
    for (j, l) in lms.iter().enumerate() {
        z.push(measure(l, &mut rng));
        truth.push(j);
    }
    for &(_, centre) in pair_at.iter().take(extra) {
        z.push(measure(&centre, &mut rng));
        truth.push(usize::MAX);
    }
    let ekf = Ekf::from_parts(x, P).unwrap_or_else(|_| unreachable!("dimensions are consistent"));
    Scene {
        ekf,
        sensor,
        z,
        truth,
    }
}

/// A clustered frame: `clusters` groups of `copies` landmarks within ±1.5 m of each other
/// in front of the vehicle, one measurement of a landmark of each cluster and `clutter`
/// more measurements of points near the clusters that are not in the map. Measurements
/// then compete for the few features of a cluster, as on densemap with copies. The pose
/// (σ 0.4 m, 0.4 m, 1.5°) and every landmark (σ 0.3 m) are uncorrelated. A clutter
/// measurement's `truth` is `usize::MAX`; without clusters there is no clutter either.
pub fn clustered(clusters: usize, copies: usize, clutter: usize, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.5f64.to_radians(), 40.0);
    let pose = Vector3::zeros();
    let centres: Vec<Vector2<f64>> = (0..clusters)
        .map(|_| Vector2::new(rng.random_range(5.0..30.0), rng.random_range(-20.0..20.0)))
        .collect();
    let near = |c: &Vector2<f64>, rng: &mut ChaCha8Rng| {
        c + Vector2::new(rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5))
    };
    let lms: Vec<Vector2<f64>> = centres
        .iter()
        .flat_map(|c| std::iter::repeat_n(*c, copies))
        .map(|c| near(&c, &mut rng))
        .collect();
    let d = 3 + 2 * lms.len();
    let mut x = DVector::zeros(d);
    let mut P = DMatrix::identity(d, d) * 0.09;
    P[(0, 0)] = 0.16;
    P[(1, 1)] = 0.16;
    P[(2, 2)] = 1.5f64.to_radians().powi(2);
    for (j, l) in lms.iter().enumerate() {
        x[3 + 2 * j] = l.x;
        x[4 + 2 * j] = l.y;
    }
    let mut z = Vec::new();
    let mut truth = Vec::new();
    for (ci, _) in centres.iter().enumerate() {
        let j = ci * copies + rng.random_range(0..copies);
        z.push(sensor.predict(&pose, &lms[j]));
        truth.push(j);
    }
    for _ in 0..if clusters == 0 { 0 } else { clutter } {
        let c = centres[rng.random_range(0..clusters)];
        z.push(sensor.predict(&pose, &near(&c, &mut rng)));
        truth.push(usize::MAX);
    }
    let ekf = Ekf::from_parts(x, P).unwrap_or_else(|_| unreachable!("dimensions are consistent"));
    Scene {
        ekf,
        sensor,
        z,
        truth,
    }
}
