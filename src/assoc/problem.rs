//! Association problems in JSON (`vpslam associate`). TODO(helper-ekf): implement.
