//! The timing audit: per-step association (or whole-step) times against a budget.

use serde::Serialize;

use super::stats::TimeStats;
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

/// A step that took long.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SlowStep {
    /// 0-based laser-frame index.
    pub index: usize,
    /// Time of the frame in the log (s).
    pub time: f64,
    /// Duration (ms) of the audited time.
    pub ms: f64,
}

/// The audit of one run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AuditReport {
    pub run: String,
    pub steps: usize,
    pub budget_ms: f64,
    pub on: AuditOn,
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    /// Steps whose audited time exceeded the budget.
    pub over_budget: usize,
    /// `over_budget / steps`.
    pub over_budget_share: f64,
    /// The slowest steps (audited time), slowest first.
    pub worst: Vec<SlowStep>,
    /// Whether the run passes: at most `max_over` steps over budget.
    pub pass: bool,
}

/// Audits `steps` of run `run` against `budget_ms`; the run passes with at most
/// `max_over` steps over budget.
pub fn audit(
    run: &str,
    steps: &[StepRow],
    budget_ms: f64,
    on: AuditOn,
    max_over: usize,
    worst_n: usize,
) -> AuditReport {
    let assoc: Vec<f64> = steps.iter().map(|s| s.assoc_ms).collect();
    let step: Vec<f64> = steps.iter().map(|s| s.step_ms).collect();
    let audited = match on {
        AuditOn::Assoc => &assoc,
        AuditOn::Step => &step,
    };
    let over_budget = audited.iter().filter(|t| **t > budget_ms).count();
    let mut order: Vec<usize> = (0..steps.len()).collect();
    order.sort_by(|&a, &b| audited[b].total_cmp(&audited[a]).then(a.cmp(&b)));
    let worst = order
        .into_iter()
        .take(worst_n)
        .map(|i| SlowStep {
            index: i,
            time: steps[i].time,
            ms: audited[i],
        })
        .collect();
    AuditReport {
        run: run.to_string(),
        steps: steps.len(),
        budget_ms,
        on,
        assoc_ms: TimeStats::of(&assoc),
        step_ms: TimeStats::of(&step),
        over_budget,
        over_budget_share: if steps.is_empty() {
            0.0
        } else {
            over_budget as f64 / steps.len() as f64
        },
        worst,
        pass: over_budget <= max_over,
    }
}

impl std::fmt::Display for AuditReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let row = |f: &mut std::fmt::Formatter<'_>, name: &str, s: &TimeStats| {
            writeln!(
                f,
                "  {name:<6} mean {:>9.4}  p50 {:>9.4}  p95 {:>9.4}  p99 {:>9.4}  max {:>9.4}  total {:>10.1} ms",
                s.mean, s.p50, s.p95, s.p99, s.max, s.total
            )
        };
        writeln!(
            f,
            "{}: {} steps, budget {} ms",
            self.run, self.steps, self.budget_ms
        )?;
        row(f, "assoc", &self.assoc_ms)?;
        row(f, "step", &self.step_ms)?;
        let on = match self.on {
            AuditOn::Assoc => "association",
            AuditOn::Step => "step",
        };
        writeln!(
            f,
            "  over budget ({on} time): {} of {} steps ({:.3}%)",
            self.over_budget,
            self.steps,
            100.0 * self.over_budget_share
        )?;
        if !self.worst.is_empty() {
            write!(f, "  slowest:")?;
            for w in &self.worst {
                write!(f, " #{} (t = {:.2} s) {:.3} ms;", w.index, w.time, w.ms)?;
            }
            writeln!(f)?;
        }
        writeln!(f, "  {}", if self.pass { "PASS" } else { "FAIL" })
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
        let r = audit("r", &steps, 214.0, AuditOn::Assoc, 0, 2);
        assert_eq!(r.over_budget, 1, "exactly at the budget is inside it");
        assert!(!r.pass);
        assert_eq!(r.worst.iter().map(|w| w.index).collect::<Vec<_>>(), vec![1, 3]);
        assert!(audit("r", &steps, 214.0, AuditOn::Assoc, 1, 2).pass);
        let s = audit("r", &steps, 214.0, AuditOn::Step, 0, 3);
        assert_eq!(s.over_budget, 3);
        assert_eq!(s.worst[0].index, 1);
        assert!((s.over_budget_share - 0.75).abs() < 1e-12);
        assert!(r.to_string().contains("FAIL"));
    }

    #[test]
    fn empty_run_passes() {
        let r = audit("r", &[], 214.0, AuditOn::Assoc, 0, 5);
        assert!(r.pass);
        assert_eq!(r.over_budget_share, 0.0);
    }
}
