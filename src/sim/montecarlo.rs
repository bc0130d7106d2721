//! Monte Carlo study: several association methods, many runs each, in parallel.
//!
//! Run `k` uses the random streams of `(seed, k)` for every method, so the methods are
//! compared on identical simulations (common random numbers), and a run's result does not
//! depend on which thread computes it. Runs are collected in (method, run) order and all
//! averages are summed sequentially in that order, so every non-timing number is identical
//! whatever the thread count. Timing numbers come from the injected [`Clock`] and are not
//! reproducible.
//!
//! Averages over time use the **observation steps**: the pose error and NEES are taken
//! after each update (the paper's Table VI and Fig. 8 do not say which steps they use; the
//! posterior at the scans is the estimate the filter reports).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use nalgebra::Vector2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::map::SimMap;
use super::run::{run_once, Clock, EvalConfig, MapFeature, RunResult, SlamParams};
use super::simulator::RunSeed;
use super::{SimConfig, SimError};
use crate::assoc::{self, AssocConfig, Associator};
use crate::eval::metrics::{Counts, Explained, JcModel, JcSummary, NeesBands, NeesSummary, Rates, Removed};
use crate::eval::stats::TimeStats;
use crate::geometry::wrap_angle;
use crate::output::csv_with_columns;

/// Parameters of a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyConfig {
    /// The simulation (and, through [`SlamParams::from_sim`], the filter).
    pub sim: SimConfig,
    /// Extra evaluation (joint-compatibility calibration).
    pub eval: EvalConfig,
    /// Runs per method. Default 50, as the paper.
    pub runs: usize,
    /// Study seed; run `k` is seeded from `(seed, k)`. Default 1.
    pub seed: u64,
    /// Worker threads; 0 = one per core (rayon's default). Default 0.
    pub threads: usize,
    /// The run whose path and map are kept for Fig. 7. Default 0.
    pub example_run: usize,
    /// Landmark management of the filter (default: [`crate::landmarks::LandmarkConfig`]'s,
    /// the quality policy; `LandmarkConfig::paper()` is the paper's protocol).
    pub landmarks: crate::landmarks::LandmarkConfig,
    /// The full or the compressed EKF (`[ekf]`). Default full.
    #[serde(default)]
    pub ekf: crate::ekf::compressed::EkfConfig,
    /// The divergence detector (`[divergence]`, as the replay's).
    #[serde(default)]
    pub divergence: crate::slam::divergence::DivergenceConfig,
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            sim: SimConfig::default(),
            eval: EvalConfig::default(),
            runs: 50,
            seed: 1,
            threads: 0,
            example_run: 0,
            landmarks: crate::landmarks::LandmarkConfig::default(),
            ekf: crate::ekf::compressed::EkfConfig::default(),
            divergence: crate::slam::divergence::DivergenceConfig::default(),
        }
    }
}

/// Progress report, sent after each finished run (from worker threads, in completion order).
#[derive(Clone, Debug, PartialEq)]
pub struct Progress<'a> {
    /// Runs finished so far (all methods).
    pub done: usize,
    /// Runs in the study.
    pub total: usize,
    /// Method of the run just finished.
    pub method: &'a str,
    /// Index of the run just finished.
    pub run: usize,
}

/// Mean absolute pose error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PoseError {
    /// m
    pub x: f64,
    /// m
    pub y: f64,
    /// rad
    pub heading: f64,
}

/// Features removed by landmark management, mean per run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RemovedMeans {
    /// Created from clutter.
    pub clutter: f64,
    /// Duplicates of a landmark that kept another feature.
    pub duplicate: f64,
    /// A landmark's only feature.
    pub landmark: f64,
}

/// Timing of one method (not reproducible).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MethodTiming {
    /// Mean over runs of the wall time of all filter work per run (s).
    pub slam_wall_s: f64,
    /// Mean over runs of the wall time of the association per run (s).
    pub assoc_wall_s: f64,
    /// Mean over runs of the CPU time of all filter work per run (s): the paper's Table III
    /// ("CPU time of SLAM"). `None` where the clock gives no CPU time.
    pub slam_cpu_s: Option<f64>,
    /// Mean over runs of the CPU time of the association per run (s) (Table III).
    pub assoc_cpu_s: Option<f64>,
    /// Per observation step, over all steps of all runs.
    #[serde(flatten)]
    pub steps: StepTimes,
}

/// The per-step times and counts of one method over all steps of all runs: in the study's
/// result ([`MethodTiming`]) and, the same struct, in its `summary.json`
/// ([`super::report::MethodReport`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Association wall time per observation step.
    pub assoc_ms: TimeStats,
    /// Whole filter step wall time per observation step, over all steps of all runs.
    pub step_ms: TimeStats,
    /// Association CPU time per observation step.
    pub assoc_cpu_ms: Option<TimeStats>,
    /// Whole filter step CPU time per observation step.
    pub step_cpu_ms: Option<TimeStats>,
    /// Observation steps that were switched out or waited.
    pub preempted_steps: Option<u64>,
    /// Observation steps whose search the time limit or node cap stopped.
    pub search_stopped_steps: u64,
    /// The most interpretation-tree nodes tested in one step.
    pub max_nodes: u64,
}

/// The calibration of one joint model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct JcCalibration {
    pub model: JcModel,
    #[serde(flatten)]
    pub summary: JcSummary,
}

/// Averages over runs at one observation step index (for Figs. 5, 6 and 8).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepAverages {
    /// Observation step index (from 0).
    pub index: usize,
    /// Control step of the scan (the same in every run: the truth is noise-free).
    pub control_step: usize,
    /// Runs that reached this step.
    pub runs: usize,
    /// Decisions of this step summed over runs; `rates` are of these sums (Fig. 6).
    pub counts: Counts,
    pub rates: Rates,
    /// Mean absolute pose error over runs (Fig. 8).
    pub pose_error: PoseError,
    /// Mean map size over runs.
    pub map_size: f64,
    /// Mean NEES over the runs where it is defined (0 if none).
    pub nees: f64,
    /// Mean association time over runs (ms) (Fig. 5); not reproducible.
    pub assoc_ms: f64,
}

/// The path and map of one run (Fig. 7).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExampleRun {
    pub run: usize,
    /// True poses `[x, y, φ]` at the observation steps.
    pub true_path: Vec<[f64; 3]>,
    /// Estimated poses at the observation steps, after the update.
    pub est_path: Vec<[f64; 3]>,
    /// The true landmarks.
    pub true_landmarks: Vec<Vector2<f64>>,
    /// The final estimated map.
    pub map: Vec<MapFeature>,
}

/// Results of one method.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodSummary {
    pub method: String,
    pub runs: usize,
    /// Decisions over all runs.
    pub counts: Counts,
    /// Eqs. 23–27 of the summed counts (Tables IV and V).
    pub rates: Rates,
    /// Mean duplicate features per run (features beyond the first for a landmark).
    pub duplicates: f64,
    /// Mean clutter features per run.
    pub clutter_features: f64,
    /// Mean final map size per run.
    pub map_size: f64,
    /// Mean number of distinct landmarks measured per run.
    pub landmarks_seen: f64,
    /// Mean features created per run (final map plus removed).
    pub features_created: f64,
    /// Mean features created from clutter per run.
    pub clutter_created: f64,
    /// Features removed by landmark management, mean per run, by origin.
    pub removed: RemovedMeans,
    /// Why measurements were lost and wrongly paired, over all runs.
    pub explained: Explained,
    /// Mean absolute pose error over all observation steps of all runs (Table VI).
    pub pose_error: PoseError,
    /// NEES over all observation steps of all runs.
    pub nees: NeesSummary,
    /// Per joint model, the share of steps where it accepts the true hypothesis.
    pub jc: Vec<JcCalibration>,
    /// The divergence detector (the filter's own evidence) against ground truth.
    pub detector: DetectorStats,
    /// The same against a failure: diverged or inconsistent by ground truth, whichever
    /// came first ([`EvalConfig::inconsistent_confidence`]).
    pub detector_failed: DetectorStats,
    /// Timing (not reproducible).
    pub timing: MethodTiming,
    /// Per observation step index, averages over runs.
    pub per_step: Vec<StepAverages>,
    /// One run's path and map.
    pub example: Option<ExampleRun>,
}

/// The divergence detector ([`crate::slam::divergence`]) against ground truth over a
/// method's runs: a run diverged when its position error stayed above
/// [`EvalConfig::diverged_m`] for [`EvalConfig::diverged_s`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct DetectorStats {
    pub diverged: usize,
    pub alarms: usize,
    /// Alarms on runs that diverged; on runs that did not; diverged runs without alarm.
    pub hits: usize,
    pub false_alarms: usize,
    pub missed: usize,
    /// Over the hits: the alarm's onset minus the divergence's start, mean (control steps;
    /// negative when the alarm came first).
    pub lag_steps_mean: Option<f64>,
}

impl DetectorStats {
    pub fn of<'a>(runs: impl Iterator<Item = (Option<usize>, Option<usize>)> + 'a) -> DetectorStats {
        let mut d = DetectorStats::default();
        let mut lags = Vec::new();
        for (diverged, alarm) in runs {
            d.diverged += usize::from(diverged.is_some());
            d.alarms += usize::from(alarm.is_some());
            match (diverged, alarm) {
                (Some(t), Some(a)) => {
                    d.hits += 1;
                    lags.push(a as f64 - t as f64);
                }
                (None, Some(_)) => d.false_alarms += 1,
                (Some(_), None) => d.missed += 1,
                (None, None) => {}
            }
        }
        d.lag_steps_mean = (!lags.is_empty()).then(|| lags.iter().sum::<f64>() / lags.len() as f64);
        d
    }
}

/// One (method, run) row, for CSV export.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRow {
    pub method: String,
    pub run: usize,
    pub control_steps: usize,
    pub observation_steps: usize,
    pub counts: Counts,
    pub rates: Rates,
    pub duplicates: usize,
    pub clutter_features: usize,
    pub map_size: usize,
    pub landmarks_seen: usize,
    pub removed: Removed,
    pub pose_error: PoseError,
    pub nees: NeesSummary,
    /// JC acceptance per model, in the order of [`EvalConfig::jc_models`].
    pub jc: Vec<JcSummary>,
    /// Where the run diverged by ground truth, and where the detector's first alarm was
    /// (control steps).
    pub diverged_at: Option<usize>,
    pub alarm_at: Option<usize>,
    /// Where the run became inconsistent by ground truth (NEES, [`EvalConfig`]).
    pub inconsistent_at: Option<usize>,
    /// The detector's largest windowed miss share.
    pub max_miss_share: f64,
    /// The detector's largest windowed NIS per degree of freedom.
    pub max_nis_per_dof: f64,
    /// The detector's largest windowed pose correction per degree of freedom.
    pub max_correction_per_dof: f64,
    /// The detector's revisits (resolved, failed) and largest windowed failure share.
    pub revisits: u32,
    pub revisits_failed: u32,
    pub max_revisit_failure_share: f64,
    /// Filter wall time of the run (s); not reproducible.
    pub slam_wall_s: f64,
    /// Association wall time of the run (s); not reproducible.
    pub assoc_wall_s: f64,
    /// Filter CPU time of the run (s); not reproducible.
    pub slam_cpu_s: Option<f64>,
    /// Association CPU time of the run (s); not reproducible.
    pub assoc_cpu_s: Option<f64>,
    /// Largest association wall time of a step (ms); not reproducible.
    pub assoc_ms_max: f64,
    /// Largest association CPU time of a step (ms); not reproducible.
    pub assoc_cpu_ms_max: Option<f64>,
}

/// The study: per method a summary, per run a row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StudyResult {
    pub map: String,
    pub landmarks: usize,
    pub config: StudyConfig,
    pub nees_bands: NeesBands,
    pub methods: Vec<MethodSummary>,
    pub rows: Vec<RunRow>,
}

/// One method of a study: any [`Associator`] (one of this crate's, from [`assoc::build`],
/// or one written outside it) and the anytime limit of its associations.
#[derive(Clone, Copy)]
pub struct Method<'a> {
    /// The method's name in the results ([`MethodSummary::method`], [`RunRow::method`],
    /// [`Progress::method`]).
    pub name: &'a str,
    pub associator: &'a dyn Associator,
    /// Anytime limit of each association, on the study's clock (`None`: no limit; see
    /// [`AssocConfig::time_limit_ms`]).
    pub time_limit: Option<Duration>,
    /// The update gate's NIS ([`AssocConfig::update_gate`]; `None`: none).
    pub update_gate: Option<f64>,
}

impl<'a> Method<'a> {
    /// `associator` under its own [`Associator::name`], without a time limit.
    pub fn new(associator: &'a dyn Associator) -> Self {
        Method {
            name: associator.name(),
            associator,
            time_limit: None,
            update_gate: None,
        }
    }
}

impl<'a> From<&'a dyn Associator> for Method<'a> {
    fn from(associator: &'a dyn Associator) -> Self {
        Method::new(associator)
    }
}

/// Runs `cfg.runs` simulations for each method of `methods` (`(name, config)`, `name` as
/// accepted by [`assoc::build`]) on `cfg.threads` threads. `progress` is called after each
/// finished run. The methods are built here and run through [`monte_carlo_with`].
///
/// Errors: an unknown method, a thread pool that cannot be built, or the first failed run
/// in (method, run) order.
pub fn monte_carlo(
    map: &SimMap,
    cfg: &StudyConfig,
    methods: &[(&str, AssocConfig)],
    clock: &dyn Clock,
    progress: &(dyn Fn(&Progress<'_>) + Sync),
) -> Result<StudyResult, SimError> {
    // Validated before the methods are built, so that an invalid study is reported as such
    // whatever the method names.
    cfg.sim.validate()?;
    map.validate()?;
    let associators: Vec<Box<dyn Associator>> = methods
        .iter()
        .map(|(name, c)| assoc::build(name, c))
        .collect::<Result<_, _>>()
        .map_err(|e| SimError::InvalidConfig(e.to_string()))?;
    let with: Vec<Method<'_>> = methods
        .iter()
        .zip(&associators)
        .map(|((name, c), a)| Method {
            name,
            associator: a.as_ref(),
            time_limit: c.time_limit_ms.map(|ms| Duration::from_secs_f64(ms / 1e3)),
            update_gate: c.update_gate_nis(),
        })
        .collect();
    monte_carlo_with(map, cfg, &with, clock, progress)
}

/// [`monte_carlo`] with the methods given as associators: any [`Associator`], e.g. one
/// written outside this crate. Run `k` of every method uses the same random streams, so the
/// methods are compared on identical simulations.
///
/// Errors: an invalid configuration or map, a thread pool that cannot be built, or the first
/// failed run in (method, run) order.
pub fn monte_carlo_with(
    map: &SimMap,
    cfg: &StudyConfig,
    methods: &[Method<'_>],
    clock: &dyn Clock,
    progress: &(dyn Fn(&Progress<'_>) + Sync),
) -> Result<StudyResult, SimError> {
    cfg.sim.validate()?;
    cfg.divergence
        .check()
        .map_err(|(field, message)| SimError::InvalidConfig(format!("{field}: {message}")))?;
    map.validate()?;
    let slam: Vec<SlamParams> = methods
        .iter()
        .map(|m| SlamParams {
            time_limit: m.time_limit,
            update_gate: m.update_gate,
            landmarks: cfg.landmarks.clone(),
            ekf: cfg.ekf,
            divergence: cfg.divergence.clone(),
            ..SlamParams::from_sim(&cfg.sim)
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()
        .map_err(|e| SimError::ThreadPool(e.to_string()))?;
    let jobs: Vec<(usize, usize)> = (0..methods.len())
        .flat_map(|m| (0..cfg.runs).map(move |r| (m, r)))
        .collect();
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    let results: Vec<Result<RunResult, SimError>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(m, r)| {
                let seed = RunSeed {
                    seed: cfg.seed,
                    run: r as u64,
                };
                let res = run_once(
                    map,
                    &cfg.sim,
                    &slam[m],
                    &cfg.eval,
                    methods[m].associator,
                    seed,
                    clock,
                );
                progress(&Progress {
                    done: done.fetch_add(1, Ordering::Relaxed) + 1,
                    total,
                    method: methods[m].name,
                    run: r,
                });
                res
            })
            .collect()
    });
    let results: Vec<RunResult> = results.into_iter().collect::<Result<_, _>>()?;

    let mut summaries = Vec::with_capacity(methods.len());
    let mut rows = Vec::with_capacity(results.len());
    let bands = NeesBands::default();
    for (m, method) in methods.iter().enumerate() {
        let runs = &results[m * cfg.runs..(m + 1) * cfg.runs];
        for (r, res) in runs.iter().enumerate() {
            rows.push(run_row(method.name, r, res, &bands));
        }
        summaries.push(summarise(method.name, runs, cfg, map, &bands));
    }
    Ok(StudyResult {
        map: map.name.clone(),
        landmarks: map.landmarks.len(),
        config: cfg.clone(),
        nees_bands: bands,
        methods: summaries,
        rows,
    })
}

fn abs_error(s: &super::run::StepRecord) -> [f64; 3] {
    let e = s.est_pose - s.true_pose;
    [e.x.abs(), e.y.abs(), wrap_angle(e.z).abs()]
}

fn mean_pose_error<'s>(steps: impl Iterator<Item = &'s super::run::StepRecord>) -> PoseError {
    let (mut n, mut sum) = (0usize, [0.0; 3]);
    for s in steps {
        let e = abs_error(s);
        for k in 0..3 {
            sum[k] += e[k];
        }
        n += 1;
    }
    if n == 0 {
        return PoseError::default();
    }
    let n = n as f64;
    PoseError {
        x: sum[0] / n,
        y: sum[1] / n,
        heading: sum[2] / n,
    }
}

fn jc_summaries(res: &[&RunResult], n_models: usize) -> Vec<JcSummary> {
    (0..n_models)
        .map(|k| {
            JcSummary::of(
                res.iter()
                    .flat_map(|r| r.steps.iter())
                    .filter_map(|s| s.jc.get(k).copied().flatten())
                    .collect::<Vec<_>>()
                    .iter(),
            )
        })
        .collect()
}

/// The control step where the run failed by ground truth: diverged or inconsistent,
/// whichever came first.
fn failed_at(r: &RunResult) -> Option<usize> {
    match (r.diverged_at, r.inconsistent_at) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// The control step of the detector's first alarm.
fn alarm_step(r: &RunResult) -> Option<usize> {
    r.steps.iter().find(|s| s.alarm).map(|s| s.step)
}

fn run_row(method: &str, run: usize, res: &RunResult, bands: &NeesBands) -> RunRow {
    RunRow {
        method: method.to_string(),
        run,
        control_steps: res.control_steps,
        observation_steps: res.steps.len(),
        counts: res.counts,
        rates: res.counts.rates(),
        duplicates: res.duplicates,
        clutter_features: res.clutter_features,
        map_size: res.map.len(),
        landmarks_seen: res.landmarks_seen,
        removed: res.removed,
        pose_error: mean_pose_error(res.steps.iter()),
        nees: NeesSummary::of(res.steps.iter().filter_map(|s| s.nees), bands),
        jc: jc_summaries(&[res], res.jc_models.len()),
        diverged_at: res.diverged_at,
        alarm_at: alarm_step(res),
        inconsistent_at: res.inconsistent_at,
        max_miss_share: res.detector.max_miss_share,
        max_nis_per_dof: res.detector.max_nis_per_dof,
        max_correction_per_dof: res.detector.max_correction_per_dof,
        revisits: res.detector.revisits,
        revisits_failed: res.detector.revisits_failed,
        max_revisit_failure_share: res.detector.max_revisit_failure_share,
        slam_wall_s: res.slam_time.as_secs_f64(),
        assoc_wall_s: res.assoc_time.as_secs_f64(),
        slam_cpu_s: res.slam_cpu.map(|d| d.as_secs_f64()),
        assoc_cpu_s: res.assoc_cpu.map(|d| d.as_secs_f64()),
        assoc_ms_max: res
            .steps
            .iter()
            .map(|s| s.assoc_time.as_secs_f64() * 1e3)
            .fold(0.0, f64::max),
        assoc_cpu_ms_max: res.assoc_cpu.map(|_| {
            res.steps
                .iter()
                .filter_map(|s| s.assoc_cpu)
                .map(|d| d.as_secs_f64() * 1e3)
                .fold(0.0, f64::max)
        }),
    }
}

/// The timing figures of a method's runs.
pub fn timing(runs: &[RunResult]) -> MethodTiming {
    let n = runs.len().max(1) as f64;
    let all_steps = || runs.iter().flat_map(|r| r.steps.iter());
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let cpu_known = !runs.is_empty() && runs.iter().all(|r| r.slam_cpu.is_some() && r.assoc_cpu.is_some());
    let mean_cpu = |f: fn(&RunResult) -> Option<Duration>| {
        cpu_known.then(|| runs.iter().filter_map(f).map(|d| d.as_secs_f64()).sum::<f64>() / n)
    };
    let step_cpu_stats = |f: fn(&super::run::StepRecord) -> Option<Duration>| {
        let v: Option<Vec<f64>> = all_steps().map(|s| f(s).map(ms)).collect();
        v.filter(|_| cpu_known).map(|v| TimeStats::of(&v))
    };
    MethodTiming {
        slam_wall_s: runs.iter().map(|r| r.slam_time.as_secs_f64()).sum::<f64>() / n,
        assoc_wall_s: runs.iter().map(|r| r.assoc_time.as_secs_f64()).sum::<f64>() / n,
        slam_cpu_s: mean_cpu(|r| r.slam_cpu),
        assoc_cpu_s: mean_cpu(|r| r.assoc_cpu),
        steps: StepTimes {
            assoc_ms: TimeStats::of(&all_steps().map(|s| ms(s.assoc_time)).collect::<Vec<_>>()),
            step_ms: TimeStats::of(&all_steps().map(|s| ms(s.step_time)).collect::<Vec<_>>()),
            assoc_cpu_ms: step_cpu_stats(|s| s.assoc_cpu),
            step_cpu_ms: step_cpu_stats(|s| s.step_cpu),
            preempted_steps: cpu_known
                .then(|| all_steps().filter(|s| s.preempted == Some(true)).count() as u64),
            search_stopped_steps: all_steps().filter(|s| s.search_stopped).count() as u64,
            max_nodes: all_steps().map(|s| s.nodes).max().unwrap_or(0),
        },
    }
}

fn summarise(
    name: &str,
    runs: &[RunResult],
    cfg: &StudyConfig,
    map: &SimMap,
    bands: &NeesBands,
) -> MethodSummary {
    let n_runs = runs.len();
    let per_run = |f: &dyn Fn(&RunResult) -> f64| -> f64 {
        if n_runs == 0 {
            0.0
        } else {
            runs.iter().map(f).sum::<f64>() / n_runs as f64
        }
    };
    let mut counts = Counts::default();
    for r in runs {
        counts += r.counts;
    }
    let all_steps = || runs.iter().flat_map(|r| r.steps.iter());
    let refs: Vec<&RunResult> = runs.iter().collect();
    let models: Vec<JcModel> = cfg.eval.jc_models.clone();
    let jc = jc_summaries(&refs, models.len())
        .into_iter()
        .zip(models)
        .map(|(summary, model)| JcCalibration { model, summary })
        .collect();

    let longest = runs.iter().map(|r| r.steps.len()).max().unwrap_or(0);
    let per_step = (0..longest)
        .map(|i| {
            let at: Vec<&super::run::StepRecord> = runs.iter().filter_map(|r| r.steps.get(i)).collect();
            let mut c = Counts::default();
            for s in &at {
                c += s.counts;
            }
            let k = at.len().max(1) as f64;
            let nees: Vec<f64> = at.iter().filter_map(|s| s.nees).collect();
            StepAverages {
                index: i,
                control_step: at.first().map_or(0, |s| s.step),
                runs: at.len(),
                counts: c,
                rates: c.rates(),
                pose_error: mean_pose_error(at.iter().copied()),
                map_size: at.iter().map(|s| s.map_size as f64).sum::<f64>() / k,
                nees: if nees.is_empty() {
                    0.0
                } else {
                    nees.iter().sum::<f64>() / nees.len() as f64
                },
                assoc_ms: at.iter().map(|s| s.assoc_time.as_secs_f64() * 1e3).sum::<f64>() / k,
            }
        })
        .collect();

    let example = runs.get(cfg.example_run).map(|r| ExampleRun {
        run: cfg.example_run,
        true_path: r.steps.iter().map(|s| s.true_pose.into()).collect(),
        est_path: r.steps.iter().map(|s| s.est_pose.into()).collect(),
        true_landmarks: map.landmarks.clone(),
        map: r.map.clone(),
    });

    MethodSummary {
        method: name.to_string(),
        runs: n_runs,
        counts,
        rates: counts.rates(),
        duplicates: per_run(&|r| r.duplicates as f64),
        clutter_features: per_run(&|r| r.clutter_features as f64),
        map_size: per_run(&|r| r.map.len() as f64),
        landmarks_seen: per_run(&|r| r.landmarks_seen as f64),
        features_created: per_run(&|r| r.features_created as f64),
        clutter_created: per_run(&|r| r.clutter_created as f64),
        explained: runs.iter().fold(Explained::default(), |mut e, r| {
            e += r.explained;
            e
        }),
        removed: RemovedMeans {
            clutter: per_run(&|r| r.removed.clutter as f64),
            duplicate: per_run(&|r| r.removed.duplicate as f64),
            landmark: per_run(&|r| r.removed.landmark as f64),
        },
        pose_error: mean_pose_error(all_steps()),
        nees: NeesSummary::of(all_steps().filter_map(|s| s.nees), bands),
        jc,
        detector: DetectorStats::of(runs.iter().map(|r| (r.diverged_at, alarm_step(r)))),
        detector_failed: DetectorStats::of(runs.iter().map(|r| (failed_at(r), alarm_step(r)))),
        timing: timing(runs),
        per_step,
        example,
    }
}

/// A row of the study's `runs.csv` before its per-model JC columns.
#[derive(Serialize, Default)]
struct RunCsvRow<'a> {
    method: &'a str,
    run: usize,
    control_steps: usize,
    observation_steps: usize,
    tp: u64,
    tn: u64,
    fp: u64,
    #[serde(rename = "fn")]
    fn_: u64,
    tpr: f64,
    tnr: f64,
    fpr: f64,
    fnr: f64,
    aa: f64,
    duplicates: usize,
    clutter_features: usize,
    map_size: usize,
    landmarks_seen: usize,
    removed_clutter: u64,
    removed_duplicate: u64,
    removed_landmark: u64,
    pose_err_x: f64,
    pose_err_y: f64,
    pose_err_heading: f64,
    nees_mean: f64,
    nees_share_two_sided_95: f64,
    nees_share_below_95: f64,
    diverged_at_step: Option<usize>,
    alarm_at_step: Option<usize>,
    inconsistent_at_step: Option<usize>,
    max_miss_share: f64,
    max_nis_per_dof: f64,
    max_correction_per_dof: f64,
    revisits: u32,
    revisits_failed: u32,
    max_revisit_failure_share: f64,
    slam_wall_s: f64,
    assoc_wall_s: f64,
    slam_cpu_s: Option<f64>,
    assoc_cpu_s: Option<f64>,
    assoc_ms_max: f64,
    assoc_cpu_ms_max: Option<f64>,
}

impl<'a> RunCsvRow<'a> {
    fn of(r: &'a RunRow) -> Self {
        RunCsvRow {
            method: &r.method,
            run: r.run,
            control_steps: r.control_steps,
            observation_steps: r.observation_steps,
            tp: r.counts.tp,
            tn: r.counts.tn,
            fp: r.counts.fp,
            fn_: r.counts.fn_,
            tpr: r.rates.tpr,
            tnr: r.rates.tnr,
            fpr: r.rates.fpr,
            fnr: r.rates.fnr,
            aa: r.rates.aa,
            duplicates: r.duplicates,
            clutter_features: r.clutter_features,
            map_size: r.map_size,
            landmarks_seen: r.landmarks_seen,
            removed_clutter: r.removed.clutter,
            removed_duplicate: r.removed.duplicate,
            removed_landmark: r.removed.landmark,
            pose_err_x: r.pose_error.x,
            pose_err_y: r.pose_error.y,
            pose_err_heading: r.pose_error.heading,
            nees_mean: r.nees.mean,
            nees_share_two_sided_95: r.nees.share_two_sided_95,
            nees_share_below_95: r.nees.share_below_95,
            diverged_at_step: r.diverged_at,
            alarm_at_step: r.alarm_at,
            inconsistent_at_step: r.inconsistent_at,
            max_miss_share: r.max_miss_share,
            max_nis_per_dof: r.max_nis_per_dof,
            max_correction_per_dof: r.max_correction_per_dof,
            revisits: r.revisits,
            revisits_failed: r.revisits_failed,
            max_revisit_failure_share: r.max_revisit_failure_share,
            slam_wall_s: r.slam_wall_s,
            assoc_wall_s: r.assoc_wall_s,
            slam_cpu_s: r.slam_cpu_s,
            assoc_cpu_s: r.assoc_cpu_s,
            assoc_ms_max: r.assoc_ms_max,
            assoc_cpu_ms_max: r.assoc_cpu_ms_max,
        }
    }
}

/// A row of the study's `steps.csv`: one method at one observation step.
#[derive(Serialize, Default)]
struct StepCsvRow<'a> {
    method: &'a str,
    index: usize,
    control_step: usize,
    runs: usize,
    tp: u64,
    tn: u64,
    fp: u64,
    #[serde(rename = "fn")]
    fn_: u64,
    tpr: f64,
    tnr: f64,
    fpr: f64,
    fnr: f64,
    pose_err_x: f64,
    pose_err_y: f64,
    pose_err_heading: f64,
    map_size: f64,
    nees: f64,
    assoc_ms: f64,
}

impl StudyResult {
    /// The per-run rows as CSV (one row per method and run; the JC columns per model
    /// last).
    pub fn runs_csv(&self) -> Result<String, SimError> {
        let jc_columns: Vec<String> = self
            .config
            .eval
            .jc_models
            .iter()
            .flat_map(|m| {
                [
                    format!("jc_{}_tested", m.name()),
                    format!("jc_{}_share", m.name()),
                ]
            })
            .collect();
        let rows = self.rows.iter().map(|r| {
            let jc =
                r.jc.iter()
                    .flat_map(|j| [j.tested.to_string(), j.share.to_string()])
                    .collect();
            (Vec::new(), RunCsvRow::of(r), jc)
        });
        let bytes = csv_with_columns(&[], &jc_columns, rows).map_err(|e| SimError::Export(e.to_string()))?;
        String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
    }

    /// The per-step averages of every method as CSV (Figs. 5, 6 and 8).
    pub fn steps_csv(&self) -> Result<String, SimError> {
        let rows = self.methods.iter().flat_map(|m| {
            m.per_step.iter().map(move |s| {
                let row = StepCsvRow {
                    method: &m.method,
                    index: s.index,
                    control_step: s.control_step,
                    runs: s.runs,
                    tp: s.counts.tp,
                    tn: s.counts.tn,
                    fp: s.counts.fp,
                    fn_: s.counts.fn_,
                    tpr: s.rates.tpr,
                    tnr: s.rates.tnr,
                    fpr: s.rates.fpr,
                    fnr: s.rates.fnr,
                    pose_err_x: s.pose_error.x,
                    pose_err_y: s.pose_error.y,
                    pose_err_heading: s.pose_error.heading,
                    map_size: s.map_size,
                    nees: s.nees,
                    assoc_ms: s.assoc_ms,
                };
                (Vec::new(), row, Vec::new())
            })
        });
        let bytes = csv_with_columns(&[], &[], rows).map_err(|e| SimError::Export(e.to_string()))?;
        String::from_utf8(bytes).map_err(|e| SimError::Export(e.to_string()))
    }
}
