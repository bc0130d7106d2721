//! `vpslam associate`, `vpslam detect` and `vpslam inspect`: one frame's association, the
//! tree detector over raw scans, and what a data folder holds.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::args::{AssociateArgs, DetectArgs, InspectArgs, ProtocolArgs, SyntheticArgs};
use super::context::{data_is_a_file, write_stdout};
use super::Outcome;
use crate::clock::MonotonicClock;
use crate::data;
use crate::output::Outputs;

pub(super) fn cmd_associate(a: AssociateArgs) -> Result<Outcome> {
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
        super::context::write_json(&answers[0])?;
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
pub(super) fn cmd_detect(a: DetectArgs) -> Result<Outcome> {
    let mut frames = Vec::new();
    data::for_each_scan(&a.file, |scan, time, ranges| {
        let detections = crate::detect::detect(ranges).map_err(|source| data::DataError::Scan {
            file: a.file.clone(),
            scan,
            source,
        })?;
        frames.push(data::LaserFrame::new(time, detections));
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
            if !super::context::quiet() {
                eprintln!(
                    "{} scans, {n} detections written to {}",
                    frames.len(),
                    p.display()
                );
            }
        }
        None => super::context::write_data(format_args!("{text}"))?,
    }
    Ok(Outcome::Success)
}

pub(super) fn cmd_inspect(a: InspectArgs) -> Result<Outcome> {
    if a.data.is_file() {
        return Err(data_is_a_file(&a.data));
    }
    if !a.data.is_dir() {
        bail!(
            "data folder {} does not exist: run {} first, or pass --data DIR",
            a.data.display(),
            crate::data::fetch_hint("")
        );
    }
    if let Some(sub) = super::context::dataset_subfolder(&a.data) {
        bail!(
            "{}: holds no Victoria Park files, but its subfolder {} does: pass --data {}",
            a.data.display(),
            sub.display(),
            sub.display()
        );
    }
    let inv = data::inspect(&a.data)?;
    if a.json {
        super::context::write_json(&inv)?;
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

pub(super) fn cmd_protocol(a: ProtocolArgs) -> Result<Outcome> {
    use crate::eval::protocol::{preset, preset_toml, PRESET_NAMES};
    match &a.name {
        Some(name) => {
            let p = preset(name).ok_or_else(|| anyhow::anyhow!("unknown protocol {name}"))?;
            super::context::write_data(format_args!("{}", preset_toml(&p)))?;
        }
        None => {
            for name in PRESET_NAMES {
                if let Some(p) = preset(name) {
                    outln!("{name}: {}", p.source);
                }
            }
            outln!("\n`vpslam protocol NAME` prints one as configuration; `--protocol NAME` on replay and compare applies it.");
        }
    }
    Ok(Outcome::Success)
}

/// What `synthetic.json` records of a synthetic log.
#[derive(serde::Serialize)]
struct SyntheticSummary<'a> {
    base: String,
    options: &'a data::synthetic::SyntheticOptions,
    /// The vehicle geometry the truth was integrated with (`--config`'s `[vehicle]`).
    vehicle: crate::model::VictoriaPark,
    trees: usize,
    laser_frames: usize,
    frames_with_detections: usize,
    detections: usize,
    odometry: usize,
    gps: usize,
    version: &'static str,
}

/// `vpslam synthetic`: the real log's drive through a synthetic world, written as a
/// detections-format data folder with its truth ([`data::synthetic`]).
pub(super) fn cmd_synthetic(a: SyntheticArgs) -> Result<Outcome> {
    let base = super::context::load_data_dir(&a.data, a.format.as_deref())?;
    if a.out.is_file() {
        bail!("{}: is a file: --out names the folder to write", a.out.display());
    }
    if a.out.is_dir() {
        let same = std::fs::canonicalize(&a.out).ok() == std::fs::canonicalize(&a.data).ok();
        let foreign = std::fs::read_dir(&a.out)
            .with_context(|| format!("{}: cannot be read", a.out.display()))?
            .next()
            .is_some()
            && !a.out.join("synthetic.json").is_file();
        if same || foreign {
            bail!(
                "{}: already holds other files (not a folder `vpslam synthetic` wrote): name a new or empty folder",
                a.out.display()
            );
        }
    }
    let options = data::synthetic::SyntheticOptions {
        seed: a.seed,
        speed_noise: a.speed_noise,
        steering_noise_deg: a.steering_noise_deg,
        range_noise_m: a.range_noise_m,
        bearing_noise_deg: a.bearing_noise_deg,
        detection_probability: a.detection_probability,
        max_range_m: a.max_range_m,
        trees_per_ha: a.trees_per_ha,
        corridor_m: a.corridor_m,
        spacing_m: a.spacing_m,
        gps_noise_m: a.gps_noise_m,
        speed_scale: a.speed_scale,
        steering_bias_deg: a.steering_bias_deg,
        range_bias_m: a.range_bias_m,
        bearing_bias_deg: a.bearing_bias_deg,
        tree_range_sd_m: a.tree_range_sd_m,
        laser_delay_s: a.laser_delay_s,
    };
    let model = match &a.config {
        Some(path) => crate::config::Config::from_toml_file(path)?.vehicle,
        None => crate::model::VictoriaPark::default(),
    };
    let log = data::synthetic::generate(&base, &model, &options)
        .map_err(|e| anyhow::anyhow!("synthetic log: {e}"))?;
    let mut o = Outputs::new();
    o.add(
        "inputs.dat",
        data::synthetic::format_inputs(&log.odometry).into_bytes(),
    );
    o.add(
        "measurements.dat",
        data::detections::format_measurements(&log.laser).into_bytes(),
    );
    o.add("gps.dat", data::synthetic::format_gps(&log.gps).into_bytes());
    o.add_csv("truth.csv", &log.truth)?;
    o.add_csv("trees.csv", &log.trees)?;
    let detections = log.laser.iter().map(|f| f.detections.len()).sum();
    o.add_json(
        "synthetic.json",
        &SyntheticSummary {
            base: a.data.display().to_string(),
            options: &options,
            vehicle: model,
            trees: log.trees.len(),
            laser_frames: log.truth.len(),
            frames_with_detections: log.laser.len(),
            detections,
            odometry: log.odometry.len(),
            gps: log.gps.len(),
            version: env!("CARGO_PKG_VERSION"),
        },
    )?;
    o.commit_replacing(&a.out)?;
    if !super::context::quiet() {
        eprintln!(
            "{} trees; {detections} detections in {} of {} laser frames; {} odometry samples; {} GPS fixes (the true path{}) → {}",
            log.trees.len(),
            log.laser.len(),
            log.truth.len(),
            log.odometry.len(),
            log.gps.len(),
            if options.gps_noise_m > 0.0 { " with noise" } else { "" },
            a.out.display()
        );
    }
    Ok(Outcome::Success)
}
