//! One laser frame's association drawn in the world frame (`vpslam frame`): the scene of
//! an [`Explanation`] on the left, its legend and one line per measurement (decision and
//! reason, with the numbers) on the right.
//!
//! What is drawn, bottom to top: the satellite image (when given); the map features near
//! the sensor with their 95 % covariance ellipses, those the association considered
//! (the local ones) dark, the others light; the local association region of Eq. 7 (the
//! half disc of radius `r + d`, cut `rear_margin` behind the sensor); the rays from the
//! predicted sensor pose to the measurements; the pose with its 95 % position ellipse and
//! its heading; a line from each matched measurement to its feature; the measurements in
//! their OPTICS group's colour (the noise group grey); a ring on each new one and a cross
//! on each rejected one, coloured by the reason. Measurements are labelled with their
//! index, the features they were matched to or tested against with their landmark id.
//!
//! The colours are public so that a test can find the elements in the SVG.

use std::sync::Arc;

use super::error::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::chart::{draw_axes, titled, Axes, Label, Legend, Mark, Series, CAPTION_FONT, TITLE_FONT};
use super::figure::{render, Draw, Figure, Px};
use super::font::FAMILY;
use super::runs::{covariance_ellipse, ELLIPSE_P};
use super::style::{self, palette, tint};
use crate::assoc::explain::{Explanation, Feature, Reason};
use crate::data::satellite::Satellite;

/// The local region's outline.
pub const REGION_COLOR: RGBColor = RGBColor(70, 90, 140);
/// The line from a matched measurement to its feature.
pub const MATCH_COLOR: RGBColor = RGBColor(40, 40, 40);
/// The sensor pose, its ellipse and heading.
pub const POSE_COLOR: RGBColor = palette::BLACK;
/// Map features the association considered, and the others.
pub const LOCAL_COLOR: RGBColor = RGBColor(30, 30, 30);
pub const OTHER_COLOR: RGBColor = RGBColor(150, 150, 150);
/// Rays from the pose to the measurements.
pub const RAY_COLOR: RGBColor = RGBColor(190, 190, 190);
/// The noise group's measurements.
pub const NOISE_COLOR: RGBColor = palette::GREY;
/// The clusters' colours, in group order (repeating).
pub const GROUP_COLORS: [RGBColor; 6] = [
    palette::BLUE,
    palette::GREEN,
    palette::SKY_BLUE,
    RGBColor(68, 170, 153),
    RGBColor(153, 153, 51),
    RGBColor(0, 60, 120),
];

/// The mark of a decision's reason (a matched measurement has the line instead).
pub fn reason_color(r: Reason) -> RGBColor {
    match r {
        Reason::Matched => MATCH_COLOR,
        Reason::New => palette::ORANGE,
        Reason::NewThoughCompatible => RGBColor(136, 34, 85),
        Reason::Noise | Reason::BelowBaselineNis => palette::VERMILION,
        Reason::LostInJointTest => palette::PURPLE,
        Reason::LostToEarlierGroup => RGBColor(136, 34, 85),
    }
}

/// The legend's words for a reason.
fn reason_name(r: Reason) -> &'static str {
    match r {
        Reason::Matched => "matched: line to its feature",
        Reason::New => "new",
        Reason::NewThoughCompatible => "new, though compatible (unpaired by the joint search)",
        Reason::Noise => "rejected as noise: G_d < NIS ≤ G_a",
        Reason::LostInJointTest => "rejected: compatible, lost in the joint test",
        Reason::LostToEarlierGroup => "rejected: compatible, lost to an earlier group",
        Reason::BelowBaselineNis => "rejected: NIS below baseline_new_nis",
    }
}

const REASONS: [Reason; 7] = [
    Reason::Matched,
    Reason::New,
    Reason::NewThoughCompatible,
    Reason::Noise,
    Reason::LostInJointTest,
    Reason::LostToEarlierGroup,
    Reason::BelowBaselineNis,
];

/// The colour of group `g` of `ex`.
pub fn group_color(ex: &Explanation, g: usize) -> RGBColor {
    match ex.groups.get(g) {
        Some(gr) if gr.noise => NOISE_COLOR,
        _ => GROUP_COLORS[g % GROUP_COLORS.len()],
    }
}

/// What the title says besides the explanation's own numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameInfo {
    /// The method as the plots spell it ("OCDJCBB").
    pub label: String,
    /// 0-based laser frame and its log time (s).
    pub frame: usize,
    pub time: f64,
    /// The association's time in the run (ms), when known.
    pub assoc_ms: Option<f64>,
}

/// The frame view's title and subtitle: the frame, then its numbers (measurements, local
/// features, groups, nodes, association time).
pub fn titles(ex: &Explanation, info: &FrameInfo, over_image: bool) -> (String, String) {
    let title = format!(
        "{}: laser frame {} (t = {:.3} s){}",
        info.label,
        info.frame,
        info.time,
        if over_image {
            " over the satellite image"
        } else {
            ""
        }
    );
    let whole = if ex.region.is_none() { " (whole map)" } else { "" };
    let time = info.assoc_ms.map_or_else(
        || "association time not recorded".to_string(),
        |t| format!("association {t:.4} ms"),
    );
    let subtitle = format!(
        "{} · {}{whole} · {} · {} · {time}",
        count(ex.measurements.len(), "measurement"),
        count(ex.local_features, "local feature"),
        count(ex.groups.len(), "group"),
        count(ex.nodes as usize, "node"),
    );
    (title, subtitle)
}

/// `n` and the noun, plural unless `n` is 1.
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// A legend swatch.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Swatch {
    Line(RGBColor, f64),
    Dot(RGBColor),
    Ring(RGBColor),
    Cross(RGBColor),
}

/// The figure: the scene, the legend and the per-measurement lines.
struct FramePlot {
    title: String,
    subtitle: String,
    series: Vec<Series>,
    labels: Vec<Label>,
    x_range: (f64, f64),
    y_range: (f64, f64),
    backdrop: Option<Arc<Satellite>>,
    legend: Vec<(Swatch, String)>,
    /// Header lines of the panel (thresholds, region).
    notes: Vec<String>,
    /// One line per measurement, with its group's colour.
    lines: Vec<(RGBColor, String)>,
    size: (u32, u32),
}

/// Width of the right-hand panel (figure pixels).
const PANEL_W: f64 = 620.0;
const PANEL_FONT: f64 = 15.0;
const PANEL_LINE: f64 = 21.0;
const LABEL_FONT: f64 = 14.0;

fn ellipses(points: impl Iterator<Item = (f64, f64, [f64; 3])>) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for (x, y, c) in points {
        if let Some(e) = covariance_ellipse(x, y, c[0], c[1], c[2], ELLIPSE_P, 48) {
            out.extend(e);
            out.push((f64::NAN, f64::NAN));
        }
    }
    out
}

/// Draws the frame view of `ex` (PNG and SVG), over `backdrop` when given.
pub fn frame_figure(ex: &Explanation, info: &FrameInfo, backdrop: Option<Arc<Satellite>>) -> Result<Figure> {
    render(&frame_plot(ex, info, backdrop))
}

/// The part of the world the scene shows: a box about the pose.
#[derive(Clone, Copy, Debug)]
struct Window {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Window {
    /// The region's disc (or the sensor's range, `reach`) about the pose of `ex`,
    /// widened to every measurement and every matched feature.
    fn of(ex: &Explanation, reach: f64) -> Window {
        let (px, py) = (ex.pose[0], ex.pose[1]);
        let (mut x0, mut x1, mut y0, mut y1) = (px - reach, px + reach, py - reach, py + reach);
        let matched_pts = ex
            .measurements
            .iter()
            .filter_map(|m| m.feature.map(|j| (ex.features[j].x, ex.features[j].y)));
        for (x, y) in ex.measurements.iter().map(|m| (m.x, m.y)).chain(matched_pts) {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x - 3.0);
                x1 = x1.max(x + 3.0);
                y0 = y0.min(y - 3.0);
                y1 = y1.max(y + 3.0);
            }
        }
        Window { x0, x1, y0, y1 }
    }

    fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

/// The radius about the pose the scene shows at least: the region's, else a little more
/// than the sensor's range, else 50 m.
fn reach(ex: &Explanation) -> f64 {
    ex.region
        .map(|r| r.radius)
        .or(ex.sensor_range.map(|r| r + 5.0))
        .filter(|r| r.is_finite() && *r > 0.0)
        .unwrap_or(50.0)
}

/// The scene being assembled: its series (bottom to top) and the legend's entries, in
/// order.
struct Scene<'e> {
    ex: &'e Explanation,
    series: Vec<Series>,
    legend: Vec<(Swatch, String)>,
}

impl Scene<'_> {
    fn push(&mut self, points: Vec<(f64, f64)>, color: RGBColor, mark: Mark) {
        self.series.push(Series::line("", points, color).with_mark(mark));
    }

    /// The 95 % ellipses of the map features in the window: the others light, then the
    /// local ones darker.
    fn feature_ellipses(&mut self, local: &[&Feature], other: &[&Feature]) {
        let thin = Mark::Line { width: 1.0 };
        let outlines = |fs: &[&Feature]| ellipses(fs.iter().map(|f| (f.x, f.y, f.covariance)));
        self.push(outlines(other), tint(OTHER_COLOR, 0.35), thin);
        self.push(outlines(local), tint(LOCAL_COLOR, 0.45), thin);
    }

    /// The local region's outline, when there is one.
    fn region(&mut self) {
        let Some(r) = &self.ex.region else {
            return;
        };
        self.push(r.outline(180), REGION_COLOR, Mark::Line { width: 1.8 });
        let margin = if r.rear_margin > 0.0 {
            format!(", reaching {} m behind the sensor", r.rear_margin)
        } else {
            ", ahead of the sensor".to_string()
        };
        self.legend.push((
            Swatch::Line(REGION_COLOR, 1.8),
            format!("local region (Eq. 7): r + d = {} + {} m{margin}", r.r, r.d),
        ));
    }

    /// The rays from the predicted pose to the measurements.
    fn rays(&mut self) {
        let ex = self.ex;
        let (px, py) = (ex.pose[0], ex.pose[1]);
        let mut rays = Vec::new();
        for m in &ex.measurements {
            rays.extend([(px, py), (m.x, m.y), (f64::NAN, f64::NAN)]);
        }
        self.push(rays, RAY_COLOR, Mark::Line { width: 1.0 });
        if !ex.measurements.is_empty() {
            self.legend.push((
                Swatch::Line(RAY_COLOR, 1.0),
                "rays from the predicted pose".into(),
            ));
        }
    }

    /// The predicted pose: its 95 % position ellipse, a heading arrow `reach / 12` long
    /// (at least 2 m) and a dot.
    fn pose(&mut self, reach: f64) {
        let ex = self.ex;
        let (px, py) = (ex.pose[0], ex.pose[1]);
        let pc = &ex.pose_covariance;
        if let Some(e) = covariance_ellipse(px, py, pc[0][0], pc[0][1], pc[1][1], ELLIPSE_P, 64) {
            self.push(e, POSE_COLOR, Mark::Line { width: 1.6 });
        }
        let (s, c) = ex.pose[2].sin_cos();
        let arrow = (reach / 12.0).max(2.0);
        self.push(
            vec![(px, py), (px + arrow * c, py + arrow * s)],
            POSE_COLOR,
            Mark::Line { width: 2.5 },
        );
        self.push(vec![(px, py)], POSE_COLOR, Mark::Dots { radius: 4.0 });
        self.legend.push((
            Swatch::Line(POSE_COLOR, 1.6),
            "predicted sensor pose, heading and 95% position ellipse".into(),
        ));
    }

    /// The map features in the window as crosses: the others, then the local ones.
    fn feature_marks(&mut self, local: &[&Feature], other: &[&Feature]) {
        let ex = self.ex;
        let at = |fs: &[&Feature]| fs.iter().map(|f| (f.x, f.y)).collect();
        self.push(at(other), OTHER_COLOR, Mark::Crosses { size: 4.0 });
        self.push(at(local), LOCAL_COLOR, Mark::Crosses { size: 5.0 });
        self.legend.push((
            Swatch::Cross(LOCAL_COLOR),
            if ex.region.is_some() {
                format!(
                    "local map features with 95% ellipses ({} of {})",
                    ex.local_features,
                    ex.features.len()
                )
            } else {
                format!(
                    "map features with 95% ellipses (all {} considered)",
                    ex.features.len()
                )
            },
        ));
        if !other.is_empty() {
            self.legend.push((
                Swatch::Cross(OTHER_COLOR),
                format!("other map features ({} near)", other.len()),
            ));
        }
    }

    /// A line from each matched measurement to its feature.
    fn matches(&mut self) {
        let ex = self.ex;
        let mut lines = Vec::new();
        for m in &ex.measurements {
            if let Some(j) = m.feature {
                lines.extend([
                    (m.x, m.y),
                    (ex.features[j].x, ex.features[j].y),
                    (f64::NAN, f64::NAN),
                ]);
            }
        }
        self.push(lines, MATCH_COLOR, Mark::Line { width: 1.6 });
    }

    /// The measurements in their group's colour, group by group, then those not grouped.
    fn groups(&mut self) {
        let ex = self.ex;
        for (g, gr) in ex.groups.iter().enumerate() {
            let color = group_color(ex, g);
            let pts = gr
                .members
                .iter()
                .filter_map(|&i| ex.measurements.get(i))
                .map(|m| (m.x, m.y))
                .collect();
            self.push(pts, color, Mark::Dots { radius: 4.5 });
            let what = if gr.noise {
                "noise group".to_string()
            } else if ex.groups.len() == 1 && ex.region.is_none() {
                "measurements (one group: the whole frame)".to_string()
            } else {
                format!("group {}", ex.group_label(g))
            };
            self.legend.push((
                Swatch::Dot(color),
                format!(
                    "{what}: {} measurements, {} candidate features, {} paired",
                    gr.members.len(),
                    gr.candidates.len(),
                    gr.pairings
                ),
            ));
        }
        let ungrouped: Vec<(f64, f64)> = ex
            .measurements
            .iter()
            .filter(|m| m.group.is_none())
            .map(|m| (m.x, m.y))
            .collect();
        if !ungrouped.is_empty() {
            self.legend.push((
                Swatch::Dot(NOISE_COLOR),
                format!(
                    "measurements, not grouped (no local feature): {}",
                    ungrouped.len()
                ),
            ));
            self.push(ungrouped, NOISE_COLOR, Mark::Dots { radius: 4.5 });
        }
    }

    /// The marks of the decisions, reason by reason: a ring on each new measurement, a
    /// cross on each rejected one (a matched one has its line).
    fn decisions(&mut self) {
        let ex = self.ex;
        for r in REASONS {
            let pts: Vec<(f64, f64)> = ex
                .measurements
                .iter()
                .filter(|m| m.reason == r)
                .map(|m| (m.x, m.y))
                .collect();
            if pts.is_empty() {
                continue;
            }
            let color = reason_color(r);
            let (mark, swatch) = match r {
                Reason::Matched => (None, Swatch::Line(MATCH_COLOR, 1.6)),
                Reason::New | Reason::NewThoughCompatible => {
                    (Some(Mark::Rings { radius: 8.0 }), Swatch::Ring(color))
                }
                _ => (Some(Mark::Crosses { size: 8.0 }), Swatch::Cross(color)),
            };
            self.legend
                .push((swatch, format!("{} ({})", reason_name(r), pts.len())));
            if let Some(mark) = mark {
                self.push(pts, color, mark);
            }
        }
    }
}

/// The scene's texts: every measurement's index; the features in the window that a
/// measurement was matched to or tested against, with their landmark id.
fn labels(ex: &Explanation, window: &Window) -> Vec<Label> {
    let mut labels = Vec::new();
    let mut named = vec![false; ex.features.len()];
    for m in &ex.measurements {
        let color = m
            .group
            .map_or(NOISE_COLOR, |g| style::shade(group_color(ex, g), 0.25));
        labels.push(Label {
            x: m.x,
            y: m.y,
            text: format!("m{}", m.index),
            color,
            size: LABEL_FONT,
            dx: 7.0,
            dy: -9.0,
        });
        for j in m
            .feature
            .into_iter()
            .chain(m.nearest)
            .chain(m.candidates.iter().map(|c| c.feature))
        {
            named[j] = true;
        }
    }
    for f in &ex.features {
        if named[f.index] && window.contains(f.x, f.y) {
            labels.push(Label {
                x: f.x,
                y: f.y,
                text: ex.feature_label(f.index),
                color: RGBColor(80, 80, 80),
                size: LABEL_FONT - 1.0,
                dx: 6.0,
                dy: 9.0,
            });
        }
    }
    labels
}

/// The panel's header lines: the thresholds, then the search's numbers.
fn notes(ex: &Explanation) -> Vec<String> {
    let mut notes = vec![format!("G_d = {} (individual gate)", trim(ex.gate))];
    if let Some(g) = ex.augmented_threshold {
        notes[0].push_str(&format!(", G_a = {} (augmented threshold)", trim(g)));
    }
    if let Some(g) = ex.baseline_new_nis {
        notes[0].push_str(&format!(", baseline_new_nis = {}", trim(g)));
    }
    let mut search = format!("{} pairings, joint NIS {}", ex.pairings, trim(ex.joint_nis));
    if let Some(eps) = ex.grouping_eps {
        search.push_str(&format!(", OPTICS ε = {} m", trim(eps)));
    }
    if ex.search_stopped {
        search.push_str(", search stopped by the budget");
    }
    notes.push(search);
    notes
}

/// One line per measurement (group, decision and why), in its group's colour.
fn measurement_lines(ex: &Explanation) -> Vec<(RGBColor, String)> {
    ex.measurements
        .iter()
        .map(|m| {
            let color = m.group.map_or(NOISE_COLOR, |g| group_color(ex, g));
            let group = m.group.map_or_else(|| "–".to_string(), |g| ex.group_label(g));
            (color, format!("m{} {group}: {}", m.index, ex.describe(m.index)))
        })
        .collect()
}

fn frame_plot(ex: &Explanation, info: &FrameInfo, backdrop: Option<Arc<Satellite>>) -> FramePlot {
    let reach = reach(ex);
    let window = Window::of(ex, reach);
    let (local, other): (Vec<&Feature>, Vec<&Feature>) = ex
        .features
        .iter()
        .filter(|f| window.contains(f.x, f.y))
        .partition(|f| f.local);
    let mut scene = Scene {
        ex,
        series: Vec::new(),
        legend: Vec::new(),
    };
    scene.feature_ellipses(&local, &other);
    scene.region();
    scene.rays();
    scene.pose(reach);
    scene.feature_marks(&local, &other);
    // Decisions: matched lines, then the measurements, then the marks of the others.
    scene.matches();
    scene.groups();
    scene.decisions();

    let over = backdrop.is_some();
    let (title, subtitle) = titles(ex, info, over);
    FramePlot {
        title,
        subtitle,
        series: scene.series,
        labels: labels(ex, &window),
        x_range: (window.x0, window.x1),
        y_range: (window.y0, window.y1),
        backdrop,
        legend: scene.legend,
        notes: notes(ex),
        lines: measurement_lines(ex),
        size: (1750, 1050),
    }
}

/// A number with at most 3 decimals, no trailing zeros.
fn trim(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

impl Draw for FramePlot {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = titled(root, px, &self.title, TITLE_FONT, 44.0)?;
        let area = titled(&area, px, &self.subtitle, CAPTION_FONT - 2.0, 32.0)?;
        let (w, _) = area.dim_in_pixel();
        let (scene, panel) = area.split_horizontally(w as i32 - px.i(PANEL_W));
        let ax = Axes {
            x_label: "x (m)",
            y_label: "y (m)",
            series: &self.series,
            hlines: &[],
            log_y: false,
            y_floor: 1e-3,
            y_from_zero: false,
            x_range: Some(self.x_range),
            y_range: Some(self.y_range),
            equal_aspect: true,
            legend: Legend::Hidden,
            backdrop: self.backdrop.as_deref(),
            labels: &self.labels,
        };
        draw_axes(&scene, px, &ax)?;
        self.draw_panel(&panel, px)
    }
}

impl FramePlot {
    fn draw_panel<DB: DrawingBackend>(&self, panel: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let (_, h) = panel.dim_in_pixel();
        let text = |s: f64| {
            (FAMILY, px.f(s))
                .into_font()
                .color(&style::TEXT)
                .pos(Pos::new(HPos::Left, VPos::Center))
        };
        let x_sw = px.i(14.0);
        let x_text = px.i(40.0);
        let mut y = 14.0;
        let line = |y: f64| px.i(y);
        for (sw, label) in &self.legend {
            let (cx, cy) = (x_sw + px.i(8.0), line(y));
            match *sw {
                Swatch::Line(c, wdt) => {
                    let st = ShapeStyle {
                        color: c.to_rgba(),
                        filled: false,
                        stroke_width: px.u(wdt.max(1.5)),
                    };
                    panel.draw(&PathElement::new(vec![(x_sw, cy), (x_sw + px.i(18.0), cy)], st))?;
                }
                Swatch::Dot(c) => panel.draw(&Circle::new((cx, cy), px.i(4.5), c.filled()))?,
                Swatch::Ring(c) => panel.draw(&Circle::new(
                    (cx, cy),
                    px.i(7.0),
                    ShapeStyle {
                        color: c.to_rgba(),
                        filled: false,
                        stroke_width: px.u(1.2),
                    },
                ))?,
                Swatch::Cross(c) => panel.draw(&Cross::new(
                    (cx, cy),
                    px.i(6.0),
                    ShapeStyle {
                        color: c.to_rgba(),
                        filled: false,
                        stroke_width: px.u(1.4),
                    },
                ))?,
            }
            panel.draw(&Text::new(label.clone(), (x_text, cy), text(PANEL_FONT)))?;
            y += PANEL_LINE;
        }
        y += PANEL_LINE * 0.5;
        for n in &self.notes {
            panel.draw(&Text::new(n.clone(), (x_sw, line(y)), text(PANEL_FONT)))?;
            y += PANEL_LINE;
        }
        y += PANEL_LINE * 0.5;
        panel.draw(&Text::new(
            "Measurements: group, decision and why".to_string(),
            (x_sw, line(y)),
            text(PANEL_FONT + 1.0),
        ))?;
        y += PANEL_LINE * 1.2;
        let bottom = f64::from(h) / px.scale - PANEL_LINE;
        for (k, (c, l)) in self.lines.iter().enumerate() {
            if y > bottom - PANEL_LINE && k + 1 < self.lines.len() {
                panel.draw(&Text::new(
                    format!("… and {} more (`--json` lists every one)", self.lines.len() - k),
                    (x_sw, line(y)),
                    text(PANEL_FONT),
                ))?;
                break;
            }
            panel.draw(&Circle::new((x_sw + px.i(4.0), line(y)), px.i(4.0), c.filled()))?;
            panel.draw(&Text::new(
                l.clone(),
                (x_sw + px.i(14.0), line(y)),
                text(PANEL_FONT - 1.0),
            ))?;
            y += PANEL_LINE - 2.0;
        }
        Ok(())
    }
}
