//! `vpslam stress` and `vpslam merge`.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{MergeArgs, StressArgs};
use super::folders::{check_out_dir, parse_shard, OutKind, PARTIAL};
use super::Outcome;
use crate::clock::MonotonicClock;
use crate::output::Outputs;
use crate::sim::stress::{self, Axis, Partial, StressConfig, StressResult};
use crate::sim::stress_report::{points_csv, runs_csv, tables_markdown, StressReport};

fn write_final(r: &StressResult, command: &str, out: &Path, quiet: bool, json: bool) -> Result<()> {
    let mut o = Outputs::new();
    o.add_json("summary.json", &StressReport::of(r))?;
    let tables = tables_markdown(r, command);
    o.add("tables.md", tables.clone().into_bytes());
    o.add("points.csv", points_csv(r)?.into_bytes());
    o.add("runs.csv", runs_csv(r)?.into_bytes());
    o.add(
        "config.toml",
        toml::to_string_pretty(&r.fingerprint.config)
            .unwrap_or_default()
            .into_bytes(),
    );
    for (name, bytes) in crate::plot::stress::plots(r)? {
        o.add(PathBuf::from("plots").join(name), bytes);
    }
    o.commit_replacing(out)?;
    if json {
        super::context::print_file(&out.join("summary.json"))?;
    } else if !quiet {
        println!("{tables}");
        println!("written to {}", out.display());
    }
    Ok(())
}

pub fn cmd_stress(mut a: StressArgs) -> Result<Outcome> {
    a.assoc = super::context::method_names("--assoc", &a.assoc)?;
    let axes = a
        .axes
        .iter()
        .map(|s| Axis::parse(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    let mut file = match &a.config {
        Some(p) => super::simulate::load_file(p)?,
        None => super::simulate::SimulateFile::default(),
    };
    if let Some(p) = a.landmarks {
        file.landmarks = file.landmarks.with_policy(p);
    }
    if let Some(mode) = a.ekf {
        file.ekf.mode = mode;
    }
    file.check(&a.assoc)?;
    let cfg = StressConfig {
        axes,
        methods: a.assoc.clone(),
        assoc: file.assoc,
        sim: file.sim,
        landmarks: file.landmarks,
        ekf: file.ekf,
        divergence: file.divergence,
        runs: a.runs,
        seed: a.seed,
        budget_ms: a.budget_ms,
        point_timeout_s: a.point_timeout,
        cap_ms: a.cap_ms.unwrap_or(a.budget_ms),
        density_jitter: 6.0,
    };
    cfg.validate().map_err(anyhow::Error::msg)?;
    let map = super::simulate::load_map(&a.map, &a.maps_dir)?;
    // Every point's world is built (and checked) before the first run.
    for p in cfg.points() {
        cfg.at(&map, &p)?;
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("stress-{}", a.map.replace(['/', '\\'], "_"))));
    check_out_dir(&out, "--out", a.force, OutKind::Folder, None)?;
    let (k, n) = shard.unwrap_or((1, 1));
    let total = cfg.jobs().len().div_ceil(n);
    let pb = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let pb = ProgressBar::new(total as u64);
        if let Ok(style) =
            ProgressStyle::with_template("stress [{bar:40}] {pos}/{len} runs {elapsed_precise} ETA {eta}")
        {
            pb.set_style(style.progress_chars("=> "));
        }
        pb
    });
    let progress = |p: &stress::Progress| {
        if let Some(pb) = &pb {
            pb.set_position(p.done as u64);
        }
    };
    let clock = MonotonicClock::new();
    let partial = stress::run_shard(&map, &cfg, (k, n), a.threads, &clock, &progress)?;
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    if shard.is_some() {
        let mut o = Outputs::new();
        o.add_json(PARTIAL, &partial)?;
        o.commit_replacing(&out)?;
        if !a.quiet {
            println!(
                "shard {k}/{n}: {} runs written to {} (combine the shards with `vpslam merge`)",
                partial.runs.len(),
                out.join(PARTIAL).display()
            );
        }
        return Ok(Outcome::Success);
    }
    let result = stress::merge(vec![partial], &[out.display().to_string()]).map_err(anyhow::Error::msg)?;
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    write_final(&result, &command, &out, a.quiet, a.json)?;
    Ok(Outcome::Success)
}

pub fn cmd_merge(a: MergeArgs) -> Result<Outcome> {
    check_out_dir(&a.out, "--out", a.force, OutKind::Folder, None)?;
    let mut partials = Vec::new();
    let mut names = Vec::new();
    for dir in &a.shards {
        let path = dir.join(PARTIAL);
        if !path.is_file() {
            bail!(
                "{}: no such file: is {} the output folder of `vpslam stress --shard K/N`?",
                path.display(),
                dir.display()
            );
        }
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        if text.contains(crate::replay::montecarlo::PARTIAL_FORMAT) {
            return super::montecarlo::cmd_merge_runs(&a);
        }
        let p: Partial = serde_json::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}:{}:{}: not a partial result: {e}",
                path.display(),
                e.line(),
                e.column()
            )
        })?;
        partials.push(p);
        names.push(dir.display().to_string());
    }
    let result = stress::merge(partials, &names).map_err(anyhow::Error::msg)?;
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    write_final(&result, &command, &a.out, a.quiet, a.json)?;
    Ok(Outcome::Success)
}
