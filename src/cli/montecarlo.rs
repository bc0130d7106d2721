//! `vpslam compare --runs N`: Monte Carlo on the real log over perturbation seeds, and
//! `vpslam merge` of its shards.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{CompareArgs, MergeArgs};
use super::context::{check_protocol, load_data, write_stdout};
use super::folders::{parse_shard, PARTIAL};
use super::Outcome;
use crate::clock::MonotonicClock;
use crate::config::Config;
use crate::output::Outputs;
use crate::replay::montecarlo::{self, Partial, StudyConfig, StudyResult};

pub(super) fn cmd_compare_runs(a: &CompareArgs, cfg: Config) -> Result<Outcome> {
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    let study = StudyConfig {
        methods: a.assoc.clone(),
        runs: a.runs.unwrap_or(1),
        seed: cfg.perturb.seed,
        max_frames: a.filter.max_frames,
        period_ms: a.filter.budget_ms,
        config: cfg,
    };
    study.check().map_err(anyhow::Error::msg)?;
    if a.rerun.is_some() {
        bail!("--rerun records single replays: it cannot be combined with --runs");
    }
    let data = load_data(&a.filter)?;
    check_protocol(&study.config, &data)?;
    let (k, n) = shard.unwrap_or((1, 1));
    let total = study.jobs().len().div_ceil(n);
    let pb = (!a.filter.quiet && std::io::stderr().is_terminal()).then(|| {
        let pb = ProgressBar::new(total as u64);
        if let Ok(style) =
            ProgressStyle::with_template("compare [{bar:40}] {pos}/{len} replays {elapsed_precise} ETA {eta}")
        {
            pb.set_style(style.progress_chars("=> "));
        }
        pb
    });
    let progress = |done: usize, _total: usize| {
        if let Some(pb) = &pb {
            pb.set_position(done as u64);
        }
    };
    let clock = MonotonicClock::new();
    let partial = montecarlo::run_shard(&data, &study, (k, n), a.threads, &clock, &progress)?;
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    if shard.is_some() {
        let mut o = Outputs::new();
        o.add_json(PARTIAL, &partial)?;
        o.commit_replacing(&a.out)?;
        if !a.filter.quiet {
            outln!(
                "shard {k}/{n}: {} replays written to {} (combine the shards with `vpslam merge`)",
                partial.rows.len(),
                a.out.join(PARTIAL).display()
            );
        }
        return Ok(Outcome::Success);
    }
    let result =
        montecarlo::merge(vec![partial], &[a.out.display().to_string()]).map_err(anyhow::Error::msg)?;
    write_study(&result, &a.out, a.filter.quiet, a.filter.json)
}

/// `vpslam merge` of `compare --runs --shard` partial results.
pub(super) fn cmd_merge_runs(a: &MergeArgs) -> Result<Outcome> {
    let mut partials = Vec::new();
    let mut names = Vec::new();
    for dir in &a.shards {
        partials.push(read_partial(dir)?);
        names.push(dir.display().to_string());
    }
    let result = montecarlo::merge(partials, &names).map_err(anyhow::Error::msg)?;
    write_study(&result, &a.out, a.quiet, a.json)
}

fn read_partial(dir: &Path) -> Result<Partial> {
    let path = dir.join(PARTIAL);
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}:{}:{}: not a partial result: {e}",
            path.display(),
            e.line(),
            e.column()
        )
    })
}

fn write_study(r: &StudyResult, out: &Path, quiet: bool, json: bool) -> Result<Outcome> {
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let tables = montecarlo::tables_markdown(r, &command);
    let mut o = Outputs::new();
    o.add_json("summary.json", r)?;
    o.add("tables.md", tables.clone().into_bytes());
    let mut csv = csv::Writer::from_writer(Vec::new());
    for row in &r.rows {
        csv.serialize(row)?;
    }
    o.add("runs.csv", csv.into_inner().context("runs.csv")?);
    o.add(
        "config.toml",
        toml::to_string_pretty(&r.study.config)
            .unwrap_or_default()
            .into_bytes(),
    );
    for (name, bytes) in crate::plot::montecarlo::plots(r)? {
        o.add(PathBuf::from("plots").join(name), bytes);
    }
    o.commit_replacing(out)?;
    if json {
        super::context::print_file(&out.join("summary.json"))?;
    } else if !quiet {
        outln!("{tables}");
        outln!("written to {}", out.display());
    }
    Ok(Outcome::Success)
}
