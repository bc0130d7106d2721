//! What the subcommands share: printing to stdout, the configuration, the data folder, the
//! satellite image, progress bars, and a saved run's context (what rebuilds its frames).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{FilterArgs, PerturbArgs, SatelliteArgs};
use crate::analysis::canopy::CanopyMask;
use crate::config::{CanopyConfig, Config, SatelliteConfig};
use crate::data::satellite::Satellite;
use crate::data::{self, DataFormat, Dataset};
use crate::eval::protocol;
use crate::replay::{self, io as runio};

/// `print!` that returns write errors instead of panicking; a closed stdout
/// (`vpslam … | head`) is not an error: the reader wants no more output.
macro_rules! out {
    ($($arg:tt)*) => {
        write_stdout(format_args!($($arg)*))?
    };
}

/// [`out!`] with a line break.
macro_rules! outln {
    ($($arg:tt)*) => {
        write_stdout(format_args!("{}\n", format_args!($($arg)*)))?
    };
}

/// The global `-q/--quiet`: reports on stdout and notes on stderr are left out.
static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub(super) fn set_quiet(q: bool) {
    QUIET.store(q, std::sync::atomic::Ordering::Relaxed);
}

pub(super) fn quiet() -> bool {
    QUIET.load(std::sync::atomic::Ordering::Relaxed)
}

/// Writes a report to stdout, unless `-q` (see [`write_json`] for what `--json` asks).
pub(super) fn write_stdout(args: std::fmt::Arguments<'_>) -> Result<()> {
    if quiet() {
        return Ok(());
    }
    write_data(args)
}

/// Writes `value` as pretty JSON on stdout, `-q` or not (`--json` asked for it).
pub(super) fn write_json<T: serde::Serialize>(value: &T) -> Result<()> {
    write_data(format_args!("{}\n", serde_json::to_string_pretty(value)?))
}

/// Prints a file the command wrote (its summary as JSON, for `--json`) on stdout.
pub(super) fn print_file(path: &std::path::Path) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    write_data(format_args!("{text}"))
}

/// Writes data the command was asked for (not a report) to stdout, `-q` or not.
pub(super) fn write_data(args: std::fmt::Arguments<'_>) -> Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_fmt(args) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}

/// The method names of an `--assoc` list, trimmed and lower-cased (as the methods read
/// them, so that folder names and tables agree); an empty, unknown or repeated name is an
/// error naming `flag`.
pub(super) fn method_names(flag: &str, names: &[String]) -> Result<Vec<String>> {
    let mut out: Vec<String> = Vec::new();
    for raw in names {
        let m = raw.trim().to_ascii_lowercase();
        if m.is_empty() {
            bail!(
                "{flag} `{}`: an empty method name (separate the methods with single commas)",
                names.join(",")
            );
        }
        if let Err(e) = crate::assoc::build(&m, &Default::default()) {
            bail!("{flag}: {e}");
        }
        if out.contains(&m) {
            bail!("{flag}: method `{m}` is given twice");
        }
        out.push(m);
    }
    Ok(out)
}

/// One method name of `--assoc` (see [`method_names`]).
pub(super) fn method_name(flag: &str, name: &str) -> Result<String> {
    Ok(method_names(flag, &[name.to_string()])?.remove(0))
}

/// Loads and validates the configuration of `--config` (defaults without it).
pub(super) fn load_config(f: &FilterArgs) -> Result<Config> {
    let mut cfg = match &f.config {
        Some(p) => Config::from_toml_file(p)?,
        None => Config::default(),
    };
    landmark_policy(&mut cfg.landmarks, f.tentative, f.landmarks)?;
    if let Some(mode) = f.ekf {
        cfg.ekf.mode = mode;
        cfg.validate("--ekf")?;
    }
    if let Some(c) = f.update_gate {
        cfg.assoc.update_gate = Some(c);
        cfg.validate("--update-gate")?;
    }
    if f.max_frames == Some(0) {
        bail!("--max-frames must be at least 1 (the number of laser frames to replay)");
    }
    if !(f.budget_ms.is_finite() && f.budget_ms > 0.0) {
        bail!(
            "--budget-ms must be a positive number of milliseconds, found {}",
            f.budget_ms
        );
    }
    apply_perturb_args(&mut cfg, &f.perturb)?;
    Ok(cfg)
}

/// `--tentative` and `--landmarks` over the configuration's `[landmarks]`: `--tentative`
/// is the older spelling of `--landmarks m-of-n`, so with another policy it is a usage
/// error. The policy in force is then written both ways (`policy`, and `tentative` true
/// exactly under M-of-N), so a run's `config.toml` says one thing.
pub(super) fn landmark_policy(
    cfg: &mut crate::landmarks::LandmarkConfig,
    tentative: bool,
    landmarks: Option<crate::landmarks::Policy>,
) -> Result<()> {
    use crate::landmarks::Policy;
    if let Some(p) = landmarks.filter(|p| tentative && *p != Policy::MOfN) {
        bail!(
            "--tentative means --landmarks m-of-n: it cannot be combined with --landmarks {}",
            p.name()
        );
    }
    let policy = match (tentative, landmarks) {
        (true, _) => Policy::MOfN,
        (false, Some(p)) => p,
        (false, None) => cfg.effective(),
    };
    *cfg = cfg.with_policy(policy);
    cfg.tentative = policy == Policy::MOfN;
    Ok(())
}

/// `--protocol` (its preset's `[perturb]` and `[evaluation]`), then the perturbation
/// flags, over the configuration; a bad value is an error naming its flag.
fn apply_perturb_args(cfg: &mut Config, a: &PerturbArgs) -> Result<()> {
    use crate::data::perturb::ClutterDensity;
    if let Some(name) = &a.protocol {
        let p =
            protocol::preset(name).ok_or_else(|| anyhow::anyhow!("--protocol {name}: unknown protocol"))?;
        cfg.perturb = p.perturb;
        cfg.evaluation = p.evaluation;
    }
    let p = &mut cfg.perturb;
    let flags: [(&str, Option<f64>, &mut f64); 4] = [
        ("--clutter", a.clutter, &mut p.clutter),
        (
            "--detection-probability",
            a.detection_probability,
            &mut p.detection_probability,
        ),
        ("--range-noise", a.range_noise, &mut p.range_noise_m),
        ("--bearing-noise", a.bearing_noise, &mut p.bearing_noise_deg),
    ];
    let mut given: Vec<(&str, &str)> = Vec::new();
    for (flag, v, field) in flags {
        if let Some(v) = v {
            *field = v;
            given.push((flag, ""));
        }
    }
    if let Some(r) = a.fov_range {
        p.fov_range_m = Some(r);
    }
    if let Some(h) = a.fov_half_angle {
        p.fov_half_angle_deg = Some(h);
    }
    if let Some(d) = &a.clutter_density {
        p.clutter_density = if d == "area" {
            ClutterDensity::Area
        } else {
            ClutterDensity::Range
        };
    }
    if let Some(s) = a.seed {
        p.seed = s;
    }
    if let Err((field, message)) = cfg.perturb.check() {
        let flag = match field {
            "perturb.clutter" => Some("--clutter"),
            "perturb.detection_probability" => Some("--detection-probability"),
            "perturb.fov_range_m" => Some("--fov-range"),
            "perturb.fov_half_angle_deg" => Some("--fov-half-angle"),
            "perturb.range_noise_m" => Some("--range-noise"),
            "perturb.bearing_noise_deg" => Some("--bearing-noise"),
            _ => None,
        };
        let by_flag = match field {
            "perturb.fov_range_m" => a.fov_range.is_some(),
            "perturb.fov_half_angle_deg" => a.fov_half_angle.is_some(),
            _ => flag.is_some_and(|f| given.iter().any(|(g, _)| *g == f)),
        };
        match (flag, by_flag) {
            (Some(flag), true) => bail!("{flag}: {message}"),
            _ => bail!("configuration: {field}: {message}"),
        }
    }
    Ok(())
}

/// Checks that the run's protocol can be applied to `data`: a known start needs the
/// log's first GPS fix at the start of the log (it is the start pose).
pub(super) fn check_protocol(cfg: &Config, data: &Dataset) -> Result<()> {
    if let Err(message) = protocol::check_start(data, &cfg.evaluation) {
        bail!("protocol `{}`: {message}", cfg.evaluation.protocol);
    }
    Ok(())
}

/// The error for a `--data` path that is a file rather than a folder.
pub(super) fn data_is_a_file(path: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "{}: is a file, not a data folder: pass the folder holding it with --data",
        path.display()
    )
}

pub(super) fn load_data(f: &FilterArgs) -> Result<Dataset> {
    load_data_dir(&f.data, f.format.as_deref())
}

/// Loads the data folder `dir` (`--data`), in the distribution `format` names (`--format`).
pub(super) fn load_data_dir(dir: &Path, format: Option<&str>) -> Result<Dataset> {
    if dir.is_file() {
        return Err(data_is_a_file(dir));
    }
    if !dir.is_dir() {
        bail!(
            "data folder {} does not exist: run {} (or {} with a local copy) first, or pass --data DIR",
            dir.display(),
            data::fetch_hint(""),
            data::fetch_hint("--from DIR")
        );
    }
    if let Some(sub) = dataset_subfolder(dir) {
        bail!(
            "{}: holds no Victoria Park files, but its subfolder {} does: pass --data {}",
            dir.display(),
            sub.display(),
            sub.display()
        );
    }
    let format = match format {
        None => None,
        Some("detections") => Some(DataFormat::Detections),
        Some("ascii") => Some(DataFormat::Ascii),
        Some("matlab") => Some(DataFormat::Matlab),
        Some(other) => bail!("unknown --format {other}"),
    };
    Ok(data::load(dir, format)?)
}

/// For a `--data` folder that holds no file of the dataset but whose `victoria-park`
/// subfolder does (`--data data`, the parent): that subfolder.
pub(super) fn dataset_subfolder(dir: &Path) -> Option<PathBuf> {
    let holds = |d: &Path| {
        DataFormat::PRIORITY
            .iter()
            .any(|f| f.files().iter().any(|n| d.join(n).is_file()))
    };
    let sub = dir.join("victoria-park");
    (!holds(dir) && sub.is_dir() && holds(&sub)).then_some(sub)
}

/// The data folder's copy of the satellite image.
pub(super) fn default_satellite(data: &Path) -> PathBuf {
    data.join("satellite").join("VictoriaParkSatellite.png")
}

/// The image a command uses and the argument that named it (`None`: the default).
pub(super) fn satellite_path(
    flag: &Option<PathBuf>,
    cfg: &SatelliteConfig,
    data: &Path,
) -> (PathBuf, Option<&'static str>) {
    match (flag, &cfg.file) {
        (Some(p), _) => (p.clone(), Some("--satellite")),
        (None, Some(p)) => (p.clone(), Some("plot.satellite.file")),
        (None, None) => (default_satellite(data), None),
    }
}

/// The satellite image of a command, and the note to print when it finishes without one.
pub(super) struct SatelliteChoice {
    pub image: Option<Arc<Satellite>>,
    pub note: Option<String>,
}

impl SatelliteChoice {
    /// Prints the note (one line on stderr), after the command's own output: a failing
    /// command prints only its error.
    pub fn print_note(&self) {
        if let Some(n) = &self.note {
            eprintln!("{n}");
        }
    }
}

/// The satellite image for the maps and the canopy share: none with `--no-satellite`;
/// one named by `--satellite` or `plot.satellite.file` must load (else an error naming
/// it); the data folder's copy is used when it loads, and when it is missing or
/// unreadable the maps are drawn plain and a note says why. An image that does not fit
/// the georeference is an error either way.
pub(super) fn load_satellite(
    args: &SatelliteArgs,
    cfg: &SatelliteConfig,
    data: &Path,
) -> Result<SatelliteChoice> {
    if args.no_satellite {
        return Ok(SatelliteChoice {
            image: None,
            note: None,
        });
    }
    let (path, named) = satellite_path(&args.satellite, cfg, data);
    match Satellite::load(&path, cfg) {
        Ok(s) => Ok(SatelliteChoice {
            image: Some(Arc::new(s)),
            note: None,
        }),
        Err(e) if named.is_none() && e.is_unavailable() => Ok(SatelliteChoice {
            image: None,
            note: Some(format!(
                "note: satellite image {e}: maps drawn plain, no canopy share ({} fetches it; --no-satellite silences this)",
                data::fetch_hint("--satellite")
            )),
        }),
        Err(e) => match named {
            Some(flag) => bail!("{flag} {e}"),
            None => bail!("{e}"),
        },
    }
}

/// The canopy mask of the image, when there is one.
pub(super) fn canopy_mask(sat: &Option<Arc<Satellite>>, cfg: &CanopyConfig) -> Option<CanopyMask> {
    sat.as_deref().map(|s| CanopyMask::new(s, cfg.max_value))
}

pub(super) fn progress_bar(quiet: bool, label: &str) -> Option<ProgressBar> {
    if quiet || !std::io::stderr().is_terminal() {
        return None;
    }
    let pb = ProgressBar::new(0);
    let style =
        ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} frames {elapsed_precise} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(label.to_string());
    Some(pb)
}

/// Draws the plots of `runs` with a spinner on stderr (when it is a terminal and not
/// `-q`) that says what is being drawn and how long it took.
pub(super) fn draw_plots(
    runs: &[replay::io::SavedRun],
    opts: &crate::plot::PlotOptions,
) -> Result<Vec<(String, Vec<u8>)>> {
    let spinner = (!quiet() && std::io::stderr().is_terminal()).then(|| {
        let pb = ProgressBar::new_spinner();
        pb.set_style(
            ProgressStyle::with_template("{prefix:>8} {spinner} {msg} {elapsed_precise}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        pb.set_prefix("plots");
        pb.set_message(format!("drawing the plots of {} runs", runs.len()));
        pb.enable_steady_tick(std::time::Duration::from_millis(100));
        pb
    });
    let plots = crate::plot::all_with(runs, opts)?;
    if let Some(pb) = spinner {
        pb.finish_with_message(format!("{} files drawn", plots.len()));
    }
    Ok(plots)
}

/// What rebuilds a saved run's frames exactly: its configuration, its data and its method.
pub(super) struct RunContext {
    pub cfg: Config,
    pub data: Dataset,
    pub summary: replay::Summary,
}

impl RunContext {
    /// Reads `dir/summary.json` and `dir/config.toml` and loads the data folder the run
    /// recorded (or `data`); every missing piece is an error that names it.
    pub fn load(dir: &Path, data: Option<&Path>) -> Result<RunContext> {
        let summary = runio::read_summary(dir)?;
        let cfg_path = dir.join(runio::CONFIG);
        if !cfg_path.is_file() {
            bail!(
                "{}: no such file: the run folder lacks its configuration, which rebuilding its frames needs",
                cfg_path.display()
            );
        }
        let cfg = Config::from_toml_file(&cfg_path)?;
        let data_dir = match (data, &summary.data_dir) {
            (Some(d), _) => d.to_path_buf(),
            (None, Some(d)) => PathBuf::from(d),
            (None, None) => bail!(
                "{}: records no data folder (written before vpslam kept it): pass --data DIR",
                dir.join(runio::SUMMARY).display()
            ),
        };
        if !data_dir.is_dir() {
            bail!(
                "{}: the run's data folder {} does not exist: pass --data DIR",
                dir.display(),
                data_dir.display()
            );
        }
        let format = match summary.data_format.as_str() {
            "detections" => Some(DataFormat::Detections),
            "ascii" => Some(DataFormat::Ascii),
            "matlab" => Some(DataFormat::Matlab),
            _ => None,
        };
        let data = data::load(&data_dir, format).with_context(|| {
            format!(
                "{}: loading the run's data folder {}",
                dir.display(),
                data_dir.display()
            )
        })?;
        crate::assoc::build(&summary.assoc, &cfg.assoc)
            .with_context(|| format!("{}: the run's method", dir.join(runio::SUMMARY).display()))?;
        Ok(RunContext { cfg, data, summary })
    }
}
