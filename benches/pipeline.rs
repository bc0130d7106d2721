//! Parsing each distribution (MB/s) and the whole replay per method, on the real data in
//! `data/victoria-park` (fetch it with `./data-fetch.sh`; this bench skips what is absent).

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use vpslam::clock::{Clock, FakeClock, MonotonicClock};
use vpslam::config::Config;
use vpslam::data::{self, DataFormat};
use vpslam::replay::{self, ReplayOptions};

fn data_dir() -> PathBuf {
    std::env::var_os("VPSLAM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("data/victoria-park"))
}

fn bytes_of(dir: &Path, files: &[&str]) -> Option<u64> {
    files
        .iter()
        .map(|f| std::fs::metadata(dir.join(f)).ok().map(|m| m.len()))
        .sum()
}

fn parse(c: &mut Criterion) {
    let dir = data_dir();
    let mut g = c.benchmark_group("parse");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    let sets: [(&str, DataFormat, &[&str]); 3] = [
        (
            "detections",
            DataFormat::Detections,
            &["inputs.dat", "measurements.dat", "gps.dat"],
        ),
        (
            "ascii",
            DataFormat::Ascii,
            &["Sensors_manager.txt", "DRS.txt", "GPS.txt", "LASER.txt"],
        ),
        (
            "matlab",
            DataFormat::Matlab,
            &["aa3_dr.mat", "aa3_gpsx.mat", "aa3_lsr2.mat"],
        ),
    ];
    for (name, format, files) in sets {
        let Some(bytes) = bytes_of(&dir, files) else {
            eprintln!("parse/{name}: skipped, {} lacks some of {files:?}", dir.display());
            continue;
        };
        g.throughput(Throughput::Bytes(bytes));
        g.bench_function(name, |b| {
            b.iter(|| black_box(data::load(&dir, Some(format)).expect("loads")))
        });
    }
    g.finish();
}

fn whole_replay(c: &mut Criterion) {
    let dir = data_dir();
    let Ok(data) = data::load(&dir, Some(DataFormat::Detections)) else {
        eprintln!("replay: skipped, no detections set in {}", dir.display());
        return;
    };
    let cfg = Config::default();
    let mut g = c.benchmark_group("replay");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(30))
        .warm_up_time(Duration::from_secs(1));
    for m in ["ocdjcbb", "jcbb", "scnn"] {
        let opts = ReplayOptions::default();
        g.bench_with_input(BenchmarkId::from_parameter(m), &opts, |b, o| {
            b.iter(|| {
                black_box(
                    replay::replay(&data, m, &cfg, o, &MonotonicClock::new(), &mut |_, _| {})
                        .expect("replays"),
                )
            })
        });
    }
    g.finish();

    // The cost of the timing itself: the same OCDJCBB replay with the full clock (wall,
    // thread CPU time and context switches at every span: two system calls per reading),
    // with wall time only, and with no clock at all (a fake clock that always reads zero).
    let mut g = c.benchmark_group("replay_clock");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(30))
        .warm_up_time(Duration::from_secs(1));
    let opts = ReplayOptions::default();
    let run = |g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
               name: &str,
               clock: &dyn Clock| {
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                black_box(
                    replay::replay(&data, "ocdjcbb", &cfg, &opts, clock, &mut |_, _| {}).expect("replays"),
                )
            })
        });
    };
    run(&mut g, "wall_and_cpu", &MonotonicClock::new());
    run(&mut g, "wall_only", &MonotonicClock::wall_only());
    run(&mut g, "no_clock", &FakeClock::new(Duration::ZERO));
    g.finish();
}

/// The cost of one clock reading (a span takes two): wall time, thread CPU time and the
/// switch count (two system calls), against wall time only.
fn clock_reading(c: &mut Criterion) {
    let mut g = c.benchmark_group("clock_reading");
    for (name, clock) in [
        ("wall_and_cpu", MonotonicClock::new()),
        ("wall_only", MonotonicClock::wall_only()),
    ] {
        g.bench_function(name, |b| b.iter(|| black_box(clock.start())));
    }
    g.finish();
}

criterion_group!(benches, parse, whole_replay, clock_reading);
criterion_main!(benches);
