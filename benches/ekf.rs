#![allow(non_snake_case)]
//! EKF prediction and update against map size: prediction is O(n), an update with k
//! pairings O(k·n²).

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
    for &n in &[10usize, 100, 300, 1000] {
        let s = synthetic::scene(n, 5, 60.0, 3);
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            let mut e = s.ekf.clone();
            b.iter(|| e.predict(&model, black_box(&u), &Q, 0.025))
        });
    }
    g.finish();
    let mut g = c.benchmark_group("ekf_update_k5");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    for &n in &[10usize, 100, 300, 1000] {
        let s = synthetic::scene(n, 5, 60.0, 3);
        let pairs: Vec<(usize, Vector2<f64>)> = s.truth.iter().copied().zip(s.z.iter().copied()).collect();
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            b.iter_batched(
                || s.ekf.clone(),
                |mut e| black_box(e.update(&s.sensor, &pairs)),
                criterion::BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, ekf);
criterion_main!(benches);
