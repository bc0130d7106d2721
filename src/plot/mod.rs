//! Plots of runs and the blocks they are made of (plotters; PNG and SVG of every figure,
//! text in an embedded font, no file access: callers write the bytes).
//!
//! The plots of [`all`], for runs of the Victoria Park replay:
//!
//! | file | content | paper |
//! |---|---|---|
//! | `map_<method>` | estimated laser path, landmarks with 95 % covariance ellipses, aligned GPS fixes (over the satellite image when [`PlotOptions::satellite`] is set: [`crate::data::satellite`]) | Fig. 10, one method |
//! | `map_all` | all methods' paths over the GPS fixes (and the satellite image) | Fig. 10 |
//! | `assoc_time` | association time per laser frame, log axis, with the time budget | Fig. 12 (Fig. 5 in simulation) |
//! | `run_time` | time summed over the frames, split into association and the rest of SLAM | Fig. 11 (Table III) |
//! | `gps_error` | position error against GPS over time | Fig. 8 analogue |
//! | `map_size` | landmarks in the map (and considered by the association); measurements per frame | – |
//!
//! [`frame`] draws one laser frame's association (`vpslam frame`); [`animate`] the replay
//! of saved runs as a GIF (`vpslam animate`).
//!
//! Blocks for other figures (the simulator's): [`line_plot`] (linear or log y, reference
//! lines), [`xy_plot`] (equal aspect), [`stacked_plot`] (panels) and [`bar_plot`]
//! (stacked or grouped). Each figure is drawn once by code generic over the plotters
//! backend, into an SVG string and an RGB bitmap (supersampled 2× for anti-aliasing) that
//! is encoded as PNG; the output bytes depend on the input only. Long series are thinned
//! in pixel space before drawing (see [`decimate`]), so a 70 000-pose trajectory costs a
//! few thousand path points. Methods keep one colour in every plot ([`style`]).

/// Returns a [`PlotError::Invalid`] with the formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::plot::PlotError::Invalid(format!($($t)*)))
    };
}

pub mod animate;
pub mod bar;
pub mod chart;
pub mod decimate;
mod error;
pub mod figure;
pub mod font;
pub mod frame;
pub mod montecarlo;
pub mod raster;
pub mod runs;
pub mod sim;
pub mod stress;
pub mod style;

pub use error::{PlotError, Result};

use crate::replay::io::SavedRun;

pub use bar::{bar_plot, BarLayout, BarPlot, BarStack};
pub use chart::{
    line_plot, stacked_plot, xy_plot, HLine, Label, Legend, LinePlot, Mark, Series, Stacked, XyPlot,
};
pub use figure::Figure;
pub use runs::{run_styles, PlotOptions, RunStyle};
pub use style::palette;

/// Every plot of the runs given, as (file name, bytes) pairs: `<name>.png` and
/// `<name>.svg` of each plot of the module's table, in that order (one `map_<method>`
/// per run). No runs, no plots.
///
/// `budget_ms` is the per-frame time budget drawn on `assoc_time` (214 ms, the laser
/// period); the other options are [`PlotOptions::default`].
pub fn all(runs: &[SavedRun], budget_ms: f64) -> Result<Vec<(String, Vec<u8>)>> {
    all_with(
        runs,
        &PlotOptions {
            budget_ms,
            ..PlotOptions::default()
        },
    )
}

/// [`all`] with every option.
/// `smoothed_error.png` and `.svg`: each run's error against GPS beside its smoothed
/// path's (`smoothed[k]` the GPS residuals of `runs[k]` smoothed).
pub fn smoothed_error(
    runs: &[SavedRun],
    smoothed: &[Vec<crate::eval::gps::GpsResidual>],
) -> Result<Vec<(String, Vec<u8>)>> {
    let styles = run_styles(runs);
    let f = line_plot(&runs::smoothed_error_plot(runs, smoothed, &styles))?;
    Ok(vec![
        ("smoothed_error.png".into(), f.png),
        ("smoothed_error.svg".into(), f.svg.into_bytes()),
    ])
}

pub fn all_with(runs: &[SavedRun], opts: &PlotOptions) -> Result<Vec<(String, Vec<u8>)>> {
    if runs.is_empty() {
        return Ok(Vec::new());
    }
    let styles = run_styles(runs);
    // Every figure is drawn on its own (rayon, in the order listed: the files are the same
    // whatever the thread count); the maps over the satellite image dominate.
    type Job<'a> = Box<dyn Fn() -> Result<(String, Figure)> + Send + Sync + 'a>;
    let mut jobs: Vec<Job<'_>> = Vec::new();
    for (r, s) in runs.iter().zip(&styles) {
        jobs.push(Box::new(move || {
            Ok((format!("map_{}", s.stem), xy_plot(&runs::map_plot(r, s, opts))?))
        }));
    }
    let st = &styles;
    jobs.push(Box::new(move || {
        Ok(("map_all".into(), xy_plot(&runs::map_all_plot(runs, st, opts))?))
    }));
    jobs.push(Box::new(move || {
        Ok((
            "assoc_time".into(),
            line_plot(&runs::assoc_time_plot(runs, st, opts))?,
        ))
    }));
    jobs.push(Box::new(move || {
        Ok(("run_time".into(), bar_plot(&runs::run_time_plot(runs, st))?))
    }));
    jobs.push(Box::new(move || {
        Ok(("gps_error".into(), line_plot(&runs::gps_error_plot(runs, st))?))
    }));
    jobs.push(Box::new(move || {
        Ok(("map_size".into(), stacked_plot(&runs::map_size_plot(runs, st))?))
    }));
    let figs: Vec<(String, Figure)> = {
        use rayon::prelude::*;
        jobs.par_iter().map(|j| j()).collect::<Result<_>>()?
    };
    let mut files = Vec::with_capacity(2 * figs.len());
    for (name, f) in figs {
        files.push((format!("{name}.png"), f.png));
        files.push((format!("{name}.svg"), f.svg.into_bytes()));
    }
    Ok(files)
}
