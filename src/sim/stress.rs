//! The stress study (`vpslam stress`): the regimes where data association is hard —
//! dense maps, clutter, missed detections, noise — swept along named axes, with any methods
//! and runs per point, on the Monte Carlo machinery (common random numbers: run `k` of every
//! point and method uses the streams of `(seed, k)`).
//!
//! **Axes** (`--axis NAME=v1,v2,…`, several axes give their Cartesian product, the first
//! axis varying slowest):
//! - `density=k`: the map's landmark count × k ([`SimMap::densified`]: copies of the
//!   original landmarks within ±`density_jitter` m, drawn from the study seed);
//! - `clutter=λ`: Poisson mean of spurious detections per scan;
//! - `pd=p`: probability of detecting a visible landmark;
//! - `noise=s`: the measurement noise σr, σb scaled by s (the filter told the truth);
//! - `control_noise=s`: the control noise σV, σG scaled by s.
//!
//! **Bounded worst cases.** Every run first goes uncapped; a run that has not finished
//! within `point_timeout_s` (wall time) is stopped and run again with the anytime limit
//! `assoc.time_limit_ms = cap_ms` (JCBB's and OCDJCBB's searches return their best
//! hypothesis so far when it runs out). Such a run is *capped*: its times and decisions
//! depend on the machine; every result says how many of its runs were capped. A capped
//! run still going after another `point_timeout_s` (what is slow is then the filter
//! itself, e.g. the update of a map of thousands of features) is *abandoned*: its figures
//! cover the steps it did.
//!
//! **Scale out.** The (point, method, run) jobs, in that order, are dealt to `N` shards
//! round robin: shard `K/N` runs jobs `K−1, K−1+N, …` and writes a [`Partial`]. [`merge`]
//! checks that the partials are of one study (the same [`Fingerprint`]) and that every
//! shard is there once, and gives exactly the result of one unsharded run (apart from
//! measured times): everything is aggregated from per-run summaries in job order, and the
//! time quantiles from per-run histograms (`hdrhistogram`, 3 significant digits) merged in
//! that order.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use hdrhistogram::Histogram;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::map::SimMap;
use super::run::{run_once_until, Clock, EvalConfig, RunResult, SlamParams};
use super::simulator::RunSeed;
use super::{SimConfig, SimError};
use crate::assoc::{self, AssocConfig, Associator};
use crate::eval::metrics::{Counts, Explained, Rates, Removed};
use crate::eval::stats::TimeStats;
use crate::geometry::wrap_angle;
use crate::landmarks::LandmarkConfig;

/// A named axis of the sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisKind {
    Density,
    Clutter,
    Pd,
    Noise,
    ControlNoise,
}

impl AxisKind {
    pub const ALL: [AxisKind; 5] = [
        AxisKind::Density,
        AxisKind::Clutter,
        AxisKind::Pd,
        AxisKind::Noise,
        AxisKind::ControlNoise,
    ];

    pub fn name(self) -> &'static str {
        match self {
            AxisKind::Density => "density",
            AxisKind::Clutter => "clutter",
            AxisKind::Pd => "pd",
            AxisKind::Noise => "noise",
            AxisKind::ControlNoise => "control_noise",
        }
    }

    /// What the values mean, for axis labels.
    pub fn label(self) -> &'static str {
        match self {
            AxisKind::Density => "landmark density (× the map's)",
            AxisKind::Clutter => "clutter (mean spurious detections per scan)",
            AxisKind::Pd => "detection probability",
            AxisKind::Noise => "measurement noise (× σr, σb)",
            AxisKind::ControlNoise => "control noise (× σV, σG)",
        }
    }

    /// Checks one value; the message says what is wrong.
    fn check(self, v: f64) -> Result<(), String> {
        let ok = v.is_finite()
            && match self {
                AxisKind::Density => (1.0..=100.0).contains(&v),
                AxisKind::Clutter => (0.0..=1000.0).contains(&v),
                AxisKind::Pd => v > 0.0 && v <= 1.0,
                AxisKind::Noise | AxisKind::ControlNoise => v > 0.0 && v <= 100.0,
            };
        if ok {
            return Ok(());
        }
        Err(match self {
            AxisKind::Density => format!("density must be a factor in [1, 100], found {v}"),
            AxisKind::Clutter => format!("clutter must be a mean in [0, 1000] per scan, found {v}"),
            AxisKind::Pd => format!("pd must be a probability in (0, 1], found {v}"),
            _ => format!("{} must be a scale factor in (0, 100], found {v}", self.name()),
        })
    }
}

/// One axis and its values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    pub kind: AxisKind,
    pub values: Vec<f64>,
}

impl Axis {
    /// Parses `NAME=v1,v2,…`.
    pub fn parse(spec: &str) -> Result<Axis, String> {
        let (name, values) = spec
            .split_once('=')
            .ok_or_else(|| format!("--axis {spec}: expected NAME=v1,v2,… (e.g. density=1,2,4)"))?;
        // `detection-probability` is the name of simulate's and replay's flag.
        let name = match name.trim() {
            "detection-probability" => "pd",
            n => n,
        };
        let kind = AxisKind::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| {
                format!(
                    "--axis {spec}: unknown axis `{name}` (known: {})",
                    AxisKind::ALL.map(AxisKind::name).join(", ")
                )
            })?;
        let mut out = Vec::new();
        for v in values.split(',') {
            let v = v.trim();
            if v.is_empty() {
                return Err(format!("--axis {spec}: an empty value"));
            }
            let x: f64 = v
                .parse()
                .map_err(|_| format!("--axis {spec}: `{v}` is not a number"))?;
            kind.check(x).map_err(|e| format!("--axis {spec}: {e}"))?;
            out.push(x);
        }
        Ok(Axis { kind, values: out })
    }
}

/// Everything that defines a stress study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StressConfig {
    pub axes: Vec<Axis>,
    /// Method names (as `--assoc` takes them).
    pub methods: Vec<String>,
    pub assoc: AssocConfig,
    /// The simulation at the axes' neutral values (the axes change it point by point).
    pub sim: SimConfig,
    pub landmarks: LandmarkConfig,
    /// The full or the compressed EKF (`[ekf]`). Default full.
    #[serde(default)]
    pub ekf: crate::ekf::compressed::EkfConfig,
    /// The divergence detector (`[divergence]`).
    #[serde(default)]
    pub divergence: crate::slam::divergence::DivergenceConfig,
    pub runs: usize,
    pub seed: u64,
    /// The real-time budget a step is judged against (ms). Default 214.
    pub budget_ms: f64,
    /// Wall time (s) after which an uncapped run is stopped and run again capped.
    pub point_timeout_s: f64,
    /// The anytime limit of a capped run's associations (ms). Default: `budget_ms`.
    pub cap_ms: f64,
    /// The density axis's copies lie within ± this (m) of their original. Default 6.
    pub density_jitter: f64,
}

impl StressConfig {
    /// Checks the study; the message names what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.axes.is_empty() {
            return Err("give at least one --axis NAME=v1,v2,…".into());
        }
        let mut seen = Vec::new();
        for a in &self.axes {
            if seen.contains(&a.kind) {
                return Err(format!("--axis {} is given twice", a.kind.name()));
            }
            seen.push(a.kind);
            if a.values.is_empty() {
                return Err(format!("--axis {} has no values", a.kind.name()));
            }
            for v in &a.values {
                a.kind.check(*v)?;
            }
        }
        if self.methods.is_empty() {
            return Err("--assoc: no method".into());
        }
        if self.runs == 0 {
            return Err("--runs must be at least 1".into());
        }
        for (name, v) in [
            ("--budget-ms", self.budget_ms),
            ("--point-timeout", self.point_timeout_s),
            ("--cap-ms", self.cap_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, found {v}"));
            }
        }
        if !(self.density_jitter.is_finite() && self.density_jitter >= 0.0) {
            return Err(format!(
                "density_jitter must be >= 0, found {}",
                self.density_jitter
            ));
        }
        Ok(())
    }

    /// The points of the sweep: one value per axis, the first axis varying slowest.
    pub fn points(&self) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = vec![Vec::new()];
        for a in &self.axes {
            out = out
                .into_iter()
                .flat_map(|p| {
                    a.values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push(*v);
                        q
                    })
                })
                .collect();
        }
        out
    }

    /// The jobs `(point, method, run)` in study order.
    pub fn jobs(&self) -> Vec<(usize, usize, usize)> {
        let (np, nm) = (self.points().len(), self.methods.len());
        (0..np)
            .flat_map(|p| (0..nm).flat_map(move |m| (0..self.runs).map(move |r| (p, m, r))))
            .collect()
    }

    /// The map and simulation of `point`.
    pub fn at(&self, map: &SimMap, point: &[f64]) -> Result<(SimMap, SimConfig), SimError> {
        let mut sim = self.sim.clone();
        let mut m = None;
        for (a, &v) in self.axes.iter().zip(point) {
            match a.kind {
                AxisKind::Density => m = Some(map.densified(v, self.seed, self.density_jitter)?),
                AxisKind::Clutter => sim.clutter_mean = v,
                AxisKind::Pd => sim.detection_probability = v,
                AxisKind::Noise => {
                    sim.sigma_range *= v;
                    sim.sigma_bearing_deg *= v;
                }
                AxisKind::ControlNoise => {
                    sim.sigma_speed *= v;
                    sim.sigma_steering_deg *= v;
                }
            }
        }
        sim.validate()?;
        Ok((m.unwrap_or_else(|| map.clone()), sim))
    }
}

/// What makes partial results of one study: its configuration and its map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fingerprint {
    pub config: StressConfig,
    pub map: String,
    /// Landmarks of the map (before the density axis).
    pub landmarks: usize,
    /// The map's landmarks and way points (so a partial of another map with the same name
    /// does not merge).
    pub map_points: Vec<[f64; 2]>,
    pub version: String,
}

impl Fingerprint {
    pub fn of(cfg: &StressConfig, map: &SimMap) -> Fingerprint {
        Fingerprint {
            config: cfg.clone(),
            map: map.name.clone(),
            landmarks: map.landmarks.len(),
            map_points: map
                .landmarks
                .iter()
                .chain(&map.waypoints)
                .map(|p| [p.x, p.y])
                .collect(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }
}

/// A time histogram as the non-empty buckets `(highest value in the bucket, count)`, in ns.
pub type Buckets = Vec<(u64, u64)>;

/// Series of per-step times of one run, kept for merging.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSeries {
    pub sum_ms: f64,
    pub max_ms: f64,
    pub count: u64,
    pub buckets: Buckets,
}

impl TimeSeries {
    fn of(values_ms: impl Iterator<Item = f64>) -> TimeSeries {
        let mut h = new_histogram();
        let mut s = TimeSeries::default();
        for v in values_ms {
            s.sum_ms += v;
            s.max_ms = s.max_ms.max(v);
            s.count += 1;
            // Saturates at the histogram's top (an hour).
            let _ = h.record(((v * 1e6).round() as u64).max(1));
        }
        s.buckets = h
            .iter_recorded()
            .map(|b| (b.value_iterated_to(), b.count_at_value()))
            .collect();
        s
    }
}

fn new_histogram() -> Histogram<u64> {
    // 1 ns to an hour at 3 significant digits: valid constant bounds.
    #[allow(clippy::expect_used)]
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("valid histogram bounds")
}

/// The statistics of several runs' series, summed and merged in the order given.
fn merged_stats<'a>(series: impl Iterator<Item = &'a TimeSeries>) -> TimeStats {
    let mut h = new_histogram();
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0u64);
    for s in series {
        sum += s.sum_ms;
        max = max.max(s.max_ms);
        n += s.count;
        for &(v, c) in &s.buckets {
            let _ = h.record_n(v, c);
        }
    }
    if n == 0 {
        return TimeStats::default();
    }
    let q = |p: f64| h.value_at_quantile(p) as f64 / 1e6;
    TimeStats {
        total: sum,
        mean: sum / n as f64,
        p50: q(0.5),
        p95: q(0.95),
        p99: q(0.99),
        max,
    }
}

/// What one run of one point and method left: enough to aggregate exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub point: usize,
    pub method: usize,
    pub run: usize,
    /// Stopped at the point timeout and run again with the anytime limit.
    pub capped: bool,
    /// The capped run too was stopped at the point timeout, at this control step: the
    /// figures cover the steps before it.
    pub abandoned_at: Option<usize>,
    pub counts: Counts,
    pub explained: Explained,
    pub map_size: usize,
    pub landmarks_seen: usize,
    pub duplicates: usize,
    pub clutter_features: usize,
    pub removed: Removed,
    pub observation_steps: u64,
    /// Σ |error| in x, y, heading over the observation steps.
    pub pose_error_sum: [f64; 3],
    pub nees_sum: f64,
    pub nees_count: u64,
    pub assoc_ms: TimeSeries,
    pub step_ms: TimeSeries,
    pub assoc_cpu_ms: Option<TimeSeries>,
    pub step_cpu_ms: Option<TimeSeries>,
    /// Steps whose whole step (wall) time exceeded the budget, and those whose association did.
    pub over_budget_steps: u64,
    pub over_budget_assoc_steps: u64,
    #[serde(alias = "budget_hit_steps")]
    pub search_stopped_steps: u64,
    pub max_nodes: u64,
    /// Wall time of the run (s), the uncapped attempt included.
    pub wall_s: f64,
}

impl RunSummary {
    fn of(
        job: (usize, usize, usize),
        r: &RunResult,
        capped: bool,
        budget_ms: f64,
        wall_s: f64,
    ) -> RunSummary {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        let mut pose = [0.0; 3];
        let (mut nees_sum, mut nees_count) = (0.0, 0u64);
        for s in &r.steps {
            let e = s.est_pose - s.true_pose;
            pose[0] += e.x.abs();
            pose[1] += e.y.abs();
            pose[2] += wrap_angle(e.z).abs();
            if let Some(n) = s.nees {
                nees_sum += n;
                nees_count += 1;
            }
        }
        let cpu_known = r
            .steps
            .iter()
            .all(|s| s.assoc_cpu.is_some() && s.step_cpu.is_some())
            && r.slam_cpu.is_some();
        RunSummary {
            point: job.0,
            method: job.1,
            run: job.2,
            capped,
            abandoned_at: r.aborted_at,
            counts: r.counts,
            explained: r.explained,
            map_size: r.map.len(),
            landmarks_seen: r.landmarks_seen,
            duplicates: r.duplicates,
            clutter_features: r.clutter_features,
            removed: r.removed,
            observation_steps: r.steps.len() as u64,
            pose_error_sum: pose,
            nees_sum,
            nees_count,
            assoc_ms: TimeSeries::of(r.steps.iter().map(|s| ms(s.assoc_time))),
            step_ms: TimeSeries::of(r.steps.iter().map(|s| ms(s.step_time))),
            assoc_cpu_ms: cpu_known
                .then(|| TimeSeries::of(r.steps.iter().filter_map(|s| s.assoc_cpu).map(ms))),
            step_cpu_ms: cpu_known.then(|| TimeSeries::of(r.steps.iter().filter_map(|s| s.step_cpu).map(ms))),
            over_budget_steps: r.steps.iter().filter(|s| ms(s.step_time) > budget_ms).count() as u64,
            over_budget_assoc_steps: r.steps.iter().filter(|s| ms(s.assoc_time) > budget_ms).count() as u64,
            search_stopped_steps: r.steps.iter().filter(|s| s.search_stopped).count() as u64,
            max_nodes: r.steps.iter().map(|s| s.nodes).max().unwrap_or(0),
            wall_s,
        }
    }
}

/// One shard's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Partial {
    /// Always [`PARTIAL_FORMAT`].
    pub format: String,
    pub fingerprint: Fingerprint,
    /// `(K, N)`: the K-th of N shards (K from 1).
    pub shard: (usize, usize),
    pub runs: Vec<RunSummary>,
}

/// The `format` of a partial result file.
pub const PARTIAL_FORMAT: &str = "vpslam-stress-partial-1";

/// Progress of a shard: runs done, of total.
pub struct Progress {
    pub done: usize,
    pub total: usize,
}

/// Runs shard `shard = (K, N)` of the study on `threads` worker threads (0: one per
/// core): the jobs `K−1, K−1+N, …` of [`StressConfig::jobs`].
pub fn run_shard(
    map: &SimMap,
    cfg: &StressConfig,
    shard: (usize, usize),
    threads: usize,
    clock: &dyn Clock,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<Partial, SimError> {
    cfg.validate().map_err(SimError::InvalidConfig)?;
    let (k, n) = shard;
    if n == 0 || k == 0 || k > n {
        return Err(SimError::InvalidConfig(format!(
            "shard {k}/{n}: K must be in 1..=N"
        )));
    }
    map.validate()?;
    let points = cfg.points();
    let worlds: Vec<(SimMap, SimConfig)> = points.iter().map(|p| cfg.at(map, p)).collect::<Result<_, _>>()?;
    let build = |budget: Option<f64>| -> Result<Vec<Box<dyn Associator>>, SimError> {
        cfg.methods
            .iter()
            .map(|m| {
                let c = AssocConfig {
                    time_limit_ms: budget.or(cfg.assoc.time_limit_ms),
                    ..cfg.assoc.clone()
                };
                assoc::build(m, &c).map_err(|e| SimError::InvalidConfig(e.to_string()))
            })
            .collect()
    };
    let free = build(None)?;
    let capped = build(Some(cfg.cap_ms))?;
    let eval = EvalConfig {
        jc_models: Vec::new(),
        ..EvalConfig::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| SimError::ThreadPool(e.to_string()))?;
    let jobs: Vec<(usize, usize, usize)> = cfg.jobs().into_iter().skip(k - 1).step_by(n).collect();
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    let timeout = Duration::from_secs_f64(cfg.point_timeout_s);
    let results: Vec<Result<RunSummary, SimError>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(p, m, r)| {
                let (world, sim) = &worlds[p];
                let seed = RunSeed {
                    seed: cfg.seed,
                    run: r as u64,
                };
                let slam = |budget: Option<f64>| SlamParams {
                    time_limit: budget.map(|ms| Duration::from_secs_f64(ms / 1e3)),
                    update_gate: cfg.assoc.update_gate_nis(),
                    landmarks: cfg.landmarks.clone(),
                    ekf: cfg.ekf,
                    divergence: cfg.divergence.clone(),
                    ..SlamParams::from_sim(sim)
                };
                let t0 = clock.now();
                let abort = || clock.now().saturating_sub(t0) > timeout;
                let first = run_once_until(
                    world,
                    sim,
                    &slam(cfg.assoc.time_limit_ms),
                    &eval,
                    free[m].as_ref(),
                    seed,
                    clock,
                    &abort,
                )?;
                let out = if first.aborted_at.is_some() {
                    // Again with the anytime limit, under the same time limit.
                    let t1 = clock.now();
                    let abort = || clock.now().saturating_sub(t1) > timeout;
                    let res = run_once_until(
                        world,
                        sim,
                        &slam(Some(cfg.cap_ms)),
                        &eval,
                        capped[m].as_ref(),
                        seed,
                        clock,
                        &abort,
                    )?;
                    let wall = clock.now().saturating_sub(t0).as_secs_f64();
                    Ok(RunSummary::of((p, m, r), &res, true, cfg.budget_ms, wall))
                } else {
                    let wall = clock.now().saturating_sub(t0).as_secs_f64();
                    Ok(RunSummary::of((p, m, r), &first, false, cfg.budget_ms, wall))
                };
                progress(&Progress {
                    done: done.fetch_add(1, Ordering::Relaxed) + 1,
                    total,
                });
                out
            })
            .collect()
    });
    Ok(Partial {
        format: PARTIAL_FORMAT.to_string(),
        fingerprint: Fingerprint::of(cfg, map),
        shard,
        runs: results.into_iter().collect::<Result<_, _>>()?,
    })
}

/// Combines the partial results of one study into its result. `names[i]` says where
/// partial `i` came from, for messages.
pub fn merge(partials: Vec<Partial>, names: &[String]) -> Result<StressResult, String> {
    let name = |i: usize| names.get(i).cloned().unwrap_or_else(|| format!("partial {i}"));
    let Some(first) = partials.first() else {
        return Err("no partial results to merge".into());
    };
    let fp = first.fingerprint.clone();
    let n = first.shard.1;
    let mut have = vec![None; n];
    for (i, p) in partials.iter().enumerate() {
        if p.format != PARTIAL_FORMAT {
            return Err(format!(
                "{}: not a partial result of `vpslam stress --shard` (format `{}`)",
                name(i),
                p.format
            ));
        }
        if p.fingerprint != fp {
            return Err(format!(
                "{}: a partial result of another study or configuration than {} (axes, methods, runs, seed, config, map or version differ)",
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
    let cfg = &fp.config;
    let mut runs: Vec<RunSummary> = partials.into_iter().flat_map(|p| p.runs).collect();
    runs.sort_by_key(|r| (r.point, r.method, r.run));
    let jobs = cfg.jobs();
    if runs.len() != jobs.len()
        || runs
            .iter()
            .zip(&jobs)
            .any(|(r, j)| (r.point, r.method, r.run) != *j)
    {
        return Err(format!(
            "the partial results hold {} runs where the study has {}: a shard is incomplete or of another run",
            runs.len(),
            jobs.len()
        ));
    }
    Ok(StressResult::of(fp, runs))
}

/// The figures of one point and method.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PointResult {
    /// The axis values, by axis name.
    pub axes: BTreeMap<String, f64>,
    pub method: String,
    pub runs: usize,
    /// Runs stopped at the point timeout and run again with the anytime limit.
    pub capped_runs: usize,
    /// Of those, runs stopped at the timeout again (the filter itself too slow, e.g. the
    /// update of a huge map): their figures cover the steps done.
    pub abandoned_runs: usize,
    pub counts: Counts,
    pub tpr: f64,
    pub tnr: f64,
    pub fpr: f64,
    pub fnr: f64,
    pub aa: f64,
    /// Means per run.
    pub map_size: f64,
    pub landmarks_seen: f64,
    pub duplicates: f64,
    pub clutter_features: f64,
    pub removed: f64,
    /// Mean absolute pose error over all observation steps (m, m, rad).
    pub pose_error: [f64; 3],
    pub nees: f64,
    /// Per observation step, over all runs: wall time (what a real-time system sees) and CPU
    /// time (where measured).
    pub assoc_ms: TimeStats,
    pub step_ms: TimeStats,
    pub assoc_cpu_ms: Option<TimeStats>,
    pub step_cpu_ms: Option<TimeStats>,
    /// Steps whose whole step exceeded the budget, and steps whose association did.
    pub over_budget_steps: u64,
    pub over_budget_assoc_steps: u64,
    /// Steps whose search the anytime limit stopped.
    pub search_stopped_steps: u64,
    /// The most interpretation-tree nodes tested in one frame.
    pub max_nodes: u64,
    pub fn_causes: crate::eval::metrics::FnCauses,
    pub fp_causes: crate::eval::metrics::FpCauses,
    /// Mean wall time of a run (s).
    pub run_wall_s: f64,
}

impl PointResult {
    /// The step is over the real-time budget: the uncapped worst step exceeds it, or the
    /// point was capped and the budget stopped a search.
    pub fn exceeds(&self, budget_ms: f64) -> bool {
        self.step_ms.max > budget_ms || (self.capped_runs > 0 && self.search_stopped_steps > 0)
    }
}

/// Where each method first exceeds the budget along one axis (the other axes at their
/// first values).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrontierRow {
    pub axis: String,
    pub method: String,
    /// The first value, going the way the axis gets harder (up; down for `pd`), at which
    /// the method's worst step exceeds the budget; `None`: not up to the hardest value tried.
    pub first_over: Option<f64>,
    /// The hardest value tried (the largest; the smallest for `pd`).
    pub hardest_tried: f64,
    /// Values at which some runs were capped.
    pub capped_at: Vec<f64>,
}

/// A study's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StressResult {
    pub fingerprint: Fingerprint,
    pub points: Vec<PointResult>,
    pub frontier: Vec<FrontierRow>,
    /// The per-run summaries, in job order.
    #[serde(skip)]
    pub runs: Vec<RunSummary>,
}

impl StressResult {
    fn of(fp: Fingerprint, runs: Vec<RunSummary>) -> StressResult {
        let cfg = &fp.config;
        let points = cfg.points();
        let nm = cfg.methods.len();
        let mut out = Vec::with_capacity(points.len() * nm);
        for (p, values) in points.iter().enumerate() {
            for (m, method) in cfg.methods.iter().enumerate() {
                let rs: Vec<&RunSummary> = runs.iter().filter(|r| r.point == p && r.method == m).collect();
                out.push(point_result(cfg, values, method, &rs));
            }
        }
        let frontier = frontier(cfg, &out);
        StressResult {
            fingerprint: fp,
            points: out,
            frontier,
            runs,
        }
    }

    /// The points along `axis` with every other axis at its first value, for `method`.
    pub fn along(&self, axis: usize, method: &str) -> Vec<(f64, &PointResult)> {
        along(&self.fingerprint.config, &self.points, axis, method)
    }
}

fn along<'p>(
    cfg: &StressConfig,
    points: &'p [PointResult],
    axis: usize,
    method: &str,
) -> Vec<(f64, &'p PointResult)> {
    points
        .iter()
        .filter(|p| p.method == method)
        .filter(|p| {
            cfg.axes
                .iter()
                .enumerate()
                .all(|(i, a)| i == axis || p.axes.get(a.kind.name()) == a.values.first())
        })
        .filter_map(|p| p.axes.get(cfg.axes[axis].kind.name()).map(|v| (*v, p)))
        .collect()
}

fn frontier(cfg: &StressConfig, points: &[PointResult]) -> Vec<FrontierRow> {
    let mut out = Vec::new();
    for (i, a) in cfg.axes.iter().enumerate() {
        for m in &cfg.methods {
            let mut line = along(cfg, points, i, m);
            // In the order the regime gets harder: more density, clutter or noise, fewer
            // detections.
            line.sort_by(|x, y| x.0.total_cmp(&y.0));
            if a.kind == AxisKind::Pd {
                line.reverse();
            }
            out.push(FrontierRow {
                axis: a.kind.name().to_string(),
                method: m.clone(),
                first_over: line
                    .iter()
                    .find(|(_, p)| p.exceeds(cfg.budget_ms))
                    .map(|(v, _)| *v),
                hardest_tried: line.last().map_or(f64::NAN, |(v, _)| *v),
                capped_at: line
                    .iter()
                    .filter(|(_, p)| p.capped_runs > 0)
                    .map(|(v, _)| *v)
                    .collect(),
            });
        }
    }
    out
}

fn point_result(cfg: &StressConfig, values: &[f64], method: &str, rs: &[&RunSummary]) -> PointResult {
    let n = rs.len().max(1) as f64;
    let mut counts = Counts::default();
    let mut explained = Explained::default();
    let (mut steps, mut pose, mut nees, mut nees_n) = (0u64, [0.0; 3], 0.0, 0u64);
    for r in rs {
        counts += r.counts;
        explained += r.explained;
        steps += r.observation_steps;
        for (acc, v) in pose.iter_mut().zip(r.pose_error_sum) {
            *acc += v;
        }
        nees += r.nees_sum;
        nees_n += r.nees_count;
    }
    let rates: Rates = counts.rates();
    let mean = |f: &dyn Fn(&RunSummary) -> f64| rs.iter().map(|r| f(r)).sum::<f64>() / n;
    let cpu = rs
        .iter()
        .all(|r| r.assoc_cpu_ms.is_some() && r.step_cpu_ms.is_some())
        && !rs.is_empty();
    PointResult {
        axes: cfg
            .axes
            .iter()
            .zip(values)
            .map(|(a, v)| (a.kind.name().to_string(), *v))
            .collect(),
        method: method.to_string(),
        runs: rs.len(),
        capped_runs: rs.iter().filter(|r| r.capped).count(),
        abandoned_runs: rs.iter().filter(|r| r.abandoned_at.is_some()).count(),
        counts,
        tpr: rates.tpr,
        tnr: rates.tnr,
        fpr: rates.fpr,
        fnr: rates.fnr,
        aa: rates.aa,
        map_size: mean(&|r| r.map_size as f64),
        landmarks_seen: mean(&|r| r.landmarks_seen as f64),
        duplicates: mean(&|r| r.duplicates as f64),
        clutter_features: mean(&|r| r.clutter_features as f64),
        removed: mean(&|r| r.removed.total() as f64),
        pose_error: if steps > 0 {
            pose.map(|v| v / steps as f64)
        } else {
            [0.0; 3]
        },
        nees: if nees_n > 0 { nees / nees_n as f64 } else { 0.0 },
        assoc_ms: merged_stats(rs.iter().map(|r| &r.assoc_ms)),
        step_ms: merged_stats(rs.iter().map(|r| &r.step_ms)),
        assoc_cpu_ms: cpu.then(|| merged_stats(rs.iter().filter_map(|r| r.assoc_cpu_ms.as_ref()))),
        step_cpu_ms: cpu.then(|| merged_stats(rs.iter().filter_map(|r| r.step_cpu_ms.as_ref()))),
        over_budget_steps: rs.iter().map(|r| r.over_budget_steps).sum(),
        over_budget_assoc_steps: rs.iter().map(|r| r.over_budget_assoc_steps).sum(),
        search_stopped_steps: rs.iter().map(|r| r.search_stopped_steps).sum(),
        max_nodes: rs.iter().map(|r| r.max_nodes).max().unwrap_or(0),
        fn_causes: explained.fn_causes,
        fp_causes: explained.fp_causes,
        run_wall_s: mean(&|r| r.wall_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_parse_and_reject_bad_values() {
        let a = Axis::parse("density=1,2, 4").expect("valid");
        assert_eq!((a.kind, a.values), (AxisKind::Density, vec![1.0, 2.0, 4.0]));
        assert_eq!(
            Axis::parse("control_noise=0.5").expect("valid").kind,
            AxisKind::ControlNoise
        );
        // simulate's flag name is an axis name too.
        assert_eq!(
            Axis::parse("detection-probability=0.9,0.7").expect("valid"),
            Axis::parse("pd=0.9,0.7").expect("valid")
        );
        for (bad, says) in [
            ("densty=1", "unknown axis `densty`"),
            ("density", "expected NAME=v1"),
            ("clutter=", "an empty value"),
            ("clutter=1,,2", "an empty value"),
            ("clutter=x", "`x` is not a number"),
            ("clutter=-1", "clutter must be"),
            ("pd=0", "pd must be a probability"),
            ("pd=1.5", "pd must be a probability"),
            ("density=0.5", "density must be"),
            ("noise=nan", "noise must be"),
        ] {
            let e = Axis::parse(bad).expect_err(bad);
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn histograms_merge_to_the_statistics_of_all_values() {
        let a = TimeSeries::of([1.0, 2.0, 3.0].into_iter());
        let b = TimeSeries::of((4..=100).map(f64::from));
        let s = merged_stats([&a, &b].into_iter());
        assert_eq!(s.total, 5050.0);
        assert_eq!(s.max, 100.0);
        assert!((s.mean - 50.5).abs() < 1e-12);
        // 3 significant digits.
        assert!((s.p50 - 50.0).abs() <= 0.1, "{}", s.p50);
        assert!((s.p99 - 99.0).abs() <= 0.1, "{}", s.p99);
        // Merging in another grouping gives the same statistics.
        let c = TimeSeries::of((1..=100).map(f64::from));
        assert_eq!(merged_stats([&c].into_iter()).p95, s.p95);
    }
}
