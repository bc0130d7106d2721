//! Associators on synthetic sweeps (m measurements × n map features) and on frames
//! recorded from the real replay (`vpslam replay --dump-problems`).
//!
//! `cargo bench --bench assoc`; set `VPSLAM_PROBLEMS=FILE.jsonl` to bench recorded frames
//! (`vpslam replay --assoc jcbb --dump-problems FILE.jsonl`; each line holds a full
//! covariance, so a whole replay writes tens of GB: `--max-frames` keeps it small). The
//! time is per pass over all recorded frames.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use vpslam::assoc::{self, jcbb, problem, AssocConfig};
use vpslam::slam::synthetic;

const METHODS: &[&str] = &["ocdjcbb", "jcbb", "scnn", "icnn"];

fn sweep_m(c: &mut Criterion) {
    let mut g = c.benchmark_group("assoc_m");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    let cfg = AssocConfig::default();
    for &m in &[2usize, 5, 10, 20, 40] {
        let s = synthetic::scene(400, m, 60.0, 7);
        let frame = s.ekf.frame(&s.z, &s.sensor);
        for name in METHODS {
            let a = assoc::build(name, &cfg).expect("known method");
            g.bench_with_input(BenchmarkId::new(*name, m), &frame, |b, f| {
                b.iter(|| black_box(a.associate(f)))
            });
        }
    }
    g.finish();
}

fn sweep_n(c: &mut Criterion) {
    let mut g = c.benchmark_group("assoc_n");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    let cfg = AssocConfig::default();
    for &n in &[10usize, 100, 500, 1000, 2000] {
        // Landmark density kept constant: the square grows with n.
        let extent = 60.0 * (n as f64 / 400.0).sqrt();
        let s = synthetic::scene(n, 10, extent.max(15.0), 11);
        let frame = s.ekf.frame(&s.z, &s.sensor);
        for name in METHODS {
            let a = assoc::build(name, &cfg).expect("known method");
            g.bench_with_input(BenchmarkId::new(*name, n), &frame, |b, f| {
                b.iter(|| black_box(a.associate(f)))
            });
        }
    }
    g.finish();
}

/// JCBB's and OCDJCBB's searches with either bound (`assoc.jcbb_bound`) on clustered
/// frames where measurements compete for a cluster's features; the answers are the same.
fn dense_bound(c: &mut Criterion) {
    let mut g = c.benchmark_group("assoc_bound");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    for (clusters, copies, clutter, seed) in [(6usize, 2usize, 10usize, 3u64), (6, 3, 10, 1)] {
        let s = synthetic::clustered(clusters, copies, clutter, seed);
        let frame = s.ekf.frame(&s.z, &s.sensor);
        for name in ["jcbb", "ocdjcbb"] {
            for bound in [jcbb::Bound::Count, jcbb::Bound::Matching] {
                let cfg = AssocConfig {
                    jcbb_bound: bound,
                    ..AssocConfig::default()
                };
                let a = assoc::build(name, &cfg).expect("known method");
                let id = format!("{name}-{bound:?}/{clusters}x{copies}+{clutter}");
                g.bench_with_input(BenchmarkId::from_parameter(id), &frame, |b, f| {
                    b.iter(|| black_box(a.associate(f)))
                });
            }
        }
    }
    g.finish();
}

fn recorded(c: &mut Criterion) {
    let Ok(path) = std::env::var("VPSLAM_PROBLEMS") else {
        return;
    };
    let text = std::fs::read_to_string(&path).expect("VPSLAM_PROBLEMS readable");
    let cfg = AssocConfig::default();
    let problems: Vec<problem::Problem> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| problem::parse(l, &cfg).expect("valid problem"))
        .collect();
    let mut g = c.benchmark_group("assoc_recorded");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    for name in METHODS {
        // Set up once (associator, χ² tables), as the replay does; time the associations.
        let solvers: Vec<problem::Solver<'_>> = problems
            .iter()
            .map(|p| p.solver(name).expect("known method"))
            .collect();
        g.bench_function(*name, |b| {
            b.iter(|| {
                for s in &solvers {
                    black_box(s.run().expect("solves"));
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, sweep_m, sweep_n, dense_bound, recorded);
criterion_main!(benches);
