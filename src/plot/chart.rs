//! Line and scatter charts on linear or logarithmic axes: the building blocks of every
//! plot (the run plots of this module, and the simulator's).

use std::sync::Arc;

use super::error::Result;
use plotters::coord::Shift;
use plotters::element::{Drawable, PointCollection};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters_backend::{BackendCoord, DrawingErrorKind};

use super::decimate::{self, ToPx};
use super::figure::{render, Draw, Figure, Images, Px};
use super::font::FAMILY;
use super::style;
use crate::data::satellite::Satellite;

/// How a series is drawn. Sizes are in figure pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mark {
    /// A solid line; non-finite points break it.
    Line { width: f64 },
    /// A dashed line. Every dash is a separate SVG element: meant for short series
    /// (reference lines), not for thousands of points.
    Dashed { width: f64 },
    /// Filled discs.
    Dots { radius: f64 },
    /// Hollow circles.
    Rings { radius: f64 },
    /// Diagonal crosses.
    Crosses { size: f64 },
}

/// One series of a chart.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label; an empty name adds no legend entry.
    pub name: String,
    /// Points in data units, in drawing order. A non-finite point breaks a line.
    pub points: Vec<(f64, f64)>,
    /// Stroke or fill colour (see [`palette`](super::palette)).
    pub color: RGBColor,
    pub mark: Mark,
}

impl Series {
    /// A solid line 1.5 px wide.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Series {
            name: name.into(),
            points,
            color,
            mark: Mark::Line { width: 1.5 },
        }
    }

    /// The same series drawn with another mark.
    pub fn with_mark(mut self, mark: Mark) -> Self {
        self.mark = mark;
        self
    }
}

/// A text drawn at a point of the data (clipped to the plotting area): a name beside a
/// marker.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// Position in data units.
    pub x: f64,
    pub y: f64,
    pub text: String,
    pub color: RGBColor,
    /// Font size in figure pixels.
    pub size: f64,
    /// Offset of the text's left end (centred vertically) from the point, in figure
    /// pixels (y down).
    pub dx: f64,
    pub dy: f64,
}

/// A horizontal reference line across the whole chart, with a legend entry.
#[derive(Clone, Debug, PartialEq)]
pub struct HLine {
    /// Height in data units (before any log transform).
    pub y: f64,
    /// Legend label ("214 ms budget"); empty: no legend entry.
    pub label: String,
    /// Drawn dashed, 2 px wide, in this colour.
    pub color: RGBColor,
}

/// Where the legend goes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Legend {
    /// The corner of the plotting area covering the fewest data points.
    #[default]
    Auto,
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
    Hidden,
}

/// A chart of series against a linear x axis and a linear or log y axis.
///
/// ```
/// use vpslam::plot::{line_plot, HLine, LinePlot, Series, palette};
///
/// let mut spec = LinePlot::new("Time per step", "step", "time (ms)");
/// spec.log_y = true; // values below `y_floor` (1e-3 by default) are drawn at the floor
/// spec.series.push(Series::line(
///     "method",
///     (0..100).map(|k| (k as f64, 0.01 * (k as f64).powi(2))).collect(),
///     palette::BLUE,
/// ));
/// spec.hlines.push(HLine { y: 50.0, label: "50 ms budget".into(), color: palette::BLACK });
/// let fig = line_plot(&spec)?;
/// assert!(fig.png.starts_with(b"\x89PNG"));
/// assert!(fig.svg.contains("50 ms budget"));
/// # Ok::<(), vpslam::plot::PlotError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct LinePlot {
    /// Drawn centred above the chart (as a caption when the plot is a panel of
    /// [`Stacked`]); empty: no title band.
    pub title: String,
    /// Axis labels, with units.
    pub x_label: String,
    pub y_label: String,
    /// Drawn in order (later on top); the legend lists the named ones in this order.
    pub series: Vec<Series>,
    /// Logarithmic y axis (decades; default off).
    pub log_y: bool,
    /// Smallest value drawn on a log axis (default 1e-3): smaller values, zero included,
    /// are drawn at the floor and the y label says so.
    pub y_floor: f64,
    /// Make the linear y range include zero (default on: counts and errors).
    pub y_from_zero: bool,
    /// Horizontal reference lines, drawn over the series (default none).
    pub hlines: Vec<HLine>,
    /// Fixed ranges (data units); `None`: fitted to the data (default).
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    /// Default [`Legend::Auto`].
    pub legend: Legend,
    /// Figure size in pixels (default 1200×675).
    pub size: (u32, u32),
}

impl LinePlot {
    /// An empty chart with the defaults documented on the fields.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        LinePlot {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            log_y: false,
            y_floor: 1e-3,
            y_from_zero: true,
            hlines: Vec::new(),
            x_range: None,
            y_range: None,
            legend: Legend::Auto,
            size: (1200, 675),
        }
    }
}

/// A scatter/path chart in one unit on both axes (metres) with equal aspect ratio: a
/// metre is as long on x as on y.
#[derive(Clone, Debug, PartialEq)]
pub struct XyPlot {
    /// Drawn centred above the chart; empty: no title band.
    pub title: String,
    /// Axis labels, with units (the same unit on both).
    pub x_label: String,
    pub y_label: String,
    /// Drawn in order (later on top); the legend lists the named ones in this order.
    pub series: Vec<Series>,
    /// Default [`Legend::Auto`].
    pub legend: Legend,
    /// Figure size in pixels (default 1200×950).
    pub size: (u32, u32),
    /// A georeferenced image drawn under the grid and the series, clipped to the
    /// plotting area (default none). The axes are fitted to the series, not to it.
    pub backdrop: Option<Arc<Satellite>>,
}

impl XyPlot {
    /// An empty chart with the defaults documented on the fields.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        XyPlot {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            legend: Legend::Auto,
            size: (1200, 950),
            backdrop: None,
        }
    }
}

/// Panels stacked vertically under one title, sharing nothing but the figure.
#[derive(Clone, Debug, PartialEq)]
pub struct Stacked {
    /// The figure's title, above all panels.
    pub title: String,
    /// The panels, top to bottom; each panel's title is drawn as its caption and its
    /// `size` is ignored.
    pub panels: Vec<LinePlot>,
    /// Figure size in pixels.
    pub size: (u32, u32),
}

/// Renders a line chart (PNG and SVG).
pub fn line_plot(spec: &LinePlot) -> Result<Figure> {
    render(spec)
}

/// Renders an equal-aspect scatter/path chart (PNG and SVG).
pub fn xy_plot(spec: &XyPlot) -> Result<Figure> {
    render(spec)
}

/// Renders stacked panels (PNG and SVG).
pub fn stacked_plot(spec: &Stacked) -> Result<Figure> {
    render(spec)
}

// Layout, in figure pixels.
pub(crate) const TITLE_FONT: f64 = 27.0;
pub(crate) const CAPTION_FONT: f64 = 22.0;
pub(crate) const AXIS_FONT: f64 = 21.0;
pub(crate) const TICK_FONT: f64 = 18.0;
pub(crate) const LEGEND_FONT: f64 = 18.0;
const TITLE_H: f64 = 46.0;
const CAPTION_H: f64 = 34.0;
const MARGIN: f64 = 10.0;
const MARGIN_RIGHT: f64 = 30.0;
const X_LABEL_AREA: f64 = 64.0;
const Y_LABEL_AREA: f64 = 92.0;

/// Draws a title centred at the top of `area` and returns the area below it.
pub(crate) fn titled<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    px: Px,
    title: &str,
    font: f64,
    height: f64,
) -> Result<DrawingArea<DB, Shift>>
where
    DB::ErrorType: 'static,
{
    if title.is_empty() {
        return Ok(area.clone());
    }
    let (w, _) = area.dim_in_pixel();
    let st = (FAMILY, px.f(font))
        .into_font()
        .color(&style::TEXT)
        .pos(Pos::new(HPos::Center, VPos::Center));
    area.draw(&Text::new(
        title.to_string(),
        (w as i32 / 2, px.i(height / 2.0 + 2.0)),
        st,
    ))?;
    Ok(area.split_vertically(px.i(height)).1)
}

/// The axes to draw: what the line, xy and stacked charts have in common.
pub(crate) struct Axes<'a> {
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: &'a [Series],
    pub hlines: &'a [HLine],
    pub log_y: bool,
    pub y_floor: f64,
    pub y_from_zero: bool,
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    pub equal_aspect: bool,
    pub legend: Legend,
    pub backdrop: Option<&'a Satellite>,
    /// Texts at data points, drawn over the series.
    pub labels: &'a [Label],
}

impl<'a> Axes<'a> {
    fn of_line(p: &'a LinePlot) -> Self {
        Axes {
            x_label: &p.x_label,
            y_label: &p.y_label,
            series: &p.series,
            hlines: &p.hlines,
            log_y: p.log_y,
            y_floor: p.y_floor,
            y_from_zero: p.y_from_zero,
            x_range: p.x_range,
            y_range: p.y_range,
            equal_aspect: false,
            legend: p.legend,
            backdrop: None,
            labels: &[],
        }
    }
}

/// An RGB bitmap at a pixel position of an area.
struct Bitmap<'b> {
    pos: BackendCoord,
    size: (u32, u32),
    rgb: &'b [u8],
}

impl<'c> PointCollection<'c, BackendCoord> for &'c Bitmap<'_> {
    type Point = &'c BackendCoord;
    type IntoIter = std::iter::Once<&'c BackendCoord>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.pos)
    }
}

impl<DB: DrawingBackend> Drawable<DB> for Bitmap<'_> {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut pos: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        match pos.next() {
            Some(p) => backend.blit_bitmap(p, self.size, self.rgb),
            None => Ok(()),
        }
    }
}

/// The chart plotters builds on an area: data coordinates in `f64` on both axes.
pub(crate) type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Draws `sat` under the plotting area of `chart` (data ranges `x`, `y`): blitted into a
/// bitmap, or as an `<image>` collected for the SVG.
fn draw_backdrop<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    chart: &Chart<'_, DB>,
    (x, y): ((f64, f64), (f64, f64)),
    sat: &Satellite,
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let plot = chart.plotting_area();
    let (l, t) = plot.get_base_pixel();
    let (pw, ph) = plot.dim_in_pixel();
    let (X0, Y0) = chart.backend_coord(&(x.0, y.1));
    let (X1, Y1) = chart.backend_coord(&(x.1, y.0));
    let kx = f64::from(X1 - X0) / (x.1 - x.0);
    let ky = f64::from(Y1 - Y0) / (y.1 - y.0);
    if !(kx > 0.0 && ky > 0.0 && pw > 0 && ph > 0) {
        return Ok(());
    }
    match px.images {
        Images::Blit => {
            let rgb = sat.fill_rgb((pw, ph), |i, j| {
                (
                    x.0 + (f64::from(l) + i - f64::from(X0)) / kx,
                    y.1 - (f64::from(t) + j - f64::from(Y0)) / ky,
                )
            });
            let base = area.get_base_pixel();
            area.draw(&Bitmap {
                pos: (l - base.0, t - base.1),
                size: (pw, ph),
                rgb: &rgb,
            })?;
        }
        Images::Svg(out) => {
            let to_svg = (kx, f64::from(X0) - kx * x.0, ky, f64::from(Y0) + ky * y.1);
            let clip = (
                f64::from(l),
                f64::from(t),
                f64::from(l) + f64::from(pw),
                f64::from(t) + f64::from(ph),
            );
            out.borrow_mut().push(sat.svg_element(to_svg, clip));
        }
    }
    Ok(())
}

/// Span `(lo, hi)` of the finite values, if any.
fn span(v: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    v.filter(|x| x.is_finite()).fold(None, |acc, x| match acc {
        None => Some((x, x)),
        Some((lo, hi)) => Some((lo.min(x), hi.max(x))),
    })
}

/// Widens a degenerate range to a visible one.
fn widen(r: (f64, f64)) -> (f64, f64) {
    if r.1 - r.0 > 1e-12 * r.0.abs().max(r.1.abs()).max(1e-300) {
        r
    } else {
        let d = (r.0.abs() * 0.05).max(0.5);
        (r.0 - d, r.1 + d)
    }
}

fn pad(r: (f64, f64), frac: f64) -> (f64, f64) {
    let d = (r.1 - r.0) * frac;
    (r.0 - d, r.1 + d)
}

/// Tick label of a linear axis: at most 6 significant decimals, no trailing zeros.
pub(crate) fn fmt_tick(v: &f64) -> String {
    let s = format!("{:.6}", v);
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// Tick label of a log axis whose coordinate is `log10(value)`.
fn fmt_decade(v: &f64) -> String {
    let k = v.round();
    if (v - k).abs() > 1e-6 {
        return format!("{:.3}", 10f64.powf(*v));
    }
    if (-4.0..=5.0).contains(&k) {
        fmt_tick(&10f64.powi(k as i32))
    } else {
        format!("1e{}", k as i32)
    }
}

/// Where the legend covers the fewest points of `series` and no reference line at heights
/// `hlines`: one of the four corners (upper right on ties, then upper left, lower right,
/// lower left), or the middle of the right or left side when every corner holds data or a
/// line (the association-time plot: data below, the budget line above).
fn emptiest_corner(
    series: &[Vec<(f64, f64)>],
    hlines: &[f64],
    x: (f64, f64),
    y: (f64, f64),
) -> SeriesLabelPosition {
    let (fx, fy) = (0.42, 0.38);
    let xl = x.0 + fx * (x.1 - x.0);
    let xr = x.1 - fx * (x.1 - x.0);
    let yb = y.0 + fy * (y.1 - y.0);
    let yt = y.1 - fy * (y.1 - y.0);
    // The middle band: as tall as a corner, centred.
    let (ym0, ym1) = (y.0 + 0.31 * (y.1 - y.0), y.1 - 0.31 * (y.1 - y.0));
    let mut count = [0usize; 6]; // UR, UL, LR, LL, MR, ML
    for p in series.iter().flatten() {
        let (right, left, top, bottom) = (p.0 >= xr, p.0 <= xl, p.1 >= yt, p.1 <= yb);
        let middle = p.1 >= ym0 && p.1 <= ym1;
        count[0] += (right && top) as usize;
        count[1] += (left && top) as usize;
        count[2] += (right && bottom) as usize;
        count[3] += (left && bottom) as usize;
        count[4] += (right && middle) as usize;
        count[5] += (left && middle) as usize;
    }
    // A reference line under the legend hides what it is for: worse than any data.
    let all: usize = series.iter().map(Vec::len).sum::<usize>() + 1;
    for &h in hlines {
        let (top, bottom, middle) = (h >= yt, h <= yb, h >= ym0 && h <= ym1);
        for (k, crossed) in [top, top, bottom, bottom, middle, middle].into_iter().enumerate() {
            if crossed {
                count[k] += all;
            }
        }
    }
    // The sides' middles only when no corner is free of lines and data.
    let corners_best = (0..4).min_by_key(|&k| (count[k], k)).unwrap_or(0);
    let best = if count[corners_best] == 0 {
        corners_best
    } else {
        (0..6).min_by_key(|&k| (count[k], k)).unwrap_or(0)
    };
    [
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
        SeriesLabelPosition::MiddleRight,
        SeriesLabelPosition::MiddleLeft,
    ][best]
        .clone()
}

fn shape(color: RGBColor, width: u32, filled: bool) -> ShapeStyle {
    ShapeStyle {
        color: color.to_rgba(),
        filled,
        stroke_width: width,
    }
}

/// The y transform of a chart: `log10` on a log axis, values below the floor drawn at it
/// (and remembered, for the axis label).
struct YScale {
    log: bool,
    floor: f64,
    /// Some value was below the floor.
    clamped: bool,
}

impl YScale {
    fn of(ax: &Axes) -> Self {
        let floor = if ax.y_floor.is_finite() && ax.y_floor > 0.0 {
            ax.y_floor
        } else {
            1e-3
        };
        YScale {
            log: ax.log_y,
            floor,
            clamped: false,
        }
    }

    /// `y` in plotting coordinates.
    fn apply(&mut self, y: f64) -> f64 {
        if !self.log || !y.is_finite() {
            return y;
        }
        if y < self.floor {
            self.clamped = true;
        }
        y.max(self.floor).log10()
    }
}

/// The x range: the user's when valid, else fitted to the data (padded on an
/// equal-aspect chart).
fn x_range(ax: &Axes, data: &[Vec<(f64, f64)>]) -> (f64, f64) {
    let xs = span(data.iter().flatten().map(|p| p.0));
    match ax.x_range {
        Some(r) if r.0.is_finite() && r.1.is_finite() && r.1 > r.0 => r,
        _ => {
            let r = widen(xs.unwrap_or((0.0, 1.0)));
            if ax.equal_aspect {
                pad(r, 0.04)
            } else {
                r
            }
        }
    }
}

/// The y range in plotting coordinates: the user's when valid, else whole decades on a
/// log axis, else fitted to the data and the reference lines (from zero when asked).
fn y_range(ax: &Axes, data: &[Vec<(f64, f64)>], hl: &[f64], ty: &mut YScale) -> (f64, f64) {
    let ys = span(data.iter().flatten().map(|p| p.1).chain(hl.iter().copied()));
    let user_y = ax
        .y_range
        .map(|r| {
            if ax.log_y {
                (ty.apply(r.0), ty.apply(r.1))
            } else {
                r
            }
        })
        .filter(|r| r.0.is_finite() && r.1.is_finite() && r.1 > r.0);
    match user_y {
        Some(r) => r,
        None if ax.log_y => {
            let r = ys.unwrap_or((0.0, 1.0));
            let (lo, hi) = (r.0.floor(), r.1.ceil());
            (lo, if hi > lo { hi } else { lo + 1.0 })
        }
        None => {
            let mut r = ys.unwrap_or((0.0, 1.0));
            if ax.y_from_zero {
                r = (r.0.min(0.0), r.1.max(0.0));
            }
            let r = widen(r);
            let p = pad(r, 0.05);
            // Keep a zero baseline at zero.
            let lo = if ax.y_from_zero && r.0 == 0.0 { 0.0 } else { p.0 };
            let hi = if ax.y_from_zero && r.1 == 0.0 { 0.0 } else { p.1 };
            (lo, hi)
        }
    }
}

/// The ranges widened about their centres so that a metre is as many pixels on both axes
/// in a plotting area of `pw` × `ph` pixels.
fn equal_aspect(x: (f64, f64), y: (f64, f64), pw: f64, ph: f64) -> ((f64, f64), (f64, f64)) {
    let m = ((x.1 - x.0) / pw).max((y.1 - y.0) / ph);
    let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
    (
        (cx - m * pw / 2.0, cx + m * pw / 2.0),
        (cy - m * ph / 2.0, cy + m * ph / 2.0),
    )
}

/// Each series thinned to what shows at the chart's resolution: lines simplified within
/// half a pixel (their breaks kept), markers merged within a pixel.
fn thin_series(series: &[Series], data: &[Vec<(f64, f64)>], to_px: &ToPx) -> Vec<Vec<(f64, f64)>> {
    series
        .iter()
        .zip(data)
        .map(|(s, d)| match s.mark {
            Mark::Line { .. } | Mark::Dashed { .. } => {
                let mut out = Vec::new();
                for seg in decimate::segments(d) {
                    if !out.is_empty() {
                        out.push((f64::NAN, f64::NAN));
                    }
                    out.extend(decimate::thin_line(seg, to_px, 0.5));
                }
                out
            }
            _ => decimate::thin_markers(d, to_px, 1.0),
        })
        .collect()
}

/// Draws the axes, their labels, ticks and the major grid. `plot` is the plotting area's
/// size in backend pixels, `y` the y range (the tick count of a log axis follows it).
fn draw_mesh<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    ax: &Axes,
    ty: &YScale,
    px: Px,
    (pw, ph): (f64, f64),
    y: (f64, f64),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let y_desc = if ty.clamped {
        format!(
            "{} [values < {} drawn at {}]",
            ax.y_label,
            fmt_tick(&ty.floor),
            fmt_tick(&ty.floor)
        )
    } else {
        ax.y_label.to_string()
    };
    let n_x = ((pw / px.scale) / 110.0).round().clamp(2.0, 14.0) as usize;
    let n_y = if ax.log_y {
        ((y.1 - y.0).round() as usize + 1).clamp(2, 12)
    } else {
        ((ph / px.scale) / 60.0).round().clamp(2.0, 12.0) as usize
    };
    let y_fmt: &dyn Fn(&f64) -> String = if ax.log_y { &fmt_decade } else { &fmt_tick };
    let mut mesh = chart.configure_mesh();
    if !ax.x_label.is_empty() {
        mesh.x_desc(ax.x_label);
    }
    if !y_desc.is_empty() {
        mesh.y_desc(y_desc);
    }
    mesh.axis_desc_style((FAMILY, px.f(AXIS_FONT)).into_font().color(&style::TEXT))
        .label_style((FAMILY, px.f(TICK_FONT)).into_font().color(&style::TEXT))
        .bold_line_style(shape(style::GRID, px.u(1.0), false))
        .light_line_style(TRANSPARENT)
        .axis_style(shape(style::AXIS, px.u(1.2), false))
        .set_all_tick_mark_size(px.i(6.0))
        .x_labels(n_x)
        .y_labels(n_y)
        .x_label_formatter(&fmt_tick)
        .y_label_formatter(y_fmt)
        .draw()?;
    Ok(())
}

/// The minor grid of a log axis: 2…9 × each decade of `y` (across `x`).
fn draw_minor_grid<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    x: (f64, f64),
    y: (f64, f64),
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let minor = shape(style::GRID_MINOR, px.u(1.0), false);
    let mut d = y.0.floor();
    while d < y.1 {
        for k in 2..=9 {
            let v = d + (k as f64).log10();
            if v > y.0 && v < y.1 {
                chart.draw_series(std::iter::once(PathElement::new(vec![(x.0, v), (x.1, v)], minor)))?;
            }
        }
        d += 1.0;
    }
    Ok(())
}

/// Length of a legend entry's line (backend pixels).
fn legend_len(px: Px) -> i32 {
    px.i(28.0)
}

/// Adds the legend entry of a named series: an empty series carrying its swatch.
fn add_legend_entry<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>, s: &Series, px: Px) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let legend_len = legend_len(px);
    let anno = chart
        .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
        .label(s.name.clone());
    let c = s.color;
    match s.mark {
        Mark::Line { width } => {
            let st = shape(c, px.u(width.max(2.0)), false);
            anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + legend_len, y)], st));
        }
        Mark::Dashed { width } => {
            let st = shape(c, px.u(width.max(2.0)), false);
            let (a, b) = (legend_len * 2 / 5, legend_len * 3 / 5);
            anno.legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (a, 0)], st)
                    + PathElement::new(vec![(b, 0), (legend_len, 0)], st)
            });
        }
        Mark::Dots { radius } => {
            let r = px.i(radius.max(3.0));
            anno.legend(move |(x, y)| Circle::new((x + legend_len / 2, y), r, c.filled()));
        }
        Mark::Rings { radius } => {
            let (r, st) = (px.i(radius.max(3.0)), shape(c, px.u(1.2), false));
            anno.legend(move |(x, y)| Circle::new((x + legend_len / 2, y), r, st));
        }
        Mark::Crosses { size } => {
            let (r, st) = (px.i(size.max(3.5)), shape(c, px.u(1.5), false));
            anno.legend(move |(x, y)| Cross::new((x + legend_len / 2, y), r, st));
        }
    }
    Ok(())
}

/// Draws the points `pts` (plotting coordinates, thinned) of series `s` with its mark.
fn draw_marks<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    s: &Series,
    pts: &[(f64, f64)],
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    match s.mark {
        Mark::Line { width } => {
            let st = shape(s.color, px.u(width), false);
            for seg in decimate::segments(pts) {
                if let [p] = seg {
                    // A lone point of a line is a dot, not nothing.
                    chart.draw_series(std::iter::once(Circle::new(
                        *p,
                        px.i(width.max(2.0)),
                        s.color.filled(),
                    )))?;
                } else {
                    chart.draw_series(LineSeries::new(seg.iter().copied(), st))?;
                }
            }
        }
        Mark::Dashed { width } => {
            let st = shape(s.color, px.u(width), false);
            for seg in decimate::segments(pts) {
                chart.draw_series(DashedLineSeries::new(
                    seg.iter().copied(),
                    px.i(8.0),
                    px.i(5.0),
                    st,
                ))?;
            }
        }
        Mark::Dots { radius } => {
            let (r, st) = (px.i(radius), s.color.filled());
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, r, st)))?;
        }
        Mark::Rings { radius } => {
            let (r, st) = (px.i(radius), shape(s.color, px.u(1.0), false));
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, r, st)))?;
        }
        Mark::Crosses { size } => {
            let (r, st) = (px.i(size), shape(s.color, px.u(1.2), false));
            chart.draw_series(pts.iter().map(|&p| Cross::new(p, r, st)))?;
        }
    }
    Ok(())
}

/// Draws the texts of `labels` that lie inside the ranges.
fn draw_labels<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    labels: &[Label],
    x: (f64, f64),
    y: (f64, f64),
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    for l in labels {
        let inside = l.x >= x.0 && l.x <= x.1 && l.y >= y.0 && l.y <= y.1;
        if !inside || l.text.is_empty() {
            continue;
        }
        let st = (FAMILY, px.f(l.size))
            .into_font()
            .color(&l.color)
            .pos(Pos::new(HPos::Left, VPos::Center));
        chart.draw_series(std::iter::once(
            EmptyElement::at((l.x, l.y)) + Text::new(l.text.clone(), (px.i(l.dx), px.i(l.dy)), st),
        ))?;
    }
    Ok(())
}

/// Draws the reference lines at heights `hl` (plotting coordinates) that lie inside `y`,
/// with their legend entries.
fn draw_hlines<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    hlines: &[HLine],
    hl: &[f64],
    x: (f64, f64),
    y: (f64, f64),
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    for (h, &v) in hlines.iter().zip(hl) {
        if !(v.is_finite() && v >= y.0 && v <= y.1) {
            continue;
        }
        let st = shape(h.color, px.u(2.0), false);
        let anno = chart.draw_series(DashedLineSeries::new(
            [(x.0, v), (x.1, v)],
            px.i(10.0),
            px.i(6.0),
            st,
        ))?;
        if !h.label.is_empty() {
            let legend_len = legend_len(px);
            let (a, b) = (legend_len * 2 / 5, legend_len * 3 / 5);
            anno.label(h.label.clone()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (a, 0)], st)
                    + PathElement::new(vec![(b, 0), (legend_len, 0)], st)
            });
        }
    }
    Ok(())
}

/// Draws the legend box of the named series and reference lines, where `ax.legend` says
/// (the emptiest corner of the thinned data `thin` and the lines `hl` for
/// [`Legend::Auto`]).
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    ax: &Axes,
    thin: &[Vec<(f64, f64)>],
    hl: &[f64],
    (x, y): ((f64, f64), (f64, f64)),
    px: Px,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let has_legend =
        ax.series.iter().any(|s| !s.name.is_empty()) || ax.hlines.iter().any(|h| !h.label.is_empty());
    if !has_legend || ax.legend == Legend::Hidden {
        return Ok(());
    }
    let pos = match ax.legend {
        Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
        Legend::UpperRight => SeriesLabelPosition::UpperRight,
        Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
        Legend::LowerRight => SeriesLabelPosition::LowerRight,
        _ => emptiest_corner(thin, hl, x, y),
    };
    chart
        .configure_series_labels()
        .position(pos)
        .label_font((FAMILY, px.f(LEGEND_FONT)).into_font().color(&style::TEXT))
        .background_style(WHITE.mix(0.9).filled())
        .border_style(shape(style::LEGEND_BORDER, px.u(1.0), false))
        .margin(px.u(10.0))
        .legend_area_size(px.u(40.0))
        .draw()?;
    Ok(())
}

/// Draws one chart (axes, grid, series, reference lines, legend) filling `area`.
pub(crate) fn draw_axes<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, px: Px, ax: &Axes) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // Data in plotting coordinates (log10 on a log axis), and the ranges.
    let mut ty = YScale::of(ax);
    let data: Vec<Vec<(f64, f64)>> = ax
        .series
        .iter()
        .map(|s| s.points.iter().map(|&(x, y)| (x, ty.apply(y))).collect())
        .collect();
    let hl: Vec<f64> = ax.hlines.iter().map(|h| ty.apply(h.y)).collect();
    let mut x = x_range(ax, &data);
    let mut y = y_range(ax, &data, &hl, &mut ty);

    // Plotting area in backend pixels, as the chart builder will lay it out.
    let (aw, ah) = area.dim_in_pixel();
    let pw = (aw as f64 - px.f(MARGIN + MARGIN_RIGHT + Y_LABEL_AREA)).max(10.0);
    let ph = (ah as f64 - px.f(2.0 * MARGIN + X_LABEL_AREA)).max(10.0);
    if ax.equal_aspect {
        // One metre per the same number of pixels on both axes.
        (x, y) = equal_aspect(x, y, pw, ph);
    }
    let to_px = ToPx {
        x0: x.0,
        sx: pw / px.scale / (x.1 - x.0),
        y0: y.0,
        sy: ph / px.scale / (y.1 - y.0),
    };
    let thin = thin_series(ax.series, &data, &to_px);

    let mut chart = ChartBuilder::on(area)
        .margin_top(px.i(MARGIN))
        .margin_bottom(px.i(MARGIN))
        .margin_left(px.i(MARGIN))
        .margin_right(px.i(MARGIN_RIGHT))
        .x_label_area_size(px.i(X_LABEL_AREA))
        .y_label_area_size(px.i(Y_LABEL_AREA))
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    if let Some(sat) = ax.backdrop {
        draw_backdrop(area, &chart, (x, y), sat, px)?;
    }
    draw_mesh(&mut chart, ax, &ty, px, (pw, ph), y)?;
    if ax.log_y && y.1 - y.0 <= 8.0 {
        draw_minor_grid(&mut chart, x, y, px)?;
    }
    for (s, pts) in ax.series.iter().zip(&thin) {
        // The legend entry first (an empty series carries it), then the data.
        if !s.name.is_empty() {
            add_legend_entry(&mut chart, s, px)?;
        }
        draw_marks(&mut chart, s, pts, px)?;
    }
    draw_labels(&mut chart, ax.labels, x, y, px)?;
    draw_hlines(&mut chart, ax.hlines, &hl, x, y, px)?;
    draw_legend(&mut chart, ax, &thin, &hl, (x, y), px)
}

impl Draw for LinePlot {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = titled(root, px, &self.title, TITLE_FONT, TITLE_H)?;
        draw_axes(&area, px, &Axes::of_line(self))
    }
}

impl Draw for XyPlot {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = titled(root, px, &self.title, TITLE_FONT, TITLE_H)?;
        let ax = Axes {
            x_label: &self.x_label,
            y_label: &self.y_label,
            series: &self.series,
            hlines: &[],
            log_y: false,
            y_floor: 1e-3,
            y_from_zero: false,
            x_range: None,
            y_range: None,
            equal_aspect: true,
            legend: self.legend,
            backdrop: self.backdrop.as_deref(),
            labels: &[],
        };
        draw_axes(&area, px, &ax)
    }
}

impl Draw for Stacked {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = titled(root, px, &self.title, TITLE_FONT, TITLE_H)?;
        if self.panels.is_empty() {
            return Ok(());
        }
        for (panel, sub) in self.panels.iter().zip(area.split_evenly((self.panels.len(), 1))) {
            let sub = titled(&sub, px, &panel.title, CAPTION_FONT, CAPTION_H)?;
            draw_axes(&sub, px, &Axes::of_line(panel))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_short_and_exact() {
        assert_eq!(fmt_tick(&0.30000000000000004), "0.3");
        assert_eq!(fmt_tick(&-0.0), "0");
        assert_eq!(fmt_tick(&7000.0), "7000");
        assert_eq!(fmt_tick(&-12.5), "-12.5");
        assert_eq!(fmt_decade(&-3.0), "0.001");
        assert_eq!(fmt_decade(&2.0), "100");
        assert_eq!(fmt_decade(&-7.0), "1e-7");
    }

    #[test]
    fn legend_avoids_the_data() {
        // Points crowd the upper right: the legend goes to the (empty) upper left.
        let pts = vec![vec![(0.9, 0.9), (0.95, 0.8), (0.1, 0.1), (0.9, 0.1)]];
        assert_eq!(
            emptiest_corner(&pts, &[], (0.0, 1.0), (0.0, 1.0)),
            SeriesLabelPosition::UpperLeft
        );
        // Data below and a reference line across the top (the association time and its
        // budget): the legend goes to the middle of the right side, over neither.
        let low: Vec<(f64, f64)> = (0..100).map(|k| (k as f64 / 100.0, 0.1)).collect();
        assert_eq!(
            emptiest_corner(&[low], &[0.9], (0.0, 1.0), (0.0, 1.0)),
            SeriesLabelPosition::MiddleRight
        );
    }

    #[test]
    fn degenerate_ranges_are_widened() {
        let r = widen((5.0, 5.0));
        assert!(r.0 < 5.0 && r.1 > 5.0);
        assert_eq!(widen((0.0, 2.0)), (0.0, 2.0));
    }
}
