#![allow(non_snake_case)]
//! EKF prediction and update against map size: prediction is O(n), an update with k
//! pairings O(k·n²). k = 2 takes nalgebra's small-product arithmetic (2k ≤ 5), k = 6 the
//! matrixmultiply GEMM; n = 550 is the size of the Victoria Park map at the end of the
//! replay with JCBB.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::{Matrix2, Vector2};
use vpslam::assoc::synthetic;
use vpslam::model::VictoriaPark;

fn ekf(c: &mut Criterion) {
    let model = VictoriaPark::default();
    let Q = Matrix2::new(0.64, 0.0, 0.0, 1e-3);
    let u = Vector2::new(3.0, 0.05);
    let mut g = c.benchmark_group("ekf_predict");
    g.sample_size(30)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    for &n in &[10usize, 100, 300, 550, 1000] {
        let s = synthetic::scene(n, 5, 60.0, 3);
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            let mut e = s.ekf.clone();
            b.iter(|| e.predict(&model, black_box(&u), &Q, 0.025))
        });
    }
    g.finish();
    for k in [2usize, 6] {
        let mut g = c.benchmark_group(format!("ekf_update_k{k}"));
        g.sample_size(20)
            .measurement_time(Duration::from_secs(2))
            .warm_up_time(Duration::from_millis(300));
        for &n in &[10usize, 100, 300, 550, 1000] {
            let s = synthetic::scene(n, k, 60.0, 3);
            let pairs: Vec<(usize, Vector2<f64>)> =
                s.truth.iter().copied().zip(s.z.iter().copied()).collect();
            // The same filter is updated again and again (P shrinks a little each time, the
            // cost does not depend on its values): no clone of P inside the timing.
            g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
                let mut e = s.ekf.clone();
                b.iter(|| black_box(e.update(&s.sensor, &pairs)))
            });
        }
        g.finish();
    }
}

criterion_group!(benches, ekf);
criterion_main!(benches);
