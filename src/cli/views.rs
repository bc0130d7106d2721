//! `vpslam frame` (one laser frame of a saved run, drawn and explained) and `vpslam
//! animate` (saved runs as a GIF).

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::args::{AnimateArgs, FrameArgs};
use super::context::{load_satellite, write_stdout, RunContext};
use super::Outcome;
use crate::assoc::explain::{self, Explanation};
use crate::assoc::problem::{self, Problem};
use crate::assoc::{AssocConfig, Association, Decision};
use crate::clock::MonotonicClock;
use crate::config::Config;
use crate::output::Outputs;
use crate::plot::frame::{count, frame_figure, FrameInfo};
use crate::plot::style::display_name;
use crate::replay::{self, io as runio, DecisionKind, DecisionRow, StepRow};

/// The picture files of `--out F.png` (or `F.svg`): the folder and the two names.
fn picture_paths(out: &Option<PathBuf>, frame: usize) -> Result<(PathBuf, String, String)> {
    let p = out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("frame_{frame}.png")));
    let ext = p
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("png" | "svg")) {
        bail!(
            "--out {}: expected a file name ending in .png or .svg (both are written)",
            p.display()
        );
    }
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .with_context(|| format!("--out {}: no file name", p.display()))?;
    let dir = p
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok((dir, format!("{stem}.png"), format!("{stem}.svg")))
}

/// Checks that run folder `dir` holds `files` (one line naming the first missing one).
fn require(dir: &Path, files: &[&str]) -> Result<()> {
    if !dir.is_dir() {
        bail!("{}: no such run folder", dir.display());
    }
    for f in files {
        let p = dir.join(f);
        if !p.is_file() {
            bail!(
                "{}: no such file: is {} a run folder written by `vpslam replay` (this version)?",
                p.display(),
                dir.display()
            );
        }
    }
    Ok(())
}

/// The run's configuration (`config.toml`, required).
fn run_config(dir: &Path) -> Result<Config> {
    let p = dir.join(runio::CONFIG);
    if !p.is_file() {
        bail!(
            "{}: no such file: the run folder lacks its configuration, which the frame view needs",
            p.display()
        );
    }
    Ok(Config::from_toml_file(&p)?)
}

/// What `--json` prints.
#[derive(Serialize)]
struct FrameReport<'a> {
    run: String,
    frame: usize,
    time: f64,
    /// `rebuilt` (replayed from the run's data) or `problems` (the dump's line).
    source: String,
    /// The association time the run recorded (ms).
    assoc_ms: f64,
    explanation: &'a Explanation,
}

/// How a frame's state was obtained.
struct Rebuilt {
    x: nalgebra::DVector<f64>,
    P: nalgebra::DMatrix<f64>,
    z: Vec<nalgebra::Vector2<f64>>,
    sensor: crate::model::RangeBearing,
    association: Association,
    ids: Option<Vec<u64>>,
    source: String,
}

/// The laser frame `--frame` names, or the first at or after `--time` (log seconds, as
/// `animate --from/--to` take them).
fn frame_index(a: &FrameArgs, steps: &[crate::replay::StepRow], dir: &std::path::Path) -> Result<usize> {
    match (a.frame, a.time) {
        (Some(f), _) => Ok(f),
        (None, Some(t)) => match steps.iter().position(|s| s.time >= t) {
            Some(f) => Ok(f),
            None => bail!(
                "--time {t}: the run's laser frames end at {} s ({})",
                steps.last().map_or(f64::NAN, |s| s.time),
                dir.join(runio::STEPS).display()
            ),
        },
        (None, None) => bail!("give --frame N or --time SECONDS"),
    }
}

pub(super) fn cmd_frame(a: FrameArgs) -> Result<Outcome> {
    let dir = &a.run;
    let write_pictures = !a.json || a.out.is_some();
    require(
        dir,
        &[runio::SUMMARY, runio::CONFIG, runio::STEPS, runio::DECISIONS],
    )?;
    let steps = runio::read_steps_file(dir)?;
    let frame = frame_index(&a, &steps.rows, dir)?;
    let (out_dir, png_name, svg_name) = picture_paths(&a.out, frame)?;
    let summary = runio::read_summary(dir)?;
    let cfg = run_config(dir)?;
    let rows: Vec<DecisionRow> = runio::read_decisions(dir)?
        .into_iter()
        .filter(|r| r.frame == frame)
        .collect();
    let n_frames = steps.rows.len();
    let Some(step) = steps.rows.get(frame) else {
        if n_frames == 0 {
            bail!(
                "--frame {}: {} holds no laser frame",
                frame,
                dir.join(runio::STEPS).display()
            );
        }
        bail!(
            "--frame {}: the run has {n_frames} laser frames (0…{}) in {}",
            frame,
            n_frames - 1,
            dir.join(runio::STEPS).display()
        );
    };
    if rows.len() != step.measurements {
        bail!(
            "{}: frame {} has {} rows, but steps.csv says {} measurements: the run folder is damaged",
            dir.join(runio::DECISIONS).display(),
            frame,
            rows.len(),
            step.measurements
        );
    }
    crate::assoc::build(&summary.assoc, &cfg.assoc)
        .with_context(|| format!("{}: the run's method", dir.join(runio::SUMMARY).display()))?;
    let data_dir = a
        .data
        .clone()
        .or_else(|| summary.data_dir.as_ref().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("data/victoria-park"));
    let sat = load_satellite(&a.satellite, &cfg.plot.satellite, &data_dir)?;

    let state = match &a.problems {
        Some(file) => from_problems(
            file,
            dir,
            frame,
            &steps.rows,
            &cfg,
            &summary.assoc,
            steps.has_work_columns,
        )?,
        None => rebuild(dir, a.data.as_deref(), frame)?,
    };
    let problem = crate::assoc::Frame {
        x: state.x.as_view(),
        P: state.P.as_view(),
        z: &state.z,
        sensor: &state.sensor,
    };
    check_decisions(&state, &rows, dir, frame, cfg.assoc.time_limit_ms.is_some())?;
    let ex = explain::explain_answer(
        &problem,
        &summary.assoc,
        &cfg.assoc,
        &state.association,
        state.ids.as_deref(),
    )
    .with_context(|| format!("explaining frame {} of {}", frame, dir.display()))?;

    if write_pictures {
        let info = FrameInfo {
            label: display_name(&summary.assoc),
            frame,
            time: step.time,
            assoc_ms: Some(step.assoc_ms),
        };
        let fig = frame_figure(&ex, &info, sat.image.clone())?;
        let mut o = Outputs::new();
        o.add(&png_name, fig.png);
        o.add(&svg_name, fig.svg.into_bytes());
        o.commit(&out_dir)?;
    }
    if a.json {
        let report = FrameReport {
            run: dir.display().to_string(),
            frame,
            time: step.time,
            source: state.source.clone(),
            assoc_ms: step.assoc_ms,
            explanation: &ex,
        };
        super::context::write_json(&report)?;
    } else {
        write_stdout(format_args!(
            "{} frame {} (t = {:.3} s, {}): {}, {} matched, {} new, {} rejected; {}, {}, {}; written to {} and {}\n",
            summary.assoc,
            frame,
            step.time,
            state.source,
            count(ex.measurements.len(), "measurement"),
            ex.matched,
            ex.new,
            ex.rejected,
            count(ex.local_features, "local feature"),
            count(ex.groups.len(), "group"),
            count(ex.nodes as usize, "node"),
            out_dir.join(&png_name).display(),
            out_dir.join(&svg_name).display()
        ))?;
    }
    sat.print_note();
    Ok(Outcome::Success)
}

/// The frame rebuilt by replaying the run's data with its configuration and method.
fn rebuild(dir: &Path, data: Option<&Path>, frame: usize) -> Result<Rebuilt> {
    let ctx = RunContext::load(dir, data)?;
    let associator = crate::assoc::build(&ctx.summary.assoc, &ctx.cfg.assoc)?;
    let clock = MonotonicClock::new();
    let mut frames = replay::retime::capture(&ctx.data, &ctx.cfg, associator.as_ref(), &[frame], &clock)
        .with_context(|| format!("{}: rebuilding frame {frame}", dir.display()))?;
    let f = frames
        .pop()
        .with_context(|| format!("{}: frame {frame} was not rebuilt", dir.display()))?;
    let association = f
        .association
        .with_context(|| format!("{}: frame {frame} has no association", dir.display()))?;
    Ok(Rebuilt {
        x: f.x,
        P: f.P,
        z: f.z,
        sensor: f.sensor,
        association,
        ids: Some(f.landmark_ids),
        source: "rebuilt by replaying the run".into(),
    })
}

/// The frame's line of a `--dump-problems` file, checked against the run folder.
fn from_problems(
    file: &Path,
    dir: &Path,
    frame: usize,
    steps: &[StepRow],
    cfg: &Config,
    method: &str,
    has_update_n: bool,
) -> Result<Rebuilt> {
    let name = file.display();
    if steps[frame].measurements == 0 {
        bail!(
            "--problems {name}: frame {frame} has no measurements in range, so --dump-problems wrote no line for it: draw it without --problems"
        );
    }
    // One line per frame with measurements, in frame order.
    let line_no = steps[..frame].iter().filter(|s| s.measurements > 0).count() + 1;
    let f = std::fs::File::open(file).map_err(|e| anyhow::anyhow!("--problems {name}: cannot read: {e}"))?;
    let mut reader = std::io::BufReader::new(f);
    let mut buf = Vec::new();
    for k in 1..=line_no {
        buf.clear();
        let n = reader
            .read_until(b'\n', &mut buf)
            .map_err(|e| anyhow::anyhow!("--problems {name}:{k}: cannot read: {e}"))?;
        if n == 0 {
            bail!(
                "--problems {name}: has {} lines, but frame {frame} is line {line_no} (one line per frame with measurements): the file is of another run",
                k - 1
            );
        }
    }
    let text = std::str::from_utf8(&buf).map_err(|_| {
        anyhow::anyhow!("--problems {name}:{line_no}: not UTF-8 text (a problems file is JSON lines)")
    })?;
    let p = match problem::parse(text.trim_end(), &AssocConfig::default()) {
        Ok(Problem::State(p)) => p,
        Ok(Problem::Predictions(_)) => {
            bail!("--problems {name}:{line_no}: a predictions-form problem; --dump-problems writes the state form")
        }
        Err(e) => bail!("--problems {name}:{line_no}: {e}"),
    };
    let another = |what: String| {
        anyhow::anyhow!(
            "--problems {name}:{line_no}: {what}, so the file is not of the run in {}",
            dir.display()
        )
    };
    if p.cfg != cfg.assoc {
        return Err(another(format!(
            "its association configuration differs from {}",
            dir.join(runio::CONFIG).display()
        )));
    }
    let sensor = cfg.sensor_model();
    if p.sensor != sensor {
        return Err(another(format!(
            "its sensor (R, max_range) differs from {}",
            dir.join(runio::CONFIG).display()
        )));
    }
    let n = (p.x.len() - 3) / 2;
    if has_update_n && n != steps[frame].update_n {
        return Err(another(format!(
            "it holds {n} landmarks, but frame {frame} of the run had {}",
            steps[frame].update_n
        )));
    }
    // Landmark ids are assigned in creation order; while no landmark has been removed the
    // state holds them in that order.
    let created = steps[..frame].iter().map(|s| s.new).sum::<usize>();
    let ids = (created == n).then(|| (0..n as u64).collect());
    let association = crate::assoc::build(method, &p.cfg)?
        .associate(&p.frame())
        .with_context(|| format!("--problems {name}:{line_no}: associating"))?;
    Ok(Rebuilt {
        x: p.x,
        P: p.P,
        z: p.z,
        sensor: p.sensor,
        association,
        ids,
        source: format!("from {name} line {line_no}"),
    })
}

/// The frame's measurements and decisions must be the run's (`decisions.csv`).
fn check_decisions(
    state: &Rebuilt,
    rows: &[DecisionRow],
    dir: &Path,
    frame: usize,
    budget: bool,
) -> Result<()> {
    let file = dir.join(runio::DECISIONS);
    let what = if state.source.starts_with("from") {
        format!("the problems file ({}) is of another run", state.source)
    } else if budget {
        "the run had an association time limit (assoc.time_limit_ms), so its searches depended on the machine's speed and cannot be rebuilt exactly".to_string()
    } else {
        "the data folder, the configuration or vpslam changed since the run".to_string()
    };
    if rows.len() != state.z.len() {
        bail!(
            "frame {frame}: {} measurements, but {} lists {}: {what}",
            state.z.len(),
            file.display(),
            rows.len()
        );
    }
    for (i, (zi, row)) in state.z.iter().zip(rows).enumerate() {
        if zi.x != row.range || zi.y != row.bearing {
            bail!(
                "frame {frame}, measurement {i}: ({}, {}) but {} has ({}, {}): {what}",
                zi.x,
                zi.y,
                file.display(),
                row.range,
                row.bearing
            );
        }
        let d = &state.association.decisions[i];
        let same = match d {
            Decision::Matched(j) => {
                row.decision == DecisionKind::Matched
                    && state
                        .ids
                        .as_ref()
                        .is_none_or(|ids| ids.get(*j).copied() == row.landmark)
            }
            // A measurement kept out of the filter as a candidate is rejected there.
            Decision::Rejected => matches!(row.decision, DecisionKind::Rejected | DecisionKind::Candidate),
            _ => row.decision == DecisionKind::of(d),
        };
        if !same {
            bail!(
                "frame {frame}, measurement {i}: {} here, {} in {}: {what}",
                describe(d, state.ids.as_deref()),
                match row.landmark {
                    Some(l) if row.decision == DecisionKind::Matched => format!("matched to landmark {l}"),
                    _ => row.decision.to_string(),
                },
                file.display()
            );
        }
    }
    Ok(())
}

fn describe(d: &Decision, ids: Option<&[u64]>) -> String {
    match (d, ids) {
        (Decision::Matched(j), Some(ids)) if *j < ids.len() => format!("matched to landmark {}", ids[*j]),
        (Decision::Matched(j), _) => format!("matched to feature {j}"),
        (d, _) => DecisionKind::of(d).to_string(),
    }
}

pub(super) fn cmd_animate(a: AnimateArgs) -> Result<Outcome> {
    use crate::plot::animate::{animate, AnimOptions, AnimRun};
    if !(a.every.is_finite() && a.every > 0.0) {
        bail!("--every must be a positive number of seconds, found {}", a.every);
    }
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 50.0) {
        bail!("--fps must lie in (0, 50] pictures per second, found {}", a.fps);
    }
    for (flag, v) in [("--from", a.from), ("--to", a.to)] {
        if v.is_some_and(|v| !v.is_finite()) {
            bail!("{flag} must be a number of seconds of log time");
        }
    }
    if let (Some(f), Some(t)) = (a.from, a.to) {
        if t < f {
            bail!("--to {t} is before --from {f}");
        }
    }
    if let Some(w) = a.width {
        if !(200..=4000).contains(&w) {
            bail!("--width must lie in 200…4000 px, found {w}");
        }
    }
    if a.layout == crate::plot::animate::Layout::Side && a.runs.len() > 1 {
        let w = a.width.unwrap_or(1620) as usize;
        if w / a.runs.len() < 240 {
            bail!(
                "{} runs side by side need at least 240 px each: raise --width (now {w}) or use --layout overlay",
                a.runs.len()
            );
        }
    }
    let ext = a
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if ext.as_deref() != Some("gif") {
        bail!("--out {}: expected a file name ending in .gif", a.out.display());
    }
    let name = a
        .out
        .file_name()
        .map(PathBuf::from)
        .with_context(|| format!("--out {}: no file name", a.out.display()))?;
    // Every run is read and checked before anything is drawn.
    let mut saved = Vec::new();
    let mut decisions = Vec::new();
    let mut landmarks = Vec::new();
    for dir in &a.runs {
        require(
            dir,
            &[
                runio::SUMMARY,
                runio::STEPS,
                runio::DECISIONS,
                runio::TRAJECTORY,
                runio::MAP,
                runio::GPS,
            ],
        )?;
        let r = runio::read_run(dir)?;
        decisions.push(runio::read_decisions(dir)?);
        landmarks.push(runio::read_landmarks(dir)?);
        saved.push(r);
    }
    let first = &a.runs[0];
    let cfg = match &a.config {
        Some(p) => Config::from_toml_file(p)?,
        None if first.join(runio::CONFIG).is_file() => run_config(first)?,
        None => Config::default(),
    };
    let data_dir = a
        .data
        .clone()
        .or_else(|| saved[0].summary.data_dir.as_ref().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("data/victoria-park"));
    let sat = load_satellite(&a.satellite, &cfg.plot.satellite, &data_dir)?;
    let styles = crate::plot::run_styles(&saved);
    let mut runs = Vec::new();
    for (k, (r, st)) in saved.iter().zip(&styles).enumerate() {
        runs.push(
            AnimRun::from_rows(
                st.label.clone(),
                st.color,
                &r.steps,
                &decisions[k],
                &r.trajectory,
                &r.map,
                landmarks[k].as_deref(),
                &r.gps,
            )
            .map_err(|e| anyhow::anyhow!("{}: {e}", a.runs[k].display()))?,
        );
    }
    let opts = AnimOptions {
        every_s: a.every,
        fps: a.fps,
        layout: a.layout,
        from: a.from,
        to: a.to,
        width: a.width,
        satellite: sat.image.clone(),
    };
    let anim = animate(&runs, &opts)?;
    let size = anim.gif.len();
    let mut o = Outputs::new();
    o.add(&name, anim.gif);
    let parent = a
        .out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    o.commit(parent)?;
    write_stdout(format_args!(
        "{}: {} pictures (log time {:.1}–{:.1} s, every {} s, {} per second), {}×{} px, {:.2} MB\n",
        a.out.display(),
        anim.frames,
        anim.first,
        anim.last,
        a.every,
        a.fps,
        anim.width,
        anim.height,
        size as f64 / 1e6
    ))?;
    sat.print_note();
    Ok(Outcome::Success)
}
