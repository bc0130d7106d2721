//! Monte Carlo on the real log: every method replayed over `runs` perturbation seeds
//! (`vpslam compare --runs N`), as PHD-SLAM 3.0 reports Victoria Park over 100 clutter
//! seeds.
//!
//! Run `i` of a study perturbs the log with `[perturb]` and seed `seed + i`
//! ([`crate::data::perturb`]): the perturbed log is a pure function of the seed, and each
//! replay is sequential, so the study's numbers are the same for any thread count and any
//! sharding. The (run, method) jobs, in that order, are dealt to `N` shards round robin
//! (`--shard K/N`): shard `K` runs jobs `K−1, K−1+N, …` and writes a [`Partial`];
//! [`merge`] checks that every shard of one study is there once and gives exactly the
//! result of the unsharded study (apart from measured times).

use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{replay_with, Progress, ReplayError, ReplayOptions, ReplayResult};
use crate::assoc;
use crate::clock::Clock;
use crate::config::Config;
use crate::data::Dataset;
use crate::eval::stats::TimeStats;

/// A study: the methods, the seeds and the configuration every run shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyConfig {
    pub methods: Vec<String>,
    pub runs: usize,
    /// Run `i` uses perturbation seed `seed + i`.
    pub seed: u64,
    pub max_frames: Option<usize>,
    /// The audit period (ms): steps over it are counted.
    pub period_ms: f64,
    pub config: Config,
}

impl StudyConfig {
    /// Checks the study's own values (the configuration is checked where it is read).
    pub fn check(&self) -> Result<(), String> {
        if self.runs == 0 {
            return Err("--runs must be at least 1".into());
        }
        if self.methods.is_empty() {
            return Err("--assoc names no method".into());
        }
        if self.seed.checked_add(self.runs as u64).is_none() {
            return Err(format!("--seed {}: seed + runs overflows", self.seed));
        }
        Ok(())
    }

    /// The jobs `(run, method index)`, in their order.
    pub fn jobs(&self) -> Vec<(usize, usize)> {
        (0..self.runs)
            .flat_map(|r| (0..self.methods.len()).map(move |m| (r, m)))
            .collect()
    }

    /// The configuration of run `run`.
    pub fn run_config(&self, run: usize) -> Config {
        let mut cfg = self.config.clone();
        cfg.perturb.seed = self.seed + run as u64;
        cfg
    }
}

/// One replay of a study: what the tables are made of.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    pub method: String,
    pub run: usize,
    pub seed: u64,
    pub frames: usize,
    pub landmarks: usize,
    pub matched: usize,
    pub new: usize,
    pub rejected: usize,
    /// Under the study's protocol (`[evaluation]`): RMSE, largest error, pairs scored.
    pub rmse_m: Option<f64>,
    pub max_m: Option<f64>,
    pub points: usize,
    /// vpslam's protocol (rigid fit): RMSE, and whether the run diverged (its error above
    /// `evaluation.diverged_m` for `evaluation.diverged_s`; the fit removes the start's
    /// heading error, so what is left is the filter's own) and when that began (s).
    pub rigid_rmse_m: Option<f64>,
    pub diverged: bool,
    pub diverged_at_s: Option<f64>,
    /// The divergence detector ([`crate::slam::divergence`], no GPS): whether it raised
    /// an alarm and when the first began (s from the log's start).
    #[serde(default)]
    pub alarm: bool,
    #[serde(default)]
    pub alarm_at_s: Option<f64>,
    /// The detector's largest windowed miss share.
    #[serde(default)]
    pub max_miss_share: f64,
    /// The detector's largest windowed NIS per degree of freedom.
    #[serde(default)]
    pub max_nis_per_dof: f64,
    /// The detector's largest windowed pose correction per degree of freedom.
    #[serde(default)]
    pub max_correction_per_dof: f64,
    /// The detector's largest windowed share of failed revisits.
    #[serde(default)]
    pub max_revisit_failure_share: f64,
    /// Clutter injected, inside the range limits, and what became of it.
    pub clutter_injected: usize,
    pub clutter_used: usize,
    pub clutter_matched: usize,
    pub clutter_new: usize,
    pub clutter_rejected: usize,
    pub clutter_in_map: usize,
    /// CPU time per laser frame (ms): the whole step, mean and largest; the association.
    pub step_cpu_mean_ms: Option<f64>,
    pub step_cpu_max_ms: Option<f64>,
    pub assoc_cpu_mean_ms: Option<f64>,
    pub assoc_cpu_max_ms: Option<f64>,
    /// Wall time of the steps, largest (ms), and steps over the period.
    pub step_max_ms: f64,
    pub over_period_steps: usize,
    #[serde(alias = "budget_hit_steps")]
    pub search_stopped_steps: usize,
    /// Wall time of the whole replay (s).
    pub wall_s: f64,
}

impl RunRow {
    fn of(method: &str, run: usize, seed: u64, r: &ReplayResult, period_ms: f64) -> RunRow {
        let s = &r.summary;
        let own = s.evaluations.first();
        let rigid = s.evaluations.iter().find(|e| e.protocol == "vpslam");
        let p = s.perturbation.clone().unwrap_or_default();
        RunRow {
            method: method.to_string(),
            run,
            seed,
            frames: s.scans,
            landmarks: s.landmarks,
            matched: s.matched,
            new: s.new,
            rejected: s.rejected,
            rmse_m: own.map(|e| e.rmse),
            max_m: own.map(|e| e.max),
            points: own.map_or(0, |e| e.points),
            diverged: rigid.is_some_and(|e| e.diverged),
            diverged_at_s: rigid.and_then(|e| e.diverged_at),
            rigid_rmse_m: s.gps_error_m.as_ref().map(|g| g.rmse),
            alarm: s.divergence.alarmed,
            alarm_at_s: s.divergence.onset_time,
            max_miss_share: s.divergence.report.max_miss_share,
            max_nis_per_dof: s.divergence.report.max_nis_per_dof,
            max_correction_per_dof: s.divergence.report.max_correction_per_dof,
            max_revisit_failure_share: s.divergence.report.max_revisit_failure_share,
            clutter_injected: p.injected,
            clutter_used: p.clutter_used,
            clutter_matched: p.clutter_matched,
            clutter_new: p.clutter_new,
            clutter_rejected: p.clutter_rejected,
            clutter_in_map: p.clutter_in_map,
            step_cpu_mean_ms: s.step_cpu_ms.map(|t| t.mean),
            step_cpu_max_ms: s.step_cpu_ms.map(|t| t.max),
            assoc_cpu_mean_ms: s.assoc_cpu_ms.map(|t| t.mean),
            assoc_cpu_max_ms: s.assoc_cpu_ms.map(|t| t.max),
            step_max_ms: s.step_ms.max,
            over_period_steps: r.steps.iter().filter(|x| x.step_ms > period_ms).count(),
            search_stopped_steps: s.search_stopped_steps,
            wall_s: s.wall_s,
        }
    }
}

/// One shard's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Partial {
    /// Always [`PARTIAL_FORMAT`].
    pub format: String,
    pub study: StudyConfig,
    /// The vpslam version that ran it.
    pub version: String,
    /// `(K, N)`: the K-th of N shards (K from 1).
    pub shard: (usize, usize),
    pub rows: Vec<RunRow>,
}

/// The `format` of a partial result file.
pub const PARTIAL_FORMAT: &str = "vpslam-compare-partial-1";

/// Runs shard `(K, N)` of `study` on the perturbed copies of `data` with `threads` worker
/// threads (0: one per core); `progress(done, total)` after every replay.
pub fn run_shard(
    data: &Dataset,
    study: &StudyConfig,
    shard: (usize, usize),
    threads: usize,
    clock: &dyn Clock,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Partial, ReplayError> {
    study.check().map_err(ReplayError::Study)?;
    let (k, n) = shard;
    if n == 0 || k == 0 || k > n {
        return Err(ReplayError::Study(format!("shard {k}/{n}: K must be in 1..=N")));
    }
    let mine: Vec<(usize, usize)> = study.jobs().into_iter().skip(k - 1).step_by(n).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| ReplayError::Study(format!("thread pool: {e}")))?;
    let done = AtomicUsize::new(0);
    let rows: Result<Vec<RunRow>, ReplayError> = pool.install(|| {
        mine.par_iter()
            .map(|&(run, m)| {
                let method = &study.methods[m];
                let cfg = study.run_config(run);
                let associator = assoc::build(method, &cfg.assoc)?;
                let opts = ReplayOptions {
                    budget_ms: study.period_ms,
                    max_frames: study.max_frames,
                    ..ReplayOptions::default()
                };
                let r = replay_with(
                    data,
                    &cfg,
                    associator.as_ref(),
                    &opts,
                    clock,
                    &mut Progress(|_, _| {}),
                )
                .map_err(|e| ReplayError::Run {
                    method: method.clone(),
                    run,
                    seed: cfg.perturb.seed,
                    source: Box::new(e),
                })?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, mine.len());
                Ok(RunRow::of(method, run, cfg.perturb.seed, &r, study.period_ms))
            })
            .collect()
    });
    Ok(Partial {
        format: PARTIAL_FORMAT.into(),
        study: study.clone(),
        version: env!("CARGO_PKG_VERSION").into(),
        shard,
        rows: rows?,
    })
}

/// One method over the study's runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodStats {
    pub method: String,
    pub runs: usize,
    /// Of the per-run RMSEs under the study's protocol: mean, median, 95th percentile and
    /// worst (with its seed). Runs with too few fixes are left out (`scored` says how many
    /// were scored).
    pub scored: usize,
    pub rmse_mean_m: f64,
    pub rmse_median_m: f64,
    pub rmse_p95_m: f64,
    pub rmse_worst_m: f64,
    pub worst_seed: Option<u64>,
    /// One RMS over every scored pair of every run (PHD-SLAM 3.0's figure).
    pub rmse_pooled_m: f64,
    /// Runs that diverged ([`RunRow::diverged`]): their seeds and the time each divergence
    /// starts (s).
    pub diverged: usize,
    pub diverged_runs: Vec<(u64, f64)>,
    /// The divergence detector against that verdict: runs alarmed, alarms on diverged runs
    /// (hits), on runs that did not diverge (false alarms), and diverged runs with no alarm.
    #[serde(default)]
    pub alarms: usize,
    #[serde(default)]
    pub alarm_hits: usize,
    #[serde(default)]
    pub false_alarms: usize,
    #[serde(default)]
    pub missed_divergences: usize,
    /// vpslam's protocol (rigid fit): mean RMSE.
    pub rigid_rmse_mean_m: f64,
    pub landmarks_mean: f64,
    pub clutter_in_map_mean: f64,
    /// CPU time per laser frame (ms): mean over every frame of every run, and the largest.
    pub step_cpu_mean_ms: Option<f64>,
    pub step_cpu_max_ms: Option<f64>,
    /// The longest replay (s).
    pub wall_max_s: f64,
}

impl MethodStats {
    fn of(method: &str, rows: &[&RunRow]) -> MethodStats {
        let rmse: Vec<f64> = rows.iter().filter_map(|r| r.rmse_m).collect();
        let q = TimeStats::of(&rmse);
        let worst = rows.iter().filter(|r| r.rmse_m.is_some()).max_by(|a, b| {
            a.rmse_m
                .unwrap_or(0.0)
                .total_cmp(&b.rmse_m.unwrap_or(0.0))
                .then(b.seed.cmp(&a.seed))
        });
        let (sq, n) = rows.iter().fold((0.0, 0usize), |(s, n), r| match r.rmse_m {
            Some(e) => (s + e * e * r.points as f64, n + r.points),
            None => (s, n),
        });
        let mean = |f: fn(&RunRow) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / rows.len().max(1) as f64;
        let cpu_known = rows.iter().all(|r| r.step_cpu_mean_ms.is_some());
        let frames: usize = rows.iter().map(|r| r.frames).sum();
        MethodStats {
            method: method.to_string(),
            runs: rows.len(),
            scored: rmse.len(),
            rmse_mean_m: q.mean,
            rmse_median_m: q.p50,
            rmse_p95_m: q.p95,
            rmse_worst_m: q.max,
            worst_seed: worst.map(|r| r.seed),
            rmse_pooled_m: if n > 0 { (sq / n as f64).sqrt() } else { f64::NAN },
            diverged: rows.iter().filter(|r| r.diverged).count(),
            diverged_runs: rows
                .iter()
                .filter(|r| r.diverged)
                .map(|r| (r.seed, r.diverged_at_s.unwrap_or(f64::NAN)))
                .collect(),
            alarms: rows.iter().filter(|r| r.alarm).count(),
            alarm_hits: rows.iter().filter(|r| r.alarm && r.diverged).count(),
            false_alarms: rows.iter().filter(|r| r.alarm && !r.diverged).count(),
            missed_divergences: rows.iter().filter(|r| !r.alarm && r.diverged).count(),
            rigid_rmse_mean_m: mean(|r| r.rigid_rmse_m.unwrap_or(f64::NAN)),
            landmarks_mean: mean(|r| r.landmarks as f64),
            clutter_in_map_mean: mean(|r| r.clutter_in_map as f64),
            step_cpu_mean_ms: cpu_known.then(|| {
                rows.iter()
                    .map(|r| r.step_cpu_mean_ms.unwrap_or(0.0) * r.frames as f64)
                    .sum::<f64>()
                    / frames.max(1) as f64
            }),
            step_cpu_max_ms: cpu_known
                .then(|| rows.iter().filter_map(|r| r.step_cpu_max_ms).fold(0.0, f64::max)),
            wall_max_s: rows.iter().map(|r| r.wall_s).fold(0.0, f64::max),
        }
    }
}

/// A whole study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyResult {
    pub study: StudyConfig,
    pub version: String,
    /// The protocol of `rmse_*` (`[evaluation] protocol`).
    pub protocol: String,
    pub methods: Vec<MethodStats>,
    /// Every run, in job order.
    pub rows: Vec<RunRow>,
}

impl StudyResult {
    fn of(study: StudyConfig, version: String, rows: Vec<RunRow>) -> StudyResult {
        let methods = study
            .methods
            .iter()
            .map(|m| {
                let mine: Vec<&RunRow> = rows.iter().filter(|r| &r.method == m).collect();
                MethodStats::of(m, &mine)
            })
            .collect();
        StudyResult {
            protocol: study.config.evaluation.protocol.clone(),
            study,
            version,
            methods,
            rows,
        }
    }
}

/// Combines the partial results of one study. `names[i]` says where partial `i` came
/// from, for messages.
pub fn merge(partials: Vec<Partial>, names: &[String]) -> Result<StudyResult, String> {
    let name = |i: usize| names.get(i).cloned().unwrap_or_else(|| format!("partial {i}"));
    let Some(first) = partials.first() else {
        return Err("no partial results to merge".into());
    };
    let (study, version, n) = (first.study.clone(), first.version.clone(), first.shard.1);
    let mut have = vec![None; n];
    for (i, p) in partials.iter().enumerate() {
        if p.format != PARTIAL_FORMAT {
            return Err(format!(
                "{}: not a partial result of `vpslam compare --runs --shard` (format `{}`)",
                name(i),
                p.format
            ));
        }
        if p.study != study || p.version != version {
            return Err(format!(
                "{}: a partial result of another study than {} (methods, runs, seed, configuration or version differ)",
                name(i),
                name(0)
            ));
        }
        let (k, pn) = p.shard;
        if pn != n || k == 0 || k > n {
            return Err(format!(
                "{}: shard {k}/{pn} does not belong to a study of {n} shards",
                name(i)
            ));
        }
        if let Some(j) = have[k - 1].replace(i) {
            return Err(format!("{}: shard {k}/{n} is also in {}", name(i), name(j)));
        }
    }
    if let Some(k) = have.iter().position(Option::is_none) {
        return Err(format!("shard {}/{n} is missing", k + 1));
    }
    let index = |r: &RunRow| {
        (
            r.run,
            study
                .methods
                .iter()
                .position(|m| *m == r.method)
                .unwrap_or(usize::MAX),
        )
    };
    let mut rows: Vec<RunRow> = partials.into_iter().flat_map(|p| p.rows).collect();
    rows.sort_by_key(index);
    let jobs = study.jobs();
    if rows.len() != jobs.len() || rows.iter().zip(&jobs).any(|(r, j)| index(r) != *j) {
        return Err(format!(
            "the partial results hold {} runs where the study has {}: a shard is incomplete",
            rows.len(),
            jobs.len()
        ));
    }
    Ok(StudyResult::of(study, version, rows))
}

/// The tables of a study (`tables.md`), with the command that produced it.
pub fn tables_markdown(r: &StudyResult, command: &str) -> String {
    let s = &r.study;
    let p = &s.config.perturb;
    let e = &s.config.evaluation;
    let mut out = format!(
        "# Monte Carlo on the real log\n\n`{command}`\n\n{} runs per method (perturbation seeds {}–{}); protocol `{}` \
         (alignment {}, matching {}, outliers {}); clutter {} per frame ({}), field of view {}, detection probability {}.\n\n",
        s.runs,
        s.seed,
        s.seed + s.runs as u64 - 1,
        r.protocol,
        serde_plain(&e.alignment),
        serde_plain(&e.matching),
        serde_plain(&e.outliers),
        p.clutter,
        serde_plain(&p.clutter_density),
        match (p.fov_range_m, p.fov_half_angle_deg) {
            (None, None) => "none".to_string(),
            (r, a) => format!(
                "{} m / ±{}°",
                r.map_or("∞".into(), |v| v.to_string()),
                a.map_or("90".into(), |v| v.to_string())
            ),
        },
        p.detection_probability,
    );
    out.push_str(
        "| method | RMSE mean (m) | median | p95 | worst (seed) | pooled RMS (m) | diverged | detector alarms (hits / false) | rigid-fit RMSE mean (m) | landmarks | clutter in map | CPU per frame mean / max (ms) | longest replay (s) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for m in &r.methods {
        let cpu = match (m.step_cpu_mean_ms, m.step_cpu_max_ms) {
            (Some(a), Some(b)) => format!("{a:.3} / {b:.2}"),
            _ => "–".into(),
        };
        out.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} ({}) | {:.2} | {} of {} | {} ({} / {}) | {:.2} | {:.0} | {:.1} | {cpu} | {:.1} |\n",
            m.method,
            m.rmse_mean_m,
            m.rmse_median_m,
            m.rmse_p95_m,
            m.rmse_worst_m,
            m.worst_seed.map_or("–".into(), |s| s.to_string()),
            m.rmse_pooled_m,
            m.diverged,
            m.runs,
            m.alarms,
            m.alarm_hits,
            m.false_alarms,
            m.rigid_rmse_mean_m,
            m.landmarks_mean,
            m.clutter_in_map_mean,
            m.wall_max_s,
        ));
    }
    out.push_str(&format!(
        "\nDiverged: after vpslam's rigid fit (which removes the start's heading error) the error stays above {} m for {} s. ",
        e.diverged_m, e.diverged_s
    ));
    for m in r.methods.iter().filter(|m| m.diverged > 0) {
        let list: Vec<String> = m
            .diverged_runs
            .iter()
            .map(|(s, t)| format!("seed {s} from {t:.0} s"))
            .collect();
        out.push_str(&format!("{}: {}. ", m.method, list.join(", ")));
    }
    out.push_str(
        "\nDetector: the divergence detector's alarms (the filter's own evidence, no GPS; `[divergence]`), \
         a hit when the run diverged, false when it did not.",
    );
    out.push_str("\nCPU per frame: the whole step (the predictions since the previous frame, association, update, landmark management), the thread's CPU time.\n");
    out
}

/// A unit enum's serde name.
fn serde_plain<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn row(method: &str, run: usize, rmse: f64, points: usize) -> RunRow {
        RunRow {
            method: method.into(),
            run,
            seed: 1 + run as u64,
            frames: 10,
            landmarks: 5,
            matched: 0,
            new: 0,
            rejected: 0,
            rmse_m: Some(rmse),
            max_m: Some(rmse),
            points,
            diverged: rmse > 10.0,
            diverged_at_s: (rmse > 10.0).then_some(3.0),
            rigid_rmse_m: Some(1.0),
            alarm: rmse > 10.0 || run == 0,
            alarm_at_s: None,
            max_miss_share: 0.0,
            max_nis_per_dof: 0.0,
            max_correction_per_dof: 0.0,
            max_revisit_failure_share: 0.0,
            clutter_injected: 0,
            clutter_used: 0,
            clutter_matched: 0,
            clutter_new: 0,
            clutter_rejected: 0,
            clutter_in_map: 0,
            step_cpu_mean_ms: Some(0.1),
            step_cpu_max_ms: Some(1.0),
            assoc_cpu_mean_ms: Some(0.05),
            assoc_cpu_max_ms: Some(0.5),
            step_max_ms: 1.0,
            over_period_steps: 0,
            search_stopped_steps: 0,
            wall_s: 1.0,
        }
    }

    #[test]
    fn pooled_rms_weights_runs_by_their_pairs() {
        let a = row("x", 0, 1.0, 300);
        let b = row("x", 1, 3.0, 100);
        let s = MethodStats::of("x", &[&a, &b]);
        assert!((s.rmse_mean_m - 2.0).abs() < 1e-12);
        assert!((s.rmse_pooled_m - ((300.0 + 900.0) / 400.0f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.rmse_worst_m, 3.0);
        assert_eq!(s.worst_seed, Some(2));
    }

    #[test]
    fn detector_alarms_are_counted_against_the_divergence_verdict() {
        // Run 0 is alarmed without diverging, run 2 diverged and is alarmed, run 3 diverged
        // silently (its alarm taken away).
        let rows = [
            row("x", 0, 1.0, 10),
            row("x", 1, 2.0, 10),
            row("x", 2, 20.0, 10),
            {
                let mut r = row("x", 3, 30.0, 10);
                r.alarm = false;
                r
            },
        ];
        let refs: Vec<&RunRow> = rows.iter().collect();
        let s = MethodStats::of("x", &refs);
        assert_eq!((s.diverged, s.alarms), (2, 2));
        assert_eq!((s.alarm_hits, s.false_alarms, s.missed_divergences), (1, 1, 1));
    }

    fn study(runs: usize) -> StudyConfig {
        StudyConfig {
            methods: vec!["a".into(), "b".into()],
            runs,
            seed: 1,
            max_frames: None,
            period_ms: 214.0,
            config: Config::default(),
        }
    }

    fn partial(s: &StudyConfig, k: usize, n: usize) -> Partial {
        let rows = s
            .jobs()
            .into_iter()
            .skip(k - 1)
            .step_by(n)
            .map(|(r, m)| row(&s.methods[m], r, r as f64, 10))
            .collect();
        Partial {
            format: PARTIAL_FORMAT.into(),
            study: s.clone(),
            version: "v".into(),
            shard: (k, n),
            rows,
        }
    }

    #[test]
    fn merging_shards_gives_the_unsharded_rows_and_refuses_gaps_and_strangers() {
        let s = study(5);
        let one = merge(vec![partial(&s, 1, 1)], &[]).unwrap();
        let three = merge(vec![partial(&s, 3, 3), partial(&s, 1, 3), partial(&s, 2, 3)], &[]).unwrap();
        assert_eq!(one, three);
        assert!(merge(vec![partial(&s, 1, 3), partial(&s, 3, 3)], &[])
            .unwrap_err()
            .contains("shard 2/3 is missing"));
        assert!(merge(vec![partial(&s, 1, 2), partial(&s, 1, 2)], &[])
            .unwrap_err()
            .contains("also in"));
        let other = study(6);
        assert!(merge(vec![partial(&s, 1, 2), partial(&other, 2, 2)], &[])
            .unwrap_err()
            .contains("another study"));
    }

    #[test]
    fn run_zero_and_overflowing_seeds_are_refused() {
        assert!(study(0).check().unwrap_err().contains("--runs"));
        let s = StudyConfig {
            seed: u64::MAX,
            ..study(2)
        };
        assert!(s.check().unwrap_err().contains("overflows"));
    }
}
