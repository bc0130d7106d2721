//! The subcommands.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::*;
use super::Outcome;
use crate::clock::MonotonicClock;
use crate::config::Config;
use crate::data::{self, DataFormat, Dataset};
use crate::eval::audit;
use crate::output::Outputs;
use crate::replay::{self, io as runio, ReplayOptions, ReplayResult};

/// `print!` that returns write errors instead of panicking; a closed stdout
/// (`vpslam … | head`) is not an error: the reader wants no more output.
macro_rules! out {
    ($($arg:tt)*) => {
        write_stdout(format_args!($($arg)*))?
    };
}

/// [`out!`] with a line break.
macro_rules! outln {
    ($($arg:tt)*) => {
        write_stdout(format_args!("{}\n", format_args!($($arg)*)))?
    };
}

fn write_stdout(args: std::fmt::Arguments<'_>) -> Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_fmt(args) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}

pub fn dispatch(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Replay(a) => cmd_replay(a),
        Command::Compare(a) => cmd_compare(a),
        Command::Audit(a) => cmd_audit(a),
        Command::Plot(a) => cmd_plot(a),
        Command::Associate(a) => cmd_associate(a),
        Command::Detect(a) => cmd_detect(a),
        Command::Inspect(a) => cmd_inspect(a),
        Command::Simulate(a) => super::simulate::cmd_simulate(a),
    }
}

/// Loads and validates the configuration of `--config` (defaults without it).
fn load_config(f: &FilterArgs) -> Result<Config> {
    let mut cfg = match &f.config {
        Some(p) => Config::from_toml_file(p)?,
        None => Config::default(),
    };
    if f.tentative {
        cfg.landmarks.tentative = true;
    }
    if !(f.budget_ms.is_finite() && f.budget_ms > 0.0) {
        bail!(
            "--budget-ms must be a positive number of milliseconds, found {}",
            f.budget_ms
        );
    }
    Ok(cfg)
}

/// The error for a `--data` path that is a file rather than a folder.
fn data_is_a_file(path: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "{}: is a file, not a data folder: pass the folder holding it with --data",
        path.display()
    )
}

fn load_data(f: &FilterArgs) -> Result<Dataset> {
    if f.data.is_file() {
        return Err(data_is_a_file(&f.data));
    }
    if !f.data.is_dir() {
        bail!(
            "data folder {} does not exist: run `./data-fetch.sh` (or `./data-fetch.sh --from DIR` with a local copy) first, or pass --data DIR",
            f.data.display()
        );
    }
    let format = match f.format.as_deref() {
        None => None,
        Some("detections") => Some(DataFormat::Detections),
        Some("ascii") => Some(DataFormat::Ascii),
        Some("matlab") => Some(DataFormat::Matlab),
        Some(other) => bail!("unknown --format {other}"),
    };
    Ok(data::load(&f.data, format)?)
}

fn progress_bar(quiet: bool, label: &str) -> Option<ProgressBar> {
    if quiet || !std::io::stderr().is_terminal() {
        return None;
    }
    let pb = ProgressBar::new(0);
    let style =
        ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} frames {elapsed_precise} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(label.to_string());
    Some(pb)
}

/// Replays one method, returning the result (nothing written).
fn run_replay(data: &Dataset, cfg: &Config, f: &FilterArgs, assoc: &str, dump: bool) -> Result<ReplayResult> {
    let opts = ReplayOptions {
        assoc: assoc.to_string(),
        budget_ms: f.budget_ms,
        check_health: f.check_health,
        dump_problems: dump,
        max_frames: f.max_frames,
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
    let result = replay::replay(data, cfg, &opts, &clock, &mut tick);
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    result.with_context(|| format!("replay with {assoc}"))
}

/// One screen of summary for a finished replay.
fn print_summary(r: &ReplayResult, out: &Path) -> Result<()> {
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
        if s.landmarks_removed > 0 { format!(" ({} tentative removed)", s.landmarks_removed) } else { String::new() }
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
    outln!("  written to {}", out.display());
    Ok(())
}

fn cmd_replay(a: ReplayArgs) -> Result<Outcome> {
    let cfg = load_config(&a.filter)?;
    crate::assoc::build(&a.assoc, &cfg.assoc)?;
    let data = load_data(&a.filter)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&a.assoc));
    let r = run_replay(&data, &cfg, &a.filter, &a.assoc, a.dump_problems.is_some())?;
    runio::outputs(&r, &cfg)?.commit(&out)?;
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
    if !a.filter.quiet {
        print_summary(&r, &out)?;
    }
    Ok(Outcome::Success)
}

fn cmd_compare(a: CompareArgs) -> Result<Outcome> {
    let cfg = load_config(&a.filter)?;
    for m in &a.assoc {
        crate::assoc::build(m, &cfg.assoc)?;
    }
    let data = load_data(&a.filter)?;
    // Every run folder and the comparison are committed together at the end, so a
    // failure of any method (or of the plots) leaves the whole folder as it was.
    let mut runs = Vec::new();
    let mut all = Outputs::new();
    for m in &a.assoc {
        let r = run_replay(&data, &cfg, &a.filter, m, false)?;
        if !a.filter.quiet {
            print_summary(&r, &a.out.join(m))?;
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
    let rows = crate::eval::compare::rows(&runs);
    all.add_json("comparison.json", &rows)?;
    all.add(
        "comparison.md",
        crate::eval::compare::markdown(&rows).into_bytes(),
    );
    for (name, bytes) in crate::plot::all(&runs, a.filter.budget_ms)? {
        all.add(PathBuf::from("plots").join(name), bytes);
    }
    all.commit(&a.out)?;
    if !a.filter.quiet {
        outln!("{}", crate::eval::compare::markdown(&rows));
        outln!("comparison and plots written to {}", a.out.display());
    }
    Ok(Outcome::Success)
}

fn cmd_audit(a: AuditArgs) -> Result<Outcome> {
    if !(a.budget_ms.is_finite() && a.budget_ms > 0.0) {
        bail!(
            "--budget-ms must be a positive number of milliseconds, found {}",
            a.budget_ms
        );
    }
    let mut reports = Vec::new();
    for dir in &a.runs {
        let steps = runio::read_steps(dir)?;
        reports.push(audit::audit(
            &dir.display().to_string(),
            &steps,
            a.budget_ms,
            a.on,
            a.max_over,
            a.worst,
        ));
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            out!("{r}");
        }
    }
    Ok(if reports.iter().all(|r| r.pass) {
        Outcome::Success
    } else {
        Outcome::CheckFailed
    })
}

fn cmd_plot(a: PlotArgs) -> Result<Outcome> {
    let runs = a
        .runs
        .iter()
        .map(|d| runio::read_run(d))
        .collect::<Result<Vec<_>>>()?;
    let mut o = Outputs::new();
    for (name, bytes) in crate::plot::all(&runs, a.budget_ms)? {
        o.add(name, bytes);
    }
    o.commit(&a.out)?;
    outln!("plots written to {}", a.out.display());
    Ok(Outcome::Success)
}

fn cmd_associate(a: AssociateArgs) -> Result<Outcome> {
    use crate::assoc::problem;
    use crate::clock::Clock;
    let file = a.problem.display().to_string();
    let bytes = std::fs::read(&a.problem).with_context(|| format!("{file}: cannot read"))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let before = String::from_utf8_lossy(&e.as_bytes()[..valid]);
        let (line, column) = crate::config::line_col(&before, before.len());
        anyhow::anyhow!("{file}:{line}:{column}: not UTF-8 text (a problem file is JSON)")
    })?;
    let cfg = crate::assoc::AssocConfig::default();
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| (k + 1, l))
        .collect();
    if lines.is_empty() {
        bail!("{file}: empty problem file");
    }
    // One JSON document, or JSON lines (recognised by a first line that is a document by
    // itself); a document that is neither has its syntax error reported where it is.
    let docs: Vec<(usize, &str)> = match serde_json::from_str::<serde_json::Value>(&text) {
        Ok(_) => vec![(lines[0].0, text.as_str())],
        Err(e) if lines.len() > 1 && serde_json::from_str::<serde_json::Value>(lines[0].1).is_err() => {
            bail!(
                "{file}:{}:{}: invalid JSON: {}",
                e.line(),
                e.column(),
                json_message(&e)
            )
        }
        Err(_) => lines,
    };
    let clock = MonotonicClock::new();
    let mut answers = Vec::with_capacity(docs.len());
    for (line, doc) in docs {
        let p = problem::parse(doc, &cfg).map_err(|e| match &e {
            // Only a JSON line can be invalid JSON here: its column is the file's.
            problem::ProblemError::Json(j) if j.line() == 1 => {
                anyhow::anyhow!("{file}:{line}:{}: invalid JSON: {}", j.column(), json_message(j))
            }
            _ => anyhow::anyhow!("{file}:{line}: {e}"),
        })?;
        let solver = p
            .solver(&a.assoc)
            .map_err(|e| anyhow::anyhow!("{file}:{line}: {e}"))?;
        let mut times = Vec::with_capacity(a.repeat.max(1));
        let mut out = None;
        for _ in 0..a.repeat.max(1) {
            let t0 = clock.now();
            let o = solver.run().map_err(|e| anyhow::anyhow!("{file}:{line}: {e}"))?;
            times.push((clock.now() - t0).as_secs_f64() * 1e6);
            out = Some(o);
        }
        let mut o = out.ok_or_else(|| anyhow::anyhow!("{file}:{line}: nothing solved"))?;
        times.sort_by(f64::total_cmp);
        o.micros = Some(times[times.len() / 2]);
        answers.push(o);
    }
    if answers.len() == 1 && a.pretty {
        outln!("{}", serde_json::to_string_pretty(&answers[0])?);
    } else {
        for o in &answers {
            outln!("{}", serde_json::to_string(o)?);
        }
    }
    Ok(Outcome::Success)
}

/// serde_json's message without its trailing ` at line L column C`.
fn json_message(e: &serde_json::Error) -> String {
    let text = e.to_string();
    match text.rfind(" at line ") {
        Some(k) => text[..k].to_string(),
        None => text,
    }
}

/// Raw scans read by `data`, trees found by the pure detector, rows in the format of
/// `measurements.dat`.
fn cmd_detect(a: DetectArgs) -> Result<Outcome> {
    let mut frames = Vec::new();
    data::for_each_scan(&a.file, |scan, time, ranges| {
        let detections = crate::detect::detect(ranges).map_err(|source| data::DataError::Scan {
            file: a.file.clone(),
            scan,
            source,
        })?;
        frames.push(data::LaserFrame { time, detections });
        Ok(())
    })?;
    let text = data::detections::format_measurements(&frames);
    match &a.out {
        Some(p) => {
            let mut o = Outputs::new();
            let name = p
                .file_name()
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from("measurements.dat"));
            o.add(name, text.into_bytes());
            o.commit(
                p.parent()
                    .filter(|d| !d.as_os_str().is_empty())
                    .unwrap_or(Path::new(".")),
            )?;
            let n: usize = frames.iter().map(|f| f.detections.len()).sum();
            eprintln!(
                "{} scans, {n} detections written to {}",
                frames.len(),
                p.display()
            );
        }
        None => out!("{text}"),
    }
    Ok(Outcome::Success)
}

fn cmd_inspect(a: InspectArgs) -> Result<Outcome> {
    if a.data.is_file() {
        return Err(data_is_a_file(&a.data));
    }
    if !a.data.is_dir() {
        bail!(
            "data folder {} does not exist: run `./data-fetch.sh` first, or pass --data DIR",
            a.data.display()
        );
    }
    let inv = data::inspect(&a.data)?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&inv)?);
    } else {
        out!("{inv}");
    }
    // The inventory is printed either way; a file present that cannot be read, or no
    // complete set, is an input error (exit 2), so `inspect && replay` stops here.
    match inv.problem() {
        Some(problem) => bail!("{problem}"),
        None => Ok(Outcome::Success),
    }
}
