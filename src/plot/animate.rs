//! The replay as an animated GIF (`vpslam animate`): one picture every `every_s` seconds of
//! log time, each run's path growing, its current scan's measurements as rays from the
//! sensor coloured by decision, the landmarks appearing, the GPS fixes, a clock and the
//! frame's association time; several runs side by side or overlaid, over the satellite
//! image when given.
//!
//! **What is drawn where it comes from.** Everything is read from run folders (no replay):
//! the path from `trajectory.csv`, the rays from `decisions.csv` (range, bearing and
//! decision of every measurement) projected from the pose after the frame's update, the
//! association time from `steps.csv`, the GPS fixes as aligned in `gps.csv`. A run folder
//! keeps only the final map, so a landmark is drawn at its **final** estimate, with its
//! final 95 % ellipse, from the frame that created it on (its id's `new` row of
//! `decisions.csv`); landmarks that landmark management removed later are not in
//! `map.csv` and are not drawn (the footer counts them).
//!
//! **Encoding.** The pictures are drawn into one RGB canvas at one fixed scale (the extent
//! of every run's path, map and GPS fixes), mapped to one global palette of 256 colours
//! (the drawing's own colours and grey and tint ramps for anti-aliased text, then, with the
//! satellite image, NeuQuant colours of the image as drawn), and every frame after the
//! first stores only the rectangle that changed, its unchanged pixels transparent: the
//! file grows with what moves, not with the canvas. The bytes depend on the input only.

use std::sync::Arc;

use super::error::{PlotError, Result};
use plotters::backend::{BitMapBackend, RGBPixel};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::font::{self, FAMILY};
use super::raster::Raster;
use super::runs::{covariance_ellipse, ELLIPSE_P};
use super::style::{self, palette, shade, tint};
use crate::data::satellite::Satellite;
use crate::eval::gps::GpsResidual;
use crate::model::{BearingConvention, RangeBearing};
use crate::replay::{DecisionKind, DecisionRow, LandmarkRow, MapRow, StepRow, TrajectoryRow};

/// Ray colours by decision: none of them a method's colour (blue, vermilion, green,
/// purple and the extra ones), so a ray is not read as a method's.
pub const MATCHED_COLOR: RGBColor = RGBColor(25, 25, 25);
pub const NEW_COLOR: RGBColor = RGBColor(200, 0, 200);
pub const REJECTED_COLOR: RGBColor = RGBColor(160, 160, 160);
const GPS_COLOR: RGBColor = RGBColor(60, 60, 60);
const GRID: RGBColor = RGBColor(225, 225, 225);
const POSE: RGBColor = palette::BLACK;

/// What a measurement's ray shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RayKind {
    Matched,
    New,
    Rejected,
}

/// A landmark of the final map and when it appeared.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimLandmark {
    pub x: f64,
    pub y: f64,
    /// `[σxx, σxy, σyy]`.
    pub covariance: [f64; 3],
    /// Log time of the frame that created it (s).
    pub created: f64,
    /// Log time of the frame after which landmark management removed it (`None`: kept).
    pub removed: Option<f64>,
}

impl AnimLandmark {
    /// In the map at time `t`.
    pub fn alive(&self, t: f64) -> bool {
        self.created <= t && self.removed.is_none_or(|r| t < r)
    }
}

/// One laser frame: its time, the association time, and its measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimScan {
    pub time: f64,
    pub assoc_ms: f64,
    /// Landmarks in the map after the frame.
    pub map_features: usize,
    /// `(range, bearing, decision)` (laser bearing convention).
    pub rays: Vec<(f64, f64, RayKind)>,
}

/// One run, ready to animate.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimRun {
    /// Legend label ("OCDJCBB") and path colour.
    pub label: String,
    pub color: RGBColor,
    /// `(time, x, y, φ)` of every pose, in time order.
    pub trajectory: Vec<(f64, f64, f64, f64)>,
    pub scans: Vec<AnimScan>,
    /// By creation time.
    pub landmarks: Vec<AnimLandmark>,
    /// Landmarks removed during the run whose life is not known (a run folder without
    /// `landmarks.csv`): not drawn.
    pub removed: usize,
    /// `(time, x, y)` of the aligned GPS fixes.
    pub gps: Vec<(f64, f64, f64)>,
}

impl AnimRun {
    /// A run from the rows of its folder's files. With `landmarks.csv` (`landmarks`) every
    /// landmark is drawn while it was in the map, at its last estimate; without it, those
    /// of the final map from their creation on. Errors: decisions of a frame `steps.csv`
    /// does not have.
    #[allow(clippy::too_many_arguments)]
    pub fn from_rows(
        label: String,
        color: RGBColor,
        steps: &[StepRow],
        decisions: &[DecisionRow],
        trajectory: &[TrajectoryRow],
        map: &[MapRow],
        landmarks: Option<&[LandmarkRow]>,
        gps: &[GpsResidual],
    ) -> Result<AnimRun> {
        let mut scans: Vec<AnimScan> = steps
            .iter()
            .map(|s| AnimScan {
                time: s.time,
                assoc_ms: s.assoc_ms,
                map_features: s.map_features,
                rays: Vec::new(),
            })
            .collect();
        let mut created = std::collections::BTreeMap::new();
        for d in decisions {
            let Some(scan) = scans.get_mut(d.frame) else {
                bail!(
                    "decisions.csv has frame {} but steps.csv only {} frames",
                    d.frame,
                    steps.len()
                );
            };
            let kind = match d.decision {
                DecisionKind::Matched => RayKind::Matched,
                DecisionKind::New => RayKind::New,
                DecisionKind::Rejected | DecisionKind::Candidate => RayKind::Rejected,
            };
            if kind == RayKind::New {
                if let Some(id) = d.landmark {
                    created.entry(id).or_insert(scan.time);
                }
            }
            scan.rays.push((d.range, d.bearing, kind));
        }
        let start = steps.first().map_or(0.0, |s| s.time);
        let (mut landmarks, removed): (Vec<AnimLandmark>, usize) = match landmarks {
            Some(rows) => (
                rows.iter()
                    .map(|l| AnimLandmark {
                        x: l.x,
                        y: l.y,
                        covariance: [l.sxx, l.sxy, l.syy],
                        created: l.created_time,
                        removed: l.removed_time,
                    })
                    .collect(),
                0,
            ),
            None => {
                let in_map: std::collections::BTreeSet<u64> = map.iter().map(|m| m.id).collect();
                (
                    map.iter()
                        .map(|m| AnimLandmark {
                            x: m.x,
                            y: m.y,
                            covariance: [m.sxx, m.sxy, m.syy],
                            created: created.get(&m.id).copied().unwrap_or(start),
                            removed: None,
                        })
                        .collect(),
                    created.keys().filter(|id| !in_map.contains(id)).count(),
                )
            }
        };
        landmarks.sort_by(|a, b| a.created.total_cmp(&b.created));
        Ok(AnimRun {
            label,
            color,
            trajectory: trajectory.iter().map(|r| (r.time, r.x, r.y, r.phi)).collect(),
            scans,
            landmarks,
            removed,
            gps: gps.iter().map(|g| (g.time, g.gps_x, g.gps_y)).collect(),
        })
    }

    fn span(&self) -> Option<(f64, f64)> {
        Some((self.scans.first()?.time, self.scans.last()?.time))
    }
}

/// How several runs share the picture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// One panel per run, side by side.
    #[default]
    Side,
    /// All runs in one panel.
    Overlay,
}

/// Options of [`animate`].
#[derive(Clone, Debug, PartialEq)]
pub struct AnimOptions {
    /// Log time between pictures (s). Default 2.
    pub every_s: f64,
    /// Pictures per second of the GIF (its delay is `100 / fps` hundredths, rounded, at
    /// least 2). Default 10.
    pub fps: f64,
    pub layout: Layout,
    /// Log time span to show (s; default the runs' whole span). The state before `from` is
    /// drawn in the first picture.
    pub from: Option<f64>,
    pub to: Option<f64>,
    /// Width of the whole picture (px; default 1620 for several runs side by side, 800
    /// otherwise).
    pub width: Option<u32>,
    pub satellite: Option<Arc<Satellite>>,
}

impl Default for AnimOptions {
    fn default() -> Self {
        AnimOptions {
            every_s: 2.0,
            fps: 10.0,
            layout: Layout::Side,
            from: None,
            to: None,
            width: None,
            satellite: None,
        }
    }
}

/// An encoded animation.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    pub gif: Vec<u8>,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    /// The log times of the first and the last picture (s).
    pub first: f64,
    pub last: f64,
    /// Delay of each picture (hundredths of a second).
    pub delay_cs: u16,
}

/// The times of the pictures: `from, from + every, …` up to `to` (inclusive).
pub fn picture_times(from: f64, to: f64, every: f64) -> Vec<f64> {
    if !(every > 0.0 && from.is_finite() && to.is_finite() && to >= from) {
        return Vec::new();
    }
    let n = ((to - from) / every + 1e-9).floor() as usize + 1;
    (0..n).map(|k| from + k as f64 * every).collect()
}

const FOOTER_H: u32 = 28;

/// The world → pixel map of a panel's map area.
#[derive(Clone, Copy, Debug)]
struct View {
    left: f64,
    top: f64,
    scale: f64,
    x0: f64,
    y1: f64,
}

impl View {
    fn px(&self, x: f64, y: f64) -> (i32, i32) {
        (
            (self.left + (x - self.x0) * self.scale).round() as i32,
            (self.top + (self.y1 - y) * self.scale).round() as i32,
        )
    }
    fn world(&self, i: f64, j: f64) -> (f64, f64) {
        (
            self.x0 + (i - self.left) / self.scale,
            self.y1 - (j - self.top) / self.scale,
        )
    }
}

/// One panel: where it is and which runs it shows.
struct Panel {
    left: u32,
    width: u32,
    view: View,
    runs: Vec<usize>,
}

/// Runs per panel.
fn panels_runs(n: usize, layout: Layout) -> usize {
    match layout {
        Layout::Side => 1,
        Layout::Overlay => n,
    }
}

/// How far each run's drawing has got.
#[derive(Clone, Default)]
struct Progress {
    pose: usize,
    gps: usize,
}

/// The box the pictures show: everything the runs hold, or with `span` (the `--from/--to`
/// stretch) the poses and GPS fixes of that stretch widened by the longest ray measured in
/// it (so the landmarks it sees are in the picture).
fn bounds(runs: &[AnimRun], span: Option<(f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    let mut b: Option<(f64, f64, f64, f64)> = None;
    let mut add = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            b = Some(match b {
                None => (x, x, y, y),
                Some((a, c, d, e)) => (a.min(x), c.max(x), d.min(y), e.max(y)),
            });
        }
    };
    match span {
        None => {
            for r in runs {
                r.trajectory.iter().for_each(|p| add(p.1, p.2));
                r.landmarks.iter().for_each(|l| add(l.x, l.y));
                r.gps.iter().for_each(|g| add(g.1, g.2));
            }
            b
        }
        Some((from, to)) => {
            let inside = |t: f64| t >= from && t <= to;
            let mut reach = 0.0f64;
            for r in runs {
                r.trajectory
                    .iter()
                    .filter(|p| inside(p.0))
                    .for_each(|p| add(p.1, p.2));
                r.gps.iter().filter(|g| inside(g.0)).for_each(|g| add(g.1, g.2));
                for sc in r.scans.iter().filter(|sc| inside(sc.time)) {
                    reach = sc
                        .rays
                        .iter()
                        .map(|ray| ray.0)
                        .filter(|v| v.is_finite())
                        .fold(reach, f64::max);
                }
            }
            match b {
                Some((x0, x1, y0, y1)) => Some((x0 - reach, x1 + reach, y0 - reach, y1 + reach)),
                // Nothing inside the stretch (a span between two poses): the whole box.
                None => bounds(runs, None),
            }
        }
    }
}

fn style_of(c: RGBColor, width: u32) -> ShapeStyle {
    ShapeStyle {
        color: c.to_rgba(),
        filled: false,
        stroke_width: width,
    }
}

fn text_style(size: f64, color: RGBColor) -> TextStyle<'static> {
    (FAMILY, size)
        .into_font()
        .color(&color)
        .pos(Pos::new(HPos::Left, VPos::Center))
}

/// The log time span the pictures cover: `opts.from`–`opts.to` within the runs' laser
/// frames (their whole span by default). Errors: no runs, options out of range, no laser
/// frames, a span outside the runs'.
fn time_span(runs: &[AnimRun], opts: &AnimOptions) -> Result<(f64, f64)> {
    if runs.is_empty() {
        bail!("no runs to animate");
    }
    if !(opts.every_s.is_finite() && opts.every_s > 0.0) {
        bail!(
            "every_s must be a positive number of seconds, found {}",
            opts.every_s
        );
    }
    if !(opts.fps.is_finite() && opts.fps > 0.0 && opts.fps <= 50.0) {
        bail!("fps must lie in (0, 50], found {}", opts.fps);
    }
    let spans: Vec<(f64, f64)> = runs.iter().filter_map(AnimRun::span).collect();
    if spans.is_empty() {
        bail!("the runs hold no laser frames");
    }
    let start = spans.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
    let end = spans.iter().map(|s| s.1).fold(f64::NEG_INFINITY, f64::max);
    let from = opts.from.map_or(start, |f| f.max(start));
    let to = opts.to.map_or(end, |t| t.min(end));
    if to < from {
        bail!(
            "the span asked for ({}–{} s) lies outside the runs' log time ({start:.3}–{end:.3} s)",
            opts.from.map_or(start, |f| f),
            opts.to.map_or(end, |t| t)
        );
    }
    Ok((from, to))
}

/// The pictures' layout: the panels side by side, each a band (title, clock) over the map
/// over the footer, every map at one scale.
struct Canvas {
    width: u32,
    height: u32,
    band_h: u32,
    map_h: u32,
    panels: Vec<Panel>,
    /// The world box the maps show (x0, x1, y0, y1).
    bounds: (f64, f64, f64, f64),
}

impl Canvas {
    /// Lays out the panels of `runs` showing `bounds`. Errors: panels too narrow, a
    /// picture too large for a GIF.
    fn layout(runs: &[AnimRun], opts: &AnimOptions, bounds: (f64, f64, f64, f64)) -> Result<Canvas> {
        let (bx0, bx1, by0, by1) = bounds;
        let n_panels = match opts.layout {
            Layout::Side => runs.len(),
            Layout::Overlay => 1,
        };
        let total_w = opts
            .width
            .unwrap_or(if n_panels > 1 { 1620 } else { 800 })
            .clamp(200, 4000);
        let panel_w = total_w / n_panels as u32;
        if panel_w < 240 {
            bail!(
                "{n_panels} runs side by side in {total_w} px leave {panel_w} px each (at least 240 needed): widen the picture or overlay the runs"
            );
        }
        let total_w = panel_w * n_panels as u32;
        let map_h = ((panel_w as f64) * (by1 - by0) / (bx1 - bx0))
            .round()
            .clamp(100.0, 3000.0) as u32;
        let per_panel = panels_runs(runs.len(), opts.layout);
        let band_h = if per_panel > 1 {
            26 + 16 * per_panel as u32
        } else {
            46
        };
        let total_h = band_h + map_h + FOOTER_H;
        if total_w > u32::from(u16::MAX) || total_h > u32::from(u16::MAX) {
            bail!("picture {total_w}×{total_h} px is too large for a GIF");
        }
        let scale = (panel_w as f64 / (bx1 - bx0)).min(map_h as f64 / (by1 - by0));
        let panels: Vec<Panel> = (0..n_panels)
            .map(|p| {
                let left = p as u32 * panel_w;
                let view = View {
                    left: left as f64 + (panel_w as f64 - scale * (bx1 - bx0)) / 2.0,
                    top: band_h as f64 + (map_h as f64 - scale * (by1 - by0)) / 2.0,
                    scale,
                    x0: bx0,
                    y1: by1,
                };
                let runs = match opts.layout {
                    Layout::Side => vec![p],
                    Layout::Overlay => (0..runs.len()).collect(),
                };
                Panel {
                    left,
                    width: panel_w,
                    view,
                    runs,
                }
            })
            .collect();
        Ok(Canvas {
            width: total_w,
            height: total_h,
            band_h,
            map_h,
            panels,
            bounds,
        })
    }

    /// Pixels across and down.
    fn dims(&self) -> (usize, usize) {
        (self.width as usize, self.height as usize)
    }

    /// The static background every picture starts from (RGB): the satellite image under
    /// each map, the grid, the scale bars and their labels, the footer.
    fn background(&self, runs: &[AnimRun], opts: &AnimOptions) -> Result<Vec<u8>> {
        let (w, h) = self.dims();
        let (band_h, map_h) = (self.band_h, self.map_h);
        let mut acc = vec![255u8; w * h * 3];
        for pl in &self.panels {
            if let Some(sat) = &opts.satellite {
                let (pw, ph) = (pl.width, map_h);
                let img = sat.fill_rgb((pw, ph), |i, j| {
                    pl.view.world(pl.left as f64 + i, band_h as f64 + j)
                });
                for j in 0..ph as usize {
                    let row = (band_h as usize + j) * w + pl.left as usize;
                    acc[row * 3..(row + pw as usize) * 3]
                        .copy_from_slice(&img[j * pw as usize * 3..(j + 1) * pw as usize * 3]);
                }
            }
        }
        {
            let backend =
                BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut acc, (self.width, self.height))
                    .map_err(super::error::draw)?;
            let root = Raster::new(backend).into_drawing_area();
            draw_static(&root, &self.panels, opts, self.bounds, map_h, band_h)?;
        }
        let footer = (0, (band_h + map_h) as usize, w, FOOTER_H as usize);
        supersampled(&mut acc, w, footer, |root| draw_footer(root, runs))?;
        for pl in &self.panels {
            // The scale bar's label, right of the bar (see `draw_static`).
            let len = (100.0 * pl.view.scale).round() as usize;
            let (x, y) = (pl.left as usize + 14 + len + 6, (band_h + map_h) as usize - 14);
            if x + 60 > pl.left as usize + pl.width as usize {
                continue;
            }
            let rect = (x, y - 10, 60, 20);
            supersampled(&mut acc, w, rect, |root| {
                root.draw(&Text::new("100 m", (0, 20), text_style(28.0, style::TEXT)))?;
                Ok(())
            })?;
        }
        Ok(acc)
    }

    /// Draws picture `t` into `frame`: `acc` (the background with what happened up to `t`
    /// accumulated into it, see [`accumulate`]) with the transient marks and the bands on
    /// top.
    fn picture(
        &self,
        runs: &[AnimRun],
        t: f64,
        acc: &mut [u8],
        progress: &mut [Progress],
        frame: &mut [u8],
    ) -> Result<()> {
        let (w, _) = self.dims();
        let size = (self.width, self.height);
        {
            let backend =
                BitMapBackend::<RGBPixel>::with_buffer_and_format(acc, size).map_err(super::error::draw)?;
            let root = Raster::new(backend).into_drawing_area();
            for pl in &self.panels {
                // In an overlay the first run with GPS draws the fixes (each run's are
                // aligned to its own frame; the frames agree up to drift).
                let gps_run = pl.runs.iter().copied().find(|&r| !runs[r].gps.is_empty());
                for &r in &pl.runs {
                    accumulate(&root, &pl.view, &runs[r], &mut progress[r], t, gps_run == Some(r))?;
                }
            }
        }
        frame.copy_from_slice(acc);
        {
            let backend =
                BitMapBackend::<RGBPixel>::with_buffer_and_format(frame, size).map_err(super::error::draw)?;
            let root = Raster::new(backend).into_drawing_area();
            for pl in &self.panels {
                draw_current(&root, pl, runs, t)?;
            }
        }
        for pl in &self.panels {
            let rect = (pl.left as usize, 0, pl.width as usize, self.band_h as usize);
            supersampled(frame, w, rect, |root| draw_band(root, pl, runs, t))?;
        }
        Ok(())
    }

    /// The GIF of the pictures at `times` over background `acc`, with `palette` and a
    /// delay of `delay_cs` hundredths each.
    fn encode(
        &self,
        runs: &[AnimRun],
        times: &[f64],
        mut acc: Vec<u8>,
        palette: &Palette,
        delay_cs: u16,
    ) -> Result<Vec<u8>> {
        let (w, h) = self.dims();
        let mut out = Vec::new();
        let mut enc = gif::Encoder::new(&mut out, self.width as u16, self.height as u16, &palette.rgb)?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        let mut progress = vec![Progress::default(); runs.len()];
        let mut prev: Option<(Vec<u8>, Vec<u8>)> = None;
        let mut frame = vec![0u8; w * h * 3];
        let mut idx = Vec::with_capacity(w * h);
        let mut lut = Lut::new();
        for &t in times {
            self.picture(runs, t, &mut acc, &mut progress, &mut frame)?;
            lut.map(
                palette,
                &frame,
                prev.as_ref().map(|(r, i)| (r.as_slice(), i.as_slice())),
                w,
                &mut idx,
            );
            write_frame(
                &mut enc,
                &idx,
                prev.as_ref().map(|p| p.1.as_slice()),
                w,
                h,
                delay_cs,
            )?;
            match &mut prev {
                Some((r, i)) => {
                    r.copy_from_slice(&frame);
                    std::mem::swap(i, &mut idx);
                }
                None => prev = Some((frame.clone(), std::mem::take(&mut idx))),
            }
        }
        drop(enc);
        Ok(out)
    }
}

/// Draws the animation of `runs` and encodes it as a GIF.
pub fn animate(runs: &[AnimRun], opts: &AnimOptions) -> Result<Animation> {
    font::ensure_registered()?;
    let (from, to) = time_span(runs, opts)?;
    let times = picture_times(from, to, opts.every_s);
    if times.len() > 100_000 {
        bail!("{} pictures: more than 100 000 (raise --every)", times.len());
    }
    let span = (opts.from.is_some() || opts.to.is_some()).then_some((from, to));
    let (bx0, bx1, by0, by1) =
        bounds(runs, span).ok_or_else(|| PlotError::Invalid("the runs hold no positions".into()))?;
    let pad = 0.03 * (bx1 - bx0).max(by1 - by0).max(10.0);
    let canvas = Canvas::layout(runs, opts, (bx0 - pad, bx1 + pad, by0 - pad, by1 + pad))?;
    let acc = canvas.background(runs, opts)?;
    let palette = Palette::new(runs, opts.satellite.as_ref().map(|_| acc.as_slice()));
    let delay_cs = ((100.0 / opts.fps).round() as u16).max(2);
    let gif = canvas.encode(runs, &times, acc, &palette, delay_cs)?;
    Ok(Animation {
        gif,
        frames: times.len(),
        width: canvas.width,
        height: canvas.height,
        first: times[0],
        last: times[times.len() - 1],
        delay_cs,
    })
}

/// Grid, scale bar, footer legend (drawn once).
fn draw_static<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[Panel],
    opts: &AnimOptions,
    (bx0, bx1, by0, by1): (f64, f64, f64, f64),
    map_h: u32,
    band_h: u32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let step = 50.0;
    for pl in panels {
        let v = &pl.view;
        let (l, r) = (pl.left as i32, (pl.left + pl.width) as i32 - 1);
        let (t, b) = (band_h as i32, (band_h + map_h) as i32 - 1);
        let clip = |p: (i32, i32)| (p.0.clamp(l, r), p.1.clamp(t, b));
        if opts.satellite.is_none() {
            let mut gx = (bx0 / step).ceil() * step;
            while gx <= bx1 {
                let (a, c) = (clip(v.px(gx, by0)), clip(v.px(gx, by1)));
                root.draw(&PathElement::new(vec![a, c], style_of(GRID, 1)))?;
                gx += step;
            }
            let mut gy = (by0 / step).ceil() * step;
            while gy <= by1 {
                let (a, c) = (clip(v.px(bx0, gy)), clip(v.px(bx1, gy)));
                root.draw(&PathElement::new(vec![a, c], style_of(GRID, 1)))?;
                gy += step;
            }
        }
        // Scale bar: 100 m at the lower left of the map.
        let len = (100.0 * v.scale).round() as i32;
        let (x, y) = (l + 14, b - 14);
        root.draw(&PathElement::new(
            vec![(x, y), (x + len, y)],
            style_of(style::TEXT, 3),
        ))?;
        // Panel separators.
        if pl.left > 0 {
            root.draw(&PathElement::new(
                vec![(l, 0), (l, (band_h + map_h + FOOTER_H) as i32)],
                style_of(RGBColor(170, 170, 170), 1),
            ))?;
        }
    }
    Ok(())
}

/// The footer (in doubled pixels, through [`supersampled`]): what the marks mean.
fn draw_footer<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, runs: &[AnimRun]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let y = FOOTER_H as i32;
    let mut x = 24;
    let removed: usize = runs.iter().map(|r| r.removed).sum();
    let landmarks = if removed > 0 {
        format!("+ landmarks of the final map, from their creation on ({removed} removed during the run: not drawn)")
    } else {
        "+ landmarks and 95% ellipses while in the map (last estimate)".to_string()
    };
    let items: [(Option<RGBColor>, bool, String); 5] = [
        (Some(MATCHED_COLOR), true, "matched".into()),
        (Some(NEW_COLOR), true, "new".into()),
        (Some(REJECTED_COLOR), true, "rejected".into()),
        (Some(GPS_COLOR), false, "GPS fixes (aligned)".into()),
        (None, false, landmarks),
    ];
    let st = text_style(28.0, style::TEXT);
    for (c, ray, label) in items {
        match (c, ray) {
            (Some(c), true) => {
                root.draw(&PathElement::new(vec![(x, y), (x + 36, y)], style_of(c, 6)))?;
                x += 46;
            }
            (Some(c), false) => {
                root.draw(&Circle::new((x + 6, y), 4, c.filled()))?;
                x += 20;
            }
            _ => {}
        }
        root.draw(&Text::new(label.clone(), (x, y), st.clone()))?;
        let (tw, _) = root.estimate_text_size(&label, &st)?;
        x += tw as i32 + 36;
    }
    Ok(())
}

/// Adds what happened up to `t` to the accumulating layer: the path, landmarks, GPS.
fn accumulate<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    v: &View,
    run: &AnimRun,
    p: &mut Progress,
    t: f64,
    draw_gps: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    if draw_gps {
        while p.gps < run.gps.len() && run.gps[p.gps].0 <= t {
            let g = run.gps[p.gps];
            root.draw(&Circle::new(v.px(g.1, g.2), 1, GPS_COLOR.filled()))?;
            p.gps += 1;
        }
    }
    let start = p.pose.saturating_sub(1);
    let mut end = p.pose;
    while end < run.trajectory.len() && run.trajectory[end].0 <= t {
        end += 1;
    }
    if end > start + 1 {
        let mut pts: Vec<(i32, i32)> = Vec::with_capacity(end - start);
        for q in &run.trajectory[start..end] {
            let pt = v.px(q.1, q.2);
            if pts.last() != Some(&pt) {
                pts.push(pt);
            }
        }
        if pts.len() > 1 {
            root.draw(&PathElement::new(pts, style_of(run.color, 2)))?;
        }
    }
    p.pose = end;
    Ok(())
}

/// The landmarks in the map at `t`, with their 95 % ellipses where those span 5 px.
fn draw_landmarks<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    v: &View,
    run: &AnimRun,
    t: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let lm_color = shade(run.color, 0.45);
    let ring = tint(run.color, 0.35);
    let born = run.landmarks.partition_point(|l| l.created <= t);
    for l in run.landmarks[..born].iter().filter(|l| l.alive(t)) {
        let c = l.covariance;
        // Semi-major axis of the 95 % ellipse in pixels.
        let big = ((c[0] + c[2]) / 2.0 + ((c[0] - c[2]) / 2.0).hypot(c[1]))
            .max(0.0)
            .sqrt()
            * 2.4477
            * v.scale;
        if big >= 2.5 {
            if let Some(e) = covariance_ellipse(l.x, l.y, c[0], c[1], c[2], ELLIPSE_P, 32) {
                let pts: Vec<(i32, i32)> = e.iter().map(|&(x, y)| v.px(x, y)).collect();
                root.draw(&PathElement::new(pts, style_of(ring, 1)))?;
            }
        }
        root.draw(&Cross::new(v.px(l.x, l.y), 2, style_of(lm_color, 1)))?;
    }
    Ok(())
}

/// The frame's transient marks: the current scan's rays, the pose, the clock.
fn draw_current<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pl: &Panel,
    runs: &[AnimRun],
    t: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let sensor = RangeBearing::new(BearingConvention::Laser, 1.0, 1.0, f64::INFINITY);
    let v = &pl.view;
    for &r in &pl.runs {
        draw_landmarks(root, v, &runs[r], t)?;
    }
    for &r in &pl.runs {
        let run = &runs[r];
        let k = run.scans.partition_point(|s| s.time <= t);
        let scan = k.checked_sub(1).map(|k| (k, &run.scans[k]));
        let pose = {
            let n = run.trajectory.partition_point(|q| q.0 <= t);
            n.checked_sub(1).map(|i| run.trajectory[i])
        };
        if let (Some((_, s)), Some(q)) = (scan, pose) {
            // Rays only while the scan is recent (the log has gaps without trees).
            if t - s.time <= 1.0 {
                let at = nalgebra::Vector3::new(q.1, q.2, q.3);
                let from = v.px(q.1, q.2);
                for &(range, bearing, kind) in &s.rays {
                    let end = sensor.inverse(&at, &nalgebra::Vector2::new(range, bearing));
                    let c = match kind {
                        RayKind::Matched => MATCHED_COLOR,
                        RayKind::New => NEW_COLOR,
                        RayKind::Rejected => REJECTED_COLOR,
                    };
                    let to = v.px(end.x, end.y);
                    root.draw(&PathElement::new(vec![from, to], style_of(c, 1)))?;
                    root.draw(&Circle::new(to, 2, c.filled()))?;
                }
            }
        }
        if let Some(q) = pose {
            let p = v.px(q.1, q.2);
            let (s, c) = q.3.sin_cos();
            let tip = (p.0 + (9.0 * c).round() as i32, p.1 - (9.0 * s).round() as i32);
            root.draw(&PathElement::new(vec![p, tip], style_of(POSE, 3)))?;
            root.draw(&Circle::new(p, 4, POSE.filled()))?;
            root.draw(&Circle::new(p, 2, run.color.filled()))?;
        }
    }
    Ok(())
}

/// The texts of a panel's band: the clock, then per run its label, frame, association
/// time and map size (in doubled pixels: drawn through [`supersampled`]).
fn draw_band<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pl: &Panel,
    runs: &[AnimRun],
    t: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let x = 20;
    root.draw(&Text::new(
        format!("t = {t:.1} s"),
        (x, 30),
        text_style(34.0, style::TEXT),
    ))?;
    for (n, &r) in pl.runs.iter().enumerate() {
        let run = &runs[r];
        let k = run.scans.partition_point(|s| s.time <= t);
        let status = match k.checked_sub(1).map(|k| (k, &run.scans[k])) {
            Some((k, s)) => format!(
                "frame {k}: {} measurements, association {:.3} ms, map {} landmarks",
                s.rays.len(),
                s.assoc_ms,
                s.map_features
            ),
            None => "not started".to_string(),
        };
        let color = shade(run.color, 0.15);
        if pl.runs.len() > 1 {
            let y = 70 + 32 * n as i32;
            root.draw(&Text::new(
                format!("{}  {status}", run.label),
                (x, y),
                text_style(28.0, color),
            ))?;
        } else {
            root.draw(&Text::new(
                run.label.clone(),
                (x + 240, 30),
                text_style(34.0, color),
            ))?;
            root.draw(&Text::new(status, (x, 70), text_style(28.0, style::TEXT)))?;
        }
    }
    Ok(())
}

/// Draws `f` at twice the resolution over the rectangle `(left, top, width, height)` of
/// the RGB canvas `buf` (`w` pixels wide) and box-filters it back: anti-aliased text that
/// reads at small sizes (the bitmap text path drawn at 1× puts a period a pixel low).
fn supersampled(
    buf: &mut [u8],
    w: usize,
    (left, top, rw, rh): (usize, usize, usize, usize),
    f: impl FnOnce(&DrawingArea<Raster<'_>, Shift>) -> Result<()>,
) -> Result<()> {
    let (bw, bh) = (2 * rw, 2 * rh);
    let mut big = vec![0u8; bw * bh * 3];
    for y in 0..bh {
        for x in 0..bw {
            let src = ((top + y / 2) * w + left + x / 2) * 3;
            big[(y * bw + x) * 3..(y * bw + x) * 3 + 3].copy_from_slice(&buf[src..src + 3]);
        }
    }
    {
        let backend = BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut big, (bw as u32, bh as u32))
            .map_err(super::error::draw)?;
        let root = Raster::new(backend).into_drawing_area();
        f(&root)?;
        root.present()?;
    }
    let small = super::figure::downsample(&big, bw, bh, 2);
    for y in 0..rh {
        let dst = ((top + y) * w + left) * 3;
        buf[dst..dst + rw * 3].copy_from_slice(&small[y * rw * 3..(y + 1) * rw * 3]);
    }
    Ok(())
}

/// The global palette: index 255 is the transparent key.
struct Palette {
    rgb: Vec<u8>,
    n: usize,
}

const TRANSPARENT: u8 = 255;

impl Palette {
    fn new(runs: &[AnimRun], background: Option<&[u8]>) -> Palette {
        let mut cols: Vec<[u8; 3]> = Vec::new();
        let mut add = |c: RGBColor| {
            let c = [c.0, c.1, c.2];
            if !cols.contains(&c) {
                cols.push(c);
            }
        };
        for k in 0..=16u32 {
            let v = (k * 255 / 16) as u8;
            add(RGBColor(v, v, v));
        }
        for c in [
            style::TEXT,
            GRID,
            GPS_COLOR,
            POSE,
            MATCHED_COLOR,
            NEW_COLOR,
            REJECTED_COLOR,
            RGBColor(170, 170, 170),
        ] {
            add(c);
        }
        for r in runs {
            add(r.color);
            add(shade(r.color, 0.45));
            add(shade(r.color, 0.2));
            add(tint(r.color, 0.35));
            for t in [0.25, 0.5, 0.75] {
                add(tint(r.color, t));
            }
            // The band's text colour and its anti-aliasing ramp over white.
            let text = shade(r.color, 0.15);
            for t in [0.0, 0.2, 0.4, 0.6, 0.8] {
                add(tint(text, t));
            }
        }
        for c in [MATCHED_COLOR, NEW_COLOR, REJECTED_COLOR] {
            add(tint(c, 0.5));
        }
        let fixed = cols.len().min(200);
        cols.truncate(fixed);
        if let Some(bg) = background {
            // NeuQuant colours of the image as drawn (every 4th pixel), for the rest.
            let mut rgba = Vec::with_capacity(bg.len() / 3);
            for p in bg.chunks_exact(3).step_by(4) {
                rgba.extend_from_slice(&[p[0], p[1], p[2], 255]);
            }
            let k = 255 - fixed;
            let nq = color_quant::NeuQuant::new(10, k, &rgba);
            for c in nq.color_map_rgb().chunks_exact(3) {
                if cols.len() < 255 {
                    cols.push([c[0], c[1], c[2]]);
                }
            }
        }
        let n = cols.len();
        let mut rgb: Vec<u8> = cols.iter().flatten().copied().collect();
        rgb.resize(256 * 3, 0);
        // The transparent key's colour (never matched: only used as the key).
        rgb[765] = 255;
        rgb[766] = 0;
        rgb[767] = 255;
        Palette { rgb, n }
    }

    fn nearest(&self, r: u8, g: u8, b: u8) -> u8 {
        let mut best = (u32::MAX, 0usize);
        for k in 0..self.n {
            let p = &self.rgb[3 * k..3 * k + 3];
            let d = |a: u8, b: u8| (i32::from(a) - i32::from(b)).pow(2) as u32;
            // Weighted towards green, as the eye is.
            let dist = 2 * d(p[0], r) + 4 * d(p[1], g) + 3 * d(p[2], b);
            if dist < best.0 {
                best = (dist, k);
            }
        }
        best.1 as u8
    }
}

/// Nearest palette index of every RGB colour met, memoised (24-bit table).
struct Lut {
    table: Vec<u16>,
}

impl Lut {
    fn new() -> Lut {
        Lut {
            table: vec![u16::MAX; 1 << 24],
        }
    }

    fn index(&mut self, pal: &Palette, r: u8, g: u8, b: u8) -> u8 {
        let key = (usize::from(r) << 16) | (usize::from(g) << 8) | usize::from(b);
        match self.table[key] {
            u16::MAX => {
                let k = pal.nearest(r, g, b);
                self.table[key] = u16::from(k);
                k
            }
            k => k as u8,
        }
    }

    /// Indices of `rgb`, reusing those of `prev_idx` where `rgb` equals `prev_rgb`.
    fn map(&mut self, pal: &Palette, rgb: &[u8], prev: Option<(&[u8], &[u8])>, w: usize, out: &mut Vec<u8>) {
        out.clear();
        for (y, row) in rgb.chunks_exact(3 * w).enumerate() {
            if let Some((prgb, pidx)) = prev {
                if row == &prgb[y * 3 * w..(y + 1) * 3 * w] {
                    out.extend_from_slice(&pidx[y * w..(y + 1) * w]);
                    continue;
                }
            }
            for (x, p) in row.chunks_exact(3).enumerate() {
                let k = match prev {
                    Some((prgb, pidx)) if p == &prgb[(y * w + x) * 3..(y * w + x) * 3 + 3] => pidx[y * w + x],
                    _ => self.index(pal, p[0], p[1], p[2]),
                };
                out.push(k);
            }
        }
    }
}

/// Writes one picture: the whole canvas first, then the rectangle that changed, with its
/// unchanged pixels transparent.
fn write_frame<W: std::io::Write>(
    enc: &mut gif::Encoder<W>,
    idx: &[u8],
    prev: Option<&[u8]>,
    w: usize,
    h: usize,
    delay: u16,
) -> Result<()> {
    let Some(prev) = prev else {
        let f = gif::Frame {
            width: w as u16,
            height: h as u16,
            delay,
            dispose: gif::DisposalMethod::Keep,
            buffer: std::borrow::Cow::Borrowed(idx),
            ..gif::Frame::default()
        };
        enc.write_frame(&f)?;
        return Ok(());
    };
    let (mut x0, mut x1, mut y0, mut y1) = (w, 0usize, h, 0usize);
    for y in 0..h {
        let (a, b) = (&idx[y * w..(y + 1) * w], &prev[y * w..(y + 1) * w]);
        if a == b {
            continue;
        }
        let first = a.iter().zip(b).position(|(p, q)| p != q).unwrap_or(0);
        let last = w
            - 1
            - a.iter()
                .rev()
                .zip(b.iter().rev())
                .position(|(p, q)| p != q)
                .unwrap_or(0);
        x0 = x0.min(first);
        x1 = x1.max(last);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let (left, top, fw, fh, buf) = if x0 > x1 {
        (0, 0, 1, 1, vec![TRANSPARENT])
    } else {
        let (fw, fh) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut buf = Vec::with_capacity(fw * fh);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let k = y * w + x;
                buf.push(if idx[k] == prev[k] { TRANSPARENT } else { idx[k] });
            }
        }
        (x0, y0, fw, fh, buf)
    };
    let f = gif::Frame {
        left: left as u16,
        top: top as u16,
        width: fw as u16,
        height: fh as u16,
        delay,
        dispose: gif::DisposalMethod::Keep,
        transparent: Some(TRANSPARENT),
        buffer: std::borrow::Cow::Owned(buf),
        ..gif::Frame::default()
    };
    enc.write_frame(&f)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picture_times_cover_the_span() {
        assert_eq!(picture_times(0.0, 4.0, 2.0), vec![0.0, 2.0, 4.0]);
        assert_eq!(picture_times(1.0, 4.9, 2.0), vec![1.0, 3.0]);
        assert_eq!(picture_times(1.0, 1.0, 2.0), vec![1.0]);
        assert!(picture_times(2.0, 1.0, 2.0).is_empty());
        assert!(picture_times(0.0, 1.0, 0.0).is_empty());
    }

    #[test]
    fn decision_colours_are_no_methods_colours() {
        let methods: Vec<RGBColor> = ["ocdjcbb", "jcbb", "scnn", "icnn"]
            .iter()
            .filter_map(|m| style::method_color(m))
            .chain(style::EXTRA_COLORS)
            .collect();
        for d in [MATCHED_COLOR, NEW_COLOR, REJECTED_COLOR] {
            assert!(!methods.contains(&d), "{d:?} is a method's colour");
        }
    }

    #[test]
    fn a_stretch_is_drawn_zoomed() {
        // A straight drive from x = 0 to 1000 m; the stretch 100–200 s covers x 100–200 m
        // and its rays reach 30 m.
        let run = AnimRun {
            label: "A".into(),
            color: palette::BLUE,
            trajectory: (0..=1000).map(|k| (k as f64, k as f64, 0.0, 0.0)).collect(),
            scans: (0..=1000)
                .map(|k| AnimScan {
                    time: k as f64,
                    assoc_ms: 0.0,
                    map_features: 0,
                    rays: vec![(30.0, 0.0, RayKind::Matched)],
                })
                .collect(),
            landmarks: Vec::new(),
            removed: 0,
            gps: Vec::new(),
        };
        let all = bounds(std::slice::from_ref(&run), None).expect("box");
        assert_eq!((all.0, all.1), (0.0, 1000.0));
        let part = bounds(std::slice::from_ref(&run), Some((100.0, 200.0))).expect("box");
        assert_eq!(part, (70.0, 230.0, -30.0, 30.0));
    }
}
