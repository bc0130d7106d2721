//! The plots of a stress study: per axis, the budget frontier (worst and p99 association
//! and step time, log scale, with the budget), AA, and the map size against landmarks seen.

use super::error::Result;

use super::chart::{line_plot, stacked_plot, HLine, LinePlot, Mark, Series, Stacked};
use super::style::{self, palette};
use crate::sim::stress::StressResult;

fn push(out: &mut Vec<(String, Vec<u8>)>, name: &str, fig: super::Figure) {
    out.push((format!("{name}.png"), fig.png));
    out.push((format!("{name}.svg"), fig.svg.into_bytes()));
}

/// A series drawn as a line through dots (a single point stays visible).
fn line_dots(
    name: String,
    pts: Vec<(f64, f64)>,
    color: plotters::style::RGBColor,
    dashed: bool,
) -> [Series; 2] {
    let mark = if dashed {
        Mark::Dashed { width: 2.0 }
    } else {
        Mark::Line { width: 2.0 }
    };
    [
        Series::line(name, pts.clone(), color).with_mark(mark),
        Series::line(String::new(), pts, color).with_mark(Mark::Dots { radius: 4.0 }),
    ]
}

/// `frontier_<axis>`, `aa_<axis>`, `map_<axis>` for every axis, PNG and SVG.
pub fn plots(r: &StressResult) -> Result<Vec<(String, Vec<u8>)>> {
    let cfg = &r.fingerprint.config;
    let mut out = Vec::new();
    let colors: Vec<_> = cfg
        .methods
        .iter()
        .enumerate()
        .map(|(k, m)| style::method_color(m).unwrap_or(style::EXTRA_COLORS[k % style::EXTRA_COLORS.len()]))
        .collect();
    for (i, a) in cfg.axes.iter().enumerate() {
        let name = a.kind.name();
        let label = a.kind.label();
        let budget = HLine {
            y: cfg.budget_ms,
            label: format!("{} ms budget", cfg.budget_ms),
            color: palette::BLACK,
        };
        let panel = |title: &str, pick: fn(&crate::sim::stress::PointResult) -> (f64, f64)| {
            let mut p = LinePlot::new(title, label, "ms per step (log scale)");
            p.log_y = true;
            for (m, c) in cfg.methods.iter().zip(&colors) {
                let mut line = r.along(i, m);
                line.sort_by(|x, y| x.0.total_cmp(&y.0));
                let worst: Vec<(f64, f64)> = line.iter().map(|(v, p)| (*v, pick(p).0)).collect();
                let p99: Vec<(f64, f64)> = line.iter().map(|(v, p)| (*v, pick(p).1)).collect();
                p.series.extend(line_dots(
                    format!("{} worst", style::display_name(m)),
                    worst,
                    *c,
                    false,
                ));
                p.series.extend(line_dots(
                    format!("{} p99", style::display_name(m)),
                    p99,
                    *c,
                    true,
                ));
            }
            p.hlines.push(budget.clone());
            p
        };
        let fig = stacked_plot(&Stacked {
            title: format!("The budget frontier along {name} ({} runs per point)", cfg.runs),
            panels: vec![
                panel("association (wall time)", |p| (p.assoc_ms.max, p.assoc_ms.p99)),
                panel("whole filter step (wall time)", |p| {
                    (p.step_ms.max, p.step_ms.p99)
                }),
            ],
            size: (1200, 1100),
        })?;
        push(&mut out, &format!("frontier_{name}"), fig);

        let mut aa = LinePlot::new(format!("Association accuracy along {name}"), label, "AA");
        aa.y_from_zero = false;
        let mut map = LinePlot::new(
            format!("Final map size along {name} (landmarks seen dashed)"),
            label,
            "features per run (mean)",
        );
        for (m, c) in cfg.methods.iter().zip(&colors) {
            let mut line = r.along(i, m);
            line.sort_by(|x, y| x.0.total_cmp(&y.0));
            aa.series.extend(line_dots(
                style::display_name(m),
                line.iter().map(|(v, p)| (*v, p.aa)).collect(),
                *c,
                false,
            ));
            map.series.extend(line_dots(
                style::display_name(m),
                line.iter().map(|(v, p)| (*v, p.map_size)).collect(),
                *c,
                false,
            ));
            map.series.extend(line_dots(
                String::new(),
                line.iter().map(|(v, p)| (*v, p.landmarks_seen)).collect(),
                *c,
                true,
            ));
        }
        push(&mut out, &format!("aa_{name}"), line_plot(&aa)?);
        push(&mut out, &format!("map_{name}"), line_plot(&map)?);
    }
    Ok(out)
}
