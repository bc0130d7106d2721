//! TODO(helper-ekf): implement.

use super::{AssocConfig, AssocError, Association, Associator, Frame};

pub struct Scnn {
    pub cfg: AssocConfig,
}

impl Scnn {
    pub fn new(cfg: AssocConfig) -> Self {
        Scnn { cfg }
    }
}

impl Associator for Scnn {
    fn name(&self) -> &str {
        "scnn"
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        let _ = frame;
        todo!("helper-ekf")
    }
}
