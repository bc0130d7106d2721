//! The Victoria Park dataset in its three distributions, read into one event stream.
//!
//! | set | files | module |
//! |---|---|---|
//! | detections (RFS-SLAM) | `inputs.dat`, `measurements.dat`, `gps.dat` | [`detections`] |
//! | ACFR ASCII | `Sensors_manager.txt`, `DRS.txt`, `GPS.txt`, `LASER.txt` | [`ascii`] |
//! | MATLAB | `aa3_dr.mat`, `aa3_gpsx.mat`, `aa3_lsr2.mat` | [`matlab`] |
//!
//! [`load`] recognises a folder by its files and, unless told which, uses the first
//! complete set in the order detections > ascii > matlab (the detections set is complete
//! and needs no laser file; the raw sets need the tree detector run on every scan).
//! Events come in processing order: `Sensors_manager.txt` order for the ASCII set, else
//! merged by time with ties broken GPS, odometry, laser ([`merge_by_time`]). Times are
//! in seconds (the MATLAB set's milliseconds are converted); each set keeps its own
//! time origin (the MATLAB set's clock is 20.967 s ahead of the text sets').
//!
//! [`inspect`] reports what a folder holds (per file counts, time span, mean rate, or the
//! error), complete or not; [`Inventory`] prints as a table and serializes to JSON.
//!
//! Parsers never panic: bad input is a [`DataError`] naming the file as given, the
//! 1-based line and byte column, the field, what was expected and what was found, e.g.
//! ``DRS.txt:1207:14: steering: expected a number, found `nan` ``. Text rules: fields
//! separated by spaces/tabs, LF or CRLF, no header, exactly the set's column count,
//! finite decimal numbers, times never decreasing (equal times are kept in file order;
//! `measurements.dat` relies on them to group the detections of one scan).
//! Every `parse_*` entry point reads bytes (`&[u8]` or any `BufRead`) plus a file name
//! for messages; every `read_*` opens a path.
//!
//! Raw laser scans (the ASCII and MATLAB sets, or any file in their formats) are read here
//! ([`for_each_scan`]) and passed through the pure tree detector [`crate::detect::detect`];
//! the detector itself reads no files.
//!
//! The simulator's landmark maps are read by [`read_map_mat`] and [`read_map_csv`].

pub mod ascii;
pub mod detections;
pub mod maps;
pub mod matlab;
pub mod perturb;
pub mod satellite;
pub mod synthetic;
pub mod text;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub use crate::detect::Detection;
pub use maps::{read_map_csv, read_map_mat};
pub use matlab::{list_variables, read_numeric, NumericArray, VariableInfo};

/// One odometry sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Odometry {
    /// Time (s).
    pub time: f64,
    /// Speed of the rear-left encoder wheel (m/s).
    pub speed: f64,
    /// Steering angle (rad).
    pub steering: f64,
}

/// One laser frame and the trees detected in it (possibly none).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LaserFrame {
    pub time: f64,
    pub detections: Vec<Detection>,
    /// Per detection, whether it was injected (clutter, [`perturb`]); empty when none was.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub injected: Vec<bool>,
}

impl LaserFrame {
    /// A frame of real detections.
    pub fn new(time: f64, detections: Vec<Detection>) -> Self {
        LaserFrame {
            time,
            detections,
            injected: Vec::new(),
        }
    }

    /// Whether detection `i` was injected.
    pub fn is_injected(&self, i: usize) -> bool {
        self.injected.get(i).copied().unwrap_or(false)
    }
}

/// One GPS fix in local metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GpsFix {
    pub time: f64,
    pub x: f64,
    pub y: f64,
}

/// One event of the merged stream, in processing order.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Odometry(Odometry),
    Laser(LaserFrame),
    Gps(GpsFix),
}

/// Which distribution a data folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DataFormat {
    Detections,
    Ascii,
    Matlab,
}

/// A loaded dataset: the merged event stream.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub format: DataFormat,
    pub dir: PathBuf,
    pub events: Vec<Event>,
}

impl Dataset {
    /// The data with every laser frame at its stamp minus `delay` (s): a scan taken `delay`
    /// before the time it was stamped with (a laser that stamps a scan on arrival, after
    /// its transmission), re-merged with the odometry and GPS by [`merge_by_time`]. Zero
    /// (or −0) leaves the data as loaded, order included; any other delay orders every
    /// event by time, so an ASCII log's `Sensors_manager.txt` order (which may differ from
    /// the times' within its tolerance) is not kept. Used by the replay
    /// (`[sensor] laser_delay_s`) and the smoother (`vpslam smooth --laser-delay`), so both
    /// see the same frames.
    pub fn with_laser_delay(&self, delay: f64) -> std::borrow::Cow<'_, Dataset> {
        if delay == 0.0 {
            return std::borrow::Cow::Borrowed(self);
        }
        let (mut odometry, mut laser, mut gps) = (Vec::new(), Vec::new(), Vec::new());
        for e in &self.events {
            match e {
                Event::Odometry(o) => odometry.push(*o),
                Event::Laser(l) => laser.push(LaserFrame {
                    time: l.time - delay,
                    ..l.clone()
                }),
                Event::Gps(g) => gps.push(*g),
            }
        }
        std::borrow::Cow::Owned(Dataset {
            format: self.format,
            dir: self.dir.clone(),
            events: merge_by_time(odometry, laser, gps),
        })
    }
}

/// Everything that can go wrong reading a data folder. Messages start with the file (as
/// given) and, for text files, the 1-based line and byte column.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be opened or read.
    #[error("{}: {source}", file.display())]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file has no rows at all.
    #[error("{}: empty file, expected rows of {expected}", file.display())]
    Empty { file: PathBuf, expected: String },
    /// A field is not what its column must hold.
    #[error("{}:{line}:{column}: {field}: expected {expected}, found `{found}`", file.display())]
    Parse {
        file: PathBuf,
        line: usize,
        column: usize,
        field: String,
        expected: String,
        found: String,
    },
    /// A row has too few or too many fields.
    #[error(
        "{}:{line}:{column}: expected {expected} columns ({names}), found {found}",
        file.display()
    )]
    ColumnCount {
        file: PathBuf,
        line: usize,
        column: usize,
        expected: usize,
        found: usize,
        names: String,
    },
    /// A line exceeds [`text::MAX_LINE_BYTES`] (usually a binary file or missing line breaks).
    #[error("{}:{line}: line longer than {limit} bytes (not a text data file?)", file.display())]
    LineTooLong {
        file: PathBuf,
        line: usize,
        limit: usize,
    },
    /// A time is smaller than the one on an earlier line.
    #[error(
        "{}:{line}:{column}: time: {time} is earlier than {previous} on line {previous_line} \
         (times must not decrease)",
        file.display()
    )]
    TimeBackwards {
        file: PathBuf,
        line: usize,
        column: usize,
        time: f64,
        previous: f64,
        previous_line: usize,
    },
    /// A `Sensors_manager.txt` entry is inconsistent with the sensor file it points into.
    #[error("{}:{line}:{column}: {message}", file.display())]
    Order {
        file: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    /// A laser scan the tree detector rejects.
    #[error("{}: scan {scan}: {source}", file.display())]
    Scan {
        file: PathBuf,
        /// 1-based line (text) or row (MAT-file) of the scan.
        scan: usize,
        #[source]
        source: crate::detect::DetectError,
    },
    /// A MAT-file that is malformed or uses a feature this reader does not support.
    #[error("{}: byte {offset}: {message}", file.display())]
    Mat {
        file: PathBuf,
        offset: usize,
        message: String,
    },
    /// A MAT-file variable that is absent.
    #[error("{}: no variable `{name}` (variables: {available})", file.display())]
    MissingVariable {
        file: PathBuf,
        name: String,
        available: String,
    },
    /// A MAT-file variable of the wrong class, shape or contents.
    #[error("{}: variable `{name}`: {message}", file.display())]
    Variable {
        file: PathBuf,
        name: String,
        message: String,
    },
    /// A CSV map file that cannot be read.
    #[error("{}:{line}: {message}", file.display())]
    Csv {
        file: PathBuf,
        line: usize,
        message: String,
    },
    /// No complete data set in a folder (or not the requested one).
    #[error("{}: {message}", dir.display())]
    NoDataset { dir: PathBuf, message: String },
}

impl DataFormat {
    /// The order in which [`load`] picks a set when several are complete: the detections
    /// set first (complete, and needs no laser file), then ASCII, then MATLAB.
    pub const PRIORITY: [DataFormat; 3] = [DataFormat::Detections, DataFormat::Ascii, DataFormat::Matlab];

    /// The files of this set, all needed for [`load`].
    pub fn files(self) -> &'static [&'static str] {
        match self {
            DataFormat::Detections => &["inputs.dat", "measurements.dat", "gps.dat"],
            DataFormat::Ascii => &["Sensors_manager.txt", "DRS.txt", "GPS.txt", "LASER.txt"],
            DataFormat::Matlab => &["aa3_dr.mat", "aa3_gpsx.mat", "aa3_lsr2.mat"],
        }
    }

    /// Lower-case name (`detections`, `ascii`, `matlab`), as in `data-fetch.sh --set`.
    pub fn name(self) -> &'static str {
        match self {
            DataFormat::Detections => "detections",
            DataFormat::Ascii => "ascii",
            DataFormat::Matlab => "matlab",
        }
    }
}

impl fmt::Display for DataFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DataFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "detections" => Ok(DataFormat::Detections),
            "ascii" => Ok(DataFormat::Ascii),
            "matlab" => Ok(DataFormat::Matlab),
            _ => Err(format!(
                "unknown data format `{s}` (expected detections, ascii or matlab)"
            )),
        }
    }
}

impl Event {
    /// Time of the event (s).
    pub fn time(&self) -> f64 {
        match self {
            Event::Odometry(o) => o.time,
            Event::Laser(l) => l.time,
            Event::Gps(g) => g.time,
        }
    }
}

/// The command that fetches the data, `data-fetch.sh ARGS`, as a hint can give it: with
/// `./` when the current folder holds the script (the repository), its path in the
/// repository this binary was built from when that still holds it, else a plain word
/// that the script is in the vpslam repository.
pub fn fetch_hint(args: &str) -> String {
    let with = |script: &str| {
        if args.is_empty() {
            format!("`{script}`")
        } else {
            format!("`{script} {args}`")
        }
    };
    if Path::new("data-fetch.sh").is_file() {
        return with("./data-fetch.sh");
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fetch.sh");
    if built.is_file() {
        return with(&built.display().to_string());
    }
    format!("{} from the vpslam repository", with("data-fetch.sh"))
}

fn missing_files(dir: &Path, format: DataFormat) -> Vec<&'static str> {
    format
        .files()
        .iter()
        .copied()
        .filter(|f| !dir.join(f).is_file())
        .collect()
}

/// Loads the data set in `dir` as one event stream in processing order.
///
/// With `format = None` the first complete set in [`DataFormat::PRIORITY`] order is used
/// (detections > ascii > matlab). Events: for the ASCII set, `Sensors_manager.txt` order
/// (see [`ascii::merge_in_order`]); otherwise all streams merged by time ([`merge_by_time`]).
/// Laser frames of the detections set exist only for scans with at least one tree; the
/// ASCII and MATLAB sets give a frame (possibly empty) for every scan. Times in seconds.
pub fn load(dir: &Path, format: Option<DataFormat>) -> Result<Dataset, DataError> {
    if !dir.is_dir() {
        return Err(DataError::NoDataset {
            dir: dir.to_path_buf(),
            message: "not a folder".into(),
        });
    }
    let format = match format {
        Some(format) => {
            let missing = missing_files(dir, format);
            if !missing.is_empty() {
                return Err(DataError::NoDataset {
                    dir: dir.to_path_buf(),
                    message: format!(
                        "the {format} set is incomplete: missing {} (fetch it with {})",
                        missing.join(", "),
                        fetch_hint(&format!("--set {format}"))
                    ),
                });
            }
            format
        }
        None => match DataFormat::PRIORITY
            .into_iter()
            .find(|f| missing_files(dir, *f).is_empty())
        {
            Some(format) => format,
            None => return Err(no_complete_set(dir)),
        },
    };
    let file = |name: &str| dir.join(name);
    let events = match format {
        DataFormat::Detections => merge_by_time(
            detections::read_inputs(&file("inputs.dat"))?,
            detections::read_measurements(&file("measurements.dat"))?,
            detections::read_gps(&file("gps.dat"))?,
        ),
        DataFormat::Ascii => {
            let order_file = file("Sensors_manager.txt");
            let entries = ascii::read_sensors_manager(&order_file)?;
            let drs = ascii::read_drs(&file("DRS.txt"))?;
            let gps = ascii::read_gps(&file("GPS.txt"))?;
            let laser = ascii::read_laser(&file("LASER.txt"))?;
            ascii::merge_in_order(&order_file, &entries, &drs, &gps, &laser)?
        }
        DataFormat::Matlab => merge_by_time(
            matlab::read_dr(&file("aa3_dr.mat"))?,
            matlab::read_laser(&file("aa3_lsr2.mat"))?,
            matlab::read_gpsx(&file("aa3_gpsx.mat"))?,
        ),
    };
    Ok(Dataset {
        format,
        dir: dir.to_path_buf(),
        events,
    })
}

/// Calls `each(scan, time, ranges)` for every raw scan of a laser file, in file order: a
/// MAT-file holding `LASER` (N×361 uint16 cm, low 13 bits) and `TLsr` (ms) like
/// `aa3_lsr2.mat`, recognised by its name or MAT 5 header ([`matlab::is_mat_file`]);
/// otherwise a text file in `LASER.txt` format, whatever its name. `scan` is the 1-based
/// line (text) or row (MAT-file), `time` in seconds, `ranges` the
/// [`BEAMS`](crate::detect::BEAMS) ranges in metres. Returns the number of scans.
pub fn for_each_scan(
    path: &Path,
    each: impl FnMut(usize, f64, &[f64]) -> Result<(), DataError>,
) -> Result<usize, DataError> {
    if matlab::is_mat_file(path)? {
        matlab::for_each_scan(&matlab::read_bytes(path)?, path, each)
    } else {
        ascii::for_each_scan(text::open(path)?, path, each)
    }
}

/// The laser frame of one raw scan: the tree detector's detections; a scan it rejects is
/// a [`DataError::Scan`] naming `file` and `scan` (1-based line or row).
fn detect_frame(file: &Path, scan: usize, time: f64, ranges: &[f64]) -> Result<LaserFrame, DataError> {
    let detections = crate::detect::detect(ranges).map_err(|source| DataError::Scan {
        file: file.to_path_buf(),
        scan,
        source,
    })?;
    Ok(LaserFrame::new(time, detections))
}

fn no_complete_set(dir: &Path) -> DataError {
    let partial: Vec<String> = DataFormat::PRIORITY
        .into_iter()
        .filter(|f| missing_files(dir, *f).len() < f.files().len())
        .map(|f| format!("{f} set lacks {}", missing_files(dir, f).join(", ")))
        .collect();
    let message = if partial.is_empty() {
        format!(
            "no Victoria Park files found (run {}, or {})",
            fetch_hint(""),
            fetch_hint("--from DIR")
        )
    } else {
        format!("no complete data set: {}", partial.join("; "))
    };
    DataError::NoDataset {
        dir: dir.to_path_buf(),
        message,
    }
}

/// Merges time-sorted streams into one event stream ordered by time. At equal times the
/// order is GPS, odometry, laser — the order of ACFR's `Sensors_manager.txt` (sorted by
/// sensor code 1 GPS, 2 DRS, 3 LASER at equal times; 314 such ties in the real file), so
/// a laser frame is processed after the odometry sample of the same instant. Within a
/// stream the input order is kept.
pub fn merge_by_time(odometry: Vec<Odometry>, laser: Vec<LaserFrame>, gps: Vec<GpsFix>) -> Vec<Event> {
    let mut events = Vec::with_capacity(odometry.len() + laser.len() + gps.len());
    let mut odometry = odometry.into_iter().peekable();
    let mut laser = laser.into_iter().peekable();
    let mut gps = gps.into_iter().peekable();
    loop {
        let t_gps = gps.peek().map_or(f64::INFINITY, |g| g.time);
        let t_odo = odometry.peek().map_or(f64::INFINITY, |o| o.time);
        let t_las = laser.peek().map_or(f64::INFINITY, |l| l.time);
        let next = if gps.peek().is_some() && t_gps <= t_odo && t_gps <= t_las {
            gps.next().map(Event::Gps)
        } else if odometry.peek().is_some() && t_odo <= t_las {
            odometry.next().map(Event::Odometry)
        } else {
            laser.next().map(Event::Laser)
        };
        match next {
            Some(event) => events.push(event),
            None => break,
        }
    }
    events
}

/// What kind of records a file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stream {
    /// `Sensors_manager.txt`: the processing order.
    Order,
    Odometry,
    Laser,
    Gps,
}

impl Stream {
    fn name(self) -> &'static str {
        match self {
            Stream::Order => "order",
            Stream::Odometry => "odometry",
            Stream::Laser => "laser",
            Stream::Gps => "gps",
        }
    }
}

/// Entries per sensor in `Sensors_manager.txt`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SensorCounts {
    pub gps: usize,
    pub drs: usize,
    pub laser: usize,
}

/// Counts and times of one file.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StreamSummary {
    /// Rows of a text file, or samples of a MAT-file.
    pub rows: usize,
    /// Records: odometry samples, GPS fixes, order entries or laser frames.
    pub records: usize,
    /// Laser files: tree detections in all frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detections: Option<usize>,
    /// Laser files: frames with at least one detection.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_with_trees: Option<usize>,
    /// `Sensors_manager.txt`: entries per sensor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_sensor: Option<SensorCounts>,
    /// First and last time (s).
    pub first_time: f64,
    pub last_time: f64,
    /// (records − 1) / (last − first), Hz; `None` with fewer than 2 records or no span.
    pub mean_rate_hz: Option<f64>,
}

impl StreamSummary {
    fn new(rows: usize, times: impl Iterator<Item = f64>) -> Self {
        let mut records = 0;
        let (mut first, mut last) = (f64::NAN, f64::NAN);
        for t in times {
            if records == 0 {
                first = t;
            }
            last = t;
            records += 1;
        }
        let span = last - first;
        let mean_rate_hz = (records >= 2 && span > 0.0).then(|| (records - 1) as f64 / span);
        StreamSummary {
            rows,
            records,
            detections: None,
            frames_with_trees: None,
            per_sensor: None,
            first_time: if records == 0 { 0.0 } else { first },
            last_time: if records == 0 { 0.0 } else { last },
            mean_rate_hz,
        }
    }

    fn laser(frames: &[LaserFrame]) -> Self {
        let detections = frames.iter().map(|f| f.detections.len()).sum();
        let mut s = StreamSummary::new(frames.len(), frames.iter().map(|f| f.time));
        s.detections = Some(detections);
        s.frames_with_trees = Some(frames.iter().filter(|f| !f.detections.is_empty()).count());
        s
    }
}

/// One file of a set.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FileInventory {
    pub file: String,
    pub stream: Stream,
    pub present: bool,
    /// Counts, when the file is present and parses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<StreamSummary>,
    /// Why the file could not be read, or an inconsistency found in it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// One set found in a folder (at least one of its files is present).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SetInventory {
    pub format: DataFormat,
    /// All files present and readable.
    pub complete: bool,
    /// Files of the set that are absent.
    pub missing: Vec<String>,
    pub files: Vec<FileInventory>,
}

/// What a data folder holds ([`inspect`]); `Display` prints a table, serde gives JSON.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Inventory {
    pub dir: PathBuf,
    pub sets: Vec<SetInventory>,
    /// The set [`load`] would use without a format.
    pub selected: Option<DataFormat>,
}

fn file_inventory<T>(
    dir: &Path,
    name: &str,
    stream: Stream,
    read: impl FnOnce(&Path) -> Result<T, DataError>,
    summarize: impl FnOnce(&T) -> StreamSummary,
) -> (FileInventory, Option<T>) {
    let path = dir.join(name);
    let mut inv = FileInventory {
        file: name.to_string(),
        stream,
        present: path.is_file(),
        summary: None,
        error: None,
    };
    if !inv.present {
        return (inv, None);
    }
    match read(&path) {
        Ok(value) => {
            inv.summary = Some(summarize(&value));
            (inv, Some(value))
        }
        Err(e) => {
            inv.error = Some(e.to_string());
            (inv, None)
        }
    }
}

fn odometry_summary(v: &[Odometry]) -> StreamSummary {
    StreamSummary::new(v.len(), v.iter().map(|o| o.time))
}

fn gps_summary(v: &[GpsFix]) -> StreamSummary {
    StreamSummary::new(v.len(), v.iter().map(|g| g.time))
}

fn laser_summary(v: &[LaserFrame]) -> StreamSummary {
    StreamSummary::laser(v)
}

fn inspect_set(dir: &Path, format: DataFormat) -> SetInventory {
    let files = match format {
        DataFormat::Detections => {
            let (a, _) = file_inventory(
                dir,
                "inputs.dat",
                Stream::Odometry,
                detections::read_inputs,
                |v| odometry_summary(v),
            );
            let (b, _) = file_inventory(
                dir,
                "measurements.dat",
                Stream::Laser,
                detections::read_measurements,
                |v| {
                    let mut s = StreamSummary::laser(v);
                    s.rows = s.detections.unwrap_or(0);
                    s
                },
            );
            let (c, _) = file_inventory(dir, "gps.dat", Stream::Gps, detections::read_gps, |v| {
                gps_summary(v)
            });
            vec![a, b, c]
        }
        DataFormat::Ascii => {
            let (mut sm, entries) = file_inventory(
                dir,
                "Sensors_manager.txt",
                Stream::Order,
                ascii::read_sensors_manager,
                |v| {
                    let mut s = StreamSummary::new(v.len(), v.iter().map(|e| e.time));
                    let mut c = SensorCounts::default();
                    for e in v {
                        match e.sensor {
                            ascii::Sensor::Gps => c.gps += 1,
                            ascii::Sensor::Drs => c.drs += 1,
                            ascii::Sensor::Laser => c.laser += 1,
                        }
                    }
                    s.per_sensor = Some(c);
                    s
                },
            );
            let (drs_inv, drs) = file_inventory(dir, "DRS.txt", Stream::Odometry, ascii::read_drs, |v| {
                odometry_summary(v)
            });
            let (gps_inv, gps) =
                file_inventory(dir, "GPS.txt", Stream::Gps, ascii::read_gps, |v| gps_summary(v));
            let (laser_inv, laser) =
                file_inventory(dir, "LASER.txt", Stream::Laser, ascii::read_laser, |v| {
                    laser_summary(v)
                });
            if let Some(entries) = &entries {
                let order_file = dir.join("Sensors_manager.txt");
                let checked = match (&drs, &gps, &laser) {
                    // Everything parsed: the same check as `load`.
                    (Some(d), Some(g), Some(l)) => {
                        ascii::merge_in_order(&order_file, entries, d, g, l).map(|_| ())
                    }
                    _ => {
                        let lens = [
                            gps.as_ref().map(Vec::len),
                            drs.as_ref().map(Vec::len),
                            laser.as_ref().map(Vec::len),
                        ];
                        ascii::check_indices(&order_file, entries, lens)
                    }
                };
                if let Err(e) = checked {
                    sm.error = Some(e.to_string());
                }
            }
            vec![sm, drs_inv, gps_inv, laser_inv]
        }
        DataFormat::Matlab => {
            let (a, _) = file_inventory(dir, "aa3_dr.mat", Stream::Odometry, matlab::read_dr, |v| {
                odometry_summary(v)
            });
            let (b, _) = file_inventory(dir, "aa3_gpsx.mat", Stream::Gps, matlab::read_gpsx, |v| {
                gps_summary(v)
            });
            let (c, _) = file_inventory(dir, "aa3_lsr2.mat", Stream::Laser, matlab::read_laser, |v| {
                laser_summary(v)
            });
            vec![a, b, c]
        }
    };
    let missing: Vec<String> = files
        .iter()
        .filter(|f| !f.present)
        .map(|f| f.file.clone())
        .collect();
    let complete = files.iter().all(|f| f.present && f.error.is_none());
    SetInventory {
        format,
        complete,
        missing,
        files,
    }
}

/// Reports every set found in `dir` (complete or not): per file, record counts, time span
/// and mean rate, or why it could not be read; missing files are listed. Errors only if
/// `dir` is not a folder.
pub fn inspect(dir: &Path) -> Result<Inventory, DataError> {
    if !dir.is_dir() {
        return Err(DataError::NoDataset {
            dir: dir.to_path_buf(),
            message: "not a folder".into(),
        });
    }
    let sets: Vec<SetInventory> = DataFormat::PRIORITY
        .into_iter()
        .filter(|f| missing_files(dir, *f).len() < f.files().len())
        .map(|f| inspect_set(dir, f))
        .collect();
    let selected = sets.iter().find(|s| s.complete).map(|s| s.format);
    Ok(Inventory {
        dir: dir.to_path_buf(),
        sets,
        selected,
    })
}

impl Inventory {
    /// What makes this folder unusable, as one line, or `None` when every file present
    /// reads and a set is complete: the first file present that could not be read or is
    /// inconsistent (its error, naming the file; and how many more), and whether `load`
    /// still has a complete set; without such files, why no set is complete.
    pub fn problem(&self) -> Option<String> {
        let errors: Vec<&str> = self
            .sets
            .iter()
            .flat_map(|s| &s.files)
            .filter_map(|f| f.error.as_deref())
            .collect();
        let Some(first) = errors.first() else {
            return match self.selected {
                Some(_) => None,
                None => Some(no_complete_set(&self.dir).to_string()),
            };
        };
        let more = match errors.len() {
            1 => String::new(),
            n => format!(" (and {} more files with errors)", n - 1),
        };
        let verdict = match self.selected {
            Some(format) => format!("; load would use the complete {format} set"),
            None => "; no complete set: load will fail".to_string(),
        };
        Some(format!("{first}{more}{verdict}"))
    }
}

impl fmt::Display for Inventory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "data folder {}", self.dir.display())?;
        if self.sets.is_empty() {
            writeln!(f, "  no Victoria Park files (expected one of the sets:")?;
            for format in DataFormat::PRIORITY {
                writeln!(f, "    {format}: {}", format.files().join(", "))?;
            }
            return writeln!(f, "  run {} to download them)", fetch_hint(""));
        }
        for set in &self.sets {
            let state = if set.complete {
                "complete".to_string()
            } else if !set.missing.is_empty() {
                format!("incomplete, missing {}", set.missing.join(", "))
            } else {
                "unreadable (see errors)".to_string()
            };
            let used = if self.selected == Some(set.format) {
                ", used by default"
            } else {
                ""
            };
            writeln!(f, "{} set: {state}{used}", set.format)?;
            for file in &set.files {
                write!(f, "  {:<20} {:<9}", file.file, file.stream.name())?;
                if !file.present {
                    writeln!(f, " missing")?;
                    continue;
                }
                if let Some(s) = &file.summary {
                    let what = match file.stream {
                        Stream::Order => {
                            let c = s.per_sensor.unwrap_or_default();
                            format!(
                                "{} entries (GPS {}, DRS {}, LASER {})",
                                s.records, c.gps, c.drs, c.laser
                            )
                        }
                        Stream::Odometry => format!("{} samples", s.records),
                        Stream::Gps => format!("{} fixes", s.records),
                        Stream::Laser => format!(
                            "{} frames ({} with trees), {} detections",
                            s.records,
                            s.frames_with_trees.unwrap_or(0),
                            s.detections.unwrap_or(0)
                        ),
                    };
                    let rate = s.mean_rate_hz.map_or(String::new(), |r| format!("  {r:.2} Hz"));
                    write!(f, " {what:<48} {:.3} – {:.3} s{rate}", s.first_time, s.last_time)?;
                }
                writeln!(f)?;
                if let Some(e) = &file.error {
                    writeln!(f, "    error: {e}")?;
                }
            }
        }
        match self.selected {
            Some(format) => writeln!(
                f,
                "load uses the {format} set (priority: detections > ascii > matlab)"
            ),
            None => writeln!(f, "no complete set: load will fail"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Odometry every 0.25 s from 0 to 1, frames at 0.375 and 0.75, a fix at 0.5 (binary
    /// fractions: the times after a delay are exact).
    fn dataset() -> Dataset {
        let odometry = (0..5)
            .map(|k| Odometry {
                time: k as f64 * 0.25,
                speed: 1.0,
                steering: 0.0,
            })
            .collect();
        let laser = vec![
            LaserFrame::new(0.375, Vec::new()),
            LaserFrame::new(0.75, Vec::new()),
        ];
        let gps = vec![GpsFix {
            time: 0.5,
            x: 0.0,
            y: 0.0,
        }];
        Dataset {
            format: DataFormat::Detections,
            dir: PathBuf::from("test"),
            events: merge_by_time(odometry, laser, gps),
        }
    }

    fn kinds(d: &Dataset) -> String {
        d.events
            .iter()
            .map(|e| match e {
                Event::Odometry(_) => 'o',
                Event::Laser(_) => 'L',
                Event::Gps(_) => 'g',
            })
            .collect()
    }

    fn times(d: &Dataset, laser: bool) -> Vec<f64> {
        d.events
            .iter()
            .filter(|e| matches!(e, Event::Laser(_)) == laser)
            .map(Event::time)
            .collect()
    }

    /// A laser delay moves every frame, and only the frames, that much earlier among the
    /// other streams, ties ordered as the loader orders them; zero leaves the data as
    /// loaded.
    #[test]
    fn a_laser_delay_moves_the_frames_earlier_among_the_odometry() {
        let d = dataset();
        assert_eq!(kinds(&d), "ooLgooLo");
        assert!(matches!(d.with_laser_delay(0.0), std::borrow::Cow::Borrowed(_)));
        let moved = d.with_laser_delay(0.25);
        // The second frame lands on the fix's and a sample's time: GPS, odometry, laser.
        assert_eq!(kinds(&moved), "oLogoLoo");
        assert_eq!(times(&moved, true), [0.125, 0.5]);
        assert_eq!(times(&moved, false), times(&d, false));
        let later = d.with_laser_delay(-0.125);
        assert_eq!(kinds(&later), "oogoLoLo");
        assert_eq!(times(&later, true), [0.5, 0.875]);
    }
}
