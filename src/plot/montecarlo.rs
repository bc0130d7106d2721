//! The plot of a Monte Carlo study on the real log: the distribution of the runs' RMSE per
//! method (empirical CDF), under the study's protocol.

use super::error::Result;

use super::chart::{line_plot, LinePlot, Mark, Series};
use super::style;
use crate::replay::montecarlo::StudyResult;

/// `rmse_distribution.png` and `.svg`.
pub fn plots(r: &StudyResult) -> Result<Vec<(String, Vec<u8>)>> {
    let mut p = LinePlot::new(
        format!(
            "GPS RMSE over {} perturbation seeds (protocol {})",
            r.study.runs, r.protocol
        ),
        "RMSE of a run (m)",
        "share of runs with at most this RMSE",
    );
    for (k, m) in r.study.methods.iter().enumerate() {
        let mut v: Vec<f64> = r
            .rows
            .iter()
            .filter(|x| &x.method == m)
            .filter_map(|x| x.rmse_m)
            .collect();
        v.sort_by(f64::total_cmp);
        let n = v.len() as f64;
        // A staircase: up by 1/n at every run's RMSE.
        let mut pts = Vec::with_capacity(2 * v.len());
        for (i, e) in v.iter().enumerate() {
            pts.push((*e, i as f64 / n));
            pts.push((*e, (i + 1) as f64 / n));
        }
        let color = style::method_color(m).unwrap_or(style::EXTRA_COLORS[k % style::EXTRA_COLORS.len()]);
        p.series
            .push(Series::line(style::display_name(m), pts, color).with_mark(Mark::Line { width: 2.0 }));
    }
    p.y_range = Some((0.0, 1.0));
    let fig = line_plot(&p)?;
    Ok(vec![
        ("rmse_distribution.png".into(), fig.png),
        ("rmse_distribution.svg".into(), fig.svg.into_bytes()),
    ])
}
