//! The Victoria Park replay: EKF-SLAM over the merged event stream, prediction at every
//! odometry sample, association and update at every laser frame.
//!
//! The step at a laser frame reads like the paper: predict to the frame's time → select
//! the frame's measurements → associate (timed) → update with the pairings → add the new
//! landmarks (and, optionally, manage tentative ones).

pub mod io;
mod rows;

pub use rows::{DecisionCounts, GpsSummary, MapRow, StepRow, Summary, TrajectoryRow};

use anyhow::{anyhow, Context, Result};
use nalgebra::{Matrix3, Vector2, Vector3};

use crate::assoc::{self, Decision};
use crate::clock::Clock;
use crate::config::Config;
use crate::data::{Dataset, Event, GpsFix, LaserFrame};
use crate::ekf::Ekf;
use crate::eval::gps::{self, GpsResidual};
use crate::eval::stats::TimeStats;
use crate::model::{MotionModel, RangeBearing};

/// Options of one replay that are not part of the filter's configuration.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// The association method (a name of [`assoc::METHOD_NAMES`]).
    pub assoc: String,
    /// The time budget per step (ms): 214 ms, the laser period.
    pub budget_ms: f64,
    /// Check the covariance's health at every frame and stop at the first failure.
    pub check_health: bool,
    /// Keep every frame's association problem in the state form (JSON lines).
    pub dump_problems: bool,
    /// Stop after this many laser frames (`None`: the whole log).
    pub max_frames: Option<usize>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            assoc: "ocdjcbb".into(),
            budget_ms: 214.0,
            check_health: false,
            dump_problems: false,
            max_frames: None,
        }
    }
}

/// Everything a replay produces.
#[derive(Clone, Debug)]
pub struct ReplayResult {
    pub summary: Summary,
    pub steps: Vec<StepRow>,
    pub trajectory: Vec<TrajectoryRow>,
    pub map: Vec<MapRow>,
    pub gps_residuals: Vec<GpsResidual>,
    /// The GPS fixes the evaluation used, as read (GPS frame), one per row of
    /// `gps_residuals`: outliers and fixes outside the trajectory's span removed.
    pub gps_fixes: Vec<GpsFix>,
    /// One JSON problem per laser frame with measurements, when asked for.
    pub problems: Vec<String>,
}

/// A landmark's bookkeeping beside the filter state.
#[derive(Clone, Debug)]
struct LandmarkInfo {
    id: u64,
    created_frame: usize,
    hits: u32,
    tentative: bool,
}

/// The replay's filter and the bookkeeping around it.
struct Slam<'a> {
    cfg: &'a Config,
    sensor: RangeBearing,
    Q: nalgebra::Matrix2<f64>,
    ekf: Ekf,
    time: Option<f64>,
    control: Vector2<f64>,
    landmarks: Vec<LandmarkInfo>,
    next_id: u64,
}

impl<'a> Slam<'a> {
    fn new(cfg: &'a Config) -> Self {
        Slam {
            cfg,
            sensor: cfg.sensor_model(),
            Q: cfg.noise.Q(),
            ekf: Ekf::new(Vector3::zeros(), Matrix3::zeros()),
            time: None,
            control: Vector2::zeros(),
            landmarks: Vec::new(),
            next_id: 0,
        }
    }

    /// Predicts from the filter's time to `t` with the last control (zero-order hold).
    fn predict_to(&mut self, t: f64) {
        if let Some(t0) = self.time {
            let dt = t - t0;
            if dt > 0.0 {
                self.ekf
                    .predict(&self.cfg.vehicle as &dyn MotionModel, &self.control, &self.Q, dt);
            }
        }
        self.time = Some(self.time.map_or(t, |t0| t0.max(t)));
    }

    /// The frame's usable measurements `[range, bearing]` (inside the range limits).
    fn measurements(&self, frame: &LaserFrame) -> Vec<Vector2<f64>> {
        let (lo, hi) = (self.cfg.sensor.min_range, self.cfg.sensor.max_range);
        frame
            .detections
            .iter()
            .filter(|d| d.range >= lo && d.range <= hi)
            .map(|d| Vector2::new(d.range, d.bearing))
            .collect()
    }

    /// Applies the decisions: one batch update with the pairings, then the new landmarks.
    fn apply(&mut self, z: &[Vector2<f64>], decisions: &[Decision], frame_index: usize) -> Result<()> {
        let pairs: Vec<(usize, Vector2<f64>)> = decisions
            .iter()
            .zip(z)
            .filter_map(|(d, zi)| match d {
                Decision::Matched(j) => Some((*j, *zi)),
                _ => None,
            })
            .collect();
        if !pairs.is_empty() {
            self.ekf
                .update(&self.sensor, &pairs)
                .map_err(|e| anyhow!("{e}"))?;
            for (j, _) in &pairs {
                self.landmarks[*j].hits += 1;
            }
        }
        for (d, zi) in decisions.iter().zip(z) {
            if *d == Decision::New {
                self.ekf.augment(&self.sensor, zi);
                self.landmarks.push(LandmarkInfo {
                    id: self.next_id,
                    created_frame: frame_index,
                    hits: 0,
                    tentative: self.cfg.landmarks.tentative,
                });
                self.next_id += 1;
            }
        }
        Ok(())
    }

    /// Tentative-landmark management: confirms landmarks re-observed often enough and
    /// removes those whose window has passed without it. Returns how many were removed.
    fn manage_landmarks(&mut self, frame_index: usize) -> usize {
        let lm = &self.cfg.landmarks;
        if !lm.tentative {
            return 0;
        }
        let mut removed = 0;
        for j in (0..self.landmarks.len()).rev() {
            let info = &mut self.landmarks[j];
            if !info.tentative {
                continue;
            }
            if info.hits >= lm.confirm_hits {
                info.tentative = false;
            } else if frame_index >= info.created_frame + lm.window_frames as usize {
                self.ekf.remove_landmark(j);
                self.landmarks.remove(j);
                removed += 1;
            }
        }
        removed
    }

    fn trajectory_row(&self, time: f64) -> TrajectoryRow {
        let p = self.ekf.pose();
        let P = self.ekf.P();
        TrajectoryRow {
            time,
            x: p.x,
            y: p.y,
            phi: p.z,
            p_xx: P[(0, 0)],
            p_xy: P[(0, 1)],
            p_xphi: P[(0, 2)],
            p_yy: P[(1, 1)],
            p_yphi: P[(1, 2)],
            p_phiphi: P[(2, 2)],
        }
    }
}

/// Replays `data` with the method and configuration given. Progress is reported as
/// (laser frames done, total) through `progress`.
pub fn replay(
    data: &Dataset,
    cfg: &Config,
    opts: &ReplayOptions,
    clock: &dyn Clock,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ReplayResult> {
    let associator = assoc::build(&opts.assoc, &cfg.assoc)?;
    let total_frames = data
        .events
        .iter()
        .filter(|e| matches!(e, Event::Laser(_)))
        .count();
    let total_frames = opts.max_frames.map_or(total_frames, |m| m.min(total_frames));
    let mut slam = Slam::new(cfg);
    let mut steps = Vec::with_capacity(total_frames);
    let mut trajectory = Vec::with_capacity(data.events.len());
    let mut fixes: Vec<GpsFix> = Vec::new();
    let mut problems = Vec::new();
    let mut counts = DecisionCounts::default();
    let (mut n_odometry, mut n_detections, mut removed) = (0usize, 0usize, 0usize);
    let start = clock.now();
    let mut step_start = start;

    for event in &data.events {
        match event {
            Event::Odometry(o) => {
                slam.predict_to(o.time);
                slam.control = Vector2::new(o.speed, o.steering);
                n_odometry += 1;
                trajectory.push(slam.trajectory_row(o.time));
            }
            Event::Gps(g) => fixes.push(*g),
            Event::Laser(frame) => {
                if steps.len() >= total_frames {
                    break;
                }
                let k = steps.len();
                slam.predict_to(frame.time);
                let z = slam.measurements(frame);
                n_detections += frame.detections.len();
                let problem = slam.ekf.frame(&z, &slam.sensor);
                if opts.dump_problems && !z.is_empty() {
                    problems.push(assoc::problem::frame_to_json(&problem, Some(&cfg.assoc)).to_string());
                }
                let a0 = clock.now();
                let a = associator.associate(&problem).with_context(|| {
                    format!("association failed at laser frame {k} (t = {:.3} s)", frame.time)
                })?;
                let a1 = clock.now();
                slam.apply(&z, &a.decisions, k)
                    .with_context(|| format!("update failed at laser frame {k} (t = {:.3} s)", frame.time))?;
                removed += slam.manage_landmarks(k);
                if opts.check_health {
                    slam.ekf.check_health(1e-9).map_err(|e| {
                        anyhow!(
                            "health check failed at laser frame {k} (t = {:.3} s): {e}",
                            frame.time
                        )
                    })?;
                }
                let step_end = clock.now();
                let c = DecisionCounts::of(&a.decisions);
                counts.add(&c);
                steps.push(StepRow {
                    time: frame.time,
                    measurements: z.len(),
                    map_features: slam.ekf.n_landmarks(),
                    local_features: a.diag.local_features,
                    groups: a.diag.groups,
                    matched: c.matched,
                    new: c.new,
                    rejected: c.rejected,
                    assoc_ms: ms(a1.saturating_sub(a0)),
                    step_ms: ms(step_end.saturating_sub(step_start)),
                });
                trajectory.push(slam.trajectory_row(frame.time));
                step_start = step_end;
                progress(steps.len(), total_frames);
            }
        }
    }
    let wall_s = clock.now().saturating_sub(start).as_secs_f64();

    let traj_xy: Vec<(f64, f64, f64)> = trajectory.iter().map(|r| (r.time, r.x, r.y)).collect();
    let (gps_error_m, gps_residuals, gps_fixes) = match gps::evaluate(&traj_xy, &fixes, &cfg.gps) {
        Ok(e) => (Some(e.errors), e.residuals, e.fixes),
        Err(_) => (None, Vec::new(), Vec::new()),
    };
    let map = map_rows(&slam);
    let assoc_ms: Vec<f64> = steps.iter().map(|s| s.assoc_ms).collect();
    let step_ms: Vec<f64> = steps.iter().map(|s| s.step_ms).collect();
    let over_budget_steps = assoc_ms.iter().filter(|t| **t > opts.budget_ms).count();
    let summary = Summary {
        assoc: opts.assoc.clone(),
        data_format: serde_json::to_value(data.format)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default(),
        scans: steps.len(),
        odometry: n_odometry,
        gps: fixes.len(),
        detections: n_detections,
        measurements_used: counts.total(),
        landmarks: slam.ekf.n_landmarks(),
        landmarks_removed: removed,
        matched: counts.matched,
        new: counts.new,
        rejected: counts.rejected,
        gps_error_m: gps_error_m.map(GpsSummary::from),
        assoc_ms: TimeStats::of(&assoc_ms),
        step_ms: TimeStats::of(&step_ms),
        budget_ms: opts.budget_ms,
        over_budget_steps,
        over_budget_steps_step: step_ms.iter().filter(|t| **t > opts.budget_ms).count(),
        wall_s,
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    Ok(ReplayResult {
        summary,
        steps,
        trajectory,
        map,
        gps_residuals,
        gps_fixes,
        problems,
    })
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn map_rows(slam: &Slam<'_>) -> Vec<MapRow> {
    let P = slam.ekf.P();
    slam.landmarks
        .iter()
        .enumerate()
        .map(|(j, info)| {
            let m = slam.ekf.landmark(j);
            let k = 3 + 2 * j;
            MapRow {
                id: info.id,
                x: m.x,
                y: m.y,
                sxx: P[(k, k)],
                sxy: P[(k, k + 1)],
                syy: P[(k + 1, k + 1)],
                observed: info.hits + 1,
                tentative: info.tentative,
            }
        })
        .collect()
}
