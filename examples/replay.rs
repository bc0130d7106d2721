//! Loading the Victoria Park dataset and running a replay from code, then reading the
//! results: the GPS error, the timing against the 214 ms budget, the map, and what an
//! [`Observer`] saw frame by frame.
//!
//! ```sh
//! cargo run --release --example replay                         # OCDJCBB over the whole log
//! cargo run --release --example replay -- jcbb data/victoria-park
//! ```

use std::path::PathBuf;

use vpslam::assoc::{self, gating};
use vpslam::clock::MonotonicClock;
use vpslam::config::Config;
use vpslam::replay::{self, FrameOutcome, Observer, ReplayOptions};

/// Counts the frames whose chosen hypothesis fails the joint test it would face in JCBB,
/// `D ≤ χ²(2k, 0.99)` for its k pairings (a method without a joint test, or OCDJCBB summing
/// its groups, can answer with one).
#[derive(Default)]
struct JointCheck {
    frames: usize,
    over: Vec<usize>,
}

impl Observer for JointCheck {
    fn updated(&mut self, o: &FrameOutcome<'_>) {
        self.frames += 1;
        let k = o.association.diag.pairings;
        if k > 0 && o.association.diag.joint_nis > gating::chi2_quantile(0.99, 2 * k) {
            self.over.push(o.index);
        }
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let method = args.next().unwrap_or_else(|| "ocdjcbb".into());
    let data = args
        .next()
        .map_or_else(|| PathBuf::from("data/victoria-park"), PathBuf::from);

    // The paper's parameters; `Config::from_toml_file` reads a run's config.toml.
    let cfg = Config::default();
    let dataset = vpslam::data::load(&data, None)?;
    let associator = assoc::build(&method, &cfg.assoc)?;
    let mut check = JointCheck::default();
    let r = replay::replay_with(
        &dataset,
        &cfg,
        associator.as_ref(),
        &ReplayOptions::default(),
        &MonotonicClock::new(),
        &mut check,
    )?;

    let s = &r.summary;
    println!(
        "{method} on {} ({} data): {} laser frames, {} odometry samples",
        data.display(),
        s.data_format,
        s.scans,
        s.odometry
    );
    match &s.gps_error_m {
        Some(g) => println!(
            "GPS error after the rigid fit: RMSE {:.2} m, max {:.2} m over {} fixes ({} outliers)",
            g.rmse, g.max, g.fixes_used, g.outliers
        ),
        None => println!("GPS error: too few fixes in the replayed span"),
    }
    println!(
        "association: mean {:.4} ms, p99 {:.4} ms, max {:.3} ms; {} of {} steps over the {} ms budget (whole step: max {:.3} ms)",
        s.assoc_ms.mean, s.assoc_ms.p99, s.assoc_ms.max, s.over_budget_steps, s.scans, s.budget_ms, s.step_ms.max
    );
    // Per frame: the slowest association, from the rows of steps.csv.
    if let Some((i, row)) = r
        .steps
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.assoc_ms.total_cmp(&b.1.assoc_ms))
    {
        println!(
            "slowest frame: #{i} at t = {:.3} s, {:.3} ms, {} measurements against {} local features",
            row.time, row.assoc_ms, row.measurements, row.local_features
        );
    }
    let largest = r.map.iter().map(|m| (m.sxx + m.syy).sqrt()).fold(0.0, f64::max);
    println!(
        "map: {} landmarks ({} matched, {} new, {} rejected decisions); largest position σ {:.2} m",
        r.map.len(),
        s.matched,
        s.new,
        s.rejected,
        largest
    );
    println!(
        "joint test: {} of {} frames' answers fail χ²(2k, 0.99){}",
        check.over.len(),
        check.frames,
        check
            .over
            .first()
            .map_or(String::new(), |f| format!(" (first: frame #{f})"))
    );
    Ok(())
}
