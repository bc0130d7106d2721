//! `assoc::explain` on the real replay: every frame of the first 700 laser frames of
//! Victoria Park, for every method, is explained without contradiction — each decision
//! gets its method's reason, the smallest NIS is the association's own, and the reasons'
//! numbers obey the thresholds.

#![allow(non_snake_case)]

mod common;

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector};
use vpslam::assoc::explain::{explain_answer, Reason};
use vpslam::assoc::problem::DecisionKind;
use vpslam::assoc::{self, Decision, Frame};
use vpslam::clock::MonotonicClock;
use vpslam::config::Config;
use vpslam::replay::{replay_with, FrameOutcome, Observer, ReplayOptions};

struct Explainer {
    method: String,
    cfg: Config,
    /// The predicted state of the frame being associated.
    state: Option<(DVector<f64>, DMatrix<f64>)>,
    /// Landmark ids before the frame's update.
    ids: Vec<u64>,
    reasons: BTreeMap<String, usize>,
    frames: usize,
    errors: Vec<String>,
}

impl Observer for Explainer {
    fn predicted(&mut self, _index: usize, _time: f64, frame: &Frame<'_>) {
        self.state = Some((frame.x.clone_owned(), frame.P.clone_owned()));
    }

    fn updated(&mut self, o: &FrameOutcome<'_>) {
        let (x, P) = self.state.take().expect("predicted first");
        let sensor = self.cfg.sensor_model();
        let frame = Frame {
            x: x.as_view(),
            P: P.as_view(),
            z: o.z,
            sensor: &sensor,
        };
        match explain_answer(
            &frame,
            &self.method,
            &self.cfg.assoc,
            o.association,
            Some(&self.ids),
        ) {
            Err(e) => self.errors.push(format!("frame {}: {e}", o.index)),
            Ok(ex) => {
                self.frames += 1;
                let a = o.association;
                assert_eq!(ex.local_features, a.diag.local_features);
                assert_eq!(ex.groups.len(), a.diag.groups, "frame {}", o.index);
                for (me, (d, nis)) in ex
                    .measurements
                    .iter()
                    .zip(a.decisions.iter().zip(&a.diag.individual_nis))
                {
                    assert_eq!(me.min_nis.unwrap_or(f64::INFINITY), *nis, "frame {}", o.index);
                    let kind = match d {
                        Decision::Matched(_) => DecisionKind::Matched,
                        Decision::New => DecisionKind::New,
                        Decision::Rejected => DecisionKind::Rejected,
                    };
                    assert_eq!(me.decision, kind);
                    let min = me.min_nis.unwrap_or(f64::INFINITY);
                    match me.reason {
                        Reason::Noise => {
                            assert!(min > ex.gate && ex.augmented_threshold.is_some_and(|g| min <= g))
                        }
                        Reason::LostInJointTest | Reason::LostToEarlierGroup => {
                            assert!(min <= ex.gate && !me.candidates.is_empty())
                        }
                        Reason::New => assert!(me.candidates.is_empty()),
                        Reason::NewThoughCompatible => assert!(!me.candidates.is_empty()),
                        _ => {}
                    }
                    if me.reason == Reason::LostToEarlierGroup {
                        assert!(me.candidates.iter().all(|c| c.taken_earlier_by.is_some()));
                    }
                    if let Some(j) = me.feature {
                        assert_eq!(me.landmark, Some(self.ids[j]));
                    }
                    *self.reasons.entry(format!("{:?}", me.reason)).or_default() += 1;
                }
            }
        }
        self.ids.clear();
        self.ids.extend_from_slice(o.landmark_ids);
    }
}

#[test]
fn every_frame_of_every_method_is_explained() {
    let data = vpslam::data::load(&common::victoria_park_dir(), None).expect("dataset");
    let cfg = Config::default();
    let opts = ReplayOptions {
        max_frames: Some(700),
        ..ReplayOptions::default()
    };
    for method in [
        "ocdjcbb",
        "ocdjcbb-wide",
        "ocdjcbb-nogroup",
        "ocdjcbb-ekf",
        "ocdjcbb-noaug",
        "jcbb",
        "scnn",
        "icnn",
    ] {
        let associator = assoc::build(method, &cfg.assoc).expect("method");
        let mut obs = Explainer {
            method: method.into(),
            cfg: cfg.clone(),
            state: None,
            ids: Vec::new(),
            reasons: BTreeMap::new(),
            frames: 0,
            errors: Vec::new(),
        };
        replay_with(
            &data,
            &cfg,
            associator.as_ref(),
            &opts,
            &MonotonicClock::new(),
            &mut obs,
        )
        .expect("replay");
        assert!(
            obs.errors.is_empty(),
            "{method}: {:?}",
            &obs.errors[..obs.errors.len().min(5)]
        );
        assert_eq!(obs.frames, 700, "{method}");
        let r = &obs.reasons;
        assert!(r.get("Matched").copied().unwrap_or(0) > 1000, "{method}: {r:?}");
        if method == "ocdjcbb" {
            // The augmented threshold's two kinds of rejection both occur on the real data.
            assert!(r.get("Noise").copied().unwrap_or(0) > 0, "{method}: {r:?}");
            assert!(
                r.get("LostInJointTest").copied().unwrap_or(0) > 0,
                "{method}: {r:?}"
            );
        }
        if method == "jcbb" || method == "ocdjcbb-noaug" {
            assert!(
                !r.contains_key("Noise") && !r.contains_key("LostInJointTest"),
                "{method}: {r:?}"
            );
        }
        eprintln!("{method}: {r:?}");
    }
}
