//! Joint compatibility branch and bound (Neira & Tardós 2001).
//! TODO(helper-ekf): implement.

use nalgebra::Vector2;

use super::gating::{Chi2Table, Compat};
use super::{AssocConfig, AssocError, Association, Associator, Frame, JointModel};

/// The best hypothesis of a branch-and-bound search.
#[derive(Clone, Debug, PartialEq)]
pub struct Hypothesis {
    /// Per measurement, the local feature index in the model it is paired with.
    pub pairs: Vec<Option<usize>>,
    /// Joint NIS of the pairings (0 when there is none).
    pub joint_nis: f64,
    /// Interpretation-tree nodes explored.
    pub nodes: u64,
}

impl Hypothesis {
    pub fn pairings(&self) -> usize {
        self.pairs.iter().filter(|p| p.is_some()).count()
    }
}

/// Branch and bound over the measurements of `z` with the individually compatible
/// candidates of `compat`: the hypothesis with the most jointly compatible pairings
/// (`D ≤ chi2.get(2k)`), ties broken by lowest joint NIS.
pub fn search(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    compat: &Compat,
    chi2: &Chi2Table,
    max_nodes: Option<u64>,
) -> Result<Hypothesis, AssocError> {
    let _ = (model, z, compat, chi2, max_nodes);
    todo!("helper-ekf")
}

/// JCBB over the whole map.
pub struct Jcbb {
    pub cfg: AssocConfig,
}

impl Jcbb {
    pub fn new(cfg: AssocConfig) -> Self {
        Jcbb { cfg }
    }
}

impl Associator for Jcbb {
    fn name(&self) -> &str {
        "jcbb"
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        let _ = frame;
        todo!("helper-ekf")
    }
}
