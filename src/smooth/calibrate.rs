//! The noise model calibrated on the smoother's own residuals (`vpslam smooth --noise
//! calibrated`): variance-component estimation.
//!
//! The σ a run was replayed with are the filter's, chosen for an EKF that must stay
//! consistent through its own linearisation and its early over-confidence; on Victoria
//! Park the paper's (σv 0.8 m/s, σG 1.8°, σr 1.5 m, σθ 2.8°) are several times the
//! residuals a smoothed solution leaves. Inflated σ blunt a robust kernel, whose width is
//! in σ units, and set the weight of odometry against the laser.
//!
//! Three groups of residual rows — the odometry factors, the ranges, the bearings — each
//! get a scale. At a solution, a group's variance factor is `Σ w r² / r_g`: its whitened
//! squared residuals (robust weights `w` applied) over its redundancy `r_g = Σ w −
//! tr(J_g H⁻¹ J_gᵀ)` ([`super::solver::group_fits`]); it is 1 when the group's σ are
//! right. Each round divides the odometry information by its factor, multiplies σr and σθ
//! by the square roots of theirs, and solves again from the last solution, until every
//! factor is within [`CalibrateOptions::tolerance`] of 1 (Förstner's iteration, as in
//! geodetic adjustment). Nothing in it looks at the ground truth.

use serde::Serialize;

use super::graph::Graph;
use super::solver::{self, GroupFit, SolveError, SolveReport, SolverOptions};

/// How the noise model is calibrated.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrateOptions {
    /// Rounds of (estimate, rescale, solve) at most.
    pub max_rounds: usize,
    /// Done when every variance factor is within this of 1.
    pub tolerance: f64,
    /// Hutchinson probes per group for the redundancies.
    pub probes: usize,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            max_rounds: 20,
            tolerance: 0.01,
            probes: 16,
        }
    }
}

/// One round: the variance factors found at the last solution (without a kernel), and
/// the scales after.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Round {
    pub odometry: GroupFit,
    pub range: GroupFit,
    pub bearing: GroupFit,
    /// Cumulative σ scales after the round (odometry: of its whole covariance's σ).
    pub scale_odometry: f64,
    pub scale_range: f64,
    pub scale_bearing: f64,
    /// The cost of the solve that followed, or of the last one when the round ended it.
    pub cost: f64,
    /// Whether that solve converged.
    pub converged: bool,
}

/// What the calibration found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    pub options: CalibrateOptions,
    pub rounds: Vec<Round>,
    pub converged: bool,
    /// σ scales over the run's: the odometry covariance's σ (that is σv and σG, and the
    /// floor), σr and σθ.
    pub scale_odometry: f64,
    pub scale_range: f64,
    pub scale_bearing: f64,
}

/// A calibrated problem solved.
#[derive(Clone, Debug)]
pub struct Calibrated {
    /// The graph with the calibrated σ (its values: the given graph's).
    pub graph: Graph,
    pub report: SolveReport,
    pub calibration: Calibration,
}

/// `g` with the odometry σ scaled by `so`, σr by `sr`, σθ by `sb`.
fn scaled(g: &Graph, so: f64, sr: f64, sb: f64) -> Graph {
    let mut out = g.clone();
    for f in &mut out.between {
        f.information /= so * so;
    }
    for f in &mut out.range_bearing {
        f.sigma_range *= sr;
        f.sigma_bearing *= sb;
    }
    out
}

/// Solves `g`, then calibrates its σ round by round (see the module docs). A robust
/// kernel is left out while calibrating — with a redescending one the estimate has no
/// fixed point: each smaller σ makes more residuals outliers, which lowers the weighted
/// sum again — and applied in one last solve on the calibrated σ.
pub fn calibrate(
    g: &Graph,
    opts: &CalibrateOptions,
    solver_opts: &SolverOptions,
) -> Result<Calibrated, SolveError> {
    let kernel = g.kernel;
    let gaussian = Graph {
        kernel: None,
        ..g.clone()
    };
    let g = &gaussian;
    let mut report = solver::solve(g, solver_opts)?;
    let (mut iterations, mut solves) = (report.iterations, report.solves);
    let (mut so, mut sr, mut sb) = (1.0, 1.0, 1.0);
    let mut graph = g.clone();
    let mut rounds = Vec::new();
    let mut converged = false;
    for _ in 0..opts.max_rounds {
        let [odometry, range, bearing] = solver::group_fits(&graph, &report.values, opts.probes)?;
        let factors = [odometry, range, bearing].map(|f| f.variance_factor);
        if !factors.iter().all(|f| f.is_finite() && *f > 0.0) {
            return Err(SolveError::Linear(format!(
                "noise calibration: variance factors {factors:?} (a group without redundancy)"
            )));
        }
        converged = factors.iter().all(|f| (f - 1.0).abs() <= opts.tolerance);
        if !converged {
            so *= factors[0].sqrt();
            sr *= factors[1].sqrt();
            sb *= factors[2].sqrt();
            graph = scaled(g, so, sr, sb);
            report = solver::solve_from(&graph, report.values.clone(), solver_opts)?;
            iterations += report.iterations;
            solves += report.solves;
        }
        rounds.push(Round {
            odometry,
            range,
            bearing,
            scale_odometry: so,
            scale_range: sr,
            scale_bearing: sb,
            cost: report.final_cost.total,
            converged: report.converged,
        });
        if converged {
            break;
        }
    }
    if kernel.is_some() {
        graph.kernel = kernel;
        report = solver::solve_from(&graph, report.values.clone(), solver_opts)?;
        iterations += report.iterations;
        solves += report.solves;
    }
    // The calibrated graph's cost at the initial values (the graph `--export-graph` writes).
    report.initial_cost = graph.cost(&g.values());
    report.iterations = iterations;
    report.solves = solves;
    Ok(Calibrated {
        graph,
        report,
        calibration: Calibration {
            options: opts.clone(),
            rounds,
            converged,
            scale_odometry: so,
            scale_range: sr,
            scale_bearing: sb,
        },
    })
}
