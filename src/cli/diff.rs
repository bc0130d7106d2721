//! `vpslam diff`: where two runs part ways.

use anyhow::{bail, Context, Result};

use super::args::DiffArgs;
use super::context::RunContext;
use super::Outcome;
use crate::analysis::diff::{self, CovarianceCheck, CovarianceRow, RunDiff};
use crate::clock::MonotonicClock;
use crate::output::Outputs;
use crate::plot::chart::{line_plot, HLine, LinePlot, Series};
use crate::plot::palette;
use crate::plot::runs::break_gaps;
use crate::replay::io as runio;
use crate::replay::{self, ReplayOptions};

/// The comparison and, with `--covariance`, the check of run B.
#[derive(serde::Serialize)]
struct DiffReport {
    #[serde(flatten)]
    diff: RunDiff,
    /// The laser frames each run replayed, when they differ (`--max-frames`): only the
    /// frames both replayed are compared.
    #[serde(skip_serializing_if = "Option::is_none")]
    spans: Option<Spans>,
    /// As many frames, but not at the same times (a different `[sensor] laser_delay_s`):
    /// the last frame's time in each run.
    #[serde(skip_serializing_if = "Option::is_none")]
    frame_times_differ: Option<(f64, f64)>,
    covariance: Option<CovarianceSummary>,
}

/// The spans of two runs: laser frames replayed and the time of the last (s).
#[derive(serde::Serialize)]
struct Spans {
    frames_a: usize,
    end_a: Option<f64>,
    frames_b: usize,
    end_b: Option<f64>,
}

/// The covariance check summed up.
#[derive(serde::Serialize)]
struct CovarianceSummary {
    frames: usize,
    pairings: usize,
    block_diagonal_only: usize,
    joint_only: usize,
    /// The first frames with a pairing only Eq. 9 accepts.
    first_block_diagonal_only: Vec<CovarianceRow>,
    /// The frames with a pairing only Eq. 9 accepts in the 30 s before the paths diverge
    /// (and 3 s after).
    before_divergence: Vec<CovarianceRow>,
    /// Per 100 s of the log: (start s, pairings, block-diagonal-only, mean gate ratio, mean
    /// pose σ).
    per_100s: Vec<(f64, usize, usize, f64, f64)>,
}

fn summarise(rows: &[CovarianceRow], first: usize, diverged_at: Option<f64>) -> CovarianceSummary {
    let mut per: std::collections::BTreeMap<i64, (usize, usize, f64, f64, usize)> = Default::default();
    for r in rows {
        let e = per.entry((r.time / 100.0).floor() as i64).or_default();
        e.0 += r.pairings;
        e.1 += r.block_diagonal_only;
        e.2 += r.mean_gate_ratio * r.pairings as f64;
        e.3 += r.pose_sigma;
        e.4 += 1;
    }
    CovarianceSummary {
        frames: rows.len(),
        pairings: rows.iter().map(|r| r.pairings).sum(),
        block_diagonal_only: rows.iter().map(|r| r.block_diagonal_only).sum(),
        joint_only: rows.iter().map(|r| r.joint_only).sum(),
        first_block_diagonal_only: rows
            .iter()
            .filter(|r| r.block_diagonal_only > 0)
            .take(first)
            .cloned()
            .collect(),
        before_divergence: diverged_at.map_or_else(Vec::new, |t| {
            rows.iter()
                .filter(|r| r.block_diagonal_only > 0 && r.time > t - 30.0 && r.time <= t + 3.0)
                .cloned()
                .collect()
        }),
        per_100s: per
            .into_iter()
            .map(|(k, (p, b, g, s, n))| {
                (
                    k as f64 * 100.0,
                    p,
                    b,
                    if p > 0 { g / p as f64 } else { 0.0 },
                    s / n.max(1) as f64,
                )
            })
            .collect(),
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.2}"))
}

fn show(d: &(crate::replay::DecisionKind, Option<(usize, usize)>)) -> String {
    match d.1 {
        Some((f, m)) => format!("{} (landmark of #{f}.{m})", d.0),
        None => d.0.to_string(),
    }
}

fn markdown(r: &DiffReport) -> String {
    let d = &r.diff;
    let mut o = format!(
        "# {} against {}\n\n{} measurements compared; {} decided differently in {} frames, {} of them paired differently in {} frames. Largest distance between the two paths: {:.2} m{}.\n\n",
        d.a,
        d.b,
        d.compared,
        d.differing,
        d.differing_frames,
        d.pairing_differences,
        d.pairing_frames,
        d.max_separation,
        d.diverged_at
            .map_or(String::new(), |t| format!("; more than {} m apart from t = {t:.3} s on", diff::DIVERGED_M))
    );
    if let Some(sp) = &r.spans {
        let end = |t: Option<f64>| t.map_or(String::new(), |t| format!(" (to t = {t:.3} s)"));
        o.push_str(&format!(
            "The runs cover different spans: {} {} laser frames{}, {} {}{}; only the frames both replayed are compared (the GPS errors are each run's own).\n\n",
            d.a,
            sp.frames_a,
            end(sp.end_a),
            d.b,
            sp.frames_b,
            end(sp.end_b)
        ));
    }
    if let Some((ta, tb)) = r.frame_times_differ {
        o.push_str(&format!(
            "The runs' frames are at different times (the last at t = {ta:.3} s in {}, {tb:.3} s in {}: a different `[sensor] laser_delay_s`?): decisions are compared frame by frame, the paths' separation only where both have a pose at the same time.\n\n",
            d.a, d.b
        ));
    }
    if let Some(f) = &d.first_difference {
        o.push_str(&format!(
            "First difference: frame {} (t = {:.3} s), measurement {}: {} in {}, {} in {}.\n\n",
            f.frame,
            f.time,
            f.measurement,
            show(&f.a),
            d.a,
            show(&f.b),
            d.b
        ));
    }
    if !d.first_pairings.is_empty() {
        o.push_str(&format!(
            "First pairing differences (a landmark is named by the measurement that created it, frame.index):\n\n| frame | t (s) | measurement | range (m) | bearing (rad) | {} | {} | min NIS {} | min NIS {} |\n|---:|---:|---:|---:|---:|---|---|---:|---:|\n",
            d.a, d.b, d.a, d.b
        ));
        for p in &d.first_pairings {
            o.push_str(&format!(
                "| {} | {:.3} | {} | {:.2} | {:.4} | {} | {} | {} | {} |\n",
                p.frame,
                p.time,
                p.measurement,
                p.range,
                p.bearing,
                show(&p.a),
                show(&p.b),
                opt(p.nis_a),
                opt(p.nis_b)
            ));
        }
        o.push('\n');
    }
    if let Some(c) = &r.covariance {
        o.push_str(&format!(
            "Covariance check of {}: {} pairings in {} frames, each tested at the state the run had with the individual central-difference model under the joint covariance and under Eq. 9's block-diagonal one. {} pairings pass only under Eq. 9 (NIS above the gate with the joint covariance), {} only under the joint covariance.\n\n",
            d.b, c.pairings, c.frames, c.block_diagonal_only, c.joint_only
        ));
        o.push_str("| from (s) | pairings | Eq. 9 only | mean gate area ratio Eq. 9 / joint | mean pose σ (m) |\n|---:|---:|---:|---:|---:|\n");
        for (t, p, b, g, s) in &c.per_100s {
            o.push_str(&format!("| {t:.0} | {p} | {b} | {g:.2} | {s:.2} |\n"));
        }
        let table = |o: &mut String, title: &str, rows: &[CovarianceRow]| {
            if rows.is_empty() {
                return;
            }
            o.push_str(&format!("\n{title}\n\n| frame | t (s) | pairings | Eq. 9 only | largest gate area ratio | pose σ (m) |\n|---:|---:|---:|---:|---:|---:|\n"));
            for r in rows {
                o.push_str(&format!(
                    "| {} | {:.3} | {} | {} | {:.2} | {:.2} |\n",
                    r.frame, r.time, r.pairings, r.block_diagonal_only, r.max_gate_ratio, r.pose_sigma
                ));
            }
        };
        table(
            &mut o,
            "First frames with a pairing only Eq. 9 accepts:",
            &c.first_block_diagonal_only,
        );
        table(
            &mut o,
            "Frames with a pairing only Eq. 9 accepts, in the 30 s before the paths diverge:",
            &c.before_divergence,
        );
    }
    o
}

fn plots(r: &DiffReport, rows: &[CovarianceRow]) -> Result<Vec<(String, Vec<u8>)>> {
    let d = &r.diff;
    let (na, nb) = short_names(&d.a, &d.b);
    let mut out = Vec::new();
    let mut p = LinePlot::new(
        format!("{na} against {nb}: error against GPS and distance between the paths"),
        "time (s)",
        "error, distance (m)",
    );
    p.series.push(Series::line(
        format!("{na}: GPS error"),
        break_gaps(d.gps_error_a.clone()),
        palette::BLUE,
    ));
    p.series.push(Series::line(
        format!("{nb}: GPS error"),
        break_gaps(d.gps_error_b.clone()),
        palette::VERMILION,
    ));
    p.series.push(Series::line(
        "distance between the paths",
        d.separation.clone(),
        palette::BLACK,
    ));
    let f = line_plot(&p)?;
    out.push(("diff_error.png".to_string(), f.png));
    out.push(("diff_error.svg".to_string(), f.svg.into_bytes()));
    if !rows.is_empty() {
        let mut cum = 0usize;
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| {
                cum += r.block_diagonal_only;
                (r.time, cum as f64)
            })
            .collect();
        let mut c = LinePlot::new(
            format!("{nb}: pairings only Eq. 9's block-diagonal covariance accepts"),
            "time (s)",
            "pairings (cumulative) / pose σ (m) × 100",
        );
        c.series.push(Series::line(
            "pairings accepted only under Eq. 9 (cumulative)",
            pts,
            palette::VERMILION,
        ));
        c.series.push(Series::line(
            "pose position σ × 100 (m)",
            rows.iter().map(|r| (r.time, 100.0 * r.pose_sigma)).collect(),
            palette::GREY,
        ));
        c.hlines.push(HLine {
            y: 0.0,
            label: String::new(),
            color: palette::BLACK,
        });
        let f = line_plot(&c)?;
        out.push(("diff_covariance.png".to_string(), f.png));
        out.push(("diff_covariance.svg".to_string(), f.svg.into_bytes()));
    }
    Ok(out)
}

/// The two run folders' names as the plots' titles and legends show them: the folders'
/// own names, with their parents' when those are the same (`a/jcbb`, `b/jcbb`).
fn short_names(a: &str, b: &str) -> (String, String) {
    let tail = |p: &str, k: usize| {
        let parts: Vec<&str> = std::path::Path::new(p)
            .components()
            .filter_map(|c| match c {
                std::path::Component::Normal(s) => s.to_str(),
                _ => None,
            })
            .collect();
        parts[parts.len().saturating_sub(k)..].join("/")
    };
    for k in 1..=3 {
        let (x, y) = (tail(a, k), tail(b, k));
        if x != y && !x.is_empty() && !y.is_empty() {
            return (x, y);
        }
    }
    (a.to_string(), b.to_string())
}

pub fn cmd_diff(a: DiffArgs) -> Result<Outcome> {
    let name = |p: &std::path::Path| p.display().to_string();
    if let Some(out) = &a.out {
        super::folders::check_out_folder(out, "--out")?;
    }
    for dir in [&a.a, &a.b] {
        super::folders::check_run_folder(dir)?;
    }
    let (da, db) = (runio::read_decisions(&a.a)?, runio::read_decisions(&a.b)?);
    let (ra, rb) = (runio::read_run(&a.a)?, runio::read_run(&a.b)?);
    if ra.summary.data_format != rb.summary.data_format || ra.summary.data_dir != rb.summary.data_dir {
        bail!(
            "{} and {} replayed different data ({} {:?} against {} {:?}): diff compares runs of the same data",
            a.a.display(),
            a.b.display(),
            ra.summary.data_format,
            ra.summary.data_dir,
            rb.summary.data_format,
            rb.summary.data_dir
        );
    }
    // The same data and as many frames: the same frames, whatever their times (a run
    // replayed with `[sensor] laser_delay_s` has its frames earlier).
    let span = |r: &runio::SavedRun| (r.summary.scans, r.steps.last().map(|s| s.time));
    let spans = (ra.summary.scans != rb.summary.scans).then(|| Spans {
        frames_a: ra.summary.scans,
        end_a: span(&ra).1,
        frames_b: rb.summary.scans,
        end_b: span(&rb).1,
    });
    let frame_times_differ = match (span(&ra), span(&rb)) {
        ((na, Some(ta)), (nb, Some(tb))) if na == nb && ta != tb => Some((ta, tb)),
        _ => None,
    };
    let d = diff::diff(
        (&name(&a.a), &name(&a.b)),
        (&da, &db),
        (&ra.trajectory, &rb.trajectory),
        (&ra.gps, &rb.gps),
        a.first,
    );
    let mut rows = Vec::new();
    let covariance = if a.covariance {
        let ctx = RunContext::load(&a.b, a.data.as_deref())?;
        let associator = crate::assoc::build(&ctx.summary.assoc, &ctx.cfg.assoc)?;
        let mut check = CovarianceCheck::new(associator.as_ref(), ctx.cfg.assoc.individual_confidence);
        let opts = ReplayOptions::default();
        replay::replay_with(
            &ctx.data,
            &ctx.cfg,
            associator.as_ref(),
            &opts,
            &MonotonicClock::new(),
            &mut check,
        )
        .with_context(|| format!("{}: replaying for the covariance check", a.b.display()))?;
        if let Some(e) = &check.error {
            bail!("{}: covariance check: {e}", a.b.display());
        }
        rows = check.rows;
        Some(summarise(&rows, a.first, d.diverged_at))
    } else {
        None
    };
    let report = DiffReport {
        diff: d,
        spans,
        frame_times_differ,
        covariance,
    };
    let md = markdown(&report);
    if let Some(out) = &a.out {
        let mut o = Outputs::new();
        o.add("diff.md", md.clone().into_bytes());
        o.add_json("diff.json", &report)?;
        if !rows.is_empty() {
            o.add_csv("covariance.csv", &rows)?;
        }
        for (n, bytes) in plots(&report, &rows)? {
            o.add(std::path::PathBuf::from("plots").join(n), bytes);
        }
        o.commit(out)?;
    }
    if a.json {
        super::context::write_json(&report)?;
    } else {
        super::context::write_stdout(format_args!("{md}"))?;
    }
    Ok(Outcome::Success)
}

#[cfg(test)]
mod tests {
    use super::short_names;

    #[test]
    fn plots_name_runs_by_their_folders() {
        let n = short_names;
        assert_eq!(
            n("/tmp/x/runs/compare/ocdjcbb", "/tmp/x/runs/compare/jcbb"),
            ("ocdjcbb".into(), "jcbb".into())
        );
        assert_eq!(
            n("runs/a/jcbb", "runs/b/jcbb/"),
            ("a/jcbb".into(), "b/jcbb".into())
        );
        assert_eq!(n("same", "same"), ("same".into(), "same".into()));
    }
}
