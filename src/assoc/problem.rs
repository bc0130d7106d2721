//! Association problems in JSON (`vpslam associate`). TODO(helper-ekf): implement.

pub fn frame_to_json(frame: &super::Frame<'_>, cfg: &super::AssocConfig) -> serde_json::Value {
    let _ = (frame, cfg);
    todo!()
}
