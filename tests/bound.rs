//! The matching bound of JCBB's search (`assoc.jcbb_bound`), with the joint NIS the private
//! measurements force on a tie: it prunes, and the answer is exactly the one the count bound
//! gives — the same pairings, the same joint NIS bit for bit — on dense, clustered and tied
//! synthetic frames, on every frame of the real log and under clutter.

mod common;

use std::path::Path;

use common::{victoria_park_dir, vpslam};
use proptest::prelude::*;
use vpslam::assoc::jcbb::{Bound, Order};
use vpslam::assoc::{build, AssocConfig, Association};
use vpslam::slam::synthetic;

fn associate(name: &str, bound: Bound, s: &synthetic::Scene) -> Association {
    let cfg = AssocConfig {
        jcbb_bound: bound,
        ..AssocConfig::default()
    };
    build(name, &cfg)
        .expect("known method")
        .associate(&s.ekf.frame(&s.z, &s.sensor))
        .expect("association succeeds")
}

/// JCBB and OCDJCBB on `s` with either bound: the same decisions, pairings and joint NIS
/// (bit for bit), and no more nodes with the matching.
fn same_answer_no_more_nodes(s: &synthetic::Scene) -> Result<(), TestCaseError> {
    for name in ["jcbb", "ocdjcbb"] {
        let count = associate(name, Bound::Count, s);
        let matching = associate(name, Bound::Matching, s);
        prop_assert_eq!(&matching.decisions, &count.decisions, "{}", name);
        prop_assert_eq!(
            matching.diag.joint_nis.to_bits(),
            count.diag.joint_nis.to_bits(),
            "{}",
            name
        );
        prop_assert_eq!(matching.diag.pairings, count.diag.pairings);
        prop_assert!(
            matching.diag.nodes <= count.diag.nodes,
            "{}: {} nodes with the matching, {} with the count",
            name,
            matching.diag.nodes,
            count.diag.nodes
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Dense maps (a landmark every 1.5–4 m, several candidates per measurement): both
    /// bounds give the same decisions and joint NIS, and the matching never tests more nodes.
    #[test]
    fn the_matching_bound_gives_the_count_bounds_answer_with_no_more_nodes(
        n in 40usize..160,
        m in 1usize..13,
        extent in 8.0..20.0f64,
        seed in 0u64..10_000,
    ) {
        same_answer_no_more_nodes(&synthetic::scene(n, m, extent, seed))?;
    }

    /// Clustered maps with measurements competing for a cluster's features: the same.
    #[test]
    fn on_clustered_maps_too(
        clusters in 1usize..6,
        copies in 1usize..4,
        clutter in 0usize..7,
        seed in 0u64..10_000,
    ) {
        same_answer_no_more_nodes(&synthetic::clustered(clusters, copies, clutter, seed))?;
    }

    /// Frames that tie on pairings (pairs of close landmarks, measurements between them,
    /// [`synthetic::paired`]), where the private measurements' bound prunes: the same.
    #[test]
    fn where_hypotheses_tie_on_pairings_too(
        isolated in 0usize..30,
        pairs in 0usize..6,
        extra in 0usize..3,
        seed in 0u64..10_000,
    ) {
        same_answer_no_more_nodes(&synthetic::paired(isolated, pairs, extra, seed))?;
    }
}

/// Shared candidates are where the matching prunes: on a dense frame with many
/// measurements it tests far fewer nodes than the count.
#[test]
fn the_matching_bound_prunes_where_candidates_are_shared() {
    let s = synthetic::clustered(6, 2, 10, 3);
    let count = associate("jcbb", Bound::Count, &s);
    let matching = associate("jcbb", Bound::Matching, &s);
    assert_eq!(matching.decisions, count.decisions);
    assert!(
        4 * matching.diag.nodes < count.diag.nodes,
        "{} nodes with the matching, {} with the count",
        matching.diag.nodes,
        count.diag.nodes
    );
}

/// The order and the bound are configuration values (a misspelt one is an error), and the
/// fewest-candidates order — a different search, not a faster same one: the tree admits a
/// hypothesis only if every prefix of it is jointly compatible, and prefixes depend on the
/// order — is deterministic.
#[test]
fn the_search_order_is_a_configuration_value() {
    let cfg: AssocConfig =
        toml::from_str("jcbb_order = \"fewest-candidates\"\njcbb_bound = \"count\"").expect("parses");
    assert_eq!(cfg.jcbb_order, Order::FewestCandidates);
    assert_eq!(cfg.jcbb_bound, Bound::Count);
    assert!(toml::from_str::<AssocConfig>("jcbb_bound = \"greedy\"").is_err());
    let s = synthetic::scene(200, 12, 12.0, 5);
    let a = build("jcbb", &cfg).expect("jcbb");
    let f = s.ekf.frame(&s.z, &s.sensor);
    let (x, y) = (a.associate(&f).expect("ok"), a.associate(&f).expect("ok"));
    assert_eq!(x.decisions, y.decisions);
}

fn steps_nodes(run: &Path) -> Vec<u64> {
    let mut r = csv::Reader::from_path(run.join("steps.csv")).expect("steps.csv");
    let col = r
        .headers()
        .expect("header")
        .iter()
        .position(|h| h == "nodes")
        .expect("nodes column");
    r.records()
        .map(|rec| rec.expect("row")[col].parse().expect("a count"))
        .collect()
}

/// Every frame of the real log, clean and under PHD-SLAM 3.0's clutter, for JCBB and
/// OCDJCBB: the same decisions, paths and maps with either bound, and no frame where the
/// matching tests more nodes.
#[test]
fn on_the_real_log_the_bounds_agree_frame_by_frame() {
    let data = victoria_park_dir();
    let tmp = tempfile::tempdir().expect("tmp");
    let count_cfg = tmp.path().join("count.toml");
    std::fs::write(&count_cfg, "[assoc]\njcbb_bound = \"count\"\n").expect("write");
    for (label, extra) in [
        ("clean", vec![]),
        (
            "clutter",
            vec!["--protocol", "phd-slam-3", "--seed", "3", "--max-frames", "3000"],
        ),
    ] {
        let mut outs = Vec::new();
        for bound in ["matching", "count"] {
            let out = tmp.path().join(format!("{label}-{bound}"));
            let mut cmd = vpslam();
            cmd.args(["compare", "-q", "--assoc", "ocdjcbb,jcbb", "--data"])
                .arg(&data)
                .arg("--out")
                .arg(&out)
                .args(&extra);
            if bound == "count" {
                cmd.arg("--config").arg(&count_cfg);
            }
            cmd.assert().success();
            outs.push(out);
        }
        let mut fewer = 0;
        for method in ["ocdjcbb", "jcbb"] {
            let (a, b) = (outs[0].join(method), outs[1].join(method));
            for f in ["decisions.csv", "trajectory.csv", "map.csv"] {
                let (x, y) = (
                    std::fs::read(a.join(f)).expect("read"),
                    std::fs::read(b.join(f)).expect("read"),
                );
                assert!(x == y, "{label} {method}: {f} differs between the bounds");
            }
            let (na, nb) = (steps_nodes(&a), steps_nodes(&b));
            assert_eq!(na.len(), nb.len());
            for (frame, (x, y)) in na.iter().zip(&nb).enumerate() {
                assert!(
                    x <= y,
                    "{label} {method}, step {frame}: {x} nodes with the matching, {y} with the count"
                );
            }
            fewer += na.iter().zip(&nb).filter(|(x, y)| x < y).count();
        }
        assert!(fewer > 0, "{label}: the matching never pruned");
    }
}

/// Where hypotheses tie on pairings, as densemap's copies make them (pairs of landmarks
/// 0.6 m apart, a measurement between two of them), the search with the matching bound
/// prunes the ties by the joint NIS the private measurements' pairings force on them: the
/// same answer as the count bound's, bit for bit, in a small share of its nodes.
#[test]
fn ties_on_pairings_are_pruned_by_the_private_measurements() {
    for seed in 0..3 {
        let s = synthetic::paired(40, 8, 2, seed);
        assert_eq!(s.z.len(), 40 + 16 + 2);
        for name in ["jcbb", "ocdjcbb"] {
            let count = associate(name, Bound::Count, &s);
            let matching = associate(name, Bound::Matching, &s);
            assert_eq!(matching.decisions, count.decisions, "{name}, seed {seed}");
            assert_eq!(matching.diag.joint_nis.to_bits(), count.diag.joint_nis.to_bits());
            assert_eq!(
                matching.diag.pairings, 56,
                "{name}, seed {seed}: two measurements left unpaired"
            );
            assert!(matching.diag.nodes <= count.diag.nodes);
            if name == "jcbb" {
                // The premise: the count bound explores the ties (2⁸ ways to pair the pairs).
                assert!(
                    count.diag.nodes > 10_000,
                    "seed {seed}: {} nodes",
                    count.diag.nodes
                );
                assert!(
                    100 * matching.diag.nodes < count.diag.nodes,
                    "seed {seed}: {} nodes with the matching, {} with the count",
                    matching.diag.nodes,
                    count.diag.nodes
                );
            }
        }
    }
}
