//! Plots of a simulation study: the paper's Figs. 5–8.

use super::error::Result;

use super::chart::{
    line_plot, stacked_plot, xy_plot, HLine, Legend, LinePlot, Mark, Series, Stacked, XyPlot,
};
use super::style::{display_name, method_color, palette, EXTRA_COLORS};
use crate::sim::montecarlo::StudyResult;

fn color(k: usize, name: &str) -> plotters::style::RGBColor {
    method_color(name).unwrap_or(EXTRA_COLORS[k % EXTRA_COLORS.len()])
}

fn push(out: &mut Vec<(String, Vec<u8>)>, name: &str, fig: super::Figure) {
    out.push((format!("{name}.png"), fig.png));
    out.push((format!("{name}.svg"), fig.svg.into_bytes()));
}

/// Figs. 5–8 of a study, as (file name, bytes) pairs (PNG and SVG of each):
/// `fig5_assoc_time` (association time per observation step, mean over runs, log scale,
/// with the 0.2 s observation period), `fig6_assoc_performance` (per-step TP/TN/FP/FN
/// rates, one panel per method), `fig7_map` (true and estimated paths and maps of one run)
/// and `fig8_pose_error` (mean absolute X, Y and heading error per step).
pub fn study(s: &StudyResult) -> Result<Vec<(String, Vec<u8>)>> {
    let mut out = Vec::new();
    if s.methods.is_empty() {
        return Ok(out);
    }
    let runs = s.config.runs;

    let mut fig5 = LinePlot::new(
        format!("Association time per step (mean of {runs} runs, map {})", s.map),
        "observation step",
        "association time (ms, log scale)",
    );
    fig5.log_y = true;
    for (k, m) in s.methods.iter().enumerate() {
        let pts = m.per_step.iter().map(|p| (p.index as f64, p.assoc_ms)).collect();
        fig5.series
            .push(Series::line(display_name(&m.method), pts, color(k, &m.method)));
    }
    fig5.hlines.push(HLine {
        y: 200.0,
        label: "0.2 s observation period".into(),
        color: palette::BLACK,
    });
    push(&mut out, "fig5_assoc_time", line_plot(&fig5)?);

    let panels = fig6_panels(s);
    let h = 300 * panels.len() as u32 + 80;
    let fig6 = Stacked {
        title: format!("Association performance per step (mean of {runs} runs)"),
        panels,
        size: (1000, h),
    };
    push(&mut out, "fig6_assoc_performance", stacked_plot(&fig6)?);

    if let Some(first) = s.methods.iter().find_map(|m| m.example.as_ref()) {
        let mut fig7 = XyPlot::new(
            format!(
                "True and estimated paths and maps (run {}, map {})",
                first.run, s.map
            ),
            "x (m)",
            "y (m)",
        );
        fig7.series.push(
            Series::line(
                "true landmarks",
                first.true_landmarks.iter().map(|l| (l.x, l.y)).collect(),
                palette::GREY,
            )
            .with_mark(Mark::Crosses { size: 5.0 }),
        );
        fig7.series.push(Series::line(
            "planned (true) path",
            first.true_path.iter().map(|p| (p[0], p[1])).collect(),
            palette::BLACK,
        ));
        for (k, m) in s.methods.iter().enumerate() {
            if let Some(e) = &m.example {
                let c = color(k, &m.method);
                fig7.series.push(Series::line(
                    format!("{} path", display_name(&m.method)),
                    e.est_path.iter().map(|p| (p[0], p[1])).collect(),
                    c,
                ));
                fig7.series.push(
                    Series::line(
                        format!("{} map", display_name(&m.method)),
                        e.map.iter().map(|f| (f.estimate.x, f.estimate.y)).collect(),
                        c,
                    )
                    .with_mark(Mark::Rings { radius: 3.0 }),
                );
            }
        }
        push(&mut out, "fig7_map", xy_plot(&fig7)?);
    }

    let mut panels = Vec::new();
    for (label, unit, pick) in [
        (
            "X error",
            "m",
            (|e: &crate::sim::montecarlo::PoseError| e.x) as fn(&_) -> f64,
        ),
        ("Y error", "m", |e| e.y),
        ("heading error", "rad", |e| e.heading),
    ] {
        let mut p = LinePlot::new(label, "observation step", format!("mean |error| ({unit})"));
        p.y_from_zero = true;
        for (k, m) in s.methods.iter().enumerate() {
            let pts = m
                .per_step
                .iter()
                .map(|q| (q.index as f64, pick(&q.pose_error)))
                .collect();
            p.series
                .push(Series::line(display_name(&m.method), pts, color(k, &m.method)));
        }
        panels.push(p);
    }
    let fig8 = Stacked {
        title: format!("Vehicle pose error (mean of {runs} runs)"),
        panels,
        size: (1000, 980),
    };
    push(&mut out, "fig8_pose_error", stacked_plot(&fig8)?);
    Ok(out)
}

/// Fig. 6's panels, one per method: the per-step rates, the legend in the same corner of
/// every panel, right of the last step.
fn fig6_panels(s: &StudyResult) -> Vec<LinePlot> {
    let mut panels = Vec::new();
    for m in &s.methods {
        let mut p = LinePlot::new(
            display_name(&m.method),
            "observation step",
            "share of the step's decisions",
        );
        p.y_range = Some((0.0, 1.0));
        // Room right of the last step for the legend, in the same corner of every panel:
        // the rates fill [0, 1] over all steps, so inside the data it would cover some.
        let last = m.per_step.iter().map(|q| q.index as f64).fold(0.0, f64::max);
        p.x_range = Some((0.0, (last * 1.18).max(1.0)));
        p.legend = Legend::UpperRight;
        let rate = |f: fn(&crate::eval::metrics::Rates) -> f64| {
            m.per_step
                .iter()
                .map(|p| (p.index as f64, f(&p.rates)))
                .collect::<Vec<_>>()
        };
        p.series.push(Series::line("TPR", rate(|r| r.tpr), palette::BLUE));
        p.series
            .push(Series::line("TNR", rate(|r| r.tnr), palette::GREEN));
        p.series
            .push(Series::line("FPR", rate(|r| r.fpr), palette::VERMILION));
        p.series
            .push(Series::line("FNR", rate(|r| r.fnr), palette::ORANGE));
        panels.push(p);
    }
    panels
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::AssocConfig;
    use crate::clock::FakeClock;
    use crate::sim::map::{generate_dense_map, EmbeddedMapSpec};
    use crate::sim::montecarlo::{monte_carlo, StudyConfig};
    use crate::sim::SimConfig;

    #[test]
    fn fig6_keeps_its_legend_in_one_corner_clear_of_the_rates() {
        let map = generate_dense_map(&EmbeddedMapSpec {
            n_waypoints: 8,
            semi_axes: (35.0, 25.0),
            n_landmarks: 40,
            ..EmbeddedMapSpec::default()
        })
        .expect("map");
        let cfg = StudyConfig {
            sim: SimConfig {
                loops: 1,
                ..SimConfig::default()
            },
            runs: 1,
            threads: 1,
            ..StudyConfig::default()
        };
        let clock = FakeClock::new(std::time::Duration::from_micros(3));
        let methods = [("jcbb", AssocConfig::default()), ("scnn", AssocConfig::default())];
        let r = monte_carlo(&map, &cfg, &methods, &clock, &|_| {}).expect("study");
        let panels = fig6_panels(&r);
        assert_eq!(panels.len(), 2);
        for p in &panels {
            assert_eq!(p.legend, Legend::UpperRight, "{}", p.title);
            let last = p
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|q| q.0))
                .fold(f64::MIN, f64::max);
            let (x0, x1) = p.x_range.expect("a fixed x range");
            assert_eq!(x0, 0.0);
            // The legend box (about an eighth of the width) fits right of the last step.
            assert!(
                x1 >= last * 1.15,
                "{}: x range {x1} for the last step {last}",
                p.title
            );
        }
    }
}
