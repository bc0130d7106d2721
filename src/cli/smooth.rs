//! `vpslam smooth`: smooth saved runs, or solve a graph file of GTSAM's.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::args::SmoothArgs;
use super::context::write_stdout;
use super::Outcome;
use crate::clock::{Clock, MonotonicClock};
use crate::output::Outputs;
use crate::smooth::graph::Prior;
use crate::smooth::gtsam_files::{self, Dialect};
use crate::smooth::{
    self, robust, solver, BuildOptions, Cost, Kernel, SmoothOptions, SmoothResult, SolverOptions,
};

macro_rules! outln {
    ($($arg:tt)*) => {
        write_stdout(format_args!("{}\n", format_args!($($arg)*)))?
    };
}

fn options(a: &SmoothArgs) -> Result<SmoothOptions> {
    let three = |v: &[f64], flag: &str, deg_last: bool| -> Result<[f64; 3]> {
        if v.len() != 3 || !v.iter().all(|s| s.is_finite() && *s > 0.0) {
            bail!("{flag}: expected three positive numbers, found {v:?}");
        }
        Ok([v[0], v[1], if deg_last { v[2].to_radians() } else { v[2] }])
    };
    let kernel = a
        .robust
        .map(|kind| -> Result<Kernel> {
            let w = a.robust_width.unwrap_or(robust::DEFAULT_WIDTH);
            if !(w.is_finite() && w > 0.0) {
                bail!("--robust-width: expected a positive number, found {w}");
            }
            Ok(Kernel::new(kind, w))
        })
        .transpose()?;
    if a.max_iterations == 0 {
        bail!("--max-iterations: must be at least 1");
    }
    if !(a.relative_tolerance.is_finite() && a.relative_tolerance >= 0.0) {
        bail!(
            "--relative-tolerance: expected a non-negative number, found {}",
            a.relative_tolerance
        );
    }
    let (range_bias_m, estimate_range_bias) =
        bias_option(a.range_bias.as_deref(), "--range-bias", "metres", 10.0, a.noise)?;
    let (bearing_bias_deg, estimate_bearing_bias) = bias_option(
        a.bearing_bias.as_deref(),
        "--bearing-bias",
        "degrees",
        30.0,
        a.noise,
    )?;
    let (laser_delay_s, estimate_laser_delay) =
        bias_option(a.laser_delay.as_deref(), "--laser-delay", "seconds", 1.0, a.noise)?;
    Ok(SmoothOptions {
        estimate_range_bias,
        estimate_bearing_bias,
        estimate_laser_delay,
        calibrate: (a.noise == smooth::NoiseSource::Calibrated).then(smooth::CalibrateOptions::default),
        build: BuildOptions {
            start: a.start,
            prior_sigma: three(&a.prior_sigma, "--prior-sigma", true)?,
            landmark_init: a.landmark_init,
            landmarks: a.graph_landmarks,
            odometry_floor: three(&a.odometry_floor, "--odometry-floor", true)?,
            kernel,
            range_bias_m,
            bearing_bias_deg,
            laser_delay_s,
        },
        solver: SolverOptions {
            max_iterations: a.max_iterations,
            relative_tolerance: a.relative_tolerance,
            ..SolverOptions::default()
        },
        data: a.data.clone(),
    })
}

/// The output folder of each run.
fn out_dirs(a: &SmoothArgs) -> Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    for run in &a.runs {
        let d = match (&a.out, a.runs.len()) {
            (None, _) => run.join("smooth"),
            (Some(o), 1) => o.clone(),
            (Some(o), _) => {
                let name = run
                    .canonicalize()
                    .ok()
                    .and_then(|p| p.file_name().map(|n| n.to_owned()))
                    .with_context(|| format!("{}: cannot name an output folder after it", run.display()))?;
                o.join(name)
            }
        };
        if dirs.contains(&d) {
            bail!(
                "two runs would be written to {}: give each run its own folder",
                d.display()
            );
        }
        dirs.push(d);
    }
    Ok(dirs)
}

fn cost_line(c: &Cost) -> String {
    format!(
        "{:.6} (odometry {:.3}, range-bearing {:.3}, prior {:.3})",
        c.total, c.odometry, c.range_bearing, c.prior
    )
}

fn m(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.3} m"))
}

fn print_run(r: &SmoothResult, out: &Path) -> Result<()> {
    let s = &r.summary;
    outln!(
        "{} ({}): {} frames, {} landmarks, {} odometry + {} range-bearing factors",
        s.run,
        s.assoc,
        s.frames,
        s.landmarks,
        s.factors.odometry,
        s.factors.range_bearing
    );
    outln!(
        "  cost   {} → {}",
        cost_line(&s.initial_cost),
        cost_line(&s.final_cost)
    );
    outln!(
        "  solver {} iterations ({} solves), {}: {}; {:.3} s (+ {:.3} s reading and building)",
        s.iterations,
        s.linear_solves,
        if s.converged { "converged" } else { "NOT converged" },
        s.stop,
        s.solve_s,
        s.build_s
    );
    outln!(
        "  moved  poses RMS {:.3} m, max {:.3} m (frame {}); landmarks RMS {:.3} m, max {:.3} m (id {})",
        s.moved_poses.rms_m,
        s.moved_poses.max_m,
        s.moved_poses.max_at.unwrap_or_default(),
        s.moved_landmarks.rms_m,
        s.moved_landmarks.max_m,
        s.moved_landmarks.max_at.unwrap_or_default()
    );
    outln!(
        "  GPS    rigid fit RMSE {} → {}  (filtered → smoothed)",
        m(s.gps_filtered.rigid_fit.as_ref().map(|g| g.rmse)),
        m(s.gps_smoothed.rigid_fit.as_ref().map(|g| g.rmse)),
    );
    if let (Some(f), Some(h)) = (&s.gps_filtered.halves, &s.gps_smoothed.halves) {
        outln!(
            "         halves (split at {:.1} s, a rigid fit each): first {} → {}, second {} → {}",
            h.split_s,
            m(Some(f.first.rmse)),
            m(Some(h.first.rmse)),
            m(Some(f.second.rmse)),
            m(Some(h.second.rmse))
        );
    }
    for p in &s.gps_smoothed.protocols {
        outln!(
            "         protocol {}: RMSE {} → {}",
            p.protocol,
            m(s.gps_filtered.protocol(&p.protocol).map(|g| g.rmse)),
            m(Some(p.rmse))
        );
    }
    if let Some(k) = &s.options.kernel {
        outln!(
            "  robust {:?} k = {:.4}: {} pairings down-weighted ({})",
            k.kind,
            k.width,
            s.down_weighted,
            out.join(smooth::DOWN_WEIGHTED).display()
        );
    }
    match (&s.noise.fit, &s.noise.fit_error) {
        (Some(f), _) => outln!(
            "  fit    variance factors at the solution (1 = the σ match the residuals): odometry {:.3}, range {:.3}, bearing {:.3} (redundancy {:.0}, {:.0}, {:.0} of {:.0}, {:.0}, {:.0} rows)",
            f.odometry.variance_factor,
            f.range.variance_factor,
            f.bearing.variance_factor,
            f.odometry.redundancy,
            f.range.redundancy,
            f.bearing.redundancy,
            f.odometry.rows,
            f.range.rows,
            f.bearing.rows
        ),
        (None, e) => outln!(
            "  fit    no variance factors: {}",
            e.as_deref().unwrap_or("not computed")
        ),
    }
    let rb = &s.range_bias;
    estimate_line(
        ("range  bias", "bias"),
        (rb.value_m, " m"),
        (rb.estimated, rb.at_edge, rb.profile.len()),
        smooth::RANGE_BIAS_SEARCH,
        ", taken off every range",
    )?;
    let bb = &s.bearing_bias;
    estimate_line(
        ("bearing bias", "bias"),
        (bb.value_deg, "°"),
        (bb.estimated, bb.at_edge, bb.profile.len()),
        smooth::BEARING_BIAS_SEARCH,
        ", taken off every bearing",
    )?;
    let ld = &s.laser_delay;
    estimate_line(
        ("laser  delay", "delay"),
        (ld.value_s, " s"),
        (ld.estimated, ld.at_edge, ld.profile.len()),
        smooth::LASER_DELAY_SEARCH,
        ": every scan put that much before its frame time",
    )?;
    if ld.run_s != 0.0 {
        outln!(
            "         (beyond the run's own [sensor] laser_delay_s = {} s: a replay wants their sum)",
            ld.run_s
        );
    }
    if let Some(c) = &s.noise.calibration {
        outln!(
            "  noise  calibrated in {} rounds{}: σv {:.3} m/s, σG {:.3}°, σr {:.3} m, σθ {:.3}° (the run's × {:.3}, {:.3}, {:.3})",
            c.rounds.len(),
            if c.converged { "" } else { " (NOT converged)" },
            s.noise.sigma_speed,
            s.noise.sigma_steering_deg,
            s.noise.sigma_range,
            s.noise.sigma_bearing_deg,
            c.scale_odometry,
            c.scale_range,
            c.scale_bearing
        );
    }
    outln!("  wrote  {}", out.display());
    Ok(())
}

pub fn cmd_smooth(a: SmoothArgs) -> Result<Outcome> {
    if let Some(file) = &a.gtsam_dataset {
        return gtsam_dataset(&a, file);
    }
    let opts = options(&a)?;
    let dirs = out_dirs(&a)?;
    for d in &dirs {
        super::folders::check_out_folder(d, "--out")?;
    }
    if a.export_graph.is_some() && a.runs.len() != 1 {
        bail!("--export-graph writes one graph: give one run");
    }
    let clock = MonotonicClock::new();
    let mut results = Vec::new();
    for run in &a.runs {
        results.push(smooth::smooth_run(run, &opts, &clock)?);
    }
    // Everything solved: write every folder (and the graph) together.
    let mut all = Outputs::new();
    for (r, dir) in results.iter().zip(&dirs) {
        let o = smooth::outputs(r)?;
        let mut one = Outputs::new();
        one.add_under(dir, o);
        all.add_under("", one);
    }
    if let Some(f) = &a.export_graph {
        all.add(f, gtsam_files::write_g2o(&results[0].graph).into_bytes());
    }
    all.commit(Path::new("")).context("writing the smoothed runs")?;
    let mut outcome = Outcome::Success;
    for (r, dir) in results.iter().zip(&dirs) {
        if !a.quiet {
            print_run(r, dir)?;
        }
        if !r.summary.converged {
            eprintln!(
                "error: {}: the solver did not converge within {} iterations ({}); the best iterate was written to {}",
                r.summary.run, r.summary.solver.max_iterations, r.summary.stop, dir.display()
            );
            outcome = Outcome::CheckFailed;
        }
    }
    if let (Some(f), false) = (&a.export_graph, a.quiet) {
        outln!("graph for GTSAM's readG2o: {}", f.display());
    }
    Ok(outcome)
}

/// `summary.json` of `--gtsam-dataset`.
#[derive(Serialize)]
struct DatasetSummary {
    file: String,
    poses: usize,
    landmarks: usize,
    odometry_factors: usize,
    range_bearing_factors: usize,
    cost_convention: &'static str,
    initial_cost: f64,
    final_cost: f64,
    iterations: usize,
    linear_solves: usize,
    converged: bool,
    stop: String,
    /// Wall time of each solve (s) and their median.
    solve_s: Vec<f64>,
    solve_median_s: f64,
}

fn gtsam_dataset(a: &SmoothArgs, file: &Path) -> Result<Outcome> {
    let opts = options(a)?;
    if a.repeat == 0 {
        bail!("--repeat: must be at least 1");
    }
    let gf = gtsam_files::read(file, Dialect::Load2D)?;
    let mut g = gf.graph;
    if g.poses.is_empty() {
        bail!("{}: no poses", file.display());
    }
    g.priors.push(Prior {
        i: 0,
        z: Vector3::zeros(),
        information: Matrix3::from_diagonal(&Vector3::new(1.0 / 0.09, 1.0 / 0.09, 1.0 / 0.01)),
    });
    g.kernel = opts.build.kernel;
    let clock = MonotonicClock::new();
    let mut times = Vec::new();
    let mut report = None;
    for _ in 0..a.repeat {
        let t0 = clock.now();
        let r = solver::solve(&g, &opts.solver).with_context(|| format!("solving {}", file.display()))?;
        times.push(clock.now().saturating_sub(t0).as_secs_f64());
        report = Some(r);
    }
    let Some(r) = report else {
        bail!("no solve ran");
    };
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let summary = DatasetSummary {
        file: file.display().to_string(),
        poses: g.poses.len(),
        landmarks: g.landmarks.len(),
        odometry_factors: g.between.len(),
        range_bearing_factors: g.range_bearing.len(),
        cost_convention: smooth::COST_CONVENTION,
        initial_cost: r.initial_cost.total,
        final_cost: r.final_cost.total,
        iterations: r.iterations,
        linear_solves: r.solves,
        converged: r.converged,
        stop: r.stop.clone(),
        solve_s: times,
        solve_median_s: median,
    };
    if let Some(out) = &a.out {
        let mut o = Outputs::new();
        o.add_json("summary.json", &summary)?;
        let mut poses = String::new();
        for (id, p) in gf.pose_ids.iter().zip(&r.values.poses) {
            poses.push_str(&format!("{id} {} {} {}\n", p.x, p.y, p.z));
        }
        o.add("poses.txt", poses.into_bytes());
        let mut lms = String::new();
        for (id, p) in gf.landmark_ids.iter().zip(&r.values.landmarks) {
            lms.push_str(&format!("{id} {} {}\n", p.x, p.y));
        }
        o.add("landmarks.txt", lms.into_bytes());
        o.commit(out)?;
    }
    if !a.quiet {
        outln!(
            "{}: {} poses, {} landmarks, {} + {} factors; cost {:.6} → {:.9}, {} iterations ({} solves), {}: {}; solve {:.3} s (median of {})",
            summary.file,
            summary.poses,
            summary.landmarks,
            summary.odometry_factors,
            summary.range_bearing_factors,
            summary.initial_cost,
            summary.final_cost,
            summary.iterations,
            summary.linear_solves,
            if summary.converged { "converged" } else { "NOT converged" },
            summary.stop,
            summary.solve_median_s,
            a.repeat
        );
    }
    Ok(if r.converged {
        Outcome::Success
    } else {
        Outcome::CheckFailed
    })
}

/// `--smooth` of `replay` and `compare`: smooths the run folder `dir` (written just before)
/// with `vpslam smooth`'s defaults on the data folder `data`, into `dir/smooth`.
pub(super) fn smooth_written_run(dir: &Path, data: &Path) -> Result<SmoothResult> {
    let opts = SmoothOptions {
        data: Some(data.to_path_buf()),
        ..SmoothOptions::default()
    };
    let r = smooth::smooth_run(dir, &opts, &MonotonicClock::new())
        .with_context(|| format!("smoothing {}", dir.display()))?;
    if !r.summary.converged {
        bail!(
            "{}: the smoother did not converge within {} iterations ({})",
            dir.display(),
            r.summary.solver.max_iterations,
            r.summary.stop
        );
    }
    let mut o = Outputs::new();
    o.add_under("smooth", smooth::outputs(&r)?);
    o.commit(dir)
        .with_context(|| format!("writing {}", dir.join("smooth").display()))?;
    Ok(r)
}

/// The filtered and smoothed figures of each run, under every protocol it was scored by.
pub(super) fn smoothed_markdown(results: &[SmoothResult]) -> String {
    let protocols: Vec<String> = results
        .first()
        .map(|r| {
            r.summary
                .gps_smoothed
                .protocols
                .iter()
                .map(|p| p.protocol.clone())
                .collect()
        })
        .unwrap_or_default();
    let mut out = String::from(
        "# Filtered and smoothed\n\nGPS RMSE (m) of each method's filtered path → its smoothed path (`vpslam smooth`: \
         the run's own associations, start pose fixed). The halves are the fixes before and after the midpoint of \
         the run, each with its own rigid fit: choose a smoothing option on the first, report the second.\n\n\
         | method | rigid fit | first half | second half |",
    );
    for p in &protocols {
        out.push_str(&format!(" {p} |"));
    }
    out.push_str(" landmarks | solve (s) |\n|---|---:|---:|---:|");
    for _ in &protocols {
        out.push_str("---:|");
    }
    out.push_str("---:|---:|\n");
    let f = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.2}"));
    for r in results {
        let s = &r.summary;
        out.push_str(&format!(
            "| {} | {} → {} |",
            s.assoc,
            f(s.gps_filtered.rigid_fit.as_ref().map(|g| g.rmse)),
            f(s.gps_smoothed.rigid_fit.as_ref().map(|g| g.rmse))
        ));
        let half = |r: &smooth::GpsReport, second: bool| {
            r.halves
                .as_ref()
                .map(|h| if second { h.second.rmse } else { h.first.rmse })
        };
        for second in [false, true] {
            out.push_str(&format!(
                " {} → {} |",
                f(half(&s.gps_filtered, second)),
                f(half(&s.gps_smoothed, second))
            ));
        }
        for p in &protocols {
            out.push_str(&format!(
                " {} → {} |",
                f(s.gps_filtered.protocol(p).map(|g| g.rmse)),
                f(s.gps_smoothed.protocol(p).map(|g| g.rmse))
            ));
        }
        out.push_str(&format!(" {} | {:.2} |\n", s.landmarks, s.solve_s));
    }
    out
}

/// The line of one calibration (a range or bearing bias, the laser delay): estimated, with
/// its solves, its search about the last value and whether it ended at an edge; or known,
/// when not 0. `(label, noun)`, `(value, unit)`, `(estimated, at_edge, solves)`.
fn estimate_line(
    (label, noun): (&str, &str),
    (value, unit): (f64, &str),
    (estimated, at_edge, solves): (bool, bool, usize),
    (lo, hi, _): (f64, f64, f64),
    effect: &str,
) -> Result<()> {
    if estimated {
        outln!(
            "  {label} {value:+.3}{unit} estimated (the lowest cost of {solves} solves, each over [{lo}, {hi}]{unit} about the last value){effect}{}",
            if at_edge {
                format!(" (at the edge of the search: the {noun} lies beyond it)")
            } else {
                String::new()
            }
        );
    } else if value != 0.0 {
        outln!("  {label} {value:+.3}{unit}{effect}");
    }
    Ok(())
}

/// `--range-bias` / `--bearing-bias` / `--laser-delay`: a known value (within ±`limit` of `unit`) or
/// `estimate`; `(value, estimated)`.
fn bias_option(
    v: Option<&str>,
    flag: &str,
    unit: &str,
    limit: f64,
    noise: smooth::NoiseSource,
) -> Result<(f64, bool)> {
    match v {
        None => Ok((0.0, false)),
        Some("estimate") if noise == smooth::NoiseSource::Calibrated => {
            bail!("{flag} estimate: not with --noise calibrated (the estimate holds the σ; calibrate with a known bias instead)")
        }
        Some("estimate") => Ok((0.0, true)),
        Some(s) => match s.parse::<f64>() {
            Ok(b) if b.is_finite() && b.abs() < limit => Ok((b, false)),
            _ => bail!("{flag}: expected a number of {unit} or `estimate`, found `{s}` (a known value lies within ±{limit} {unit})"),
        },
    }
}
