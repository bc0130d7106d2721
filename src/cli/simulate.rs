//! `vpslam simulate`: the Monte Carlo study of the paper's Section 4.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::args::SimulateArgs;
use super::Outcome;
use crate::assoc::AssocConfig;
use crate::clock::MonotonicClock;
use crate::config::line_col;
use crate::landmarks::LandmarkConfig;
use crate::output::Outputs;
use crate::sim::montecarlo::{monte_carlo, Progress, StudyConfig};
use crate::sim::report::{tables_markdown, StudyReport};
use crate::sim::run::EvalConfig;
use crate::sim::{SimConfig, SimMap};

/// The `--config` file of `simulate`; a study writes the one it ran with as its
/// `config.toml`, which `--config` reads back.
#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct SimulateFile {
    pub sim: SimConfig,
    pub assoc: AssocConfig,
    pub eval: EvalConfig,
    pub landmarks: LandmarkConfig,
    pub ekf: crate::ekf::compressed::EkfConfig,
    pub divergence: crate::slam::divergence::DivergenceConfig,
}

impl SimulateFile {
    /// Checks the tables after the command line's overrides, and that every method in
    /// `methods` builds with them; errors name the field or the method.
    pub(super) fn check(&self, methods: &[String]) -> Result<()> {
        if let Err((field, message)) = self.landmarks.check() {
            bail!("landmarks.{field}: {message}");
        }
        if let Err((field, message)) = self.assoc.check() {
            bail!("assoc.{field}: {message}");
        }
        if let Err((field, message)) = self.ekf.check() {
            bail!("{field}: {message}");
        }
        if let Err((field, message)) = self.divergence.check() {
            bail!("{field}: {message}");
        }
        self.sim.validate()?;
        if let Err((field, message)) = self.eval.check() {
            bail!("eval.{field}: {message}");
        }
        for m in methods {
            crate::assoc::build(m, &self.assoc)?;
        }
        Ok(())
    }
}

pub(super) fn load_file(path: &Path) -> Result<SimulateFile> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).with_context(|| format!("{file}: cannot read"))?;
    toml::from_str(&text).map_err(|e| {
        let (line, col) = e.span().map(|s| line_col(&text, s.start)).unwrap_or((1, 1));
        anyhow::anyhow!("{file}:{line}:{col}: {}", e.message())
    })
}

/// Resolves `--map`.
pub fn load_map(name: &str, maps_dir: &Path) -> Result<SimMap> {
    let from_mat = |p: &Path, label: &str| -> Result<SimMap> {
        let (lm, wp) = crate::data::maps::read_map_mat(p)?;
        Ok(SimMap::from_arrays(label, &lm, &wp)?)
    };
    match name {
        "embedded" => Ok(SimMap::embedded()),
        "webmap" | "densemap" => {
            let stem = format!("example_{name}");
            let mat = maps_dir.join(format!("{stem}.mat"));
            if mat.is_file() {
                return from_mat(&mat, name);
            }
            if maps_dir.join(format!("{stem}_landmarks.csv")).is_file() {
                let mut m = SimMap::load_bailey(maps_dir, &stem)?;
                m.name = name.to_string();
                return Ok(m);
            }
            bail!(
                "map {name}: {} not found: run {} (or pass --maps-dir DIR)",
                mat.display(),
                crate::data::fetch_hint("--maps")
            )
        }
        file => {
            let p = Path::new(file);
            if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("mat")) {
                let label = p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                return from_mat(p, &label);
            }
            let lm = PathBuf::from(format!("{file}_landmarks.csv"));
            let wp = PathBuf::from(format!("{file}_waypoints.csv"));
            if lm.is_file() && wp.is_file() {
                let label = p
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                return Ok(SimMap::from_csv_files(label, lm, wp)?);
            }
            bail!(
                "unknown map `{file}`: expected embedded, webmap, densemap, a .mat file with `lm` and `wp`, or PREFIX with PREFIX_landmarks.csv and PREFIX_waypoints.csv"
            )
        }
    }
}

pub fn cmd_simulate(mut a: SimulateArgs) -> Result<Outcome> {
    a.assoc = super::context::method_names("--assoc", &a.assoc)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("sim-{}", a.map.replace(['/', '\\'], "_"))));
    super::folders::check_out_dir(&out, "--out", a.force, super::folders::OutKind::Folder, None)?;
    let mut file = match &a.config {
        Some(p) => load_file(p)?,
        None => SimulateFile::default(),
    };
    if let Some(c) = a.clutter {
        file.sim.clutter_mean = c;
    }
    if let Some(p) = a.detection_probability {
        file.sim.detection_probability = p;
    }
    if a.no_jc {
        file.eval.jc_models.clear();
    }
    if a.check_health {
        file.eval.check_health = true;
    }
    super::context::landmark_policy(&mut file.landmarks, a.tentative, a.landmarks)?;
    if let Some(mode) = a.ekf {
        file.ekf.mode = mode;
    }
    if let Some(c) = a.update_gate {
        file.assoc.update_gate = Some(c);
    }
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    file.check(&a.assoc)?;
    let map = load_map(&a.map, &a.maps_dir)?;
    let cfg = StudyConfig {
        sim: file.sim.clone(),
        eval: file.eval.clone(),
        runs: a.runs,
        seed: a.seed,
        threads: a.threads,
        landmarks: file.landmarks.clone(),
        ekf: file.ekf,
        divergence: file.divergence.clone(),
        ..StudyConfig::default()
    };
    let methods: Vec<(&str, AssocConfig)> =
        a.assoc.iter().map(|m| (m.as_str(), file.assoc.clone())).collect();
    let pb = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let pb = ProgressBar::new((a.runs * methods.len()) as u64);
        if let Ok(style) =
            ProgressStyle::with_template("simulate [{bar:40}] {pos}/{len} runs {elapsed_precise} ETA {eta}")
        {
            pb.set_style(style.progress_chars("=> "));
        }
        pb
    });
    let progress = |p: &Progress<'_>| {
        if let Some(pb) = &pb {
            pb.set_position(p.done as u64);
        }
    };
    let clock = MonotonicClock::new();
    let result = monte_carlo(&map, &cfg, &methods, &clock, &progress)?;
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }

    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let mut o = Outputs::new();
    o.add_json("summary.json", &StudyReport::of(&result))?;
    o.add("tables.md", tables_markdown(&result, &command).into_bytes());
    o.add("runs.csv", result.runs_csv()?.into_bytes());
    o.add("steps.csv", result.steps_csv()?.into_bytes());
    o.add(
        "config.toml",
        config_record(&file, &cfg, &a, &command)?.into_bytes(),
    );
    for (name, bytes) in crate::plot::sim::study(&result)? {
        o.add(PathBuf::from("plots").join(name), bytes);
    }
    o.commit_replacing(&out)?;
    if a.json {
        super::context::print_file(&out.join("summary.json"))?;
    } else if !a.quiet {
        println!("{}", tables_markdown(&result, &command));
        println!("written to {}", out.display());
    }
    Ok(Outcome::Success)
}

/// The study's `config.toml`: every table it ran with (the command line's overrides
/// applied, the methods' `[assoc]` among them), readable back with `--config`; the study's
/// own settings, which are the command line's, in the header.
fn config_record(file: &SimulateFile, cfg: &StudyConfig, a: &SimulateArgs, command: &str) -> Result<String> {
    let tables = toml::to_string_pretty(file).context("config.toml: cannot serialise the configuration")?;
    Ok(format!(
        "# {command}\n# map {}, methods {}, runs {}, seed {}, threads {}, example run {}: pass the\n# file back with `vpslam simulate --config` and these on the command line.\n\n{tables}",
        a.map,
        a.assoc.join(","),
        cfg.runs,
        cfg.seed,
        cfg.threads,
        cfg.example_run
    ))
}
