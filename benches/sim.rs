//! The 50-run Monte Carlo study on Bailey's `example_densemap` for OCDJCBB, JCBB and SCNN on
//! 2 threads, with the default joint-compatibility calibration checks and without them.
//!
//! One study takes tens of seconds, too long for criterion's sampling, so this is a plain
//! timing loop: `VPSLAM_SIM_REPS` repetitions (default 3) of each configuration, the median
//! wall time printed and written to `target/criterion/sim/<name>/new/estimates.json`
//! (criterion's layout, point estimates only, in ns) next to the criterion benches.
//! `VPSLAM_SIM_RUNS` changes the number of runs (default 50). The map is read from
//! `data/simulator` (`VPSLAM_SIM_DATA`); the bench is skipped when it is absent.
//!
//! `cargo bench --bench sim`

use std::path::PathBuf;
use std::time::{Duration, Instant};

use vpslam::assoc::AssocConfig;
use vpslam::sim::montecarlo::{monte_carlo, StudyConfig};
use vpslam::sim::{EvalConfig, MonotonicClock, SimMap};

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// CPU time (user + system, all threads) of this process so far, from `/proc/self/stat`
/// (Linux; in units of USER_HZ = 100 per second). `None` elsewhere.
fn cpu_time() -> Option<Duration> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(Duration::from_millis(ticks * 10))
}

fn main() {
    // `cargo bench` passes `--bench` and any filter; a filter that matches no name skips.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let dir = std::env::var_os("VPSLAM_SIM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("data/simulator"));
    let map = match SimMap::load_bailey(&dir, "example_densemap") {
        Ok(m) => m,
        Err(e) => {
            eprintln!(
                "sim: skipped, cannot read example_densemap from {}: {e}",
                dir.display()
            );
            return;
        }
    };
    let reps = env_usize("VPSLAM_SIM_REPS", 3).max(1);
    let runs = env_usize("VPSLAM_SIM_RUNS", 50);
    let methods: Vec<(&str, AssocConfig)> = ["ocdjcbb", "jcbb", "scnn"]
        .iter()
        .map(|m| (*m, AssocConfig::default()))
        .collect();
    let configs = [
        ("montecarlo_50_jc_default", EvalConfig::default()),
        (
            "montecarlo_50_jc_none",
            EvalConfig {
                jc_models: Vec::new(),
                ..EvalConfig::default()
            },
        ),
    ];
    for (name, eval) in configs {
        if filter
            .as_deref()
            .is_some_and(|f| !name.contains(f) && !"sim".contains(f))
        {
            continue;
        }
        let cfg = StudyConfig {
            runs,
            threads: 2,
            eval,
            ..StudyConfig::default()
        };
        let mut cpu = Vec::with_capacity(reps);
        let mut times: Vec<Duration> = (0..reps)
            .map(|_| {
                let c0 = cpu_time();
                let t0 = Instant::now();
                let r = monte_carlo(&map, &cfg, &methods, &MonotonicClock::new(), &|_| {}).expect("study");
                let dt = t0.elapsed();
                if let (Some(a), Some(b)) = (c0, cpu_time()) {
                    cpu.push(b.saturating_sub(a));
                }
                std::hint::black_box(r);
                dt
            })
            .collect();
        times.sort();
        cpu.sort();
        let median = times[times.len() / 2];
        let cpu_note = cpu.get(cpu.len() / 2).map_or(String::new(), |c| {
            format!(", CPU (both threads) median {:.2} s", c.as_secs_f64())
        });
        println!(
            "sim/{name}: median {:.2} s over {reps} (min {:.2} s, max {:.2} s){cpu_note}, {runs} runs × 3 methods, 2 threads",
            median.as_secs_f64(),
            times[0].as_secs_f64(),
            times[times.len() - 1].as_secs_f64()
        );
        let out = PathBuf::from("target/criterion/sim").join(name).join("new");
        let ns = median.as_nanos() as f64;
        let json = format!(
            "{{\"median\":{{\"point_estimate\":{ns}}},\"mean\":{{\"point_estimate\":{}}}}}",
            times.iter().map(|t| t.as_nanos() as f64).sum::<f64>() / times.len() as f64
        );
        if std::fs::create_dir_all(&out).is_ok() {
            let _ = std::fs::write(out.join("estimates.json"), json);
        }
    }
}
