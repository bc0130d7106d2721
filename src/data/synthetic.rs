//! A synthetic Victoria Park log with known truth: the real log's drive, a world where the
//! filter's model holds (or fails in one chosen way), written in the detections format so
//! that every command reads it with `--data`.
//!
//! - **Truth.** The recorded controls are taken as the true ones and integrated with the
//!   vehicle model as the replay predicts (at every odometry sample with the previous
//!   control, and at every laser frame of the real log to its time; the replay of the
//!   synthetic log splits its steps at the frames with detections only, which moves its
//!   noise-free dead reckoning by about 1e-4 m a split). The true laser pose at a GPS
//!   time is predicted from the last event without changing the integration's steps.
//! - **Trees.** Dart throwing over the path's bounding box (margin `corridor_m`): a point
//!   is a tree when it lies within `corridor_m` of the path and at least `spacing_m` from
//!   every tree before it; `trees_per_ha` darts per hectare of the box.
//! - **Laser frames** at the real log's frame times; a tree within `max_range_m` (and
//!   beyond 1 m) and inside the detector's field of view (bearing in `[m, π − m]`,
//!   `m` = 5π/306, the detector's edge margin) is detected with probability
//!   `detection_probability`, with Gaussian noise on range and bearing. A frame without a
//!   detection is absent, as in `measurements.dat`.
//! - **Odometry** as the filter models it: each recorded sample is the truth's plus
//!   Gaussian noise (`speed_noise`, `steering_noise_deg`), held until the next sample.
//! - **GPS**: the true laser position at the real log's GPS times, plus white noise
//!   `gps_noise_m` per axis when asked.
//! - **Model errors** the filter does not know, one at a time or together: a speed scale
//!   and a steering bias on the recorded odometry, a range and a bearing bias on every
//!   detection, a range error of each tree's own (drawn once per tree).
//!
//! Every draw comes from ChaCha8 streams keyed by the seed and the purpose (trees, laser,
//! odometry, GPS): the log is a pure function of the real log, the options and the seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use super::{Dataset, Detection, Event, GpsFix, LaserFrame, Odometry};
use crate::model::{MotionModel, VictoriaPark};

/// The detector's edge margin (rad): detections closer to the field of view's edges are
/// dropped by the ACFR detector (step 7).
pub use crate::detect::EDGE_MARGIN;

/// How the synthetic log is made (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SyntheticOptions {
    pub seed: u64,
    /// Odometry noise per sample: speed (m/s), steering (degrees). Default the paper's
    /// σv = 0.8 m/s, σG = 1.8°, what the filter assumes.
    pub speed_noise: f64,
    pub steering_noise_deg: f64,
    /// Detection noise: range (m), bearing (degrees). Default the paper's 1.5 m, 2.8°.
    pub range_noise_m: f64,
    pub bearing_noise_deg: f64,
    pub detection_probability: f64,
    pub max_range_m: f64,
    /// Darts per hectare of the path's bounding box.
    pub trees_per_ha: f64,
    pub corridor_m: f64,
    pub spacing_m: f64,
    /// White noise per axis on the GPS fixes (m).
    pub gps_noise_m: f64,
    /// Model errors: recorded speed = scale × true speed; recorded steering = true + bias;
    /// detected range = true range + bias.
    pub speed_scale: f64,
    pub steering_bias_deg: f64,
    pub range_bias_m: f64,
    /// Model errors: every detection's bearing = true + this (degrees); each tree's own
    /// range error, drawn once per tree from N(0, this²) (m) and added to every detection
    /// of it.
    pub bearing_bias_deg: f64,
    pub tree_range_sd_m: f64,
    /// Model error: each scan is taken this long (s) before its stamp, the real log's
    /// frame time: its detections are of the true pose then (`truth.csv` holds the poses
    /// at the times the scans were taken).
    pub laser_delay_s: f64,
}

impl Default for SyntheticOptions {
    fn default() -> Self {
        SyntheticOptions {
            seed: 1,
            speed_noise: 0.8,
            steering_noise_deg: 1.8,
            range_noise_m: 1.5,
            bearing_noise_deg: 2.8,
            detection_probability: 0.9,
            max_range_m: 40.0,
            trees_per_ha: 45.0,
            corridor_m: 35.0,
            spacing_m: 5.0,
            gps_noise_m: 0.0,
            speed_scale: 1.0,
            steering_bias_deg: 0.0,
            range_bias_m: 0.0,
            bearing_bias_deg: 0.0,
            tree_range_sd_m: 0.0,
            laser_delay_s: 0.0,
        }
    }
}

impl SyntheticOptions {
    /// Checks every value; the message names the option (as `vpslam synthetic` spells it).
    pub fn validate(&self) -> Result<(), String> {
        let nonneg = [
            ("--speed-noise", self.speed_noise),
            ("--steering-noise-deg", self.steering_noise_deg),
            ("--range-noise-m", self.range_noise_m),
            ("--bearing-noise-deg", self.bearing_noise_deg),
            ("--gps-noise-m", self.gps_noise_m),
            ("--tree-range-sd-m", self.tree_range_sd_m),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} {v}: expected a finite value ≥ 0"));
            }
        }
        // Upper bounds keep the dart throwing (box area × density, each against the path)
        // to a bounded amount of work.
        let bounded = [
            ("--max-range-m", self.max_range_m, 1_000.0),
            ("--trees-per-ha", self.trees_per_ha, 10_000.0),
            ("--corridor-m", self.corridor_m, 1_000.0),
            ("--speed-scale", self.speed_scale, 10.0),
        ];
        for (name, v, max) in bounded {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(format!("{name} {v}: expected a value in (0, {max}]"));
            }
        }
        if !(self.spacing_m.is_finite() && (0.0..=1_000.0).contains(&self.spacing_m)) {
            return Err(format!(
                "--spacing-m {}: expected a value in [0, 1000]",
                self.spacing_m
            ));
        }
        if !(self.detection_probability > 0.0 && self.detection_probability <= 1.0) {
            return Err(format!(
                "--detection-probability {}: expected a value in (0, 1]",
                self.detection_probability
            ));
        }
        for (name, v) in [
            ("--steering-bias-deg", self.steering_bias_deg),
            ("--range-bias-m", self.range_bias_m),
            ("--bearing-bias-deg", self.bearing_bias_deg),
        ] {
            if !v.is_finite() {
                return Err(format!("{name} {v}: expected a finite number"));
            }
        }
        if !(self.laser_delay_s.is_finite() && self.laser_delay_s.abs() < 1.0) {
            return Err(format!(
                "--laser-delay-s {}: expected a number of seconds within ±1",
                self.laser_delay_s
            ));
        }
        Ok(())
    }
}

/// The true laser pose at one time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TruePose {
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub phi: f64,
}

/// One tree of the synthetic world.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Tree {
    pub id: usize,
    pub x: f64,
    pub y: f64,
}

/// A synthetic log and its truth.
#[derive(Clone, Debug)]
pub struct SyntheticLog {
    pub odometry: Vec<Odometry>,
    /// Frames with at least one detection (as `measurements.dat` holds them).
    pub laser: Vec<LaserFrame>,
    pub gps: Vec<GpsFix>,
    /// The true laser pose at every laser frame of the real log (detections or not).
    pub truth: Vec<TruePose>,
    pub trees: Vec<Tree>,
}

/// Stream keys of the draws.
const TREES: u64 = 1;
const LASER: u64 = 2;
const ODOMETRY: u64 = 3;
const GPS: u64 = 4;
const TREE_ERRORS: u64 = 5;

fn stream(seed: u64, purpose: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(purpose);
    rng
}

/// What one integration pass over the real log's events yields.
struct Pass {
    /// The true pose at each laser frame.
    frames: Vec<TruePose>,
    gps: Vec<GpsFix>,
}

/// Integrates the real log's controls as the replay predicts (see the module docs).
fn integrate(model: &VictoriaPark, base: &Dataset) -> Pass {
    let mut x = nalgebra::Vector3::zeros();
    let mut time: Option<f64> = None;
    let mut u = nalgebra::Vector2::zeros();
    let mut pass = Pass {
        frames: Vec::new(),
        gps: Vec::new(),
    };
    let advance =
        |x: &mut nalgebra::Vector3<f64>, t: f64, u: &nalgebra::Vector2<f64>, time: &mut Option<f64>| {
            if let Some(t0) = *time {
                if t - t0 > 0.0 {
                    *x = model.predict(x, u, t - t0);
                }
            }
            *time = Some(time.map_or(t, |t0| t0.max(t)));
        };
    for e in &base.events {
        match e {
            Event::Odometry(o) => {
                advance(&mut x, o.time, &u, &mut time);
                u = nalgebra::Vector2::new(o.speed, o.steering);
            }
            Event::Laser(l) => {
                advance(&mut x, l.time, &u, &mut time);
                pass.frames.push(TruePose {
                    time: l.time,
                    x: x.x,
                    y: x.y,
                    phi: x.z,
                });
            }
            Event::Gps(g) => {
                let at = match time {
                    Some(t0) if g.time > t0 => model.predict(&x, &u, g.time - t0),
                    _ => x,
                };
                pass.gps.push(GpsFix {
                    time: g.time,
                    x: at.x,
                    y: at.y,
                });
            }
        }
    }
    pass
}

/// The most darts [`place_trees`] throws.
const MAX_DARTS: f64 = 2e6;

/// Places the trees along `path` (see the module docs); the path must be finite.
fn place_trees(path: &[TruePose], o: &SyntheticOptions) -> Result<Vec<Tree>, String> {
    if path.is_empty() {
        return Ok(Vec::new());
    }
    // The path every ~1 m is enough to measure a distance to it within the corridor.
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for p in path {
        if pts.last().is_none_or(|&(x, y)| (p.x - x).hypot(p.y - y) >= 1.0) {
            pts.push((p.x, p.y));
        }
    }
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for &(x, y) in &pts {
        lo = (lo.0.min(x), lo.1.min(y));
        hi = (hi.0.max(x), hi.1.max(y));
    }
    let m = o.corridor_m;
    let (lo, hi) = ((lo.0 - m, lo.1 - m), (hi.0 + m, hi.1 + m));
    let darts = ((hi.0 - lo.0) * (hi.1 - lo.1) / 10_000.0 * o.trees_per_ha).round();
    if darts > MAX_DARTS {
        return Err(format!(
            "{darts} darts ({} ha of the path's box at --trees-per-ha {}): more than {MAX_DARTS}; lower --trees-per-ha or --corridor-m",
            ((hi.0 - lo.0) * (hi.1 - lo.1) / 10_000.0).round(),
            o.trees_per_ha
        ));
    }
    let darts = darts as usize;
    let mut rng = stream(o.seed, TREES);
    let mut trees: Vec<Tree> = Vec::new();
    for _ in 0..darts {
        let (x, y) = (rng.random_range(lo.0..hi.0), rng.random_range(lo.1..hi.1));
        let near_path = pts.iter().any(|&(px, py)| (x - px).hypot(y - py) < m);
        let spaced = trees.iter().all(|t| (x - t.x).hypot(y - t.y) >= o.spacing_m);
        if near_path && spaced {
            trees.push(Tree {
                id: trees.len(),
                x,
                y,
            });
        }
    }
    Ok(trees)
}

/// The laser's range-bearing model (only its prediction is used).
fn laser_sensor() -> crate::model::RangeBearing {
    crate::model::RangeBearing::new(crate::model::BearingConvention::Laser, 1.0, 1.0, f64::INFINITY)
}

/// A zero-mean normal with standard deviation `sigma` (a point mass at 0 for σ = 0).
fn normal(sigma: f64) -> Normal<f64> {
    // `validate` guarantees a finite σ ≥ 0, which Normal accepts.
    Normal::new(0.0, sigma).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("σ = 0 is valid"))
}

/// Makes the synthetic log from the real log `base` (its odometry, laser and GPS times).
pub fn generate(base: &Dataset, model: &VictoriaPark, o: &SyntheticOptions) -> Result<SyntheticLog, String> {
    o.validate()?;
    let pass = integrate(model, &base.with_laser_delay(o.laser_delay_s));
    // The frames keep their order under a delay: the n-th pose is the n-th scan's.
    let stamps: Vec<f64> = base
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Laser(l) => Some(l.time),
            _ => None,
        })
        .collect();
    if pass.frames.is_empty() {
        return Err(format!(
            "{}: the log has no laser frame to place the trees along",
            base.dir.display()
        ));
    }
    if let Some(p) = pass
        .frames
        .iter()
        .find(|p| !(p.x.is_finite() && p.y.is_finite() && p.phi.is_finite()))
    {
        return Err(format!(
            "{}: the path integrated from its odometry is not finite at {} s (a steering angle near ±atan(L/H) or a speed beyond reason)",
            base.dir.display(),
            p.time
        ));
    }
    let trees = place_trees(&pass.frames, o)?;
    let mut tree_rng = stream(o.seed, TREE_ERRORS);
    let nt = normal(o.tree_range_sd_m);
    let tree_error: Vec<f64> = trees.iter().map(|_| nt.sample(&mut tree_rng)).collect();
    let bearing_bias = o.bearing_bias_deg.to_radians();
    let mut laser_rng = stream(o.seed, LASER);
    let (nr, nb) = (normal(o.range_noise_m), normal(o.bearing_noise_deg.to_radians()));
    let sensor = laser_sensor();
    let mut laser = Vec::new();
    for (p, &stamp) in pass.frames.iter().zip(&stamps) {
        let pose = nalgebra::Vector3::new(p.x, p.y, p.phi);
        let mut detections = Vec::new();
        for (t, te) in trees.iter().zip(&tree_error) {
            let z = sensor.predict(&pose, &nalgebra::Vector2::new(t.x, t.y));
            let (r, b) = (z.x, z.y);
            if !(r > 1.0
                && r <= o.max_range_m
                && (EDGE_MARGIN..=std::f64::consts::PI - EDGE_MARGIN).contains(&b))
            {
                continue;
            }
            // Every draw is made whatever is kept, so one option does not shift the others.
            let keep = laser_rng.random::<f64>() < o.detection_probability;
            let (er, eb) = (nr.sample(&mut laser_rng), nb.sample(&mut laser_rng));
            let (range, bearing) = (r + o.range_bias_m + te + er, b + bearing_bias + eb);
            if keep && range > 0.0 && (0.0..=std::f64::consts::PI).contains(&bearing) {
                detections.push(Detection {
                    range,
                    bearing,
                    diameter: 0.3,
                });
            }
        }
        if !detections.is_empty() {
            laser.push(LaserFrame::new(stamp, detections));
        }
    }
    if laser.is_empty() {
        return Err(format!(
            "no tree was detected in any of the {} laser frames ({} trees): the options leave the log without detections",
            pass.frames.len(),
            trees.len()
        ));
    }
    let mut odo_rng = stream(o.seed, ODOMETRY);
    let (nv, ng) = (normal(o.speed_noise), normal(o.steering_noise_deg.to_radians()));
    let bias = o.steering_bias_deg.to_radians();
    let odometry = base
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Odometry(od) => Some(*od),
            _ => None,
        })
        .map(|od| Odometry {
            time: od.time,
            speed: od.speed * o.speed_scale + nv.sample(&mut odo_rng),
            steering: od.steering + bias + ng.sample(&mut odo_rng),
        })
        .collect();
    let mut gps_rng = stream(o.seed, GPS);
    let ng = normal(o.gps_noise_m);
    let gps = pass
        .gps
        .iter()
        .map(|g| GpsFix {
            time: g.time,
            x: g.x + ng.sample(&mut gps_rng),
            y: g.y + ng.sample(&mut gps_rng),
        })
        .collect();
    Ok(SyntheticLog {
        odometry,
        laser,
        gps,
        truth: pass.frames,
        trees,
    })
}

/// The log's `inputs.dat` text: `%10.3f %12.6f %12.8f` (time s, speed m/s, steering rad).
pub fn format_inputs(odometry: &[Odometry]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    for o in odometry {
        let _ = writeln!(s, "{:10.3} {:12.6} {:12.8}", o.time, o.speed, o.steering);
    }
    s
}

/// The log's `gps.dat` text: `%10.3f %12.5f %12.5f` (time s, x m, y m).
pub fn format_gps(gps: &[GpsFix]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    for g in gps {
        let _ = writeln!(s, "{:10.3} {:12.5} {:12.5}", g.time, g.x, g.y);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{merge_by_time, DataFormat};

    /// A short drive: 30 s at 3 m/s with a gentle left turn, odometry at 40 Hz, laser at
    /// 5 Hz, GPS at 5 Hz offset by 0.1 s.
    fn drive() -> Dataset {
        drive_with_gps(0.1)
    }

    /// [`drive`] with the GPS fixes `offset` seconds after the laser frames.
    fn drive_with_gps(offset: f64) -> Dataset {
        let laser = (1..150)
            .map(|k| LaserFrame::new(k as f64 * 0.2, vec![]))
            .collect();
        let gps = (0..150)
            .map(|k| GpsFix {
                time: k as f64 * 0.2 + offset,
                x: 0.0,
                y: 0.0,
            })
            .collect();
        Dataset {
            format: DataFormat::Detections,
            dir: "drive".into(),
            events: merge_by_time(recorded(), laser, gps),
        }
    }

    /// The drive's odometry.
    fn recorded() -> Vec<Odometry> {
        (0..1200)
            .map(|k| Odometry {
                time: k as f64 * 0.025,
                speed: 3.0,
                steering: 0.05,
            })
            .collect()
    }

    #[test]
    fn noise_free_detections_are_the_trees_seen_from_the_true_pose() {
        let o = SyntheticOptions {
            speed_noise: 0.0,
            steering_noise_deg: 0.0,
            range_noise_m: 0.0,
            bearing_noise_deg: 0.0,
            detection_probability: 1.0,
            ..SyntheticOptions::default()
        };
        let model = VictoriaPark::default();
        let log = generate(&drive(), &model, &o).expect("present");
        assert!(log.trees.len() > 20, "{} trees", log.trees.len());
        assert_eq!(log.truth.len(), 149);
        // Without noise the recorded odometry is the truth's.
        let base = recorded();
        assert_eq!(log.odometry, base);
        // Each detection is a tree's range and bearing from the true pose, and every
        // visible tree is detected.
        let sensor = laser_sensor();
        for f in &log.laser {
            let p = log.truth.iter().find(|p| p.time == f.time).expect("present");
            let pose = nalgebra::Vector3::new(p.x, p.y, p.phi);
            let visible: Vec<_> = log
                .trees
                .iter()
                .map(|t| sensor.predict(&pose, &nalgebra::Vector2::new(t.x, t.y)))
                .filter(|z| {
                    z.x > 1.0
                        && z.x <= 40.0
                        && (EDGE_MARGIN..=std::f64::consts::PI - EDGE_MARGIN).contains(&z.y)
                })
                .collect();
            assert_eq!(f.detections.len(), visible.len());
            for (d, z) in f.detections.iter().zip(&visible) {
                assert!((d.range - z.x).abs() < 1e-12 && (d.bearing - z.y).abs() < 1e-12);
            }
        }
        // The trees keep their spacing and stay in the corridor.
        for (i, a) in log.trees.iter().enumerate() {
            for b in &log.trees[..i] {
                assert!((a.x - b.x).hypot(a.y - b.y) >= 5.0);
            }
            assert!(log.truth.iter().any(|p| (a.x - p.x).hypot(a.y - p.y) < 36.0));
        }
        // The GPS fixes lie on the true path, between the frames around them (on an arc a
        // hair longer than the chord).
        for g in &log.gps[1..log.gps.len() - 1] {
            let before = log
                .truth
                .iter()
                .rev()
                .find(|p| p.time <= g.time)
                .expect("present");
            let after = log.truth.iter().find(|p| p.time >= g.time).expect("present");
            let d = (g.x - before.x).hypot(g.y - before.y) + (g.x - after.x).hypot(g.y - after.y);
            let chord = (after.x - before.x).hypot(after.y - before.y);
            assert!(d <= 1.01 * chord + 1e-9, "{d} against a chord of {chord}");
        }
    }

    #[test]
    fn the_log_is_a_function_of_the_seed() {
        let model = VictoriaPark::default();
        let a = generate(&drive(), &model, &SyntheticOptions::default()).expect("present");
        let b = generate(&drive(), &model, &SyntheticOptions::default()).expect("present");
        assert_eq!(a.laser, b.laser);
        assert_eq!(a.odometry, b.odometry);
        let c = generate(
            &drive(),
            &model,
            &SyntheticOptions {
                seed: 2,
                ..SyntheticOptions::default()
            },
        )
        .expect("present");
        assert_ne!(a.trees, c.trees);
        // A model error changes what it names and nothing else.
        let d = generate(
            &drive(),
            &model,
            &SyntheticOptions {
                range_bias_m: 0.3,
                ..SyntheticOptions::default()
            },
        )
        .expect("present");
        assert_eq!(a.odometry, d.odometry);
        assert_eq!(a.trees, d.trees);
        for (fa, fd) in a.laser.iter().zip(&d.laser) {
            for (da, dd) in fa.detections.iter().zip(&fd.detections) {
                assert!((dd.range - da.range - 0.3).abs() < 1e-9 && dd.bearing == da.bearing);
            }
        }
    }

    #[test]
    fn bad_options_are_named() {
        let base = drive();
        let model = VictoriaPark::default();
        for (o, name) in [
            (
                SyntheticOptions {
                    detection_probability: 0.0,
                    ..Default::default()
                },
                "--detection-probability",
            ),
            (
                SyntheticOptions {
                    range_noise_m: -1.0,
                    ..Default::default()
                },
                "--range-noise-m",
            ),
            (
                SyntheticOptions {
                    speed_scale: f64::NAN,
                    ..Default::default()
                },
                "--speed-scale",
            ),
            (
                SyntheticOptions {
                    bearing_bias_deg: f64::NAN,
                    ..Default::default()
                },
                "--bearing-bias-deg",
            ),
            (
                SyntheticOptions {
                    trees_per_ha: 1e9,
                    ..Default::default()
                },
                "--trees-per-ha",
            ),
        ] {
            let e = generate(&base, &model, &o).expect_err("refused");
            assert!(e.starts_with(name), "{e}");
        }
        // Options that leave no detection at all are refused too.
        let none = SyntheticOptions {
            max_range_m: 0.5,
            ..Default::default()
        };
        let e = generate(&base, &model, &none).expect_err("refused");
        assert!(e.starts_with("no tree was detected"), "{e}");
    }

    #[test]
    fn a_gps_fix_at_a_frame_time_is_the_true_pose_there() {
        // GPS at the laser frames' own times: merged first at equal times, its fix is
        // predicted from the last odometry sample over the same step the integration takes.
        let d = drive_with_gps(0.0);
        let log = generate(&d, &VictoriaPark::default(), &SyntheticOptions::default()).expect("generates");
        // The first fix, at 0 s, comes before any frame.
        assert_eq!(log.gps.len(), log.truth.len() + 1);
        for (g, p) in log.gps[1..].iter().zip(&log.truth) {
            assert_eq!((g.time, g.x, g.y), (p.time, p.x, p.y));
        }
    }
}
