//! The timing audit: per-step association (or whole-step) times against a budget, on wall
//! time (what a real-time system sees) or CPU time (what the method costs), with the
//! preempted steps beside them, and a gate on the deterministic work counters.

use serde::Serialize;

use crate::eval::stats::TimeStats;
use crate::replay::retime::Retimed;
use crate::replay::StepRow;

/// Which time of a step the audit checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum, Default)]
#[serde(rename_all = "lowercase")]
pub enum AuditOn {
    /// The association call only (local region, grouping, compatibility tests, search).
    #[default]
    Assoc,
    /// The whole step (predictions since the last frame, association, update, new landmarks).
    Step,
}

/// Which clock the audit judges against the budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum, Default)]
#[serde(rename_all = "lowercase")]
pub enum AuditClock {
    /// Wall time: what a real-time system sees (the method and the machine).
    #[default]
    Wall,
    /// The thread's CPU time: what the method costs (the machine's interruptions left out).
    Cpu,
}

/// A step that took long.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SlowStep {
    /// 0-based laser-frame index.
    pub index: usize,
    /// Time of the frame in the log (s).
    pub time: f64,
    /// Duration (ms) on the audited clock.
    pub ms: f64,
    /// Wall time (ms) of the audited part (association or step).
    pub wall_ms: f64,
    /// CPU time (ms), where measured.
    pub cpu_ms: Option<f64>,
    /// Involuntary context switches during it, where measured.
    pub ctx_switches: Option<u64>,
    /// Switched out or waited (see [`crate::clock::Span::preempted`]), where measured.
    pub preempted: Option<bool>,
    /// Interpretation-tree nodes tested in the frame's association.
    pub nodes: u64,
}

/// What the audit is asked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AuditSpec {
    pub budget_ms: f64,
    pub on: AuditOn,
    pub clock: AuditClock,
    /// A run passes with at most this many steps over budget.
    pub max_over: usize,
    /// A run fails when a step tests more interpretation-tree nodes than this.
    pub max_nodes: Option<u64>,
    /// How many of the slowest steps to list.
    pub worst: usize,
}

impl Default for AuditSpec {
    fn default() -> Self {
        AuditSpec {
            budget_ms: 214.0,
            on: AuditOn::Assoc,
            clock: AuditClock::Wall,
            max_over: 0,
            max_nodes: None,
            worst: 5,
        }
    }
}

/// A compressed-EKF run's step times, local steps and global updates apart.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompressedSteps {
    pub local_steps: usize,
    pub global_updates: usize,
    pub local_step_ms: TimeStats,
    pub global_step_ms: TimeStats,
    pub local_step_cpu_ms: Option<TimeStats>,
    pub global_step_cpu_ms: Option<TimeStats>,
}

impl CompressedSteps {
    /// `None` when no step had a global update (a full-EKF run).
    fn of(steps: &[StepRow], has_cpu: bool) -> Option<CompressedSteps> {
        let global_updates = steps.iter().filter(|s| s.global_update).count();
        if global_updates == 0 {
            return None;
        }
        let stats = |global: bool, f: fn(&StepRow) -> f64| {
            TimeStats::of(
                &steps
                    .iter()
                    .filter(|s| s.global_update == global)
                    .map(f)
                    .collect::<Vec<_>>(),
            )
        };
        let cpu = |global: bool| {
            has_cpu
                .then(|| {
                    steps
                        .iter()
                        .filter(|s| s.global_update == global)
                        .map(|s| s.step_cpu_ms)
                        .collect::<Option<Vec<f64>>>()
                })
                .flatten()
                .map(|v| TimeStats::of(&v))
        };
        Some(CompressedSteps {
            local_steps: steps.len() - global_updates,
            global_updates,
            local_step_ms: stats(false, |s| s.step_ms),
            global_step_ms: stats(true, |s| s.step_ms),
            local_step_cpu_ms: cpu(false),
            global_step_cpu_ms: cpu(true),
        })
    }
}

/// The audit of one run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AuditReport {
    pub run: String,
    pub steps: usize,
    pub budget_ms: f64,
    pub on: AuditOn,
    pub clock: AuditClock,
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    /// CPU times, `null` where the run has none (`cpu_note` says why).
    pub assoc_cpu_ms: Option<TimeStats>,
    pub step_cpu_ms: Option<TimeStats>,
    /// Why the run has no CPU times, when it has none.
    pub cpu_note: Option<String>,
    /// With the compressed EKF (steps with a global update in steps.csv): the step times
    /// of the local steps and of those with a global update, apart (wall; CPU where
    /// measured). `null` for the full EKF.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compressed: Option<CompressedSteps>,
    /// Steps whose audited time (part and clock) exceeded the budget.
    pub over_budget: usize,
    /// `over_budget / steps`.
    pub over_budget_share: f64,
    /// Steps over budget on wall time, and on CPU time (where measured), for the audited part.
    pub over_budget_wall: usize,
    pub over_budget_cpu: Option<usize>,
    /// Of the audited parts, those preempted (where measured).
    pub preempted: Option<usize>,
    /// Of the steps over budget on wall time, those preempted.
    pub over_budget_preempted: Option<usize>,
    /// The most interpretation-tree nodes tested in one step, and where.
    pub max_nodes: u64,
    pub max_nodes_index: Option<usize>,
    /// Steps over `--max-nodes` (0 without the gate).
    pub over_nodes: usize,
    /// The slowest steps on the audited clock, slowest first.
    pub worst: Vec<SlowStep>,
    /// Whether the run passes: at most `max_over` steps over budget, none over the node gate.
    pub pass: bool,
    /// One line: PASS, or where the failure lies (the method or the machine).
    pub verdict: String,
    /// The slowest frames solved again (`--retime`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retimed: Option<Vec<Retimed>>,
}

/// Audits `steps` of run `run`. `cpu_note` is why the run has no CPU times (then the CPU
/// columns are ignored and a CPU audit is refused by the caller).
pub fn audit(run: &str, steps: &[StepRow], spec: &AuditSpec, cpu_note: Option<String>) -> AuditReport {
    let has_cpu = cpu_note.is_none();
    let part = |s: &StepRow| -> (f64, Option<f64>, Option<u64>, Option<bool>) {
        match spec.on {
            AuditOn::Assoc => (
                s.assoc_ms,
                s.assoc_cpu_ms,
                s.assoc_ctx_switches,
                s.assoc_preempted,
            ),
            AuditOn::Step => (s.step_ms, s.step_cpu_ms, s.ctx_switches, s.preempted),
        }
    };
    let wall: Vec<f64> = steps.iter().map(|s| part(s).0).collect();
    let cpu: Option<Vec<f64>> = if has_cpu {
        steps.iter().map(|s| part(s).1).collect()
    } else {
        None
    };
    let audited: &[f64] = match (spec.clock, &cpu) {
        (AuditClock::Cpu, Some(c)) => c,
        _ => &wall,
    };
    let over = |v: &[f64]| v.iter().filter(|t| **t > spec.budget_ms).count();
    let over_budget = over(audited);
    let over_budget_wall = over(&wall);
    let over_budget_cpu = cpu.as_deref().map(over);
    let flags: Option<Vec<bool>> = has_cpu.then(|| steps.iter().map(|s| part(s).3 == Some(true)).collect());
    let preempted = flags.as_ref().map(|f| f.iter().filter(|p| **p).count());
    let over_budget_preempted = flags.as_ref().map(|f| {
        wall.iter()
            .zip(f)
            .filter(|(w, p)| **w > spec.budget_ms && **p)
            .count()
    });

    let mut order: Vec<usize> = (0..steps.len()).collect();
    order.sort_by(|&a, &b| audited[b].total_cmp(&audited[a]).then(a.cmp(&b)));
    let worst = order
        .into_iter()
        .take(spec.worst)
        .map(|i| {
            let (w, c, sw, p) = part(&steps[i]);
            SlowStep {
                index: i,
                time: steps[i].time,
                ms: audited[i],
                wall_ms: w,
                cpu_ms: c.filter(|_| has_cpu),
                ctx_switches: sw.filter(|_| has_cpu),
                preempted: p.filter(|_| has_cpu),
                nodes: steps[i].nodes,
            }
        })
        .collect();

    let (max_nodes_index, max_nodes) = steps
        .iter()
        .enumerate()
        .map(|(i, s)| (Some(i), s.nodes))
        .fold((None, 0), |best, cur| if cur.1 > best.1 { cur } else { best });
    let over_nodes = spec
        .max_nodes
        .map_or(0, |n| steps.iter().filter(|s| s.nodes > n).count());
    let time_pass = over_budget <= spec.max_over;
    let pass = time_pass && over_nodes == 0;
    let verdict = verdict(
        spec,
        over_budget,
        over_budget_cpu,
        over_budget_wall,
        over_budget_preempted,
        over_nodes,
        time_pass,
    );
    let cpu_stats = |f: fn(&StepRow) -> Option<f64>| -> Option<TimeStats> {
        has_cpu
            .then(|| steps.iter().map(f).collect::<Option<Vec<f64>>>())
            .flatten()
            .map(|v| TimeStats::of(&v))
    };
    AuditReport {
        run: run.to_string(),
        steps: steps.len(),
        budget_ms: spec.budget_ms,
        on: spec.on,
        clock: if has_cpu { spec.clock } else { AuditClock::Wall },
        assoc_ms: TimeStats::of(&steps.iter().map(|s| s.assoc_ms).collect::<Vec<_>>()),
        step_ms: TimeStats::of(&steps.iter().map(|s| s.step_ms).collect::<Vec<_>>()),
        assoc_cpu_ms: cpu_stats(|s| s.assoc_cpu_ms),
        step_cpu_ms: cpu_stats(|s| s.step_cpu_ms),
        compressed: CompressedSteps::of(steps, has_cpu),
        cpu_note,
        over_budget,
        over_budget_share: if steps.is_empty() {
            0.0
        } else {
            over_budget as f64 / steps.len() as f64
        },
        over_budget_wall,
        over_budget_cpu,
        preempted,
        over_budget_preempted,
        max_nodes,
        max_nodes_index,
        over_nodes,
        worst,
        pass,
        verdict,
        retimed: None,
    }
}

fn verdict(
    spec: &AuditSpec,
    over: usize,
    over_cpu: Option<usize>,
    over_wall: usize,
    over_wall_preempted: Option<usize>,
    over_nodes: usize,
    time_pass: bool,
) -> String {
    let mut parts = Vec::new();
    if !time_pass {
        let clock = match spec.clock {
            AuditClock::Wall => "wall",
            AuditClock::Cpu => "CPU",
        };
        parts.push(match (spec.clock, over_cpu) {
            (_, None) => format!(
                "FAIL on wall time: {over} steps over {} ms (no CPU times to tell the method from the machine)",
                spec.budget_ms
            ),
            (AuditClock::Wall, Some(c)) if c <= spec.max_over => format!(
                "FAIL on wall time only (the machine): {over} steps over {} ms on the wall clock, {c} on CPU time; {} of the {over_wall} were preempted",
                spec.budget_ms,
                over_wall_preempted.unwrap_or(0)
            ),
            (_, Some(c)) => format!(
                "FAIL on CPU time (the method): {c} steps over {} ms on CPU time ({over} on the audited {clock} clock)",
                spec.budget_ms
            ),
        });
    }
    if over_nodes > 0 {
        parts.push(format!(
            "FAIL on work: {over_nodes} steps test more than {} interpretation-tree nodes",
            spec.max_nodes.unwrap_or(0)
        ));
    }
    if parts.is_empty() {
        "PASS".to_string()
    } else {
        parts.join("; ")
    }
}

impl std::fmt::Display for AuditReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let row = |f: &mut std::fmt::Formatter<'_>, name: &str, s: &TimeStats| {
            writeln!(
                f,
                "  {name:<10} mean {:>9.4}  p50 {:>9.4}  p95 {:>9.4}  p99 {:>9.4}  max {:>9.4}  total {:>10.1} ms",
                s.mean, s.p50, s.p95, s.p99, s.max, s.total
            )
        };
        // A wall-time row and, when measured, its CPU-time row.
        let rows =
            |f: &mut std::fmt::Formatter<'_>, name: &str, wall: &TimeStats, cpu: Option<&TimeStats>| {
                row(f, name, wall)?;
                cpu.map_or(Ok(()), |c| row(f, &format!("{name} cpu"), c))
            };
        writeln!(
            f,
            "{}: {} steps, budget {} ms",
            self.run, self.steps, self.budget_ms
        )?;
        rows(f, "assoc", &self.assoc_ms, self.assoc_cpu_ms.as_ref())?;
        rows(f, "step", &self.step_ms, self.step_cpu_ms.as_ref())?;
        if let Some(note) = &self.cpu_note {
            writeln!(f, "  no CPU times: {note}")?;
        }
        if let Some(c) = &self.compressed {
            writeln!(
                f,
                "  compressed EKF: {} local steps, {} with a global update (the whole map brought up to date, inside the step):",
                c.local_steps, c.global_updates
            )?;
            rows(f, "local", &c.local_step_ms, c.local_step_cpu_ms.as_ref())?;
            rows(f, "global", &c.global_step_ms, c.global_step_cpu_ms.as_ref())?;
        }
        let on = match self.on {
            AuditOn::Assoc => "association",
            AuditOn::Step => "step",
        };
        let clock = match self.clock {
            AuditClock::Wall => "wall",
            AuditClock::Cpu => "CPU",
        };
        write!(
            f,
            "  over budget ({on} {clock} time): {} of {} steps ({:.3}%)",
            self.over_budget,
            self.steps,
            100.0 * self.over_budget_share
        )?;
        if let Some(c) = self.over_budget_cpu {
            write!(f, "; wall {}, CPU {c}", self.over_budget_wall)?;
        }
        writeln!(f)?;
        if let Some(p) = self.preempted {
            writeln!(f, "  preempted ({on}): {p} of {} steps", self.steps)?;
        }
        writeln!(
            f,
            "  most nodes in one step: {}{}",
            self.max_nodes,
            self.max_nodes_index
                .map(|i| format!(" (#{i})"))
                .unwrap_or_default()
        )?;
        if !self.worst.is_empty() {
            writeln!(f, "  slowest ({on}, by {clock} time):")?;
            writeln!(
                f,
                "    {:>6} {:>10} {:>10} {:>10} {:>6} {:>9} {:>8}",
                "frame", "t (s)", "wall ms", "cpu ms", "ctxsw", "preempted", "nodes"
            )?;
            for w in &self.worst {
                let opt = |v: Option<String>| v.unwrap_or_else(|| "–".into());
                writeln!(
                    f,
                    "    {:>6} {:>10.2} {:>10.4} {:>10} {:>6} {:>9} {:>8}",
                    format!("#{}", w.index),
                    w.time,
                    w.wall_ms,
                    opt(w.cpu_ms.map(|c| format!("{c:.4}"))),
                    opt(w.ctx_switches.map(|c| c.to_string())),
                    opt(w.preempted.map(|p| if p { "yes" } else { "no" }.to_string())),
                    w.nodes
                )?;
            }
        }
        if let Some(rt) = &self.retimed {
            writeln!(f, "  re-timed (association solved again on the rebuilt frame):")?;
            writeln!(
                f,
                "    {:>6} {:>12} {:>12} {:>10} {:>10} {:>10} {:>8}",
                "frame", "recorded ms", "rec. cpu ms", "median ms", "min ms", "med. cpu", "rebuilt"
            )?;
            for r in rt {
                writeln!(
                    f,
                    "    {:>6} {:>12.4} {:>12} {:>10.4} {:>10.4} {:>10} {:>8}",
                    format!("#{}", r.frame),
                    r.recorded_ms,
                    r.recorded_cpu_ms.map_or("–".into(), |c| format!("{c:.4}")),
                    r.median_ms,
                    r.min_ms,
                    r.median_cpu_ms.map_or("–".into(), |c| format!("{c:.4}")),
                    if r.rebuilt_exactly { "exact" } else { "DIFFERS" }
                )?;
            }
        }
        writeln!(f, "  {}", self.verdict)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(time: f64, assoc_ms: f64, step_ms: f64) -> StepRow {
        StepRow {
            time,
            measurements: 3,
            map_features: 10,
            local_features: 5,
            groups: 1,
            matched: 2,
            new: 1,
            rejected: 0,
            assoc_ms,
            step_ms,
            assoc_cpu_ms: Some(assoc_ms),
            step_cpu_ms: Some(step_ms),
            assoc_ctx_switches: Some(0),
            ctx_switches: Some(0),
            assoc_preempted: Some(false),
            preempted: Some(false),
            search_stopped: false,
            divergence_alarm: false,
            global_update: false,
            gate_rejected: 0,
            gating_tests: 30,
            nodes: 2,
            tree_nodes: 4,
            cdt_transforms: 0,
            cdt_dim_sum: 0,
            cdt_dim_max: 0,
            update_k: 2,
            update_n: 10,
        }
    }

    fn spec(on: AuditOn, max_over: usize, worst: usize) -> AuditSpec {
        AuditSpec {
            on,
            max_over,
            worst,
            ..AuditSpec::default()
        }
    }

    #[test]
    fn counts_over_budget_and_gates() {
        let steps = vec![
            step(0.0, 1.0, 2.0),
            step(0.2, 300.0, 301.0),
            step(0.4, 100.0, 250.0),
            step(0.6, 214.0, 214.5),
        ];
        let r = audit("r", &steps, &spec(AuditOn::Assoc, 0, 2), None);
        assert_eq!(r.over_budget, 1, "exactly at the budget is inside it");
        assert!(!r.pass);
        assert_eq!(r.worst.iter().map(|w| w.index).collect::<Vec<_>>(), vec![1, 3]);
        assert!(audit("r", &steps, &spec(AuditOn::Assoc, 1, 2), None).pass);
        let s = audit("r", &steps, &spec(AuditOn::Step, 0, 3), None);
        assert_eq!(s.over_budget, 3);
        assert_eq!(s.worst[0].index, 1);
        assert!((s.over_budget_share - 0.75).abs() < 1e-12);
        assert!(r.to_string().contains("FAIL on CPU time (the method)"), "{r}");
    }

    #[test]
    fn a_preempted_step_fails_on_wall_time_only() {
        let mut steps = vec![step(0.0, 1.0, 2.0), step(0.2, 0.5, 1.0)];
        // Step 1: 250 ms on the wall clock, 0.4 ms of CPU, switched out twice.
        steps[1].assoc_ms = 250.0;
        steps[1].step_ms = 251.0;
        steps[1].assoc_ctx_switches = Some(2);
        steps[1].assoc_preempted = Some(true);
        let r = audit("r", &steps, &spec(AuditOn::Assoc, 0, 5), None);
        assert!(!r.pass);
        assert_eq!((r.over_budget_wall, r.over_budget_cpu), (1, Some(0)));
        assert_eq!(r.over_budget_preempted, Some(1));
        assert!(
            r.verdict.starts_with("FAIL on wall time only (the machine)"),
            "{}",
            r.verdict
        );
        assert_eq!(r.worst[0].preempted, Some(true));
        assert_eq!(r.worst[0].cpu_ms, Some(0.5));
        // Judged on CPU time the run passes.
        let cpu = AuditSpec {
            clock: AuditClock::Cpu,
            ..spec(AuditOn::Assoc, 0, 5)
        };
        let c = audit("r", &steps, &cpu, None);
        assert!(c.pass, "{c}");
        assert_eq!(c.over_budget, 0);
        assert_eq!(c.worst[0].index, 0, "slowest by CPU time");
    }

    #[test]
    fn without_cpu_times_the_audit_says_so() {
        let mut steps = vec![step(0.0, 300.0, 301.0)];
        steps[0].assoc_cpu_ms = None;
        let r = audit(
            "r",
            &steps,
            &spec(AuditOn::Assoc, 0, 5),
            Some("no CPU clock".into()),
        );
        assert!(r.assoc_cpu_ms.is_none() && r.over_budget_cpu.is_none());
        assert!(r.verdict.contains("no CPU times"), "{}", r.verdict);
        assert!(r.to_string().contains("no CPU times: no CPU clock"));
        assert_eq!(r.worst[0].cpu_ms, None);
    }

    #[test]
    fn node_gate() {
        let mut steps = vec![step(0.0, 1.0, 2.0), step(0.2, 1.0, 2.0)];
        steps[1].nodes = 5000;
        let g = AuditSpec {
            max_nodes: Some(1000),
            ..spec(AuditOn::Assoc, 0, 5)
        };
        let r = audit("r", &steps, &g, None);
        assert!(!r.pass);
        assert_eq!((r.over_nodes, r.max_nodes, r.max_nodes_index), (1, 5000, Some(1)));
        assert!(r.verdict.contains("FAIL on work"), "{}", r.verdict);
        assert!(audit("r", &steps, &spec(AuditOn::Assoc, 0, 5), None).pass);
    }

    #[test]
    fn empty_run_passes() {
        let r = audit("r", &[], &spec(AuditOn::Assoc, 0, 5), None);
        assert!(r.pass);
        assert_eq!(r.over_budget_share, 0.0);
    }

    #[test]
    fn compressed_runs_show_local_steps_and_global_updates_apart() {
        let mut steps: Vec<StepRow> = (0..10).map(|k| step(f64::from(k), 0.1, 1.0)).collect();
        for k in [3, 7] {
            steps[k].global_update = true;
            steps[k].step_ms = 50.0 + k as f64;
        }
        let r = audit("r", &steps, &spec(AuditOn::Step, 0, 2), None);
        let c = r.compressed.as_ref().expect("a compressed run");
        assert_eq!((c.local_steps, c.global_updates), (8, 2));
        assert_eq!(c.local_step_ms.max, 1.0);
        assert_eq!(c.global_step_ms.max, 57.0);
        let text = r.to_string();
        assert!(text.contains("8 local steps, 2 with a global update"), "{text}");
        let full = audit("r", &steps[..3], &spec(AuditOn::Step, 0, 2), None);
        assert!(full.compressed.is_none() && !full.to_string().contains("compressed"));
    }
}
