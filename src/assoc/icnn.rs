//! TODO(helper-ekf): implement.

use super::{AssocConfig, AssocError, Association, Associator, Frame};

pub struct Icnn {
    pub cfg: AssocConfig,
}

impl Icnn {
    pub fn new(cfg: AssocConfig) -> Self {
        Icnn { cfg }
    }
}

impl Associator for Icnn {
    fn name(&self) -> &str {
        "icnn"
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        let _ = frame;
        todo!("helper-ekf")
    }
}
