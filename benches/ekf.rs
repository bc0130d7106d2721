#![allow(non_snake_case)]
//! EKF prediction and update against map size: prediction is O(n), an update with k
//! pairings O(k·n²). k = 2 takes nalgebra's small-product arithmetic (2k ≤ 5), k = 6 the
//! matrixmultiply GEMM; n = 550 is the size of the Victoria Park map at the end of the
//! replay with JCBB.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::{Matrix2, Vector2};
use vpslam::ekf::compressed::Compressed;
use vpslam::ekf::Downdate;
use vpslam::model::VictoriaPark;
use vpslam::slam::synthetic;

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

/// The update at large maps (the regimes of the stress study), k = 6, with each downdate:
/// the full one and the symmetric one, each on one thread and on two, and the blocked one
/// (faer's kernels, not gemm's bits: the compressed EKF's local filter).
fn ekf_large(c: &mut Criterion) {
    let mut g = c.benchmark_group("ekf_update_large_k6");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_millis(500));
    for &n in &[1000usize, 2000, 5000] {
        let s = synthetic::scene(n, 6, 60.0, 3);
        let pairs: Vec<(usize, Vector2<f64>)> = s.truth.iter().copied().zip(s.z.iter().copied()).collect();
        let d = 3 + 2 * n;
        // What the full downdate moves: every entry of P read and written (16·d² bytes;
        // the symmetric one needs 12·d² in principle).
        g.throughput(Throughput::Bytes((16 * d * d) as u64));
        for (name, mode) in [
            ("full", Downdate::Full { parallel: false }),
            ("full_2_threads", Downdate::Full { parallel: true }),
            ("symmetric", Downdate::Symmetric { parallel: false }),
            ("symmetric_2_threads", Downdate::Symmetric { parallel: true }),
            ("blocked", Downdate::Blocked),
        ] {
            let mut e = s.ekf.clone();
            e.set_downdate(mode);
            g.bench_with_input(BenchmarkId::new(name, n), &pairs, |b, pairs| {
                b.iter(|| black_box(e.update(&s.sensor, pairs)))
            });
        }
    }
    g.finish();
}

/// A dense map (1 000 landmarks over 180 × 180 m, about a quarter of them within the
/// compressed filter's area of 30 + 2 × 10 m): one update with the `k` nearest visible
/// landmarks, by the full EKF and by the compressed one inside its area (the local update,
/// `φ`, `ψ`, `θ`, and the estimates and pose covariances of the landmarks outside).
fn ekf_dense(c: &mut Criterion) {
    let mut g = c.benchmark_group("ekf_update_dense_n1000");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    for k in [6usize, 40] {
        let s = synthetic::scene(1000, k, 90.0, 3);
        let pairs: Vec<(usize, Vector2<f64>)> = s.truth.iter().copied().zip(s.z.iter().copied()).collect();
        let mut full = s.ekf.clone();
        g.bench_with_input(BenchmarkId::new("full", k), &pairs, |b, pairs| {
            b.iter(|| black_box(full.update(&s.sensor, pairs)))
        });
        let mut cekf = Compressed::new(s.ekf.clone(), s.sensor.max_range, 10.0);
        g.bench_with_input(BenchmarkId::new("compressed", k), &pairs, |b, pairs| {
            b.iter(|| black_box(cekf.update(&s.sensor, pairs)))
        });
    }
    g.finish();
}

/// The machine's memory bandwidth, for the bound the update is compared with: the
/// downdate's own traffic pattern, every entry of one array read and written once
/// (`a[i] −= s·a[i]` over 256 MiB, far beyond the caches), on one thread and on two halves
/// at once: 16 bytes per entry.
fn memory(c: &mut Criterion) {
    let n = 32 << 20; // 32 Mi doubles = 256 MiB
    let mut a = vec![1.0f64; n];
    let mut g = c.benchmark_group("memory_bandwidth");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Bytes((2 * 8 * n) as u64));
    let pass = |x: &mut [f64]| {
        for v in x.iter_mut() {
            *v -= 1e-9 * *v;
        }
    };
    g.bench_function("read_write_1_thread", |bench| {
        bench.iter(|| {
            pass(&mut a);
            black_box(&a);
        })
    });
    g.bench_function("read_write_2_threads", |bench| {
        bench.iter(|| {
            let (a0, a1) = a.split_at_mut(n / 2);
            rayon::join(|| pass(a0), || pass(a1));
            black_box(&a);
        })
    });
    g.finish();
}

criterion_group!(benches, ekf, ekf_large, ekf_dense, memory);
criterion_main!(benches);
