//! The plots of saved runs (Victoria Park): the paper's Figs. 10–12 and the GPS-error and
//! map-size curves, each built from the chart blocks.

use std::collections::BTreeMap;
use std::sync::Arc;

use plotters::style::RGBColor;

use super::bar::{BarPlot, BarStack};
use super::chart::{fmt_tick, HLine, Legend, LinePlot, Mark, Series, Stacked, XyPlot};
use super::style::{self, display_name, method_color, palette, tint, EXTRA_COLORS};
use crate::data::satellite::Satellite;
use crate::eval::stats::sig3;
use crate::replay::io::SavedRun;
use crate::replay::{MapRow, StepRow};

/// Options of the run plots.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotOptions {
    /// Time budget per laser frame drawn on the timing plot (ms). Default 214 ms, the
    /// Victoria Park laser period.
    pub budget_ms: f64,
    /// Draw the landmarks' 95 % covariance ellipses when a map has at most this many
    /// landmarks (default 3000: Victoria Park maps have a few hundred to ~1000; beyond
    /// that the ellipses are unreadable and the SVG heavy).
    pub max_ellipses: usize,
    /// Floor of the log time axis (ms): shorter association times, zero included, are
    /// drawn at it (default 1e-3 ms = 1 µs, below the clock's useful resolution).
    pub assoc_floor_ms: f64,
    /// The georeferenced satellite image drawn under `map_<method>` and `map_all`
    /// (default none: plain maps).
    pub satellite: Option<Arc<Satellite>>,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            budget_ms: 214.0,
            max_ellipses: 3000,
            assoc_floor_ms: 1e-3,
            satellite: None,
        }
    }
}

/// How a run is shown: legend label, colour, file-name stem.
#[derive(Clone, Debug, PartialEq)]
pub struct RunStyle {
    /// Legend label: the paper's spelling of the method ("OCDJCBB").
    pub label: String,
    pub color: RGBColor,
    /// File-name part of the run's own plots (`map_<stem>`): ASCII letters, digits,
    /// `-` and `_`.
    pub stem: String,
}

/// Labels, colours and file stems of the runs. A known method keeps its fixed colour in
/// every plot; other names, and repeats of a name, get the next colour of
/// [`EXTRA_COLORS`], a numbered label ("JCBB (2)") and a numbered stem (`jcbb_2`).
pub fn run_styles(runs: &[SavedRun]) -> Vec<RunStyle> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut extra = 0usize;
    runs.iter()
        .map(|r| {
            let n = seen.entry(r.name.to_ascii_lowercase()).or_insert(0);
            *n += 1;
            let color = match (method_color(&r.name), *n) {
                (Some(c), 1) => c,
                _ => {
                    let c = EXTRA_COLORS[extra % EXTRA_COLORS.len()];
                    extra += 1;
                    c
                }
            };
            let stem: String = r
                .name
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                        c.to_ascii_lowercase()
                    } else {
                        '_'
                    }
                })
                .collect();
            let stem = if stem.is_empty() { "run".to_string() } else { stem };
            let label = if r.name.is_empty() {
                "run".to_string()
            } else {
                display_name(&r.name)
            };
            if *n == 1 {
                RunStyle { label, color, stem }
            } else {
                RunStyle {
                    label: format!("{label} ({n})"),
                    color,
                    stem: format!("{stem}_{n}"),
                }
            }
        })
        .collect()
}

/// Probability mass inside the drawn covariance ellipses.
pub const ELLIPSE_P: f64 = 0.95;

/// Points of the `p`-probability ellipse of N((x, y), [[sxx, sxy], [sxy, syy]]): the
/// curve dᵀ Σ⁻¹ d = k² with k² = −2 ln(1 − p), the χ² quantile with 2 degrees of freedom.
/// `None` when Σ is not positive semi-definite or not finite.
pub fn covariance_ellipse(
    x: f64,
    y: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
    p: f64,
    n: usize,
) -> Option<Vec<(f64, f64)>> {
    if ![x, y, sxx, sxy, syy].iter().all(|v| v.is_finite()) || !(0.0..1.0).contains(&p) {
        return None;
    }
    let mean = (sxx + syy) / 2.0;
    let d = ((sxx - syy) / 2.0).hypot(sxy);
    let (l1, l2) = (mean + d, mean - d);
    if l1 <= 0.0 || l2 < -1e-9 * l1 {
        return None;
    }
    let k2 = -2.0 * (1.0 - p).ln();
    let (a, b) = ((k2 * l1).sqrt(), (k2 * l2.max(0.0)).sqrt());
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (s, c) = theta.sin_cos();
    let n = n.max(8);
    Some(
        (0..=n)
            .map(|k| {
                let t = k as f64 / n as f64 * std::f64::consts::TAU;
                let (u, v) = (a * t.cos(), b * t.sin());
                (x + c * u - s * v, y + s * u + c * v)
            })
            .collect(),
    )
}

/// The earliest time of all runs (s), the origin of the time axes.
fn time_origin(runs: &[SavedRun]) -> f64 {
    runs.iter()
        .flat_map(|r| {
            [
                r.steps.first().map(|s| s.time),
                r.trajectory.first().map(|t| t.time),
                r.gps.first().map(|g| g.time),
            ]
        })
        .flatten()
        .filter(|t| t.is_finite())
        .fold(f64::INFINITY, f64::min)
}

fn gps_stats(run: &SavedRun) -> Option<(f64, f64)> {
    if run.gps.is_empty() {
        return None;
    }
    let n = run.gps.len() as f64;
    let rmse = (run.gps.iter().map(|g| g.error * g.error).sum::<f64>() / n).sqrt();
    let max = run.gps.iter().map(|g| g.error).fold(0.0, f64::max);
    Some((rmse, max))
}

fn path_label(run: &SavedRun, st: &RunStyle) -> String {
    if run.trajectory.is_empty() {
        return format!("{} path (no poses)", st.label);
    }
    match gps_stats(run) {
        Some((rmse, _)) => format!("{} path (GPS RMSE {} m)", st.label, sig3(rmse)),
        None => format!("{} path", st.label),
    }
}

fn path(run: &SavedRun) -> Vec<(f64, f64)> {
    run.trajectory.iter().map(|t| (t.x, t.y)).collect()
}

fn gps_points(run: &SavedRun) -> Vec<(f64, f64)> {
    run.gps.iter().map(|g| (g.gps_x, g.gps_y)).collect()
}

const GPS_COLOR: RGBColor = RGBColor(40, 40, 40);

/// The title's note when the map is drawn over the satellite image.
fn over_image(opts: &PlotOptions) -> &'static str {
    if opts.satellite.is_some() {
        " over the satellite image"
    } else {
        ""
    }
}

/// Fig. 10 for one run: estimated laser path, landmarks (with 95 % covariance ellipses
/// when there are at most `opts.max_ellipses`) and the aligned GPS fixes.
pub fn map_plot(run: &SavedRun, st: &RunStyle, opts: &PlotOptions) -> XyPlot {
    let mut p = XyPlot::new(
        format!(
            "{}: estimated path, landmarks and GPS{}",
            st.label,
            over_image(opts)
        ),
        "x (m)",
        "y (m)",
    );
    p.backdrop = opts.satellite.clone();
    if run.map.len() <= opts.max_ellipses {
        let mut pts = Vec::new();
        for m in &run.map {
            if let Some(e) = covariance_ellipse(m.x, m.y, m.sxx, m.sxy, m.syy, ELLIPSE_P, 48) {
                pts.extend(e);
                pts.push((f64::NAN, f64::NAN));
            }
        }
        if !pts.is_empty() {
            p.series.push(
                Series::line("95% covariance ellipses", pts, tint(st.color, 0.45))
                    .with_mark(Mark::Line { width: 1.0 }),
            );
        }
    }
    if !run.gps.is_empty() {
        p.series.push(
            Series::line("GPS fixes (aligned)", gps_points(run), GPS_COLOR)
                .with_mark(Mark::Rings { radius: 2.5 }),
        );
    }
    p.series
        .push(Series::line(path_label(run, st), path(run), st.color).with_mark(Mark::Line { width: 1.6 }));
    let (tentative, confirmed): (Vec<&MapRow>, Vec<&MapRow>) = run.map.iter().partition(|m| m.tentative);
    if !confirmed.is_empty() || tentative.is_empty() {
        p.series.push(
            Series::line(
                format!("landmarks ({})", confirmed.len()),
                confirmed.iter().map(|m| (m.x, m.y)).collect(),
                style::shade(st.color, 0.5),
            )
            .with_mark(Mark::Crosses { size: 3.5 }),
        );
    }
    if !tentative.is_empty() {
        p.series.push(
            Series::line(
                format!("tentative landmarks ({})", tentative.len()),
                tentative.iter().map(|m| (m.x, m.y)).collect(),
                palette::GREY,
            )
            .with_mark(Mark::Rings { radius: 3.0 }),
        );
    }
    p
}

/// Fig. 10, all methods: every run's path over the GPS fixes (aligned into the frame of
/// the first run that has them; all runs start from the same pose, so their frames
/// agree up to their drift).
pub fn map_all_plot(runs: &[SavedRun], styles: &[RunStyle], opts: &PlotOptions) -> XyPlot {
    let mut p = XyPlot::new(
        format!("Estimated paths of all methods and GPS{}", over_image(opts)),
        "x (m)",
        "y (m)",
    );
    p.backdrop = opts.satellite.clone();
    if let Some((r, s)) = runs.iter().zip(styles).find(|(r, _)| !r.gps.is_empty()) {
        let name = if runs.len() > 1 {
            format!("GPS fixes (aligned to {})", s.label)
        } else {
            "GPS fixes (aligned)".to_string()
        };
        p.series
            .push(Series::line(name, gps_points(r), GPS_COLOR).with_mark(Mark::Rings { radius: 2.5 }));
    }
    for (r, s) in runs.iter().zip(styles) {
        p.series
            .push(Series::line(path_label(r, s), path(r), s.color).with_mark(Mark::Line { width: 1.6 }));
    }
    p
}

/// Fig. 12: association time of every laser frame on a log axis, with the budget.
pub fn assoc_time_plot(runs: &[SavedRun], styles: &[RunStyle], opts: &PlotOptions) -> LinePlot {
    let mut p = LinePlot::new(
        "Association time per laser frame",
        "laser frame",
        "association wall time (ms, log scale)",
    );
    p.log_y = true;
    p.y_floor = opts.assoc_floor_ms;
    for (r, s) in runs.iter().zip(styles) {
        let t: Vec<f64> = r.steps.iter().map(|s| s.assoc_ms).collect();
        let ok: Vec<f64> = t.iter().copied().filter(|v| v.is_finite()).collect();
        let over = ok.iter().filter(|&&v| v > opts.budget_ms).count();
        let name = if ok.is_empty() {
            format!("{}: no timed frames", s.label)
        } else {
            let mean = ok.iter().sum::<f64>() / ok.len() as f64;
            let max = ok.iter().copied().fold(0.0, f64::max);
            let bad = t.len() - ok.len();
            // The line is wall time; the CPU maximum beside it tells the machine's share.
            let cpu = r
                .steps
                .iter()
                .filter_map(|s| s.assoc_cpu_ms)
                .filter(|v| v.is_finite())
                .reduce(f64::max)
                .map_or_else(String::new, |c| format!(" (CPU {})", sig3(c)));
            format!(
                "{}: mean {} ms, max {} ms wall{cpu}, {over} of {} over budget{}",
                s.label,
                sig3(mean),
                sig3(max),
                t.len(),
                if bad > 0 {
                    format!(" ({bad} not timed)")
                } else {
                    String::new()
                }
            )
        };
        let pts = t.iter().enumerate().map(|(k, &v)| (k as f64, v)).collect();
        p.series
            .push(Series::line(name, pts, s.color).with_mark(Mark::Line { width: 1.0 }));
    }
    if opts.budget_ms.is_finite() && opts.budget_ms > 0.0 {
        p.hlines.push(HLine {
            y: opts.budget_ms,
            label: format!("{} ms budget", fmt_tick(&opts.budget_ms)),
            color: palette::BLACK,
        });
    }
    p
}

/// Fig. 11: total time of each run, split into association and the rest of the step
/// (prediction since the previous frame, update, landmark initialisation and management),
/// both summed over the laser frames.
pub fn run_time_plot(runs: &[SavedRun], styles: &[RunStyle]) -> BarPlot {
    let mut p = BarPlot::new(
        "Run time: association and the rest of SLAM",
        "",
        "time summed over all laser frames (s)",
    );
    let mut assoc = Vec::new();
    let mut rest = Vec::new();
    for (r, s) in runs.iter().zip(styles) {
        let a: f64 = r.steps.iter().map(|s| s.assoc_ms).sum::<f64>() / 1e3;
        let t: f64 = r.steps.iter().map(|s| s.step_ms).sum::<f64>() / 1e3;
        p.categories.push((s.label.clone(), s.color));
        assoc.push(a);
        rest.push((t - a).max(0.0));
    }
    let top = assoc.iter().zip(&rest).map(|(a, b)| a + b).fold(0.0, f64::max);
    p.value_decimals = Some(if top >= 100.0 {
        1
    } else if top >= 1.0 {
        2
    } else {
        3
    });
    p.value_unit = " s".into();
    p.stacks.push(BarStack {
        name: "data association".into(),
        values: assoc,
        tint: 0.0,
    });
    p.stacks.push(BarStack {
        name: "rest of SLAM (prediction, update, map management)".into(),
        values: rest,
        tint: 0.6,
    });
    p
}

/// Fig. 8 analogue: distance between the estimate and the aligned GPS fix over time.
/// Lines break where GPS was missing for longer than ten typical fix intervals (≥ 2 s).
pub fn gps_error_plot(runs: &[SavedRun], styles: &[RunStyle]) -> LinePlot {
    let t0 = time_origin(runs);
    let mut p = LinePlot::new(
        "Position error against GPS (after the rigid alignment)",
        "time since start (s)",
        "position error (m)",
    );
    for (r, s) in runs.iter().zip(styles) {
        let name = match gps_stats(r) {
            Some((rmse, max)) => format!("{}: RMSE {} m, max {} m", s.label, sig3(rmse), sig3(max)),
            None => format!("{}: no GPS evaluation", s.label),
        };
        let pts = break_gaps(r.gps.iter().map(|g| (g.time - t0, g.error)).collect());
        p.series
            .push(Series::line(name, pts, s.color).with_mark(Mark::Line { width: 1.3 }));
    }
    p
}

/// The points `(t, v)` of a series sampled at the GPS fixes, with a break (a NaN point)
/// wherever the fixes stop for longer than ten typical intervals (at least 2 s), so that a
/// line does not bridge a GPS outage.
pub fn break_gaps(pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    let mut dts: Vec<f64> = pts
        .windows(2)
        .map(|w| w[1].0 - w[0].0)
        .filter(|d| d.is_finite())
        .collect();
    dts.sort_by(f64::total_cmp);
    let gap = dts
        .get(dts.len() / 2)
        .map_or(f64::INFINITY, |m| (10.0 * m).max(2.0));
    let mut out = Vec::with_capacity(pts.len() + 16);
    for (k, &q) in pts.iter().enumerate() {
        if k > 0 && q.0 - pts[k - 1].0 > gap {
            out.push((f64::NAN, f64::NAN));
        }
        out.push(q);
    }
    out
}

/// Error against GPS over time, the filter's path (thin) beside the smoothed one (thick),
/// both after the rigid alignment; a gap in the fixes breaks the line.
pub fn smoothed_error_plot(
    runs: &[SavedRun],
    smoothed: &[Vec<crate::eval::gps::GpsResidual>],
    styles: &[RunStyle],
) -> LinePlot {
    let t0 = time_origin(runs);
    let mut p = LinePlot::new(
        "Position error against GPS, filtered and smoothed (after the rigid alignment)",
        "time since start (s)",
        "position error (m)",
    );
    let rms = |v: &[crate::eval::gps::GpsResidual]| {
        (v.iter().map(|g| g.error * g.error).sum::<f64>() / v.len().max(1) as f64).sqrt()
    };
    let line = |v: &[crate::eval::gps::GpsResidual]| {
        let mut pts = Vec::with_capacity(v.len() + 16);
        for (k, g) in v.iter().enumerate() {
            if k > 0 && g.time - v[k - 1].time > 10.0 {
                pts.push((f64::NAN, f64::NAN));
            }
            pts.push((g.time - t0, g.error));
        }
        pts
    };
    for ((r, sm), s) in runs.iter().zip(smoothed).zip(styles) {
        p.series.push(
            Series::line(
                format!("{} filtered: RMSE {} m", s.label, sig3(rms(&r.gps))),
                line(&r.gps),
                tint(s.color, 0.55),
            )
            .with_mark(Mark::Line { width: 1.0 }),
        );
        p.series.push(
            Series::line(
                format!("{} smoothed: RMSE {} m", s.label, sig3(rms(sm))),
                line(sm),
                s.color,
            )
            .with_mark(Mark::Line { width: 1.8 }),
        );
    }
    p
}

/// Centred moving mean over `2·half + 1` values (fewer at the ends).
fn moving_mean(v: &[f64], half: usize) -> Vec<f64> {
    let mut prefix = Vec::with_capacity(v.len() + 1);
    prefix.push(0.0);
    for x in v {
        prefix.push(prefix[prefix.len() - 1] + x);
    }
    (0..v.len())
        .map(|k| {
            let (a, b) = (k.saturating_sub(half), (k + half + 1).min(v.len()));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect()
}

const MEAN_HALF: usize = 25;

fn per_frame(steps: &[StepRow], f: impl Fn(&StepRow) -> f64) -> Vec<(f64, f64)> {
    steps.iter().enumerate().map(|(k, s)| (k as f64, f(s))).collect()
}

/// Map size (and the map features the association considered, where that differs) and
/// measurements per laser frame (centred moving mean over 51 frames: the raw counts of
/// thousands of frames are an unreadable band).
pub fn map_size_plot(runs: &[SavedRun], styles: &[RunStyle]) -> Stacked {
    let mut top = LinePlot::new("Landmarks in the map", "laser frame", "landmarks");
    // A whole-map method considers every feature the state holds at its update: its
    // "considered" line would lie on its map line, so its label says so instead.
    let whole_map = |r: &SavedRun| r.steps.iter().all(|s| s.local_features == s.update_n);
    for (r, s) in runs.iter().zip(styles) {
        let label = if whole_map(r) {
            format!("{}: map (all considered by association)", s.label)
        } else {
            format!("{}: map", s.label)
        };
        top.series.push(Series::line(
            label,
            per_frame(&r.steps, |s| s.map_features as f64),
            s.color,
        ));
    }
    for (r, s) in runs.iter().zip(styles) {
        if !whole_map(r) {
            top.series.push(
                Series::line(
                    format!("{}: considered by association", s.label),
                    per_frame(&r.steps, |s| s.local_features as f64),
                    tint(s.color, 0.45),
                )
                .with_mark(Mark::Line { width: 1.0 }),
            );
        }
    }
    let window = 2 * MEAN_HALF + 1;
    let mut bottom = LinePlot::new(
        "Measurements per laser frame",
        "laser frame",
        format!("measurements (mean of {window} frames)"),
    );
    let same = runs.windows(2).all(|w| {
        w[0].steps
            .iter()
            .map(|s| s.measurements)
            .eq(w[1].steps.iter().map(|s| s.measurements))
    });
    let shown: Vec<(&SavedRun, String, RGBColor)> = if same && runs.len() > 1 {
        vec![(&runs[0], "all methods (same frames)".to_string(), palette::GREY)]
    } else {
        runs.iter()
            .zip(styles)
            .map(|(r, s)| (r, s.label.clone(), s.color))
            .collect()
    };
    for (r, label, c) in shown {
        let raw: Vec<f64> = r.steps.iter().map(|s| s.measurements as f64).collect();
        let mean = moving_mean(&raw, MEAN_HALF);
        bottom.series.push(Series::line(
            label,
            mean.into_iter().enumerate().map(|(k, v)| (k as f64, v)).collect(),
            c,
        ));
    }
    top.legend = Legend::UpperLeft;
    Stacked {
        title: "Map size and measurements per frame".into(),
        panels: vec![top, bottom],
        size: (1200, 1000),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn gps_outages_break_the_line() {
        // Fixes every 0.2 s with a 5 s outage: one break, at the outage.
        let mut pts: Vec<(f64, f64)> = (0..50).map(|k| (0.2 * k as f64, 1.0)).collect();
        pts.extend((0..50).map(|k| (15.0 + 0.2 * k as f64, 2.0)));
        let out = break_gaps(pts.clone());
        assert_eq!(out.len(), pts.len() + 1);
        assert!(out[50].0.is_nan() && out[49].0 < 10.0 && out[51].0 >= 15.0);
        // No outage, no break.
        assert_eq!(break_gaps(pts[..50].to_vec()), pts[..50].to_vec());
    }

    #[test]
    fn ellipse_is_the_chi2_contour() {
        // Every point d of the ellipse satisfies dᵀ Σ⁻¹ d = −2 ln 0.05 (= 5.991…).
        let (sxx, sxy, syy) = (4.0, 1.2, 1.0);
        let det = sxx * syy - sxy * sxy;
        let e = covariance_ellipse(10.0, -3.0, sxx, sxy, syy, 0.95, 64).expect("PD");
        assert_eq!(e.len(), 65);
        for (x, y) in e {
            let (dx, dy) = (x - 10.0, y + 3.0);
            let q = (syy * dx * dx - 2.0 * sxy * dx * dy + sxx * dy * dy) / det;
            assert_relative_eq!(q, 5.991464547107979, epsilon = 1e-9);
        }
        // Axis-aligned: semi-axes 2·k and k along x and y.
        let e = covariance_ellipse(0.0, 0.0, 4.0, 0.0, 1.0, 0.95, 4).expect("PD");
        let k = 5.991464547107979f64.sqrt();
        let xmax = e.iter().map(|p| p.0).fold(f64::MIN, f64::max);
        let ymax = e.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert_relative_eq!(xmax, 2.0 * k, epsilon = 1e-9);
        assert_relative_eq!(ymax, k, epsilon = 1e-9);
    }

    #[test]
    fn invalid_covariances_give_no_ellipse() {
        assert!(covariance_ellipse(0.0, 0.0, 1.0, 2.0, 1.0, 0.95, 16).is_none()); // indefinite
        assert!(covariance_ellipse(0.0, 0.0, -1.0, 0.0, -1.0, 0.95, 16).is_none());
        assert!(covariance_ellipse(0.0, 0.0, f64::NAN, 0.0, 1.0, 0.95, 16).is_none());
        // Singular (a line) is still drawn.
        assert!(covariance_ellipse(0.0, 0.0, 1.0, 1.0, 1.0, 0.95, 16).is_some());
    }

    #[test]
    fn moving_mean_matches_brute_force() {
        let v: Vec<f64> = (0..40).map(|k| ((k * 7919) % 13) as f64).collect();
        let m = moving_mean(&v, 3);
        for (k, got) in m.iter().enumerate() {
            let (a, b) = (k.saturating_sub(3), (k + 4).min(v.len()));
            let want = v[a..b].iter().sum::<f64>() / (b - a) as f64;
            assert_relative_eq!(*got, want, epsilon = 1e-12);
        }
    }

    #[test]
    fn three_significant_digits() {
        assert_eq!(sig3(0.012345), "0.0123");
        assert_eq!(sig3(2.3456), "2.35");
        assert_eq!(sig3(234.56), "235");
        assert_eq!(sig3(12345.6), "12346");
        assert_eq!(sig3(0.0), "0");
        assert_eq!(sig3(0.09999999), "0.100");
        assert_eq!(sig3(9.9996), "10.0");
    }
}
