//! Bar charts: one slot per category, its bars stacked or side by side.

use super::error::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::chart::{fmt_tick, titled, Chart, Legend, AXIS_FONT, LEGEND_FONT, TICK_FONT, TITLE_FONT};
use super::figure::{render, Draw, Figure, Px};
use super::font::FAMILY;
use super::style::{self, luminance, tint};

/// One quantity of every category (e.g. "association time").
#[derive(Clone, Debug, PartialEq)]
pub struct BarStack {
    /// Legend label (with a swatch of the tint on grey); empty: no legend entry.
    pub name: String,
    /// One value per category; negative and non-finite values are drawn as 0.
    pub values: Vec<f64>,
    /// The fill: the category's colour mixed with white by this much (0 = the colour,
    /// 1 = white), so the stacks of one category share its hue.
    pub tint: f64,
}

/// How the stacks of a category are laid out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BarLayout {
    /// On top of each other, the first at the bottom (default).
    #[default]
    Stacked,
    /// Side by side, in order.
    Grouped,
}

/// A bar chart.
#[derive(Clone, Debug, PartialEq)]
pub struct BarPlot {
    /// Drawn centred above the chart; empty: no title band.
    pub title: String,
    /// Under the category names; empty (default for the run plots): none.
    pub x_label: String,
    /// With units.
    pub y_label: String,
    /// Category names (under the slots) and colours.
    pub categories: Vec<(String, RGBColor)>,
    /// The quantities, bottom to top (stacked) or left to right (grouped).
    pub stacks: Vec<BarStack>,
    /// Default [`BarLayout::Stacked`].
    pub layout: BarLayout,
    /// Write the values on the bars with this many decimals followed by `value_unit`
    /// (default `Some(2)`); stacked bars get their total on top and each part inside
    /// when it is tall enough.
    pub value_decimals: Option<usize>,
    /// Appended to the values ("" by default; " s" for seconds).
    pub value_unit: String,
    /// Default upper right ([`Legend::Auto`] means upper right here).
    pub legend: Legend,
    /// Figure size in pixels (default 1000×700).
    pub size: (u32, u32),
}

impl BarPlot {
    /// An empty chart with the defaults documented on the fields.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        BarPlot {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            categories: Vec::new(),
            stacks: Vec::new(),
            layout: BarLayout::Stacked,
            value_decimals: Some(2),
            value_unit: String::new(),
            legend: Legend::UpperRight,
            size: (1000, 700),
        }
    }
}

/// Renders a bar chart (PNG and SVG).
pub fn bar_plot(spec: &BarPlot) -> Result<Figure> {
    render(spec)
}

fn value(v: Option<&f64>) -> f64 {
    match v {
        Some(&v) if v.is_finite() && v > 0.0 => v,
        _ => 0.0,
    }
}

/// A legend swatch: the stack's tint of a neutral grey.
const SWATCH: RGBColor = RGBColor(80, 80, 80);

impl Draw for BarPlot {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = titled(root, px, &self.title, TITLE_FONT, 46.0)?;
        let x = (-0.5, self.categories.len().max(1) as f64 - 0.5);
        let mut chart = ChartBuilder::on(&area)
            .margin(px.i(10.0))
            .margin_right(px.i(30.0))
            .x_label_area_size(px.i(self.x_area()))
            .y_label_area_size(px.i(92.0))
            .build_cartesian_2d(x.0..x.1, 0.0..self.y_max())?;
        self.draw_mesh(&mut chart, px)?;
        self.draw_category_names(&area, &chart, px)?;
        for (c, (_, color)) in self.categories.iter().enumerate() {
            self.draw_category(&mut chart, c, *color, px)?;
        }
        self.draw_legend(&mut chart, px)
    }
}

/// Width of a category's slot (its bars side by side share it), in slots.
const SLOT: f64 = 0.7;

impl BarPlot {
    /// Height of the band under the chart for the category names and the x label (figure
    /// pixels).
    fn x_area(&self) -> f64 {
        if self.x_label.is_empty() {
            44.0
        } else {
            70.0
        }
    }

    /// The top of the y axis: the tallest bar with headroom above it for its value and
    /// the legend.
    fn y_max(&self) -> f64 {
        let top = (0..self.categories.len())
            .map(|c| {
                let vals = self.stacks.iter().map(|s| value(s.values.get(c)));
                match self.layout {
                    BarLayout::Stacked => vals.sum::<f64>(),
                    BarLayout::Grouped => vals.fold(0.0, f64::max),
                }
            })
            .fold(0.0, f64::max);
        // Headroom above the tallest bar for its value and the legend (figure pixels).
        let ph = f64::from(self.size.1) - 46.0 - 20.0 - self.x_area();
        let named = self.stacks.iter().filter(|s| !s.name.is_empty()).count();
        let legend_h = if self.legend == Legend::Hidden || named == 0 {
            0.0
        } else {
            named as f64 * LEGEND_FONT * 1.3 + 30.0
        };
        let room = legend_h
            + if self.value_decimals.is_some() {
                TICK_FONT + 12.0
            } else {
                0.0
            }
            + 8.0;
        let f = (room / ph.max(1.0)).clamp(0.05, 0.5);
        if top > 0.0 {
            top / (1.0 - f)
        } else {
            1.0
        }
    }

    /// A bar's value as written on the chart ("" without `value_decimals`).
    fn value_text(&self, v: f64) -> String {
        match self.value_decimals {
            Some(d) => format!("{v:.d$}{}", self.value_unit),
            None => String::new(),
        }
    }

    /// Draws the axes, the labels, the y ticks and the horizontal grid.
    fn draw_mesh<'a, DB: DrawingBackend + 'a>(&self, chart: &mut Chart<'a, DB>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let mut mesh = chart.configure_mesh();
        if !self.x_label.is_empty() {
            mesh.x_desc(self.x_label.as_str());
        }
        if !self.y_label.is_empty() {
            mesh.y_desc(self.y_label.as_str());
        }
        mesh.disable_x_mesh()
            .x_labels(0)
            .axis_desc_style((FAMILY, px.f(AXIS_FONT)).into_font().color(&style::TEXT))
            .label_style((FAMILY, px.f(TICK_FONT)).into_font().color(&style::TEXT))
            .bold_line_style(ShapeStyle {
                color: style::GRID.to_rgba(),
                filled: false,
                stroke_width: px.u(1.0),
            })
            .light_line_style(TRANSPARENT)
            .axis_style(ShapeStyle {
                color: style::AXIS.to_rgba(),
                filled: false,
                stroke_width: px.u(1.2),
            })
            .set_all_tick_mark_size(px.i(6.0))
            .y_labels(8)
            .y_label_formatter(&fmt_tick)
            .draw()?;
        Ok(())
    }

    /// Draws the category names under their slots.
    fn draw_category_names<'a, DB: DrawingBackend + 'a>(
        &self,
        area: &DrawingArea<DB, Shift>,
        chart: &Chart<'a, DB>,
        px: Px,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let base = area.get_base_pixel();
        let name_style = (FAMILY, px.f(AXIS_FONT))
            .into_font()
            .color(&style::TEXT)
            .pos(Pos::new(HPos::Center, VPos::Top));
        for (c, (name, _)) in self.categories.iter().enumerate() {
            let (bx, by) = chart.backend_coord(&(c as f64, 0.0));
            area.draw(&Text::new(
                name.clone(),
                (bx - base.0, by - base.1 + px.i(12.0)),
                name_style.clone(),
            ))?;
        }
        Ok(())
    }

    /// Draws the bars of category `c` (in `color`, each stack's tint of it) with their
    /// values, and a stacked category's total on top.
    fn draw_category<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut Chart<'a, DB>,
        c: usize,
        color: RGBColor,
        px: Px,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let cx = c as f64;
        let k = self.stacks.len().max(1);
        let mut y0 = 0.0;
        for (j, s) in self.stacks.iter().enumerate() {
            let v = value(s.values.get(c));
            let fill = tint(color, s.tint);
            let (xa, xb, ya, yb) = match self.layout {
                BarLayout::Stacked => (cx - SLOT / 2.0, cx + SLOT / 2.0, y0, y0 + v),
                BarLayout::Grouped => {
                    let w = SLOT / k as f64;
                    let xa = cx - SLOT / 2.0 + j as f64 * w;
                    (xa, xa + w * 0.92, 0.0, v)
                }
            };
            chart.draw_series(std::iter::once(Rectangle::new(
                [(xa, ya), (xb, yb)],
                fill.filled(),
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(xa, ya), (xb, yb)],
                ShapeStyle {
                    color: style::shade(color, 0.35).to_rgba(),
                    filled: false,
                    stroke_width: px.u(1.0),
                },
            )))?;
            if self.value_decimals.is_some() {
                self.draw_bar_value(chart, (xa, xb, ya, yb), v, fill, px)?;
            }
            y0 += v;
        }
        if self.value_decimals.is_some() && self.layout == BarLayout::Stacked && self.stacks.len() > 1 {
            let st = (FAMILY, px.f(TICK_FONT))
                .into_font()
                .color(&style::TEXT)
                .pos(Pos::new(HPos::Center, VPos::Bottom));
            chart.draw_series(std::iter::once(
                EmptyElement::at((cx, y0)) + Text::new(self.value_text(y0), (0, -px.i(5.0)), st),
            ))?;
        }
        Ok(())
    }

    /// Writes value `v` of the bar `(xa, xb, ya, yb)` filled with `fill`: inside a part of
    /// a stack when it is tall enough, else above the bar.
    fn draw_bar_value<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut Chart<'a, DB>,
        (xa, xb, ya, yb): (f64, f64, f64, f64),
        v: f64,
        fill: RGBColor,
        px: Px,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let label_font = (FAMILY, px.f(TICK_FONT)).into_font();
        let (_, pa) = chart.backend_coord(&(0.0, ya));
        let (_, pb) = chart.backend_coord(&(0.0, yb));
        let tall = f64::from(pa - pb) >= px.f(TICK_FONT * 1.6);
        let mid = (xa + xb) / 2.0;
        if self.layout == BarLayout::Stacked && self.stacks.len() > 1 {
            if tall {
                let ink = if luminance(fill) > 0.5 { style::TEXT } else { WHITE };
                let st = label_font.color(&ink).pos(Pos::new(HPos::Center, VPos::Center));
                chart.draw_series(std::iter::once(Text::new(
                    self.value_text(v),
                    (mid, (ya + yb) / 2.0),
                    st,
                )))?;
            }
        } else {
            let st = label_font
                .color(&style::TEXT)
                .pos(Pos::new(HPos::Center, VPos::Bottom));
            chart.draw_series(std::iter::once(
                EmptyElement::at((mid, yb)) + Text::new(self.value_text(v), (0, -px.i(4.0)), st),
            ))?;
        }
        Ok(())
    }

    /// Draws the legend of the named stacks (a swatch of each one's tint of grey).
    fn draw_legend<'a, DB: DrawingBackend + 'a>(&self, chart: &mut Chart<'a, DB>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        if self.legend == Legend::Hidden || self.stacks.iter().all(|s| s.name.is_empty()) {
            return Ok(());
        }
        let (w, h) = (px.i(26.0), px.i(9.0));
        for s in &self.stacks {
            if s.name.is_empty() {
                continue;
            }
            let fill = tint(SWATCH, s.tint);
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
                .label(s.name.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - h), (x + w, y + h)], fill.filled()));
        }
        let pos = match self.legend {
            Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
            Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
            Legend::LowerRight => SeriesLabelPosition::LowerRight,
            _ => SeriesLabelPosition::UpperRight,
        };
        chart
            .configure_series_labels()
            .position(pos)
            .label_font((FAMILY, px.f(LEGEND_FONT)).into_font().color(&style::TEXT))
            .background_style(WHITE.mix(0.9).filled())
            .border_style(ShapeStyle {
                color: style::LEGEND_BORDER.to_rgba(),
                filled: false,
                stroke_width: px.u(1.0),
            })
            .margin(px.u(10.0))
            .legend_area_size(px.u(38.0))
            .draw()?;
        Ok(())
    }
}
