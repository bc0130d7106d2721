//! Graphs in the text formats GTSAM 4.3 reads: [`write_g2o`] writes a [`Graph`] for
//! `gtsam.readG2o`, and [`read`] reads such a file back ([`Dialect::G2o`]) or a file for
//! `gtsam.load2D` such as GTSAM's own `victoria_park.txt` ([`Dialect::Load2D`]).
//!
//! The records (one per line, fields separated by spaces):
//!
//! | tag | fields | meaning |
//! |---|---|---|
//! | `VERTEX_SE2` | `id x y θ` | a pose's initial value |
//! | `VERTEX_XY` | `id x y` | landmark `L(id)`'s initial value |
//! | `EDGE_SE2`, `ODOMETRY` (also `EDGE2`, `EDGE`) | `i j dx dy dθ a b c d e f` | `BetweenFactor<Pose2>`: `readG2o` reads the six numbers as the information `[[a b c] [b d e] [c e f]]`; `load2D` as a covariance, in that order or TORO's (`a b d e c f` → `[[a b e] [b c f] [e f d]]`), whichever pattern the numbers show |
//! | `BR` | `i j bearing range σ_bearing σ_range` | `BearingRangeFactor2D(i, L(j))`, bearing from the pose's x axis |
//! | `LANDMARK` | `i j lx ly v11 v12 v22` | the same from a point `(lx, ly)` in the pose's frame; σ_bearing = √(v11/10), σ_range = √v11 when v11 ≈ v22 (GTSAM's rule), else 1 and 1 |
//! | `VPSLAM_PRIOR_SE2` | `i x y θ a b c d e f` | a `PriorFactor<Pose2>` with information as in `EDGE_SE2` (GTSAM's readers skip this tag; `tests/gtsam_check.py` adds the factor) |
//! | `VPSLAM_FIX` | `i` | pose `i` held at its value (the check script adds a `NonlinearEquality`) |
//! | `VPSLAM_ROBUST` | `huber k` or `cauchy k` | the kernel on every bearing-range factor |
//!
//! `write_g2o` puts vpslam's own records after every edge: GTSAM's reader stops reading
//! edges at a record it cannot parse as numbers (and at a comment), so there they cost
//! nothing.
//!
//! Values missing from the file are made as `load2D` makes them, in file order: a pose by
//! composing its odometry onto the pose before (the origin for a pose never reached), a
//! landmark from its first sighting. Neither side writes or accepts a comment line; any
//! tag not listed is an error here (GTSAM skips it).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Matrix3, Vector2, Vector3};

use super::graph::{Between, Graph, Prior, RangeBearing};
use super::robust::{Kernel, KernelKind};
use super::se2;
use crate::geometry::wrap_angle;

/// How the six numbers of an odometry record are read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dialect {
    /// `gtsam.readG2o`: information, upper triangle row by row.
    G2o,
    /// `gtsam.load2D` with its default `NoiseFormatAUTO`: a covariance.
    Load2D,
}

/// A file that cannot be read as a graph: the file, the 1-based line, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum GraphFileError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}: {message}")]
    Bad {
        file: String,
        line: usize,
        message: String,
    },
}

/// A graph read from a file, with the file's ids of its poses and landmarks.
#[derive(Clone, Debug)]
pub struct GraphFile {
    pub graph: Graph,
    /// The file's id of each pose, in the graph's order (first mention in the file).
    pub pose_ids: Vec<u64>,
    pub landmark_ids: Vec<u64>,
}

fn num(v: f64) -> String {
    // Shortest round-trip form: the reader gets the same f64 back.
    format!("{v}")
}

/// Writes `g` (its values as the initial estimate) for `gtsam.readG2o`. Bearings are
/// written from the pose's x axis (the graph's [`Graph::bearing_offset`] taken off).
pub fn write_g2o(g: &Graph) -> String {
    let mut s = String::new();
    for (i, p) in g.poses.iter().enumerate() {
        let _ = writeln!(s, "VERTEX_SE2 {i} {} {} {}", num(p.x), num(p.y), num(p.z));
    }
    for (l, p) in g.landmarks.iter().enumerate() {
        let _ = writeln!(s, "VERTEX_XY {l} {} {}", num(p.x), num(p.y));
    }
    let info = |m: &Matrix3<f64>| {
        [m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 1)], m[(1, 2)], m[(2, 2)]]
            .iter()
            .map(|v| num(*v))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for f in &g.between {
        let _ = writeln!(
            s,
            "EDGE_SE2 {} {} {} {} {} {}",
            f.i,
            f.j,
            num(f.z.x),
            num(f.z.y),
            num(f.z.z),
            info(&f.information)
        );
    }
    for f in &g.range_bearing {
        let _ = writeln!(
            s,
            "BR {} {} {} {} {} {}",
            f.pose,
            f.landmark,
            num(wrap_angle(f.bearing - g.bearing_offset)),
            num(f.range),
            num(f.sigma_bearing),
            num(f.sigma_range)
        );
    }
    // vpslam's own records last: GTSAM's reader stops reading edges at a line whose first
    // fields are not numbers (VPSLAM_ROBUST's kernel name, VPSLAM_FIX's single field).
    for (i, f) in g.fixed.iter().enumerate() {
        if *f {
            let _ = writeln!(s, "VPSLAM_FIX {i}");
        }
    }
    for f in &g.priors {
        let _ = writeln!(
            s,
            "VPSLAM_PRIOR_SE2 {} {} {} {} {}",
            f.i,
            num(f.z.x),
            num(f.z.y),
            num(f.z.z),
            info(&f.information)
        );
    }
    if let Some(k) = &g.kernel {
        let name = match k.kind {
            KernelKind::Huber => "huber",
            KernelKind::Cauchy => "cauchy",
        };
        let _ = writeln!(s, "VPSLAM_ROBUST {name} {}", num(k.width));
    }
    s
}

/// Reads a graph file (see the module docs).
pub fn read(path: &Path, dialect: Dialect) -> Result<GraphFile, GraphFileError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| GraphFileError::Io {
        file: file.clone(),
        source,
    })?;
    parse(&text, &file, dialect)
}

/// [`read`] from text; `file` names it in messages.
pub fn parse(text: &str, file: &str, dialect: Dialect) -> Result<GraphFile, GraphFileError> {
    let mut r = Reader::default();
    for (k, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        let Some((&tag, rest)) = fields.split_first() else {
            continue;
        };
        let rec = Record {
            file,
            line: k + 1,
            tag,
            rest,
        };
        r.record(&rec, dialect)?;
    }
    Ok(r.finish())
}

/// One record (line) of a graph file: its tag and the fields after it, and where it is.
struct Record<'a> {
    file: &'a str,
    /// 1-based.
    line: usize,
    tag: &'a str,
    rest: &'a [&'a str],
}

impl Record<'_> {
    /// The error `message` at this record's line.
    fn bad(&self, message: String) -> GraphFileError {
        GraphFileError::Bad {
            file: self.file.to_string(),
            line: self.line,
            message,
        }
    }

    /// The fields as `n` finite numbers.
    fn want(&self, n: usize) -> Result<Vec<f64>, GraphFileError> {
        let tag = self.tag;
        if self.rest.len() != n {
            return Err(self.bad(format!("{tag}: expected {n} fields, found {}", self.rest.len())));
        }
        self.rest
            .iter()
            .enumerate()
            .map(|(c, f)| {
                f.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                    self.bad(format!("{tag}: field {}: expected a number, found `{f}`", c + 1))
                })
            })
            .collect()
    }

    /// Field value `v` as an id (a non-negative integer).
    fn id(&self, v: f64) -> Result<u64, GraphFileError> {
        if v >= 0.0 && v.fract() == 0.0 && v < 9.0e15 {
            Ok(v as u64)
        } else {
            Err(self.bad(format!(
                "{}: expected a non-negative integer id, found {v}",
                self.tag
            )))
        }
    }

    /// The information matrix of an odometry record's six numbers `c` (see the module
    /// docs): as given for `readG2o`, the inverse of the covariance for `load2D`.
    fn odometry_information(&self, c: &[f64], dialect: Dialect) -> Result<Matrix3<f64>, GraphFileError> {
        let tag = self.tag;
        match dialect {
            Dialect::G2o => Ok(upper(c)),
            Dialect::Load2D => {
                let cov = if c[1] == 0.0
                    && c[2] == 0.0
                    && c[4] == 0.0
                    && c[0] != 0.0
                    && c[3] != 0.0
                    && c[5] != 0.0
                {
                    upper(c)
                } else if c[1] == 0.0
                    && c[4] == 0.0
                    && c[5] == 0.0
                    && c[0] != 0.0
                    && c[2] != 0.0
                    && c[3] != 0.0
                {
                    // TORO's order: xx xy yy θθ xθ yθ.
                    upper(&[c[0], c[1], c[4], c[2], c[5], c[3]])
                } else {
                    return Err(self.bad(format!(
                        "{tag}: covariance `{}` is neither diagonal in g2o's order nor in TORO's: load2D refuses it too (give the noise format, or write EDGE_SE2 with an information matrix for readG2o)",
                        self.rest[5..].join(" ")
                    )));
                };
                cov.try_inverse()
                    .filter(|m| m.iter().all(|v| v.is_finite()))
                    .ok_or_else(|| self.bad(format!("{tag}: covariance is singular")))
            }
        }
    }

    /// The kernel of a `VPSLAM_ROBUST` record.
    fn kernel(&self) -> Result<Kernel, GraphFileError> {
        let (tag, rest) = (self.tag, self.rest);
        if rest.len() != 2 {
            return Err(self.bad(format!(
                "{tag}: expected a kernel and a width, found {} fields",
                rest.len()
            )));
        }
        let kind = match rest[0] {
            "huber" => KernelKind::Huber,
            "cauchy" => KernelKind::Cauchy,
            other => return Err(self.bad(format!("{tag}: unknown kernel `{other}` (huber or cauchy)"))),
        };
        let width = rest[1]
            .parse::<f64>()
            .ok()
            .filter(|w| w.is_finite() && *w > 0.0)
            .ok_or_else(|| {
                self.bad(format!(
                    "{tag}: width: expected a positive number, found `{}`",
                    rest[1]
                ))
            })?;
        Ok(Kernel::new(kind, width))
    }
}

fn upper(c: &[f64]) -> Matrix3<f64> {
    Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5])
}

#[derive(Default)]
struct Reader {
    graph: Graph,
    pose_index: HashMap<u64, usize>,
    pose_ids: Vec<u64>,
    pose_value: Vec<Option<Vector3<f64>>>,
    landmark_index: HashMap<u64, usize>,
    landmark_ids: Vec<u64>,
    landmark_value: Vec<Option<Vector2<f64>>>,
    fix: Vec<usize>,
}

impl Reader {
    fn pose(&mut self, id: u64) -> usize {
        *self.pose_index.entry(id).or_insert_with(|| {
            self.pose_ids.push(id);
            self.pose_value.push(None);
            self.pose_ids.len() - 1
        })
    }

    fn landmark(&mut self, id: u64) -> usize {
        *self.landmark_index.entry(id).or_insert_with(|| {
            self.landmark_ids.push(id);
            self.landmark_value.push(None);
            self.landmark_ids.len() - 1
        })
    }

    /// load2D's initial values: `j = i ∘ z` for a pose not yet valued (the origin for `i`).
    fn odometry(&mut self, i: usize, j: usize, z: &Vector3<f64>) {
        let pi = *self.pose_value[i].get_or_insert_with(Vector3::zeros);
        if self.pose_value[j].is_none() {
            self.pose_value[j] = Some(se2::compose(&pi, z));
        }
    }

    /// Adds what record `rec` says to the graph.
    fn record(&mut self, rec: &Record, dialect: Dialect) -> Result<(), GraphFileError> {
        match rec.tag {
            "VERTEX_SE2" | "VERTEX2" | "VERTEX" => {
                let v = rec.want(4)?;
                let i = self.pose(rec.id(v[0])?);
                self.pose_value[i] = Some(Vector3::new(v[1], v[2], wrap_angle(v[3])));
            }
            "VERTEX_XY" => {
                let v = rec.want(3)?;
                let l = self.landmark(rec.id(v[0])?);
                self.landmark_value[l] = Some(Vector2::new(v[1], v[2]));
            }
            "EDGE_SE2" | "EDGE2" | "EDGE" | "ODOMETRY" => self.between(rec, dialect)?,
            "BR" | "LANDMARK" => self.range_bearing(rec)?,
            "VPSLAM_PRIOR_SE2" => {
                let v = rec.want(10)?;
                let i = self.pose(rec.id(v[0])?);
                self.graph.priors.push(Prior {
                    i,
                    z: Vector3::new(v[1], v[2], wrap_angle(v[3])),
                    information: upper(&v[4..10]),
                });
            }
            "VPSLAM_FIX" => {
                let v = rec.want(1)?;
                let i = self.pose(rec.id(v[0])?);
                self.fix.push(i);
            }
            "VPSLAM_ROBUST" => self.graph.kernel = Some(rec.kernel()?),
            t if t.starts_with('#') => {
                return Err(rec.bad(
                    "a comment line: GTSAM's readers stop reading edges at one, so graph files have none"
                        .into(),
                ))
            }
            other => return Err(rec.bad(format!("unknown record `{other}`"))),
        }
        Ok(())
    }

    /// An odometry record: a relative-pose factor, and load2D's initial value of its
    /// second pose.
    fn between(&mut self, rec: &Record, dialect: Dialect) -> Result<(), GraphFileError> {
        let v = rec.want(11)?;
        let (i, j) = (self.pose(rec.id(v[0])?), self.pose(rec.id(v[1])?));
        let z = Vector3::new(v[2], v[3], wrap_angle(v[4]));
        let information = rec.odometry_information(&v[5..11], dialect)?;
        self.odometry(i, j, &z);
        self.graph.between.push(Between { i, j, z, information });
        Ok(())
    }

    /// A `BR` or `LANDMARK` record: a range-bearing factor, and the landmark's initial
    /// value from its first sighting.
    fn range_bearing(&mut self, rec: &Record) -> Result<(), GraphFileError> {
        let (v, bearing, range, sb, sr) = if rec.tag == "BR" {
            let v = rec.want(6)?;
            let (b, rg, sb, sr) = (v[2], v[3], v[4], v[5]);
            (v, b, rg, sb, sr)
        } else {
            let v = rec.want(7)?;
            let (b, rg) = (v[3].atan2(v[2]), v[2].hypot(v[3]));
            let (sb, sr) = if (v[4] - v[6]).abs() < 1e-4 {
                ((v[4] / 10.0).sqrt(), v[4].sqrt())
            } else {
                (1.0, 1.0)
            };
            (v, b, rg, sb, sr)
        };
        let pose = self.pose(rec.id(v[0])?);
        let landmark = self.landmark(rec.id(v[1])?);
        if self.landmark_value[landmark].is_none() {
            let p = self.pose_value[pose].unwrap_or_else(Vector3::zeros);
            let a = p.z + bearing;
            self.landmark_value[landmark] = Some(Vector2::new(p.x + range * a.cos(), p.y + range * a.sin()));
        }
        self.graph.range_bearing.push(RangeBearing {
            pose,
            landmark,
            range,
            bearing: wrap_angle(bearing),
            sigma_range: sr,
            sigma_bearing: sb,
        });
        Ok(())
    }

    /// The graph read: values missing from the file made as load2D makes them, the
    /// fixed poses marked.
    fn finish(self) -> GraphFile {
        let mut graph = self.graph;
        graph.poses = self
            .pose_value
            .iter()
            .map(|p| p.unwrap_or_else(Vector3::zeros))
            .collect();
        graph.landmarks = self
            .landmark_value
            .iter()
            .map(|p| p.unwrap_or_else(Vector2::zeros))
            .collect();
        graph.fixed = vec![false; graph.poses.len()];
        for i in self.fix {
            graph.fixed[i] = true;
        }
        graph.bearing_offset = 0.0;
        GraphFile {
            graph,
            pose_ids: self.pose_ids,
            landmark_ids: self.landmark_ids,
        }
    }
}

impl Default for Graph {
    fn default() -> Self {
        Graph {
            poses: Vec::new(),
            landmarks: Vec::new(),
            fixed: Vec::new(),
            between: Vec::new(),
            priors: Vec::new(),
            range_bearing: Vec::new(),
            bearing_offset: 0.0,
            kernel: None,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn load2d_reads_victoria_park_records_as_gtsam_does() {
        let text = "ODOMETRY 0 1 0.5 0 0.1 0.0001 0 0 4e-06 0 4e-06\nLANDMARK 1 5 11.5387 -3.2007 0.4 0 0.4\nODOMETRY 1 2 1 0 0 0.0001 0 0 4e-06 0 4e-06\n";
        let f = parse(text, "vp.txt", Dialect::Load2D).unwrap();
        let g = &f.graph;
        assert_eq!(f.pose_ids, vec![0, 1, 2]);
        assert_eq!(f.landmark_ids, vec![5]);
        assert!((g.between[0].information[(0, 0)] - 1e4).abs() < 1e-6);
        assert!((g.between[0].information[(2, 2)] - 2.5e5).abs() < 1e-3);
        let rb = &g.range_bearing[0];
        assert!((rb.bearing - (-0.270585205)).abs() < 1e-8);
        assert!((rb.sigma_bearing - 0.2).abs() < 1e-12 && (rb.sigma_range - 0.4f64.sqrt()).abs() < 1e-12);
        // Initial values: composed odometry, the landmark from its first sighting.
        assert!(
            (g.poses[2] - se2::compose(&Vector3::new(0.5, 0.0, 0.1), &Vector3::new(1.0, 0.0, 0.0))).norm()
                < 1e-15
        );
        let seen = se2::transform_to(&g.poses[1], &g.landmarks[0]);
        assert!((seen - Vector2::new(11.5387, -3.2007)).norm() < 1e-9);
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0\n", "g.g2o", Dialect::G2o).unwrap_err();
        assert_eq!(e.to_string(), "g.g2o:2: EDGE_SE2: expected 11 fields, found 4");
        let e = parse("BR 0 1 x 2 0.1 0.1\n", "g.g2o", Dialect::G2o).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("g.g2o:1: BR: field 3: expected a number"),
            "{e}"
        );
        let e = parse("ODOMETRY 0 1 1 0 0 1 0.5 0 1 0 1\n", "vp.txt", Dialect::Load2D).unwrap_err();
        assert!(e.to_string().contains("neither diagonal"), "{e}");
        let e = parse("EDGE_SE2_XY 0 1 1 0 1 0 1\n", "g.g2o", Dialect::G2o).unwrap_err();
        assert_eq!(e.to_string(), "g.g2o:1: unknown record `EDGE_SE2_XY`");
    }
}
