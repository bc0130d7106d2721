//! `vpslam audit`: saved runs' per-step times against the budget, the slowest frames
//! re-timed.

use anyhow::{bail, Context, Result};

use super::args::AuditArgs;
use super::context::{write_stdout, RunContext};
use super::Outcome;
use crate::analysis::audit;
use crate::clock::MonotonicClock;
use crate::replay::{self, io as runio};

pub(super) fn cmd_audit(a: AuditArgs) -> Result<Outcome> {
    if !(a.budget_ms.is_finite() && a.budget_ms > 0.0) {
        bail!(
            "--budget-ms must be a positive number of milliseconds, found {}",
            a.budget_ms
        );
    }
    if a.retime == Some(0) {
        bail!("--retime must be at least 1 (the number of slowest frames to solve again)");
    }
    if a.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let spec = audit::AuditSpec {
        budget_ms: a.budget_ms,
        on: a.on,
        clock: a.clock,
        max_over: a.max_over,
        max_nodes: a.max_nodes,
        worst: a.worst,
    };
    // Everything is read and checked before anything is printed.
    let runs = super::folders::expand_runs(&a.runs)?;
    let mut inputs = Vec::new();
    for dir in &runs {
        let file = runio::read_steps_file(dir)?;
        let note = file.cpu_unavailable(dir);
        if a.clock == audit::AuditClock::Cpu {
            if let Some(n) = &note {
                bail!("--clock cpu: {n}");
            }
        }
        if a.max_nodes.is_some() && !file.has_work_columns {
            bail!(
                "--max-nodes: {} has no work counters (written before vpslam counted them): replay it again",
                dir.join(runio::STEPS).display()
            );
        }
        let context = match a.retime {
            Some(_) => Some(RunContext::load(dir, a.data.as_deref())?),
            None => None,
        };
        inputs.push((dir, file, note, context));
    }
    let clock = MonotonicClock::new();
    let mut reports = Vec::new();
    for (dir, file, note, context) in inputs {
        let mut r = audit::audit(&dir.display().to_string(), &file.rows, &spec, note);
        if let (Some(k), Some(ctx)) = (a.retime, context) {
            let by_cpu = a.clock == audit::AuditClock::Cpu;
            let t = |s: &replay::StepRow| {
                if by_cpu {
                    s.assoc_cpu_ms.unwrap_or(s.assoc_ms)
                } else {
                    s.assoc_ms
                }
            };
            let mut order: Vec<usize> = (0..file.rows.len()).collect();
            order.sort_by(|&x, &y| t(&file.rows[y]).total_cmp(&t(&file.rows[x])).then(x.cmp(&y)));
            order.truncate(k);
            let associator = crate::assoc::build(&ctx.summary.assoc, &ctx.cfg.assoc)?;
            let frames = replay::retime::capture(&ctx.data, &ctx.cfg, associator.as_ref(), &order, &clock)
                .with_context(|| format!("{}: rebuilding frames", dir.display()))?;
            let mut retimed = replay::retime::retime(
                associator.as_ref(),
                &frames,
                &file.rows,
                file.has_work_columns,
                a.repeat,
                &clock,
            )?;
            retimed.sort_by_key(|x| order.iter().position(|&i| i == x.frame));
            r.retimed = Some(retimed);
        }
        reports.push(r);
    }
    if a.json {
        super::context::write_json(&reports)?;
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
