//! `Config::from_toml_str` on arbitrary text: never panics; errors name the file; a
//! configuration that loads validates and survives `to_toml` → `from_toml_str` unchanged
//! (what a run's `config.toml` relies on).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vpslam::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::from_toml_str(text, "c.toml") {
        Ok(cfg) => {
            assert!(cfg.validate("c.toml").is_ok());
            let back = Config::from_toml_str(&cfg.to_toml(), "back.toml")
                .unwrap_or_else(|e| panic!("written configuration does not load: {e}\n{}", cfg.to_toml()));
            assert_eq!(back, cfg);
        }
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with("c.toml"), "{m}");
        }
    }
});
