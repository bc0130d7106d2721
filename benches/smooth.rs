//! The smoother's solve on a fixed graph: the full Victoria Park log replayed once with
//! OCDJCBB (outside the timed part), its graph built from the run folder, then
//! Levenberg–Marquardt from the filter's estimate to convergence, timed. Needs the data
//! in `data/victoria-park` (or `VPSLAM_DATA`); skipped without it.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use vpslam::clock::FakeClock;
use vpslam::config::Config;
use vpslam::data;
use vpslam::replay::{self, ReplayOptions};
use vpslam::smooth::{build, solver, BuildOptions, Kernel, KernelKind, SolverOptions};

fn data_dir() -> PathBuf {
    std::env::var_os("VPSLAM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("data/victoria-park"))
}

fn solve(c: &mut Criterion) {
    let dir = data_dir();
    let Ok(dataset) = data::load(&dir, None) else {
        eprintln!("smooth: skipped, no data in {}", dir.display());
        return;
    };
    let cfg = Config::default();
    let clock = FakeClock::new(Duration::from_micros(1));
    let r = replay::replay(
        &dataset,
        "ocdjcbb",
        &cfg,
        &ReplayOptions::default(),
        &clock,
        &mut |_, _| {},
    )
    .expect("replays");
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut summary = r.summary.clone();
    summary.data_dir = Some(dir.display().to_string());
    let r = replay::ReplayResult { summary, ..r };
    replay::io::outputs(&r, &cfg)
        .expect("outputs")
        .commit(tmp.path())
        .expect("writes");
    let run = build::read_run(tmp.path(), None).expect("reads the run");
    let mut g = c.benchmark_group("smooth");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, kernel) in [
        ("ocdjcbb-full-log", None),
        (
            "ocdjcbb-full-log-cauchy",
            Some(Kernel::new(
                KernelKind::Cauchy,
                vpslam::smooth::robust::DEFAULT_WIDTH,
            )),
        ),
    ] {
        let graph = build::build(
            &run,
            &BuildOptions {
                kernel,
                ..BuildOptions::default()
            },
        )
        .expect("builds")
        .graph;
        g.bench_function(name, |b| {
            b.iter(|| black_box(solver::solve(&graph, &SolverOptions::default()).expect("solves")))
        });
    }
    g.finish();
}

criterion_group!(benches, solve);
criterion_main!(benches);
