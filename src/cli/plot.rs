//! `vpslam plot` and `vpslam canopy`: the figures and the canopy score of saved runs.

use anyhow::{bail, Result};

use super::args::{CanopyArgs, PlotArgs};
use super::context::{load_satellite, satellite_path, write_stdout};
use super::Outcome;
use crate::analysis::canopy::{self, CanopyMask};
use crate::config::Config;
use crate::data::satellite::Satellite;
use crate::output::Outputs;
use crate::plot::PlotOptions;
use crate::replay::io as runio;

/// The data folder of `plot` and `canopy`: `--data`, else the one the run recorded, else
/// `data/victoria-park` (as `frame`, `animate` and `audit` choose it).
fn data_dir(flag: &Option<std::path::PathBuf>, recorded: Option<&str>) -> std::path::PathBuf {
    flag.clone()
        .or_else(|| recorded.map(std::path::PathBuf::from))
        .unwrap_or_else(|| std::path::PathBuf::from("data/victoria-park"))
}

pub(super) fn cmd_plot(a: PlotArgs) -> Result<Outcome> {
    let cfg = match &a.config {
        Some(p) => Config::from_toml_file(p)?,
        None => Config::default(),
    };
    let dirs = super::folders::expand_runs(&a.runs)?;
    super::folders::check_out_dir(&a.out, "--out", a.force, super::folders::OutKind::Pictures, None)?;
    let runs = dirs
        .iter()
        .map(|d| runio::read_run(d))
        .collect::<Result<Vec<_>, _>>()?;
    let data = data_dir(&a.data, runs.first().and_then(|r| r.summary.data_dir.as_deref()));
    let sat = load_satellite(&a.satellite, &cfg.plot.satellite, &data)?;
    let opts = PlotOptions {
        budget_ms: a.budget_ms,
        satellite: sat.image.clone(),
        ..PlotOptions::default()
    };
    let mut o = Outputs::new();
    for (name, bytes) in super::context::draw_plots(&runs, &opts)? {
        o.add(name, bytes);
    }
    o.commit(&a.out)?;
    outln!("plots written to {}", a.out.display());
    sat.print_note();
    Ok(Outcome::Success)
}

pub(super) fn cmd_canopy(a: CanopyArgs) -> Result<Outcome> {
    let cfg = match &a.config {
        Some(p) => Config::from_toml_file(p)?,
        None => Config::default(),
    };
    let base = &cfg.plot.satellite;
    let dirs = super::folders::expand_runs(&a.runs)?;
    let recorded = dirs
        .first()
        .and_then(|d| runio::read_summary(d).ok())
        .and_then(|s| s.data_dir);
    let data = data_dir(&a.data, recorded.as_deref());
    let (path, named) = satellite_path(&a.satellite, base, &data);
    let sat = match (Satellite::load(&path, base), named) {
        (Ok(s), _) => s,
        (Err(e), Some(flag)) => bail!("{flag} {e}"),
        (Err(e), None) if e.is_unavailable() => {
            bail!(
                "satellite image {e}: {} fetches it, or pass --satellite PATH",
                crate::data::fetch_hint("--satellite")
            )
        }
        (Err(e), None) => bail!("{e}"),
    };
    let mask = CanopyMask::new(&sat, cfg.canopy.max_value);
    let mut reports = Vec::new();
    for dir in &dirs {
        let map_path = dir.join(runio::MAP);
        if !map_path.is_file() {
            bail!(
                "{}: no such file: is {} a run folder (written by `vpslam replay`)?",
                map_path.display(),
                dir.display()
            );
        }
        let map: Vec<crate::replay::MapRow> = runio::read_csv(&map_path)?;
        let points: Vec<(f64, f64)> = map.iter().map(|m| (m.x, m.y)).collect();
        reports.push(canopy::report(
            &dir.display().to_string(),
            &points,
            &sat,
            &mask,
            &cfg.canopy,
            base,
            a.fit,
        ));
    }
    if a.json {
        super::context::write_json(&reports)?;
        return Ok(Outcome::Success);
    }
    let f3 = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |x| format!("{x:.3}"));
    outln!(
        "canopy: {} (tolerance {} m; random points: {} uniform over each map's bounding box, seed {})",
        sat.path.display(),
        cfg.canopy.tolerance_m,
        cfg.canopy.random_points,
        cfg.canopy.seed
    );
    for r in &reports {
        outln!(
            "{}: {} landmarks, {} on the image: {} on canopy, random points {}",
            r.run,
            r.landmarks,
            r.on_image,
            f3(r.canopy_share),
            f3(r.canopy_share_random)
        );
        if let Some(f) = &r.fit {
            outln!(
                "  georeference fit: rotation_deg {:.2} -> {:.2}, offset ({:+.1}, {:+.1}) m, scale {:.3} (moves the image under the landmarks by {:.1} m RMS, {:.1} m max); mean distance to canopy (capped at {} m) {:.3} -> {:.3} m; on canopy {} -> {}",
                f.given.rotation_deg,
                f.best.rotation_deg,
                f.best.dx,
                f.best.dy,
                f.best.scale,
                f.image_shift_rms_m,
                f.image_shift_max_m,
                canopy::FIT_CAP_M,
                f.given.mean_distance_m,
                f.best.mean_distance_m,
                f3(r.canopy_share),
                f3(f.canopy_share)
            );
            outln!(
                "  control, {} random points over the same box: mean distance {:.3} -> {:.3} m, on canopy {} -> {}",
                r.landmarks,
                f.control_given_m,
                f.control_best.mean_distance_m,
                f3(f.control_canopy_share.0),
                f3(f.control_canopy_share.1)
            );
            let prof: Vec<String> = f
                .rotation_profile
                .iter()
                .map(|p| format!("{:.0}°: {:.3}", p.rotation_deg, p.mean_distance_m))
                .collect();
            outln!(
                "  mean distance with offset and scale refitted, by rotation_deg: {}",
                prof.join(", ")
            );
            let e = f.best_extent;
            outln!(
                "  as [plot.satellite]: rotation_deg = {:.2}, extent = [{:.2}, {:.2}, {:.2}, {:.2}]",
                f.best.rotation_deg,
                e[0],
                e[1],
                e[2],
                e[3]
            );
        }
    }
    Ok(Outcome::Success)
}
