//! A data-association method written outside vpslam, run through the Victoria Park replay
//! and the simulator like the built-in ones.
//!
//! **Global nearest neighbour** (GNN): among the pairings inside the individual gate
//! `νᵀ S⁻¹ ν ≤ χ²(2, 0.99)`, the one-to-one assignment of measurements to map features of
//! least total NIS, where leaving a measurement unpaired costs the gate itself. ICNN takes
//! the pairs greedily by NIS; GNN solves the assignment exactly (Hungarian algorithm), so a
//! measurement never loses its feature to a neighbour when swapping both would cost less.
//! No joint-compatibility test: it is the classic tracker's association (e.g. Blackman &
//! Popoli 1999, §6.2), not JCBB.
//!
//! ```sh
//! cargo run --release --example gnn                          # 500 frames of Victoria Park, then the simulator
//! cargo run --release --example gnn -- --data DIR --frames 0 # the whole log
//! ```
//!
//! Everything it uses is public API: the [`Associator`] trait, the EKF joint model
//! ([`EkfModel`]), individual gating, the joint NIS of a hypothesis, and the helper that turns
//! a hypothesis into an [`Association`].

use std::path::PathBuf;
use std::time::Duration;

use vpslam::assoc::gating::{self, Compat};
use vpslam::assoc::jcbb::{whole_frame_association, Hypothesis};
use vpslam::assoc::linear::{joint_nis_direct, EkfModel};
use vpslam::assoc::{self, AssocConfig, AssocError, Association, Associator, Frame};
use vpslam::clock::MonotonicClock;
use vpslam::config::Config;
use vpslam::replay::{self, Progress, ReplayOptions};
use vpslam::sim::{monte_carlo_with, Method, SimMap, StudyConfig};

/// Global nearest neighbour with a Mahalanobis (NIS) gate.
struct Gnn {
    cfg: AssocConfig,
    gate: f64,
}

impl Gnn {
    fn new(cfg: AssocConfig) -> Self {
        let gate = gating::chi2_quantile(cfg.individual_confidence, 2);
        Gnn { cfg, gate }
    }
}

impl Associator for Gnn {
    fn name(&self) -> &str {
        "gnn"
    }

    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        // Predicted measurements and innovation covariances of every map feature.
        let model = EkfModel::all(frame)?;
        // Per measurement, the features inside the gate, with their NIS.
        let compat = gating::individual(&model, frame.z, self.gate)?;
        let pairs = assign(&compat, frame.z.len(), self.gate);
        let joint_nis = joint_nis_direct(&model, frame.z, &pairs)?;
        let h = Hypothesis {
            pairs,
            joint_nis,
            nodes: 0,
            tree_nodes: 0,
            stopped: false,
        };
        // Unpaired measurements become new landmarks (the paper's protocol for baselines).
        Ok(whole_frame_association(&model, &h, &compat, &self.cfg))
    }
}

/// The least-cost assignment: rows are measurements, columns the gated features followed
/// by one "unpaired" column per measurement (cost `gate` for its own row, forbidden for the
/// others). Returns, per measurement, the model feature it is paired with.
fn assign(compat: &Compat, m: usize, gate: f64) -> Vec<Option<usize>> {
    let mut features: Vec<usize> = compat.candidates.iter().flatten().map(|c| c.j).collect();
    features.sort_unstable();
    features.dedup();
    let k = features.len();
    const FORBIDDEN: f64 = 1e12;
    let mut cost = vec![vec![FORBIDDEN; k + m]; m];
    for (i, row) in cost.iter_mut().enumerate() {
        for c in &compat.candidates[i] {
            if let Ok(col) = features.binary_search(&c.j) {
                row[col] = c.nis;
            }
        }
        row[k + i] = gate;
    }
    hungarian(&cost)
        .into_iter()
        .map(|col| features.get(col).copied())
        .collect()
}

/// Minimum-cost assignment of every row of `cost` (n rows ≤ m columns) to a distinct column
/// (the O(n²m) potentials form of the Hungarian algorithm). Returns the column of each row.
fn hungarian(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    let m = cost.first().map_or(0, Vec::len);
    // 1-based as in the textbook form; column 0 is the virtual start.
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; m + 1]);
    let mut row_of = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0;
        let mut min_to = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0);
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < min_to[j] {
                        min_to[j] = cur;
                        way[j] = j0;
                    }
                    if min_to[j] < delta {
                        delta = min_to[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_to[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut col = vec![0; n];
    for j in 1..=m {
        if row_of[j] > 0 {
            col[row_of[j] - 1] = j - 1;
        }
    }
    col
}

fn main() -> anyhow::Result<()> {
    let mut data = PathBuf::from("data/victoria-park");
    let mut frames: Option<usize> = Some(500);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--data" => {
                data = args
                    .next()
                    .map(PathBuf::from)
                    .ok_or_else(|| anyhow::anyhow!("--data needs a folder"))?
            }
            "--frames" => {
                let n: usize = args
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| anyhow::anyhow!("--frames needs a number (0: the whole log)"))?;
                frames = (n > 0).then_some(n);
            }
            other => anyhow::bail!("unknown argument `{other}` (expected --data DIR, --frames N)"),
        }
    }

    // 1. Victoria Park: the same replay as `vpslam replay`, with our method and two of the
    //    crate's on the same frames.
    let cfg = Config::default();
    let dataset = vpslam::data::load(&data, None)?;
    let opts = ReplayOptions {
        max_frames: frames,
        ..ReplayOptions::default()
    };
    let clock = MonotonicClock::new();
    let gnn = Gnn::new(cfg.assoc.clone());
    let icnn = assoc::build("icnn", &cfg.assoc)?;
    let jcbb = assoc::build("jcbb", &cfg.assoc)?;
    println!(
        "Victoria Park ({}), {} laser frames:",
        data.display(),
        frames.map_or("all".into(), |n| n.to_string())
    );
    println!("| method | landmarks | matched | new | GPS RMSE (m) | assoc mean (ms) |");
    println!("|---|---:|---:|---:|---:|---:|");
    for a in [&gnn as &dyn Associator, icnn.as_ref(), jcbb.as_ref()] {
        let r = replay::replay_with(&dataset, &cfg, a, &opts, &clock, &mut Progress(|_, _| {}))?;
        let s = &r.summary;
        let rmse = s
            .gps_error_m
            .as_ref()
            .map_or("–".into(), |g| format!("{:.2}", g.rmse));
        println!(
            "| {} | {} | {} | {} | {} | {:.4} |",
            s.assoc, s.landmarks, s.matched, s.new, rmse, s.assoc_ms.mean
        );
    }

    // 2. The simulator: the paper's study on the embedded map, association ground truth.
    let map = SimMap::embedded();
    let study = StudyConfig {
        runs: 10,
        ..StudyConfig::default()
    };
    let jcbb_budget = cfg
        .assoc
        .time_limit_ms
        .map(|ms| Duration::from_secs_f64(ms / 1e3));
    let methods = [
        Method::new(&gnn),
        Method::new(icnn.as_ref()),
        Method {
            time_limit: jcbb_budget,
            ..Method::new(jcbb.as_ref())
        },
    ];
    let result = monte_carlo_with(&map, &study, &methods, &clock, &|_| {})?;
    println!(
        "\nSimulation ({} map, {} runs per method):",
        result.map, study.runs
    );
    println!("| method | AA | TPR | FPR | FNR | duplicates per run | pose error x, y (m) |");
    println!("|---|---:|---:|---:|---:|---:|---|");
    for m in &result.methods {
        println!(
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} | {:.2}, {:.2} |",
            m.method,
            m.rates.aa,
            m.rates.tpr,
            m.rates.fpr,
            m.rates.fnr,
            m.duplicates,
            m.pose_error.x,
            m.pose_error.y
        );
    }
    Ok(())
}
