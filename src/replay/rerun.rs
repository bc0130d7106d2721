//! A recording of a replay for the [rerun](https://rerun.io) viewer (cargo feature
//! `rerun`, rerun 0.36.3, which needs Rust 1.95): an [`Observer`] that keeps every laser
//! frame, and writes them with the GPS fixes (once the replay has aligned them) when it is
//! closed.
//!
//! Timelines: `time`, the dataset's time (s, as in the log), and `frame`, the laser frame
//! index (from 0). Entities (the map frame is the replay's estimate frame: start at the
//! origin, heading 0):
//!
//! | entity | archetype | logged | content |
//! |---|---|---|---|
//! | `world/pose` | `Arrows2D` | every frame | the laser pose after the update, an arrow of 4 m along the heading |
//! | `world/pose/ellipse` | `LineStrips2D` | every frame | its 95 % position ellipse |
//! | `world/path/NNNN` | `LineStrips2D` | every frame | the estimated path (poses after each update), in pieces of [`PATH_PIECE`] poses so that a frame logs at most that many |
//! | `world/landmarks` | `Points2D` | every frame | every landmark of the map after the frame (matched this frame green, new blue, others grey) |
//! | `world/ellipses/ID` | `LineStrips2D` | when it changed | landmark `ID`'s 95 % ellipse (`ID` as in `map.csv`): logged when it appears and again only when some point of it may have moved by more than [`ELLIPSE_TOLERANCE_M`] (a bound, from the change of its centre and of its covariance's square root); a row without a strip when the landmark is removed (landmark management) |
//! | `world/measurements` | `Points2D` | every frame | the frame's measurements projected from the updated pose, coloured by decision |
//! | `world/associations` | `LineStrips2D` | every frame | per measurement a line from the sensor to it (coloured by decision), continued to its landmark when matched |
//! | `world/gps/NNNN` | `Points2D` | at each fix's time | the GPS fixes the evaluation used, aligned into the map frame (pieces of [`PATH_PIECE`]) |
//! | `metrics/assoc_ms`, `metrics/step_ms` | `Scalars` | every frame | association and whole-step wall time (ms) |
//! | `metrics/map_size` | `Scalars` | every frame | landmarks after the frame |
//! | `metrics/joint_nis` | `Scalars` | every frame | joint NIS of the chosen hypothesis (OCDJCBB: summed over its groups) |
//! | `metrics/gps_error_m` | `Scalars` | at each fix's time | the fix's error after the rigid fit |
//! | `legend`, `summary` | `TextDocument` | static | what the colours mean; the run's summary |
//!
//! Colours are the plots' Okabe–Ito ones: matched green, new blue, rejected vermilion.
//!
//! The file is written through rerun's own encoder into a temporary name beside the target
//! ([`Recorder::close`]) and renamed into place only by [`Closed::commit`]; a recorder or a
//! closed recording dropped before that (a failed replay, a failed run folder) removes the
//! temporary file, so nothing half-written is left. The
//! recording's content is deterministic; its bytes are not (rerun stamps every row with a
//! time-based id and the recording with its start time).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use nalgebra::Vector2;
use re_log_encoding::{CrateVersion, Encoder, EncodingOptions};
use re_sdk::log::{ChunkBatcherConfig, LogMsg, TimeColumn};
use re_sdk::sink::{LogSink, SinkFlushError};
use re_sdk::{RecordingStream, SerializedComponentColumn};
use re_sdk_types::components::{Color, Radius};

use super::{FrameOutcome, Observer, ReplayResult};
use crate::assoc::Decision;

/// The application id of vpslam's recordings (the viewer groups recordings by it).
pub const APP_ID: &str = "vpslam";

/// Poses (and GPS fixes) per piece of `world/path` (`world/gps`).
pub const PATH_PIECE: usize = 256;

/// A landmark's ellipse is logged again when some point of it may have moved by more than
/// this (m) since it was last logged.
pub const ELLIPSE_TOLERANCE_M: f64 = 0.05;

/// Vertices of a drawn ellipse (the last repeats the first).
const ELLIPSE_SEGMENTS: usize = 24;

/// Probability mass inside the drawn ellipses (as the plots').
const ELLIPSE_P: f64 = 0.95;

/// Length of the pose arrow (m).
const POSE_ARROW_M: f32 = 4.0;

/// Rows per chunk sent to rerun (a chunk is what the viewer loads and indexes as one).
const CHUNK_ROWS: usize = 512;

/// A colour of the palette below.
fn color([r, g, b]: [u8; 3]) -> Color {
    Color::from_rgb(r, g, b)
}

const MATCHED: [u8; 3] = [0, 158, 115];
const NEW: [u8; 3] = [0, 114, 178];
const REJECTED: [u8; 3] = [213, 94, 0];
const LANDMARK: [u8; 3] = [110, 110, 110];
const ELLIPSE: [u8; 3] = [160, 160, 160];
const POSE: [u8; 3] = [0, 0, 0];
const PATH: [u8; 3] = [0, 114, 178];
const GPS: [u8; 3] = [230, 159, 0];

/// The entity paths a recording holds (the ones with a fixed name; `world/path`,
/// `world/gps` and `world/ellipses` have numbered children).
pub mod paths {
    pub const POSE: &str = "world/pose";
    pub const POSE_ELLIPSE: &str = "world/pose/ellipse";
    pub const PATH: &str = "world/path";
    pub const LANDMARKS: &str = "world/landmarks";
    pub const ELLIPSES: &str = "world/ellipses";
    pub const MEASUREMENTS: &str = "world/measurements";
    pub const ASSOCIATIONS: &str = "world/associations";
    pub const GPS: &str = "world/gps";
    pub const ASSOC_MS: &str = "metrics/assoc_ms";
    pub const STEP_MS: &str = "metrics/step_ms";
    pub const MAP_SIZE: &str = "metrics/map_size";
    pub const JOINT_NIS: &str = "metrics/joint_nis";
    pub const GPS_ERROR: &str = "metrics/gps_error_m";
    pub const LEGEND: &str = "legend";
    pub const SUMMARY: &str = "summary";
}

/// Checks that a recording can be written at `path` (its folder exists, it is not a
/// folder), so that a command can refuse it before replaying.
pub fn check_target(path: &Path) -> Result<()> {
    if path.as_os_str().is_empty() {
        bail!("--rerun: the path is empty");
    }
    if path.is_dir() {
        bail!(
            "--rerun {}: is a folder, expected a file name (e.g. run.rrd)",
            path.display()
        );
    }
    let parent = parent_of(path);
    if !parent.is_dir() {
        bail!(
            "--rerun {}: folder {} does not exist",
            path.display(),
            parent.display()
        );
    }
    Ok(())
}

fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// What the sink shares with the recorder: rerun's encoder over the temporary file, and the
/// first error (the SDK's sinks cannot return one, so it is kept here for
/// [`Recorder::close`]).
struct SinkState {
    encoder: Option<Encoder<BufWriter<File>>>,
    error: Option<String>,
}

fn lock(state: &Mutex<SinkState>) -> MutexGuard<'_, SinkState> {
    state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A rerun sink that encodes into our file and remembers the first failure.
struct FileEncoderSink(Arc<Mutex<SinkState>>);

impl LogSink for FileEncoderSink {
    fn send(&self, msg: LogMsg) {
        let mut s = lock(&self.0);
        if s.error.is_some() {
            return;
        }
        if let Some(e) = s.encoder.as_mut() {
            if let Err(err) = e.append(&msg) {
                s.error = Some(err.to_string());
            }
        }
    }

    fn flush_blocking(&self, _timeout: Duration) -> Result<(), SinkFlushError> {
        let mut s = lock(&self.0);
        if let Some(e) = s.encoder.as_mut() {
            if let Err(err) = e.flush_blocking() {
                let text = err.to_string();
                s.error.get_or_insert(text.clone());
                return Err(SinkFlushError::failed(text));
            }
        }
        Ok(())
    }
}

/// The temporary file of a recording; removed when dropped unless renamed into place.
struct Pending {
    tmp: PathBuf,
    target: PathBuf,
    done: bool,
}

impl Drop for Pending {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// The two timelines of a series of rows.
#[derive(Default)]
struct Index {
    /// Laser frame per row (`None` for the GPS rows, which are on `time` only).
    frames: Option<Vec<i64>>,
    times: Vec<f64>,
}

impl Index {
    fn framed() -> Self {
        Index {
            frames: Some(Vec::new()),
            times: Vec::new(),
        }
    }

    fn push(&mut self, frame: Option<i64>, time: f64) {
        if let (Some(f), Some(frame)) = (self.frames.as_mut(), frame) {
            f.push(frame);
        }
        self.times.push(time);
    }

    fn len(&self) -> usize {
        self.times.len()
    }

    fn columns(&self, rows: std::ops::Range<usize>) -> Vec<TimeColumn> {
        let mut c = vec![TimeColumn::new_duration_secs(
            "time",
            self.times[rows.clone()].iter().copied(),
        )];
        if let Some(f) = &self.frames {
            c.push(TimeColumn::new_sequence("frame", f[rows].iter().copied()));
        }
        c
    }
}

/// Rows of a `Points2D` entity: a variable number of points per row, a colour per point or
/// one per row.
struct PointRows {
    index: Index,
    lengths: Vec<usize>,
    points: Vec<[f32; 2]>,
    /// Per point; empty when every row has `color`.
    colors: Vec<Color>,
    color: Option<Color>,
    radius: Radius,
}

impl PointRows {
    fn new(index: Index, color: Option<[u8; 3]>, radius_ui: f32) -> Self {
        PointRows {
            index,
            lengths: Vec::new(),
            points: Vec::new(),
            colors: Vec::new(),
            color: color.map(self::color),
            radius: Radius::new_ui_points(radius_ui),
        }
    }
}

/// Rows of a `LineStrips2D` entity: a variable number of strips per row, a colour per strip.
struct StripRows {
    index: Index,
    lengths: Vec<usize>,
    strips: Vec<Vec<[f32; 2]>>,
    colors: Vec<Color>,
    radius: Radius,
    /// The (frame, time) of the row without strips that ends the entity.
    cleared: Option<(i64, f64)>,
}

impl StripRows {
    fn new(index: Index, radius_ui: f32) -> Self {
        StripRows {
            index,
            lengths: Vec::new(),
            strips: Vec::new(),
            colors: Vec::new(),
            radius: Radius::new_ui_points(radius_ui),
            cleared: None,
        }
    }

    /// Adds a row of one strip.
    fn push_one(&mut self, frame: Option<i64>, time: f64, strip: Vec<[f32; 2]>, c: Color) {
        self.index.push(frame, time);
        self.lengths.push(1);
        self.strips.push(strip);
        self.colors.push(c);
    }
}

/// Rows of a `Scalars` entity: one value per row.
struct ScalarRows {
    index: Index,
    values: Vec<f64>,
}

/// A polyline logged in numbered pieces of at most [`PATH_PIECE`] points, each piece
/// continuing from the last point of the one before: every row of a piece holds the
/// piece so far.
struct Pieces {
    points: Vec<[f32; 2]>,
    rows: Vec<StripRows>,
}

impl Pieces {
    fn new() -> Self {
        Pieces {
            points: Vec::with_capacity(PATH_PIECE),
            rows: Vec::new(),
        }
    }

    /// Adds a point at (frame, time): a row of the current piece.
    fn push(&mut self, frame: Option<i64>, time: f64, p: [f32; 2], c: Color, radius_ui: f32) {
        if self.rows.is_empty() || self.points.len() >= PATH_PIECE {
            let last = self.points.last().copied();
            self.points.clear();
            self.points.extend(last);
            let index = if frame.is_some() {
                Index::framed()
            } else {
                Index::default()
            };
            self.rows.push(StripRows::new(index, radius_ui));
        }
        self.points.push(p);
        let strip = self.points.clone();
        if let Some(r) = self.rows.last_mut() {
            r.push_one(frame, time, strip, c);
        }
    }
}

/// Records a replay into an `.rrd` file: pass it (as an [`Observer`]) to
/// [`super::replay_with`], then [`Recorder::close`] it with the result and
/// [`Closed::commit`] the file.
///
/// Frames are kept in columns while the replay runs (a few bytes per landmark and frame:
/// logging them one row at a time through the SDK would cost more than the replay itself)
/// and sent to rerun, in chunks of at most 512 rows, when the recording is closed.
pub struct Recorder {
    rec: Option<RecordingStream>,
    state: Arc<Mutex<SinkState>>,
    pending: Pending,
    pose: Index,
    pose_origins: Vec<[f32; 2]>,
    pose_vectors: Vec<[f32; 2]>,
    pose_ellipse: StripRows,
    path: Pieces,
    landmarks: PointRows,
    measurements: PointRows,
    associations: StripRows,
    scalars: Vec<(&'static str, ScalarRows)>,
    /// Per landmark id (the replay numbers them 0, 1, … in order of creation), its
    /// ellipse's rows and what was drawn last.
    ellipses: Vec<Option<Tracked>>,
    /// The landmark ids of the previous frame.
    alive: Vec<u64>,
    /// Per landmark id, its index in the current frame's state (valid for `alive` ids).
    slot: Vec<usize>,
    /// `(cos t, sin t)` around the unit circle, `ELLIPSE_SEGMENTS + 1` points.
    circle: Vec<(f64, f64)>,
    /// `√χ²(2, ELLIPSE_P)`.
    k: f64,
    scratch: Vec<[f32; 2]>,
    frames: usize,
}

/// A landmark's ellipse entity: its rows, the centre and square root of the covariance last
/// drawn, and the last frame it was in the map.
struct Tracked {
    rows: StripRows,
    center: [f64; 2],
    root: [f64; 3],
    seen: usize,
}

/// The symmetric square root `[s_xx, s_xy, s_yy]` of the 2×2 covariance
/// `[[sxx, sxy], [sxy, syy]]` (`S S = Σ`), in closed form: `(Σ + √det Σ · I) / √(tr Σ + 2 √det Σ)`.
/// The ellipse `dᵀ Σ⁻¹ d = k²` is `{c + k S u : |u| = 1}`, and as `S` depends continuously on
/// `Σ`, two ellipses drawn this way differ at every `u` by at most `|Δc| + k ‖ΔS‖`. `None`
/// when `Σ` is not finite and positive semi-definite.
fn sqrt2(sxx: f64, sxy: f64, syy: f64) -> Option<[f64; 3]> {
    if ![sxx, sxy, syy].iter().all(|v| v.is_finite()) || sxx < 0.0 || syy < 0.0 {
        return None;
    }
    let det = sxx * syy - sxy * sxy;
    if det < -1e-9 * (sxx * syy).max(f64::MIN_POSITIVE) {
        return None;
    }
    let s = det.max(0.0).sqrt();
    let t = (sxx + syy + 2.0 * s).sqrt();
    if t == 0.0 {
        // A zero covariance (the start pose): a point.
        return Some([0.0; 3]);
    }
    Some([(sxx + s) / t, sxy / t, (syy + s) / t])
}

impl Recorder {
    /// Starts a recording to be written at `path` (named `name` in the viewer), with its
    /// temporary file beside it: the folder must exist. The file appears only when
    /// [`Recorder::close`] and [`Closed::commit`] succeed.
    pub fn create(path: &Path, name: &str) -> Result<Recorder> {
        check_target(path)?;
        Recorder::create_in(path, parent_of(path), name)
    }

    /// [`Recorder::create`] with the temporary file in `temp_dir` (an existing folder on the
    /// same file system as `path`): for a target whose folder [`Closed::commit`] creates.
    pub fn create_in(path: &Path, temp_dir: &Path, name: &str) -> Result<Recorder> {
        let file_name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recording.rrd".into());
        // Unique within the process too: `compare --assoc jcbb,jcbb` records the same target
        // twice (the later one wins, as its run folder does).
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = temp_dir.join(format!(".{file_name}.{}.{n}.tmp", std::process::id()));
        let pending = Pending {
            tmp: tmp.clone(),
            target: path.to_path_buf(),
            done: false,
        };
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let encoder = Encoder::new_eager(
            CrateVersion::LOCAL,
            EncodingOptions::PROTOBUF_COMPRESSED,
            BufWriter::with_capacity(1 << 20, file),
        )
        .map_err(|e| anyhow!("writing {}: {e}", tmp.display()))?;
        let state = Arc::new(Mutex::new(SinkState {
            encoder: Some(encoder),
            error: None,
        }));
        let (_, store_info, properties, batcher_config, hooks, _) =
            re_sdk::RecordingStreamBuilder::new(APP_ID)
                .recording_name(name)
                .batcher_config(ChunkBatcherConfig::DEFAULT)
                .into_args();
        // Built directly on our sink: the user asked for the file, so the RERUN environment
        // variable (which can switch the SDK off) does not apply.
        let rec = RecordingStream::new(
            store_info,
            properties,
            batcher_config,
            hooks,
            Box::new(FileEncoderSink(state.clone())),
        )
        .map_err(|e| anyhow!("starting the rerun recording: {e}"))?;
        blueprint()
            .send(
                &rec,
                re_sdk::blueprint::BlueprintActivation {
                    make_active: true,
                    make_default: true,
                },
            )
            .map_err(|e| anyhow!("starting the rerun recording: {e}"))?;
        // rerun's 2D views draw y downwards (image rows); the map is drawn y up, as the
        // plots, by mirroring `world` in the view (the logged coordinates are the map's).
        rec.log_static(
            "world",
            &re_sdk_types::archetypes::Transform3D::from_scale((1.0, -1.0, 1.0)),
        )
        .map_err(|e| anyhow!("starting the rerun recording: {e}"))?;
        let circle = (0..=ELLIPSE_SEGMENTS)
            .map(|i| {
                let t = i as f64 / ELLIPSE_SEGMENTS as f64 * std::f64::consts::TAU;
                (t.cos(), t.sin())
            })
            .collect();
        let scalars = [paths::ASSOC_MS, paths::STEP_MS, paths::MAP_SIZE, paths::JOINT_NIS]
            .into_iter()
            .map(|p| {
                (
                    p,
                    ScalarRows {
                        index: Index::framed(),
                        values: Vec::new(),
                    },
                )
            })
            .collect();
        Ok(Recorder {
            rec: Some(rec),
            state,
            pending,
            pose: Index::framed(),
            pose_origins: Vec::new(),
            pose_vectors: Vec::new(),
            pose_ellipse: StripRows::new(Index::framed(), 1.0),
            path: Pieces::new(),
            landmarks: PointRows::new(Index::framed(), None, 2.5),
            measurements: PointRows::new(Index::framed(), None, 3.5),
            associations: StripRows::new(Index::framed(), 0.75),
            scalars,
            ellipses: Vec::new(),
            alive: Vec::new(),
            slot: Vec::new(),
            circle,
            k: (-2.0 * (1.0 - ELLIPSE_P).ln()).sqrt(),
            scratch: Vec::with_capacity(ELLIPSE_SEGMENTS + 1),
            frames: 0,
        })
    }

    /// Laser frames recorded so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Sends everything to rerun — the frames, the GPS fixes of `result` (aligned into the
    /// map frame, each at its time), the legend and the run's summary — and closes the
    /// recording: its temporary file is complete, to be renamed into place by
    /// [`Closed::commit`].
    pub fn close(mut self, result: &ReplayResult) -> Result<Closed> {
        let rec = self
            .rec
            .take()
            .ok_or_else(|| anyhow!("rerun recording: already closed"))?;
        self.send(&rec, result)
            .map_err(|e| anyhow!("rerun recording: {e}"))?;
        // Dropping the stream flushes its batcher into the sink and joins its threads.
        rec.flush_blocking()
            .map_err(|e| anyhow!("rerun recording: flushing: {e}"))?;
        drop(rec);
        let tmp = self.pending.tmp.clone();
        let mut s = lock(&self.state);
        if let Some(e) = s.error.take() {
            bail!("writing {}: {e}", tmp.display());
        }
        let mut encoder = s
            .encoder
            .take()
            .ok_or_else(|| anyhow!("rerun recording: already closed"))?;
        drop(s);
        encoder
            .finish()
            .map_err(|e| anyhow!("writing {}: {e}", tmp.display()))?;
        let file = encoder
            .into_inner()
            .map_err(|e| anyhow!("writing {}: {e}", tmp.display()))?
            .into_inner()
            .map_err(|e| anyhow!("writing {}: {}", tmp.display(), e.error()))?;
        file.sync_all().ok();
        let bytes = file
            .metadata()
            .with_context(|| format!("writing {}", tmp.display()))?
            .len();
        let pending = Pending {
            tmp: self.pending.tmp.clone(),
            target: self.pending.target.clone(),
            done: false,
        };
        // The recorder's own guard must not remove the file now handed on.
        self.pending.done = true;
        Ok(Closed { pending, bytes })
    }

    /// The 95 % ellipse of centre `c` and covariance square root `root` ([`sqrt2`]) into
    /// `self.scratch`.
    fn ellipse(&mut self, c: [f64; 2], root: [f64; 3]) {
        self.scratch.clear();
        let [a, b, d] = root.map(|v| self.k * v);
        for &(ct, st) in &self.circle {
            self.scratch
                .push([(c[0] + a * ct + b * st) as f32, (c[1] + b * ct + d * st) as f32]);
        }
    }

    fn record_frame(&mut self, o: &FrameOutcome<'_>) {
        self.frames += 1;
        let (frame, time) = (Some(o.index as i64), o.time);
        let P = o.ekf.P();
        let pose = o.ekf.pose();
        let at = [pose.x as f32, pose.y as f32];

        // The pose, its ellipse and the path.
        self.pose.push(frame, time);
        self.pose_origins.push(at);
        self.pose_vectors.push([
            POSE_ARROW_M * (pose.z as f32).cos(),
            POSE_ARROW_M * (pose.z as f32).sin(),
        ]);
        match sqrt2(P[(0, 0)], P[(0, 1)], P[(1, 1)]) {
            Some(root) => self.ellipse([pose.x, pose.y], root),
            None => self.scratch.clear(),
        }
        let strip = self.scratch.clone();
        self.pose_ellipse.push_one(frame, time, strip, color(POSE));
        self.path.push(frame, time, at, color(PATH), 1.0);

        // The map: every landmark, coloured by what this frame did to it (found by id:
        // landmark management may have removed some since the association).
        let n = o.ekf.n_landmarks();
        let index = o.index;
        for (j, &id) in o.landmark_ids.iter().enumerate().take(n) {
            let id = id as usize;
            if id >= self.slot.len() {
                self.slot.resize(id + 1, usize::MAX);
                self.ellipses.resize_with(id + 1, || None);
            }
            self.slot[id] = j;
        }
        // Per measurement, the index in the state of its landmark.
        let landmark_of: Vec<Option<usize>> = (0..o.z.len())
            .map(|i| {
                o.measurement_landmarks.get(i).copied().flatten().and_then(|id| {
                    // Stale for a landmark removed this frame: check it is still there.
                    let j = self.slot.get(id as usize).copied()?;
                    (o.landmark_ids.get(j) == Some(&id) && j < n).then_some(j)
                })
            })
            .collect();
        let first = self.landmarks.points.len();
        for j in 0..n {
            let m: Vector2<f64> = o.ekf.landmark(j);
            self.landmarks.points.push([m.x as f32, m.y as f32]);
            self.landmarks.colors.push(color(LANDMARK));
        }
        for (i, d) in o.association.decisions.iter().enumerate() {
            if let (Some(j), Decision::Matched(_) | Decision::New) = (landmark_of[i], d) {
                self.landmarks.colors[first + j] =
                    color(if matches!(d, Decision::New) { NEW } else { MATCHED });
            }
        }
        self.landmarks.index.push(frame, time);
        self.landmarks.lengths.push(n);

        // Ellipses: drawn when a landmark appears, again when some point of its ellipse may
        // have moved by more than the tolerance; cleared when it leaves the map.
        for (j, &id) in o.landmark_ids.iter().enumerate().take(n) {
            let k = 3 + 2 * j;
            let m = o.ekf.landmark(j);
            let Some(root) = sqrt2(P[(k, k)], P[(k, k + 1)], P[(k + 1, k + 1)]) else {
                continue;
            };
            let c = [m.x, m.y];
            let moved = match &self.ellipses[id as usize] {
                None => true,
                Some(t) => {
                    let dc = (c[0] - t.center[0]).hypot(c[1] - t.center[1]);
                    let [a, b, d] = [root[0] - t.root[0], root[1] - t.root[1], root[2] - t.root[2]];
                    dc + self.k * (a * a + 2.0 * b * b + d * d).sqrt() > ELLIPSE_TOLERANCE_M
                }
            };
            if moved {
                self.ellipse(c, root);
                let strip = self.scratch.clone();
                let t = self.ellipses[id as usize].get_or_insert_with(|| Tracked {
                    rows: StripRows::new(Index::framed(), 0.5),
                    center: c,
                    root,
                    seen: index,
                });
                t.center = c;
                t.root = root;
                t.rows.push_one(frame, time, strip, color(ELLIPSE));
            }
            if let Some(t) = self.ellipses[id as usize].as_mut() {
                t.seen = index;
            }
        }
        for &id in &self.alive {
            if let Some(t) = self.ellipses[id as usize].as_mut() {
                if t.seen != index && t.rows.cleared.is_none() {
                    // Gone from the map: a row without a strip draws nothing from here on
                    // (in the entity's one chunk, where a `Clear` would need another).
                    t.rows.cleared = Some((index as i64, time));
                    t.rows.index.push(frame, time);
                    t.rows.lengths.push(0);
                }
            }
        }
        self.alive.clear();
        self.alive
            .extend_from_slice(&o.landmark_ids[..n.min(o.landmark_ids.len())]);

        // The frame's measurements and their associations.
        let positions = &self.landmarks.points[first..];
        for (i, (zi, d)) in o.z.iter().zip(&o.association.decisions).enumerate() {
            let p = o.sensor.inverse(&pose, zi);
            let zp = [p.x as f32, p.y as f32];
            let (c, strip) = match d {
                Decision::Matched(_) => match landmark_of[i] {
                    Some(j) => (color(MATCHED), vec![at, zp, positions[j]]),
                    None => (color(MATCHED), vec![at, zp]),
                },
                Decision::New => (color(NEW), vec![at, zp]),
                Decision::Rejected => (color(REJECTED), vec![at, zp]),
            };
            self.measurements.points.push(zp);
            self.measurements.colors.push(c);
            self.associations.strips.push(strip);
            self.associations.colors.push(c);
        }
        self.measurements.index.push(frame, time);
        self.measurements.lengths.push(o.z.len());
        self.associations.index.push(frame, time);
        self.associations.lengths.push(o.z.len());

        // Per-frame numbers.
        let values = [
            o.step.assoc_ms,
            o.step.step_ms,
            n as f64,
            o.association.diag.joint_nis,
        ];
        for ((_, rows), v) in self.scalars.iter_mut().zip(values) {
            rows.index.push(frame, time);
            rows.values.push(v);
        }
    }

    /// Sends every buffered entity, the GPS fixes, the legend and the summary.
    fn send(&mut self, rec: &RecordingStream, result: &ReplayResult) -> Result<()> {
        rec.log_static(
            paths::LEGEND,
            &re_sdk_types::archetypes::TextDocument::from_markdown(legend()),
        )?;
        rec.log_static(
            paths::SUMMARY,
            &re_sdk_types::archetypes::TextDocument::from_markdown(summary_text(result)),
        )?;
        for (r0, r1) in chunks(self.pose.len()) {
            let columns =
                re_sdk_types::archetypes::Arrows2D::from_vectors(self.pose_vectors[r0..r1].iter().copied())
                    .with_origins(self.pose_origins[r0..r1].iter().copied())
                    .columns_of_unit_batches()?
                    .chain(
                        re_sdk_types::archetypes::Arrows2D::update_fields()
                            .with_colors(vec![color(POSE); r1 - r0])
                            .columns_of_unit_batches()?,
                    );
            rec.send_columns(paths::POSE, self.pose.columns(r0..r1), columns)?;
        }
        send_strips(rec, paths::POSE_ELLIPSE, &self.pose_ellipse)?;
        for (k, rows) in self.path.rows.iter().enumerate() {
            send_strips(rec, &format!("{}/{k:04}", paths::PATH), rows)?;
        }
        send_points(rec, paths::LANDMARKS, &self.landmarks)?;
        for (id, t) in self.ellipses.iter().enumerate() {
            if let Some(Tracked { rows, .. }) = t {
                send_strips(rec, &format!("{}/{id}", paths::ELLIPSES), rows)?;
            }
        }
        send_points(rec, paths::MEASUREMENTS, &self.measurements)?;
        send_strips(rec, paths::ASSOCIATIONS, &self.associations)?;
        for (path, rows) in &self.scalars {
            send_scalars(rec, path, rows)?;
        }

        // GPS, aligned into the map frame by the evaluation: on the `time` timeline only.
        let mut gps = Pieces::new();
        let mut errors = ScalarRows {
            index: Index::default(),
            values: Vec::new(),
        };
        for r in &result.gps_residuals {
            gps.push(None, r.time, [r.gps_x as f32, r.gps_y as f32], color(GPS), 0.8);
            errors.index.push(None, r.time);
            errors.values.push(r.error);
        }
        for (k, rows) in gps.rows.iter().enumerate() {
            // A piece of fixes is drawn as points: each row's strip is its points.
            let points = PointRows {
                index: Index {
                    frames: None,
                    times: rows.index.times.clone(),
                },
                lengths: rows.strips.iter().map(Vec::len).collect(),
                points: rows.strips.iter().flatten().copied().collect(),
                colors: Vec::new(),
                color: Some(color(GPS)),
                radius: Radius::new_ui_points(0.8),
            };
            send_points(rec, &format!("{}/{k:04}", paths::GPS), &points)?;
        }
        send_scalars(rec, paths::GPS_ERROR, &errors)?;
        Ok(())
    }
}

/// Row ranges of at most [`CHUNK_ROWS`] rows covering `0..n`.
fn chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n.div_ceil(CHUNK_ROWS)).map(move |c| (c * CHUNK_ROWS, ((c + 1) * CHUNK_ROWS).min(n)))
}

/// The offset of each row's first instance, and the total (`offsets[r]..offsets[r + 1]`).
fn offsets(lengths: &[usize]) -> Vec<usize> {
    let mut o = Vec::with_capacity(lengths.len() + 1);
    let mut sum = 0;
    o.push(0);
    for l in lengths {
        sum += l;
        o.push(sum);
    }
    o
}

fn send_points(rec: &RecordingStream, path: &str, rows: &PointRows) -> Result<()> {
    let off = offsets(&rows.lengths);
    for (r0, r1) in chunks(rows.index.len()) {
        let (a, b) = (off[r0], off[r1]);
        let lengths = rows.lengths[r0..r1].to_vec();
        let mut arch = re_sdk_types::archetypes::Points2D::new(rows.points[a..b].iter().copied());
        if rows.color.is_none() {
            arch = arch.with_colors(rows.colors[a..b].iter().copied());
        }
        let mut columns: Vec<SerializedComponentColumn> = arch.columns(lengths)?.collect();
        let mut per_row =
            re_sdk_types::archetypes::Points2D::update_fields().with_radii(vec![rows.radius; r1 - r0]);
        if let Some(c) = rows.color {
            per_row = per_row.with_colors(vec![c; r1 - r0]);
        }
        columns.extend(per_row.columns_of_unit_batches()?);
        rec.send_columns(path, rows.index.columns(r0..r1), columns)?;
    }
    Ok(())
}

fn send_strips(rec: &RecordingStream, path: &str, rows: &StripRows) -> Result<()> {
    let off = offsets(&rows.lengths);
    for (r0, r1) in chunks(rows.index.len()) {
        let (a, b) = (off[r0], off[r1]);
        let lengths = rows.lengths[r0..r1].to_vec();
        let mut columns: Vec<SerializedComponentColumn> =
            re_sdk_types::archetypes::LineStrips2D::new(rows.strips[a..b].iter().map(Vec::as_slice))
                .with_colors(rows.colors[a..b].iter().copied())
                .columns(lengths)?
                .collect();
        columns.extend(
            re_sdk_types::archetypes::LineStrips2D::update_fields()
                .with_radii(vec![rows.radius; r1 - r0])
                .columns_of_unit_batches()?,
        );
        rec.send_columns(path, rows.index.columns(r0..r1), columns)?;
    }
    Ok(())
}

fn send_scalars(rec: &RecordingStream, path: &str, rows: &ScalarRows) -> Result<()> {
    for (r0, r1) in chunks(rows.index.len()) {
        rec.send_columns(
            path,
            rows.index.columns(r0..r1),
            re_sdk_types::archetypes::Scalars::new(rows.values[r0..r1].iter().copied())
                .columns_of_unit_batches()?,
        )?;
    }
    Ok(())
}

/// The layout the viewer opens with: the map beside the per-frame numbers.
fn blueprint() -> re_sdk::blueprint::Blueprint {
    use re_sdk::blueprint::{
        Blueprint, Horizontal, Spatial2DView, Tabs, TextDocumentView, TimePanel, TimeSeriesView, Vertical,
    };
    let series = |name: &str, paths: &[&str]| {
        TimeSeriesView::new(name)
            .with_origin("/")
            .with_contents(paths.iter().copied())
            .into()
    };
    Blueprint::new(
        Horizontal::new([
            Spatial2DView::new("map (estimate frame, m)")
                .with_origin("/")
                .with_contents(["world/**"])
                .into(),
            Vertical::new([
                series(
                    "association and step time (ms)",
                    &[paths::ASSOC_MS, paths::STEP_MS],
                ),
                series("map size (landmarks)", &[paths::MAP_SIZE]),
                series("joint NIS", &[paths::JOINT_NIS]),
                series("GPS error (m)", &[paths::GPS_ERROR]),
                Tabs::new([
                    TextDocumentView::new("legend").with_origin(paths::LEGEND).into(),
                    TextDocumentView::new("summary")
                        .with_origin(paths::SUMMARY)
                        .into(),
                ])
                .into(),
            ])
            .into(),
        ])
        .with_column_shares([2.0, 1.0]),
    )
    // Opened at the end of the run (the whole path and the final map); scrub back from there.
    .with_time_panel(
        TimePanel::new()
            .with_timeline("time")
            .with_play_state(re_sdk::blueprint::components::PlayState::Following),
    )
}

fn legend() -> String {
    format!(
        "# vpslam replay\n\n\
         Timelines: `time` is the dataset's time (s), `frame` the laser frame.\n\n\
         - `world/pose`: the laser pose after the update (black arrow, 4 m), with its 95 % ellipse\n\
         - `world/path`: the estimated path (blue)\n\
         - `world/landmarks`: the map after the frame: matched this frame **green**, new **blue**, others grey\n\
         - `world/ellipses/ID`: each landmark's 95 % ellipse (redrawn when it may have moved by more than {ELLIPSE_TOLERANCE_M} m)\n\
         - `world/measurements`, `world/associations`: the frame's measurements from the updated pose and a line from the sensor to each, continued to its landmark when matched: matched **green**, new **blue**, rejected **vermilion**\n\
         - `world/gps`: the GPS fixes used, aligned into the map frame (orange)\n\
         - `metrics/*`: association and step time (ms), map size, joint NIS, GPS error (m)\n"
    )
}

fn summary_text(result: &ReplayResult) -> String {
    let s = &result.summary;
    let mut text = format!(
        "# {}\n\n{} laser frames, {} landmarks ({} matched, {} new, {} rejected).\n\n",
        s.assoc, s.scans, s.landmarks, s.matched, s.new, s.rejected
    );
    if let Some(g) = &s.gps_error_m {
        text.push_str(&format!(
            "GPS error after the rigid fit: RMSE {:.2} m, max {:.2} m over {} fixes ({} outliers dropped).\n\n",
            g.rmse, g.max, g.fixes_used, g.outliers
        ));
    }
    text.push_str(&format!(
        "Association: mean {:.4} ms, p99 {:.4} ms, max {:.4} ms. Step: max {:.4} ms; {} of {} steps over the {} ms budget.\n",
        s.assoc_ms.mean, s.assoc_ms.p99, s.assoc_ms.max, s.step_ms.max, s.over_budget_steps, s.scans, s.budget_ms
    ));
    text
}

/// A complete recording under its temporary name; removed when dropped without
/// [`Closed::commit`].
pub struct Closed {
    pending: Pending,
    bytes: u64,
}

impl Closed {
    /// The recording's size (bytes).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Where it goes.
    pub fn target(&self) -> &Path {
        &self.pending.target
    }

    /// Renames the recording into place (creating its folder if needed). Returns its size.
    pub fn commit(mut self) -> Result<u64> {
        let (tmp, target) = (&self.pending.tmp, &self.pending.target);
        let dir = parent_of(target);
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::rename(tmp, target)
            .with_context(|| format!("renaming {} to {}", tmp.display(), target.display()))?;
        self.pending.done = true;
        Ok(self.bytes)
    }
}

impl Observer for Recorder {
    fn updated(&mut self, outcome: &FrameOutcome<'_>) {
        self.record_frame(outcome);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn files(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("ls")
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_recorder_dropped_before_closing_leaves_nothing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let rec = Recorder::create(&dir.path().join("x.rrd"), "test").expect("create");
        assert_eq!(
            files(dir.path()).len(),
            1,
            "only the temporary file while recording"
        );
        drop(rec);
        assert!(files(dir.path()).is_empty(), "{:?}", files(dir.path()));
    }

    #[test]
    fn a_closed_recording_appears_only_when_committed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let target = dir.path().join("sub").join("x.rrd");
        let rec = Recorder::create_in(&target, dir.path(), "test").expect("create");
        let empty = ReplayResult {
            summary: Default::default(),
            steps: Vec::new(),
            trajectory: Vec::new(),
            map: Vec::new(),
            gps_residuals: Vec::new(),
            decisions: Vec::new(),
            gps_fixes: Vec::new(),
            gps_headings: Vec::new(),
            problems: Vec::new(),
            landmarks: Vec::new(),
        };
        let closed = rec.close(&empty).expect("close");
        assert!(closed.bytes() > 0);
        assert!(!target.exists());
        drop(closed);
        assert!(files(dir.path()).is_empty(), "{:?}", files(dir.path()));

        let rec = Recorder::create_in(&target, dir.path(), "test").expect("create");
        let bytes = rec.close(&empty).expect("close").commit().expect("commit");
        assert_eq!(std::fs::metadata(&target).expect("written").len(), bytes);
        assert_eq!(files(dir.path()), ["sub"]);
    }

    #[test]
    fn the_square_root_draws_the_chi2_contour_and_bounds_the_move() {
        let k = (-2.0 * (1.0 - ELLIPSE_P).ln()).sqrt();
        let covs = [
            (4.0, 1.5, 1.0),
            (0.3, -0.2, 2.0),
            (1.0, 0.0, 1.0),
            (2.0, 1.999, 2.0),
        ];
        for &(sxx, sxy, syy) in &covs {
            let [a, b, d] = sqrt2(sxx, sxy, syy).expect("PSD");
            // S S = Σ.
            assert!((a * a + b * b - sxx).abs() < 1e-9 && (a * b + b * d - sxy).abs() < 1e-9);
            assert!((b * b + d * d - syy).abs() < 1e-9);
            // Every drawn point is on dᵀ Σ⁻¹ d = k².
            let det = sxx * syy - sxy * sxy;
            for i in 0..16 {
                let t = i as f64 / 16.0 * std::f64::consts::TAU;
                let (x, y) = (k * (a * t.cos() + b * t.sin()), k * (b * t.cos() + d * t.sin()));
                let m = (syy * x * x - 2.0 * sxy * x * y + sxx * y * y) / det;
                assert!((m - k * k).abs() < 1e-6 * k * k, "{m}");
            }
        }
        // The redraw test's bound holds: no point moves further than |Δc| + k ‖ΔS‖_F.
        for w in covs.windows(2) {
            let (p, q) = (w[0], w[1]);
            let (s0, s1) = (
                sqrt2(p.0, p.1, p.2).expect("PSD"),
                sqrt2(q.0, q.1, q.2).expect("PSD"),
            );
            let (da, db, dd) = (s1[0] - s0[0], s1[1] - s0[1], s1[2] - s0[2]);
            let bound = 0.3f64.hypot(0.4) + k * (da * da + 2.0 * db * db + dd * dd).sqrt();
            for i in 0..64 {
                let t = i as f64 / 64.0 * std::f64::consts::TAU;
                let (c, s) = (t.cos(), t.sin());
                let dx = 0.3 + k * (da * c + db * s);
                let dy = 0.4 + k * (db * c + dd * s);
                assert!(dx.hypot(dy) <= bound + 1e-12);
            }
        }
        assert_eq!(sqrt2(0.0, 0.0, 0.0), Some([0.0; 3]));
        assert_eq!(sqrt2(1.0, 2.0, 1.0), None, "indefinite");
        assert_eq!(sqrt2(f64::NAN, 0.0, 1.0), None);
    }

    #[test]
    fn refuses_a_folder_that_does_not_exist_or_a_folder_as_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let e = check_target(&dir.path().join("no/x.rrd")).expect_err("missing folder");
        assert!(e.to_string().contains("does not exist"), "{e}");
        let e = check_target(dir.path()).expect_err("a folder");
        assert!(e.to_string().contains("is a folder"), "{e}");
        check_target(&dir.path().join("x.rrd")).expect("fine");
    }
}
