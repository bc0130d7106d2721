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
pub fn individual(model: &dyn JointModel, z: &[Vector2<f64>], gate: f64) -> Result<Compat, AssocError> {
    let mut out = Compat::default();
    individual_into(model, z, gate, &mut out)?;
    Ok(out)
}

/// [`individual`] into `out`, reusing its vectors (no allocation once they have grown).
pub fn individual_into(
    model: &dyn JointModel,
    z: &[Vector2<f64>],
    gate: f64,
    out: &mut Compat,
) -> Result<(), AssocError> {
    let n = model.len();
    out.candidates.resize_with(z.len(), Vec::new);
    out.min_nis.clear();
    for (zi, list) in z.iter().zip(out.candidates.iter_mut()) {
        list.clear();
        let mut best = f64::INFINITY;
        for j in 0..n {
            let v = model.innovation(zi, j);
            let d = nis2(&v, &model.s_block(j, j))?;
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
