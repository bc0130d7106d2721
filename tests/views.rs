//! End-to-end tests of `vpslam frame` and `vpslam animate` (the real binary) on a cut of the
//! real dataset: what the frame view shows (through its SVG), what the animation holds
//! (decoded), determinism, and bad input.

use std::fs;
use std::path::Path;

use serde_json::Value;

use vpslam::plot::frame::{MATCH_COLOR, REGION_COLOR};

mod common;
use common::{cut, svg_texts, victoria_park_dir, vpslam};

/// Replays `method` on `data` into `out` (extra arguments appended).
fn replay(data: &Path, method: &str, out: &Path, extra: &[&str]) {
    vpslam()
        .args(["replay", "--quiet", "--no-satellite", "--assoc", method, "--data"])
        .arg(data)
        .arg("--out")
        .arg(out)
        .args(extra)
        .assert()
        .success();
}

fn csv_records(p: &Path) -> Vec<csv::StringRecord> {
    let mut r = csv::Reader::from_path(p).expect("csv");
    r.records().map(|x| x.expect("record")).collect()
}

fn header(p: &Path) -> Vec<String> {
    let mut r = csv::Reader::from_path(p).expect("csv");
    r.headers().expect("header").iter().map(str::to_string).collect()
}

/// Column `name` of row `k` of a CSV file.
fn field(p: &Path, k: usize, name: &str) -> String {
    let h = header(p);
    let c = h
        .iter()
        .position(|x| x == name)
        .unwrap_or_else(|| panic!("{name}"));
    csv_records(p)[k][c].to_string()
}

/// The points of every `<polyline>` stroked in `color`.
fn polylines(svg: &str, color: plotters::style::RGBColor) -> Vec<Vec<(f64, f64)>> {
    let hex = format!("stroke=\"#{:02X}{:02X}{:02X}\"", color.0, color.1, color.2);
    let mut out = Vec::new();
    for el in svg.split("<polyline").skip(1) {
        let el = &el[..el.find("/>").expect("polyline end")];
        if !el.contains(&hex) {
            continue;
        }
        let k = el.find("points=\"").expect("points") + 8;
        let pts = el[k..k + el[k..].find('"').expect("quote")]
            .split_whitespace()
            .map(|p| {
                let (x, y) = p.split_once(',').expect("x,y");
                (x.parse().expect("x"), y.parse().expect("y"))
            })
            .collect();
        out.push(pts);
    }
    out
}

/// Left edge of the frame view's side panel in SVG user units (the drawing is at twice
/// the figure's 1750 px; the panel is its last 620 px).
const PANEL_X: f64 = 2.0 * (1750.0 - 620.0);

/// The frame of the run with the most measurements (first on ties).
fn busiest_frame(run: &Path) -> usize {
    let steps = run.join("steps.csv");
    let h = header(&steps);
    let c = h.iter().position(|x| x == "measurements").expect("measurements");
    let rows = csv_records(&steps);
    let mut best = (0usize, 0usize);
    for (k, r) in rows.iter().enumerate() {
        let m: usize = r[c].parse().expect("count");
        if m > best.1 {
            best = (k, m);
        }
    }
    best.0
}

fn frame_json(run: &Path, frame: usize, extra: &[&str]) -> Value {
    let o = vpslam()
        .arg("frame")
        .arg(run)
        .args(["--frame", &frame.to_string(), "--json", "--no-satellite"])
        .args(extra)
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("JSON")
}

#[test]
fn frame_view_shows_the_frames_numbers_decisions_and_region() {
    let data = cut(150.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("ocdjcbb");
    replay(data.path(), "ocdjcbb", &run, &[]);
    let n = busiest_frame(&run);
    let pic = out.path().join("view/f.png");
    vpslam()
        .arg("frame")
        .arg(&run)
        .args(["--frame", &n.to_string(), "--no-satellite", "--out"])
        .arg(&pic)
        .assert()
        .success();
    let png = fs::read(&pic).expect("png");
    assert!(png.starts_with(b"\x89PNG"));
    let svg = fs::read_to_string(out.path().join("view/f.svg")).expect("svg");
    let texts = svg_texts(&svg);

    // The title names the frame; the subtitle carries steps.csv's numbers of that frame.
    let steps = run.join("steps.csv");
    let num = |name: &str| field(&steps, n, name);
    assert!(
        texts
            .iter()
            .any(|t| t.contains(&format!("laser frame {n} (t = "))),
        "{texts:?}"
    );
    let sub = texts
        .iter()
        .find(|t| t.contains(" measurement") && t.contains("association"))
        .expect("subtitle");
    let parts: Vec<&str> = sub.split(" · ").collect();
    let lead = |k: usize| parts[k].split_whitespace().next().expect("number").to_string();
    assert_eq!(lead(0), num("measurements"), "{sub}");
    assert!(parts[1].contains("local feature"), "{sub}");
    assert_eq!(lead(1), num("local_features"), "{sub}");
    assert_eq!(lead(2), num("groups"), "{sub}");
    assert_eq!(lead(3), num("nodes"), "{sub}");
    let ms: f64 = parts[4]
        .trim_start_matches("association ")
        .trim_end_matches(" ms")
        .parse()
        .expect("ms");
    let rec: f64 = num("assoc_ms").parse().expect("assoc_ms");
    // Shown to 4 decimals: within half a unit of the last (and the binary slack of a tie,
    // 0.02665 shown as 0.0267).
    assert!((ms - rec).abs() <= 5e-5 + 1e-12, "{ms} vs {rec}");

    // One decision line per matched measurement (in the scene, left of the panel), each a
    // two-point segment; the region drawn as a long closed outline.
    let matched: usize = num("matched").parse().expect("matched");
    assert!(matched > 0, "frame {n} has no matched measurement");
    let lines: Vec<_> = polylines(&svg, MATCH_COLOR)
        .into_iter()
        .filter(|p| p.iter().all(|q| q.0 < PANEL_X))
        .collect();
    assert_eq!(lines.len(), matched, "{lines:?}");
    assert!(lines.iter().all(|l| l.len() == 2));
    let region: Vec<_> = polylines(&svg, REGION_COLOR)
        .into_iter()
        .filter(|p| p.iter().all(|q| q.0 < PANEL_X))
        .collect();
    assert_eq!(region.len(), 1, "one region outline");
    assert!(region[0].len() > 50);
    assert_eq!(region[0].first(), region[0].last(), "closed");
    assert!(
        texts
            .iter()
            .any(|t| t.contains("local region (Eq. 7): r + d = 40 + 5 m")),
        "{texts:?}"
    );

    // Every measurement labelled in the scene and listed with its decision in the panel,
    // as decisions.csv has it.
    let decisions = run.join("decisions.csv");
    let h = header(&decisions);
    let col = |name: &str| h.iter().position(|x| x == name).expect("column");
    let rows: Vec<csv::StringRecord> = csv_records(&decisions)
        .into_iter()
        .filter(|r| r[col("frame")] == *n.to_string())
        .collect();
    assert_eq!(rows.len().to_string(), num("measurements"));
    for r in &rows {
        let i = &r[col("measurement")];
        assert!(texts.iter().any(|t| *t == format!("m{i}")), "label m{i}");
        let line = texts
            .iter()
            .find(|t| t.starts_with(&format!("m{i} ")) && t.contains(':'))
            .unwrap_or_else(|| panic!("panel line of m{i}"));
        let decision = &r[col("decision")];
        match decision {
            "matched" => assert!(
                line.contains(&format!("matched L{}", &r[col("landmark")])),
                "{line}"
            ),
            "new" => assert!(line.contains("new"), "{line}"),
            _ => assert!(line.contains("rejected"), "{line}"),
        }
    }

    // The same frame as JSON: the decisions of decisions.csv, a reason for each, and the
    // explanation's numbers those of steps.csv.
    let j = frame_json(&run, n, &[]);
    let ex = &j["explanation"];
    assert_eq!(ex["local_features"].to_string(), num("local_features"));
    assert_eq!(ex["nodes"].to_string(), num("nodes"));
    assert_eq!(
        ex["groups"].as_array().expect("groups").len().to_string(),
        num("groups")
    );
    let ms = ex["measurements"].as_array().expect("measurements");
    assert_eq!(ms.len(), rows.len());
    for (m, r) in ms.iter().zip(&rows) {
        assert_eq!(m["decision"], r[col("decision")]);
        let reason = m["reason"].as_str().expect("reason");
        match &r[col("decision")] {
            "matched" => {
                assert_eq!(reason, "matched");
                assert_eq!(m["landmark"].to_string(), r[col("landmark")]);
                assert!(m["nis"].as_f64().is_some_and(|v| v >= 0.0));
            }
            "new" => {
                assert_eq!(reason, "new");
                let g_a = ex["augmented_threshold"].as_f64().expect("G_a");
                assert!(m["min_nis"].as_f64().is_none_or(|v| v > g_a));
            }
            _ => assert!(
                ["noise", "lost_in_joint_test", "lost_to_earlier_group"].contains(&reason),
                "{reason}"
            ),
        }
        // The smallest NIS is decisions.csv's.
        match r[col("nis")].parse::<f64>() {
            Ok(v) => assert_eq!(m["min_nis"].as_f64(), Some(v)),
            Err(_) => assert!(m["min_nis"].is_null()),
        }
    }

    // Deterministic bytes.
    let again = out.path().join("view2/f.png");
    vpslam()
        .arg("frame")
        .arg(&run)
        .args(["--frame", &n.to_string(), "--no-satellite", "--out"])
        .arg(&again)
        .assert()
        .success();
    assert_eq!(fs::read(&again).expect("png"), png);
    assert_eq!(
        fs::read_to_string(out.path().join("view2/f.svg")).expect("svg"),
        svg
    );
}

#[test]
fn frame_view_of_a_baseline_has_no_region_and_names_the_whole_map() {
    let data = cut(80.0);
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("jcbb");
    replay(data.path(), "jcbb", &run, &[]);
    let n = busiest_frame(&run);
    let pic = out.path().join("j.svg");
    vpslam()
        .arg("frame")
        .arg(&run)
        .args(["--frame", &n.to_string(), "--no-satellite", "--out"])
        .arg(&pic)
        .assert()
        .success();
    let svg = fs::read_to_string(&pic).expect("svg");
    assert!(out.path().join("j.png").is_file(), "--out F.svg writes F.png too");
    assert!(polylines(&svg, REGION_COLOR).is_empty());
    let texts = svg_texts(&svg);
    assert!(
        texts.iter().any(|t| t.contains("local features (whole map)")),
        "{texts:?}"
    );
    let j = frame_json(&run, n, &[]);
    for m in j["explanation"]["measurements"].as_array().expect("measurements") {
        let reason = m["reason"].as_str().expect("reason");
        assert!(
            ["matched", "new", "new_though_compatible"].contains(&reason),
            "{reason}"
        );
    }
}

/// Runs `vpslam` expecting exit 2 with one line on stderr containing `needle`.
fn fails_with(args: &[&std::ffi::OsStr], needle: &str) {
    let o = vpslam().args(args).output().expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: one line: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
}

#[test]
fn frame_from_a_dumped_problem_and_bad_input() {
    let data = cut(60.0);
    let out = tempfile::tempdir().expect("tempdir");
    let (a, b) = (out.path().join("a"), out.path().join("b"));
    let (pa, pb) = (out.path().join("a.jsonl"), out.path().join("b.jsonl"));
    let dump = |p: &Path| {
        [
            "--max-frames".to_string(),
            "120".into(),
            "--dump-problems".into(),
            p.display().to_string(),
        ]
    };
    let da = dump(&pa);
    let db = dump(&pb);
    replay(
        data.path(),
        "ocdjcbb",
        &a,
        &da.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    replay(
        data.path(),
        "jcbb",
        &b,
        &db.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let last = 119;

    // The dump's line gives the frame the replay rebuilds.
    let rebuilt = frame_json(&a, last, &[]);
    let dumped = frame_json(&a, last, &["--problems", pa.to_str().expect("utf-8")]);
    assert!(dumped["source"]
        .as_str()
        .expect("source")
        .contains("a.jsonl line"));
    let strip = |v: &Value| {
        let mut e = v["explanation"].clone();
        for key in ["measurements", "features"] {
            for m in e[key].as_array_mut().expect("array") {
                m["landmark"] = Value::Null;
            }
        }
        e
    };
    assert_eq!(strip(&rebuilt), strip(&dumped));

    let os = |s: &str| std::ffi::OsString::from(s);
    let pic = out.path().join("never.png");
    let frame = |run: &Path, extra: &[&str]| -> Vec<std::ffi::OsString> {
        let mut v = vec![
            os("frame"),
            run.as_os_str().to_owned(),
            os("--no-satellite"),
            os("--out"),
        ];
        v.push(pic.as_os_str().to_owned());
        v.extend(extra.iter().map(|s| os(s)));
        v
    };
    let check = |args: Vec<std::ffi::OsString>, needle: &str| {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|s| s.as_os_str()).collect();
        fails_with(&refs, needle);
        assert!(
            !pic.exists() && !out.path().join("never.svg").exists(),
            "nothing written"
        );
    };
    // Another run's problems file (same data, another method's states).
    check(
        frame(&a, &["--frame", "119", "--problems", pb.to_str().expect("utf-8")]),
        "b.jsonl",
    );
    check(
        frame(&b, &["--frame", "119", "--problems", pa.to_str().expect("utf-8")]),
        "a.jsonl",
    );
    // A shorter dump than the frame needs.
    let short = out.path().join("short.jsonl");
    let text = fs::read_to_string(&pa).expect("dump");
    fs::write(
        &short,
        text.lines()
            .take(10)
            .map(|l| format!("{l}\n"))
            .collect::<String>(),
    )
    .expect("write");
    check(
        frame(
            &a,
            &["--frame", "119", "--problems", short.to_str().expect("utf-8")],
        ),
        "short.jsonl",
    );
    check(
        frame(&a, &["--frame", "119", "--problems", "/nonexistent/p.jsonl"]),
        "p.jsonl",
    );
    // Past the last frame.
    check(frame(&a, &["--frame", "120"]), "--frame 120");
    // A bad picture name.
    let mut args = frame(&a, &["--frame", "3"]);
    args[4] = os("/tmp/x.txt");
    check(args, "--out");
    // Run folders lacking a file the view needs.
    for missing in ["decisions.csv", "config.toml", "summary.json", "steps.csv"] {
        let damaged = out.path().join(format!("without-{missing}"));
        fs::create_dir_all(&damaged).expect("mkdir");
        for e in fs::read_dir(&a).expect("ls") {
            let e = e.expect("entry");
            if e.file_name() != missing {
                fs::copy(e.path(), damaged.join(e.file_name())).expect("copy");
            }
        }
        check(frame(&damaged, &["--frame", "3"]), missing);
    }
}

/// A decoded GIF: screen size, and per frame its rectangle, delay and whether it is
/// transparent where unchanged; `canvas` is the last picture composited (RGB).
struct Gif {
    width: u16,
    height: u16,
    frames: Vec<(u16, u16, u16, u16, u16)>,
    canvas: Vec<u8>,
}

fn decode_gif(bytes: &[u8]) -> Gif {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut d = opts.read_info(bytes).expect("GIF header");
    let (w, h) = (d.width(), d.height());
    let pal = d.global_palette().expect("global palette").to_vec();
    let mut canvas = vec![255u8; w as usize * h as usize * 3];
    let mut frames = Vec::new();
    while let Some(f) = d.read_next_frame().expect("GIF frame") {
        assert!(
            f.left + f.width <= w && f.top + f.height <= h,
            "frame inside the screen"
        );
        assert_eq!(f.dispose, gif::DisposalMethod::Keep);
        for y in 0..f.height as usize {
            for x in 0..f.width as usize {
                let k = f.buffer[y * f.width as usize + x];
                if Some(k) == f.transparent {
                    continue;
                }
                let p = ((f.top as usize + y) * w as usize + f.left as usize + x) * 3;
                canvas[p..p + 3].copy_from_slice(&pal[3 * k as usize..3 * k as usize + 3]);
            }
        }
        frames.push((f.left, f.top, f.width, f.height, f.delay));
    }
    Gif {
        width: w,
        height: h,
        frames,
        canvas,
    }
}

fn count_color(rgb: &[u8], c: plotters::style::RGBColor) -> usize {
    rgb.chunks_exact(3)
        .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
        .count()
}

#[test]
fn animate_writes_the_pictures_asked_for_deterministically() {
    let data = cut(120.0);
    let out = tempfile::tempdir().expect("tempdir");
    let (a, b) = (out.path().join("ocdjcbb"), out.path().join("jcbb"));
    replay(data.path(), "ocdjcbb", &a, &[]);
    replay(data.path(), "jcbb", &b, &[]);
    let steps = a.join("steps.csv");
    let n = csv_records(&steps).len();
    let t0: f64 = field(&steps, 0, "time").parse().expect("time");
    let t1: f64 = field(&steps, n - 1, "time").parse().expect("time");
    let every = 5.0;
    let expected = ((t1 - t0) / every).floor() as usize + 1;

    let gif_path = out.path().join("one.gif");
    vpslam()
        .arg("animate")
        .arg(&a)
        .args(["--every", "5", "--fps", "20", "--no-satellite", "--out"])
        .arg(&gif_path)
        .assert()
        .success();
    let bytes = fs::read(&gif_path).expect("gif");
    let g = decode_gif(&bytes);
    assert_eq!(g.frames.len(), expected);
    assert_eq!(g.width, 800);
    assert!(g.height > 500);
    assert_eq!(
        (g.frames[0].0, g.frames[0].1, g.frames[0].2, g.frames[0].3),
        (0, 0, g.width, g.height)
    );
    assert!(g.frames.iter().all(|f| f.4 == 5), "delay 1/20 s");
    // The path (OCDJCBB's colour) and rays of matched measurements are drawn.
    let blue = vpslam::plot::style::method_color("ocdjcbb").expect("colour");
    assert!(count_color(&g.canvas, blue) > 300);
    assert!(count_color(&g.canvas, vpslam::plot::animate::MATCHED_COLOR) > 10);
    // Later pictures store only what changed.
    let later: usize = g.frames[1..].iter().map(|f| f.2 as usize * f.3 as usize).sum();
    assert!(later < (g.frames.len() - 1) * g.width as usize * g.height as usize);

    // The same bytes again.
    let again = out.path().join("again.gif");
    vpslam()
        .arg("animate")
        .arg(&a)
        .args(["--every", "5", "--fps", "20", "--no-satellite", "--out"])
        .arg(&again)
        .assert()
        .success();
    assert_eq!(fs::read(&again).expect("gif"), bytes);

    // Two runs side by side, or overlaid; a span.
    let two = out.path().join("two.gif");
    vpslam()
        .arg("animate")
        .args([&a, &b])
        .args([
            "--every",
            "10",
            "--from",
            "20",
            "--to",
            "60",
            "--no-satellite",
            "--out",
        ])
        .arg(&two)
        .assert()
        .success();
    let g2 = decode_gif(&fs::read(&two).expect("gif"));
    assert_eq!(g2.frames.len(), 5);
    assert_eq!(g2.width, 1620);
    let jcbb = vpslam::plot::style::method_color("jcbb").expect("colour");
    assert!(count_color(&g2.canvas, jcbb) > 100 && count_color(&g2.canvas, blue) > 100);
    let over = out.path().join("over.gif");
    vpslam()
        .arg("animate")
        .args([&a, &b])
        .args(["--every", "10", "--layout", "overlay", "--no-satellite", "--out"])
        .arg(&over)
        .assert()
        .success();
    assert_eq!(decode_gif(&fs::read(&over).expect("gif")).width, 800);

    // Bad input: exit 2, one line, nothing written.
    let never = out.path().join("never.gif");
    let os = |s: &str| std::ffi::OsString::from(s);
    for (extra, needle) in [
        (vec!["--every", "0"], "--every"),
        (vec!["--every=-1"], "--every"),
        (vec!["--fps", "0"], "--fps"),
        (vec!["--from", "100", "--to", "50"], "--to"),
    ] {
        let mut args = vec![
            os("animate"),
            a.as_os_str().to_owned(),
            os("--no-satellite"),
            os("--out"),
        ];
        args.push(never.as_os_str().to_owned());
        args.extend(extra.iter().map(|s| os(s)));
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|s| s.as_os_str()).collect();
        fails_with(&refs, needle);
        assert!(!never.exists());
    }
    let bad = out.path().join("x.png");
    let refs = [
        os("animate"),
        a.as_os_str().to_owned(),
        os("--out"),
        bad.as_os_str().to_owned(),
    ];
    fails_with(&refs.iter().map(|s| s.as_os_str()).collect::<Vec<_>>(), "--out");
    assert!(!bad.exists());
    let empty = out.path().join("empty");
    fs::create_dir_all(&empty).expect("mkdir");
    let refs = [
        os("animate"),
        empty.as_os_str().to_owned(),
        os("--out"),
        never.as_os_str().to_owned(),
    ];
    fails_with(
        &refs.iter().map(|s| s.as_os_str()).collect::<Vec<_>>(),
        "summary.json",
    );
    assert!(!never.exists());
    // No run at all: a usage error (exit 2).
    let o = vpslam()
        .args(["animate", "--out"])
        .arg(&never)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(2));
    assert!(!never.exists());
}

#[test]
fn views_over_the_satellite_image() {
    let sat = victoria_park_dir().join("satellite/VictoriaParkSatellite.png");
    assert!(
        sat.is_file(),
        "{} is missing: run `./data-fetch.sh --satellite --from ../shared/data/victoria-park` first",
        sat.display()
    );
    let data = cut(40.0); // a data folder without satellite/
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    replay(data.path(), "ocdjcbb", &run, &[]);
    // Without the image and without --no-satellite: drawn plain, one note on stderr.
    let plain = out.path().join("plain.png");
    let o = vpslam()
        .arg("frame")
        .arg(&run)
        .args(["--frame", "50", "--out"])
        .arg(&plain)
        .output()
        .expect("runs");
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("note: satellite image"));
    assert!(!fs::read_to_string(out.path().join("plain.svg"))
        .expect("svg")
        .contains("<image"));
    let over = out.path().join("over.png");
    vpslam()
        .arg("frame")
        .arg(&run)
        .args(["--frame", "50", "--satellite"])
        .arg(&sat)
        .arg("--out")
        .arg(&over)
        .assert()
        .success();
    let svg = fs::read_to_string(out.path().join("over.svg")).expect("svg");
    assert!(svg.contains("<image") && svg.contains("data:image/png;base64,"));
    assert!(svg_texts(&svg)
        .iter()
        .any(|t| t.contains("over the satellite image")));
    let gif_path = out.path().join("over.gif");
    vpslam()
        .arg("animate")
        .arg(&run)
        .args(["--every", "10", "--satellite"])
        .arg(&sat)
        .arg("--out")
        .arg(&gif_path)
        .assert()
        .success();
    let g = decode_gif(&fs::read(&gif_path).expect("gif"));
    let distinct: std::collections::BTreeSet<&[u8]> = g.canvas.chunks_exact(3).collect();
    assert!(distinct.len() > 100, "the image's colours: {}", distinct.len());
    // A named image that cannot be read: exit 2, nothing written.
    let never = out.path().join("never.gif");
    let refs = [
        std::ffi::OsString::from("animate"),
        run.as_os_str().to_owned(),
        "--satellite".into(),
        "/nonexistent/sat.png".into(),
        "--out".into(),
        never.as_os_str().to_owned(),
    ];
    fails_with(&refs.iter().map(|s| s.as_os_str()).collect::<Vec<_>>(), "sat.png");
    assert!(!never.exists());
}
