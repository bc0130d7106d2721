//! Individual gating and χ² quantiles, shared by every method.

use nalgebra::Vector2;
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::{AssocError, JointModel};

/// χ² quantiles `χ²(dof, confidence)` for one confidence, cached for small dof.
#[derive(Clone, Debug)]
pub struct Chi2Table {
    confidence: f64,
    cache: Vec<f64>,
}

impl Chi2Table {
    /// Quantiles cached for dof `0..=max_dof`; larger dof are computed on demand.
    pub fn new(confidence: f64, max_dof: usize) -> Self {
        let cache = (0..=max_dof).map(|d| chi2_quantile(confidence, d)).collect();
        Chi2Table { confidence, cache }
    }

    pub fn confidence(&self) -> f64 {
        self.confidence
    }

    /// `χ²(dof, confidence)`; 0 for dof 0.
    pub fn get(&self, dof: usize) -> f64 {
        match self.cache.get(dof) {
            Some(q) => *q,
            None => chi2_quantile(self.confidence, dof),
        }
    }
}

/// One quantile `χ²(dof, confidence)` computed once: associators keep one per gate so that
/// a frame does not pay for the inverse CDF (an iterative root search in statrs).
#[derive(Clone, Copy, Debug)]
pub struct CachedQuantile {
    confidence: f64,
    dof: usize,
    value: f64,
}

impl CachedQuantile {
    pub fn new(confidence: f64, dof: usize) -> Self {
        CachedQuantile {
            confidence,
            dof,
            value: chi2_quantile(confidence, dof),
        }
    }

    /// `χ²(dof, confidence)`: the cached value when `confidence` is the cached one, else
    /// computed (the configuration of an associator is a public field and may change).
    pub fn get(&self, confidence: f64) -> f64 {
        if confidence == self.confidence {
            self.value
        } else {
            chi2_quantile(confidence, self.dof)
        }
    }
}

/// `χ²(dof, confidence)`, the NIS below which a `dof`-dimensional Gaussian innovation falls
/// with probability `confidence`. Returns 0 for dof 0 and +∞ for confidence ≥ 1.
pub fn chi2_quantile(confidence: f64, dof: usize) -> f64 {
    if dof == 0 {
        return 0.0;
    }
    if confidence >= 1.0 {
        return f64::INFINITY;
    }
    if confidence <= 0.0 {
        return 0.0;
    }
    match ChiSquared::new(dof as f64) {
        Ok(d) => d.inverse_cdf(confidence),
        Err(_) => f64::NAN,
    }
}

/// An individually compatible feature for one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Local feature index in the [`JointModel`].
    pub j: usize,
    /// Individual NIS `νᵀ S_jj⁻¹ ν`.
    pub nis: f64,
}

/// The individual-compatibility table of a frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Compat {
    /// Per measurement, its individually compatible features sorted by NIS (ties by index).
    pub candidates: Vec<Vec<Candidate>>,
    /// Per measurement, the smallest NIS over all features of the model (∞ if none).
    pub min_nis: Vec<f64>,
    /// Individual tests made: measurements × features.
    pub tests: u64,
}

/// NIS `νᵀ S⁻¹ ν` of a 2-vector with a 2×2 covariance; an error if `S` is not positive
/// definite.
pub fn nis2(v: &Vector2<f64>, S: &nalgebra::Matrix2<f64>) -> Result<f64, AssocError> {
    let (a, b, c, d) = (S[(0, 0)], S[(0, 1)], S[(1, 0)], S[(1, 1)]);
    let bc = 0.5 * (b + c);
    let det = a * d - bc * bc;
    if !(a > 0.0 && det > 0.0 && det.is_finite()) {
        return Err(AssocError::NotPositiveDefinite(format!(
            "2×2 block [[{a}, {b}], [{c}, {d}]]"
        )));
    }
    Ok((d * v.x * v.x - 2.0 * bc * v.x * v.y + a * v.y * v.y) / det)
}

/// Tests every measurement against every feature of `model` with gate `gate` (a NIS
/// threshold, usually `χ²(2, individual confidence)`).
pub fn individual<M: JointModel + ?Sized>(
    model: &M,
    z: &[Vector2<f64>],
    gate: f64,
) -> Result<Compat, AssocError> {
    let mut out = Compat::default();
    individual_into(model, z, gate, &mut out)?;
    Ok(out)
}

/// The terms of [`nis2`] that depend only on the block `S`.
#[derive(Clone, Copy)]
struct Block {
    a: f64,
    bc: f64,
    d: f64,
    det: f64,
}

/// Relative margin of the division-free rejection in [`individual_into`], far above the
/// few ulps of rounding it has to cover.
const SKIP_MARGIN: f64 = 1.0 + 1e-12;

/// [`individual`] into `out`, reusing its vectors (no allocation once they have grown).
///
/// The result is exactly that of evaluating [`nis2`] for every pair: the terms of each
/// block are computed once per feature, and a pair whose numerator `q` exceeds
/// `det · max(best, gate) · (1 + 10⁻¹²)` (a positive normal number) is passed over without the
/// division, because then `q / det` rounds to more than both the gate and the best NIS
/// so far: it can neither be a candidate nor the minimum. The first non positive
/// definite block is an error whenever there is a measurement, as with [`nis2`].
pub fn individual_into<M: JointModel + ?Sized>(
    model: &M,
    z: &[Vector2<f64>],
    gate: f64,
    out: &mut Compat,
) -> Result<(), AssocError> {
    let n = model.len();
    out.candidates.resize_with(z.len(), Vec::new);
    out.min_nis.clear();
    out.tests = (z.len() * n) as u64;
    if z.is_empty() {
        return Ok(());
    }
    let mut blocks = Vec::with_capacity(n);
    for j in 0..n {
        let S = model.s_block(j, j);
        let (a, b, c, d) = (S[(0, 0)], S[(0, 1)], S[(1, 0)], S[(1, 1)]);
        let bc = 0.5 * (b + c);
        let det = a * d - bc * bc;
        if !(a > 0.0 && det > 0.0 && det.is_finite()) {
            return Err(AssocError::NotPositiveDefinite(format!(
                "2×2 block [[{a}, {b}], [{c}, {d}]]"
            )));
        }
        blocks.push(Block { a, bc, d, det });
    }
    for (zi, list) in z.iter().zip(out.candidates.iter_mut()) {
        list.clear();
        let mut best = f64::INFINITY;
        for (j, t) in blocks.iter().enumerate() {
            let v = model.innovation(zi, j);
            // The numerator of `nis2`, the same expression.
            let q = t.d * v.x * v.x - 2.0 * t.bc * v.x * v.y + t.a * v.y * v.y;
            // Only a positive normal bound has the relative rounding error the margin
            // covers (∞, zero, subnormal, negative or NaN bounds never skip).
            let bound = t.det * best.max(gate) * SKIP_MARGIN;
            if bound >= f64::MIN_POSITIVE && q > bound {
                continue;
            }
            let d = q / t.det;
            best = best.min(d);
            if d <= gate {
                list.push(Candidate { j, nis: d });
            }
        }
        list.sort_by(|p, q| p.nis.total_cmp(&q.nis).then(p.j.cmp(&q.j)));
        out.min_nis.push(best);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn chi2_quantiles_match_tables() {
        assert_relative_eq!(chi2_quantile(0.99, 2), 9.2103, epsilon = 1e-4);
        assert_relative_eq!(chi2_quantile(0.95, 2), 5.9915, epsilon = 1e-4);
        assert_relative_eq!(chi2_quantile(0.99, 4), 13.2767, epsilon = 1e-4);
        assert_relative_eq!(chi2_quantile(0.99, 10), 23.2093, epsilon = 1e-4);
        let t = Chi2Table::new(0.99, 4);
        assert_relative_eq!(t.get(20), chi2_quantile(0.99, 20));
        assert_eq!(t.get(0), 0.0);
    }

    /// A model of given predictions and diagonal blocks (off-diagonal blocks zero).
    struct Table {
        zhat: Vec<Vector2<f64>>,
        S: Vec<nalgebra::Matrix2<f64>>,
    }
    impl JointModel for Table {
        fn len(&self) -> usize {
            self.zhat.len()
        }
        fn feature(&self, j: usize) -> usize {
            j
        }
        fn zhat(&self, j: usize) -> Vector2<f64> {
            self.zhat[j]
        }
        fn s_block(&self, j: usize, l: usize) -> nalgebra::Matrix2<f64> {
            if j == l {
                self.S[j]
            } else {
                nalgebra::Matrix2::zeros()
            }
        }
        fn angular(&self) -> [bool; 2] {
            [false, true]
        }
    }

    #[test]
    fn gating_equals_nis2_on_every_pair() {
        let mut st = 11u64;
        let mut next = || {
            st = st
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..200 {
            let n = 1 + case % 17;
            let scale = [1e-3, 1.0, 1e3][case % 3];
            let model = Table {
                zhat: (0..n)
                    .map(|_| Vector2::new(40.0 * next(), 6.0 * next() - 3.0))
                    .collect(),
                S: (0..n)
                    .map(|_| {
                        let (a, d) = (scale * (0.01 + next()), scale * (0.001 + next()));
                        let b = (next() - 0.5) * (a * d).sqrt();
                        nalgebra::Matrix2::new(a, b, b * (1.0 + 1e-15), d)
                    })
                    .collect(),
            };
            let mut z: Vec<Vector2<f64>> = (0..1 + case % 7)
                .map(|_| Vector2::new(40.0 * next(), 6.0 * next() - 3.0))
                .collect();
            // Exactly on a prediction, and a NaN measurement.
            z.push(model.zhat[0]);
            if case % 5 == 0 {
                z.push(Vector2::new(f64::NAN, 0.0));
            }
            for gate in [0.0, 9.21, 1e6, f64::INFINITY] {
                let got = individual(&model, &z, gate).expect("PD");
                for (i, zi) in z.iter().enumerate() {
                    let mut want = Vec::new();
                    let mut best = f64::INFINITY;
                    for j in 0..n {
                        let d = nis2(&model.innovation(zi, j), &model.S[j]).expect("PD");
                        best = best.min(d);
                        if d <= gate {
                            want.push(Candidate { j, nis: d });
                        }
                    }
                    want.sort_by(|p, q| p.nis.total_cmp(&q.nis).then(p.j.cmp(&q.j)));
                    assert_eq!(got.candidates[i], want, "case {case}, gate {gate}");
                    assert_eq!(got.min_nis[i].to_bits(), best.to_bits(), "case {case}");
                }
            }
        }
        let bad = Table {
            zhat: vec![Vector2::zeros(); 2],
            S: vec![
                nalgebra::Matrix2::identity(),
                nalgebra::Matrix2::new(1.0, 2.0, 2.0, 1.0),
            ],
        };
        assert!(individual(&bad, &[Vector2::new(1.0, 0.0)], 9.0).is_err());
        assert!(individual(&bad, &[], 9.0).is_ok());
    }

    #[test]
    fn nis2_rejects_indefinite() {
        let v = Vector2::new(1.0, 1.0);
        assert!(nis2(&v, &nalgebra::Matrix2::new(1.0, 2.0, 2.0, 1.0)).is_err());
        assert_relative_eq!(
            nis2(&v, &nalgebra::Matrix2::new(2.0, 0.0, 0.0, 0.5)).unwrap_or(0.0),
            2.5
        );
    }
}
