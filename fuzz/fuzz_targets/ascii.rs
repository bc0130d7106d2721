//! The ACFR ASCII set parsers on arbitrary bytes, one file each and all four together:
//! the input is split at `0xFF` bytes into `Sensors_manager.txt`, `DRS.txt`, `GPS.txt`
//! and `LASER.txt` (a byte that never occurs in these text files), so the merge in
//! `Sensors_manager.txt` order is fuzzed too. Never panic; every event of the merge is
//! the row its entry points to; errors name the file.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use vpslam::data::{ascii, DataError, Event};

fn check_err(e: &DataError, name: &str) {
    let m = e.to_string();
    assert!(m.starts_with(name), "error does not name {name}: {m}");
}

fuzz_target!(|data: &[u8]| {
    let mut parts = data.splitn(4, |&b| b == 0xFF);
    let sm = parts.next().unwrap_or(&[]);
    let drs = parts.next().unwrap_or(&[]);
    let gps = parts.next().unwrap_or(&[]);
    let laser = parts.next().unwrap_or(&[]);

    let smf = Path::new("Sensors_manager.txt");
    let entries = ascii::parse_sensors_manager(sm, smf);
    if let Err(e) = &entries {
        check_err(e, "Sensors_manager.txt");
    }
    let drs = ascii::parse_drs(drs, Path::new("DRS.txt"));
    if let Err(e) = &drs {
        check_err(e, "DRS.txt");
    }
    let gps = ascii::parse_gps(gps, Path::new("GPS.txt"));
    if let Err(e) = &gps {
        check_err(e, "GPS.txt");
    }
    let laser = ascii::parse_laser(laser, Path::new("LASER.txt"));
    if let Err(e) = &laser {
        check_err(e, "LASER.txt");
    }
    // The whole input as each single file, too (most inputs have no 0xFF).
    for r in [
        ascii::parse_drs(data, Path::new("DRS.txt")).map(|_| ()),
        ascii::parse_gps(data, Path::new("DRS.txt")).map(|_| ()),
        ascii::parse_laser(data, Path::new("DRS.txt")).map(|_| ()),
    ] {
        if let Err(e) = r {
            check_err(&e, "DRS.txt");
        }
    }
    let (Ok(entries), Ok(drs), Ok(gps), Ok(laser)) = (entries, drs, gps, laser) else {
        return;
    };
    let lens = [Some(gps.len()), Some(drs.len()), Some(laser.len())];
    let indices_ok = ascii::check_indices(smf, &entries, lens).is_ok();
    match ascii::merge_in_order(smf, &entries, &drs, &gps, &laser) {
        Ok(events) => {
            assert!(indices_ok, "merge accepted an index check_indices rejects");
            assert_eq!(events.len(), entries.len());
            for (ev, en) in events.iter().zip(&entries) {
                assert!((ev.time() - en.time).abs() <= ascii::ORDER_TIME_TOLERANCE);
                let same = match (ev, en.sensor) {
                    (Event::Odometry(o), ascii::Sensor::Drs) => *o == drs[en.index - 1],
                    (Event::Gps(g), ascii::Sensor::Gps) => *g == gps[en.index - 1],
                    (Event::Laser(l), ascii::Sensor::Laser) => *l == laser[en.index - 1],
                    _ => false,
                };
                assert!(same, "event is not the row its entry points to");
            }
        }
        Err(e) => check_err(&e, "Sensors_manager.txt"),
    }
});
