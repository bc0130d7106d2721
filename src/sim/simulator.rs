//! The simulator proper: way-point following, noisy controls, observations with ground truth.

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::Serialize;

use super::map::SimMap;
use super::{ObservationOrder, SimConfig, SimError};
use crate::geometry::wrap_angle;
use crate::model::{BearingConvention, Bicycle, MotionModel, RangeBearing};

/// The seed of one Monte Carlo run: the study seed and the run index. Run `k` of a study is
/// the same whatever else runs (and on however many threads).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct RunSeed {
    pub seed: u64,
    pub run: u64,
}

impl From<u64> for RunSeed {
    /// Run 0 of `seed`.
    fn from(seed: u64) -> Self {
        RunSeed { seed, run: 0 }
    }
}

impl RunSeed {
    /// Independent random streams of one run (ChaCha8 with the 32-byte key
    /// `seed ‖ run ‖ "vpslam-simulator"` and one stream number per purpose), so that, e.g.,
    /// switching clutter on does not change the control noise.
    fn rng(self, stream: Stream) -> ChaCha8Rng {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&self.seed.to_le_bytes());
        key[8..16].copy_from_slice(&self.run.to_le_bytes());
        key[16..].copy_from_slice(b"vpslam-simulator");
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(stream as u64);
        rng
    }
}

#[derive(Clone, Copy)]
enum Stream {
    Control = 0,
    Observation = 1,
    Detection = 2,
    Clutter = 3,
}

/// One measurement of a scan with its ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SimObservation {
    /// `[range (m), bearing (rad, relative to the heading, wrapped to (−π, π])]`, noisy.
    pub z: Vector2<f64>,
    /// Index of the landmark it came from; `None` for clutter.
    pub landmark: Option<usize>,
}

/// One control step of the simulation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimStep {
    /// Control step index, from 0.
    pub step: usize,
    /// True pose after this step's motion (where the scan, if any, is taken).
    pub true_pose: Vector3<f64>,
    /// The noise-free control `[V, G]` the truth moved with.
    pub control_true: Vector2<f64>,
    /// The control the filter receives: `[V + N(0, σV²), G + N(0, σG²)]`.
    pub control_noisy: Vector2<f64>,
    /// Duration of the step (s).
    pub dt: f64,
    /// The scan taken at the end of this step, every `observe_every`-th step.
    pub observations: Option<Vec<SimObservation>>,
}

/// How the simulation ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Finish {
    /// Still running.
    Running,
    /// All way-point loops completed.
    Completed,
    /// Stopped at `max_control_steps` before completing the loops.
    StepLimit,
}

/// Bailey's simulator as a stepper: [`Simulator::next_step`] (or the [`Iterator`]) yields
/// one [`SimStep`] per control step until the last way point of the last loop is reached.
///
/// Each step, as Bailey's `ekfslam_sim`:
/// 1. steering (`compute_steering`): if the current way point is closer than
///    `waypoint_radius`, switch to the next one; steer toward it by
///    `wrap(bearing to way point − φ − G)`, limited to ±rate·Δt, and clip G to ±max. On
///    the step the last way point is reached, G is left unchanged and the next loop starts
///    (or, after the last loop, this step is the final one);
/// 2. the truth moves with `[V, G]` by the bicycle model (Eq. 21);
/// 3. the noisy control is drawn;
/// 4. every `observe_every`-th step, the scan is taken from the new true pose.
pub struct Simulator<'a> {
    map: &'a SimMap,
    cfg: SimConfig,
    model: Bicycle,
    sensor: RangeBearing,
    pose: Vector3<f64>,
    steering: f64,
    waypoint: usize,
    loops_left: usize,
    step: usize,
    finish: Finish,
    last_step: bool,
    rng_control: ChaCha8Rng,
    rng_obs: ChaCha8Rng,
    rng_detect: ChaCha8Rng,
    rng_clutter: ChaCha8Rng,
    clutter: Option<Poisson<f64>>,
}

impl<'a> Simulator<'a> {
    /// A simulator for run 0 of `seed` (or any run, passing a [`RunSeed`]).
    pub fn new(map: &'a SimMap, cfg: &SimConfig, seed: impl Into<RunSeed>) -> Result<Self, SimError> {
        cfg.validate()?;
        map.validate()?;
        let seed = seed.into();
        let clutter = if cfg.clutter_mean > 0.0 {
            Some(Poisson::new(cfg.clutter_mean).map_err(|e| {
                SimError::InvalidConfig(format!("`clutter_mean` = {}: {e}", cfg.clutter_mean))
            })?)
        } else {
            None
        };
        Ok(Simulator {
            map,
            cfg: cfg.clone(),
            model: Bicycle {
                wheel_base: cfg.wheel_base,
                steering: cfg.steering,
            },
            sensor: RangeBearing::new(
                BearingConvention::Vehicle,
                cfg.sigma_range,
                cfg.sigma_bearing(),
                cfg.max_range,
            ),
            pose: Vector3::from(cfg.start_pose),
            steering: 0.0,
            waypoint: 0,
            loops_left: cfg.loops,
            step: 0,
            finish: Finish::Running,
            last_step: false,
            rng_control: seed.rng(Stream::Control),
            rng_obs: seed.rng(Stream::Observation),
            rng_detect: seed.rng(Stream::Detection),
            rng_clutter: seed.rng(Stream::Clutter),
            clutter,
        })
    }

    /// The current true pose.
    pub fn pose(&self) -> Vector3<f64> {
        self.pose
    }
    /// The current (true) steering angle G (rad).
    pub fn steering(&self) -> f64 {
        self.steering
    }
    /// Index of the way point currently steered to.
    pub fn waypoint(&self) -> usize {
        self.waypoint
    }
    /// How the simulation ended (or [`Finish::Running`]).
    pub fn finish(&self) -> Finish {
        self.finish
    }
    /// The sensor model of the observations (vehicle bearing convention, `R`, range).
    pub fn sensor(&self) -> &RangeBearing {
        &self.sensor
    }

    /// Advances one control step; `None` once the loops are done or the step limit is hit.
    pub fn next_step(&mut self) -> Option<SimStep> {
        if self.finish != Finish::Running {
            return None;
        }
        if self.last_step {
            self.finish = Finish::Completed;
            return None;
        }
        if self.step >= self.cfg.max_control_steps {
            self.finish = Finish::StepLimit;
            return None;
        }
        self.steer();
        let u = Vector2::new(self.cfg.speed, self.steering);
        self.pose = self.model.predict(&self.pose, &u, self.cfg.dt);
        let nv: f64 = self.rng_control.sample(StandardNormal);
        let ng: f64 = self.rng_control.sample(StandardNormal);
        let noisy = Vector2::new(
            u.x + self.cfg.sigma_speed * nv,
            u.y + self.cfg.sigma_steering() * ng,
        );
        let observations = if (self.step + 1) % self.cfg.observe_every == 0 {
            Some(self.observe())
        } else {
            None
        };
        let out = SimStep {
            step: self.step,
            true_pose: self.pose,
            control_true: u,
            control_noisy: noisy,
            dt: self.cfg.dt,
            observations,
        };
        self.step += 1;
        Some(out)
    }

    /// Bailey's `compute_steering` plus the loop bookkeeping of `ekfslam_sim`.
    fn steer(&mut self) {
        let wps = &self.map.waypoints;
        let cwp = wps[self.waypoint];
        if (cwp - self.pose.xy()).norm_squared() < self.cfg.waypoint_radius.powi(2) {
            self.waypoint += 1;
            if self.waypoint == wps.len() {
                self.waypoint = 0;
                if self.loops_left > 1 {
                    self.loops_left -= 1;
                } else {
                    self.last_step = true;
                }
                return;
            }
        }
        let target = wps[self.waypoint];
        let d = target - self.pose.xy();
        let mut delta = wrap_angle(d.y.atan2(d.x) - self.pose.z - self.steering);
        let max_delta = self.cfg.max_steering_rate() * self.cfg.dt;
        delta = delta.clamp(-max_delta, max_delta);
        let max_g = self.cfg.max_steering();
        self.steering = (self.steering + delta).clamp(-max_g, max_g);
    }

    /// The scan from the current true pose.
    fn observe(&mut self) -> Vec<SimObservation> {
        let sr = self.cfg.sigma_range;
        let sb = self.cfg.sigma_bearing();
        let mut out = Vec::new();
        for j in visible_landmarks(&self.pose, &self.map.landmarks, self.cfg.max_range) {
            let detected = self.rng_detect.random::<f64>() < self.cfg.detection_probability;
            if !detected {
                continue;
            }
            let zt = self.sensor.predict(&self.pose, &self.map.landmarks[j]);
            let nr: f64 = self.rng_obs.sample(StandardNormal);
            let nb: f64 = self.rng_obs.sample(StandardNormal);
            out.push(SimObservation {
                z: Vector2::new(zt.x + sr * nr, wrap_angle(zt.y + sb * nb)),
                landmark: Some(j),
            });
        }
        if let Some(poisson) = &self.clutter {
            let count = poisson.sample(&mut self.rng_clutter) as usize;
            for _ in 0..count {
                let r = self.cfg.max_range * self.rng_clutter.random::<f64>().sqrt();
                let b = (self.rng_clutter.random::<f64>() - 0.5) * std::f64::consts::PI;
                out.push(SimObservation {
                    z: Vector2::new(r, b),
                    landmark: None,
                });
            }
        }
        if self.cfg.observation_order == ObservationOrder::Bearing {
            out.sort_by(|a, b| {
                a.z.y
                    .total_cmp(&b.z.y)
                    .then(a.z.x.total_cmp(&b.z.x))
                    .then(a.landmark.cmp(&b.landmark))
            });
        }
        out
    }
}

impl Iterator for Simulator<'_> {
    type Item = SimStep;
    fn next(&mut self) -> Option<SimStep> {
        self.next_step()
    }
}

/// Indices (ascending) of the landmarks in the forward half-disc of `pose`: positive
/// projection on the heading and closer than `max_range` (Bailey's
/// `get_visible_landmarks`; a landmark exactly abeam or exactly at `max_range` is not seen).
pub fn visible_landmarks<'l>(
    pose: &Vector3<f64>,
    landmarks: &'l [Vector2<f64>],
    max_range: f64,
) -> impl Iterator<Item = usize> + 'l {
    let (s, c) = pose.z.sin_cos();
    let (x, y) = (pose.x, pose.y);
    let r2 = max_range * max_range;
    landmarks.iter().enumerate().filter_map(move |(j, l)| {
        let dx = l.x - x;
        let dy = l.y - y;
        (dx * c + dy * s > 0.0 && dx * dx + dy * dy < r2).then_some(j)
    })
}
