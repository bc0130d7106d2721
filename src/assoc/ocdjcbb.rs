//! OCDJCBB (the paper's Section 3). TODO(helper-ocd): implement.

use serde::{Deserialize, Serialize};

use super::{AssocConfig, AssocError, Association, Associator, Frame};

/// OCDJCBB parameters. TODO(helper-ocd): complete, with the paper's defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OcdjcbbConfig {
    /// Compensation distance d of the local region (m).
    pub compensation_distance: f64,
}

impl Default for OcdjcbbConfig {
    fn default() -> Self {
        OcdjcbbConfig {
            compensation_distance: 5.0,
        }
    }
}

/// Which parts of OCDJCBB are switched on (for ablations).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    pub local_region: bool,
    pub grouping: bool,
    pub central_difference: bool,
    pub block_diagonal: bool,
    pub augmented_threshold: bool,
}

impl Variant {
    /// Parses `ocdjcbb` and its ablation names (see [`super::METHOD_NAMES`]).
    pub fn from_name(name: &str) -> Option<Variant> {
        let full = Variant {
            local_region: true,
            grouping: true,
            central_difference: true,
            block_diagonal: false,
            augmented_threshold: true,
        };
        Some(match name {
            "ocdjcbb" => full,
            "ocdjcbb-noregion" => Variant {
                local_region: false,
                ..full
            },
            "ocdjcbb-nogroup" => Variant {
                grouping: false,
                ..full
            },
            "ocdjcbb-ekf" => Variant {
                central_difference: false,
                ..full
            },
            "ocdjcbb-blockdiag" => Variant {
                block_diagonal: true,
                ..full
            },
            "ocdjcbb-noaug" => Variant {
                augmented_threshold: false,
                ..full
            },
            _ => return None,
        })
    }
}

pub struct Ocdjcbb {
    pub cfg: AssocConfig,
    pub variant: Variant,
}

impl Ocdjcbb {
    pub fn new(cfg: AssocConfig, variant: Variant) -> Self {
        Ocdjcbb { cfg, variant }
    }
}

impl Associator for Ocdjcbb {
    fn name(&self) -> &str {
        "ocdjcbb"
    }
    fn associate(&self, frame: &Frame<'_>) -> Result<Association, AssocError> {
        let _ = frame;
        todo!("helper-ocd")
    }
}
