//! What a new user trips over (issue 23): run and compare folders as arguments, output
//! folders, messages after the fact and Ctrl-C, method names, `--tentative`, edges of
//! `--max-frames` and `--data`, the data-fetch hint.

use std::fs;
use std::path::{Path, PathBuf};

use predicates::prelude::*;

mod common;
use common::{cut, read_json, victoria_park_dir, vpslam};

/// `compare` of `methods` over `data` into `out` (quiet).
fn compare(data: &Path, methods: &str, out: &Path) {
    vpslam()
        .args(["compare", "--quiet", "--assoc", methods, "--data"])
        .arg(data)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

/// `replay` of `data` into `out` (quiet), with `extra` flags.
fn replay(data: &Path, out: &Path, extra: &[&str]) {
    vpslam()
        .args(["replay", "--quiet", "--data"])
        .arg(data)
        .args(extra)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .expect("read_dir")
        .map(|e| e.expect("entry").path())
        .collect();
    v.sort();
    v
}

fn names(dir: &Path) -> Vec<String> {
    entries(dir)
        .iter()
        .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
        .collect()
}

fn stderr_of(a: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&a.get_output().stderr).into_owned()
}

fn stdout_of(a: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&a.get_output().stdout).into_owned()
}

/// Point 1: `audit runs/compare` audits the runs inside; `audit runs/compare/*` (every
/// entry, as the shell expands it) names the entries that are not runs and skips them;
/// `plot` likewise.
#[test]
fn compare_folders_and_globs_mean_their_runs() {
    let data = cut(40.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let cmp = tmp.path().join("compare");
    compare(data.path(), "ocdjcbb,jcbb", &cmp);

    let a = vpslam().arg("audit").arg(&cmp).assert().success();
    let out = stdout_of(&a);
    for m in ["ocdjcbb", "jcbb"] {
        assert!(out.contains(&cmp.join(m).display().to_string()), "{out}");
    }
    assert_eq!(out.matches("PASS").count(), 2, "{out}");

    let glob = entries(&cmp);
    assert!(glob.iter().any(|p| p.ends_with("comparison.json")));
    let a = vpslam().arg("audit").args(&glob).assert().success();
    let err = stderr_of(&a);
    for skipped in ["comparison.json", "comparison.md", "plots"] {
        let line = format!("skipping {}: not a run folder", cmp.join(skipped).display());
        assert!(err.contains(&line), "{err}");
    }
    assert_eq!(stdout_of(&a).matches("PASS").count(), 2);

    let plots = tmp.path().join("plots");
    let a = vpslam()
        .arg("plot")
        .args(&glob)
        .args(["--no-satellite", "--out"])
        .arg(&plots)
        .assert()
        .success();
    assert!(stderr_of(&a).contains("skipping"));
    assert!(plots.join("map_all.png").is_file());
    assert!(plots.join("map_jcbb.png").is_file());
    // The same from the compare folder itself.
    let plots2 = tmp.path().join("plots2");
    vpslam()
        .arg("plot")
        .arg(&cmp)
        .args(["--no-satellite", "--out"])
        .arg(&plots2)
        .assert()
        .success();
    assert_eq!(names(&plots), names(&plots2));

    // Nothing but non-runs: exit 2 naming what a run folder holds; a path that does not
    // exist: exit 2 naming it.
    vpslam()
        .arg("audit")
        .arg(cmp.join("plots"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("not a run folder").and(predicate::str::contains("steps.csv")));
    vpslam()
        .arg("audit")
        .arg(cmp.join("ocdjcbb"))
        .arg(tmp.path().join("nonexistent"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("nonexistent: no such file or folder"));
}

/// Point 2: a non-empty folder that is not a vpslam output is refused (exit 2, nothing
/// written) unless --force; a compare folder is replaced whole; the dataset folder is
/// never written into.
#[test]
fn output_folders_are_checked_and_replaced_whole() {
    let data = cut(20.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let important = tmp.path().join("important");
    fs::create_dir(&important).expect("mkdir");
    fs::write(important.join("notes.txt"), "mine").expect("write");
    let replay = |out: &Path| {
        let mut c = vpslam();
        c.args(["replay", "--quiet", "--assoc", "scnn", "--data"])
            .arg(data.path())
            .arg("--out")
            .arg(out);
        c
    };
    replay(&important)
        .assert()
        .code(2)
        .stdout(predicate::str::is_empty())
        .stderr(
            predicate::str::contains(important.display().to_string())
                .and(predicate::str::contains("not a vpslam output"))
                .and(predicate::str::contains("--force")),
        );
    assert_eq!(names(&important), ["notes.txt"]);
    replay(&important).arg("--force").assert().success();
    assert!(important.join("summary.json").is_file());
    assert!(
        !important.join("notes.txt").exists(),
        "--force replaces the folder"
    );
    // A run folder is a vpslam output: replayed into again without --force.
    replay(&important).assert().success();

    // A 1-method compare into a 3-method one leaves no stale run or plot.
    let cmp = tmp.path().join("compare");
    compare(data.path(), "ocdjcbb,jcbb,scnn", &cmp);
    assert!(cmp.join("jcbb/summary.json").is_file());
    assert!(cmp.join("plots/map_scnn.png").is_file());
    compare(data.path(), "ocdjcbb", &cmp);
    assert!(!cmp.join("jcbb").exists() && !cmp.join("scnn").exists());
    assert!(!cmp.join("plots/map_scnn.png").exists());
    assert_eq!(
        read_json(&cmp.join("comparison.json")).as_array().map(Vec::len),
        Some(1)
    );
    // No temporary folder is left beside it.
    assert!(
        names(tmp.path()).iter().all(|n| !n.ends_with(".tmp")),
        "{:?}",
        names(tmp.path())
    );

    // The dataset folder, or a folder inside it: refused even with --force.
    let dataset = tmp.path().join("vp");
    common::cut_into(20.0, &dataset);
    for out in [dataset.clone(), dataset.join("runs")] {
        replay(&out).arg("--force").assert().code(2).stderr(
            predicate::str::contains("dataset folder").and(predicate::str::contains("not even with --force")),
        );
    }
    assert_eq!(names(&dataset), ["gps.dat", "inputs.dat", "measurements.dat"]);

    // plot writes into a folder of pictures; other files there need --force.
    let pics = tmp.path().join("pics");
    fs::create_dir(&pics).expect("mkdir");
    fs::write(pics.join("old.png"), b"png").expect("write");
    let plot = |out: &Path| {
        let mut c = vpslam();
        c.arg("plot")
            .arg(cmp.join("ocdjcbb"))
            .args(["--no-satellite", "--out"])
            .arg(out);
        c
    };
    plot(&pics).assert().success();
    assert!(pics.join("old.png").is_file() && pics.join("map_all.png").is_file());
    plot(&important)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("other than pictures"));
}

/// Point 3: compare's "written to" comes once, after the writing; `--out` naming a file
/// fails before anything is loaded.
#[test]
fn compare_reports_after_writing_and_checks_out_first() {
    let data = cut(20.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let cmp = tmp.path().join("compare");
    let a = vpslam()
        .args(["compare", "--assoc", "ocdjcbb,jcbb", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&cmp)
        .assert()
        .success();
    let out = stdout_of(&a);
    assert_eq!(out.matches("written to").count(), 1, "{out}");
    let last = out.trim_end().lines().last().expect("a line");
    assert!(
        last.contains("written to") && last.contains(&cmp.display().to_string()),
        "{out}"
    );

    let file = tmp.path().join("a-file");
    fs::write(&file, "x").expect("write");
    // The data folder does not exist either: the --out error comes first.
    vpslam()
        .args(["compare", "--data", "/nonexistent/vp", "--out"])
        .arg(&file)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("is a file, not a folder"));
    assert_eq!(fs::read_to_string(&file).expect("read"), "x");
}

/// Point 3: Ctrl-C during compare: one line, exit 130, nothing written.
#[cfg(target_os = "linux")]
#[test]
fn interrupted_compare_says_so_and_writes_nothing() {
    // Ctrl-C and SIGTERM (what a batch system or `timeout` sends) alike.
    for (signal, code, says) in [("-INT", 130, "interrupted"), ("-TERM", 143, "terminated")] {
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("compare");
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_vpslam"))
            .args(["compare", "--quiet", "--data"])
            .arg(victoria_park_dir())
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn");
        std::thread::sleep(std::time::Duration::from_millis(1500));
        let status = std::process::Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
        let o = child.wait_with_output().expect("wait");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{signal}: stderr: {err}");
        assert_eq!(
            err.trim_end().lines().last(),
            Some(format!("{says}: nothing written").as_str()),
            "{err}"
        );
        assert!(!out.exists());
        assert!(names(tmp.path()).is_empty(), "{:?}", names(tmp.path()));
    }
}

/// Point 4: method names are trimmed and lower-cased; unknown and repeated ones are
/// usage errors.
#[test]
fn method_names_are_normalised() {
    let data = cut(20.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let cmp = tmp.path().join("compare");
    compare(data.path(), "OCDJCBB, jcbb", &cmp);
    assert!(cmp.join("ocdjcbb/summary.json").is_file());
    assert!(cmp.join("jcbb/summary.json").is_file());
    assert!(!cmp.join(" jcbb").exists() && !cmp.join("OCDJCBB").exists());
    let rows = read_json(&cmp.join("comparison.json"));
    let methods: Vec<&str> = rows
        .as_array()
        .expect("rows")
        .iter()
        .map(|r| r["method"].as_str().expect("method"))
        .collect();
    assert_eq!(methods, ["ocdjcbb", "jcbb"]);

    let run = tmp.path().join("run");
    vpslam()
        .args(["replay", "--quiet", "--assoc", "JCBB", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    assert_eq!(read_json(&run.join("summary.json"))["assoc"], "jcbb");

    for (list, what) in [
        ("jcbb,JCBB", "`jcbb` is given twice"),
        ("jcbb,nope", "known: icnn, scnn, jcbb, ocdjcbb"),
        ("jcbb,,scnn", "empty method name"),
    ] {
        vpslam()
            .args(["compare", "--assoc", list, "--data"])
            .arg(data.path())
            .arg("--out")
            .arg(tmp.path().join("never"))
            .assert()
            .code(2)
            .stderr(predicate::str::contains(what));
    }
    assert!(!tmp.path().join("never").exists());
}

/// Point 7: `--tentative` is `--landmarks m-of-n`: with another policy a usage error;
/// alone, the run's config.toml says m-of-n both ways; the summary names the policy run.
#[test]
fn tentative_and_landmarks_agree() {
    let data = cut(150.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    vpslam()
        .args(["replay", "--tentative", "--landmarks", "quality", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(tmp.path().join("never"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--tentative").and(predicate::str::contains("--landmarks quality")));
    assert!(!tmp.path().join("never").exists());

    let run = tmp.path().join("tentative");
    let a = vpslam()
        .args(["replay", "--tentative", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    let cfg: toml::Value =
        toml::from_str(&fs::read_to_string(run.join("config.toml")).expect("config")).expect("toml");
    assert_eq!(cfg["landmarks"]["policy"].as_str(), Some("m-of-n"));
    assert_eq!(cfg["landmarks"]["tentative"].as_bool(), Some(true));
    let removed = read_json(&run.join("summary.json"))["landmarks_removed"]
        .as_u64()
        .expect("landmarks_removed");
    if removed > 0 {
        assert!(stdout_of(&a).contains("removed by the m-of-n policy"));
    }

    let a = vpslam()
        .args(["replay", "--landmarks", "quality", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(tmp.path().join("quality"))
        .assert()
        .success();
    let s = read_json(&tmp.path().join("quality/summary.json"));
    assert!(
        s["landmarks_removed"].as_u64().is_some_and(|n| n > 0),
        "the cut removes some"
    );
    let out = stdout_of(&a);
    assert!(out.contains("removed by the quality policy"), "{out}");
    assert!(!out.contains("tentative removed"), "{out}");
}

/// Point 12: `--max-frames 0`, `--data` at the parent of `victoria-park`, and where the
/// data-fetch script is.
#[test]
fn edges_of_the_replay_flags() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let parent = tmp.path().join("data");
    common::cut_into(10.0, &parent.join("victoria-park"));
    vpslam()
        .args(["replay", "--max-frames", "0", "--data"])
        .arg(parent.join("victoria-park"))
        .arg("--out")
        .arg(tmp.path().join("r"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--max-frames must be at least 1"));
    for cmd in ["replay", "inspect"] {
        let mut c = vpslam();
        c.args([cmd, "--data"]).arg(&parent);
        if cmd == "replay" {
            c.arg("--out").arg(tmp.path().join("r"));
        }
        c.assert().code(2).stderr(predicate::str::contains(format!(
            "pass --data {}",
            parent.join("victoria-park").display()
        )));
    }
    assert!(!tmp.path().join("r").exists());

    // Outside the repository the hint gives the script's path; inside, `./data-fetch.sh`.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fetch.sh");
    let a = vpslam()
        .current_dir(tmp.path())
        .args(["replay", "--data", "/nonexistent/vp"])
        .assert()
        .code(2);
    let err = stderr_of(&a);
    assert!(err.contains(&format!("`{}`", script.display())), "{err}");
    assert!(!err.contains("./data-fetch.sh"), "{err}");
    vpslam()
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["replay", "--data", "/nonexistent/vp"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("`./data-fetch.sh`"));
}

/// Point 5: `diff` of runs over different spans says so; on a study folder it says what
/// the folder is.
#[test]
fn diff_names_different_spans_and_study_folders() {
    let data = cut(60.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let (full, short) = (tmp.path().join("full"), tmp.path().join("short"));
    replay(data.path(), &full, &[]);
    replay(data.path(), &short, &["--max-frames", "40"]);
    let a = vpslam().arg("diff").arg(&full).arg(&short).assert().success();
    let out = stdout_of(&a);
    assert!(out.contains("The runs cover different spans"), "{out}");
    assert!(out.contains(&format!("{} 40 (to t = ", short.display())), "{out}");
    let a = vpslam()
        .args(["diff", "--json"])
        .arg(&full)
        .arg(&short)
        .assert()
        .success();
    let j: serde_json::Value = serde_json::from_slice(&a.get_output().stdout).expect("JSON");
    assert_eq!(j["spans"]["frames_b"], 40);
    // The same span: no word of it, also when one run has its frames earlier.
    let a = vpslam().arg("diff").arg(&full).arg(&full).assert().success();
    assert!(!stdout_of(&a).contains("different spans"));
    let (cfg, delayed) = (tmp.path().join("delay.toml"), tmp.path().join("delayed"));
    std::fs::write(&cfg, "[sensor]\nlaser_delay_s = 0.05\n").expect("write");
    replay(data.path(), &delayed, &["--config", cfg.to_str().expect("utf-8")]);
    let a = vpslam().arg("diff").arg(&full).arg(&delayed).assert().success();
    let out = stdout_of(&a);
    assert!(!out.contains("different spans"), "{out}");
    assert!(out.contains("The runs' frames are at different times"), "{out}");
    assert!(
        !stdout_of(&vpslam().arg("diff").arg(&full).arg(&full).assert().success())
            .contains("different times")
    );

    let sim = tmp.path().join("sim");
    vpslam()
        .args([
            "simulate", "--map", "embedded", "--runs", "1", "--assoc", "scnn", "--no-jc", "--quiet", "--out",
        ])
        .arg(&sim)
        .assert()
        .success();
    vpslam().arg("diff").arg(&full).arg(&sim).assert().code(2).stderr(
        predicate::str::contains("not a replay run folder")
            .and(predicate::str::contains("study folder"))
            .and(predicate::str::contains("per-measurement decisions").not()),
    );
}

/// Point 9: every run folder has a README.md that lists every file in it and every column
/// of its tables.
#[test]
fn run_folders_explain_themselves() {
    let data = cut(20.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    replay(data.path(), &run, &[]);
    let readme = fs::read_to_string(run.join("README.md")).expect("README.md");
    for name in names(&run) {
        assert!(
            readme.contains(&format!("| `{name}` |")),
            "{name} is not listed:\n{readme}"
        );
        if name.ends_with(".csv") {
            let section = readme
                .split(&format!("## {name}\n"))
                .nth(1)
                .unwrap_or_else(|| panic!("no section for {name}"));
            let section = section.split("\n## ").next().unwrap_or_default();
            let text = fs::read_to_string(run.join(&name)).expect("csv");
            for col in text.lines().next().expect("header").split(',') {
                assert!(section.contains(&format!("| `{col}` |")), "{name}: column {col}");
            }
        }
    }
    assert!(readme.contains("gps.tum") && readme.contains("raw"));
}

/// Point 6: `plot RUN` and `canopy RUN` find the satellite image in the data folder the run
/// recorded, not in `data/victoria-park` under the current folder.
#[test]
fn plot_and_canopy_use_the_runs_own_data_folder() {
    let data = cut(40.0);
    let sat_dir = data.path().join("satellite");
    fs::create_dir_all(&sat_dir).expect("mkdir");
    fs::copy(
        victoria_park_dir().join("satellite/VictoriaParkSatellite.png"),
        sat_dir.join("VictoriaParkSatellite.png"),
    )
    .expect("copy the satellite image");
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    replay(data.path(), &run, &["--assoc", "scnn"]);
    // From a folder without data/victoria-park: the image is found all the same.
    let elsewhere = tempfile::tempdir().expect("tempdir");
    let a = vpslam()
        .current_dir(elsewhere.path())
        .arg("plot")
        .arg(&run)
        .arg("--out")
        .arg(tmp.path().join("plots"))
        .assert()
        .success();
    let err = stderr_of(&a);
    assert!(
        !err.to_lowercase().contains("satellite"),
        "plot did not find the run's image: {err}"
    );
    vpslam()
        .current_dir(elsewhere.path())
        .arg("canopy")
        .arg(&run)
        .assert()
        .success();
}

/// Point 8: one flag vocabulary. `-q` on every subcommand (reports and notes left out,
/// `--json` still printed, exit status unchanged); `--pd` beside
/// `--detection-probability` and `detection-probability=` beside `pd=`; `frame --time`
/// in seconds as `animate` takes them; `data-fetch.sh --maps-dir`.
#[test]
fn one_flag_vocabulary_across_subcommands() {
    let data = cut(60.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    vpslam()
        .args(["-q", "replay", "--no-satellite", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&run)
        .assert()
        .success()
        .stdout("")
        .stderr("");
    // -q after the subcommand's name too, on commands that had none: nothing printed, the
    // exit status is the answer.
    let a = vpslam().args(["audit", "-q"]).arg(&run).assert().success();
    assert_eq!(stdout_of(&a), "");
    let a = vpslam()
        .args(["diff", "-q"])
        .arg(&run)
        .arg(&run)
        .assert()
        .success();
    assert_eq!(stdout_of(&a), "");
    vpslam()
        .args(["audit", "-q", "--budget-ms", "0.000001"])
        .arg(&run)
        .assert()
        .code(1)
        .stdout("");
    // What --json asks for is printed under -q.
    let a = vpslam()
        .args(["diff", "-q", "--json"])
        .arg(&run)
        .arg(&run)
        .assert()
        .success();
    let j: serde_json::Value = serde_json::from_slice(&a.get_output().stdout).expect("JSON under -q");
    assert!(j.is_object());
    // Errors still go to stderr.
    vpslam()
        .args(["audit", "-q"])
        .arg(tmp.path().join("missing"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("missing"));

    // frame --time: the first laser frame at or after that log time.
    let steps: Vec<f64> = csv::Reader::from_path(run.join("steps.csv"))
        .expect("steps.csv")
        .records()
        .map(|r| r.expect("row")[0].parse().expect("time"))
        .collect();
    let want = steps.iter().position(|&t| t >= 30.0).expect("a frame after 30 s");
    let a = vpslam()
        .args(["frame", "--time", "30", "--json"])
        .arg(&run)
        .assert()
        .success();
    let j: serde_json::Value = serde_json::from_slice(&a.get_output().stdout).expect("JSON");
    assert_eq!(j["frame"], want);
    vpslam()
        .args(["frame", "--time", "1e9", "--json"])
        .arg(&run)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--time 1000000000"));
    vpslam()
        .args(["frame", "--time", "30", "--frame", "2"])
        .arg(&run)
        .assert()
        .code(2);

    // --pd is --detection-probability (the run's configuration records the same value).
    for (flag, dir) in [("--pd", "pd"), ("--detection-probability", "dp")] {
        replay(data.path(), &tmp.path().join(dir), &["--seed", "4", flag, "0.8"]);
    }
    assert_eq!(
        fs::read(tmp.path().join("pd/decisions.csv")).expect("pd"),
        fs::read(tmp.path().join("dp/decisions.csv")).expect("dp")
    );

    // data-fetch.sh --maps-dir is --maps-dest.
    let maps = tmp.path().join("maps");
    std::process::Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fetch.sh"))
        .args(["--set", "detections", "--dest"])
        .arg(tmp.path().join("vp"))
        .arg("--from")
        .arg(victoria_park_dir())
        .args(["--maps", "--maps-from"])
        .arg(common::shared_data_dir().join("simulator"))
        .arg("--maps-dir")
        .arg(&maps)
        .status()
        .expect("bash runs")
        .success()
        .then_some(())
        .expect("data-fetch.sh --maps-dir succeeds");
    assert!(maps.join("example_densemap.mat").is_file());
}

/// The `| method | …` tables of the README section `name`: each as its header line.
fn readme_table_headers(section: &str) -> Vec<String> {
    let readme = fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).expect("README");
    let body = readme
        .split("\n## ")
        .find(|s| s.starts_with(section))
        .unwrap_or_else(|| panic!("README has a section {section}"));
    body.lines()
        .filter(|l| l.starts_with("| method |"))
        .map(String::from)
        .collect()
}

/// Point 10: the tables printed, written and quoted agree: `compare` prints comparison.md
/// as written, each of its tables is narrow enough for a terminal, and the README's
/// results table has the columns of its first.
#[test]
fn comparison_tables_agree_with_the_readme() {
    let data = cut(60.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cmp");
    let a = vpslam()
        .args(["compare", "--no-satellite", "--assoc", "ocdjcbb,jcbb", "--data"])
        .arg(data.path())
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let md = fs::read_to_string(out.join("comparison.md")).expect("comparison.md");
    assert!(
        stdout_of(&a).contains(&md),
        "printed:\n{}\nwritten:\n{md}",
        stdout_of(&a)
    );
    let headers: Vec<String> = md
        .lines()
        .filter(|l| l.starts_with("| method |"))
        .map(String::from)
        .collect();
    assert_eq!(headers.len(), 2, "{md}");
    for h in &headers {
        assert!(h.matches(" | ").count() < 10, "more than 10 columns: {h}");
    }
    assert_eq!(readme_table_headers("Results on Victoria Park"), headers[..1]);
    for m in ["ocdjcbb", "jcbb"] {
        assert_eq!(
            md.lines().filter(|l| l.starts_with(&format!("| {m} |"))).count(),
            2,
            "{md}"
        );
    }
}

/// Point 8: `--json` on the commands that run: replay, compare, simulate and stress print
/// the summary they wrote, and nothing else, on stdout.
#[test]
fn the_running_commands_print_their_summary_as_json() {
    let data = cut(40.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let maps = common::shared_data_dir().join("simulator");
    let cases: Vec<(Vec<String>, PathBuf, &str)> = vec![
        (
            vec![
                "replay".into(),
                "--no-satellite".into(),
                "--data".into(),
                data.path().display().to_string(),
            ],
            tmp.path().join("r"),
            "summary.json",
        ),
        (
            vec![
                "compare".into(),
                "--no-satellite".into(),
                "--assoc".into(),
                "scnn,icnn".into(),
                "--data".into(),
                data.path().display().to_string(),
            ],
            tmp.path().join("c"),
            "comparison.json",
        ),
        (
            vec![
                "simulate".into(),
                "--runs".into(),
                "1".into(),
                "--assoc".into(),
                "scnn".into(),
                "--maps-dir".into(),
                maps.display().to_string(),
            ],
            tmp.path().join("s"),
            "summary.json",
        ),
        (
            vec![
                "stress".into(),
                "--axis".into(),
                "pd=1".into(),
                "--runs".into(),
                "1".into(),
                "--assoc".into(),
                "scnn".into(),
                "--maps-dir".into(),
                maps.display().to_string(),
            ],
            tmp.path().join("t"),
            "summary.json",
        ),
    ];
    for (args, out, file) in cases {
        let a = vpslam()
            .args(&args)
            .arg("--json")
            .arg("--out")
            .arg(&out)
            .assert()
            .success();
        let printed: serde_json::Value = serde_json::from_slice(&a.get_output().stdout)
            .unwrap_or_else(|e| panic!("{args:?}: stdout is not JSON: {e}"));
        assert_eq!(printed, read_json(&out.join(file)), "{args:?}");
    }
}

/// Output paths are checked before the work: `diff --out` and `smooth --out` naming a file
/// fail at once (exit 2, the flag named) and write nothing.
#[test]
fn diff_and_smooth_check_their_out_first() {
    let data = cut(40.0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    replay(data.path(), &run, &["--no-satellite"]);
    let file = tmp.path().join("a-file");
    fs::write(&file, "keep").expect("write");
    for args in [
        vec![
            "diff".to_string(),
            run.display().to_string(),
            run.display().to_string(),
        ],
        vec!["smooth".to_string(), run.display().to_string()],
    ] {
        vpslam()
            .args(&args)
            .arg("--out")
            .arg(&file)
            .assert()
            .code(2)
            .stderr(
                predicate::str::contains("--out").and(predicate::str::contains("is a file, not a folder")),
            );
        assert_eq!(fs::read_to_string(&file).expect("read"), "keep");
    }
    assert!(!run.join("smooth").exists());
}
