//! Where two runs of the same data part ways (`vpslam diff`): the first frames whose
//! pairings differ, how far apart the two estimated paths drift, and each run's error
//! against GPS over time. With the covariance check ([`CovarianceCheck`]), every pairing of
//! a run is tested again under the joint covariance and under the paper's block-diagonal
//! Eq. 9, at the state the run had: the frames where only the block-diagonal form accepts
//! a pairing are where Eq. 9's missing vehicle–feature correlations change decisions.

use serde::Serialize;

use crate::assoc::cdt::{self, CdtConfig, CovarianceMode};
use crate::assoc::gating::{self, chi2_quantile};
use crate::assoc::{Associator, Frame};
use crate::eval::gps::GpsResidual;
use crate::model::RangeBearing;
use crate::replay::{DecisionKind, DecisionRow, Observer, TrajectoryRow};

/// Two paths more than this far apart (m) have diverged: several times the GPS error of a
/// good run.
pub const DIVERGED_M: f64 = 5.0;

/// One measurement whose decision differs between the runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DecisionDiff {
    pub frame: usize,
    pub time: f64,
    pub measurement: usize,
    pub range: f64,
    pub bearing: f64,
    /// Decision in run A and in run B, with, for a match, the landmark's creating
    /// measurement (frame, index) — the identity the runs share.
    pub a: (DecisionKind, Option<(usize, usize)>),
    pub b: (DecisionKind, Option<(usize, usize)>),
    /// Smallest individual NIS in each run.
    pub nis_a: Option<f64>,
    pub nis_b: Option<f64>,
}

impl DecisionDiff {
    /// The two runs paired this measurement differently (a match in one of them, and not
    /// the same landmark), as opposed to new against rejected.
    pub fn pairing(&self) -> bool {
        (self.a.0 == DecisionKind::Matched || self.b.0 == DecisionKind::Matched) && self.a != self.b
    }
}

/// The comparison of two runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunDiff {
    pub a: String,
    pub b: String,
    /// Measurements compared (frames present in both, measurement by measurement).
    pub compared: usize,
    /// Measurements whose decision differs, and frames with at least one.
    pub differing: usize,
    pub differing_frames: usize,
    /// Of those, measurements paired differently, and frames with at least one.
    pub pairing_differences: usize,
    pub pairing_frames: usize,
    /// The first decision difference of any kind, and the first pairing differences (up to
    /// the number asked).
    pub first_difference: Option<DecisionDiff>,
    pub first_pairings: Vec<DecisionDiff>,
    /// Distance between the two estimated positions at each laser frame: (time, m), and its
    /// largest value.
    pub separation: Vec<(f64, f64)>,
    pub max_separation: f64,
    /// When the paths first lie more than [`DIVERGED_M`] apart (s).
    pub diverged_at: Option<f64>,
    /// Each run's error against GPS: (time, m).
    pub gps_error_a: Vec<(f64, f64)>,
    pub gps_error_b: Vec<(f64, f64)>,
}

/// A landmark's identity that two runs share: the measurement that created it (its frame
/// and index). Sequential ids stop agreeing at the first `new` one run has and the other
/// not; creating measurements keep agreeing.
type Origin = (usize, usize);

fn origins(rows: &[DecisionRow]) -> std::collections::HashMap<u64, Origin> {
    rows.iter()
        .filter(|d| d.decision == DecisionKind::New)
        .filter_map(|d| d.landmark.map(|id| (id, (d.frame, d.measurement))))
        .collect()
}

/// A decision as the runs can compare it: the kind and, for a match, the landmark's
/// creating measurement.
fn key(d: &DecisionRow, ids: &std::collections::HashMap<u64, Origin>) -> (DecisionKind, Option<Origin>) {
    let origin = if d.decision == DecisionKind::Matched {
        d.landmark.and_then(|id| ids.get(&id).copied())
    } else {
        None
    };
    (d.decision, origin)
}

/// Compares two runs' decisions, trajectories and GPS errors; keeps the first `first` pairing
/// differences.
#[allow(clippy::too_many_arguments)]
pub fn diff(
    names: (&str, &str),
    decisions: (&[DecisionRow], &[DecisionRow]),
    trajectories: (&[TrajectoryRow], &[TrajectoryRow]),
    gps: (&[GpsResidual], &[GpsResidual]),
    first: usize,
) -> RunDiff {
    let (da, db) = decisions;
    let (ia, ib) = (origins(da), origins(db));
    let mut out = RunDiff {
        a: names.0.to_string(),
        b: names.1.to_string(),
        compared: 0,
        differing: 0,
        differing_frames: 0,
        pairing_differences: 0,
        pairing_frames: 0,
        first_difference: None,
        first_pairings: Vec::new(),
        separation: Vec::new(),
        max_separation: 0.0,
        diverged_at: None,
        gps_error_a: gps.0.iter().map(|r| (r.time, r.error)).collect(),
        gps_error_b: gps.1.iter().map(|r| (r.time, r.error)).collect(),
    };
    let (mut last_frame, mut last_pairing_frame) = (None, None);
    let mut j = 0;
    for x in da {
        while j < db.len() && (db[j].frame, db[j].measurement) < (x.frame, x.measurement) {
            j += 1;
        }
        let Some(y) = db
            .get(j)
            .filter(|y| (y.frame, y.measurement) == (x.frame, x.measurement))
        else {
            continue;
        };
        out.compared += 1;
        let (kx, ky) = (key(x, &ia), key(y, &ib));
        if kx == ky {
            continue;
        }
        let d = DecisionDiff {
            frame: x.frame,
            time: x.time,
            measurement: x.measurement,
            range: x.range,
            bearing: x.bearing,
            a: kx,
            b: ky,
            nis_a: x.nis,
            nis_b: y.nis,
        };
        out.differing += 1;
        if last_frame != Some(x.frame) {
            out.differing_frames += 1;
            last_frame = Some(x.frame);
        }
        if d.pairing() {
            out.pairing_differences += 1;
            if last_pairing_frame != Some(x.frame) {
                out.pairing_frames += 1;
                last_pairing_frame = Some(x.frame);
            }
            if out.first_pairings.len() < first {
                out.first_pairings.push(d.clone());
            }
        }
        if out.first_difference.is_none() {
            out.first_difference = Some(d);
        }
    }
    // Separation: the rows of both trajectories at equal times, in order (an odometry
    // sample and a laser frame may share a time: the poses before and after the update).
    let (ta, tb) = trajectories;
    let (mut i, mut k) = (0, 0);
    while i < ta.len() && k < tb.len() {
        let (r, s) = (&ta[i], &tb[k]);
        if r.time < s.time {
            i += 1;
        } else if s.time < r.time {
            k += 1;
        } else {
            let d = (r.x - s.x).hypot(r.y - s.y);
            out.max_separation = out.max_separation.max(d);
            out.separation.push((r.time, d));
            if d > DIVERGED_M && out.diverged_at.is_none() {
                out.diverged_at = Some(r.time);
            }
            i += 1;
            k += 1;
        }
    }
    out
}

/// One frame of the covariance check.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CovarianceRow {
    pub frame: usize,
    pub time: f64,
    /// The run's pairings in this frame.
    pub pairings: usize,
    /// Of those, individually compatible under Eq. 9's block-diagonal covariance but not
    /// under the joint covariance (NIS above the gate): accepted only because Eq. 9 drops
    /// the vehicle–feature correlations.
    pub block_diagonal_only: usize,
    /// Of those, compatible under the joint covariance but not under Eq. 9.
    pub joint_only: usize,
    /// Over the pairings: the largest and the mean ratio `√(det S_blockdiag / det S_joint)`
    /// of the individual innovation covariances (how much larger Eq. 9's gate is in area).
    pub max_gate_ratio: f64,
    pub mean_gate_ratio: f64,
    /// The pose's position uncertainty `√(P_xx + P_yy)` (m).
    pub pose_sigma: f64,
}

/// An [`Observer`] that re-tests every pairing of the replayed method under both
/// covariance models, at the predicted state (before the update): the method is run on the
/// frame once more to know its pairings (the association is deterministic).
pub struct CovarianceCheck<'a> {
    associator: &'a dyn Associator,
    gate: f64,
    pub rows: Vec<CovarianceRow>,
    /// The first error met (the replay goes on; the row is left out).
    pub error: Option<String>,
}

impl<'a> CovarianceCheck<'a> {
    /// `confidence`: of the individual gate `χ²(2, confidence)`.
    pub fn new(associator: &'a dyn Associator, confidence: f64) -> Self {
        CovarianceCheck {
            associator,
            gate: chi2_quantile(confidence, 2),
            rows: Vec::new(),
            error: None,
        }
    }

    fn row(&self, index: usize, time: f64, frame: &Frame<'_>) -> Result<CovarianceRow, String> {
        let a = self.associator.associate(frame).map_err(|e| e.to_string())?;
        let pairs = crate::assoc::matched_pairs(&a.decisions);
        let feats: Vec<usize> = pairs.iter().map(|&(_, j)| j).collect();
        let cfg = |covariance| CdtConfig {
            covariance,
            ..CdtConfig::default()
        };
        let joint = cdt::individual(frame, &feats, &cfg(CovarianceMode::Joint)).map_err(|e| e.to_string())?;
        let bd =
            cdt::individual(frame, &feats, &cfg(CovarianceMode::BlockDiagonal)).map_err(|e| e.to_string())?;
        let mut row = CovarianceRow {
            frame: index,
            time,
            pairings: pairs.len(),
            pose_sigma: (frame.P[(0, 0)] + frame.P[(1, 1)]).max(0.0).sqrt(),
            ..CovarianceRow::default()
        };
        let mut sum = 0.0;
        for (k, &(i, _)) in pairs.iter().enumerate() {
            let z = &frame.z[i];
            let nis = |(zhat, S): &(nalgebra::Vector2<f64>, nalgebra::Matrix2<f64>)| {
                gating::nis2(&RangeBearing::innovation(z, zhat), S).unwrap_or(f64::INFINITY)
            };
            let (nj, nb) = (nis(&joint[k]), nis(&bd[k]));
            row.block_diagonal_only += usize::from(nb <= self.gate && nj > self.gate);
            row.joint_only += usize::from(nj <= self.gate && nb > self.gate);
            let ratio = (bd[k].1.determinant() / joint[k].1.determinant()).sqrt();
            row.max_gate_ratio = row.max_gate_ratio.max(ratio);
            sum += ratio;
        }
        if !pairs.is_empty() {
            row.mean_gate_ratio = sum / pairs.len() as f64;
        }
        Ok(row)
    }
}

impl Observer for CovarianceCheck<'_> {
    fn predicted(&mut self, index: usize, time: f64, frame: &Frame<'_>) {
        if frame.z.is_empty() {
            return;
        }
        match self.row(index, time, frame) {
            Ok(r) => self.rows.push(r),
            Err(e) => {
                if self.error.is_none() {
                    self.error = Some(format!("frame {index}: {e}"));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: usize, m: usize, decision: &str, landmark: Option<u64>) -> DecisionRow {
        DecisionRow {
            frame,
            time: frame as f64 * 0.2,
            measurement: m,
            range: 10.0,
            bearing: 1.0,
            decision: match decision {
                "matched" => DecisionKind::Matched,
                "new" => DecisionKind::New,
                _ => DecisionKind::Rejected,
            },
            landmark,
            nis: Some(1.0),
            injected: false,
        }
    }

    #[test]
    fn finds_the_first_differences_of_each_kind() {
        let a = vec![
            row(0, 0, "new", Some(0)),
            row(1, 0, "new", Some(1)),
            row(2, 0, "matched", Some(0)),
            row(2, 1, "matched", Some(1)),
            row(3, 0, "matched", Some(1)),
        ];
        let b = vec![
            row(0, 0, "new", Some(0)),
            row(1, 0, "rejected", None),
            row(2, 0, "matched", Some(0)),
            row(2, 1, "new", Some(1)),
            row(3, 0, "matched", Some(0)),
        ];
        let traj = |dx: f64| -> Vec<TrajectoryRow> {
            (0..4)
                .map(|k| TrajectoryRow {
                    time: k as f64 * 0.2,
                    x: k as f64 + dx * k as f64,
                    ..TrajectoryRow::default()
                })
                .collect()
        };
        let (ta, tb) = (traj(0.0), traj(0.5));
        let d = diff(("a", "b"), (&a, &b), (&ta, &tb), (&[], &[]), 10);
        assert_eq!(d.compared, 5);
        assert_eq!((d.differing, d.differing_frames), (3, 3));
        // New against rejected is a difference, not a pairing difference.
        assert_eq!(d.first_difference.as_ref().map(|x| x.frame), Some(1));
        assert!(!d.first_difference.as_ref().is_some_and(DecisionDiff::pairing));
        assert_eq!((d.pairing_differences, d.pairing_frames), (2, 2));
        assert_eq!(
            d.first_pairings
                .iter()
                .map(|x| (x.frame, x.measurement))
                .collect::<Vec<_>>(),
            vec![(2, 1), (3, 0)]
        );
        assert!((d.max_separation - 1.5).abs() < 1e-12);
        assert_eq!(d.diverged_at, None);
        assert_eq!(d.separation.len(), 4);
    }
}
