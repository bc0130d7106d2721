//! `vpslam smooth` on a real run (the first 600 frames of Victoria Park, OCDJCBB, the real
//! binary), the solver on problems with a known answer, bad input, and the answer checked
//! against GTSAM itself: `tests/gtsam_check.py` optimises the exported graph with the
//! PyPI gtsam (4.3) in the Python that `VPSLAM_GTSAM_PYTHON` names (`.ci/run` installs it);
//! without it those tests say SKIPPED on stderr.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use nalgebra::{Matrix3, Vector2, Vector3};
use serde_json::Value;
use vpslam::smooth::graph::{Between, Graph, Prior, RangeBearing};
use vpslam::smooth::gtsam_files::{self, Dialect};
use vpslam::smooth::{se2, solver, SolveError, SolverOptions};

fn vpslam() -> Command {
    Command::new(assert_cmd::cargo::cargo_bin("vpslam"))
}

/// One replay of the first 600 frames shared by the tests of this file.
fn run_folder() -> &'static Path {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, dir) = RUN.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("ocdjcbb");
        let out = vpslam()
            .args(["replay", "--quiet", "--max-frames", "600", "--data"])
            .arg(common::victoria_park_dir())
            .arg("--out")
            .arg(&dir)
            .output()
            .expect("runs vpslam");
        assert!(
            out.status.success(),
            "replay failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        (tmp, dir)
    });
    dir
}

/// `vpslam smooth` of [`run_folder`] with the defaults, shared by the tests that read it.
fn default_smooth() -> &'static (PathBuf, Output) {
    static OUT: OnceLock<(tempfile::TempDir, (PathBuf, Output))> = OnceLock::new();
    let (_, r) = OUT.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("s");
        let o = smooth(&[], run_folder(), &out);
        assert!(o.status.success(), "{}", stderr(&o));
        (tmp, (out, o))
    });
    r
}

fn smooth(args: &[&str], run: &Path, out: &Path) -> Output {
    vpslam()
        .arg("smooth")
        .arg(run)
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .expect("runs vpslam")
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .expect("json")
}

fn csv_rows(path: &Path) -> Vec<csv::StringRecord> {
    csv::Reader::from_path(path)
        .expect("csv")
        .records()
        .map(|r| r.expect("row"))
        .collect()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn smoothing_a_run_writes_its_files_and_lowers_the_cost() {
    let run = run_folder();
    let (out, _) = default_smooth();
    let s = json(&out.join("summary.json"));
    assert_eq!(s["converged"], true);
    assert_eq!(s["frames"], 600);
    let (c0, c1) = (
        s["initial_cost"]["total"].as_f64().expect("c0"),
        s["final_cost"]["total"].as_f64().expect("c1"),
    );
    assert!(c1 < 0.1 * c0, "cost {c0} → {c1}");
    let traj = csv_rows(&out.join("trajectory.csv"));
    assert_eq!(traj.len(), 600);
    // The first pose is held at the filter's (the origin) by default.
    assert_eq!((&traj[0][2], &traj[0][3], &traj[0][4]), ("0.0", "0.0", "0.0"));
    let map = csv_rows(&out.join("map.csv"));
    assert_eq!(map.len() as u64, s["landmarks"].as_u64().expect("landmarks"));
    let tum = fs::read_to_string(out.join("trajectory.tum")).expect("tum");
    assert_eq!(tum.lines().count(), 600);
    // Every protocol reported for both estimates.
    for est in ["gps_filtered", "gps_smoothed"] {
        assert!(s[est]["rigid_fit"]["rmse"].as_f64().is_some(), "{est}");
        let names: Vec<&str> = s[est]["protocols"]
            .as_array()
            .expect("protocols")
            .iter()
            .filter(|p| p["rmse"].as_f64().is_some())
            .filter_map(|p| p["protocol"].as_str())
            .collect();
        assert_eq!(names, ["vpslam", "phd-slam-3", "ttk4250"], "{est}");
    }
    let moved = &s["moved_poses"];
    assert!(moved["max_m"].as_f64().expect("max") >= moved["rms_m"].as_f64().expect("rms"));
    // One residual per pairing, and together they are the range-bearing cost.
    let res = csv_rows(&out.join("residuals.csv"));
    assert_eq!(
        res.len() as u64,
        s["factors"]["range_bearing"].as_u64().expect("factors")
    );
    let (sr, sb) = (
        s["noise"]["sigma_range"].as_f64().expect("σr"),
        s["noise"]["sigma_bearing_deg"].as_f64().expect("σθ"),
    );
    let mut half_sq = 0.0;
    for r in &res {
        let f = |i: usize| r[i].parse::<f64>().expect("number");
        let (dr, db, d) = (f(6), f(7), f(8));
        assert!(((dr / sr).powi(2) + (db / sb).powi(2) - d * d).abs() < 1e-9 * (1.0 + d * d));
        assert_eq!(&r[9], "1.0");
        half_sq += 0.5 * d * d;
    }
    let cost = s["final_cost"]["range_bearing"].as_f64().expect("cost");
    assert!((half_sq - cost).abs() < 1e-9 * cost, "{half_sq} against {cost}");
    // The run's own files are untouched.
    assert!(!run.join("smooth").exists());
}

#[test]
fn each_half_of_the_run_is_scored_with_its_own_fit() {
    let (out, o) = default_smooth();
    let s = json(&out.join("summary.json"));
    let traj = csv_rows(&out.join("trajectory.csv"));
    let t = |r: &csv::StringRecord| r[1].parse::<f64>().expect("time");
    let mid = 0.5 * (t(&traj[0]) + t(&traj[traj.len() - 1]));
    for est in ["gps_filtered", "gps_smoothed"] {
        let h = &s[est]["halves"];
        assert!(
            (h["split_s"].as_f64().expect("split") - mid).abs() < 1e-9,
            "{est}: {h}"
        );
        let n = |k: &str| {
            h[k]["fixes_used"].as_u64().expect("fixes") + h[k]["outliers"].as_u64().expect("outliers")
        };
        let whole = &s[est]["rigid_fit"];
        let all =
            whole["fixes_used"].as_u64().expect("fixes") + whole["outliers"].as_u64().expect("outliers");
        // The two halves split the fixes the whole run is scored on.
        assert_eq!(n("first") + n("second"), all, "{est}: {h}");
        assert!(n("first") > 10 && n("second") > 10, "{est}: {h}");
        // Each half has its own fit: neither half's RMSE is the whole run's.
        let rmse = |v: &Value| v["rmse"].as_f64().expect("rmse");
        assert!(
            rmse(&h["first"]) != rmse(whole) && rmse(&h["second"]) != rmse(whole),
            "{est}"
        );
    }
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("halves (split at"), "{text}");
}

#[test]
fn the_graph_can_hold_only_the_landmarks_the_filter_kept() {
    let run = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    let (all, _) = default_smooth();
    let kept = tmp.path().join("kept");
    let o = smooth(&["--graph-landmarks", "kept"], run, &kept);
    assert!(o.status.success(), "{}", stderr(&o));
    let final_map: Vec<String> = csv_rows(&run.join("map.csv"))
        .iter()
        .map(|r| r[0].to_string())
        .collect();
    let (a, k) = (json(&all.join("summary.json")), json(&kept.join("summary.json")));
    assert_eq!(k["options"]["landmarks"], "kept");
    assert_eq!(k["landmarks"].as_u64(), Some(final_map.len() as u64));
    assert!(
        a["landmarks"].as_u64() > k["landmarks"].as_u64(),
        "management removed some: {a} {k}"
    );
    // The smoothed map is the filter's final map, landmark for landmark.
    let smoothed: Vec<String> = csv_rows(&kept.join("map.csv"))
        .iter()
        .map(|r| r[0].to_string())
        .collect();
    assert_eq!(smoothed, final_map);
    // Its range-bearing factors are the matched and new decisions on those landmarks.
    let dec = csv_rows(&run.join("decisions.csv"));
    let expected = dec
        .iter()
        .filter(|d| (&d[5] == "matched" || &d[5] == "new") && final_map.iter().any(|m| *m == d[6]))
        .count();
    assert_eq!(k["factors"]["range_bearing"].as_u64(), Some(expected as u64));
}

#[test]
fn smoothing_is_deterministic() {
    let run = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for d in [&a, &b] {
        let o = smooth(&["--robust", "huber"], run, d);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    for f in [
        "trajectory.csv",
        "trajectory.tum",
        "map.csv",
        "gps.csv",
        "down_weighted.csv",
        "residuals.csv",
    ] {
        assert_eq!(
            fs::read(a.join(f)).expect("a"),
            fs::read(b.join(f)).expect("b"),
            "{f}"
        );
    }
}

#[test]
fn a_robust_kernel_reports_what_it_down_weighted() {
    let run = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("s");
    let o = smooth(&["--robust", "cauchy", "--robust-width", "1.0"], run, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = json(&out.join("summary.json"));
    let rows = csv_rows(&out.join("down_weighted.csv"));
    assert!(!rows.is_empty(), "a 1σ Cauchy kernel down-weights some pairings");
    assert_eq!(rows.len() as u64, s["down_weighted"].as_u64().expect("count"));
    // Each row names a line of decisions.csv holding that pairing, with weight < 1/2.
    let dec = fs::read_to_string(run.join("decisions.csv")).expect("decisions");
    let lines: Vec<&str> = dec.lines().collect();
    for r in &rows {
        let line: usize = r[0].parse().expect("line");
        let d: Vec<&str> = lines[line - 1].split(',').collect();
        assert_eq!((d[0], d[6]), (&r[1], &r[4]), "decisions.csv:{line}");
        assert!(
            d[5] == "matched" || d[5] == "new",
            "decisions.csv:{line}: {}",
            d[5]
        );
        let w: f64 = r[6].parse().expect("weight");
        assert!(w < 0.5, "weight {w}");
    }
}

#[test]
fn a_run_without_decisions_is_refused_and_nothing_is_written() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    fs::create_dir(&run).expect("mkdir");
    for f in fs::read_dir(run_folder()).expect("ls") {
        let f = f.expect("entry").path();
        if f.is_file() && f.file_name() != Some("decisions.csv".as_ref()) {
            fs::copy(&f, run.join(f.file_name().expect("name"))).expect("copy");
        }
    }
    let out = tmp.path().join("s");
    let o = smooth(&[], &run, &out);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("decisions.csv: no such file"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}

#[test]
fn decisions_naming_a_landmark_the_map_lacks_are_refused_with_the_line() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    fs::create_dir(&run).expect("mkdir");
    for f in fs::read_dir(run_folder()).expect("ls") {
        let f = f.expect("entry").path();
        if f.is_file() {
            fs::copy(&f, run.join(f.file_name().expect("name"))).expect("copy");
        }
    }
    // Landmark 0 leaves map.csv and landmarks.csv.
    for f in ["map.csv", "landmarks.csv"] {
        let text = fs::read_to_string(run.join(f)).expect("read");
        let kept: Vec<&str> = text.lines().filter(|l| !l.starts_with("0,")).collect();
        fs::write(run.join(f), kept.join("\n") + "\n").expect("write");
    }
    let out = tmp.path().join("s");
    let o = smooth(&[], &run, &out);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("decisions.csv:2: landmark 0 is in neither map.csv nor landmarks.csv"),
        "{e}"
    );
    assert!(!out.exists());
    // From the measurements instead, the run smooths.
    let o = smooth(&["--landmark-init", "measurement"], &run, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("summary.json").is_file());
}

#[test]
fn non_convergence_keeps_the_best_iterate_and_exits_1() {
    let run = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("s");
    let o = smooth(&["--max-iterations", "1"], run, &out);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("did not converge within 1 iterations"),
        "{}",
        stderr(&o)
    );
    let s = json(&out.join("summary.json"));
    assert_eq!(s["converged"], false);
    assert!(s["final_cost"]["total"].as_f64() < s["initial_cost"]["total"].as_f64());
}

/// The factors of a drive along `truth` past `trees`: odometry drawn with
/// `odometry_sigma` and stated with `information`, a range-bearing factor for every tree
/// within `max_range`, drawn with σ `sigma` and stated with `stated`; `noise(σ)` draws.
struct Drive {
    odometry_sigma: [f64; 3],
    information: Matrix3<f64>,
    max_range: f64,
    sigma: (f64, f64),
    stated: (f64, f64),
}

impl Drive {
    fn factors(
        &self,
        truth: &[Vector3<f64>],
        trees: &[Vector2<f64>],
        noise: &mut dyn FnMut(f64) -> f64,
    ) -> (Vec<Between>, Vec<RangeBearing>) {
        let o = self.odometry_sigma;
        let between = (1..truth.len())
            .map(|j| {
                let n = Vector3::new(noise(o[0]), noise(o[1]), noise(o[2]));
                Between {
                    i: j - 1,
                    j,
                    z: se2::retract(&se2::between(&truth[j - 1], &truth[j]), &n),
                    information: self.information,
                }
            })
            .collect();
        let mut range_bearing = Vec::new();
        for (p, x) in truth.iter().enumerate() {
            for (l, t) in trees.iter().enumerate() {
                if (t - x.xy()).norm() > self.max_range {
                    continue;
                }
                let (h, _, _) = se2::range_bearing(x, t, std::f64::consts::FRAC_PI_2).expect("off the pose");
                range_bearing.push(RangeBearing {
                    pose: p,
                    landmark: l,
                    range: h.x + noise(self.sigma.0),
                    bearing: h.y + noise(self.sigma.1),
                    sigma_range: self.stated.0,
                    sigma_bearing: self.stated.1,
                });
            }
        }
        (between, range_bearing)
    }

    /// The graph of the drive (see [`Drive::factors`]), the first pose fixed, from the
    /// initial values given.
    fn graph(
        &self,
        truth: &[Vector3<f64>],
        trees: &[Vector2<f64>],
        initial: (Vec<Vector3<f64>>, Vec<Vector2<f64>>),
        noise: &mut dyn FnMut(f64) -> f64,
    ) -> Graph {
        let (between, range_bearing) = self.factors(truth, trees, noise);
        let mut fixed = vec![false; truth.len()];
        fixed[0] = true;
        Graph {
            poses: initial.0,
            landmarks: initial.1,
            fixed,
            between,
            priors: Vec::new(),
            range_bearing,
            bearing_offset: std::f64::consts::FRAC_PI_2,
            kernel: None,
        }
    }
}

/// A square drive around four trees: odometry and range-bearing measurements without
/// noise, initial values perturbed.
fn square(perturb: f64) -> (Graph, Vec<Vector3<f64>>, Vec<Vector2<f64>>) {
    let truth: Vec<Vector3<f64>> = (0..16)
        .map(|k| {
            let (side, s) = (k / 4, (k % 4) as f64);
            let h = side as f64 * std::f64::consts::FRAC_PI_2;
            let corner = [
                Vector2::new(0.0, 0.0),
                Vector2::new(12.0, 0.0),
                Vector2::new(12.0, 12.0),
                Vector2::new(0.0, 12.0),
            ][side];
            let p = corner + 3.0 * s * Vector2::new(h.cos(), h.sin());
            Vector3::new(p.x, p.y, vpslam::geometry::wrap_angle(h))
        })
        .collect();
    let trees = vec![
        Vector2::new(6.0, 5.0),
        Vector2::new(4.0, 8.0),
        Vector2::new(15.0, 6.0),
        Vector2::new(7.0, -3.0),
    ];
    let info = Matrix3::from_diagonal(&Vector3::new(400.0, 400.0, 2500.0));
    let drive = Drive {
        odometry_sigma: [0.0; 3],
        information: info,
        max_range: f64::INFINITY,
        sigma: (0.0, 0.0),
        stated: (0.2, 0.01),
    };
    let mut fixed = vec![false; truth.len()];
    fixed[0] = true;
    let poses = truth
        .iter()
        .enumerate()
        .map(|(k, p)| {
            if k == 0 {
                *p
            } else {
                p + perturb * Vector3::new((k as f64).sin(), (k as f64).cos(), 0.1)
            }
        })
        .collect();
    let landmarks = trees
        .iter()
        .map(|t| t + Vector2::new(perturb, -perturb))
        .collect();
    let g = drive.graph(&truth, &trees, (poses, landmarks), &mut |_| 0.0);
    (g, truth, trees)
}

#[test]
fn the_solver_recovers_a_noise_free_square() {
    let (g, truth, trees) = square(0.8);
    let r = solver::solve(&g, &SolverOptions::default()).expect("solves");
    assert!(r.converged, "{}", r.stop);
    assert!(r.final_cost.total < 1e-12, "{:?}", r.final_cost);
    for (p, t) in r.values.poses.iter().zip(&truth) {
        assert!((p - t).norm() < 1e-6, "{p} vs {t}");
    }
    for (l, t) in r.values.landmarks.iter().zip(&trees) {
        assert!((l - t).norm() < 1e-6);
    }
    // The exported graph reads back as the same problem.
    let text = gtsam_files::write_g2o(&g);
    let back = gtsam_files::parse(&text, "square.g2o", Dialect::G2o)
        .expect("reads")
        .graph;
    let (c, cb) = (g.cost(&g.values()).total, back.cost(&back.values()).total);
    assert!((c - cb).abs() <= 1e-9 * c, "{c} vs {cb}");
    assert_eq!(back.fixed, g.fixed);
}

#[test]
fn singular_problems_name_their_cause() {
    let (mut g, _, _) = square(0.1);
    g.fixed[0] = false;
    assert_eq!(
        solver::solve(&g, &SolverOptions::default()),
        Err(SolveError::FreeGauge { pose: 0 })
    );
    g.priors.push(Prior {
        i: 3,
        z: g.poses[3],
        information: Matrix3::identity(),
    });
    assert!(solver::solve(&g, &SolverOptions::default()).is_ok());
    g.landmarks.push(Vector2::new(1.0, 1.0));
    assert_eq!(
        solver::solve(&g, &SolverOptions::default()),
        Err(SolveError::UnobservedLandmark(4))
    );
    // The same through the command line, from a graph file.
    let tmp = tempfile::tempdir().expect("tempdir");
    let f = tmp.path().join("lonely.txt");
    fs::write(&f, "VERTEX_XY 7 1 2\nODOMETRY 0 1 1 0 0 0.01 0 0 0.01 0 0.01\n").expect("write");
    let o = vpslam()
        .args(["smooth", "--gtsam-dataset"])
        .arg(&f)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("landmark 0 is not observed"),
        "{}",
        stderr(&o)
    );
}

// ---- GTSAM itself ----

fn gtsam_python() -> Option<PathBuf> {
    let p = PathBuf::from(std::env::var_os("VPSLAM_GTSAM_PYTHON")?);
    assert!(
        p.is_file(),
        "VPSLAM_GTSAM_PYTHON={} is not a file (it must name a python with gtsam 4.3)",
        p.display()
    );
    Some(p)
}

fn skipped(test: &str) {
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED {test}: VPSLAM_GTSAM_PYTHON is not set (a python with `pip install 'gtsam==4.3.*'`; .ci/run installs one)"
    );
}

fn check_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/gtsam_check.py")
}

#[test]
fn gtsam_reaches_the_same_optimum_from_the_exported_graph() {
    let Some(python) = gtsam_python() else {
        return skipped("gtsam_reaches_the_same_optimum_from_the_exported_graph");
    };
    let run = run_folder();
    let tmp = tempfile::tempdir().expect("tempdir");
    for (name, args) in [
        ("fixed", vec![]),
        ("prior-huber", vec!["--start", "prior", "--robust", "huber"]),
        (
            "cauchy-measured",
            vec!["--robust", "cauchy", "--landmark-init", "measurement"],
        ),
    ] {
        let out = tmp.path().join(name);
        let graph = tmp.path().join(format!("{name}.g2o"));
        let mut a: Vec<&str> = args.clone();
        let gs = graph.to_str().expect("utf-8");
        a.extend(["--export-graph", gs]);
        let o = smooth(&a, run, &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let result = tmp.path().join(format!("{name}.json"));
        let o = Command::new(&python)
            .arg(check_script())
            .arg(&graph)
            .arg(&result)
            .output()
            .expect("runs python");
        assert!(o.status.success(), "{name}: gtsam_check.py: {}", stderr(&o));
        let gt = json(&result);
        let s = json(&out.join("summary.json"));
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        let (g0, v0) = (
            gt["initial_error"].as_f64().expect("e0"),
            s["initial_cost"]["total"].as_f64().expect("c0"),
        );
        assert!(rel(v0, g0) < 1e-9, "{name}: initial cost vpslam {v0}, GTSAM {g0}");
        let (g1, v1) = (
            gt["final_error"].as_f64().expect("e1"),
            s["final_cost"]["total"].as_f64().expect("c1"),
        );
        assert!(rel(v1, g1) < 1e-6, "{name}: final cost vpslam {v1}, GTSAM {g1}");
        let traj = csv_rows(&out.join("trajectory.csv"));
        let poses = gt["poses"].as_array().expect("poses");
        assert_eq!(poses.len(), traj.len());
        for p in poses {
            let k = p[0].as_u64().expect("id") as usize;
            let (x, y): (f64, f64) = (traj[k][2].parse().expect("x"), traj[k][3].parse().expect("y"));
            let d = (x - p[1].as_f64().expect("x")).hypot(y - p[2].as_f64().expect("y"));
            assert!(d < 1e-3, "{name}: pose {k} is {d} m from GTSAM's");
        }
        let map = csv_rows(&out.join("map.csv"));
        for l in gt["landmarks"].as_array().expect("landmarks") {
            let k = l[0].as_u64().expect("id") as usize;
            let (x, y): (f64, f64) = (map[k][1].parse().expect("x"), map[k][2].parse().expect("y"));
            let d = (x - l[1].as_f64().expect("x")).hypot(y - l[2].as_f64().expect("y"));
            assert!(d < 1e-3, "{name}: landmark {k} is {d} m from GTSAM's");
        }
    }
}

#[test]
fn gtsams_own_victoria_park_graph_reaches_gtsams_optimum() {
    let Some(python) = gtsam_python() else {
        return skipped("gtsams_own_victoria_park_graph_reaches_gtsams_optimum");
    };
    let o = Command::new(&python)
        .args([
            "-c",
            "import gtsam; print(gtsam.findExampleDataFile('victoria_park.txt'))",
        ])
        .output()
        .expect("runs python");
    assert!(o.status.success(), "{}", stderr(&o));
    let file = PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("vp");
    let o = vpslam()
        .args(["smooth", "--quiet", "--max-iterations", "1000", "--gtsam-dataset"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("runs vpslam");
    assert!(o.status.success(), "{}", stderr(&o));
    let result = tmp.path().join("gtsam.json");
    let o = Command::new(&python)
        .arg(check_script())
        .arg("--load2d")
        .arg(&file)
        .arg(&result)
        .output()
        .expect("runs python");
    assert!(o.status.success(), "gtsam_check.py: {}", stderr(&o));
    let gt = json(&result);
    let s = json(&out.join("summary.json"));
    let (g0, v0) = (
        gt["initial_error"].as_f64().expect("e0"),
        s["initial_cost"].as_f64().expect("c0"),
    );
    assert!(
        (v0 - g0).abs() < 1e-9 * g0,
        "initial cost vpslam {v0}, GTSAM {g0}"
    );
    let (g1, v1) = (
        gt["final_error"].as_f64().expect("e1"),
        s["final_cost"].as_f64().expect("c1"),
    );
    assert!((v1 - g1).abs() < 1e-6 * g1, "final cost vpslam {v1}, GTSAM {g1}");
}

#[test]
fn compare_with_smooth_adds_each_methods_smoothed_run_and_the_table() {
    let data = common::cut(120.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cmp");
    let o = vpslam()
        .args(["compare", "-q", "--smooth", "--assoc", "scnn,jcbb", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    let md = fs::read_to_string(out.join("smoothed.md")).expect("smoothed.md");
    for m in ["scnn", "jcbb"] {
        let s = json(&out.join(m).join("smooth/summary.json"));
        assert_eq!(s["assoc"], m);
        assert_eq!(s["converged"], true);
        // The table quotes the figures the smoothed run's summary holds.
        let smoothed = s["gps_smoothed"]["rigid_fit"]["rmse"].as_f64().expect("rmse");
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {m} |")))
            .unwrap_or_else(|| panic!("no row for {m} in {md}"));
        assert!(row.contains(&format!("→ {smoothed:.2}")), "{row} vs {smoothed}");
    }
    assert!(out.join("plots/smoothed_error.png").is_file());
    // --smooth needs the run folders: not with --runs.
    let o = vpslam()
        .args(["compare", "--smooth", "--runs", "2", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(tmp.path().join("mc"))
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// A noisy drive twice around a ring of trees: odometry drawn with σ (0.05 m, 0.05 m,
/// 0.5°) per step, ranges with 0.1 m and bearings with 0.5°; the graph states those σ
/// times `model` (odometry, range, bearing), initial values at the truth.
fn noisy_ring(model: [f64; 3]) -> Graph {
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let mut n = |s: f64| -> f64 { s * rng.sample::<f64, _>(StandardNormal) };
    let steps = 400;
    let truth: Vec<Vector3<f64>> = (0..steps)
        .map(|k| {
            let a = k as f64 * 4.0 * std::f64::consts::PI / steps as f64;
            Vector3::new(
                30.0 * a.cos(),
                30.0 * a.sin(),
                vpslam::geometry::wrap_angle(a + std::f64::consts::FRAC_PI_2),
            )
        })
        .collect();
    let trees: Vec<Vector2<f64>> = (0..24)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            let r = if k % 2 == 0 { 22.0 } else { 38.0 };
            Vector2::new(r * a.cos(), r * a.sin())
        })
        .collect();
    let odo = [0.05, 0.05, 0.5f64.to_radians()];
    let (sr, sb) = (0.1, 0.5f64.to_radians());
    let info = Matrix3::from_diagonal(&Vector3::from(odo.map(|s| 1.0 / (s * model[0]).powi(2))));
    let drive = Drive {
        odometry_sigma: odo,
        information: info,
        max_range: 12.0,
        sigma: (sr, sb),
        stated: (sr * model[1], sb * model[2]),
    };
    drive.graph(&truth, &trees, (truth.clone(), trees.clone()), &mut n)
}

#[test]
fn the_variance_factors_find_the_noise_the_data_were_drawn_with() {
    // The ranges' σ stated 3× too large, the bearings' 2×, the odometry's right.
    let g = noisy_ring([1.0, 3.0, 2.0]);
    let r = solver::solve(&g, &SolverOptions::default()).expect("solves");
    let fits = solver::group_fits(&g, &r.values, 16).expect("fits");
    // The redundancies add up to the rows less the unknowns (Hutchinson's estimate of
    // the traces, which add up to the unknowns exactly).
    let unknowns = (3 * (g.poses.len() - 1) + 2 * g.landmarks.len()) as f64;
    let rows: f64 = fits.iter().map(|f| f.rows).sum();
    let redundancy: f64 = fits.iter().map(|f| f.redundancy).sum();
    assert_eq!(rows, (3 * g.between.len() + 2 * g.range_bearing.len()) as f64);
    assert!(
        (redundancy - (rows - unknowns)).abs() < 0.02 * unknowns,
        "redundancy {redundancy}, rows − unknowns {}",
        rows - unknowns
    );
    // With the σ right, each factor is 1 within its sampling spread √(2/redundancy).
    let right = noisy_ring([1.0, 1.0, 1.0]);
    let r = solver::solve(&right, &SolverOptions::default()).expect("solves");
    let fits = solver::group_fits(&right, &r.values, 16).expect("fits");
    for f in fits {
        let spread = (2.0 / f.redundancy).sqrt();
        assert!((f.variance_factor - 1.0).abs() < 3.0 * spread, "{f:?}");
    }

    // The calibration brings every factor to 1 and recovers the σ drawn.
    let c = vpslam::smooth::calibrate::calibrate(&g, &Default::default(), &SolverOptions::default())
        .expect("calibrates");
    let k = &c.calibration;
    assert!(k.converged, "{:?}", k.rounds);
    let last = k.rounds.last().expect("a round");
    for f in [last.odometry, last.range, last.bearing] {
        assert!((f.variance_factor - 1.0).abs() <= 0.01, "{f:?}");
    }
    assert!(
        (k.scale_range - 1.0 / 3.0).abs() < 0.04,
        "range scale {}",
        k.scale_range
    );
    assert!(
        (k.scale_bearing - 0.5).abs() < 0.05,
        "bearing scale {}",
        k.scale_bearing
    );
    assert!(
        (k.scale_odometry - 1.0).abs() < 0.12,
        "odometry scale {}",
        k.scale_odometry
    );
    // The calibrated graph states those σ.
    let f = &c.graph.range_bearing[0];
    assert!((f.sigma_range - g.range_bearing[0].sigma_range * k.scale_range).abs() < 1e-12);
}

#[test]
fn smoothing_with_calibrated_noise_states_the_sigmas_it_used() {
    let (default_out, _) = default_smooth();
    let s = json(&default_out.join("summary.json"));
    assert_eq!(s["noise"]["source"], "run");
    assert!(s["noise"].get("calibration").is_none());
    let run_sigma = s["noise"]["sigma_range"].as_f64().expect("σr");
    for g in ["odometry", "range", "bearing"] {
        let v = s["noise"]["fit"][g]["variance_factor"].as_f64().expect("factor");
        assert!(v.is_finite() && v > 0.0, "{g}: {v}");
    }

    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("c");
    let o = smooth(&["--noise", "calibrated"], run_folder(), &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("noise  calibrated in"));
    let s = json(&out.join("summary.json"));
    let n = &s["noise"];
    assert_eq!(n["source"], "calibrated");
    let cal = &n["calibration"];
    assert_eq!(cal["converged"], true, "{cal}");
    let scale = cal["scale_range"].as_f64().expect("scale");
    assert!((n["sigma_range"].as_f64().expect("σr") - run_sigma * scale).abs() < 1e-12);
    // Converged: at the solution every group's σ match its residuals.
    for g in ["odometry", "range", "bearing"] {
        let v = n["fit"][g]["variance_factor"].as_f64().expect("factor");
        assert!((v - 1.0).abs() <= 0.0100001, "{g}: {v}");
    }
}

/// `vpslam synthetic ARGS` into `dir/log`, then the first 1 500 frames of it replayed
/// (OCDJCBB, the defaults) into `dir/run`, which is returned.
fn synthetic_replay(dir: &Path, args: &[&str]) -> PathBuf {
    let log = dir.join("log");
    let o = vpslam()
        .args(["synthetic", "--quiet"])
        .args(args)
        .arg("--data")
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(&log)
        .output()
        .expect("runs vpslam");
    assert!(o.status.success(), "{}", stderr(&o));
    let run = dir.join("run");
    let o = replay_first_frames(&log, &run, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    run
}

/// The profile of the estimate `key` of smoothing summary `e` (`range_bias`, …), checked
/// to hold the solution: its lowest cost is the final cost.
fn lowest_of_its_profile<'a>(e: &'a Value, key: &str) -> &'a Vec<Value> {
    let profile = e[key]["profile"].as_array().expect("profile");
    let lowest = profile
        .iter()
        .map(|pt| pt[1].as_f64().expect("cost"))
        .fold(f64::INFINITY, f64::min);
    assert_eq!(e["final_cost"]["total"].as_f64(), Some(lowest), "{key}");
    profile
}

/// A calibration out of range is refused in both places, naming it, with nothing written:
/// `smooth run flag` (`message` on stderr) and a replay of `dir`/log with `[sensor] line`
/// (naming `key`).
fn refused_in_both_places(dir: &Path, run: &Path, flag: [&str; 2], message: &str, (line, key): (&str, &str)) {
    let refused = dir.join("refused");
    let o = smooth(&flag, run, &refused);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(message), "{}", stderr(&o));
    assert!(!refused.exists());
    let cfg = dir.join("refused.toml");
    fs::write(&cfg, format!("[sensor]\n{line}\n")).expect("write");
    let o = replay_first_frames(
        &dir.join("log"),
        &refused,
        &["--config", cfg.to_str().expect("utf-8")],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(key), "{}", stderr(&o));
    assert!(!refused.exists());
}

/// A replay's GPS RMSE under its first evaluation (the default protocol: the rigid fit).
fn replay_rmse(run: &Path) -> f64 {
    json(&run.join("summary.json"))["evaluations"][0]["rmse"]
        .as_f64()
        .expect("rmse")
}

/// The first 1 500 frames of the log in `data` replayed (OCDJCBB, the defaults and
/// `args`) into `out`.
fn replay_first_frames(data: &Path, out: &Path, args: &[&str]) -> Output {
    vpslam()
        .args(["replay", "--quiet", "--no-satellite", "--max-frames", "1500"])
        .args(args)
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .output()
        .expect("runs vpslam")
}

/// On a synthetic log where the filter's model holds (`vpslam synthetic`: the real drive,
/// random trees, the filter's noise, GPS = the true path), smoothing the run brings the
/// path closer to the truth than the filter's.
#[test]
fn on_a_log_with_known_truth_smoothing_beats_the_filter() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = synthetic_replay(tmp.path(), &["--seed", "3"]);
    let meta = json(&tmp.path().join("log").join("synthetic.json"));
    assert!(meta["trees"].as_u64().expect("trees") > 100, "{meta}");
    let out = tmp.path().join("s");
    let o = smooth(&[], &run, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = json(&out.join("summary.json"));
    let rmse = |est: &str| s[est]["rigid_fit"]["rmse"].as_f64().expect("rmse");
    let (filtered, smoothed) = (rmse("gps_filtered"), rmse("gps_smoothed"));
    assert!(filtered < 2.0, "the filter lost the synthetic log: {filtered} m");
    assert!(
        smoothed < 0.8 * filtered,
        "filtered {filtered} m, smoothed {smoothed} m"
    );
    // Both are scored on the same fixes (the real log's GPS times: the fixes after a gap
    // are dropped by the reacquisition rule, as on the real log).
    let used = |est: &str| s[est]["rigid_fit"]["fixes_used"].as_u64().expect("fixes");
    assert_eq!(used("gps_filtered"), used("gps_smoothed"));
    assert!(used("gps_smoothed") > 900, "{}", used("gps_smoothed"));
}

#[test]
fn a_synthetic_log_refuses_a_folder_of_other_files_and_bad_options() {
    let tmp = tempfile::tempdir().expect("tempdir");
    fs::write(tmp.path().join("notes.txt"), "mine").expect("write");
    let o = vpslam()
        .args(["synthetic", "--quiet", "--data"])
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(tmp.path())
        .output()
        .expect("runs vpslam");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("already holds other files"), "{}", stderr(&o));
    assert_eq!(
        fs::read_to_string(tmp.path().join("notes.txt")).expect("kept"),
        "mine"
    );
    let out = tmp.path().join("log");
    let o = vpslam()
        .args(["synthetic", "--quiet", "--detection-probability", "1.5", "--data"])
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(&out)
        .output()
        .expect("runs vpslam");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--detection-probability 1.5"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}

/// `synthetic --config` integrates the truth with the file's vehicle geometry and records
/// it; the log replayed with the same file is closer to its truth than with the published
/// geometry. A missing file is refused, naming it, with nothing written.
#[test]
fn a_synthetic_log_takes_its_vehicle_geometry_from_a_config() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cfg = tmp.path().join("geometry.toml");
    fs::write(&cfg, "[vehicle]\nlaser_ahead = 2.5\nlaser_left = 0.0\n").expect("write");
    let tight = ["--range-noise-m", "0.4", "--bearing-noise-deg", "0.9"];
    let run = synthetic_replay(
        tmp.path(),
        &[&["--config", cfg.to_str().expect("utf-8")][..], &tight].concat(),
    );
    let log = tmp.path().join("log");
    let meta = json(&log.join("synthetic.json"));
    assert_eq!(meta["vehicle"]["laser_ahead"], 2.5, "{meta}");
    assert_eq!(meta["vehicle"]["laser_left"], 0.0, "{meta}");
    let own = tmp.path().join("own");
    let o = replay_first_frames(&log, &own, &["--config", cfg.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        replay_rmse(&own) < 0.5 * replay_rmse(&run),
        "with the log's geometry {} m, with the published one {} m",
        replay_rmse(&own),
        replay_rmse(&run)
    );
    let o = vpslam()
        .args(["synthetic", "--quiet", "--config"])
        .arg(tmp.path().join("missing.toml"))
        .arg("--data")
        .arg(common::victoria_park_dir())
        .arg("--out")
        .arg(tmp.path().join("refused"))
        .output()
        .expect("runs vpslam");
    assert_ne!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("missing.toml"), "{}", stderr(&o));
    assert!(!tmp.path().join("refused").exists());
}

/// A synthetic log whose ranges are all 0.3 m long (`--range-bias-m 0.3`, detections as
/// tight as the real log's variance factors show): `--range-bias estimate` finds the bias
/// from the smoother's own cost, and taking it off brings the path back to the truth.
#[test]
fn a_range_bias_is_estimated_and_taken_off() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = synthetic_replay(
        tmp.path(),
        &[
            "--range-bias-m",
            "0.3",
            "--range-noise-m",
            "0.4",
            "--bearing-noise-deg",
            "0.9",
        ],
    );
    let (plain, est) = (tmp.path().join("plain"), tmp.path().join("est"));
    let o = smooth(&[], &run, &plain);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = smooth(&["--range-bias", "estimate"], &run, &est);
    assert!(o.status.success(), "{}", stderr(&o));
    let (p, e) = (json(&plain.join("summary.json")), json(&est.join("summary.json")));
    assert_eq!(p["range_bias"]["value_m"], 0.0);
    assert_eq!(e["range_bias"]["estimated"], true);
    let b = e["range_bias"]["value_m"].as_f64().expect("bias");
    assert!((b - 0.3).abs() < 0.05, "estimated {b} m, the log's is 0.3 m");
    // The estimate is the lowest cost of its profile.
    let profile = lowest_of_its_profile(&e, "range_bias");
    let rmse = |s: &Value| s["gps_smoothed"]["rigid_fit"]["rmse"].as_f64().expect("rmse");
    assert!(
        rmse(&e) < 0.5 * rmse(&p),
        "with the bias {} m, without {} m",
        rmse(&e),
        rmse(&p)
    );
    // A known bias is taken off as given.
    let fixed = tmp.path().join("fixed");
    let o = smooth(&["--range-bias", "0.3"], &run, &fixed);
    assert!(o.status.success(), "{}", stderr(&o));
    let f = json(&fixed.join("summary.json"));
    assert_eq!(f["range_bias"]["value_m"], 0.3);
    assert_eq!(f["range_bias"]["estimated"], false);
    assert!(
        rmse(&f) < 0.5 * rmse(&p),
        "with 0.3 m taken off {} m, without {} m",
        rmse(&f),
        rmse(&p)
    );
    // The estimate reports the cost at the filter's values and the work of its whole profile.
    assert!(e["initial_cost"]["total"].as_f64() > e["final_cost"]["total"].as_f64());
    assert!(e["linear_solves"].as_u64().expect("solves") >= profile.len() as u64);
    // Refused: not a number, and an estimate while the σ are being calibrated.
    for (args, says) in [
        (
            &["--range-bias", "long"][..],
            "expected a number of metres or `estimate`",
        ),
        (
            &["--range-bias", "estimate", "--noise", "calibrated"][..],
            "not with --noise calibrated",
        ),
    ] {
        let o = smooth(args, &run, &tmp.path().join("refused"));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(says), "{}", stderr(&o));
    }
    assert!(!tmp.path().join("refused").exists());
}

/// On a synthetic log whose scans were taken 0.1 s before their stamps (tight detections,
/// as the real log's variance factors show), `smooth --laser-delay estimate` finds the
/// delay from the smoother's own cost, and the path with it is closer to the truth; a
/// replay with it as `[sensor] laser_delay_s` puts every frame that much earlier, which
/// brings the filter's path back towards the truth, and smoothing that run finds no delay
/// left.
#[test]
fn a_laser_delay_is_estimated_and_the_replay_takes_it_off() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let tight = ["--range-noise-m", "0.4", "--bearing-noise-deg", "0.9"];
    let run = synthetic_replay(tmp.path(), &[&["--laser-delay-s", "0.1"][..], &tight].concat());
    let smoothed_rmse = |d: &Path| {
        json(&d.join("summary.json"))["gps_smoothed"]["rigid_fit"]["rmse"]
            .as_f64()
            .expect("rmse")
    };
    let plain = tmp.path().join("plain");
    let o = smooth(&[], &run, &plain);
    assert!(o.status.success(), "{}", stderr(&o));
    let est = tmp.path().join("est");
    let o = smooth(&["--laser-delay", "estimate"], &run, &est);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = json(&est.join("summary.json"));
    assert_eq!(e["laser_delay"]["estimated"], true);
    assert_eq!(e["bearing_bias"]["estimated"], false);
    let d = e["laser_delay"]["value_s"].as_f64().expect("delay");
    assert!((d - 0.1).abs() < 0.02, "estimated {d} s, the log's is 0.1 s");
    assert_eq!(e["laser_delay"]["at_edge"], false);
    lowest_of_its_profile(&e, "laser_delay");
    assert!(
        smoothed_rmse(&est) < 0.6 * smoothed_rmse(&plain),
        "with the delay {} m, without {} m",
        smoothed_rmse(&est),
        smoothed_rmse(&plain)
    );
    // The smoothed poses are at the frames' times less the delay.
    let (t_run, t_est) = (
        csv_rows(&run.join("decisions.csv"))[0][1]
            .parse::<f64>()
            .expect("time"),
        csv_rows(&est.join("trajectory.csv"))[0][1]
            .parse::<f64>()
            .expect("time"),
    );
    assert!((t_run - d - t_est).abs() < 1e-9, "{t_run} − {d} ≠ {t_est}");

    // The replay puts every frame `d` earlier among the odometry.
    let cfg = tmp.path().join("calibrated.toml");
    fs::write(&cfg, format!("[sensor]\nlaser_delay_s = {d}\n")).expect("write");
    let calibrated = tmp.path().join("calibrated");
    let o = replay_first_frames(
        &tmp.path().join("log"),
        &calibrated,
        &["--config", cfg.to_str().expect("utf-8")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (raw, cal) = (
        csv_rows(&run.join("decisions.csv")),
        csv_rows(&calibrated.join("decisions.csv")),
    );
    let time = |r: &csv::StringRecord| r[1].parse::<f64>().expect("time");
    assert_eq!(&raw[0][3], &cal[0][3], "the detections are as recorded");
    assert!((time(&raw[0]) - d - time(&cal[0])).abs() < 1e-9);
    assert!(
        replay_rmse(&calibrated) < 0.7 * replay_rmse(&run),
        "calibrated {} m, as recorded {} m",
        replay_rmse(&calibrated),
        replay_rmse(&run)
    );
    let again = tmp.path().join("again");
    let o = smooth(&["--laser-delay", "estimate"], &calibrated, &again);
    assert!(o.status.success(), "{}", stderr(&o));
    let left = json(&again.join("summary.json"))["laser_delay"]["value_s"]
        .as_f64()
        .expect("delay");
    assert!(left.abs() < 0.01, "{left} s left after the calibration");
    // A delay beyond the search: the estimate says it sits at the edge.
    let far = tempfile::tempdir().expect("tempdir");
    let far_run = synthetic_replay(far.path(), &[&["--laser-delay-s", "0.5"][..], &tight].concat());
    let o = smooth(&["--laser-delay", "estimate"], &far_run, &far.path().join("est"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("at the edge of the search"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let f = json(&far.path().join("est").join("summary.json"));
    assert_eq!(f["laser_delay"]["at_edge"], true, "{}", f["laser_delay"]);

    // Refused: a delay out of range, in either place, naming it.
    refused_in_both_places(
        tmp.path(),
        &run,
        ["--laser-delay", "2"],
        "--laser-delay: expected a number of seconds",
        ("laser_delay_s = -1.5", "sensor.laser_delay_s"),
    );
}

/// A synthetic log whose laser is yawed by 1° (`--bearing-bias-deg 1`, detections as tight
/// as the real log's variance factors show): `--bearing-bias estimate` finds the yaw from
/// the smoother's own cost, with the range bias too when both are estimated, and a replay
/// with the estimate as `[sensor] bearing_bias_deg` takes it off every detection, which
/// brings the filter's path back to the truth.
#[test]
fn a_bearing_bias_is_estimated_and_the_replay_takes_it_off() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let tight = ["--range-noise-m", "0.4", "--bearing-noise-deg", "0.9"];
    let run = synthetic_replay(tmp.path(), &[&["--bearing-bias-deg", "1"][..], &tight].concat());
    let est = tmp.path().join("est");
    let o = smooth(&["--bearing-bias", "estimate"], &run, &est);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = json(&est.join("summary.json"));
    assert_eq!(e["bearing_bias"]["estimated"], true);
    assert_eq!(e["range_bias"]["estimated"], false);
    let b = e["bearing_bias"]["value_deg"].as_f64().expect("bias");
    assert!((b - 1.0).abs() < 0.1, "estimated {b}°, the log's is 1°");
    let profile = lowest_of_its_profile(&e, "bearing_bias");
    assert!(profile
        .iter()
        .all(|pt| pt[0].as_f64().is_some_and(|x| x.abs() <= 3.0)));
    // Both at once: in turn, the range bias found near its true 0.
    let both = tmp.path().join("both");
    let o = smooth(
        &["--bearing-bias", "estimate", "--range-bias", "estimate"],
        &run,
        &both,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let t = json(&both.join("summary.json"));
    let (tb, tr) = (
        t["bearing_bias"]["value_deg"].as_f64().expect("bearing"),
        t["range_bias"]["value_m"].as_f64().expect("range"),
    );
    assert!(
        (tb - 1.0).abs() < 0.1 && tr.abs() < 0.1,
        "bearing {tb}°, range {tr} m"
    );
    assert!(t["final_cost"]["total"].as_f64() <= e["final_cost"]["total"].as_f64());

    // The replay takes the calibration off every detection before the filter sees it.
    let cfg = tmp.path().join("calibrated.toml");
    fs::write(&cfg, format!("[sensor]\nbearing_bias_deg = {b}\n")).expect("write");
    let calibrated = tmp.path().join("calibrated");
    let o = replay_first_frames(
        &tmp.path().join("log"),
        &calibrated,
        &["--config", cfg.to_str().expect("utf-8")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (raw, cal) = (
        csv_rows(&run.join("decisions.csv")),
        csv_rows(&calibrated.join("decisions.csv")),
    );
    let bearing = |r: &csv::StringRecord| r[4].parse::<f64>().expect("bearing");
    assert_eq!(&raw[0][3], &cal[0][3], "the ranges are as recorded");
    assert!((bearing(&raw[0]) - b.to_radians() - bearing(&cal[0])).abs() < 1e-9);
    assert!(
        replay_rmse(&calibrated) < 0.5 * replay_rmse(&run),
        "calibrated {} m, as recorded {} m",
        replay_rmse(&calibrated),
        replay_rmse(&run)
    );
    // Refused: a bias out of range, in either place, naming it.
    refused_in_both_places(
        tmp.path(),
        &run,
        ["--bearing-bias", "45"],
        "--bearing-bias: expected a number of degrees",
        ("bearing_bias_deg = 40", "sensor.bearing_bias_deg"),
    );
}
