//! `problem::parse` on arbitrary text, then every baseline method on what parses (small
//! problems only, with JCBB's node budget capped so one input stays fast): never panic;
//! answers have one decision per observation, indices in range, a prediction used at
//! most once by the joint methods, and a finite non-negative joint NIS.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vpslam::assoc::problem::{self, DecisionKind, Problem};
use vpslam::assoc::AssocConfig;

/// Largest problem solved (observations and predictions each).
const MAX_SOLVED: usize = 12;
/// JCBB node budget while fuzzing.
const MAX_NODES: u64 = 20_000;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(mut p) = problem::parse(text, &AssocConfig::default()) else {
        return;
    };
    let (m, n) = match &mut p {
        Problem::Predictions(q) => {
            q.cfg.jcbb_max_nodes = Some(q.cfg.jcbb_max_nodes.unwrap_or(MAX_NODES).min(MAX_NODES));
            (q.z.len(), q.zhat.len())
        }
        Problem::State(q) => {
            q.cfg.jcbb_max_nodes = Some(q.cfg.jcbb_max_nodes.unwrap_or(MAX_NODES).min(MAX_NODES));
            (q.z.len(), (q.x.len() - 3) / 2)
        }
    };
    if m > MAX_SOLVED || n > MAX_SOLVED {
        return;
    }
    for method in ["icnn", "scnn", "jcbb"] {
        let Ok(out) = problem::solve(&p, method) else {
            continue;
        };
        assert_eq!(out.decisions.len(), m);
        assert_eq!(out.associations.len(), m);
        let mut used = vec![false; n];
        for (a, d) in out.associations.iter().zip(&out.decisions) {
            assert_eq!(a.is_some(), *d == DecisionKind::Matched);
            if let Some(j) = *a {
                assert!(j < n, "{method}: index {j} of {n}");
                if method != "icnn" {
                    assert!(!used[j], "{method}: prediction {j} used twice");
                }
                used[j] = true;
            }
        }
        assert!(out.joint_nis.is_finite() && out.joint_nis >= 0.0, "{method}: {}", out.joint_nis);
    }
});
