//! TODO(helper-ocd): implement.
