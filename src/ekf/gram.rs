//! The covariance downdate `P ← P − Wᵀ W` of [`super::Ekf::update`], bit for bit what
//! nalgebra's `P.gemm(-1.0, &Wt, &W, 1.0)` gives, faster.
//!
//! `W` is 2k × d (k pairings, d = 3 + 2n), so this is a rank-2k update of a d × d matrix:
//! O(k·d²), the bulk of a Victoria Park replay. nalgebra takes one of two paths and each
//! fixes the floating-point result:
//!
//! - **Small products** (`2k ≤ 5` or `d ≤ 5`): nalgebra's own column loop. Per entry the
//!   rounded products `Wt[r, t]·W[t, c]` are subtracted one at a time in order
//!   `t = 0, 1, …` (no fused multiply-add). [`sub_gram_small`] applies the same operations
//!   in one contiguous, vectorised pass per column instead of 2k strided ones.
//! - **matrixmultiply**: on a CPU with AVX-512F its kernel computes, per entry, the
//!   fused-multiply-add chain `acc = fma(Wt[r, t], W[t, c], acc)` from `acc = 0` over
//!   `t = 0, 1, …` (one K block: K ≤ 256), then `c ← c − acc` rounded once. Its tiling
//!   (8 × 8 tiles in 64 × 1024 blocks) walks a thousand columns per row block, which for a
//!   P of several MB is far from the streaming speed of the machine. `avx512` computes the
//!   same chain per entry with 24 × 8 register tiles sweeping whole column strips: the
//!   same bits, about twice as fast on the Victoria Park map sizes. It is compiled only
//!   where the compiler has stable AVX-512 intrinsics (Rust ≥ 1.89, detected by
//!   `build.rs`), used only when the CPU has AVX-512F, and only after a one-time check
//!   that it reproduces nalgebra's result bit for bit on a probe (which guards against a
//!   different matrixmultiply kernel or build configuration); otherwise nalgebra's gemm
//!   runs.
//!
//! All matrices are column-major: `P` with leading dimension `ld`, `Wt` (d × K) and `W`
//! (K × d) contiguous, K = 2k.

use nalgebra::{DMatrixView, DMatrixViewMut};

/// nalgebra's `gemm` hands a product to matrixmultiply only when every dimension exceeds
/// this.
pub(super) const SMALL_GEMM: usize = 5;

/// `P ← P − Wt W` for the d × d top-left block of `P`; see the module docs. `scratch`
/// holds packed copies of `Wt` between calls.
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(super) fn sub_gram(
    P: &mut [f64],
    ld: usize,
    d: usize,
    Wt: &[f64],
    W: &[f64],
    K: usize,
    scratch: &mut Vec<f64>,
    parallel: bool,
) {
    if d > SMALL_GEMM && K > SMALL_GEMM {
        #[cfg(all(target_arch = "x86_64", vpslam_avx512))]
        if avx512::usable(K) {
            // SAFETY: `usable` checked that the CPU has AVX-512F; the shapes are those
            // documented on `avx512::sub_gram`, asserted there.
            unsafe { avx512::sub_gram(P, ld, d, Wt, K, scratch, parallel) };
            return;
        }
        let _ = (scratch, parallel);
        let Wt = DMatrixView::from_slice(&Wt[..d * K], d, K);
        let W = DMatrixView::from_slice(&W[..K * d], K, d);
        let rows = P.len() / ld;
        let mut Pm = DMatrixViewMut::from_slice(P, ld, rows);
        Pm.view_mut((0, 0), (d, d)).gemm(-1.0, &Wt, &W, 1.0);
    } else {
        sub_gram_small(P, ld, Wt, W, d, K);
    }
}

/// The small-product path of nalgebra's gemm (module docs), one pass per column.
#[allow(non_snake_case)]
pub(super) fn sub_gram_small(P: &mut [f64], ld: usize, Wt: &[f64], W: &[f64], d: usize, K: usize) {
    #[cfg(all(target_arch = "x86_64", vpslam_avx512))]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F; `small_avx512` is `small_generic` compiled for it.
        unsafe { small_avx512(P, ld, Wt, W, d, K) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2; `small_avx2` is `small_generic` compiled for it.
        unsafe { small_avx2(P, ld, Wt, W, d, K) };
        return;
    }
    small_generic(P, ld, Wt, W, d, K);
}

/// [`small_generic`] with AVX2 code generation (wider vectors, same operations: Rust never
/// contracts a multiply and an add into an FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(non_snake_case)]
unsafe fn small_avx2(P: &mut [f64], ld: usize, Wt: &[f64], W: &[f64], d: usize, K: usize) {
    small_generic(P, ld, Wt, W, d, K);
}

/// [`small_generic`] with AVX-512 code generation.
#[cfg(all(target_arch = "x86_64", vpslam_avx512))]
#[target_feature(enable = "avx512f")]
#[allow(non_snake_case)]
unsafe fn small_avx512(P: &mut [f64], ld: usize, Wt: &[f64], W: &[f64], d: usize, K: usize) {
    small_generic(P, ld, Wt, W, d, K);
}

#[inline(always)]
#[allow(non_snake_case)]
fn small_generic(P: &mut [f64], ld: usize, Wt: &[f64], W: &[f64], d: usize, K: usize) {
    #[inline(always)]
    fn run<const K: usize>(P: &mut [f64], ld: usize, Wt: &[f64], W: &[f64], d: usize) {
        let cols: [&[f64]; K] = std::array::from_fn(|t| &Wt[t * d..(t + 1) * d]);
        for c in 0..d {
            let w: [f64; K] = std::array::from_fn(|t| W[c * K + t]);
            let col = &mut P[c * ld..c * ld + d];
            // Every slice has length d, visibly: no bounds checks in the loop, so it vectorises.
            let cols: [&[f64]; K] = cols.map(|x| &x[..col.len()]);
            for r in 0..col.len() {
                let mut v = col[r];
                for t in 0..K {
                    // nalgebra: `alpha * x * c + beta * y` with alpha = −1, beta = 1.
                    v += -cols[t][r] * w[t];
                }
                col[r] = v;
            }
        }
    }
    match K {
        1 => run::<1>(P, ld, Wt, W, d),
        2 => run::<2>(P, ld, Wt, W, d),
        3 => run::<3>(P, ld, Wt, W, d),
        4 => run::<4>(P, ld, Wt, W, d),
        5 => run::<5>(P, ld, Wt, W, d),
        _ => {
            // Only reached when d ≤ SMALL_GEMM (maps of at most one landmark).
            for c in 0..d {
                for t in 0..K {
                    let w = W[c * K + t];
                    for r in 0..d {
                        P[c * ld + r] += -Wt[t * d + r] * w;
                    }
                }
            }
        }
    }
}

/// Dimension from which the downdates split their columns over two threads: P of 32 MB
/// (n ≈ 1000 landmarks) and more, where the pass takes milliseconds (`cargo bench --bench
/// ekf -- ekf_update_large`: at n = 1000, 1.9 ms on two threads against 2.7 ms on one).
/// Below it the hand-off to rayon's pool (waking a sleeping worker: tens to a hundred
/// microseconds, measured as waiting in the replay's steps at n ≈ 520) eats the gain.
pub(super) const PAR_MIN_DIM: usize = 2000;

/// Whether a downdate of dimension `d` asked to run `parallel` takes two threads: from
/// [`PAR_MIN_DIM`] on, and only from outside a rayon pool. Inside one (the Monte Carlo
/// and stress studies) the cores already run runs, and a thread waiting in `join` would
/// take up other runs' jobs inside this step's time.
fn two_threads(parallel: bool, d: usize) -> bool {
    parallel && d >= PAR_MIN_DIM && rayon::current_thread_index().is_none()
}

/// `P ← P − Wᵀ W` for a **symmetric** `P`, bit for bit what [`sub_gram`] gives (and so
/// nalgebra's gemm), reading only the lower triangle and computing each pair of mirrored
/// entries once: half the flops, and three quarters of the memory traffic (the lower half
/// read, both halves written). Per 8 × 8 tile of the lower triangle, the entries are the
/// same operations as [`sub_gram`]'s — the FMA chain from zero, `t` ascending, for the
/// large path; the rounded products subtracted one by one for the small one — on the
/// operands `Wt[r, t]` and `Wt[c, t] = W[t, c]`, which commute, so entry `(c, r)` is the
/// same bits as `(r, c)` and is written as the tile's mirror. With `parallel`, the column
/// tiles are split between two threads (balanced by area; every entry is written by
/// exactly one thread, see [`sym_tiles`]) — only when called from outside a rayon pool;
/// the helpers' CPU time is credited to the caller ([`crate::clock::credit_handed_off`]).
///
/// Falls back to [`sub_gram`] where the tiles would not reproduce it: more than 256 terms
/// (matrixmultiply splits the chain), or a self-check against nalgebra that fails.
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(super) fn sub_gram_sym(
    P: &mut [f64],
    ld: usize,
    d: usize,
    Wt: &[f64],
    W: &[f64],
    K: usize,
    scratch: &mut Vec<f64>,
    parallel: bool,
) {
    let fma = d > SMALL_GEMM && K > SMALL_GEMM;
    if d == 0 || K == 0 || (fma && !(K <= 256 && sym_usable())) {
        sub_gram(P, ld, d, Wt, W, K, scratch, parallel);
        return;
    }
    assert!(ld >= d && P.len() >= ld * (d - 1) + d && Wt.len() >= d * K);
    let tiles = d.div_ceil(8);
    let ptr = SendPtr(P.as_mut_ptr());
    let run = |range: std::ops::Range<usize>| {
        // SAFETY: the asserts above bound every access; distinct column-tile ranges write
        // disjoint entries and read only entries no other range writes (see `sym_tiles`).
        unsafe { sym_dispatch(ptr, ld, d, &Wt[..d * K], K, range, fma) }
    };
    if two_threads(parallel, d) {
        // Tile c covers rows c·8..d: split where the lower triangle's area halves.
        let split = ((1.0 - std::f64::consts::FRAC_1_SQRT_2) * tiles as f64).round() as usize;
        credit_two(|| run(0..split), || run(split..tiles));
    } else {
        run(0..tiles);
    }
}

/// Runs `a` and `b` with `rayon::join` from a thread outside any pool: both run on pool
/// threads while the caller waits, and their CPU time and switches are credited to the
/// caller (so the step's CPU time counts the downdate; see [`crate::clock`]).
fn credit_two(a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    fn measured(caller: std::thread::ThreadId, f: impl FnOnce()) -> Option<(std::time::Duration, u64)> {
        let on = std::thread::current().id();
        let ((), cpu, switches) = crate::clock::measure_here(f);
        (on != caller).then_some((cpu.unwrap_or_default(), switches.unwrap_or(0)))
    }
    let caller = std::thread::current().id();
    let (ra, rb) = rayon::join(move || measured(caller, a), move || measured(caller, b));
    for (cpu, switches) in [ra, rb].into_iter().flatten() {
        crate::clock::credit_handed_off(cpu, switches);
    }
}

/// `W` (K × d, column-major) from `Wt` (d × K): the operand layout of the self-checks.
#[allow(non_snake_case)]
fn transposed(Wt: &[f64], d: usize, K: usize) -> Vec<f64> {
    let mut W = vec![0.0; K * d];
    for r in 0..d {
        for t in 0..K {
            W[r * K + t] = Wt[t * d + r];
        }
    }
    W
}

/// A pointer that may cross to the second thread of [`sub_gram_sym`].
#[derive(Clone, Copy)]
struct SendPtr(*mut f64);
// SAFETY: the two threads of `sub_gram_sym` access disjoint entries through it.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

/// Whether the symmetric tiles reproduce nalgebra's gemm on this CPU (checked once, on
/// symmetric probes, every bit).
fn sym_usable() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(sym_self_check)
}

#[allow(non_snake_case)]
fn sym_self_check() -> bool {
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    for (d, K, ld) in [
        (6usize, 6usize, 6usize),
        (37, 9, 40),
        (61, 14, 61),
        (100, 23, 103),
    ] {
        let Wt: Vec<f64> = (0..d * K).map(|_| next()).collect();
        let W = transposed(&Wt, d, K);
        let mut P0 = vec![0.0; ld * d];
        for c in 0..d {
            for r in c..d {
                let v = next();
                P0[c * ld + r] = v;
                P0[r * ld + c] = v;
            }
        }
        let mut a = P0.clone();
        let ptr = SendPtr(a.as_mut_ptr());
        // SAFETY: the probe's shapes satisfy the kernel's bounds.
        unsafe { sym_dispatch(ptr, ld, d, &Wt, K, 0..d.div_ceil(8), true) };
        let mut b = P0;
        {
            let Wtv = DMatrixView::from_slice(&Wt, d, K);
            let Wv = DMatrixView::from_slice(&W, K, d);
            let mut Pm = DMatrixViewMut::from_slice(&mut b, ld, d);
            Pm.view_mut((0, 0), (d, d)).gemm(-1.0, &Wtv, &Wv, 1.0);
        }
        if a.iter().zip(&b).any(|(x, y)| x.to_bits() != y.to_bits()) {
            return false;
        }
    }
    true
}

/// [`sym_tiles`] compiled for the best vector extension the CPU has (the same operations,
/// so the same bits, on every one).
///
/// # Safety
/// As [`sym_tiles`].
#[allow(non_snake_case)]
unsafe fn sym_dispatch(
    p: SendPtr,
    ld: usize,
    d: usize,
    Wt: &[f64],
    K: usize,
    tiles: std::ops::Range<usize>,
    fma: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[cfg(vpslam_avx512)]
        if std::arch::is_x86_feature_detected!("avx512f") {
            return sym_avx512(p, ld, d, Wt, K, tiles, fma);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return sym_avx2(p, ld, d, Wt, K, tiles, fma);
        }
    }
    sym_tiles(p.0, ld, d, Wt, K, tiles, fma)
}

#[cfg(all(target_arch = "x86_64", vpslam_avx512))]
#[target_feature(enable = "avx512f")]
#[allow(non_snake_case)]
unsafe fn sym_avx512(
    p: SendPtr,
    ld: usize,
    d: usize,
    Wt: &[f64],
    K: usize,
    tiles: std::ops::Range<usize>,
    fma: bool,
) {
    sym_tiles(p.0, ld, d, Wt, K, tiles, fma)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(non_snake_case)]
unsafe fn sym_avx2(
    p: SendPtr,
    ld: usize,
    d: usize,
    Wt: &[f64],
    K: usize,
    tiles: std::ops::Range<usize>,
    fma: bool,
) {
    sym_tiles(p.0, ld, d, Wt, K, tiles, fma)
}

/// The tiles of column-tile range `tiles` (tile `c` is columns `8c .. 8c + 8`): for each,
/// the 8 × 8 blocks from the diagonal block down. A block `(R, C)` below the diagonal reads
/// the lower block `(R, C)` of `P` and writes it and its mirror `(C, R)`; the diagonal
/// block reads and writes itself. So column-tile ranges write disjoint entries, and no
/// range reads an entry another writes (upper blocks are never read).
///
/// # Safety
/// `p` points to a column-major matrix with leading dimension `ld ≥ d` and at least
/// `ld·(d − 1) + d` entries, whose top-left `d × d` block is symmetric; `Wt` holds `d·K`
/// values; `tiles` lies within `0..⌈d/8⌉`; no other thread accesses the entries this call
/// reads or writes.
#[inline(always)]
#[allow(non_snake_case, clippy::needless_range_loop)]
unsafe fn sym_tiles(
    p: *mut f64,
    ld: usize,
    d: usize,
    Wt: &[f64],
    K: usize,
    tiles: std::ops::Range<usize>,
    fma: bool,
) {
    const T: usize = 8;
    for ct in tiles {
        let c0 = ct * T;
        let nc = T.min(d - c0);
        let mut r0 = c0;
        while r0 < d {
            let nr = T.min(d - r0);
            // acc[j][i]: entry (r0 + i, c0 + j).
            let mut acc = [[0.0f64; T]; T];
            if fma {
                if nr == T && nc == T {
                    for t in 0..K {
                        let col = &Wt[t * d..t * d + d];
                        let a: &[f64; T] = col[r0..r0 + T].try_into().unwrap_or(&[0.0; T]);
                        let b: &[f64; T] = col[c0..c0 + T].try_into().unwrap_or(&[0.0; T]);
                        for j in 0..T {
                            for i in 0..T {
                                acc[j][i] = a[i].mul_add(b[j], acc[j][i]);
                            }
                        }
                    }
                } else {
                    for t in 0..K {
                        let col = &Wt[t * d..t * d + d];
                        for j in 0..nc {
                            for i in 0..nr {
                                acc[j][i] = col[r0 + i].mul_add(col[c0 + j], acc[j][i]);
                            }
                        }
                    }
                }
                for j in 0..nc {
                    for i in 0..nr {
                        acc[j][i] = *p.add((c0 + j) * ld + r0 + i) - acc[j][i];
                    }
                }
            } else {
                for j in 0..nc {
                    for i in 0..nr {
                        acc[j][i] = *p.add((c0 + j) * ld + r0 + i);
                    }
                }
                for t in 0..K {
                    let col = &Wt[t * d..t * d + d];
                    for j in 0..nc {
                        for i in 0..nr {
                            acc[j][i] += -col[r0 + i] * col[c0 + j];
                        }
                    }
                }
            }
            for j in 0..nc {
                for i in 0..nr {
                    *p.add((c0 + j) * ld + r0 + i) = acc[j][i];
                }
            }
            if r0 != c0 {
                for i in 0..nr {
                    for j in 0..nc {
                        *p.add((r0 + i) * ld + c0 + j) = acc[j][i];
                    }
                }
            }
            r0 += T;
        }
    }
}

// Compiled only by Rust ≥ 1.89 (build.rs), where the AVX-512 intrinsics are stable.
#[cfg(all(target_arch = "x86_64", vpslam_avx512))]
#[clippy::msrv = "1.89"]
mod avx512 {
    use std::arch::x86_64::*;
    use std::sync::OnceLock;

    use super::{credit_two, transposed, SendPtr};

    /// matrixmultiply's K block for f64 (`D_KC`): up to this many terms per entry it
    /// runs one FMA chain; beyond, the chain is split and the result differs.
    const KC: usize = 256;
    /// Rows of a register tile (three 8-wide vectors).
    const MR: usize = 24;
    /// Columns of a register tile.
    const NR: usize = 8;

    /// Whether the AVX-512 kernel may replace nalgebra's gemm for K terms.
    pub(super) fn usable(K: usize) -> bool {
        static OK: OnceLock<bool> = OnceLock::new();
        K <= KC && *OK.get_or_init(|| std::arch::is_x86_feature_detected!("avx512f") && self_check())
    }

    /// Runs the kernel and nalgebra's gemm on deterministic probes (edge tiles in both
    /// directions, odd K, a leading dimension larger than d) and compares every bit.
    fn self_check() -> bool {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut scratch = Vec::new();
        for (d, K, ld) in [
            (6usize, 6usize, 6usize),
            (37, 9, 40),
            (61, 14, 61),
            (100, 23, 103),
        ] {
            let Wt: Vec<f64> = (0..d * K).map(|_| next()).collect();
            let W = transposed(&Wt, d, K);
            let P0: Vec<f64> = (0..ld * d).map(|_| next()).collect();
            let mut a = P0.clone();
            // SAFETY: AVX-512F was detected by the caller; shapes as documented.
            unsafe { sub_gram(&mut a, ld, d, &Wt, K, &mut scratch, false) };
            let mut b = P0;
            {
                let Wtv = nalgebra::DMatrixView::from_slice(&Wt, d, K);
                let Wv = nalgebra::DMatrixView::from_slice(&W, K, d);
                let mut Pm = nalgebra::DMatrixViewMut::from_slice(&mut b, ld, d);
                Pm.view_mut((0, 0), (d, d)).gemm(-1.0, &Wtv, &Wv, 1.0);
            }
            if a.iter().zip(&b).any(|(x, y)| x.to_bits() != y.to_bits()) {
                return false;
            }
        }
        true
    }

    /// `P[0..d, 0..d] −= Wt Wtᵀ`, per entry the FMA chain of the module docs.
    ///
    /// # Safety
    /// The CPU must support AVX-512F. Panics (before any unsafe access) unless
    /// `ld ≥ d`, `P.len() ≥ ld·(d − 1) + d`, `Wt.len() ≥ d·K` and `1 ≤ K`.
    #[target_feature(enable = "avx512f")]
    #[allow(non_snake_case)]
    pub(super) unsafe fn sub_gram(
        P: &mut [f64],
        ld: usize,
        d: usize,
        Wt: &[f64],
        K: usize,
        scratch: &mut Vec<f64>,
        parallel: bool,
    ) {
        if d == 0 {
            return;
        }
        assert!(K >= 1 && ld >= d && P.len() >= ld * (d - 1) + d && Wt.len() >= d * K);
        // Packed A: per block of 8 rows, K vectors of 8 (rows ≥ d zero), plus two blocks
        // of zero padding so that a 24-row tile never reads past the end.
        let nrb = d.div_ceil(8);
        let a_len = (nrb + 2) * K * 8;
        scratch.clear();
        scratch.resize(a_len + K * NR, 0.0);
        let (ap, bp) = scratch.split_at_mut(a_len);
        for rb in 0..nrb {
            for t in 0..K {
                let dst = &mut ap[(rb * K + t) * 8..(rb * K + t) * 8 + 8];
                let r0 = rb * 8;
                let n = 8.min(d - r0);
                dst[..n].copy_from_slice(&Wt[t * d + r0..t * d + r0 + n]);
            }
        }
        let p = SendPtr(P.as_mut_ptr());
        let ap: &[f64] = ap;
        let strips = d.div_ceil(NR);
        if super::two_threads(parallel, d) {
            // Column strips are independent: half of them each on two pool threads.
            let half = strips / 2;
            let mut bp2 = vec![0.0; K * NR];
            let (b1, b2) = (&mut *bp, &mut bp2[..]);
            credit_two(
                // SAFETY: as below; the two strip ranges write disjoint columns.
                || unsafe { sweep(p, ld, d, Wt, ap, b1, K, 0..half) },
                || unsafe { sweep(p, ld, d, Wt, ap, b2, K, half..strips) },
            );
        } else {
            sweep(p, ld, d, Wt, ap, bp, K, 0..strips);
        }
    }

    /// The column strips `strips` (of NR columns each) of [`sub_gram`], with its packed A
    /// and a packing buffer `bp` of K·NR values.
    ///
    /// # Safety
    /// As [`sub_gram`], whose asserts this relies on.
    #[target_feature(enable = "avx512f")]
    #[allow(non_snake_case)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn sweep(
        p: SendPtr,
        ld: usize,
        d: usize,
        Wt: &[f64],
        ap: &[f64],
        bp: &mut [f64],
        K: usize,
        strips: std::ops::Range<usize>,
    ) {
        let p = p.0;
        for strip in strips {
            let c0 = strip * NR;
            let nc = NR.min(d - c0);
            // Packed B: the 8 columns' coefficients, K rows of 8 (columns ≥ d zero).
            for t in 0..K {
                for j in 0..NR {
                    bp[t * NR + j] = if j < nc { Wt[t * d + c0 + j] } else { 0.0 };
                }
            }
            let mut r = 0;
            while r < d {
                let rows = MR.min(d - r);
                // SAFETY: r is a multiple of 8 below d, so blocks r/8 .. r/8 + 3 lie within
                // the packed A (two blocks of padding); bp holds K·NR values.
                let acc = tile(ap.as_ptr().add((r / 8) * K * 8), bp.as_ptr(), K);
                for (v, accv) in acc.iter().enumerate() {
                    let lo = v * 8;
                    if lo >= rows {
                        break;
                    }
                    let n = (rows - lo).min(8);
                    let mask: __mmask8 = if n == 8 { 0xff } else { ((1u16 << n) - 1) as u8 };
                    for (j, a) in accv.iter().enumerate().take(nc) {
                        // SAFETY: column c0 + j < d and rows r + lo .. r + lo + n ≤ d, so
                        // the masked lanes stay inside P (asserted length).
                        let c = p.add((c0 + j) * ld + r + lo);
                        let old = _mm512_maskz_loadu_pd(mask, c);
                        _mm512_mask_storeu_pd(c, mask, _mm512_sub_pd(old, *a));
                    }
                }
                r += MR;
            }
        }
    }

    /// The 24 × 8 tile `Σ_t a_t b_tᵀ` by FMA chains from zero, `t` ascending: `a` points to
    /// three packed row blocks (K vectors of 8 each, consecutive blocks K·8 apart), `b` to
    /// K rows of 8 coefficients.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::needless_range_loop)] // j indexes b and three accumulator rows
    unsafe fn tile(a: *const f64, b: *const f64, K: usize) -> [[__m512d; NR]; 3] {
        let mut acc = [[_mm512_setzero_pd(); NR]; 3];
        for t in 0..K {
            let a0 = _mm512_loadu_pd(a.add(t * 8));
            let a1 = _mm512_loadu_pd(a.add((K + t) * 8));
            let a2 = _mm512_loadu_pd(a.add((2 * K + t) * 8));
            for j in 0..NR {
                let bj = _mm512_set1_pd(*b.add(t * NR + j));
                acc[0][j] = _mm512_fmadd_pd(a0, bj, acc[0][j]);
                acc[1][j] = _mm512_fmadd_pd(a1, bj, acc[1][j]);
                acc[2][j] = _mm512_fmadd_pd(a2, bj, acc[2][j]);
            }
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// nalgebra's gemm on the same data: the reference every path must reproduce.
    #[allow(non_snake_case)]
    fn reference(P: &mut [f64], ld: usize, d: usize, Wt: &[f64], W: &[f64], K: usize) {
        let Wt = DMatrixView::from_slice(&Wt[..d * K], d, K);
        let W = DMatrixView::from_slice(&W[..K * d], K, d);
        let cols = P.len() / ld;
        let mut Pm = DMatrixViewMut::from_slice(P, ld, cols);
        Pm.view_mut((0, 0), (d, d)).gemm(-1.0, &Wt, &W, 1.0);
    }

    #[test]
    #[allow(non_snake_case)]
    fn every_path_matches_nalgebra_bit_for_bit() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut scratch = Vec::new();
        for d in [1usize, 2, 5, 6, 7, 8, 9, 23, 24, 25, 31, 48, 49, 97, 2003] {
            for K in [1usize, 2, 3, 4, 5, 6, 7, 8, 13, 14, 31, 40] {
                for pad in [0usize, 3] {
                    let ld = d + pad;
                    let Wt: Vec<f64> = (0..d * K).map(|_| next()).collect();
                    let W = transposed(&Wt, d, K);
                    let P0: Vec<f64> = (0..ld * d).map(|_| next()).collect();
                    if d == 2003 && K > 14 {
                        continue;
                    }
                    let mut b = P0.clone();
                    reference(&mut b, ld, d, &Wt, &W, K);
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    for parallel in [false, true] {
                        let mut a = P0.clone();
                        sub_gram(&mut a, ld, d, &Wt, &W, K, &mut scratch, parallel);
                        assert_eq!(
                            bits(&a),
                            bits(&b),
                            "d = {d}, K = {K}, ld = {ld}, parallel {parallel}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    #[allow(non_snake_case)]
    fn the_symmetric_downdate_matches_nalgebra_bit_for_bit_on_symmetric_matrices() {
        let mut s = 11u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut scratch = Vec::new();
        for d in [1usize, 2, 5, 6, 7, 8, 9, 16, 17, 23, 31, 64, 97, 2003] {
            for K in [1usize, 2, 3, 5, 6, 7, 12, 14, 40] {
                if d == 2003 && K > 12 {
                    continue;
                }
                for pad in [0usize, 3] {
                    let ld = d + pad;
                    let Wt: Vec<f64> = (0..d * K).map(|_| next()).collect();
                    let W = transposed(&Wt, d, K);
                    let mut P0 = vec![0.0; ld * d];
                    for c in 0..d {
                        for r in c..d {
                            let v = next();
                            P0[c * ld + r] = v;
                            P0[r * ld + c] = v;
                        }
                    }
                    let mut b = P0.clone();
                    reference(&mut b, ld, d, &Wt, &W, K);
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    for parallel in [false, true] {
                        let mut a = P0.clone();
                        sub_gram_sym(&mut a, ld, d, &Wt, &W, K, &mut scratch, parallel);
                        assert_eq!(
                            bits(&a),
                            bits(&b),
                            "d = {d}, K = {K}, ld = {ld}, parallel {parallel}"
                        );
                    }
                }
            }
        }
    }

    /// The two-thread downdate runs only from outside a rayon pool, is the same bits
    /// either way, and credits its helpers' CPU time to the calling thread (so the replay's
    /// step CPU time counts it); inside a pool it stays on the calling thread.
    #[test]
    #[allow(non_snake_case)]
    fn two_threads_only_outside_a_pool_and_their_cpu_time_is_credited() {
        let (d, K) = (2003usize, 12usize);
        let Wt: Vec<f64> = (0..d * K)
            .map(|i| ((i * 37 % 101) as f64 - 50.0) * 1e-3)
            .collect();
        let W = transposed(&Wt, d, K);
        let mut P0 = vec![0.0; d * d];
        for c in 0..d {
            P0[c * d + c] = 10.0;
        }
        let mut serial = P0.clone();
        sub_gram_sym(&mut serial, d, d, &Wt, &W, K, &mut Vec::new(), false);
        let measures = crate::clock::Clock::measures_cpu(&crate::clock::MonotonicClock::new());

        let before = crate::clock::handed_off();
        let mut outside = P0.clone();
        sub_gram_sym(&mut outside, d, d, &Wt, &W, K, &mut Vec::new(), true);
        let credited = crate::clock::handed_off().0 - before.0;
        assert_eq!(outside, serial);
        if measures && sym_usable() {
            assert!(
                credited > std::time::Duration::ZERO,
                "the helpers' CPU time is credited"
            );
        }
        // The full downdate likewise (its two-thread path is the AVX-512 kernel's).
        let mut full = P0.clone();
        sub_gram(&mut full, d, d, &Wt, &W, K, &mut Vec::new(), false);
        let before = crate::clock::handed_off();
        let mut full2 = P0.clone();
        sub_gram(&mut full2, d, d, &Wt, &W, K, &mut Vec::new(), true);
        let credited = crate::clock::handed_off().0 - before.0;
        assert_eq!(full2, full);
        #[cfg(all(target_arch = "x86_64", vpslam_avx512))]
        if measures && avx512::usable(K) {
            assert!(
                credited > std::time::Duration::ZERO,
                "the helpers' CPU time is credited"
            );
        }
        let _ = credited;

        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let (inside, credited_inside) = pool.install(|| {
            let before = crate::clock::handed_off();
            let mut a = P0.clone();
            sub_gram_sym(&mut a, d, d, &Wt, &W, K, &mut Vec::new(), true);
            (a, crate::clock::handed_off().0 - before.0)
        });
        assert_eq!(inside, serial);
        assert_eq!(credited_inside, std::time::Duration::ZERO, "serial inside a pool");
    }

    #[cfg(all(target_arch = "x86_64", vpslam_avx512))]
    #[test]
    fn the_avx512_kernel_is_used_where_the_cpu_has_it() {
        if std::arch::is_x86_feature_detected!("avx512f") {
            assert!(avx512::usable(14), "the self-check must pass on this CPU");
            assert!(!avx512::usable(257), "K beyond one matrixmultiply block");
        }
    }
}
