//! `vpslam replay` and `vpslam compare`: replay the log with one or several methods and
//! write their run folders, the comparison and the plots (and, with the `rerun` feature,
//! recordings for the rerun viewer).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::args::{CompareArgs, FilterArgs, ReplayArgs};
use super::context::{
    canopy_mask, check_protocol, load_config, load_data, load_satellite, method_name, method_names,
    progress_bar, write_stdout,
};
use super::folders::{check_out_dir, OutKind};
use super::Outcome;
use crate::analysis::canopy;
use crate::clock::MonotonicClock;
use crate::config::Config;
use crate::data::Dataset;
use crate::output::Outputs;
use crate::plot::PlotOptions;
#[cfg(feature = "rerun")]
use crate::replay::rerun::{Closed as ClosedRecording, Recorder};
use crate::replay::{self, io as runio, ReplayOptions, ReplayResult};

/// Without the `rerun` feature there is no recorder: types with no values, so that the
/// commands read the same in both builds and `--rerun` is refused before anything runs.
#[cfg(not(feature = "rerun"))]
enum Recorder {}
#[cfg(not(feature = "rerun"))]
enum ClosedRecording {}
#[cfg(not(feature = "rerun"))]
impl replay::Observer for Recorder {}

/// The one line a build without the feature answers `--rerun` with.
#[cfg(not(feature = "rerun"))]
const RERUN_MISSING: &str = "--rerun: this vpslam was built without the `rerun` feature: build it with `cargo build --release --features rerun` (needs Rust 1.95 or newer)";

/// Checks `replay --rerun FILE` before anything is loaded: its folder must exist.
fn check_rerun_file(path: &Path) -> Result<()> {
    #[cfg(feature = "rerun")]
    return crate::replay::rerun::check_target(path);
    #[cfg(not(feature = "rerun"))]
    {
        let _ = path;
        bail!(RERUN_MISSING)
    }
}

/// Checks `compare --rerun DIR` before anything is loaded: DIR is a folder or does not
/// exist yet, and the folder it goes into exists.
fn check_rerun_dir(dir: &Path) -> Result<()> {
    #[cfg(not(feature = "rerun"))]
    {
        let _ = dir;
        bail!(RERUN_MISSING)
    }
    #[cfg(feature = "rerun")]
    {
        if dir.as_os_str().is_empty() {
            bail!("--rerun: the path is empty");
        }
        if dir.exists() && !dir.is_dir() {
            bail!(
                "--rerun {}: is a file, expected a folder (compare writes one FOLDER/METHOD.rrd per method)",
                dir.display()
            );
        }
        let parent = rerun_temp_dir(dir);
        if !parent.is_dir() {
            bail!(
                "--rerun {}: folder {} does not exist",
                dir.display(),
                parent.display()
            );
        }
        Ok(())
    }
}

/// Where `compare --rerun DIR` keeps its temporary files: DIR's parent (DIR itself may
/// not exist until the recordings are committed).
#[cfg(feature = "rerun")]
fn rerun_temp_dir(dir: &Path) -> &Path {
    dir.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// A recorder for `target`, its temporary file in `temp_dir`.
fn open_recorder(target: &Path, temp_dir: &Path, name: &str) -> Result<Recorder> {
    #[cfg(feature = "rerun")]
    return Recorder::create_in(target, temp_dir, name);
    #[cfg(not(feature = "rerun"))]
    {
        let _ = (target, temp_dir, name);
        bail!(RERUN_MISSING)
    }
}

fn close_recorder(r: Recorder, result: &ReplayResult) -> Result<ClosedRecording> {
    #[cfg(feature = "rerun")]
    return r.close(result);
    #[cfg(not(feature = "rerun"))]
    {
        let _ = result;
        match r {}
    }
}

/// Renames a closed recording into place; returns its path and size (bytes).
fn commit_recording(c: ClosedRecording) -> Result<(PathBuf, u64)> {
    #[cfg(feature = "rerun")]
    {
        let path = c.target().to_path_buf();
        let bytes = c.commit()?;
        Ok((path, bytes))
    }
    #[cfg(not(feature = "rerun"))]
    match c {}
}

/// Replays one method, returning the result (nothing written but `recorder`'s temporary
/// file).
fn run_replay(
    data: &Dataset,
    cfg: &Config,
    f: &FilterArgs,
    assoc: &str,
    dump: bool,
    recorder: Option<&mut Recorder>,
) -> Result<ReplayResult> {
    let opts = ReplayOptions {
        budget_ms: f.budget_ms,
        check_health: f.check_health,
        dump_problems: dump,
        max_frames: f.max_frames,
        trajectory: f.trajectory,
    };
    let pb = progress_bar(f.quiet, assoc);
    let clock = MonotonicClock::new();
    let mut tick = |done: usize, total: usize| {
        if let Some(pb) = &pb {
            if done == 1 {
                pb.set_length(total as u64);
            }
            if done % 16 == 0 || done == total {
                pb.set_position(done as u64);
            }
        }
    };
    let associator = crate::assoc::build(assoc, &cfg.assoc)?;
    let mut observer = (replay::Progress(&mut tick), recorder);
    let result = replay::replay_with(data, cfg, associator.as_ref(), &opts, &clock, &mut observer);
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    let mut r = result.with_context(|| format!("replay with {assoc}"))?;
    r.summary.data_dir = Some(data_dir_label(&f.data));
    Ok(r)
}

/// The data folder as recorded in `summary.json`: absolute where it can be resolved.
fn data_dir_label(dir: &Path) -> String {
    std::fs::canonicalize(dir)
        .unwrap_or_else(|_| dir.to_path_buf())
        .display()
        .to_string()
}

/// One screen of summary for a finished replay (`out`: the folder it was written to).
fn print_summary(r: &ReplayResult, cfg: &Config, out: Option<&Path>) -> Result<()> {
    let s = &r.summary;
    outln!(
        "{}: {} laser frames, {} odometry samples, {} GPS fixes ({} data)",
        s.assoc,
        s.scans,
        s.odometry,
        s.gps,
        s.data_format
    );
    outln!(
        "  decisions: {} measurements used of {} detections: {} matched, {} new, {} rejected; map {} landmarks{}",
        s.measurements_used,
        s.detections,
        s.matched,
        s.new,
        s.rejected,
        s.landmarks,
        if s.landmarks_removed > 0 { format!(" ({} removed by the {} policy)", s.landmarks_removed, cfg.landmarks.effective().name()) } else { String::new() }
    );
    match &s.gps_error_m {
        Some(g) => outln!(
            "  GPS error after rigid fit: RMSE {:.2} m, max {:.2} m, mean |x| {:.2} m, mean |y| {:.2} m over {} fixes ({} outliers dropped)",
            g.rmse, g.max, g.mean_abs_x, g.mean_abs_y, g.fixes_used, g.outliers
        ),
        None => outln!("  GPS error: not enough GPS fixes inside the replayed span"),
    }
    outln!(
        "  association ms: mean {:.4}, p50 {:.4}, p95 {:.4}, p99 {:.4}, max {:.4}, total {:.1}",
        s.assoc_ms.mean,
        s.assoc_ms.p50,
        s.assoc_ms.p95,
        s.assoc_ms.p99,
        s.assoc_ms.max,
        s.assoc_ms.total
    );
    outln!(
        "  step ms:        mean {:.4}, p50 {:.4}, p95 {:.4}, p99 {:.4}, max {:.4}, total {:.1}",
        s.step_ms.mean,
        s.step_ms.p50,
        s.step_ms.p95,
        s.step_ms.p99,
        s.step_ms.max,
        s.step_ms.total
    );
    outln!(
        "  budget {} ms: {} steps over on association time, {} on step time; wall {:.3} s",
        s.budget_ms,
        s.over_budget_steps,
        s.over_budget_steps_step,
        s.wall_s
    );
    if let (Some(on), Some(random)) = (s.canopy_share, s.canopy_share_random) {
        outln!("  map on the satellite image: {on:.3} of the landmarks on tree canopy (random points {random:.3})");
    }
    if let Some(out) = out {
        outln!("  written to {}", out.display());
    }
    Ok(())
}

pub(super) fn cmd_replay(mut a: ReplayArgs) -> Result<Outcome> {
    a.assoc = method_name("--assoc", &a.assoc)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&a.assoc));
    check_out_dir(&out, "--out", a.force, OutKind::Folder, Some(&a.filter.data))?;
    if let Some(p) = &a.rerun {
        check_rerun_file(p)?;
    }
    let cfg = load_config(&a.filter)?;
    crate::assoc::build(&a.assoc, &cfg.assoc)?;
    let data = load_data(&a.filter)?;
    check_protocol(&cfg, &data)?;
    let sat = load_satellite(&a.satellite, &cfg.plot.satellite, &a.filter.data)?;
    let mut recorder = match &a.rerun {
        Some(p) => {
            let dir = p
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            Some(open_recorder(p, dir, &a.assoc)?)
        }
        None => None,
    };
    let mut r = run_replay(
        &data,
        &cfg,
        &a.filter,
        &a.assoc,
        a.dump_problems.is_some(),
        recorder.as_mut(),
    )?;
    if let Some(mask) = canopy_mask(&sat.image, &cfg.canopy) {
        canopy::score_summary(&mut r.summary, &r.map, &mask, &cfg.canopy);
    }
    let closed = match recorder {
        Some(rec) => Some(close_recorder(rec, &r)?),
        None => None,
    };
    runio::outputs(&r, &cfg)?.commit_replacing(&out)?;
    let recording = closed.map(commit_recording).transpose()?;
    if let Some(p) = &a.dump_problems {
        let mut o = Outputs::new();
        let mut text = r.problems.join("\n");
        text.push('\n');
        let name = p
            .file_name()
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("problems.jsonl"));
        o.add(name, text.into_bytes());
        let parent = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        o.commit(parent)?;
    }
    if a.filter.json {
        super::context::print_file(&out.join(runio::SUMMARY))?;
    } else if !a.filter.quiet {
        print_summary(&r, &cfg, Some(&out))?;
        if let Some((path, bytes)) = &recording {
            print_recording(path, *bytes)?;
        }
    }
    if a.smooth {
        let s = super::smooth::smooth_written_run(&out, &a.filter.data)?;
        if !a.filter.quiet && !a.filter.json {
            outln!("{}", super::smooth::smoothed_markdown(std::slice::from_ref(&s)));
            outln!("  smoothed run written to {}", out.join("smooth").display());
        }
    }
    sat.print_note();
    Ok(Outcome::Success)
}

/// One line for a written recording.
fn print_recording(path: &Path, bytes: u64) -> Result<()> {
    outln!(
        "  rerun recording written to {} ({:.1} MB; open it with `rerun {}`)",
        path.display(),
        bytes as f64 / 1e6,
        path.display()
    );
    Ok(())
}

pub(super) fn cmd_compare(mut a: CompareArgs) -> Result<Outcome> {
    a.assoc = method_names("--assoc", &a.assoc)?;
    check_out_dir(&a.out, "--out", a.force, OutKind::Folder, Some(&a.filter.data))?;
    if let Some(d) = &a.rerun {
        check_rerun_dir(d)?;
    }
    let cfg = load_config(&a.filter)?;
    for m in &a.assoc {
        crate::assoc::build(m, &cfg.assoc)?;
    }
    if a.runs.is_some() {
        return super::montecarlo::cmd_compare_runs(&a, cfg);
    }
    let data = load_data(&a.filter)?;
    check_protocol(&cfg, &data)?;
    let sat = load_satellite(&a.satellite, &cfg.plot.satellite, &a.filter.data)?;
    let mask = canopy_mask(&sat.image, &cfg.canopy);
    // Every run folder and the comparison are committed together at the end, so a
    // failure of any method (or of the plots) leaves the whole folder as it was.
    let mut runs = Vec::new();
    let mut all = Outputs::new();
    let mut recordings = Vec::new();
    for m in &a.assoc {
        let mut recorder = match &a.rerun {
            Some(dir) => {
                let temp = dir
                    .parent()
                    .filter(|d| !d.as_os_str().is_empty())
                    .unwrap_or(Path::new("."));
                Some(open_recorder(&dir.join(format!("{m}.rrd")), temp, m)?)
            }
            None => None,
        };
        let mut r = run_replay(&data, &cfg, &a.filter, m, false, recorder.as_mut())?;
        if let Some(mask) = &mask {
            canopy::score_summary(&mut r.summary, &r.map, mask, &cfg.canopy);
        }
        if let Some(rec) = recorder {
            recordings.push(close_recorder(rec, &r)?);
        }
        if !a.filter.quiet && !a.filter.json {
            print_summary(&r, &cfg, None)?;
        }
        all.add_under(m, runio::outputs(&r, &cfg)?);
        runs.push(runio::SavedRun {
            name: r.summary.assoc.clone(),
            summary: r.summary,
            steps: r.steps,
            trajectory: r.trajectory,
            map: r.map,
            gps: r.gps_residuals,
        });
    }
    let rows = crate::analysis::compare::rows(&runs);
    all.add_json("comparison.json", &rows)?;
    all.add(
        "comparison.md",
        crate::analysis::compare::markdown(&rows).into_bytes(),
    );
    let opts = PlotOptions {
        budget_ms: a.filter.budget_ms,
        satellite: sat.image.clone(),
        ..PlotOptions::default()
    };
    for (name, bytes) in super::context::draw_plots(&runs, &opts)? {
        all.add(PathBuf::from("plots").join(name), bytes);
    }
    all.commit_replacing(&a.out)?;
    let mut written = Vec::new();
    for c in recordings {
        written.push(commit_recording(c)?);
    }
    if a.filter.json {
        super::context::print_file(&a.out.join("comparison.json"))?;
    } else if !a.filter.quiet {
        outln!("{}", crate::analysis::compare::markdown(&rows));
        outln!(
            "comparison, plots and the run folders {} written to {}",
            a.assoc.join(", "),
            a.out.display()
        );
        for (path, bytes) in &written {
            print_recording(path, *bytes)?;
        }
    }
    if a.smooth {
        let mut smoothed = Vec::new();
        for m in &a.assoc {
            smoothed.push(super::smooth::smooth_written_run(&a.out.join(m), &a.filter.data)?);
        }
        let md = super::smooth::smoothed_markdown(&smoothed);
        let residuals: Vec<_> = smoothed.iter().map(|s| s.gps_residuals.clone()).collect();
        let mut o = Outputs::new();
        o.add("smoothed.md", md.clone().into_bytes());
        for (name, bytes) in crate::plot::smoothed_error(&runs, &residuals)? {
            o.add(PathBuf::from("plots").join(name), bytes);
        }
        o.commit(&a.out)?;
        if !a.filter.quiet && !a.filter.json {
            outln!("{md}");
            outln!(
                "smoothed runs, smoothed.md and plots/smoothed_error.png written to {}",
                a.out.display()
            );
        }
    }
    sat.print_note();
    Ok(Outcome::Success)
}
