//! The ACFR tree-trunk detector that produced `measurements.dat` from the raw Victoria
//! Park laser scans (the steps of `docs/victoria-park.md`, after ACFR's `detectTreesI16`).
//!
//! A scan is [`BEAMS`] ranges in metres, beam `k` at angle `k·π/360` in the laser frame
//! (0 = right, π/2 = ahead, π = left).
//!
//! Floating point matters here. Angles are computed as `(k·π)/360` and the angular tests
//! of steps 2 and 5 compare differences of those angles with `10π/360` and `2π/360` in
//! floating point, as the original MATLAB does (`(0:360)*pi/360`). A gap of exactly 10
//! (step 2) or 2 (step 5) beams then sits on the threshold and is decided by rounding:
//! "more than 10π/360" holds for 170 of the 351 beam positions, "below 2π/360" for 158
//! of 359. Comparing beam counts exactly, or computing angles as `k·(π/360)`, changes
//! the output of laser-sample scans 399.271 s and 994.444 s; this formulation
//! reproduces `measurements.dat` on all 33 sample scans (tests/detect.rs).
//!
//! [`detect`] is a pure function of one scan: ranges in, trees out; no file access. The
//! readers of raw scans live in [`crate::data`] (`LASER.txt`, `aa3_lsr2.mat`, any file in
//! those formats: [`crate::data::for_each_scan`]), which runs this detector on every scan
//! of the raw sets; `vpslam detect` composes the two and prints the rows with
//! [`crate::data::detections::format_measurements`].

use std::f64::consts::PI;

use serde::Serialize;

/// Beams per scan (0.5° resolution over 180°).
pub const BEAMS: usize = 361;
/// Angle between consecutive beams (rad).
pub const BEAM_SPACING: f64 = PI / 360.0;
/// Step 1: beams at or beyond this range (m) are no return (the files use 81.91 m).
pub const MAX_RANGE: f64 = 75.0;
/// Step 7: a segment must start farther than this (m).
pub const MIN_RANGE: f64 = 1.0;
/// Step 7: a segment must start above this angle and end below π minus it (rad).
pub const EDGE_MARGIN: f64 = 5.0 * PI / 306.0;
/// Step 2: a range difference (m) between consecutive points above this starts a segment.
pub const RANGE_JUMP: f64 = 1.5;
/// Step 2: an angle difference (rad) between consecutive points above this starts a segment.
pub const ANGULAR_GAP: f64 = 10.0 * PI / 360.0;
/// Step 4: segment ends closer than this (m) to a later segment's start mark both as part
/// of a larger object.
pub const NEIGHBOUR_DISTANCE: f64 = 3.0;
/// Step 4: how many following segments are compared with each segment's end.
pub const NEIGHBOUR_SPAN: usize = 3;
/// Step 6: the largest chord (start to end point) of a trunk (m).
pub const MAX_CHORD: f64 = 1.0;
/// Step 5: an angular gap below this (rad) between adjacent segments means one occludes
/// the other; the one behind is dropped.
pub const MIN_ANGULAR_SEPARATION: f64 = 2.0 * PI / 360.0;

/// One tree detection in the laser frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Detection {
    /// Range to the trunk centre (m).
    pub range: f64,
    /// Bearing (rad, laser frame: 0 right, π/2 ahead, π left).
    pub bearing: f64,
    /// Trunk diameter (m).
    pub diameter: f64,
}

/// A scan the detector cannot process.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The scan does not have [`BEAMS`] ranges.
    #[error("expected {BEAMS} ranges, found {0}")]
    WrongLength(usize),
    /// A range is NaN or negative (`+∞` is accepted as no return).
    #[error("range {beam} is {value}, expected a non-negative number")]
    BadRange { beam: usize, value: f64 },
}

/// Angle of beam `k`, computed as the original does (`(k·π)/360`).
fn beam_angle(k: usize) -> f64 {
    k as f64 * PI / 360.0
}

/// Detects tree trunks in one scan (steps 1–9 of the ACFR detector), in increasing
/// bearing order. `ranges` holds [`BEAMS`] ranges in metres.
///
/// ```
/// use vpslam::detect::{detect, BEAMS};
///
/// // No returns except a 3-beam trunk 10 m away, straight ahead.
/// let mut ranges = vec![81.91; BEAMS];
/// ranges[179..182].fill(10.0);
/// let trees = detect(&ranges)?;
/// assert_eq!(trees.len(), 1);
/// assert!((trees[0].bearing - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
/// assert!((trees[0].range - 10.13090).abs() < 1e-5 && (trees[0].diameter - 0.26180).abs() < 1e-5);
/// # Ok::<(), vpslam::detect::DetectError>(())
/// ```
pub fn detect(ranges: &[f64]) -> Result<Vec<Detection>, DetectError> {
    if ranges.len() != BEAMS {
        return Err(DetectError::WrongLength(ranges.len()));
    }
    if let Some((beam, &value)) = ranges.iter().enumerate().find(|(_, r)| r.is_nan() || **r < 0.0) {
        return Err(DetectError::BadRange { beam, value });
    }

    // Step 1: points = beams with a return, in angle order.
    let mut range = [0.0; BEAMS];
    let mut angle = [0.0; BEAMS];
    let mut n = 0;
    for (k, &r) in ranges.iter().enumerate() {
        if r < MAX_RANGE {
            range[n] = r;
            angle[n] = beam_angle(k);
            n += 1;
        }
    }
    if n == 0 {
        return Ok(Vec::new());
    }

    // Steps 2–3: segments as [first, last] positions among the points.
    let mut first = [0usize; BEAMS];
    let mut last = [0usize; BEAMS];
    let mut segments = 0;
    first[0] = 0;
    for p in 1..n {
        if (range[p] - range[p - 1]).abs() > RANGE_JUMP || angle[p] - angle[p - 1] > ANGULAR_GAP {
            last[segments] = p - 1;
            segments += 1;
            first[segments] = p;
        }
    }
    last[segments] = n - 1;
    segments += 1;
    let xy = |p: usize| (range[p] * angle[p].cos(), range[p] * angle[p].sin());

    let mut flagged = [false; BEAMS];
    // Step 4: an end near the start of one of the next NEIGHBOUR_SPAN segments.
    let near2 = NEIGHBOUR_DISTANCE * NEIGHBOUR_DISTANCE;
    for g in 1..=NEIGHBOUR_SPAN {
        for i in 0..segments.saturating_sub(g) {
            let (xe, ye) = xy(last[i]);
            let (xs, ys) = xy(first[i + g]);
            let (dx, dy) = (xs - xe, ys - ye);
            if dx * dx + dy * dy < near2 {
                flagged[i] = true;
                flagged[i + g] = true;
            }
        }
    }
    // Step 5: adjacent segments almost touching in angle: drop the one behind.
    for i in 0..segments.saturating_sub(1) {
        if angle[first[i + 1]] - angle[last[i]] < MIN_ANGULAR_SEPARATION {
            if range[first[i + 1]] > range[last[i]] {
                flagged[i + 1] = true;
            } else {
                flagged[i] = true;
            }
        }
    }

    let mut out = Vec::new();
    let chord2 = MAX_CHORD * MAX_CHORD;
    for i in 0..segments {
        if flagged[i] {
            continue;
        }
        let (s, e) = (first[i], last[i]);
        // Step 6: chord.
        let ((xs, ys), (xe, ye)) = (xy(s), xy(e));
        let (dx, dy) = (xe - xs, ye - ys);
        if dx * dx + dy * dy >= chord2 {
            continue;
        }
        // Step 7: not too close, not at the edges of the field of view.
        let (rs, re, a_s, a_e) = (range[s], range[e], angle[s], angle[e]);
        if !(rs > MIN_RANGE && a_s > EDGE_MARGIN && a_e < PI - EDGE_MARGIN) {
            continue;
        }
        // Step 8: width, and a trunk must be roughly perpendicular to the beam.
        let d = (a_e + BEAM_SPACING - a_s) * (rs + re) / 2.0;
        if (rs - re).abs() >= d / 3.0 {
            continue;
        }
        // Step 9: centre range from the middle point(s) plus the radius.
        let mid = (s + e) as f64 / 2.0;
        let (lo, hi) = (mid.floor() as usize, mid.ceil() as usize);
        let r_mid = (range[lo] + range[hi]) / 2.0;
        out.push(Detection {
            range: r_mid + d / 2.0,
            bearing: (a_s + a_e) / 2.0,
            diameter: d,
        });
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn empty_scan() -> Vec<f64> {
        vec![81.91; BEAMS]
    }

    /// A flat patch of `width` beams at `r` metres, starting at beam `k0`.
    fn with_patch(mut scan: Vec<f64>, k0: usize, width: usize, r: f64) -> Vec<f64> {
        scan[k0..k0 + width].fill(r);
        scan
    }

    #[test]
    fn rejects_wrong_length_and_nan() {
        assert_eq!(detect(&[1.0; 360]), Err(DetectError::WrongLength(360)));
        assert_eq!(detect(&[1.0; 362]), Err(DetectError::WrongLength(362)));
        let mut s = empty_scan();
        s[7] = f64::NAN;
        assert!(matches!(detect(&s), Err(DetectError::BadRange { beam: 7, .. })));
    }

    #[test]
    fn no_returns_no_trees() {
        assert!(detect(&empty_scan()).unwrap().is_empty());
    }

    #[test]
    fn isolated_trunk_known_answer() {
        // Three beams 170..=172 at 10 m: d = (2+1)·π/360 · 10, R = range at position 1.
        let scan = with_patch(empty_scan(), 170, 3, 10.0);
        let got = detect(&scan).unwrap();
        assert_eq!(got.len(), 1);
        let d = 3.0 * PI / 360.0 * 10.0;
        assert!((got[0].diameter - d).abs() < 1e-12);
        assert!((got[0].range - (10.0 + d / 2.0)).abs() < 1e-12);
        assert!((got[0].bearing - 171.0 * PI / 360.0).abs() < 1e-12);
    }

    #[test]
    fn wide_object_is_not_a_trunk() {
        // 40 beams at 10 m: chord ≈ 3.5 m > 1 m.
        let scan = with_patch(empty_scan(), 150, 40, 10.0);
        assert!(detect(&scan).unwrap().is_empty());
    }

    #[test]
    fn edges_and_close_objects_are_dropped() {
        assert!(detect(&with_patch(empty_scan(), 2, 3, 10.0)).unwrap().is_empty());
        assert!(detect(&with_patch(empty_scan(), 356, 3, 10.0))
            .unwrap()
            .is_empty());
        assert!(detect(&with_patch(empty_scan(), 170, 3, 0.9)).unwrap().is_empty());
    }

    #[test]
    fn neighbouring_segments_are_flagged() {
        // Two trunks whose facing ends are 2 m apart (range jump > 1.5 m, so two segments).
        let scan = with_patch(with_patch(empty_scan(), 170, 3, 10.0), 173, 3, 12.0);
        assert!(detect(&scan).unwrap().is_empty());
    }

    #[test]
    fn occluded_neighbour_behind_is_dropped() {
        // Adjacent beams, 10 m then 20 m: the segments are 10 m apart (no step-4 flag) but
        // the angular gap is one beam, so the farther one is dropped.
        let scan = with_patch(with_patch(empty_scan(), 170, 3, 10.0), 173, 2, 20.0);
        let got = detect(&scan).unwrap();
        assert_eq!(got.len(), 1);
        assert!((got[0].bearing - 171.0 * PI / 360.0).abs() < 1e-12);
    }
}
