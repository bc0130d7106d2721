//! Rebuilding frames of a saved run exactly, and re-timing their association.
//!
//! The replay is deterministic: the same data, configuration and method give the same
//! state at every frame, bit for bit. So a run folder (its `config.toml`, the data folder
//! and the method in `summary.json`) is enough to rebuild any frame's association problem
//! — the predicted state, covariance and measurements — by replaying up to it.
//! [`capture`] does that; [`retime`] solves captured frames again and again to tell a
//! frame that is expensive from one that was interrupted.

use nalgebra::{DMatrix, DVector, Vector2};
use serde::Serialize;

use super::{replay_with, FrameOutcome, Observer, ReplayError, ReplayOptions, StepRow};
use crate::assoc::{Association, Associator, Frame};
use crate::clock::{timed, Clock};
use crate::config::Config;
use crate::data::Dataset;
use crate::model::RangeBearing;

/// A laser frame of a replay at its predicted state, with what the association made of it
/// in this replay.
#[derive(Clone, Debug)]
pub struct CapturedFrame {
    /// 0-based laser frame.
    pub index: usize,
    /// Time of the frame in the log (s).
    pub time: f64,
    pub x: DVector<f64>,
    pub P: DMatrix<f64>,
    pub z: Vec<Vector2<f64>>,
    pub sensor: RangeBearing,
    /// The association in the rebuilding replay.
    pub association: Option<Association>,
    /// The frame's row of `steps.csv` in the rebuilding replay.
    pub step: Option<StepRow>,
    /// The `id` (as in `map.csv`) of each feature of `x`, in state order, before the update.
    pub landmark_ids: Vec<u64>,
}

impl CapturedFrame {
    /// The association problem.
    pub fn frame(&self) -> Frame<'_> {
        Frame {
            x: self.x.as_view(),
            P: self.P.as_view(),
            z: &self.z,
            sensor: &self.sensor,
        }
    }
}

struct Capture<'w> {
    wanted: &'w [usize],
    frames: Vec<CapturedFrame>,
    /// Landmark ids before the frame's update, as kept after the previous frame.
    ids: Vec<u64>,
}

impl Observer for Capture<'_> {
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        if self.wanted.binary_search(&index).is_ok() {
            self.frames.push(CapturedFrame {
                index,
                time,
                x: frame.x.clone_owned(),
                P: frame.P.clone_owned(),
                z: frame.z.to_vec(),
                sensor: frame.sensor.clone(),
                association: None,
                step: None,
                landmark_ids: self.ids.clone(),
            });
        }
    }

    fn updated(&mut self, o: &FrameOutcome<'_>) {
        if let Some(f) = self.frames.last_mut().filter(|f| f.index == o.index) {
            f.association = Some(o.association.clone());
            f.step = Some(o.step.clone());
        }
        self.ids.clear();
        self.ids.extend_from_slice(o.landmark_ids);
    }

    fn done(&self, index: usize) -> bool {
        self.wanted.last().is_none_or(|&last| index >= last)
    }
}

/// Replays `data` with `associator` and returns frames `wanted` (any order, repeats
/// ignored) at their predicted state, stopping after the last of them.
pub fn capture(
    data: &Dataset,
    cfg: &Config,
    associator: &dyn Associator,
    wanted: &[usize],
    clock: &dyn Clock,
) -> Result<Vec<CapturedFrame>, ReplayError> {
    let mut w = wanted.to_vec();
    w.sort_unstable();
    w.dedup();
    let Some(&last) = w.last() else {
        return Ok(Vec::new());
    };
    let opts = ReplayOptions {
        max_frames: Some(last + 1),
        ..ReplayOptions::default()
    };
    let mut obs = Capture {
        wanted: &w,
        frames: Vec::new(),
        ids: Vec::new(),
    };
    let r = replay_with(data, cfg, associator, &opts, clock, &mut obs)?;
    if r.steps.len() <= last {
        return Err(ReplayError::Frame(format!(
            "the data holds {} laser frames; frame {last} is past the last (frames are numbered from 0)",
            r.steps.len()
        )));
    }
    Ok(obs.frames)
}

/// One frame solved again.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Retimed {
    /// 0-based laser frame.
    pub frame: usize,
    /// Time of the frame in the log (s).
    pub time: f64,
    /// The association's wall and CPU time in the saved run (ms).
    pub recorded_ms: f64,
    pub recorded_cpu_ms: Option<f64>,
    /// Of `repeat` solves of the rebuilt frame: median and minimum wall time (ms)…
    pub median_ms: f64,
    pub min_ms: f64,
    /// … and CPU time, where measured.
    pub median_cpu_ms: Option<f64>,
    pub min_cpu_ms: Option<f64>,
    pub repeat: usize,
    /// The rebuilt frame gave the saved run's decisions and work counters (it is the same
    /// problem).
    pub rebuilt_exactly: bool,
    /// `recorded_ms / median_ms`: far above 1, the recorded time was the machine's.
    pub ratio: f64,
}

/// Solves each captured frame `repeat` times with `associator` and compares with the
/// saved run's rows `recorded` (indexed by frame); `with_work`: the saved rows hold the
/// work counters (run folders of vpslam 0.2 and later), which must match too.
pub fn retime(
    associator: &dyn Associator,
    frames: &[CapturedFrame],
    recorded: &[StepRow],
    with_work: bool,
    repeat: usize,
    clock: &dyn Clock,
) -> Result<Vec<Retimed>, ReplayError> {
    let repeat = repeat.max(1);
    let mut out = Vec::with_capacity(frames.len());
    for f in frames {
        let Some(rec) = recorded.get(f.index) else {
            return Err(ReplayError::Frame(format!(
                "frame {} is not in the saved run's steps.csv",
                f.index
            )));
        };
        let problem = f.frame();
        let (mut wall, mut cpu) = (Vec::with_capacity(repeat), Vec::with_capacity(repeat));
        for _ in 0..repeat {
            let (a, span) = timed(clock, || associator.associate(&problem));
            std::hint::black_box(a.map_err(|source| ReplayError::Assoc {
                frame: f.index,
                time: f.time,
                source,
            })?);
            wall.push(span.wall_ms());
            if let Some(c) = span.cpu_ms() {
                cpu.push(c);
            }
        }
        let median_min = |v: &mut Vec<f64>| -> Option<(f64, f64)> {
            if v.is_empty() {
                return None;
            }
            v.sort_by(f64::total_cmp);
            Some((v[v.len() / 2], v[0]))
        };
        let (median_ms, min_ms) = median_min(&mut wall).unwrap_or((0.0, 0.0));
        let cpu_mm = if cpu.len() == repeat {
            median_min(&mut cpu)
        } else {
            None
        };
        let rebuilt_exactly = f.step.as_ref().is_some_and(|s| same_problem(s, rec, with_work));
        out.push(Retimed {
            frame: f.index,
            time: f.time,
            recorded_ms: rec.assoc_ms,
            recorded_cpu_ms: rec.assoc_cpu_ms,
            median_ms,
            min_ms,
            median_cpu_ms: cpu_mm.map(|c| c.0),
            min_cpu_ms: cpu_mm.map(|c| c.1),
            repeat,
            rebuilt_exactly,
            ratio: rec.assoc_ms / median_ms.max(1e-9),
        });
    }
    Ok(out)
}

/// Whether two rows of `steps.csv` describe the same association (everything but times).
fn same_problem(a: &StepRow, b: &StepRow, with_work: bool) -> bool {
    (
        a.measurements,
        a.map_features,
        a.local_features,
        a.groups,
        a.matched,
        a.new,
        a.rejected,
    ) == (
        b.measurements,
        b.map_features,
        b.local_features,
        b.groups,
        b.matched,
        b.new,
        b.rejected,
    ) && (!with_work
        || (a.nodes, a.gating_tests, a.tree_nodes, a.cdt_dim_sum)
            == (b.nodes, b.gating_tests, b.tree_nodes, b.cdt_dim_sum))
}
