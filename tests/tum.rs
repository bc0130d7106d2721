//! The TUM exports of a run folder (`trajectory.tum`, `gps.tum`, `trajectory_at_gps.tum`)
//! on the full Victoria Park replay (OCDJCBB, the real binary): checked against
//! trajectory.csv, gps.csv, the dataset's gps.dat and summary.json, then run through evo
//! itself (`evo_ape tum gps.tum trajectory_at_gps.tum --align`) when it is installed:
//! `VPSLAM_EVO` names the `evo_ape` executable, else `evo_ape` is looked up on PATH.
//! Without evo that test says so on stderr and skips; `.ci/run` installs evo.

mod common;

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;
use vpslam::eval::gps::fit_rigid;

/// A full replay (default method, OCDJCBB) into a fresh folder, with `extra` arguments.
fn replay_into(dir: &Path, extra: &[&str]) {
    let out = Command::new(assert_cmd::cargo::cargo_bin("vpslam"))
        .args(["replay", "--quiet", "--data"])
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(dir)
        .args(extra)
        .output()
        .expect("runs vpslam");
    assert!(
        out.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One full replay (default method, OCDJCBB, default `--trajectory laser`) shared by the
/// tests of this file.
fn run_folder() -> &'static Path {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, dir) = RUN.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("ocdjcbb");
        replay_into(&dir, &[]);
        (tmp, dir)
    });
    dir
}

/// The lines of a TUM file as numbers; every line must have 8 fields separated by single
/// spaces (what evo's reader requires).
fn read_tum(path: &Path) -> Vec<[f64; 8]> {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(text.ends_with('\n'), "{}: no final line break", path.display());
    text.lines()
        .enumerate()
        .map(|(k, line)| {
            let v: Vec<f64> = line
                .split(' ')
                .map(|f| {
                    f.parse()
                        .unwrap_or_else(|_| panic!("{}:{}: `{f}` is not a number", path.display(), k + 1))
                })
                .collect();
            v.try_into()
                .unwrap_or_else(|v: Vec<f64>| panic!("{}:{}: {} fields", path.display(), k + 1, v.len()))
        })
        .collect()
}

/// Rows of a CSV file as maps from column name to number.
fn read_csv(path: &Path) -> Vec<HashMap<String, f64>> {
    let mut r = csv::Reader::from_path(path).expect("csv");
    let header: Vec<String> = r.headers().expect("header").iter().map(str::to_string).collect();
    r.records()
        .map(|rec| {
            let rec = rec.expect("record");
            header
                .iter()
                .zip(rec.iter())
                .filter_map(|(h, v)| v.parse().ok().map(|v| (h.clone(), v)))
                .collect()
        })
        .collect()
}

fn summary_value(run: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(run.join("summary.json")).expect("summary")).expect("json")
}

fn gps_summary(run: &Path) -> (f64, f64, usize) {
    let s = summary_value(run);
    let g = &s["gps_error_m"];
    (
        g["rmse"].as_f64().expect("rmse"),
        g["max"].as_f64().expect("max"),
        g["fixes_used"].as_u64().expect("fixes_used") as usize,
    )
}

fn yaw(q: &[f64; 8]) -> f64 {
    2.0 * q[6].atan2(q[7])
}

fn assert_planar(p: &[f64; 8], what: &str) {
    assert_eq!((p[3], p[4], p[5]), (0.0, 0.0, 0.0), "{what}: z, qx, qy");
    assert!(
        (p[6].hypot(p[7]) - 1.0).abs() < 1e-12,
        "{what}: quaternion not unit"
    );
}

/// `--trajectory laser` (the default) writes the start and the pose after each laser
/// frame's update; `--trajectory odometry` also every odometry sample (the two rows of a
/// frame sharing a sample's time, before and after the update). Which is written changes
/// nothing else: the GPS evaluation, its TUM pairs and every other file are the same.
#[test]
fn the_trajectory_rate_changes_only_the_trajectory_files() {
    let laser = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    let odo = tmp.path().join("ocdjcbb");
    replay_into(&odo, &["--trajectory", "odometry"]);
    let (sl, so) = (summary_value(laser), summary_value(&odo));
    assert_eq!(sl["trajectory_rate"], "laser");
    assert_eq!(so["trajectory_rate"], "odometry");
    for key in [
        "gps_error_m",
        "evaluations",
        "landmarks",
        "matched",
        "new",
        "rejected",
    ] {
        assert_eq!(sl[key], so[key], "summary.json {key}");
    }
    for f in [
        "gps.csv",
        "gps.tum",
        "trajectory_at_gps.tum",
        "decisions.csv",
        "map.csv",
        "landmarks.csv",
    ] {
        assert!(
            fs::read(laser.join(f)).expect(f) == fs::read(odo.join(f)).expect(f),
            "{f} differs between the rates"
        );
    }
    let steps = read_csv(&laser.join("steps.csv"));
    let (tl, to) = (
        read_csv(&laser.join("trajectory.csv")),
        read_csv(&odo.join("trajectory.csv")),
    );
    let odometry = sl["odometry"].as_u64().expect("odometry") as usize;
    assert_eq!(to.len(), odometry + steps.len(), "every sample and every frame");
    assert!(
        to.windows(2).any(|w| w[0]["time"] == w[1]["time"]),
        "the full log has shared times"
    );
    // The laser rows: the start (unless the first frame shares its time), then per frame
    // the last row at its time.
    let frames = if to[0]["time"] < steps[0]["time"] {
        assert_eq!(tl[0], to[0], "the start");
        &tl[1..]
    } else {
        &tl[..]
    };
    assert_eq!(frames.len(), steps.len());
    // The last odometry-rate row of each time (one pass; times are exact copies).
    let last_at: HashMap<u64, usize> = to
        .iter()
        .enumerate()
        .map(|(i, r)| (r["time"].to_bits(), i))
        .collect();
    for (k, (row, step)) in frames.iter().zip(&steps).enumerate() {
        let last = *last_at
            .get(&step["time"].to_bits())
            .unwrap_or_else(|| panic!("frame {k}: no odometry-rate row at its time"));
        assert_eq!(row, &to[last], "frame {k}");
    }
    assert!(
        fs::metadata(odo.join("trajectory.csv")).expect("size").len()
            > 5 * fs::metadata(laser.join("trajectory.csv")).expect("size").len()
    );
}

#[test]
fn tum_files_hold_the_estimate_and_the_gps_evaluation_pairs() {
    let run = run_folder();
    let (rmse, max, used) = gps_summary(run);

    // trajectory.tum: every time of trajectory.csv once, with the last row of that time.
    let traj = read_csv(&run.join("trajectory.csv"));
    let tum = read_tum(&run.join("trajectory.tum"));
    let mut last_of_time: Vec<&HashMap<String, f64>> = Vec::new();
    for row in &traj {
        match last_of_time.last_mut() {
            Some(prev) if prev["time"] == row["time"] => *prev = row,
            _ => last_of_time.push(row),
        }
    }
    assert_eq!(
        last_of_time.len(),
        traj.len(),
        "at the laser frames no time repeats"
    );
    assert_eq!(tum.len(), last_of_time.len());
    for (k, (p, row)) in tum.iter().zip(&last_of_time).enumerate() {
        let what = format!("trajectory.tum:{}", k + 1);
        assert_eq!([p[0], p[1], p[2]], [row["time"], row["x"], row["y"]], "{what}");
        assert_planar(p, &what);
        let d = vpslam::geometry::wrap_angle(yaw(p) - row["phi"]);
        assert!(d.abs() < 1e-12, "{what}: yaw {} vs phi {}", yaw(p), row["phi"]);
    }
    assert!(
        tum.windows(2).all(|w| w[0][0] < w[1][0]),
        "times strictly increasing"
    );

    // gps.tum: the fixes used, exactly as gps.dat has them (GPS frame), at gps.csv's times.
    let gps_csv = read_csv(&run.join("gps.csv"));
    let fixes = read_tum(&run.join("gps.tum"));
    let at_fixes = read_tum(&run.join("trajectory_at_gps.tum"));
    assert_eq!(gps_csv.len(), used);
    assert_eq!(fixes.len(), used);
    assert_eq!(at_fixes.len(), used);
    let dataset =
        vpslam::data::detections::read_gps(&common::victoria_park_dir().join("gps.dat")).expect("gps.dat");
    let by_time: HashMap<u64, (f64, f64)> = dataset.iter().map(|f| (f.time.to_bits(), (f.x, f.y))).collect();
    assert_eq!(by_time.len(), dataset.len(), "gps.dat times are distinct");
    for (k, ((g, e), row)) in fixes.iter().zip(&at_fixes).zip(&gps_csv).enumerate() {
        let what = format!("line {}", k + 1);
        assert_eq!(g[0], row["time"], "gps.tum {what}");
        assert_eq!(e[0], row["time"], "trajectory_at_gps.tum {what}");
        assert_eq!(
            by_time.get(&g[0].to_bits()),
            Some(&(g[1], g[2])),
            "gps.tum {what}: not gps.dat's fix"
        );
        assert_eq!(
            [e[1], e[2]],
            [row["est_x"], row["est_y"]],
            "trajectory_at_gps.tum {what}"
        );
        assert_planar(g, &format!("gps.tum {what}"));
        assert_planar(e, &format!("trajectory_at_gps.tum {what}"));
        assert_eq!(yaw(g), 0.0, "gps.tum {what}: GPS has no heading");
    }
    // The outliers are left out (and fixes outside the trajectory's span); none repeats.
    let outliers = summary_value(run)["gps_error_m"]["outliers"]
        .as_u64()
        .expect("outliers") as usize;
    assert!(
        outliers > 0 && dataset.len() - used >= outliers,
        "{} fixes, {used} used",
        dataset.len()
    );
    assert!(fixes.windows(2).all(|w| w[0][0] < w[1][0]));

    // Our rigid fit on the two files gives summary.json's RMSE and max again, and takes
    // each fix of gps.tum onto gps.csv's aligned fix.
    let src: Vec<[f64; 2]> = fixes.iter().map(|p| [p[1], p[2]]).collect();
    let dst: Vec<[f64; 2]> = at_fixes.iter().map(|p| [p[1], p[2]]).collect();
    let fit = fit_rigid(&src, &dst).expect("fit");
    let errors: Vec<f64> = src
        .iter()
        .zip(&dst)
        .map(|(s, d)| {
            let g = fit.apply(*s);
            (d[0] - g[0]).hypot(d[1] - g[1])
        })
        .collect();
    let our_rmse = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let our_max = errors.iter().copied().fold(0.0, f64::max);
    assert_eq!(our_rmse, rmse, "RMSE from the TUM files vs summary.json");
    assert_eq!(our_max, max, "max from the TUM files vs summary.json");
    for (s, row) in src.iter().zip(&gps_csv) {
        let g = fit.apply(*s);
        assert_eq!(g, [row["gps_x"], row["gps_y"]]);
    }
}

/// A line on the test process's stderr, shown even when the harness captures output
/// (`eprintln!` would be captured and shown only for failing tests).
fn say(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{args}");
}

/// `evo_ape`: `$VPSLAM_EVO` (which must then be a file), else the first on PATH.
fn find_evo_ape() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("VPSLAM_EVO") {
        let p = PathBuf::from(p);
        assert!(
            p.is_file(),
            "VPSLAM_EVO={} is not a file (it must name the evo_ape executable)",
            p.display()
        );
        return Some(p);
    }
    std::env::split_paths(&std::env::var_os("PATH")?)
        .map(|d| d.join("evo_ape"))
        .find(|p| p.is_file())
}

/// evo's statistics from the `--save_results` zip (its own `stats.json`, full precision).
fn evo_stats(zip_path: &Path) -> Value {
    let mut zip =
        zip::ZipArchive::new(fs::File::open(zip_path).expect("evo results")).expect("evo results zip");
    let mut text = String::new();
    std::io::Read::read_to_string(
        &mut zip.by_name("stats.json").expect("stats.json in the zip"),
        &mut text,
    )
    .expect("read stats.json");
    serde_json::from_str(&text).expect("stats.json is JSON")
}

#[test]
fn evo_ape_reports_summary_json_rmse_and_max() {
    let Some(evo_ape) = find_evo_ape() else {
        say(format_args!(
            "SKIPPED evo_ape_reports_summary_json_rmse_and_max: evo is not installed \
             (set VPSLAM_EVO to the evo_ape executable or put it on PATH; \
             `python3 -m venv /tmp/evo && /tmp/evo/bin/pip install evo`)"
        ));
        return;
    };
    let run = run_folder();
    let (rmse, max, _) = gps_summary(run);
    let results = tempfile::tempdir().expect("tempdir");
    let zip = results.path().join("ape.zip");
    let out = Command::new(&evo_ape)
        .args([
            "tum",
            "gps.tum",
            "trajectory_at_gps.tum",
            "--align",
            "--no_warnings",
            "--save_results",
        ])
        .arg(&zip)
        .current_dir(run)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", evo_ape.display()));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{} failed:\n{stdout}\n{}",
        evo_ape.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let stats = evo_stats(&zip);
    let (evo_rmse, evo_max) = (
        stats["rmse"].as_f64().expect("rmse"),
        stats["max"].as_f64().expect("max"),
    );
    say(format_args!(
        "evo ({}): rmse {evo_rmse} max {evo_max}; summary.json: rmse {rmse} max {max}; differences {:.1e} m, {:.1e} m",
        evo_ape.display(),
        (evo_rmse - rmse).abs(),
        (evo_max - max).abs()
    ));
    assert!(
        (evo_rmse - rmse).abs() <= 1e-6,
        "evo RMSE {evo_rmse} vs summary.json {rmse}"
    );
    assert!(
        (evo_max - max).abs() <= 1e-6,
        "evo max {evo_max} vs summary.json {max}"
    );
    // What evo prints (6 decimals) is summary.json's values rounded.
    for (name, ours) in [("rmse", rmse), ("max", max)] {
        let printed: f64 = stdout
            .lines()
            .find_map(|l| l.trim().strip_prefix(name).and_then(|v| v.trim().parse().ok()))
            .unwrap_or_else(|| panic!("no `{name}` in evo's output:\n{stdout}"));
        assert!(
            (printed - ours).abs() <= 5e-7 + 1e-12,
            "evo printed {name} {printed}, ours {ours}"
        );
    }

    // evo's own checks accept the three files (ascending, distinct times; unit quaternions).
    let evo_traj = evo_ape.with_file_name("evo_traj");
    if !evo_traj.is_file() {
        say(format_args!(
            "SKIPPED the evo_traj --full_check part: no {}",
            evo_traj.display()
        ));
        return;
    }
    let out = Command::new(&evo_traj)
        .args([
            "tum",
            "trajectory.tum",
            "gps.tum",
            "trajectory_at_gps.tum",
            "--full_check",
            "--no_warnings",
        ])
        .current_dir(run)
        .output()
        .expect("runs evo_traj");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "evo_traj failed:\n{text}");
    assert_eq!(
        text.matches("timestamps\tok").count(),
        3,
        "evo_traj --full_check:\n{text}"
    );
    assert_eq!(
        text.matches("quaternions\tok").count(),
        3,
        "evo_traj --full_check:\n{text}"
    );
    assert!(!text.contains("wrong"), "evo_traj --full_check:\n{text}");
}
