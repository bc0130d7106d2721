//! Dense products for the compressed EKF's auxiliary matrices, through faer's blocked
//! kernels (sequential, so the same inputs give the same bits whatever the thread count).
//!
//! nalgebra's `tr_mul` and `gemm_tr` take one dot product per entry of the result: for
//! the global update's `P_{BA⁰} (ψ P_{A⁰B})` at 540 × 1 600 that is about 0.5 s on a Zen 2
//! core, where a blocked product takes 90 ms.

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::linalg::triangular_inverse::invert_lower_triangular;
use faer::{Accum, MatMut, MatRef, Par};
use nalgebra::{DMatrix, DVector};

pub(crate) fn view(m: &DMatrix<f64>) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(m.as_slice(), m.nrows(), m.ncols())
}

fn view_mut(m: &mut DMatrix<f64>) -> MatMut<'_, f64> {
    let (r, c) = m.shape();
    MatMut::from_column_major_slice_mut(m.as_mut_slice(), r, c)
}

/// `a b`.
pub(crate) fn mul(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.ncols(), b.nrows(), "a b: inner dimensions");
    let mut out = DMatrix::zeros(a.nrows(), b.ncols());
    matmul(
        view_mut(&mut out),
        Accum::Replace,
        view(a),
        view(b),
        1.0,
        Par::Seq,
    );
    out
}

/// `out += alpha aᵀ b`.
pub(crate) fn add_tr_mul(out: &mut DMatrix<f64>, alpha: f64, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    assert_eq!(a.nrows(), b.nrows(), "aᵀ b: inner dimensions");
    assert_eq!(out.shape(), (a.ncols(), b.ncols()), "aᵀ b: the result's shape");
    matmul(
        view_mut(out),
        Accum::Add,
        view(a).transpose(),
        view(b),
        alpha,
        Par::Seq,
    );
}

/// The lower triangle (with the diagonal) of `out += aᵀ a`; the strict upper triangle is
/// left as it is. Half the work of [`add_tr_mul`].
pub(crate) fn add_gram_lower(out: &mut DMatrix<f64>, a: &DMatrix<f64>) {
    assert_eq!(out.shape(), (a.ncols(), a.ncols()), "aᵀ a: the result's shape");
    triangular::matmul(
        view_mut(out),
        BlockStructure::TriangularLower,
        Accum::Add,
        view(a).transpose(),
        BlockStructure::Rectangular,
        view(a),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
}

/// `P ← P − Wᵀ W` on the leading `d × d` block of the column-major `P` (leading dimension
/// `ld`), with `Wt = Wᵀ` (`d × k`, column-major): the lower triangle through the blocked
/// kernel, then mirrored onto the upper one.
pub(crate) fn sub_gram_lower(P: &mut [f64], ld: usize, d: usize, Wt: &[f64], k: usize) {
    if d == 0 {
        return;
    }
    let lhs = MatRef::from_column_major_slice(&Wt[..d * k], d, k);
    {
        let dst = MatMut::from_column_major_slice_with_stride_mut(&mut P[..ld * (d - 1) + d], d, d, ld);
        triangular::matmul(
            dst,
            BlockStructure::TriangularLower,
            Accum::Add,
            lhs,
            BlockStructure::Rectangular,
            lhs.transpose(),
            BlockStructure::Rectangular,
            -1.0,
            Par::Seq,
        );
    }
    for c in 0..d {
        for r in c + 1..d {
            P[r * ld + c] = P[c * ld + r];
        }
    }
}

/// `L⁻¹` of the lower-triangular `L` (only its lower triangle is read), blocked.
pub(crate) fn inv_lower(L: &DMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(L.nrows(), L.ncols());
    invert_lower_triangular(view_mut(&mut out), view(L), Par::Seq);
    out
}

/// `out = a Lᵀ` (`out`: column-major `a.nrows() × L.nrows()`), with `L` lower-triangular.
pub(crate) fn mul_tr_lower_into(out: &mut [f64], a: MatRef<'_, f64>, L: &DMatrix<f64>) {
    let (m, k) = (a.nrows(), L.nrows());
    triangular::matmul(
        MatMut::from_column_major_slice_mut(&mut out[..m * k], m, k),
        BlockStructure::Rectangular,
        Accum::Replace,
        a,
        BlockStructure::Rectangular,
        view(L).transpose(),
        BlockStructure::TriangularUpper,
        1.0,
        Par::Seq,
    );
}

/// `L b` with `L` lower-triangular (only its lower triangle read).
pub(crate) fn lower_mul(L: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(L.nrows(), b.ncols());
    triangular::matmul(
        view_mut(&mut out),
        BlockStructure::Rectangular,
        Accum::Replace,
        view(L),
        BlockStructure::TriangularLower,
        view(b),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    out
}

/// `out += alpha a b` with `a` column-major `m × k` in a slice.
pub(crate) fn add_mul_slice(
    out: &mut DMatrix<f64>,
    alpha: f64,
    a: &[f64],
    m: usize,
    k: usize,
    b: &DMatrix<f64>,
) {
    assert_eq!(b.nrows(), k, "a b: inner dimensions");
    assert_eq!(out.shape(), (m, b.ncols()), "a b: the result's shape");
    matmul(
        view_mut(out),
        Accum::Add,
        MatRef::from_column_major_slice(&a[..m * k], m, k),
        view(b),
        alpha,
        Par::Seq,
    );
}

/// `aᵀ v` for a vector `v`: one dot product per column of the column-major `a`, each over
/// eight running sums (contiguous, vectorised; faer's product packs `a` first, which costs
/// more than the product for one vector).
pub(crate) fn tr_mul_vec(a: &DMatrix<f64>, v: &DVector<f64>) -> DVector<f64> {
    let n = a.nrows();
    assert_eq!(n, v.len(), "aᵀ v: inner dimensions");
    let v = v.as_slice();
    DVector::from_iterator(
        a.ncols(),
        a.as_slice()
            .chunks_exact(n.max(1))
            .take(a.ncols())
            .map(|col| dot(col, v)),
    )
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Copies the strict lower triangle of the square `m` onto its upper triangle.
pub(crate) fn mirror_lower(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for c in 0..n {
        for r in c + 1..n {
            m[(c, r)] = m[(r, c)];
        }
    }
}

/// `s b` for the symmetric `s` of which only the lower triangle (with the diagonal) is read.
pub(crate) fn sym_lower_mul(s: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let n = s.nrows();
    assert_eq!(b.nrows(), n, "s b: inner dimensions");
    let mut out = DMatrix::zeros(n, b.ncols());
    for k in 0..b.ncols() {
        for c in 0..n {
            let bc = b[(c, k)];
            let mut acc = s[(c, c)] * bc;
            for r in c + 1..n {
                let v = s[(r, c)];
                out[(r, k)] += v * bc;
                acc += v * b[(r, k)];
            }
            out[(c, k)] += acc;
        }
    }
    out
}

/// `aᵀ b`.
pub(crate) fn tr_mul(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(a.ncols(), b.ncols());
    add_tr_mul(&mut out, 1.0, a, b);
    out
}

/// `a b[:, c0..c0 + w]`.
pub(crate) fn mul_cols(a: &DMatrix<f64>, b: &DMatrix<f64>, c0: usize, w: usize) -> DMatrix<f64> {
    assert_eq!(a.ncols(), b.nrows(), "a b: inner dimensions");
    let n = b.nrows();
    let cols = MatRef::from_column_major_slice(&b.as_slice()[c0 * n..(c0 + w) * n], n, w);
    let mut out = DMatrix::zeros(a.nrows(), w);
    matmul(view_mut(&mut out), Accum::Replace, view(a), cols, 1.0, Par::Seq);
    out
}

/// `a[:, r0..]ᵀ b`: the rows `r0..` of `aᵀ b`.
pub(crate) fn tr_mul_rows_from(a: &DMatrix<f64>, r0: usize, b: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.nrows(), b.nrows(), "aᵀ b: inner dimensions");
    let n = a.nrows();
    let w = a.ncols() - r0;
    let cols = MatRef::from_column_major_slice(&a.as_slice()[r0 * n..], n, w);
    let mut out = DMatrix::zeros(w, b.ncols());
    matmul(
        view_mut(&mut out),
        Accum::Replace,
        cols.transpose(),
        view(b),
        1.0,
        Par::Seq,
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(r: usize, c: usize, k: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |i, j| (((i * 7 + j * 13 + k) % 101) as f64 - 50.0) / 17.0)
    }

    #[test]
    fn the_products_are_nalgebras() {
        let (a, b) = (sample(37, 53, 1), sample(53, 41, 2));
        assert!((mul(&a, &b) - &a * &b).amax() <= 1e-12 * (&a * &b).amax());
        let (c, d) = (sample(29, 31, 3), sample(29, 23, 4));
        let mut out = sample(31, 23, 5);
        let expected = &out + c.tr_mul(&d) * -0.5;
        add_tr_mul(&mut out, -0.5, &c, &d);
        assert!((out - &expected).amax() <= 1e-12 * expected.amax());
        assert!((tr_mul(&c, &d) - c.tr_mul(&d)).amax() <= 1e-12 * c.tr_mul(&d).amax());
        let (bt, q) = (b.transpose(), sample(53, 40, 7));
        let want = &bt * q.columns(9, 20);
        let cols = mul_cols(&bt, &q, 9, 20);
        assert!((cols - &want).amax() <= 1e-12 * want.amax());
        let (q, e) = (sample(40, 61, 8), sample(40, 17, 9));
        let want = q.columns(13, 48).tr_mul(&e);
        let rows = tr_mul_rows_from(&q, 13, &e);
        assert!((rows - &want).amax() <= 1e-12 * want.amax());
        // The lower triangle of a Gram matrix, mirrored, and a product reading only it.
        let (g, mut out) = (sample(23, 31, 10), sample(31, 31, 11));
        let upper = out.clone();
        let mut want = &out + g.tr_mul(&g);
        add_gram_lower(&mut out, &g);
        for c in 0..31 {
            for r in 0..31 {
                let expected = if r >= c { want[(r, c)] } else { upper[(r, c)] };
                assert!(
                    (out[(r, c)] - expected).abs() <= 1e-12 * want.amax(),
                    "({r}, {c})"
                );
            }
        }
        mirror_lower(&mut out);
        mirror_lower(&mut want);
        assert!((&out - &want).amax() <= 1e-12 * want.amax());
        let b = sample(31, 2, 12);
        let mut garbage = want.clone();
        for c in 1..31 {
            for r in 0..c {
                garbage[(r, c)] = 1e9;
            }
        }
        // The triangular helpers against nalgebra's.
        let L = DMatrix::from_fn(9, 9, |r, c| {
            if r > c {
                sample(9, 9, 13)[(r, c)]
            } else if r == c {
                2.0 + r as f64
            } else {
                1e9
            }
        });
        let Lt = L.lower_triangle();
        let inv = Lt.clone().try_inverse().expect("invertible");
        assert!((inv_lower(&L) - &inv).amax() <= 1e-12 * inv.amax());
        let a = sample(13, 9, 14);
        let mut out = vec![0.0; 13 * 9];
        mul_tr_lower_into(&mut out, view(&a), &L);
        let aLt = &a * Lt.transpose();
        assert!((DMatrix::from_column_slice(13, 9, &out) - &aLt).amax() <= 1e-12 * aLt.amax());
        let bb = sample(9, 7, 15);
        assert!((lower_mul(&L, &bb) - &Lt * &bb).amax() <= 1e-12 * (&Lt * &bb).amax());
        let mut acc = sample(13, 7, 16);
        let sum = &acc - &a * &bb * 0.5;
        add_mul_slice(&mut acc, -0.5, a.as_slice(), 13, 9, &bb);
        assert!((acc - &sum).amax() <= 1e-12 * sum.amax());
        let v = DVector::from_fn(13, |i, _| i as f64 - 6.0);
        assert!((tr_mul_vec(&a, &v) - a.tr_mul(&v)).amax() <= 1e-12 * a.tr_mul(&v).amax());
        let sb = sym_lower_mul(&garbage, &b);
        assert!((sb - &want * &b).amax() <= 1e-12 * (&want * &b).amax());
    }
}
