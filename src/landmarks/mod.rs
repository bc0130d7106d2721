//! Landmark management: which map features stay in the state. One mechanism for the replay
//! and the simulator.
//!
//! EKF-SLAM as the paper runs it keeps every feature it creates. Under clutter (a detector
//! firing on posts, people, bushes) and missed detections that map grows without bound: every
//! spurious detection becomes a feature, the state and the O(k·n²) update grow with it, and
//! spurious features attract real measurements. The standard remedies, all available here
//! (`[landmarks] policy = …`):
//!
//! | policy | a feature is removed when … |
//! |---|---|
//! | `none` | never (the paper's protocol) |
//! | `m-of-n` | it is not matched `confirm_hits` (M) times within `window_frames` (N) frames of its creation (then it is confirmed for good) |
//! | `quality` | its detection score — an exponentially weighted share of the frames in which it was predicted visible and was matched (`decay` per visible frame) — falls below `quality_min` after at least `min_visible` visible frames (the default, chosen by measurement) |
//! | `misses` | it was predicted visible and not matched in `max_misses` consecutive frames |
//! | `existence` | its existence probability (detection probability, predicted visibility, clutter intensity: [`existence`]) falls below `min_existence`; new landmarks are born outside the filter as candidates and enter it when their existence reaches `confirm_existence` |
//!
//! *Missed* (negative evidence, what the quality score and the miss count use): after the
//! frame's update, the feature is *predicted visible* — inside the sensor's field of view
//! (bearing at least `visible_margin_deg` inside it) and its range within
//! `[min_range + visible_margin_m, max_range − visible_margin_m]`, so a feature at the edge,
//! where a detection may fall outside the limits, is not judged — and no measurement of
//! the frame lies within `miss_gate` (an individual NIS) of its predicted measurement,
//! except measurements paired with other features (those are explained: a duplicate
//! beside the feature that takes its measurements is missed). A feature with an unpaired
//! measurement near it (rejected, or made a new feature) is neither matched nor missed: the
//! frame is inconclusive for it. So a filter that drifts, and fails to pair measurements
//! it still sees, does not throw away its map. Occlusion is not modelled: a tree hidden
//! behind another is missed.
//!
//! The manager only decides; the caller removes the features from the filter (one
//! [`crate::ekf::Ekf::remove_landmarks`] pass) and from its own bookkeeping.

pub mod existence;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

pub use existence::{Candidates, ExistenceModel};

use crate::assoc::gating;
use crate::assoc::linear::EkfModel;
use crate::assoc::{Decision, Frame, JointModel};
use crate::geometry::wrap_angle;
use crate::model::{BearingConvention, RangeBearing};

/// Which features are removed (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// Keep every feature (the paper's protocol).
    #[default]
    None,
    /// M-of-N confirmation of new features.
    MOfN,
    /// A detection score with exponential decay.
    Quality,
    /// Removal after consecutive predicted-visible frames without a match.
    Misses,
    /// An existence probability per landmark (Bernoulli), births outside the filter.
    Existence,
}

impl Policy {
    pub const ALL: [Policy; 5] = [
        Policy::None,
        Policy::MOfN,
        Policy::Quality,
        Policy::Misses,
        Policy::Existence,
    ];

    /// The policy's name in configurations and reports.
    pub fn name(self) -> &'static str {
        match self {
            Policy::None => "none",
            Policy::MOfN => "m-of-n",
            Policy::Quality => "quality",
            Policy::Misses => "misses",
            Policy::Existence => "existence",
        }
    }
}

/// The `[landmarks]` table of a replay or simulation configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LandmarkConfig {
    /// The policy. Default `quality` (chosen by measurement: see "Landmark management" in
    /// docs/methods.md); `none` is the paper's protocol.
    pub policy: Policy,
    /// Older spelling of `policy = "m-of-n"` (`--tentative`): `true` means M-of-N whatever
    /// `policy` says.
    pub tentative: bool,
    /// M-of-N: matches needed to confirm a new feature (M). Default 2.
    pub confirm_hits: u32,
    /// M-of-N: frames after its creation within which a feature must be confirmed (N).
    /// Default 20.
    pub window_frames: u32,
    /// Quality: weight kept per conclusive frame (matched or missed; 0 < decay < 1).
    /// Default 0.9: the score remembers about the last ten.
    pub decay: f64,
    /// Quality: a feature whose score falls below this is removed. Default 0.35.
    pub quality_min: f64,
    /// Quality: the score is judged only after this many visible frames (the creating one
    /// included). Default 3.
    pub min_visible: u32,
    /// Misses: consecutive missed frames (see the module docs) that remove a feature.
    /// Default 6.
    pub max_misses: u32,
    /// Quality and misses: their rule also judges confirmed features (matched
    /// `confirm_hits` times), so a duplicate or a feature made of clutter that was confirmed
    /// by chance leaves the map too. Default true. `false`: only tentative features are
    /// judged.
    pub judge_confirmed: bool,
    /// Quality and misses, with `judge_confirmed`: a feature matched at least this many
    /// times is kept for good (0: no feature is). A landmark mapped from many
    /// observations is what a filter that has drifted needs to recover; losing it to a
    /// stretch of misses turns a drift into a divergence.
    pub protect_hits: u32,
    /// Quality and misses: a feature still unconfirmed `window_frames` frames after its
    /// creation is removed too (the M-of-N rule), also when it was never judged because it
    /// left the field of view. Default true.
    pub expire_unconfirmed: bool,
    /// A predicted-visible feature is missed only when no measurement lies within this
    /// individual NIS of its prediction. Default 13.8 (χ²(2, 0.999)).
    pub miss_gate: f64,
    /// Predicted visibility: range margin inside the sensor's limits (m). Default 2.
    pub visible_margin_m: f64,
    /// Predicted visibility: angular margin inside the field of view (degrees). Default 5.
    pub visible_margin_deg: f64,
    /// Existence: probability that a landmark predicted visible is detected (P_D).
    /// Default 0.7.
    pub detection_probability: f64,
    /// Existence: false detections per frame inside the range limits (λc). Default 0.5.
    pub clutter_per_frame: f64,
    /// Existence: new landmarks per frame inside the range limits (β). Default 0.05.
    pub birth_per_frame: f64,
    /// Existence: a candidate enters the filter at this existence. Default 0.9.
    pub confirm_existence: f64,
    /// Existence: a candidate or landmark below this existence is dropped. Default 1e-3.
    pub min_existence: f64,
    /// Existence: the gate (individual NIS) of a measurement on a candidate. Default 13.8
    /// (χ²(2, 0.999)).
    pub candidate_gate: f64,
    /// Existence: estimate the detection probability and the clutter intensity from the
    /// filter's own evidence as the run goes (the share of established landmarks matched
    /// when predicted visible; the measurements per frame no landmark explains), with the
    /// configured values as priors worth `RATE_PRIOR_FRAMES` frames. Default true.
    pub estimate_rates: bool,
}

/// The weight (in frames) of the configured detection probability and clutter rate when
/// they are estimated ([`LandmarkConfig::estimate_rates`]).
pub const RATE_PRIOR_FRAMES: f64 = 20.0;

impl Default for LandmarkConfig {
    fn default() -> Self {
        LandmarkConfig {
            policy: Policy::Quality,
            tentative: false,
            confirm_hits: 2,
            window_frames: 20,
            decay: 0.9,
            quality_min: 0.35,
            min_visible: 3,
            max_misses: 6,
            judge_confirmed: true,
            protect_hits: 0,
            expire_unconfirmed: true,
            miss_gate: 13.8,
            visible_margin_m: 2.0,
            visible_margin_deg: 5.0,
            detection_probability: 0.7,
            clutter_per_frame: 0.5,
            birth_per_frame: 0.05,
            confirm_existence: 0.9,
            min_existence: 1e-3,
            candidate_gate: 13.8,
            estimate_rates: true,
        }
    }
}

impl LandmarkConfig {
    /// The policy in force (`tentative = true` reads as M-of-N).
    pub fn effective(&self) -> Policy {
        if self.tentative {
            Policy::MOfN
        } else {
            self.policy
        }
    }

    /// The paper's protocol: every feature stays.
    pub fn paper() -> LandmarkConfig {
        LandmarkConfig::default().with_policy(Policy::None)
    }

    /// The same configuration with `policy` in force.
    pub fn with_policy(&self, policy: Policy) -> LandmarkConfig {
        LandmarkConfig {
            policy,
            tentative: false,
            ..self.clone()
        }
    }

    /// Checks the parameters of the policy in force; the error names the field (within
    /// the `[landmarks]` table) and what is wrong.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        match self.effective() {
            Policy::None => {}
            Policy::MOfN => {}
            Policy::Quality => {
                if !(self.decay > 0.0 && self.decay < 1.0) {
                    return Err(("decay", format!("must lie in (0, 1), found {}", self.decay)));
                }
                if !(self.quality_min > 0.0 && self.quality_min < 1.0) {
                    return Err((
                        "quality_min",
                        format!(
                            "must lie in (0, 1) (a detection share), found {}",
                            self.quality_min
                        ),
                    ));
                }
                if self.min_visible == 0 {
                    return Err(("min_visible", "must be at least 1".into()));
                }
            }
            Policy::Misses => {
                if self.max_misses == 0 {
                    return Err(("max_misses", "must be at least 1".into()));
                }
            }
            Policy::Existence => {}
        }
        // The existence model's values are checked whatever the policy, so that every
        // configuration read is one that can be written back.
        if !(self.detection_probability > 0.0 && self.detection_probability < 1.0) {
            return Err((
                "detection_probability",
                format!("must lie in (0, 1), found {}", self.detection_probability),
            ));
        }
        for (field, v) in [
            ("clutter_per_frame", self.clutter_per_frame),
            ("birth_per_frame", self.birth_per_frame),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((field, format!("must be finite and >= 0, found {v}")));
            }
        }
        if self.birth_per_frame == 0.0 {
            return Err((
                "birth_per_frame",
                "must be > 0 (no landmark could be born)".into(),
            ));
        }
        if !(self.min_existence > 0.0
            && self.min_existence < self.confirm_existence
            && self.confirm_existence < 1.0)
        {
            return Err((
                "confirm_existence",
                format!(
                    "need 0 < min_existence < confirm_existence < 1, found {} and {}",
                    self.min_existence, self.confirm_existence
                ),
            ));
        }
        if !(self.candidate_gate.is_finite() && self.candidate_gate > 0.0) {
            return Err((
                "candidate_gate",
                format!("must be > 0, found {}", self.candidate_gate),
            ));
        }
        if self.effective() != Policy::None {
            if self.confirm_hits == 0 {
                return Err(("confirm_hits", "must be at least 1".into()));
            }
            if self.window_frames == 0 {
                return Err(("window_frames", "must be at least 1".into()));
            }
        }
        for (field, v) in [
            ("miss_gate", self.miss_gate),
            ("visible_margin_m", self.visible_margin_m),
            ("visible_margin_deg", self.visible_margin_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((field, format!("must be finite and >= 0, found {v}")));
            }
        }
        Ok(())
    }
}

/// The bookkeeping of one feature.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// Frame (replay) or scan (simulation) index at which it was created.
    pub created: usize,
    /// Matches since its creation.
    pub hits: u32,
    /// Not yet confirmed (M-of-N only).
    pub tentative: bool,
    /// Frames in which it was predicted visible (the creating one included).
    pub visible: u32,
    /// Consecutive predicted-visible frames without a match.
    pub misses: u32,
    /// Detection score: Σ decayᵏ over visible frames with a match, and its normaliser.
    score: f64,
    weight: f64,
    /// Existence probability (policy `existence`; 1 otherwise).
    pub existence: f64,
}

impl Track {
    /// The exponentially weighted share of its visible frames in which it was matched.
    pub fn quality(&self) -> f64 {
        if self.weight > 0.0 {
            self.score / self.weight
        } else {
            1.0
        }
    }
}

/// The landmark manager of one run: a [`Track`] per map feature, in state order.
#[derive(Clone, Debug)]
pub struct Manager {
    cfg: LandmarkConfig,
    policy: Policy,
    tracks: Vec<Track>,
    removed: usize,
    model: ExistenceModel,
    /// The existence policy's running estimates: detections and chances of established
    /// landmarks, unexplained measurements and frames (each with its prior).
    detections: (f64, f64),
    unexplained: (f64, f64),
    /// The measurement space the clutter is spread over (m·rad).
    volume: f64,
}

impl Manager {
    pub fn new(cfg: &LandmarkConfig) -> Manager {
        Manager::for_sensor(cfg, 1.0, 40.0)
    }

    /// A manager whose existence model spreads clutter and births over `[min_range,
    /// max_range]` × π.
    pub fn for_sensor(cfg: &LandmarkConfig, min_range: f64, max_range: f64) -> Manager {
        let model = ExistenceModel::new(cfg, min_range, max_range);
        Manager {
            cfg: cfg.clone(),
            policy: cfg.effective(),
            tracks: Vec::new(),
            removed: 0,
            model,
            detections: (cfg.detection_probability * RATE_PRIOR_FRAMES, RATE_PRIOR_FRAMES),
            unexplained: (cfg.clutter_per_frame * RATE_PRIOR_FRAMES, RATE_PRIOR_FRAMES),
            volume: existence::volume(min_range, max_range),
        }
    }

    /// The existence policy's current estimates: detection probability and clutter per
    /// frame.
    pub fn rates(&self) -> (f64, f64) {
        (
            self.detections.0 / self.detections.1,
            self.unexplained.0 / self.unexplained.1,
        )
    }

    /// Counts one frame's evidence into the running estimates and updates the model.
    fn estimate(&mut self, matched: &[bool], missed: &impl Fn(usize) -> bool, decisions: &[Decision]) {
        for (j, t) in self.tracks.iter().enumerate() {
            if t.existence >= 0.5 && (matched[j] || missed(j)) {
                self.detections.0 += f64::from(u8::from(matched[j]));
                self.detections.1 += 1.0;
            }
        }
        self.unexplained.0 += decisions
            .iter()
            .filter(|d| !matches!(d, Decision::Matched(_)))
            .count() as f64;
        self.unexplained.1 += 1.0;
        let (pd, clutter) = self.rates();
        self.model.detection_probability = pd.clamp(0.05, 0.99);
        self.model.clutter_density = clutter / self.volume;
    }

    /// The existence policy's measurement model.
    pub fn model(&self) -> &ExistenceModel {
        &self.model
    }

    /// The policy in force.
    pub fn policy(&self) -> Policy {
        self.policy
    }

    /// The tracks, in state order.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Features removed so far.
    pub fn removed(&self) -> usize {
        self.removed
    }

    /// Records the frame `index`: `decisions` of its measurements (matches refer to the
    /// features before the frame; every `New` appends a feature, in measurement order),
    /// and `missed(j)` whether the frame is negative evidence for old feature `j` (module
    /// docs; see [`missed`]). Returns the features to remove now (ascending indices into
    /// the state after the frame's new features), and forgets their tracks: the caller must
    /// remove exactly these from the filter and its own bookkeeping.
    pub fn frame(
        &mut self,
        index: usize,
        decisions: &[Decision],
        missed: impl Fn(usize) -> bool,
    ) -> Vec<usize> {
        self.frame_with(index, decisions, missed, |_| 1.0)
    }

    /// [`Manager::frame`] with the likelihood `N(z; ẑ, S)` of the measurement matched to
    /// old feature `j` at the predicted state (what the existence policy updates with).
    pub fn frame_with(
        &mut self,
        index: usize,
        decisions: &[Decision],
        missed: impl Fn(usize) -> bool,
        likelihood: impl Fn(usize) -> f64,
    ) -> Vec<usize> {
        let old = self.tracks.len();
        let mut matched = vec![false; old];
        for d in decisions {
            if let Decision::Matched(j) = *d {
                if let Some(m) = matched.get_mut(j) {
                    *m = true;
                }
            }
        }
        if self.policy == Policy::Existence && self.cfg.estimate_rates {
            self.estimate(&matched, &missed, decisions);
        }
        let decay = self.cfg.decay;
        for (j, t) in self.tracks.iter_mut().enumerate() {
            if matched[j] {
                t.hits += 1;
            }
            if self.policy == Policy::Existence {
                if matched[j] {
                    t.existence = self.model.detected(t.existence, likelihood(j));
                } else if missed(j) {
                    t.existence = self.model.missed(t.existence);
                }
            }
            if matched[j] || missed(j) {
                t.visible += 1;
                t.score = decay * t.score + f64::from(u8::from(matched[j]));
                t.weight = decay * t.weight + 1.0;
                t.misses = if matched[j] { 0 } else { t.misses + 1 };
            }
        }
        for d in decisions {
            if *d == Decision::New {
                self.tracks.push(Track {
                    created: index,
                    hits: 0,
                    tentative: !matches!(self.policy, Policy::None | Policy::Existence),
                    visible: 1,
                    misses: 0,
                    score: 1.0,
                    weight: 1.0,
                    existence: if self.policy == Policy::Existence {
                        self.cfg.confirm_existence
                    } else {
                        1.0
                    },
                });
            }
        }
        let cfg = &self.cfg;
        let mut remove = Vec::new();
        for (j, t) in self.tracks.iter_mut().enumerate().take(old) {
            if t.tentative && t.hits >= cfg.confirm_hits {
                t.tentative = false;
            }
            let expired = t.tentative && index >= t.created + cfg.window_frames as usize;
            let protected = cfg.protect_hits > 0 && t.hits >= cfg.protect_hits;
            let judged = t.tentative || (cfg.judge_confirmed && !protected);
            let gone = match self.policy {
                Policy::None => false,
                Policy::MOfN => expired,
                Policy::Quality => {
                    (cfg.expire_unconfirmed && expired)
                        || (judged && t.visible >= cfg.min_visible && t.quality() < cfg.quality_min)
                }
                Policy::Misses => {
                    (cfg.expire_unconfirmed && expired) || (judged && t.misses >= cfg.max_misses)
                }
                Policy::Existence => t.existence < cfg.min_existence,
            };
            if gone {
                remove.push(j);
            }
        }
        for &j in remove.iter().rev() {
            self.tracks.remove(j);
        }
        self.removed += remove.len();
        remove
    }
}

/// Whether a feature at `lm` is predicted visible from `pose` by `sensor` (module docs).
pub fn predicted_visible(
    sensor: &RangeBearing,
    min_range: f64,
    cfg: &LandmarkConfig,
    pose: &Vector3<f64>,
    lm: &Vector2<f64>,
) -> bool {
    let z = sensor.predict(pose, lm);
    let margin = cfg.visible_margin_deg.to_radians();
    // Bearing relative to straight ahead, in (−π, π]: the field of view is (−π/2, π/2) for
    // both conventions (the laser's 0..π, the simulator's forward half disc).
    let ahead = match sensor.convention {
        BearingConvention::Laser => wrap_angle(z.y - std::f64::consts::FRAC_PI_2),
        BearingConvention::Vehicle => z.y,
    };
    z.x >= min_range + cfg.visible_margin_m
        && z.x <= sensor.max_range - cfg.visible_margin_m
        && ahead.abs() <= std::f64::consts::FRAC_PI_2 - margin
}

/// The first `old` features of `frame` predicted visible from its pose, in order.
pub fn visible(frame: &Frame<'_>, old: usize, min_range: f64, cfg: &LandmarkConfig) -> Vec<usize> {
    let pose = Vector3::new(frame.x[0], frame.x[1], frame.x[2]);
    (0..frame.n_features().min(old))
        .filter(|&j| {
            let lm = Vector2::new(frame.x[3 + 2 * j], frame.x[4 + 2 * j]);
            predicted_visible(frame.sensor, min_range, cfg, &pose, &lm)
        })
        .collect()
}

/// For each of the first `old` features of `frame` (the filter after the update, with the
/// frame's measurements, `decisions` theirs), whether the frame is negative evidence for
/// it: predicted visible and no unpaired measurement within `cfg.miss_gate` of its
/// predicted measurement (module docs).
pub fn missed(
    frame: &Frame<'_>,
    decisions: &[Decision],
    old: usize,
    min_range: f64,
    cfg: &LandmarkConfig,
) -> Vec<bool> {
    missed_among(frame, decisions, old, &visible(frame, old, min_range, cfg), cfg)
}

/// [`missed`] with the visible features (`visible`, [`visible`]'s answer) already known.
pub fn missed_among(
    frame: &Frame<'_>,
    decisions: &[Decision],
    old: usize,
    visible: &[usize],
    cfg: &LandmarkConfig,
) -> Vec<bool> {
    let mut out = vec![false; old];
    let Ok(model) = EkfModel::new(frame, visible) else {
        return out;
    };
    for (l, &j) in visible.iter().enumerate() {
        let S = model.s_block(l, l);
        let near = frame.z.iter().zip(decisions).any(|(z, d)| {
            let v = model.innovation(z, l);
            !matches!(d, Decision::Matched(_)) && gating::nis2(&v, &S).is_ok_and(|d| d <= cfg.miss_gate)
        });
        out[j] = !near;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use Decision::{Matched, New, Rejected};

    fn cfg(policy: Policy) -> LandmarkConfig {
        LandmarkConfig::default().with_policy(policy)
    }

    #[test]
    fn none_keeps_everything() {
        let mut m = Manager::new(&cfg(Policy::None));
        assert!(m.frame(0, &[New, New], |_| true).is_empty());
        for k in 1..100 {
            assert!(m.frame(k, &[Rejected], |_| true).is_empty());
        }
        assert_eq!(m.tracks().len(), 2);
    }

    #[test]
    fn m_of_n_confirms_or_removes_at_the_end_of_the_window() {
        let c = LandmarkConfig {
            confirm_hits: 2,
            window_frames: 3,
            ..cfg(Policy::MOfN)
        };
        let mut m = Manager::new(&c);
        m.frame(0, &[New, New], |_| true);
        // Feature 0 is matched twice, feature 1 never.
        assert!(m.frame(1, &[Matched(0)], |_| true).is_empty());
        assert!(m.frame(2, &[Matched(0)], |_| true).is_empty());
        assert_eq!(m.frame(3, &[], |_| true), vec![1], "window over, unconfirmed");
        assert_eq!(m.tracks().len(), 1);
        assert!(!m.tracks()[0].tentative);
        // Confirmed for good: never removed afterwards.
        for k in 4..50 {
            assert!(m.frame(k, &[], |_| true).is_empty());
        }
        assert_eq!(m.removed(), 1);
        // The older spelling.
        let legacy = LandmarkConfig {
            tentative: true,
            ..LandmarkConfig::default()
        };
        assert_eq!(legacy.effective(), Policy::MOfN);
    }

    #[test]
    fn quality_removes_clutter_fast_and_keeps_a_landmark_seen_two_frames_in_three() {
        let c = LandmarkConfig {
            decay: 0.8,
            ..cfg(Policy::Quality)
        };
        let mut m = Manager::new(&c);
        m.frame(0, &[New, New], |_| true);
        let mut gone_at = None;
        for k in 1..60 {
            // Feature 0 (a real landmark) is matched in two frames of three; feature 1
            // (clutter) never again.
            let d: Vec<Decision> = if k % 3 != 0 { vec![Matched(0)] } else { vec![] };
            let r = m.frame(k, &d, |_| true);
            if r == vec![1] {
                gone_at = Some(k);
            } else {
                assert!(r.is_empty(), "frame {k}: {r:?}");
            }
        }
        assert_eq!(
            gone_at,
            Some(2),
            "clutter out after min_visible = 3 conclusive frames"
        );
        assert_eq!(m.tracks().len(), 1);
        assert!(m.tracks()[0].quality() > 0.5);
        // A feature never missed (out of view, or with an unpaired measurement near it) is
        // not judged, but it expires unconfirmed after window_frames …
        let mut m = Manager::new(&cfg(Policy::Quality));
        m.frame(0, &[New], |_| false);
        for k in 1..20 {
            assert!(m.frame(k, &[], |_| false).is_empty(), "{k}");
        }
        assert_eq!(m.frame(20, &[], |_| false), vec![0]);
        // … unless the rule is off.
        let mut m = Manager::new(&LandmarkConfig {
            expire_unconfirmed: false,
            ..cfg(Policy::Quality)
        });
        m.frame(0, &[New], |_| false);
        for k in 1..50 {
            assert!(m.frame(k, &[], |_| false).is_empty());
        }
    }

    #[test]
    fn misses_counts_consecutive_visible_frames_without_a_match() {
        let c = LandmarkConfig {
            max_misses: 3,
            ..cfg(Policy::Misses)
        };
        let mut m = Manager::new(&c);
        m.frame(0, &[New], |_| true);
        assert!(m.frame(1, &[], |_| true).is_empty());
        assert!(m.frame(2, &[], |_| true).is_empty());
        assert!(m.frame(3, &[Matched(0)], |_| true).is_empty(), "a match resets");
        assert!(m.frame(4, &[], |_| false).is_empty(), "out of view is no miss");
        assert!(m.frame(5, &[], |_| true).is_empty());
        assert!(m.frame(6, &[], |_| true).is_empty());
        assert_eq!(m.frame(7, &[], |_| true), vec![0]);
    }

    #[test]
    fn indices_refer_to_the_state_after_the_new_features() {
        let mut m = Manager::new(&LandmarkConfig {
            max_misses: 1,
            ..cfg(Policy::Misses)
        });
        m.frame(0, &[New, New, New], |_| true);
        // Features 0 and 2 missed; one new feature (index 3) is created this frame and is
        // not judged yet.
        let r = m.frame(1, &[Matched(1), New], |_| true);
        assert_eq!(r, vec![0, 2]);
        assert_eq!(m.tracks().len(), 2);
        assert_eq!(m.tracks()[1].created, 1);
    }

    #[test]
    fn visibility_is_the_field_of_view_inside_the_margins() {
        let c = LandmarkConfig::default();
        let laser = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 40.0);
        let pose = Vector3::new(0.0, 0.0, 0.0);
        let v = |x: f64, y: f64| predicted_visible(&laser, 1.0, &c, &pose, &Vector2::new(x, y));
        assert!(v(20.0, 0.0), "straight ahead");
        assert!(!v(39.0, 0.0), "inside the range limit but within the 2 m margin");
        assert!(!v(0.0, 10.0), "abeam");
        assert!(v(10.0, 8.0));
        assert!(!v(-5.0, 1.0), "behind");
        let veh = RangeBearing::new(BearingConvention::Vehicle, 0.1, 0.01, 30.0);
        assert!(predicted_visible(&veh, 0.0, &c, &pose, &Vector2::new(10.0, -3.0)));
        assert!(!predicted_visible(
            &veh,
            0.0,
            &c,
            &pose,
            &Vector2::new(-10.0, -3.0)
        ));
    }

    #[test]
    fn negative_evidence_needs_an_empty_neighbourhood() {
        use nalgebra::{DMatrix, DVector};
        let sensor = RangeBearing::new(BearingConvention::Laser, 0.2, 0.01, 40.0);
        let pose = Vector3::new(0.0, 0.0, 0.0);
        // A (10, 0); B (10, 0.3), a duplicate beside A; C (20, 5); D (15, −4); E behind.
        let lms = [[10.0, 0.0], [10.0, 0.3], [20.0, 5.0], [15.0, -4.0], [-10.0, 0.0]];
        let mut x = vec![0.0, 0.0, 0.0];
        lms.iter().for_each(|l| x.extend_from_slice(l));
        let x = DVector::from_vec(x);
        let mut P = DMatrix::<f64>::identity(x.len(), x.len()) * 0.01;
        P[(2, 2)] = 1e-6;
        let at = |l: [f64; 2]| sensor.predict(&pose, &Vector2::new(l[0], l[1]));
        // z0 on A, paired with it; z1 near C, rejected.
        let z = vec![at([10.0, 0.0]), at([20.05, 5.0])];
        let frame = Frame {
            x: x.as_view(),
            P: P.as_view(),
            z: &z,
            sensor: &sensor,
        };
        let c = LandmarkConfig::default();
        let m = missed(&frame, &[Matched(0), Rejected], 5, 1.0, &c);
        // A: its only near measurement is paired (the manager gives the match precedence);
        // B: the measurement near it is explained by A; C: an unpaired measurement near it,
        // inconclusive; D: nothing near; E: out of view.
        assert_eq!(m, vec![true, true, false, true, false]);
        // Were z0 left unpaired, A and B would both be inconclusive.
        assert_eq!(
            missed(&frame, &[New, Rejected], 5, 1.0, &c),
            vec![false, false, false, true, false]
        );
    }

    #[test]
    fn protected_and_unjudged_confirmed_features_stay() {
        // Feature 0 confirmed (2 matches), then missed for good.
        let run = |c: LandmarkConfig| {
            let mut m = Manager::new(&c);
            m.frame(0, &[New], |_| true);
            m.frame(1, &[Matched(0)], |_| true);
            m.frame(2, &[Matched(0)], |_| true);
            (3..40).any(|k| !m.frame(k, &[], |_| true).is_empty())
        };
        assert!(run(cfg(Policy::Quality)), "judged by default");
        assert!(!run(LandmarkConfig {
            judge_confirmed: false,
            ..cfg(Policy::Quality)
        }));
        assert!(!run(LandmarkConfig {
            protect_hits: 2,
            ..cfg(Policy::Misses)
        }));
        assert!(run(cfg(Policy::Misses)));
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let bad = LandmarkConfig {
            decay: 1.0,
            ..cfg(Policy::Quality)
        };
        assert_eq!(bad.check().map_err(|e| e.0), Err("decay"));
        let bad = LandmarkConfig {
            max_misses: 0,
            ..cfg(Policy::Misses)
        };
        assert_eq!(bad.check().map_err(|e| e.0), Err("max_misses"));
        // Parameters of a policy not in force are not judged.
        let unused = LandmarkConfig {
            decay: 7.0,
            ..cfg(Policy::Misses)
        };
        assert!(unused.check().is_ok());
    }
}
