//! The plots of saved runs: every file is there in both formats, decodes, shows text and
//! data, keeps method colours, is deterministic, and survives degenerate runs.

use std::collections::BTreeSet;

use ab_glyph::{Font, FontRef};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::Arc;
use vpslam::eval::gps::GpsResidual;
use vpslam::eval::stats::TimeStats;

use vpslam::config::SatelliteConfig;
use vpslam::data::satellite::Satellite;
use vpslam::plot::{self, line_plot, HLine, LinePlot, PlotOptions, Series};
use vpslam::replay::io::SavedRun;
use vpslam::replay::{MapRow, StepRow, Summary, TrajectoryRow};

mod common;
use common::svg_texts;

/// Synthetic run: a loop of radius ~100 m with a wobble, `per_step` poses per laser
/// frame, landmarks around the loop, GPS near the path every 5th frame (with a gap) when
/// `gps`, association times from `assoc_ms(frame, rng)`.
fn run(
    name: &str,
    steps: usize,
    per_step: usize,
    landmarks: usize,
    gps: bool,
    drift: f64,
    assoc_ms: impl Fn(usize, &mut ChaCha8Rng) -> f64,
) -> SavedRun {
    let seed = name
        .bytes()
        .fold(steps as u64, |h, b| h.wrapping_mul(31).wrapping_add(u64::from(b)));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t0 = 1000.0;
    let dt = 0.214;
    let pos = |t: f64, drift: f64| {
        let a = t / 60.0;
        let r = 100.0 + 15.0 * (3.0 * a).sin() + drift * t;
        (r * a.cos(), 0.8 * r * a.sin())
    };
    let mut trajectory = Vec::new();
    let mut steps_v = Vec::new();
    let mut residuals = Vec::new();
    for k in 0..steps {
        for j in 0..per_step {
            let t = t0 + (k as f64 + j as f64 / per_step as f64) * dt;
            let (x, y) = pos(t - t0, drift);
            trajectory.push(TrajectoryRow {
                time: t,
                x,
                y,
                phi: 0.0,
                p_xx: 0.1,
                p_xy: 0.0,
                p_xphi: 0.0,
                p_yy: 0.1,
                p_yphi: 0.0,
                p_phiphi: 0.01,
            });
        }
        let t = t0 + k as f64 * dt;
        let a = assoc_ms(k, &mut rng);
        let map_features = (landmarks * (k + 1) / steps.max(1)).max(1);
        steps_v.push(StepRow {
            time: t,
            measurements: rng.random_range(0..12),
            map_features,
            local_features: if name == "ocdjcbb" {
                map_features.min(25)
            } else {
                map_features
            },
            groups: 1,
            matched: 3,
            new: 1,
            rejected: 0,
            assoc_ms: a,
            step_ms: a + 0.5 + rng.random::<f64>(),
            ..StepRow::default()
        });
        let in_gap = k > steps / 3 && k < steps / 2;
        if gps && k % 5 == 0 && !in_gap {
            let (ex, ey) = pos(t - t0, drift);
            let (gx, gy) = pos(t - t0, 0.0);
            let (gx, gy) = (gx + rng.random_range(-1.0..1.0), gy + rng.random_range(-1.0..1.0));
            residuals.push(GpsResidual {
                time: t,
                est_x: ex,
                est_y: ey,
                gps_x: gx,
                gps_y: gy,
                error: (ex - gx).hypot(ey - gy),
            });
        }
    }
    let map: Vec<MapRow> = (0..landmarks)
        .map(|i| {
            let a = i as f64 * 2.399;
            let r = 100.0 + rng.random_range(-25.0..25.0);
            MapRow {
                id: i as u64,
                x: r * a.cos(),
                y: 0.8 * r * a.sin(),
                sxx: rng.random_range(0.05..1.0),
                sxy: rng.random_range(-0.04..0.04),
                syy: rng.random_range(0.05..1.0),
                observed: 5,
                tentative: i % 17 == 0,
            }
        })
        .collect();
    // (Statistics of the finite times only: `TimeStats::of` is not made for NaN.)
    let am: Vec<f64> = steps_v
        .iter()
        .map(|s| s.assoc_ms)
        .filter(|v| v.is_finite())
        .collect();
    let sm: Vec<f64> = steps_v
        .iter()
        .map(|s| s.step_ms)
        .filter(|v| v.is_finite())
        .collect();
    SavedRun {
        name: name.into(),
        summary: Summary {
            assoc: name.into(),
            data_format: "detections".into(),
            scans: steps,
            odometry: steps * per_step,
            gps: residuals.len(),
            detections: 0,
            measurements_used: 0,
            landmarks,
            landmarks_removed: 0,
            matched: 0,
            new: 0,
            rejected: 0,
            gps_error_m: None,
            evaluations: Vec::new(),
            divergence: Default::default(),
            perturbation: None,
            assoc_ms: TimeStats::of(&am),
            step_ms: TimeStats::of(&sm),
            budget_ms: 214.0,
            over_budget_steps: am.iter().filter(|&&v| v > 214.0).count(),
            over_budget_steps_step: 0,
            wall_s: sm.iter().sum::<f64>() / 1e3,
            version: "test".into(),
            ..Summary::default()
        },
        steps: steps_v,
        trajectory,
        map,
        gps: residuals,
    }
}

/// Three methods with the paper's shape: OCDJCBB fast and flat (some zero times), JCBB
/// and SCNN growing past the budget.
fn three_runs(steps: usize, per_step: usize, landmarks: usize) -> Vec<SavedRun> {
    let n = steps as f64;
    vec![
        run("ocdjcbb", steps, per_step, landmarks, true, 0.0005, |k, r| {
            if k % 50 == 0 {
                0.0
            } else {
                0.2 + r.random::<f64>() * 0.6
            }
        }),
        run("jcbb", steps, per_step, landmarks, true, 0.002, move |k, r| {
            1.0 + 400.0 * (k as f64 / n).powi(2) * (0.5 + r.random::<f64>())
        }),
        run("scnn", steps, per_step, landmarks, true, 0.004, move |k, r| {
            0.5 + 250.0 * (k as f64 / n).powi(2) * (0.5 + r.random::<f64>())
        }),
    ]
}

struct Png {
    w: u32,
    h: u32,
    rgb: Vec<u8>,
}

fn decode(bytes: &[u8]) -> Png {
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "PNG magic");
    let mut reader = png::Decoder::new(bytes).read_info().expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    Png {
        w: info.width,
        h: info.height,
        rgb: buf,
    }
}

impl Png {
    /// Pixels in the rectangle (fractions of the image) darker than light grey.
    fn dark_pixels(&self, x0: f64, x1: f64, y0: f64, y1: f64) -> usize {
        let (xa, xb) = ((x0 * self.w as f64) as usize, (x1 * self.w as f64) as usize);
        let (ya, yb) = ((y0 * self.h as f64) as usize, (y1 * self.h as f64) as usize);
        let mut n = 0;
        for y in ya..yb {
            for x in xa..xb {
                let p = (y * self.w as usize + x) * 3;
                let l =
                    (u32::from(self.rgb[p]) + u32::from(self.rgb[p + 1]) + u32::from(self.rgb[p + 2])) / 3;
                n += (l < 160) as usize;
            }
        }
        n
    }
    /// Pixels that are neither white nor grey (some colour).
    fn coloured_pixels(&self) -> usize {
        self.rgb
            .chunks(3)
            .filter(|p| {
                let (mx, mn) = (
                    p.iter().max().copied().unwrap_or(0),
                    p.iter().min().copied().unwrap_or(0),
                );
                mx - mn > 60
            })
            .count()
    }
}

/// `width="…" height="…"` of the SVG root element.
fn svg_size(svg: &str) -> (u32, u32) {
    let head = &svg[..svg.find('>').expect("svg tag")];
    let attr = |name: &str| -> u32 {
        let k = head.find(&format!(" {name}=\"")).expect("attribute") + name.len() + 3;
        head[k..k + head[k..].find('"').expect("quote")]
            .parse()
            .expect("number")
    };
    (attr("width"), attr("height"))
}

fn expected_names(stems: &[&str]) -> BTreeSet<String> {
    let mut plots: Vec<String> = stems.iter().map(|s| format!("map_{s}")).collect();
    for p in ["map_all", "assoc_time", "run_time", "gps_error", "map_size"] {
        plots.push(p.into());
    }
    plots
        .iter()
        .flat_map(|p| [format!("{p}.png"), format!("{p}.svg")])
        .collect()
}

fn get<'a>(files: &'a [(String, Vec<u8>)], name: &str) -> &'a [u8] {
    &files
        .iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("{name} missing"))
        .1
}

/// With `VPSLAM_PLOT_DIR=dir`, keeps the plots there (as `<prefix><name>`) to look at.
fn keep(files: &[(String, Vec<u8>)], prefix: &str) {
    if let Some(dir) = std::env::var_os("VPSLAM_PLOT_DIR") {
        for (name, bytes) in files {
            std::fs::write(std::path::Path::new(&dir).join(format!("{prefix}{name}")), bytes).expect("write");
        }
    }
}

#[test]
fn every_plot_in_both_formats_with_text_and_data() {
    let runs = three_runs(600, 10, 80);
    let files = plot::all(&runs, 214.0).expect("plots");
    let names: BTreeSet<String> = files.iter().map(|f| f.0.clone()).collect();
    assert_eq!(names, expected_names(&["ocdjcbb", "jcbb", "scnn"]));
    assert_eq!(names.len(), files.len(), "no duplicate names");

    for (name, bytes) in &files {
        if let Some(stem) = name.strip_suffix(".png") {
            let img = decode(bytes);
            assert!(img.w >= 800 && img.h >= 600, "{name}: {}×{}", img.w, img.h);
            // Same figure size in both formats.
            let svg = std::str::from_utf8(get(&files, &format!("{stem}.svg"))).expect("UTF-8");
            assert_eq!(svg_size(svg), (img.w, img.h), "{name}");
            // Text in the title band (top 45 px, centre half), drawn with the embedded font.
            let title_band = 45.0 / img.h as f64;
            assert!(
                img.dark_pixels(0.25, 0.75, 0.0, title_band) > 200,
                "{name}: no title text"
            );
            // Data in the plotting area (some colour: methods are coloured).
            assert!(img.coloured_pixels() > 2000, "{name}: no coloured data");
            // Axis tick labels left of the plotting area.
            assert!(
                img.dark_pixels(0.0, 0.07, 0.1, 0.9) > 100,
                "{name}: no y tick labels"
            );
        } else {
            let svg = std::str::from_utf8(bytes).expect("UTF-8 SVG");
            assert!(svg.starts_with("<svg"), "{name}");
            assert!(svg.trim_end().ends_with("</svg>"), "{name}");
            assert_eq!(svg.matches("<text").count(), svg.matches("</text>").count());
        }
    }

    // Method names in the legends (and category labels) of the comparison plots.
    for p in ["map_all", "assoc_time", "run_time", "gps_error", "map_size"] {
        let svg = std::str::from_utf8(get(&files, &format!("{p}.svg"))).expect("UTF-8");
        let texts = svg_texts(svg).join("\n");
        for m in ["OCDJCBB", "JCBB", "SCNN"] {
            assert!(texts.contains(m), "{p}: {m} not in the text");
        }
    }
    let svg = String::from_utf8(get(&files, "map_jcbb.svg").to_vec()).expect("UTF-8");
    assert!(svg_texts(&svg).iter().any(|t| t.contains("JCBB path")));
    assert!(svg_texts(&svg).iter().any(|t| t.contains("GPS")));
    assert!(svg_texts(&svg)
        .iter()
        .any(|t| t.contains("95% covariance ellipses")));
}

#[test]
fn methods_keep_their_colour_in_every_plot() {
    let runs = three_runs(200, 5, 30);
    let files = plot::all(&runs, 214.0).expect("plots");
    // Okabe–Ito: OCDJCBB blue, JCBB vermilion, SCNN green.
    for p in ["map_all", "assoc_time", "gps_error", "map_size", "run_time"] {
        let svg = std::str::from_utf8(get(&files, &format!("{p}.svg"))).expect("UTF-8");
        for c in ["#0072B2", "#D55E00", "#009E73"] {
            assert!(svg.contains(c), "{p}: colour {c} missing");
        }
    }
    // Swapping the runs' order does not change anyone's colour.
    let mut rev = runs.clone();
    rev.reverse();
    let files = plot::all(&rev, 214.0).expect("plots");
    let svg = std::str::from_utf8(get(&files, "map_ocdjcbb.svg")).expect("UTF-8");
    assert!(svg.contains("#0072B2"));
}

#[test]
fn same_input_same_bytes() {
    let runs = three_runs(150, 4, 20);
    let a = plot::all(&runs, 214.0).expect("plots");
    let b = plot::all(&runs, 214.0).expect("plots");
    assert_eq!(a, b);
    // The figures are drawn in parallel: one thread gives the same files in the same order.
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool")
        .install(|| plot::all(&runs, 214.0).expect("plots"));
    assert_eq!(a, one);
}

#[test]
fn the_budget_line_and_the_log_floor_are_labelled() {
    let runs = three_runs(150, 2, 20);
    let files = plot::all(&runs, 214.0).expect("plots");
    let texts = svg_texts(std::str::from_utf8(get(&files, "assoc_time.svg")).expect("UTF-8"));
    assert!(texts.iter().any(|t| t == "214 ms budget"), "{texts:?}");
    // OCDJCBB has zero times: the axis says where they are drawn.
    assert!(texts
        .iter()
        .any(|t| t.contains("ms, log scale") && t.contains("< 0.001 drawn at 0.001")));
    // A different budget is drawn with its own label.
    let files = plot::all(&runs, 100.0).expect("plots");
    let texts = svg_texts(std::str::from_utf8(get(&files, "assoc_time.svg")).expect("UTF-8"));
    assert!(texts.iter().any(|t| t == "100 ms budget"));
    // Over-budget counts in the legend: JCBB's times reach ~600 ms at the end.
    let jcbb = texts
        .iter()
        .find(|t| t.starts_with("JCBB:"))
        .expect("JCBB legend");
    let over = runs[1].steps.iter().filter(|s| s.assoc_ms > 100.0).count();
    assert!(over > 0);
    assert!(jcbb.contains(&format!("{over} of 150 over budget")), "{jcbb}");
}

#[test]
fn degenerate_runs_do_not_break_the_plots() {
    assert!(plot::all(&[], 214.0).expect("no runs").is_empty());

    let no_gps = run("icnn", 50, 3, 10, false, 0.0, |_, _| 0.1);
    let one_step = run("scnn", 1, 1, 1, true, 0.0, |_, _| 0.0);
    let mut empty = run("jcbb", 0, 1, 0, false, 0.0, |_, _| 0.0);
    empty.trajectory.clear();
    let mut odd = run("my method/2", 20, 2, 5, true, 0.0, |_, _| f64::NAN);
    odd.map[0].sxx = -1.0; // not a covariance: no ellipse, still a landmark
    odd.trajectory[3].x = f64::NAN;
    let runs = vec![no_gps, one_step, empty, odd];
    let files = plot::all(&runs, 214.0).expect("plots of degenerate runs");
    keep(&files, "degenerate_");
    let names: BTreeSet<String> = files.iter().map(|f| f.0.clone()).collect();
    assert_eq!(names, expected_names(&["icnn", "scnn", "jcbb", "my_method_2"]));
    for (name, bytes) in &files {
        if name.ends_with(".png") {
            let img = decode(bytes);
            assert!(
                img.dark_pixels(0.25, 0.75, 0.0, 45.0 / img.h as f64) > 100,
                "{name}"
            );
        }
    }
    let texts = svg_texts(std::str::from_utf8(get(&files, "gps_error.svg")).expect("UTF-8"));
    assert!(texts.iter().any(|t| t == "ICNN: no GPS evaluation"), "{texts:?}");

    // A single run, with no GPS at all.
    let files = plot::all(&runs[..1], 214.0).expect("plots");
    assert_eq!(files.len(), expected_names(&["icnn"]).len());
}

#[test]
fn repeated_methods_get_their_own_files_and_labels() {
    let runs = vec![
        run("jcbb", 30, 2, 5, true, 0.0, |_, _| 1.0),
        run("jcbb", 30, 2, 5, true, 0.01, |_, _| 2.0),
    ];
    let files = plot::all(&runs, 214.0).expect("plots");
    let names: BTreeSet<String> = files.iter().map(|f| f.0.clone()).collect();
    assert_eq!(names, expected_names(&["jcbb", "jcbb_2"]));
    let texts = svg_texts(std::str::from_utf8(get(&files, "map_all.svg")).expect("UTF-8"));
    assert!(texts.iter().any(|t| t.starts_with("JCBB (2) path")), "{texts:?}");
}

#[test]
fn full_size_runs_are_thinned() {
    // Victoria Park scale: ~7 000 frames, ~70 000 poses, ~1 000 landmarks per run.
    let runs = three_runs(7000, 10, 1000);
    let files = plot::all(&runs, 214.0).expect("plots");
    keep(&files, "");
    for (name, bytes) in &files {
        if name.ends_with(".svg") {
            assert!(bytes.len() < 3_000_000, "{name}: {} bytes", bytes.len());
            let svg = std::str::from_utf8(bytes).expect("UTF-8");
            // No polyline carries anything near the 70 000 poses.
            for line in svg.split("<polyline").skip(1) {
                let pts = &line[line.find("points=\"").expect("points") + 8..];
                let n = pts[..pts.find('"').expect("end")].split(' ').count();
                assert!(n < 12_000, "{name}: a polyline of {n} points");
            }
        }
    }
}

#[test]
fn every_character_of_every_label_is_in_the_embedded_font() {
    let font = FontRef::try_from_slice(plot::font::FONT_BYTES).expect("font parses");
    let runs = three_runs(100, 2, 10);
    let files = plot::all(&runs, 214.0).expect("plots");
    let mut chars = BTreeSet::new();
    for (name, bytes) in &files {
        if name.ends_with(".svg") {
            for t in svg_texts(std::str::from_utf8(bytes).expect("UTF-8")) {
                chars.extend(t.chars());
            }
        }
    }
    assert!(chars.len() > 30);
    let missing: Vec<char> = chars
        .into_iter()
        .filter(|&c| c != ' ' && font.glyph_id(c).0 == 0)
        .collect();
    assert!(missing.is_empty(), "no glyph for {missing:?}");
}

#[test]
fn line_plot_with_a_log_axis() {
    let mut spec = LinePlot::new("Log axis", "step", "time (ms)");
    spec.log_y = true;
    spec.series.push(Series::line(
        "growing",
        (0..=40)
            .map(|k| (k as f64, 10f64.powf(k as f64 / 10.0 - 2.0)))
            .collect(),
        plot::palette::BLUE,
    ));
    spec.hlines.push(HLine {
        y: 5.0,
        label: "5 ms".into(),
        color: plot::palette::BLACK,
    });
    let fig = line_plot(&spec).expect("renders");
    let texts = svg_texts(&fig.svg);
    // Data from 0.01 to 100: one tick per decade, labelled as plain numbers.
    for t in ["0.01", "0.1", "1", "10", "100"] {
        assert!(texts.iter().any(|x| x == t), "tick {t} missing: {texts:?}");
    }
    // Nothing below the floor: the label does not mention clamping.
    assert!(texts.iter().any(|x| x == "time (ms)"));
    assert!(texts.iter().any(|x| x == "growing") && texts.iter().any(|x| x == "5 ms"));
    let img = decode(&fig.png);
    assert_eq!((img.w, img.h), spec.size);

    // The title is what puts ink in the title band.
    let mut untitled = spec.clone();
    untitled.title.clear();
    let img0 = decode(&line_plot(&untitled).expect("renders").png);
    let band = 40.0 / img.h as f64;
    assert!(img.dark_pixels(0.3, 0.7, 0.0, band) > 100);
    assert_eq!(img0.dark_pixels(0.3, 0.7, 0.0, band), 0);
}

#[test]
fn bar_plots_label_values_and_totals() {
    use plot::{bar_plot, BarLayout, BarPlot, BarStack};
    // The paper's Table IV as grouped bars: every value is written on its bar.
    let mut g = BarPlot::new("Association performance", "", "rate");
    g.categories = vec![
        ("OCDJCBB".into(), plot::palette::BLUE),
        ("JCBB".into(), plot::palette::VERMILION),
    ];
    g.layout = BarLayout::Grouped;
    g.value_decimals = Some(4);
    for (name, v, tint) in [("TPR", [0.9678, 0.9653], 0.0), ("FNR", [0.0037, 0.0113], 0.6)] {
        g.stacks.push(BarStack {
            name: name.into(),
            values: v.to_vec(),
            tint,
        });
    }
    let fig = bar_plot(&g).expect("renders");
    keep(&[("bars_grouped.png".to_string(), fig.png.clone())], "");
    let texts = svg_texts(&fig.svg);
    for t in [
        "0.9678", "0.9653", "0.0037", "0.0113", "OCDJCBB", "JCBB", "TPR", "FNR",
    ] {
        assert!(texts.iter().any(|x| x == t), "{t} missing: {texts:?}");
    }
    // Stacked: the parts inside (when tall enough) and the total on top; a negative
    // part counts as zero.
    let mut s = BarPlot::new("Run time", "", "time (s)");
    s.categories = vec![
        ("A".into(), plot::palette::BLUE),
        ("B".into(), plot::palette::GREEN),
    ];
    s.value_unit = " s".into();
    s.stacks.push(BarStack {
        name: "association".into(),
        values: vec![32.016, 259.289],
        tint: 0.0,
    });
    s.stacks.push(BarStack {
        name: "rest".into(),
        values: vec![30.646, -1.0],
        tint: 0.6,
    });
    let texts = svg_texts(&bar_plot(&s).expect("renders").svg);
    for t in ["62.66 s", "259.29 s", "32.02 s", "30.65 s"] {
        assert!(texts.iter().any(|x| x == t), "{t} missing: {texts:?}");
    }
    assert!(!texts.iter().any(|x| x.starts_with('-')), "{texts:?}");
}

/// A 200×160 test image of magenta and yellow stripes (colours no plot uses), over
/// x ∈ [−150, 50] m, y ∈ [−100, 60] m, turned as the real one is.
fn striped_satellite(fade: f64) -> Arc<Satellite> {
    let (w, h) = (200u32, 160u32);
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for _ in 0..h {
        for i in 0..w {
            rgba.extend_from_slice(if (i / 10) % 2 == 0 {
                &[255, 0, 255, 255]
            } else {
                &[255, 255, 0, 255]
            });
        }
    }
    let mut bytes = Vec::new();
    {
        let mut e = png::Encoder::new(&mut bytes, w, h);
        e.set_color(png::ColorType::Rgba);
        e.set_depth(png::BitDepth::Eight);
        e.write_header().unwrap().write_image_data(&rgba).unwrap();
    }
    let cfg = SatelliteConfig {
        pixels: [w, h],
        extent: [-150.0, 50.0, -100.0, 60.0],
        fade,
        ..SatelliteConfig::default()
    };
    Arc::new(Satellite::from_png(Path::new("stripes.png"), bytes, &cfg).expect("test image"))
}

impl Png {
    /// Pixels within `tol` of `c` on every channel.
    fn near(&self, c: [u8; 3], tol: u8) -> usize {
        self.near_in(c, tol, 0.0, 1.0, 0.0, 1.0)
    }
    /// [`Png::near`] in a rectangle (fractions of the image).
    fn near_in(&self, c: [u8; 3], tol: u8, x0: f64, x1: f64, y0: f64, y1: f64) -> usize {
        let (xa, xb) = ((x0 * self.w as f64) as usize, (x1 * self.w as f64) as usize);
        let (ya, yb) = ((y0 * self.h as f64) as usize, (y1 * self.h as f64) as usize);
        let mut n = 0;
        for y in ya..yb {
            for x in xa..xb {
                let p = &self.rgb[(y * self.w as usize + x) * 3..][..3];
                n += (0..3).all(|k| p[k].abs_diff(c[k]) <= tol) as usize;
            }
        }
        n
    }
    fn mean_level(&self) -> f64 {
        self.rgb.iter().map(|&v| f64::from(v)).sum::<f64>() / self.rgb.len() as f64
    }
}

#[test]
fn maps_are_drawn_over_the_satellite_image() {
    let runs = three_runs(300, 4, 60);
    let plain = plot::all(&runs, 214.0).expect("plots");
    let opts = PlotOptions {
        satellite: Some(striped_satellite(0.4)),
        ..PlotOptions::default()
    };
    let over = plot::all_with(&runs, &opts).expect("plots");
    keep(&over, "satellite_");
    let names = |f: &[(String, Vec<u8>)]| f.iter().map(|x| x.0.clone()).collect::<BTreeSet<_>>();
    assert_eq!(names(&over), names(&plain));
    // Magenta faded 40 % towards white.
    let magenta = [255, 102, 255];
    for (name, bytes) in &over {
        let before = get(&plain, name);
        let is_map = name.starts_with("map_") && !name.starts_with("map_size");
        if !is_map {
            assert!(bytes.as_slice() == before, "{name}: only the maps change");
            continue;
        }
        assert!(bytes.as_slice() != before, "{name}");
        if name.ends_with(".png") {
            let (img, img0) = (decode(bytes), decode(before));
            // The image shows where it lies (the maps of one method span all landmarks,
            // most of the image; map_all only the short path, a corner of it), not elsewhere.
            let n = img.near(magenta, 6);
            let least = if name == "map_all.png" { 50 } else { 10 };
            assert!(n > (img.w * img.h / least) as usize, "{name}: {n} image pixels");
            assert_eq!(img0.near(magenta, 6), 0, "{name}");
            // The extent ends at x = 50 m, left of the data's right end (about 115 m).
            assert_eq!(
                img.near_in(magenta, 6, 0.85, 1.0, 0.0, 1.0),
                0,
                "{name}: image right of its extent"
            );
            // The methods' colours stay in the drawing: each map's path colour (on map_all
            // SCNN's, drawn last over the others).
            let c = match name.as_str() {
                "map_ocdjcbb.png" => [0x00, 0x72, 0xB2],
                "map_jcbb.png" => [0xD5, 0x5E, 0x00],
                _ => [0x00, 0x9E, 0x73],
            };
            let (a, b) = (img.near(c, 8), img0.near(c, 8));
            assert!(a > 50 && a * 2 > b, "{name}: path colour {a} vs plain {b}");
        } else {
            let svg = std::str::from_utf8(bytes).expect("UTF-8");
            // One embedded image: the PNG file itself, under every line of the plot.
            assert_eq!(svg.matches("<image").count(), 1, "{name}");
            let k = svg.find("<image").expect("image");
            assert!(
                svg.find("<polyline").is_none_or(|p| k < p),
                "{name}: image over the data"
            );
            let href = &svg[svg.find("base64,").expect("data URI") + 7..];
            let b64 = &href[..href.find('"').expect("end")];
            use base64::Engine;
            let png = base64::engine::general_purpose::STANDARD
                .decode(b64)
                .expect("base64");
            assert!(png.starts_with(b"\x89PNG"), "{name}");
            assert!(
                svg_texts(svg)
                    .iter()
                    .any(|t| t.contains("over the satellite image")),
                "{name}"
            );
            assert_eq!(
                std::str::from_utf8(before)
                    .expect("UTF-8")
                    .matches("<image")
                    .count(),
                0
            );
        }
    }
    // Deterministic, and the fade lightens the picture.
    assert!(plot::all_with(&runs, &opts).expect("plots") == over);
    let level = |fade: f64| {
        let o = PlotOptions {
            satellite: Some(striped_satellite(fade)),
            ..PlotOptions::default()
        };
        decode(get(
            &plot::all_with(&runs[..1], &o).expect("plots"),
            "map_ocdjcbb.png",
        ))
        .mean_level()
    };
    let (a, b, c) = (level(0.0), level(0.4), level(0.8));
    assert!(a < b && b < c, "{a} {b} {c}");
}
