//! The command line, as clap derive structs.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::analysis::audit::{AuditClock, AuditOn};
use crate::smooth::{GraphLandmarks, KernelKind, LandmarkInit, NoiseSource, Start};

/// EKF-SLAM on the Sydney Victoria Park dataset with OCDJCBB, JCBB, SCNN and ICNN data
/// association; timing audit against the 214 ms laser period; GPS evaluation; the OCDJCBB
/// paper's simulation study.
#[derive(Debug, Parser)]
#[command(name = "vpslam", version, about, long_about = None)]
pub struct Cli {
    /// Quiet: no progress bar, no messages on stderr and no report on stdout (what `--json`
    /// asks for is still printed; errors and a missing input's warning still go to stderr). The files are written as
    /// without it; the exit status says how it went. Accepted by every subcommand.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Replay the dataset through EKF-SLAM with one association method.
    Replay(ReplayArgs),
    /// Replay with several methods and write a comparison table and plots.
    Compare(CompareArgs),
    /// Audit saved runs' per-step times against the budget (exit 1 on failure).
    Audit(AuditArgs),
    /// Draw the plots of saved runs without replaying.
    Plot(PlotArgs),
    /// Score saved runs' maps against the tree canopy of the satellite image; optionally
    /// search the georeference that fits their landmarks best.
    Canopy(CanopyArgs),
    /// Associate one frame given as JSON (predictions or state form) and print the answer.
    Associate(AssociateArgs),
    /// Run the ACFR tree detector over raw scans (LASER.txt format or a .mat with LASER/TLsr).
    Detect(DetectArgs),
    /// Report the dataset distributions found in a data folder (exit 2 when a file present
    /// cannot be read or no set is complete).
    Inspect(InspectArgs),
    /// The paper's simulation study: Monte Carlo runs with association ground truth.
    Simulate(SimulateArgs),
    /// The stress study: sweep density, clutter, detection probability or noise and see
    /// where each method leaves the real-time budget and how accurate it stays.
    Stress(StressArgs),
    /// Combine the partial results of `stress --shard` or `compare --runs --shard` into the
    /// study's outputs.
    Merge(MergeArgs),
    /// Print an evaluation protocol (the peers' presets) as configuration, or list them.
    Protocol(ProtocolArgs),
    /// Where two runs of the same data part ways: first differing pairings, path
    /// separation, GPS error over time; optionally every pairing re-tested under the joint
    /// and the block-diagonal (Eq. 9) covariance.
    Diff(DiffArgs),
    /// Draw one laser frame of a saved run: pose, local region, features, measurements,
    /// OPTICS groups and every decision with its reason (PNG and SVG; --json: the numbers).
    Frame(FrameArgs),
    /// Animate saved runs as a GIF: paths growing, each scan's rays coloured by decision,
    /// landmarks appearing, GPS fixes, clock and association time (side by side or overlaid).
    Animate(AnimateArgs),
    /// Smooth saved runs: batch least squares over the poses at the laser frames and the
    /// landmarks with the run's own associations (exit 1 when the solver does not converge).
    Smooth(SmoothArgs),
    /// Write a synthetic log with known truth: the real log's drive through a world of
    /// random trees, odometry and detections with the filter's noise (or a chosen model
    /// error), GPS = the true path; read it with `--data DIR`.
    Synthetic(SyntheticArgs),
}

/// Where the satellite image comes from (the commands that draw maps or score them).
#[derive(Debug, Args, Clone, Default)]
pub struct SatelliteArgs {
    /// Satellite image (PNG) to draw the maps over (default: `plot.satellite.file` of the
    /// configuration, else DATA/satellite/VictoriaParkSatellite.png when present); replay,
    /// compare and plot also score the map's canopy share on it. A file named here must be
    /// readable.
    #[arg(long, value_name = "PATH")]
    pub satellite: Option<PathBuf>,
    /// Draw the maps plain (replay, compare and plot then leave the canopy share out).
    #[arg(long, conflicts_with = "satellite")]
    pub no_satellite: bool,
}

/// Options shared by the commands that replay.
#[derive(Debug, Args, Clone)]
pub struct FilterArgs {
    /// Data folder (any of the three distributions).
    #[arg(long, default_value = "data/victoria-park")]
    pub data: PathBuf,
    /// Which distribution to read when the folder holds several.
    #[arg(long, value_parser = ["detections", "ascii", "matlab"])]
    pub format: Option<String>,
    /// Configuration file (TOML); see `config.toml` of any run for every key.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Time budget per step (ms).
    #[arg(long, default_value_t = 214.0)]
    pub budget_ms: f64,
    /// Check the covariance's health at every frame; stop at the first failure.
    #[arg(long)]
    pub check_health: bool,
    /// Use tentative landmarks that must be re-observed to stay (`--landmarks m-of-n`).
    #[arg(long)]
    pub tentative: bool,
    /// Landmark management policy (overrides the config's `[landmarks] policy`): none (the
    /// paper's protocol), m-of-n, quality or misses.
    #[arg(long, value_enum)]
    pub landmarks: Option<crate::landmarks::Policy>,
    /// The filter: full (every step updates the whole covariance) or compressed (the
    /// compressed EKF: steps update the local area, the whole map on leaving it; the same
    /// estimate). Overrides the config's `[ekf] mode`.
    #[arg(long, value_enum, value_name = "MODE")]
    pub ekf: Option<crate::ekf::compressed::EkfMode>,
    /// Reject, before the update, a pairing whose NIS under the EKF model is beyond
    /// χ²(2, CONFIDENCE) (e.g. 0.99). Overrides the config's `[assoc] update_gate`; default:
    /// every pairing the method makes is applied (the paper's protocol).
    #[arg(long, value_name = "CONFIDENCE")]
    pub update_gate: Option<f64>,
    /// Process only the first N laser frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// The poses trajectory.csv and trajectory.tum hold: laser (the start and each laser
    /// frame after its update) or odometry (also every odometry sample, ten times the
    /// rows). The GPS evaluation uses every odometry sample either way.
    #[arg(long, value_enum, default_value_t = crate::replay::TrajectoryRate::Laser, value_name = "RATE")]
    pub trajectory: crate::replay::TrajectoryRate,
    /// Print the written summary on stdout as JSON instead of the text one (`replay`:
    /// summary.json; `compare`: comparison.json, with --runs summary.json).
    #[arg(long)]
    pub json: bool,
    /// Set from the global `-q/--quiet`.
    #[arg(skip)]
    pub quiet: bool,
    #[command(flatten)]
    pub perturb: PerturbArgs,
}

/// The protocol a run is scored under and the perturbation of the log (`[perturb]` and
/// `[evaluation]` of the configuration; a flag overrides the configuration and the
/// protocol's preset).
#[derive(Debug, Args, Clone, Default)]
pub struct PerturbArgs {
    /// Score (and perturb) as a peer does: vpslam (the log as recorded, one rigid fit),
    /// phd-slam-3 (PHD-SLAM 3.0: 5 clutter per frame, known start, frames within 25 ms of a
    /// fix) or ttk4250 (the TTK4250 GTSAM reference: known start, nearest pose). `vpslam
    /// protocol NAME` prints the preset as configuration.
    #[arg(long, value_parser = crate::eval::protocol::PRESET_NAMES.to_vec(), value_name = "NAME")]
    pub protocol: Option<String>,
    /// Clutter injected into every laser frame: the Poisson mean per frame.
    #[arg(long, value_name = "LAMBDA")]
    pub clutter: Option<f64>,
    /// How clutter is spread: range (uniform in range and bearing, PHD-SLAM 3.0's) or area
    /// (uniform over the field of view's area).
    #[arg(long, value_parser = ["range", "area"])]
    pub clutter_density: Option<String>,
    /// Field of view: real detections farther than this (m) are cut; clutter is drawn inside.
    #[arg(long, value_name = "M")]
    pub fov_range: Option<f64>,
    /// Field of view: half angle about the laser's forward axis (degrees, in (0, 90]).
    #[arg(long, value_name = "DEG")]
    pub fov_half_angle: Option<f64>,
    /// Each real detection is kept with this probability (in (0, 1]; `--pd` as in `stress
    /// --axis pd=…`).
    #[arg(long, value_name = "P", visible_alias = "pd")]
    pub detection_probability: Option<f64>,
    /// Extra Gaussian noise on the real detections' ranges (m, σ).
    #[arg(long, value_name = "M")]
    pub range_noise: Option<f64>,
    /// Extra Gaussian noise on the real detections' bearings (degrees, σ).
    #[arg(long, value_name = "DEG")]
    pub bearing_noise: Option<f64>,
    /// Seed of the perturbation (a Monte Carlo study's run i uses seed + i).
    #[arg(long)]
    pub seed: Option<u64>,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub filter: FilterArgs,
    /// Association method: icnn, scnn, jcbb, ocdjcbb, ocdjcbb-wide (the local region
    /// reaching d behind the sensor) or an OCDJCBB ablation (ocdjcbb-noregion,
    /// ocdjcbb-nogroup, ocdjcbb-ekf, ocdjcbb-blockdiag, ocdjcbb-noaug).
    #[arg(long, default_value = "ocdjcbb")]
    pub assoc: String,
    /// Run folder (default `runs/METHOD`), replaced whole: a non-empty folder that is not
    /// a vpslam output is refused (--force replaces it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output folder even when it is not empty and is not a vpslam output
    /// (never the dataset's folder).
    #[arg(long)]
    pub force: bool,
    /// Write every frame's association problem (state form, one JSON per line) here.
    #[arg(long)]
    pub dump_problems: Option<PathBuf>,
    /// Record the replay for the rerun viewer into this file (`rerun FILE.rrd` opens it); its
    /// folder must exist. Needs a build with `--features rerun`.
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
    /// Also smooth the run (`vpslam smooth` with its defaults) into RUN/smooth.
    #[arg(long)]
    pub smooth: bool,
    #[command(flatten)]
    pub satellite: SatelliteArgs,
}

#[derive(Debug, Args)]
pub struct CompareArgs {
    #[command(flatten)]
    pub filter: FilterArgs,
    /// Comma-separated methods (any `--assoc` name).
    #[arg(long, default_value = "ocdjcbb,jcbb,scnn", value_delimiter = ',')]
    pub assoc: Vec<String>,
    /// Output folder: one run folder per method, comparison.md, comparison.json, plots/
    /// (with --runs: summary.json, tables.md, runs.csv, plots/). Replaced whole (no run
    /// of an earlier comparison stays); a non-empty folder that is not a vpslam output is
    /// refused (--force replaces it).
    #[arg(long, default_value = "runs/compare")]
    pub out: PathBuf,
    /// Replace the output folder even when it is not empty and is not a vpslam output
    /// (never the dataset's folder).
    #[arg(long)]
    pub force: bool,
    /// Monte Carlo on the real log: replay every method over N perturbation seeds (seed,
    /// seed + 1, …) and report the distribution of their errors under the protocol.
    #[arg(long, value_name = "N")]
    pub runs: Option<usize>,
    /// Worker threads of --runs (0: one per core). The results are the same for any number.
    #[arg(long, default_value_t = 0, value_name = "T")]
    pub threads: usize,
    /// Run only shard K of N of a --runs study (jobs dealt round robin) and write its
    /// partial result (partial.json) for `vpslam merge`.
    #[arg(long, value_name = "K/N", requires = "runs")]
    pub shard: Option<String>,
    /// Record every method's replay for the rerun viewer: DIR/METHOD.rrd, one recording per
    /// method (DIR is created; its parent must exist). Needs a build with `--features rerun`.
    #[arg(long, value_name = "DIR")]
    pub rerun: Option<PathBuf>,
    /// Also smooth every method's run (`vpslam smooth` with its defaults) into
    /// METHOD/smooth, and add the smoothed figures (smoothed.md, plots/smoothed_error.png).
    #[arg(long, conflicts_with = "runs")]
    pub smooth: bool,
    #[command(flatten)]
    pub satellite: SatelliteArgs,
}

#[derive(Debug, Args)]
pub struct AuditArgs {
    /// Run folders (written by `replay` or `compare`); a compare folder means its runs,
    /// and other entries (a glob's `comparison.json`, `plots/`) are named and skipped.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Time budget per step (ms).
    #[arg(long, default_value_t = 214.0)]
    pub budget_ms: f64,
    /// Fail (exit 1) when a run has more than N steps over budget.
    #[arg(long, default_value_t = 0)]
    pub max_over: usize,
    /// Which time to audit.
    #[arg(long, value_enum, default_value_t = AuditOn::Assoc)]
    pub on: AuditOn,
    /// Which clock is judged against the budget: wall time (what a real-time system sees)
    /// or the thread's CPU time (what the method costs).
    #[arg(long, value_enum, default_value_t = AuditClock::Wall)]
    pub clock: AuditClock,
    /// Fail (exit 1) when a step tests more than N interpretation-tree nodes (a
    /// deterministic gate, the same on any machine).
    #[arg(long)]
    pub max_nodes: Option<u64>,
    /// How many of the slowest steps to list.
    #[arg(long, default_value_t = 5)]
    pub worst: usize,
    /// Re-solve the K slowest frames (association time, on the audited clock): each frame
    /// is rebuilt exactly by replaying the run's data with its config and method.
    #[arg(long, value_name = "K")]
    pub retime: Option<usize>,
    /// Solves per re-timed frame.
    #[arg(long, default_value_t = 50, value_name = "R")]
    pub repeat: usize,
    /// Data folder for --retime (default: the one the run recorded).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Run folders (written by `replay` or `compare`); a compare folder means its runs,
    /// and other entries (a glob's `comparison.json`, `plots/`) are named and skipped.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output folder for the plots (a folder holding anything but pictures is refused
    /// unless --force).
    #[arg(long, default_value = "plots")]
    pub out: PathBuf,
    /// Write into the output folder even when it holds other files than pictures.
    #[arg(long)]
    pub force: bool,
    /// Time budget drawn on the timing plot (ms).
    #[arg(long, default_value_t = 214.0)]
    pub budget_ms: f64,
    /// Configuration file (TOML): its `[plot.satellite]` georeference is used.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Data folder whose satellite/ copy of the image is the default (default: the one the
    /// first run recorded, else data/victoria-park).
    #[arg(long)]
    pub data: Option<PathBuf>,
    #[command(flatten)]
    pub satellite: SatelliteArgs,
}

#[derive(Debug, Args)]
pub struct CanopyArgs {
    /// Run folders (written by `replay` or `compare`); a compare folder means its runs,
    /// and other entries (a glob's `comparison.json`, `plots/`) are named and skipped.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Satellite image (default: `plot.satellite.file`, else
    /// DATA/satellite/VictoriaParkSatellite.png).
    #[arg(long, value_name = "PATH")]
    pub satellite: Option<PathBuf>,
    /// Data folder whose satellite/ copy of the image is the default (default: the one the
    /// first run recorded, else data/victoria-park).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Configuration file (TOML): `[plot.satellite]` (georeference) and `[canopy]`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also search rotation (±3°), offset (±10 m) and scale (±4 %) of the georeference
    /// for the best fit of each run's landmarks to the canopy (coarse grid, then fine).
    #[arg(long)]
    pub fit: bool,
    /// Print the results as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct AssociateArgs {
    /// Problem file: one JSON problem, or JSON lines (one problem per line, as written by
    /// `replay --dump-problems`), each answered on its own output line.
    #[arg(long)]
    pub problem: PathBuf,
    /// Association method (any `--assoc` name; the predictions form takes icnn, scnn, jcbb).
    #[arg(long, default_value = "jcbb")]
    pub assoc: String,
    /// Solve each problem this many times and report the median time in `micros`.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Pretty-print (single problem only).
    #[arg(long)]
    pub pretty: bool,
}

#[derive(Debug, Args)]
pub struct DetectArgs {
    /// Raw scans: a file in the LASER.txt format (time, 361 ranges) or a .mat holding
    /// LASER and TLsr.
    pub file: PathBuf,
    /// Write the detections here (measurements.dat format) instead of stdout.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Data folder.
    #[arg(long, default_value = "data/victoria-park")]
    pub data: PathBuf,
    /// Print the inventory as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Map: `embedded` (generated by vpslam, no download), `webmap` or `densemap`
    /// (Bailey's, from --maps-dir), or a file: a .mat holding `lm` and `wp`, or
    /// `PREFIX` of `PREFIX_landmarks.csv` and `PREFIX_waypoints.csv`.
    #[arg(long, default_value = "embedded")]
    pub map: String,
    /// Where `webmap` and `densemap` are (`./data-fetch.sh --maps` puts them there).
    #[arg(long, default_value = "data/simulator")]
    pub maps_dir: PathBuf,
    /// Monte Carlo runs per method.
    #[arg(long, default_value_t = 50)]
    pub runs: usize,
    /// Study seed: run k is seeded from (seed, k), the same for every method.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Comma-separated methods (any `--assoc` name).
    #[arg(long, default_value = "ocdjcbb,jcbb,scnn", value_delimiter = ',')]
    pub assoc: Vec<String>,
    /// Output folder (default `runs/sim-MAP`), replaced whole.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output folder even when it is not empty and is not a vpslam output
    /// (never the dataset's folder).
    #[arg(long)]
    pub force: bool,
    /// Worker threads (0: one per core). Results do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Configuration (TOML) with optional tables [sim], [assoc], [eval], [landmarks], [ekf] and [divergence].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Mean number of clutter detections per scan (Poisson; overrides the config).
    #[arg(long)]
    pub clutter: Option<f64>,
    /// Probability of detecting a visible landmark (overrides the config; `--pd` as in
    /// `stress --axis pd=…`).
    #[arg(long, visible_alias = "pd")]
    pub detection_probability: Option<f64>,
    /// Tentative landmarks that must be re-observed to stay (`--landmarks m-of-n`).
    #[arg(long)]
    pub tentative: bool,
    /// Landmark management policy (overrides the config's `[landmarks] policy`): none (the
    /// paper's protocol), m-of-n, quality or misses.
    #[arg(long, value_enum)]
    pub landmarks: Option<crate::landmarks::Policy>,
    /// The filter: full (every step updates the whole covariance) or compressed (the
    /// compressed EKF: steps update the local area, the whole map on leaving it; the same
    /// estimate). Overrides the config's `[ekf] mode`.
    #[arg(long, value_enum, value_name = "MODE")]
    pub ekf: Option<crate::ekf::compressed::EkfMode>,
    /// The update gate (as for `replay`): reject a pairing beyond χ²(2, CONFIDENCE) of the
    /// EKF model before the update. Overrides the config's `[assoc] update_gate`.
    #[arg(long, value_name = "CONFIDENCE")]
    pub update_gate: Option<f64>,
    /// Skip the joint-compatibility calibration checks (faster).
    #[arg(long)]
    pub no_jc: bool,
    /// Check the covariance's health after every observation step.
    #[arg(long)]
    pub check_health: bool,
    /// Print the written summary.json on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Set from the global `-q/--quiet`.
    #[arg(skip)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct DiffArgs {
    /// The first run folder (e.g. runs/compare/ocdjcbb).
    pub a: PathBuf,
    /// The second run folder (e.g. runs/compare/ocdjcbb-blockdiag).
    pub b: PathBuf,
    /// How many of the first pairing differences to list.
    #[arg(long, default_value_t = 10)]
    pub first: usize,
    /// Replay run B and test each of its pairings under the joint covariance and under the
    /// paper's block-diagonal Eq. 9, at the state it had.
    #[arg(long)]
    pub covariance: bool,
    /// Data folder for --covariance (default: the one run B recorded).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Write diff.md, diff.json, covariance.csv and plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the comparison as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct StressArgs {
    /// A sweep axis `NAME=v1,v2,…` (repeat for several: their product): density=k (the
    /// map's landmarks × k), clutter=λ (spurious detections per scan), pd=p (detection
    /// probability; also detection-probability=p), noise=s (σr, σb × s), control_noise=s
    /// (σV, σG × s).
    #[arg(long = "axis", value_name = "NAME=v1,v2,…", required = true)]
    pub axes: Vec<String>,
    /// Map (as for `simulate`).
    #[arg(long, default_value = "embedded")]
    pub map: String,
    /// Where `webmap` and `densemap` are.
    #[arg(long, default_value = "data/simulator")]
    pub maps_dir: PathBuf,
    /// Comma-separated methods (any `--assoc` name).
    #[arg(long, default_value = "ocdjcbb,jcbb,scnn", value_delimiter = ',')]
    pub assoc: Vec<String>,
    /// Monte Carlo runs per point and method.
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Study seed (run k of every point and method uses the streams of (seed, k)).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (0: one per core). Results do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Configuration (TOML) with optional tables [sim], [assoc] and [landmarks].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Landmark management policy (overrides the config): none, m-of-n, quality, misses.
    #[arg(long, value_enum)]
    pub landmarks: Option<crate::landmarks::Policy>,
    /// The filter: full (every step updates the whole covariance) or compressed (the
    /// compressed EKF: steps update the local area, the whole map on leaving it; the same
    /// estimate). Overrides the config's `[ekf] mode`.
    #[arg(long, value_enum, value_name = "MODE")]
    pub ekf: Option<crate::ekf::compressed::EkfMode>,
    /// The real-time budget of a step (ms).
    #[arg(long, default_value_t = 214.0)]
    pub budget_ms: f64,
    /// Wall time (s) after which an uncapped run is stopped and run again with the anytime
    /// budget (--cap-ms).
    #[arg(long, default_value_t = 120.0)]
    pub point_timeout: f64,
    /// The anytime limit (ms) of a capped run's associations (default: --budget-ms).
    #[arg(long)]
    pub cap_ms: Option<f64>,
    /// Run only the K-th of N disjoint slices of the (point, method, run) jobs and write a
    /// partial result (partial.json) for `vpslam merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Output folder (default `runs/stress-MAP`), replaced whole.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output folder even when it is not empty and is not a vpslam output
    /// (never the dataset's folder).
    #[arg(long)]
    pub force: bool,
    /// Print the written summary.json on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Set from the global `-q/--quiet`.
    #[arg(skip)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shards' output folders (each holding partial.json of `stress --shard` or of
    /// `compare --runs --shard`).
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Output folder of the merged study, replaced whole.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output folder even when it is not empty and is not a vpslam output
    /// (never the dataset's folder).
    #[arg(long)]
    pub force: bool,
    /// Print the written summary.json on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Set from the global `-q/--quiet`.
    #[arg(skip)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct ProtocolArgs {
    /// The preset to print (without: list them).
    #[arg(value_parser = crate::eval::protocol::PRESET_NAMES.to_vec())]
    pub name: Option<String>,
}

#[derive(Debug, Args)]
pub struct FrameArgs {
    /// Run folder (written by `replay` or `compare`).
    pub run: PathBuf,
    /// The laser frame to draw (0-based: the row of steps.csv, `frame` of decisions.csv).
    #[arg(long, required_unless_present = "time", conflicts_with = "time")]
    pub frame: Option<usize>,
    /// Or the first laser frame at or after this log time (s: `time` of steps.csv, as
    /// `animate --from/--to` take it).
    #[arg(long, value_name = "SECONDS")]
    pub time: Option<f64>,
    /// Picture to write: `F.png` or `F.svg` writes both F.png and F.svg (default
    /// `frame_N.png` and `frame_N.svg` in the current folder).
    #[arg(long, value_name = "F.png")]
    pub out: Option<PathBuf>,
    /// Take the frame's state from this file of `replay --dump-problems` (one line per
    /// frame with measurements) instead of rebuilding it by replaying the run.
    #[arg(long, value_name = "FILE")]
    pub problems: Option<PathBuf>,
    /// Data folder to rebuild the frame from (default: the one the run recorded).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Print the frame's explanation as JSON on stdout (pictures only with --out).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub satellite: SatelliteArgs,
}

#[derive(Debug, Args)]
pub struct AnimateArgs {
    /// Run folders (written by `replay` or `compare`).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// The GIF to write.
    #[arg(long, default_value = "replay.gif")]
    pub out: PathBuf,
    /// Log time between pictures (s).
    #[arg(long, default_value_t = 2.0, value_name = "SECONDS")]
    pub every: f64,
    /// Pictures per second when played.
    #[arg(long, default_value_t = 10.0, value_name = "N")]
    pub fps: f64,
    /// Several runs side by side, or overlaid in one panel.
    #[arg(long, value_enum, default_value_t = crate::plot::animate::Layout::Side)]
    pub layout: crate::plot::animate::Layout,
    /// First log time to show (s; the state before it is drawn in the first picture).
    #[arg(long, value_name = "SECONDS")]
    pub from: Option<f64>,
    /// Last log time to show (s).
    #[arg(long, value_name = "SECONDS")]
    pub to: Option<f64>,
    /// Width of the picture (px; default 1620 side by side, 800 for one panel).
    #[arg(long)]
    pub width: Option<u32>,
    /// Data folder whose satellite/ copy of the image is the default (default: the one the
    /// first run recorded).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Configuration file (TOML) whose `[plot.satellite]` georeference is used (default:
    /// the first run's config.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub satellite: SatelliteArgs,
}

/// `vpslam smooth`.
#[derive(Debug, Args)]
pub struct SmoothArgs {
    /// Run folders (written by `replay` or `compare`).
    #[arg(required_unless_present = "gtsam_dataset")]
    pub runs: Vec<PathBuf>,
    /// Output folder (default RUN/smooth; with several runs, one folder per run in it, named
    /// after the run's folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Data folder (default: the one the run recorded).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The first pose: held at the filter's (fixed) or free with a prior there.
    #[arg(long, value_enum, default_value_t = Start::Fixed)]
    pub start: Start,
    /// σ of the prior with `--start prior`: x (m), y (m), heading (deg).
    #[arg(long, value_delimiter = ',', default_values_t = [0.1, 0.1, 0.1], value_name = "X,Y,DEG")]
    pub prior_sigma: Vec<f64>,
    /// Robust kernel on the range-bearing factors.
    #[arg(long, value_enum)]
    pub robust: Option<KernelKind>,
    /// The kernel's width k (σ units of the 2-D residual); default √χ²₂(0.95) = 2.448.
    #[arg(long, requires = "robust")]
    pub robust_width: Option<f64>,
    /// Landmarks' initial values: the filter's estimates or their first measurement.
    #[arg(long, value_enum, default_value_t = LandmarkInit::Ekf)]
    pub landmark_init: LandmarkInit,
    /// Which landmarks the graph holds: every one the run created, or only those in its
    /// final map (the pairings with landmarks its management removed left out).
    #[arg(long, value_enum, default_value_t = GraphLandmarks::All)]
    pub graph_landmarks: GraphLandmarks,
    /// The noise model: the run's σ, or those σ calibrated on the smoother's own
    /// residuals (variance-component estimation: odometry, range and bearing rescaled
    /// until each group's variance factor is 1).
    #[arg(long, value_enum, default_value_t = NoiseSource::Run, conflicts_with = "gtsam_dataset")]
    pub noise: NoiseSource,
    /// A bias common to every measured range, taken off before smoothing: a number (m), or
    /// `estimate` (the maximum-likelihood value with the σ held: the bias in [−1, 1] m
    /// whose smoothed cost is lowest, by golden-section search; not with `--noise
    /// calibrated`). Default 0.
    #[arg(
        long,
        value_name = "M|estimate",
        allow_hyphen_values = true,
        conflicts_with = "gtsam_dataset"
    )]
    pub range_bias: Option<String>,
    /// A bias common to every measured bearing (the laser's yaw against the vehicle's
    /// axis), taken off before smoothing: a number (deg), or `estimate` (as
    /// `--range-bias`, over [−3°, 3°]; with both estimated, the two in turn until neither
    /// moves). Default 0.
    #[arg(
        long,
        value_name = "DEG|estimate",
        allow_hyphen_values = true,
        conflicts_with = "gtsam_dataset"
    )]
    pub bearing_bias: Option<String>,
    /// How long before its stamp each scan was taken (a laser that stamps a scan on
    /// arrival): the poses are put that much earlier among the odometry, beyond the run's
    /// own `[sensor] laser_delay_s`. A number (s), or `estimate` (as `--range-bias`, over
    /// [−0.3, 0.3] s to 1 ms; with a bias also estimated, in turn). Default 0.
    #[arg(
        long,
        value_name = "S|estimate",
        allow_hyphen_values = true,
        conflicts_with = "gtsam_dataset"
    )]
    pub laser_delay: Option<String>,
    /// σ added once per laser interval to the odometry covariance: x (m), y (m), heading
    /// (deg); keeps a stop's rank-one covariance invertible.
    #[arg(long, value_delimiter = ',', default_values_t = [0.001, 0.001, 0.01], value_name = "X,Y,DEG")]
    pub odometry_floor: Vec<f64>,
    /// Levenberg–Marquardt iterations (linearisations) before giving up (exit 1).
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Converged when an accepted step lowers the cost by less than this share of it.
    #[arg(long, default_value_t = 1e-10)]
    pub relative_tolerance: f64,
    /// Also write the problem (initial values included) for GTSAM's `readG2o` here.
    #[arg(long, value_name = "FILE")]
    pub export_graph: Option<PathBuf>,
    /// Instead of runs: solve a graph file in GTSAM's `load2D` format (GTSAM's own
    /// victoria_park.txt) from its initial values, with a prior Pose2(0,0,0), σ (0.3, 0.3,
    /// 0.1), on its first pose, as GTSAM's examples add.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["runs", "export_graph", "data"])]
    pub gtsam_dataset: Option<PathBuf>,
    /// With --gtsam-dataset: solve it this many times and report the median time.
    #[arg(long, default_value_t = 1, requires = "gtsam_dataset")]
    pub repeat: usize,
    /// Set from the global `-q/--quiet`.
    #[arg(skip)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct SyntheticArgs {
    /// The real log whose drive (odometry, laser and GPS times) the synthetic one follows.
    #[arg(long, default_value = "data/victoria-park")]
    pub data: PathBuf,
    /// Force a distribution of --data: detections, ascii or matlab.
    #[arg(long)]
    pub format: Option<String>,
    /// Output folder (a detections-format data folder, with truth.csv, trees.csv and
    /// synthetic.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Configuration file (TOML) whose `[vehicle]` geometry the truth is integrated with
    /// (default: the published one); replay the log with the same file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Odometry noise per sample: speed (m/s).
    #[arg(long, default_value_t = 0.8)]
    pub speed_noise: f64,
    /// Odometry noise per sample: steering (degrees).
    #[arg(long, default_value_t = 1.8)]
    pub steering_noise_deg: f64,
    /// Detection noise: range (m).
    #[arg(long, default_value_t = 1.5)]
    pub range_noise_m: f64,
    /// Detection noise: bearing (degrees).
    #[arg(long, default_value_t = 2.8)]
    pub bearing_noise_deg: f64,
    /// Probability that a visible tree is detected in a frame.
    #[arg(long, default_value_t = 0.9, visible_alias = "pd")]
    pub detection_probability: f64,
    /// Trees farther than this are not detected (m).
    #[arg(long, default_value_t = 40.0)]
    pub max_range_m: f64,
    /// Trees: darts per hectare of the path's bounding box, kept within --corridor-m of the
    /// path and --spacing-m of each other.
    #[arg(long, default_value_t = 45.0)]
    pub trees_per_ha: f64,
    #[arg(long, default_value_t = 35.0)]
    pub corridor_m: f64,
    #[arg(long, default_value_t = 5.0)]
    pub spacing_m: f64,
    /// White noise per axis on the GPS fixes (m); 0: GPS is the true path.
    #[arg(long, default_value_t = 0.0)]
    pub gps_noise_m: f64,
    /// Model error: recorded speed = this × true speed.
    #[arg(long, default_value_t = 1.0)]
    pub speed_scale: f64,
    /// Model error: recorded steering = true + this (degrees).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub steering_bias_deg: f64,
    /// Model error: detected range = true range + this (m).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub range_bias_m: f64,
    /// Model error: detected bearing = true bearing + this (degrees).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub bearing_bias_deg: f64,
    /// Model error: each tree's own range error, drawn once per tree from N(0, this²) (m).
    #[arg(long, default_value_t = 0.0)]
    pub tree_range_sd_m: f64,
    /// Model error: each scan is taken this long before its stamp (s): the detections are
    /// of the true pose then.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub laser_delay_s: f64,
}
