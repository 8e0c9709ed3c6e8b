//! Real Schur decomposition of small fixed-size matrices, with eigenvalue reordering.
//!
//! `A = U T Uᵀ` with `U` orthogonal and `T` quasi-upper-triangular: 1×1 blocks hold the real
//! eigenvalues, 2×2 blocks `[a b; c a]` with `b·c < 0` hold the pairs `a ± j√(−bc)`
//! ("standardized" form, as LAPACK's `dlanv2` leaves them).
//!
//! The steps are the textbook ones, written for `SMatrix` so that nothing touches the heap:
//! Householder reduction to Hessenberg form, Francis double-shift QR with the Ahues–Tisseur
//! deflation test (the algorithm of LAPACK `dlahqr`), and adjacent block swaps by the
//! Bai–Demmel direct method (LAPACK `dlaexc`/`dtrexc`) to move selected eigenvalues to the
//! top-left. nalgebra's `Schur` cannot reorder, and is slower on the 14×14 Hamiltonians that
//! the attitude controller factors every tick.

use nalgebra::{Complex, SMatrix};

/// Why a Schur factorization or reordering failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SchurError {
    /// The QR iteration kept rows `0..=row` coupled after the iteration budget.
    #[error("Schur QR iteration did not converge: rows 0..={row} still coupled after {iterations} iterations")]
    NotConverged { row: usize, iterations: usize },
    /// Swapping the diagonal blocks starting at `row` would have perturbed `T` by more than
    /// `10·ε·‖block‖`, which happens when the two blocks' eigenvalues (nearly) coincide.
    #[error("Schur reordering rejected the block swap at row {row}: the eigenvalues are too close to exchange stably")]
    SwapRejected { row: usize },
}

/// A real Schur factorization `A = U T Uᵀ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealSchur<const N: usize> {
    /// Quasi-upper-triangular factor with standardized 2×2 blocks.
    pub t: SMatrix<f64, N, N>,
    /// Orthogonal Schur vectors.
    pub u: SMatrix<f64, N, N>,
}

/// Column-major square array: `m[j][i]` is row `i`, column `j` (nalgebra's own layout).
type Cols<const N: usize> = [[f64; N]; N];

const EPS: f64 = f64::EPSILON;

impl<const N: usize> RealSchur<N> {
    /// Factors `a`; `Err` only if the QR iteration fails to converge (not seen in practice
    /// on finite input).
    pub fn new(a: &SMatrix<f64, N, N>) -> Result<Self, SchurError> {
        let mut f = Self {
            t: *a,
            u: SMatrix::identity(),
        };
        hessenberg(&mut f.t.data.0, Some(&mut f.u.data.0));
        francis_qr(&mut f.t.data.0, Some(&mut f.u.data.0))?;
        Ok(f)
    }

    /// Size (1 or 2) of the diagonal block starting at row `k`.
    pub fn block_size(&self, k: usize) -> usize {
        block_size(&self.t.data.0, k)
    }

    /// The eigenvalues in diagonal order; a 2×2 block gives `re + j·im` then `re − j·im`.
    pub fn eigenvalues(&self) -> [Complex<f64>; N] {
        quasi_triangular_eigenvalues(&self.t.data.0)
    }

    /// Moves every eigenvalue for which `select` holds to the leading diagonal blocks,
    /// keeping `A = U T Uᵀ` and the relative order within each group. A complex pair is
    /// selected by testing its member with positive imaginary part. Returns the order of the
    /// leading (selected) block.
    pub fn reorder(&mut self, select: impl Fn(Complex<f64>) -> bool) -> Result<usize, SchurError> {
        reorder(&mut self.t.data.0, &mut self.u.data.0, select)
    }

    /// Exchanges the adjacent diagonal blocks of orders `n1` (at row `j1`) and `n2` (at row
    /// `j1 + n1`), updating `T` and `U`. On `Err` nothing has changed.
    ///
    /// # Panics
    /// If `j1`, `n1`, `n2` do not describe two adjacent diagonal blocks of `T`.
    pub fn swap_blocks(&mut self, j1: usize, n1: usize, n2: usize) -> Result<(), SchurError> {
        assert!(
            j1 + n1 + n2 <= N && self.block_size(j1) == n1 && self.block_size(j1 + n1) == n2,
            "no adjacent {n1}×{n2} diagonal blocks at row {j1}"
        );
        // swap_blocks checks before it writes, so an Err leaves T and U untouched.
        swap_blocks(&mut self.t.data.0, &mut self.u.data.0, j1, n1, n2)
    }
}

/// Eigenvalues of `a` (in no particular order), by Hessenberg reduction and QR without
/// Schur vectors.
pub fn eigenvalues<const N: usize>(
    a: &SMatrix<f64, N, N>,
) -> Result<[Complex<f64>; N], SchurError> {
    let mut t = a.data.0;
    hessenberg(&mut t, None);
    francis_qr(&mut t, None)?;
    Ok(quasi_triangular_eigenvalues(&t))
}

fn block_size<const N: usize>(t: &Cols<N>, k: usize) -> usize {
    if k + 1 < N && t[k][k + 1] != 0.0 {
        2
    } else {
        1
    }
}

fn quasi_triangular_eigenvalues<const N: usize>(t: &Cols<N>) -> [Complex<f64>; N] {
    let mut out = [Complex::new(0.0, 0.0); N];
    let mut k = 0;
    while k < N {
        if block_size(t, k) == 1 {
            out[k] = Complex::new(t[k][k], 0.0);
            k += 1;
        } else {
            let [first, second] = block_eigenvalues(t, k);
            out[k] = first;
            out[k + 1] = second;
            k += 2;
        }
    }
    out
}

/// Eigenvalues of the 2×2 block at row `k` (standardized or not): a complex pair with the
/// positive imaginary part first, or two reals with the larger first.
fn block_eigenvalues<const N: usize>(t: &Cols<N>, k: usize) -> [Complex<f64>; 2] {
    let (a, b, c, d) = (t[k][k], t[k + 1][k], t[k][k + 1], t[k + 1][k + 1]);
    let half_trace = 0.5 * (a + d);
    let half_diff = 0.5 * (a - d);
    let disc = half_diff * half_diff + b * c;
    if disc < 0.0 {
        let im = (-disc).sqrt();
        [Complex::new(half_trace, im), Complex::new(half_trace, -im)]
    } else {
        let root = disc.sqrt();
        [
            Complex::new(half_trace + root, 0.0),
            Complex::new(half_trace - root, 0.0),
        ]
    }
}

/// `√(a² + b²)`. libm's `hypot` guards against over/underflow at several times the cost,
/// which showed in profiles; only fall back to it outside `[1e-150, 1e150]`.
#[inline]
fn hypot(a: f64, b: f64) -> f64 {
    let big = a.abs().max(b.abs());
    if big < 1e150 && big > 1e-150 {
        (a * a + b * b).sqrt()
    } else {
        a.hypot(b)
    }
}

/// Fortran `SIGN(a, b)`: `|a|` with the sign of `b`, treating `b = ±0` as positive.
fn sign(a: f64, b: f64) -> f64 {
    if b >= 0.0 {
        a.abs()
    } else {
        -a.abs()
    }
}

/// Householder reflector `H = I − τ v vᵀ` with `v[0] = 1` such that `H x = (β, 0, …)`
/// (LAPACK `dlarfg`). On return `x[0] = β` and `x[1..]` holds `v[1..]`; returns `τ`
/// (0 when `x` is already a multiple of `e1`, so `H = I`).
fn householder(x: &mut [f64]) -> f64 {
    let alpha = x[0];
    let mut tail2 = 0.0;
    for &xi in &x[1..] {
        tail2 += xi * xi;
    }
    if tail2 == 0.0 {
        return 0.0;
    }
    let beta = -sign((alpha * alpha + tail2).sqrt(), alpha);
    let scale = 1.0 / (alpha - beta);
    for xi in &mut x[1..] {
        *xi *= scale;
    }
    x[0] = beta;
    (beta - alpha) / beta
}

/// [`householder`] for exactly three elements, inlined into the bulge chase where it
/// runs once per step.
#[inline(always)]
fn householder3(x: &mut [f64; 3]) -> f64 {
    let tail2 = x[1] * x[1] + x[2] * x[2];
    if tail2 == 0.0 {
        return 0.0;
    }
    let alpha = x[0];
    let beta = -sign((alpha * alpha + tail2).sqrt(), alpha);
    let scale = 1.0 / (alpha - beta);
    x[1] *= scale;
    x[2] *= scale;
    x[0] = beta;
    (beta - alpha) / beta
}

/// Rotates rows `r1`, `r2` over columns `cols`: `(x, y) ← (c·x + s·y, c·y − s·x)`.
#[inline]
fn rot_rows<const N: usize>(
    m: &mut Cols<N>,
    r1: usize,
    r2: usize,
    c: f64,
    s: f64,
    cols: core::ops::Range<usize>,
) {
    for col in &mut m[cols] {
        let (x, y) = (col[r1], col[r2]);
        col[r1] = c * x + s * y;
        col[r2] = c * y - s * x;
    }
}

/// Rotates columns `c1 < c2` over rows `rows`: `(x, y) ← (c·x + s·y, c·y − s·x)`.
#[inline]
fn rot_cols<const N: usize>(
    m: &mut Cols<N>,
    c1: usize,
    c2: usize,
    c: f64,
    s: f64,
    rows: core::ops::Range<usize>,
) {
    let (left, right) = m.split_at_mut(c2);
    let (x, y) = (&mut left[c1][rows.clone()], &mut right[0][rows]);
    for (xi, yi) in x.iter_mut().zip(y.iter_mut()) {
        let (a, b) = (*xi, *yi);
        *xi = c * a + s * b;
        *yi = c * b - s * a;
    }
}

/// Applies `M ← M (I − τ v vᵀ)` to all rows, for a reflector `v` supported on `from..N`.
#[inline]
fn reflect_right<const N: usize>(m: &mut Cols<N>, v: &[f64; N], tau: f64, from: usize) {
    let mut w = [0.0; N];
    for (col, &vj) in m[from..].iter().zip(&v[from..]) {
        for (wi, &mij) in w.iter_mut().zip(col) {
            *wi += vj * mij;
        }
    }
    for (col, &vj) in m[from..].iter_mut().zip(&v[from..]) {
        let f = tau * vj;
        for (mij, &wi) in col.iter_mut().zip(&w) {
            *mij -= f * wi;
        }
    }
}

/// Reduces `h` to upper Hessenberg form by Householder similarity transforms, accumulating
/// them into `u` (`u ← u·Q`).
fn hessenberg<const N: usize>(h: &mut Cols<N>, mut u: Option<&mut Cols<N>>) {
    for k in 0..N.saturating_sub(2) {
        // Reflector on rows k+1.. that zeroes column k below the subdiagonal.
        let mut v = h[k];
        let tau = householder(&mut v[k + 1..]);
        if tau == 0.0 {
            continue;
        }
        h[k][k + 1] = v[k + 1];
        for hk in &mut h[k][k + 2..] {
            *hk = 0.0;
        }
        v[k + 1] = 1.0;
        // Left: rows k+1.. of columns k+1.. (column k is done above).
        for col in &mut h[k + 1..] {
            let mut s = 0.0;
            for (&vi, &ci) in v[k + 1..].iter().zip(&col[k + 1..]) {
                s += vi * ci;
            }
            let s = s * tau;
            for (ci, &vi) in col[k + 1..].iter_mut().zip(&v[k + 1..]) {
                *ci -= s * vi;
            }
        }
        reflect_right(h, &v, tau, k + 1);
        if let Some(u) = u.as_deref_mut() {
            reflect_right(u, &v, tau, k + 1);
        }
    }
}

/// Is the subdiagonal `h(k, k−1)` negligible? Ahues & Tisseur (LAWN 122), as in `dlahqr`.
fn negligible_subdiagonal<const N: usize>(h: &Cols<N>, k: usize, smlnum: f64) -> bool {
    let sub = h[k - 1][k].abs();
    if sub <= smlnum {
        return true;
    }
    let mut tst = h[k - 1][k - 1].abs() + h[k][k].abs();
    if tst == 0.0 {
        if k >= 2 {
            tst += h[k - 2][k - 1].abs();
        }
        if k + 1 < N {
            tst += h[k][k + 1].abs();
        }
    }
    if sub > EPS * tst {
        return false;
    }
    let sup = h[k][k - 1].abs();
    let ab = sub.max(sup);
    let ba = sub.min(sup);
    let diff = (h[k - 1][k - 1] - h[k][k]).abs();
    let aa = h[k][k].abs().max(diff);
    let bb = h[k][k].abs().min(diff);
    let s = aa + ab;
    ba * (ab / s) <= smlnum.max(EPS * (bb * (aa / s)))
}

/// Francis double-shift QR on the Hessenberg `h`, to standardized real Schur form, with the
/// transforms accumulated into `z` (`z ← z·Q`).
fn francis_qr<const N: usize>(
    h: &mut Cols<N>,
    mut z: Option<&mut Cols<N>>,
) -> Result<(), SchurError> {
    if N == 0 {
        return Ok(());
    }
    let smlnum = f64::MIN_POSITIVE * (N as f64 / EPS);
    let itmax = 30 * N.max(10);
    // Rows and columns i+1.. have converged; the active block is l..=i.
    let mut i = N - 1;
    loop {
        let mut l = 0;
        let mut split = false;
        for its in 0..=itmax {
            let mut k = i;
            while k > l && !negligible_subdiagonal(h, k, smlnum) {
                k -= 1;
            }
            l = k;
            if l > 0 {
                h[l - 1][l] = 0.0;
            }
            if l + 1 >= i {
                split = true;
                break;
            }
            let (rt1r, rt1i, rt2r, rt2i) = shifts(h, l, i, its);
            let (m, v) = bulge_start(h, l, i, rt1r, rt1i, rt2r, rt2i);
            chase_bulge(h, z.as_deref_mut(), l, m, i, v);
        }
        if !split {
            return Err(SchurError::NotConverged {
                row: i,
                iterations: itmax,
            });
        }
        if l + 1 == i {
            standardize_block(h, z.as_deref_mut(), l);
        }
        if l == 0 {
            return Ok(());
        }
        i = l - 1;
    }
}

/// The two shifts (as `re1, im1, re2, im2`) for a sweep on block `l..=i`: Wilkinson's
/// double shift from the trailing 2×2, or the ad-hoc exceptional shifts at iterations 10
/// and 20 that break cycles.
fn shifts<const N: usize>(h: &Cols<N>, l: usize, i: usize, its: usize) -> (f64, f64, f64, f64) {
    const DAT1: f64 = 0.75;
    const DAT2: f64 = -0.4375;
    let (h11, h12, h21, h22) = if its == 10 {
        let s = h[l][l + 1].abs() + h[l + 1][l + 2].abs();
        let h11 = DAT1 * s + h[l][l];
        (h11, DAT2 * s, s, h11)
    } else if its == 20 {
        let s = h[i - 1][i].abs() + h[i - 2][i - 1].abs();
        let h11 = DAT1 * s + h[i][i];
        (h11, DAT2 * s, s, h11)
    } else {
        (h[i - 1][i - 1], h[i][i - 1], h[i - 1][i], h[i][i])
    };
    let s = h11.abs() + h12.abs() + h21.abs() + h22.abs();
    if s == 0.0 {
        return (0.0, 0.0, 0.0, 0.0);
    }
    let (h11, h12, h21, h22) = (h11 / s, h12 / s, h21 / s, h22 / s);
    let tr = 0.5 * (h11 + h22);
    let det = (h11 - tr) * (h22 - tr) - h12 * h21;
    let rtdisc = det.abs().sqrt();
    if det >= 0.0 {
        (tr * s, rtdisc * s, tr * s, -rtdisc * s)
    } else {
        // Real shifts: use the one nearer h22 twice.
        let (r1, r2) = (tr + rtdisc, tr - rtdisc);
        let r = if (r1 - h22).abs() <= (r2 - h22).abs() {
            r1
        } else {
            r2
        } * s;
        (r, 0.0, r, 0.0)
    }
}

/// Finds the row `m ≥ l` where the sweep can start because two consecutive subdiagonals are
/// small, and the first column of `(H − σ1)(H − σ2)` there (scaled).
#[allow(clippy::too_many_arguments)]
fn bulge_start<const N: usize>(
    h: &Cols<N>,
    l: usize,
    i: usize,
    rt1r: f64,
    rt1i: f64,
    rt2r: f64,
    rt2i: f64,
) -> (usize, [f64; 3]) {
    let mut m = i - 2;
    loop {
        let h21 = h[m][m + 1];
        let s = (h[m][m] - rt2r).abs() + rt2i.abs() + h21.abs();
        let h21s = h21 / s;
        let mut v = [
            h21s * h[m + 1][m] + (h[m][m] - rt1r) * ((h[m][m] - rt2r) / s) - rt1i * (rt2i / s),
            h21s * (h[m][m] + h[m + 1][m + 1] - rt1r - rt2r),
            h21s * h[m + 1][m + 2],
        ];
        let s = v[0].abs() + v[1].abs() + v[2].abs();
        for vi in &mut v {
            *vi /= s;
        }
        if m == l {
            return (m, v);
        }
        let coupling = h[m - 1][m].abs() * (v[1].abs() + v[2].abs());
        let scale =
            EPS * v[0].abs() * (h[m - 1][m - 1].abs() + h[m][m].abs() + h[m + 1][m + 1].abs());
        if coupling <= scale {
            return (m, v);
        }
        m -= 1;
    }
}

/// One implicit double-shift sweep over rows `m..=i`, applied to all of `h` (full Schur
/// form) and to `z`.
fn chase_bulge<const N: usize>(
    h: &mut Cols<N>,
    mut z: Option<&mut Cols<N>>,
    l: usize,
    m: usize,
    i: usize,
    mut v: [f64; 3],
) {
    for k in m..i {
        let nr = 3.min(i - k + 1);
        if k > m {
            // Element-wise: a length-2-or-3 copy_from_slice compiles to a memcpy call.
            for (r, vr) in v.iter_mut().enumerate().take(nr) {
                *vr = h[k - 1][k + r];
            }
        }
        let t1 = if nr == 3 {
            householder3(&mut v)
        } else {
            householder(&mut v[..2])
        };
        if k > m {
            h[k - 1][k] = v[0];
            h[k - 1][k + 1] = 0.0;
            if k + 1 < i {
                h[k - 1][k + 2] = 0.0;
            }
        } else if m > l {
            // Equals negation of h(k, k−1) but survives v[1], v[2] underflowing.
            h[k - 1][k] *= 1.0 - t1;
        }
        let v2 = v[1];
        let t2 = t1 * v2;
        if nr == 3 {
            let v3 = v[2];
            let t3 = t1 * v3;
            for col in &mut h[k..] {
                let r = &mut col[k..k + 3];
                let s = r[0] + v2 * r[1] + v3 * r[2];
                r[0] -= s * t1;
                r[1] -= s * t2;
                r[2] -= s * t3;
            }
            let rows = (k + 4).min(i + 1);
            reflect3_cols(h, k, rows, t1, t2, t3, v2, v3);
            if let Some(z) = z.as_deref_mut() {
                reflect3_cols(z, k, N, t1, t2, t3, v2, v3);
            }
        } else {
            for col in &mut h[k..] {
                let s = col[k] + v2 * col[k + 1];
                col[k] -= s * t1;
                col[k + 1] -= s * t2;
            }
            rot2_cols(h, k, i + 1, t1, t2, v2);
            if let Some(z) = z.as_deref_mut() {
                rot2_cols(z, k, N, t1, t2, v2);
            }
        }
    }
}

/// Applies a 3-element reflector from the right to columns `k..k+3`, rows `0..rows`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn reflect3_cols<const N: usize>(
    m: &mut Cols<N>,
    k: usize,
    rows: usize,
    t1: f64,
    t2: f64,
    t3: f64,
    v2: f64,
    v3: f64,
) {
    let (a, rest) = m[k..].split_at_mut(1);
    let (b, c) = rest.split_at_mut(1);
    for ((x, y), w) in a[0][..rows]
        .iter_mut()
        .zip(&mut b[0][..rows])
        .zip(&mut c[0][..rows])
    {
        let s = *x + v2 * *y + v3 * *w;
        *x -= s * t1;
        *y -= s * t2;
        *w -= s * t3;
    }
}

/// Applies a 2-element reflector from the right to columns `k, k+1`, rows `0..rows`.
#[inline]
fn rot2_cols<const N: usize>(m: &mut Cols<N>, k: usize, rows: usize, t1: f64, t2: f64, v2: f64) {
    let (a, rest) = m[k..].split_at_mut(1);
    for (x, y) in a[0][..rows].iter_mut().zip(&mut rest[0][..rows]) {
        let s = *x + v2 * *y;
        *x -= s * t1;
        *y -= s * t2;
    }
}

/// Standardizes the 2×2 diagonal block at row `p` by a rotation (LAPACK `dlanv2`), and
/// applies the rotation to the rest of `t` and to `u`. A block with real eigenvalues
/// becomes upper triangular (two 1×1 blocks).
fn standardize_block<const N: usize>(t: &mut Cols<N>, u: Option<&mut Cols<N>>, p: usize) {
    let (a, b, c, d, cs, sn) = lanv2(t[p][p], t[p + 1][p], t[p][p + 1], t[p + 1][p + 1]);
    t[p][p] = a;
    t[p + 1][p] = b;
    t[p][p + 1] = c;
    t[p + 1][p + 1] = d;
    rot_rows(t, p, p + 1, cs, sn, p + 2..N);
    rot_cols(t, p, p + 1, cs, sn, 0..p);
    if let Some(u) = u {
        rot_cols(u, p, p + 1, cs, sn, 0..N);
    }
}

/// Schur factorization of a real 2×2 `[a b; c d]` (LAPACK `dlanv2`): returns the
/// standardized `(a, b, c, d)` and the rotation `(cs, sn)` with
/// `[a b; c d]_new = [cs sn; −sn cs] [a b; c d] [cs −sn; sn cs]`.
fn lanv2(mut a: f64, mut b: f64, mut c: f64, mut d: f64) -> (f64, f64, f64, f64, f64, f64) {
    const MULTPL: f64 = 4.0;
    let (mut cs, mut sn);
    if c == 0.0 {
        cs = 1.0;
        sn = 0.0;
    } else if b == 0.0 {
        // Swap rows and columns.
        cs = 0.0;
        sn = 1.0;
        core::mem::swap(&mut a, &mut d);
        b = -c;
        c = 0.0;
    } else if a - d == 0.0 && sign(1.0, b) != sign(1.0, c) {
        cs = 1.0;
        sn = 0.0;
    } else {
        let temp = a - d;
        let mut p = 0.5 * temp;
        let bcmax = b.abs().max(c.abs());
        let bcmis = b.abs().min(c.abs()) * sign(1.0, b) * sign(1.0, c);
        let scale = p.abs().max(bcmax);
        let mut z = (p / scale) * p + (bcmax / scale) * bcmis;
        if z >= MULTPL * EPS {
            // Real eigenvalues: triangularize.
            z = p + sign(scale.sqrt() * z.sqrt(), p);
            a = d + z;
            d -= (bcmax / z) * bcmis;
            let tau = hypot(c, z);
            cs = z / tau;
            sn = c / tau;
            b -= c;
            c = 0.0;
        } else {
            // Complex or (nearly) equal real eigenvalues: equalize the diagonal.
            let sigma = b + c;
            let tau = hypot(sigma, temp);
            cs = (0.5 * (1.0 + sigma.abs() / tau)).sqrt();
            sn = -(p / (tau * cs)) * sign(1.0, sigma);
            let aa = a * cs + b * sn;
            let bb = -a * sn + b * cs;
            let cc = c * cs + d * sn;
            let dd = -c * sn + d * cs;
            a = aa * cs + cc * sn;
            b = bb * cs + dd * sn;
            c = -aa * sn + cc * cs;
            d = -bb * sn + dd * cs;
            let mid = 0.5 * (a + d);
            a = mid;
            d = mid;
            if c != 0.0 {
                if b != 0.0 {
                    if sign(1.0, b) == sign(1.0, c) {
                        // Real eigenvalues after all: triangularize.
                        let sab = b.abs().sqrt();
                        let sac = c.abs().sqrt();
                        p = sign(sab * sac, c);
                        let tau = 1.0 / (b + c).abs().sqrt();
                        a = mid + p;
                        d = mid - p;
                        b -= c;
                        c = 0.0;
                        let cs1 = sab * tau;
                        let sn1 = sac * tau;
                        let cs_new = cs * cs1 - sn * sn1;
                        sn = cs * sn1 + sn * cs1;
                        cs = cs_new;
                    }
                } else {
                    b = -c;
                    c = 0.0;
                    let cs_old = cs;
                    cs = -sn;
                    sn = cs_old;
                }
            }
        }
    }
    (a, b, c, d, cs, sn)
}

/// Moves the selected eigenvalues to the top-left, block by block: each selected block is
/// bubbled up past the unselected ones above it by adjacent swaps.
fn reorder<const N: usize>(
    t: &mut Cols<N>,
    u: &mut Cols<N>,
    select: impl Fn(Complex<f64>) -> bool,
) -> Result<usize, SchurError> {
    let is_selected = |t: &Cols<N>, k: usize, nb: usize| {
        let lambda = if nb == 1 {
            Complex::new(t[k][k], 0.0)
        } else {
            block_eigenvalues(t, k)[0]
        };
        select(lambda)
    };
    // Rows 0..placed hold selected blocks in their final place.
    let mut placed = 0;
    // A swap can split a 2×2 block into two 1×1s, so bound the passes rather than assume.
    for _ in 0..2 * N + 2 {
        let mut k = placed;
        let mut found = None;
        while k < N {
            let nb = block_size(t, k);
            if is_selected(t, k, nb) {
                found = Some((k, nb));
                break;
            }
            k += nb;
        }
        let Some((mut j, mut nb)) = found else {
            return Ok(placed);
        };
        let mut split = false;
        while j > placed {
            let above = if j >= placed + 2 && t[j - 2][j - 1] != 0.0 {
                2
            } else {
                1
            };
            swap_blocks(t, u, j - above, above, nb)?;
            j -= above;
            if nb == 2 && t[j][j + 1] == 0.0 {
                // The pair turned out real; the next pass moves the two halves.
                split = true;
                break;
            }
            nb = block_size(t, j);
        }
        if !split {
            placed += nb;
        }
    }
    Ok(placed)
}

/// Swaps the adjacent diagonal blocks of orders `n1` at row `j1` and `n2` at `j1 + n1`
/// (Bai & Demmel 1993; LAPACK `dlaexc`). A 1×1/1×1 swap is one Givens rotation. Otherwise,
/// with `X` solving `T11 X − X T22 = T12`, the columns of `[−X; I]` span the invariant
/// subspace of `T22`, so the orthogonal factor `Q` of their QR brings `T22` to the top:
/// `Qᵀ [T11 T12; 0 T22] Q = [T22' *; 0 T11']`. The swap is rejected if the computed
/// lower-left block is not negligible.
fn swap_blocks<const N: usize>(
    t: &mut Cols<N>,
    u: &mut Cols<N>,
    j1: usize,
    n1: usize,
    n2: usize,
) -> Result<(), SchurError> {
    debug_assert!((1..=2).contains(&n1) && (1..=2).contains(&n2) && j1 + n1 + n2 <= N);
    let j2 = j1 + 1;
    if n1 == 1 && n2 == 1 {
        let (t11, t22) = (t[j1][j1], t[j2][j2]);
        // Rotation taking the eigenvector (t12, t22 − t11) of t22 to e1.
        let (f, g) = (t[j2][j1], t22 - t11);
        let r = hypot(f, g);
        let (cs, sn) = if r == 0.0 { (1.0, 0.0) } else { (f / r, g / r) };
        rot_rows(t, j1, j2, cs, sn, j1 + 2..N);
        rot_cols(t, j1, j2, cs, sn, 0..j1);
        t[j1][j1] = t22;
        t[j2][j2] = t11;
        rot_cols(u, j1, j2, cs, sn, 0..N);
        return Ok(());
    }

    match (n1, n2) {
        (2, 2) => swap_with_pair::<N, 4, 4>(t, u, j1, n1, n2),
        _ => swap_with_pair::<N, 3, 2>(t, u, j1, n1, n2),
    }
}

/// The swaps that involve a 2×2 block, for `ND = n1 + n2` and `NX = n1·n2` known at compile
/// time so that the small loops unroll (with a runtime length LLVM emits `memcpy` calls).
// Index loops mirror the small dense matrix formulas.
#[allow(clippy::needless_range_loop)]
fn swap_with_pair<const N: usize, const ND: usize, const NX: usize>(
    t: &mut Cols<N>,
    u: &mut Cols<N>,
    j1: usize,
    n1: usize,
    n2: usize,
) -> Result<(), SchurError> {
    debug_assert!(n1 + n2 == ND && n1 * n2 == NX);
    // d = [T11 T12; 0 T22], row-major.
    let mut d = [[0.0; ND]; ND];
    let mut dnorm: f64 = 0.0;
    for (r, row) in d.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = t[j1 + c][j1 + r];
            dnorm = dnorm.max(x.abs());
        }
    }
    let thresh = (10.0 * EPS * dnorm).max(f64::MIN_POSITIVE / EPS);
    let x = solve_small_sylvester::<ND, NX>(&d, n1, n2);

    // Householder QR of the ND×n2 matrix [−X; I]; q (row-major) accumulates the reflectors.
    let mut basis = [[0.0; 2]; ND];
    for c in 0..n2 {
        for r in 0..n1 {
            basis[r][c] = -x[r][c];
        }
        basis[n1 + c][c] = 1.0;
    }
    let mut q = [[0.0; ND]; ND];
    for (r, row) in q.iter_mut().enumerate() {
        row[r] = 1.0;
    }
    for c in 0..n2 {
        let mut v = [0.0; ND];
        for r in c..ND {
            v[r - c] = basis[r][c];
        }
        let tau = householder(&mut v[..ND - c]);
        v[0] = 1.0;
        // Later basis columns (only c = 0 → 1) and q ← q·H.
        for cc in c + 1..n2 {
            let s: f64 = (c..ND).map(|r| v[r - c] * basis[r][cc]).sum::<f64>() * tau;
            for r in c..ND {
                basis[r][cc] -= s * v[r - c];
            }
        }
        for row in &mut q {
            let s: f64 = (c..ND).map(|r| row[r] * v[r - c]).sum::<f64>() * tau;
            for r in c..ND {
                row[r] -= s * v[r - c];
            }
        }
    }

    // Provisional swap on the copy: qᵀ d q, and reject if the new lower-left is not tiny.
    let mut dq = [[0.0; ND]; ND];
    for r in 0..ND {
        for c in 0..ND {
            dq[r][c] = (0..ND).map(|k| d[r][k] * q[k][c]).sum();
        }
    }
    for r in n2..ND {
        for c in 0..n2 {
            let entry: f64 = (0..ND).map(|k| q[k][r] * dq[k][c]).sum();
            if entry.abs() > thresh {
                return Err(SchurError::SwapRejected { row: j1 });
            }
        }
    }

    // Accept: T ← Qᵀ T on rows j1..j1+ND, T ← T Q on those columns, U ← U Q.
    for col in &mut t[j1..] {
        let seg = &mut col[j1..j1 + ND];
        let mut old = [0.0; ND];
        old.copy_from_slice(seg);
        for (c, x) in seg.iter_mut().enumerate() {
            *x = (0..ND).map(|k| q[k][c] * old[k]).sum();
        }
    }
    apply_right_small::<N, ND>(t, &q, j1, j1 + ND);
    apply_right_small::<N, ND>(u, &q, j1, N);
    for r in n2..ND {
        for c in 0..n2 {
            t[j1 + c][j1 + r] = 0.0;
        }
    }
    if n2 == 2 {
        standardize_block(t, Some(u), j1);
    }
    if n1 == 2 {
        standardize_block(t, Some(u), j1 + n2);
    }
    Ok(())
}

/// `M[0..rows, j1..j1+ND] ← M[0..rows, j1..j1+ND] · Q` for a small dense `Q` (row-major).
fn apply_right_small<const N: usize, const ND: usize>(
    m: &mut Cols<N>,
    q: &[[f64; ND]; ND],
    j1: usize,
    rows: usize,
) {
    let cols = &mut m[j1..j1 + ND];
    for i in 0..rows {
        let mut old = [0.0; ND];
        for (o, col) in old.iter_mut().zip(cols.iter()) {
            *o = col[i];
        }
        for (c, col) in cols.iter_mut().enumerate() {
            col[i] = (0..ND).map(|k| old[k] * q[k][c]).sum();
        }
    }
}

/// Solves `T11 X − X T22 = T12` for the `n1×n2` `X`, where `d = [T11 T12; 0 T22]`
/// (row-major), as the `NX = n1·n2` Kronecker system by Gaussian elimination with complete
/// pivoting. Tiny pivots are bumped to `ε·max|coef|` (as LAPACK `dlasy2`): the blocks we
/// swap have well-separated spectra, and a bad `X` is caught by the swap's residual test.
// Index loops mirror the small dense matrix formulas.
#[allow(clippy::needless_range_loop)]
fn solve_small_sylvester<const ND: usize, const NX: usize>(
    d: &[[f64; ND]; ND],
    n1: usize,
    n2: usize,
) -> [[f64; 2]; 2] {
    let mut a = [[0.0; NX]; NX];
    let mut rhs = [0.0; NX];
    // Unknown p = r + c·n1 is X[r][c]; equation p is entry (r, c).
    for c in 0..n2 {
        for r in 0..n1 {
            let p = r + c * n1;
            rhs[p] = d[r][n1 + c];
            for k in 0..n1 {
                a[p][k + c * n1] += d[r][k];
            }
            for k in 0..n2 {
                a[p][r + k * n1] -= d[n1 + k][n1 + c];
            }
        }
    }
    let amax = a.iter().flatten().fold(0.0_f64, |m, x| m.max(x.abs()));
    let smin = (EPS * amax).max(f64::MIN_POSITIVE);
    let mut perm = [0; NX];
    for (k, p) in perm.iter_mut().enumerate() {
        *p = k;
    }
    for k in 0..NX {
        let (mut pr, mut pc, mut best) = (k, k, -1.0);
        for (r, row) in a.iter().enumerate().skip(k) {
            for (c, &x) in row.iter().enumerate().skip(k) {
                if x.abs() > best {
                    (pr, pc, best) = (r, c, x.abs());
                }
            }
        }
        a.swap(k, pr);
        rhs.swap(k, pr);
        for row in &mut a {
            row.swap(k, pc);
        }
        perm.swap(k, pc);
        if a[k][k].abs() < smin {
            a[k][k] = smin;
        }
        for r in k + 1..NX {
            let f = a[r][k] / a[k][k];
            for c in k..NX {
                a[r][c] -= f * a[k][c];
            }
            rhs[r] -= f * rhs[k];
        }
    }
    let mut y = [0.0; NX];
    for k in (0..NX).rev() {
        let s: f64 = (k + 1..NX).map(|c| a[k][c] * y[c]).sum();
        y[k] = (rhs[k] - s) / a[k][k];
    }
    let mut x = [[0.0; 2]; 2];
    for (k, &p) in perm.iter().enumerate() {
        x[p % n1][p / n1] = y[k];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::Lcg;
    use nalgebra::DMatrix;

    /// Checks `Uᵀ A U = T`, `UᵀU = I`, and that `T` is quasi-triangular with standardized
    /// 2×2 blocks (equal diagonal, off-diagonals of opposite sign).
    fn assert_valid_schur<const N: usize>(a: &SMatrix<f64, N, N>, f: &RealSchur<N>) {
        let scale = a.norm();
        let back = f.u.transpose() * a * f.u - f.t;
        assert!(
            back.amax() <= 1e-12 * scale,
            "‖UᵀAU − T‖ = {:e}",
            back.amax()
        );
        let orth = f.u.transpose() * f.u - SMatrix::<f64, N, N>::identity();
        assert!(orth.amax() <= 1e-13, "‖UᵀU − I‖ = {:e}", orth.amax());
        for j in 0..N {
            for i in j + 2..N {
                assert_eq!(f.t[(i, j)], 0.0, "T({i},{j}) below the subdiagonal");
            }
        }
        let mut k = 0;
        while k < N {
            if f.block_size(k) == 2 {
                assert!(
                    k + 2 >= N || f.t[(k + 2, k + 1)] == 0.0,
                    "overlapping 2×2 blocks at {k}"
                );
                assert_eq!(
                    f.t[(k, k)],
                    f.t[(k + 1, k + 1)],
                    "2×2 block at {k} not standardized"
                );
                assert!(
                    f.t[(k, k + 1)] * f.t[(k + 1, k)] < 0.0,
                    "2×2 block at {k} has real eigenvalues"
                );
                k += 2;
            } else {
                k += 1;
            }
        }
    }

    /// Asserts the two lists hold the same eigenvalues (greedy nearest matching).
    fn assert_same_spectrum(got: &[Complex<f64>], want: &[Complex<f64>], tol: f64) {
        assert_eq!(got.len(), want.len());
        let mut used = vec![false; want.len()];
        for g in got {
            let (best, dist) = want
                .iter()
                .enumerate()
                .filter(|(i, _)| !used[*i])
                .map(|(i, w)| (i, (g - w).norm()))
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            assert!(
                dist <= tol * (1.0 + g.norm()),
                "eigenvalue {g} unmatched (nearest off by {dist:e})"
            );
            used[best] = true;
        }
    }

    fn nalgebra_eigenvalues<const N: usize>(a: &SMatrix<f64, N, N>) -> Vec<Complex<f64>> {
        DMatrix::from_column_slice(N, N, a.as_slice())
            .complex_eigenvalues()
            .iter()
            .copied()
            .collect()
    }

    #[test]
    fn factors_random_matrices() {
        for seed in 1..=30 {
            let a: SMatrix<f64, 14, 14> = Lcg(seed).matrix();
            let f = RealSchur::new(&a).unwrap();
            assert_valid_schur(&a, &f);
            assert_same_spectrum(&f.eigenvalues(), &nalgebra_eigenvalues(&a), 1e-9);
            assert_same_spectrum(&eigenvalues(&a).unwrap(), &f.eigenvalues(), 1e-10);
        }
    }

    #[test]
    fn factors_special_matrices() {
        // Already triangular, zero, a Jordan block, and a rotation (pure imaginary pair).
        let tri =
            SMatrix::<f64, 4, 4>::from_fn(|i, j| if i <= j { (1 + i + j) as f64 } else { 0.0 });
        let zero = SMatrix::<f64, 4, 4>::zeros();
        let jordan = SMatrix::<f64, 4, 4>::from_fn(|i, j| {
            if j == i + 1 {
                1.0
            } else if i == j {
                2.0
            } else {
                0.0
            }
        });
        let rotation = SMatrix::<f64, 4, 4>::from_fn(|i, j| match (i, j) {
            (0, 1) => -3.0,
            (1, 0) => 3.0,
            (2, 3) => 1.0,
            (3, 2) => -1.0,
            _ => 0.0,
        });
        for a in [tri, zero, jordan, rotation] {
            let f = RealSchur::new(&a).unwrap();
            assert_valid_schur(&a, &f);
        }
        let f = RealSchur::new(&rotation).unwrap();
        let mut ims: Vec<f64> = f.eigenvalues().iter().map(|l| l.im.abs()).collect();
        ims.sort_by(f64::total_cmp);
        assert!(
            (ims[0] - 1.0).abs() < 1e-14 && (ims[3] - 3.0).abs() < 1e-14,
            "{ims:?}"
        );
    }

    /// A quasi-triangular matrix with the given diagonal blocks and a dense upper part.
    fn block_triangular<const N: usize>(blocks: &[&[f64]], rng: &mut Lcg) -> SMatrix<f64, N, N> {
        let mut t = SMatrix::<f64, N, N>::zeros();
        for i in 0..N {
            for j in i + 1..N {
                t[(i, j)] = rng.next();
            }
        }
        let mut k = 0;
        for block in blocks {
            if let [lambda] = block {
                t[(k, k)] = *lambda;
                k += 1;
            } else if let [re, im] = block {
                // [re b; −im²/b re] with b ≠ im keeps it standardized but not normal.
                let b = 2.0 * im;
                t[(k, k)] = *re;
                t[(k + 1, k + 1)] = *re;
                t[(k, k + 1)] = b;
                t[(k + 1, k)] = -im * im / b;
                k += 2;
            }
        }
        assert_eq!(k, N);
        t
    }

    #[test]
    fn swaps_every_block_size_combination() {
        // Blocks: −1 | 2 ± 3j | −0.5 ± 1j | 4 | 5 ± 0.5j.
        let mut rng = Lcg(7);
        let t: SMatrix<f64, 8, 8> = block_triangular(
            &[&[-1.0], &[2.0, 3.0], &[-0.5, 1.0], &[4.0], &[5.0, 0.5]],
            &mut rng,
        );
        let mut f = RealSchur {
            t,
            u: SMatrix::identity(),
        };
        let eig = |f: &RealSchur<8>, k: usize| f.eigenvalues()[k];
        let c = Complex::new;
        let tol = 1e-12;
        // (1,2): −1 with 2 ± 3j.
        f.swap_blocks(0, 1, 2).unwrap();
        assert!(
            (eig(&f, 0) - c(2.0, 3.0)).norm() < tol && (eig(&f, 2) - c(-1.0, 0.0)).norm() < tol
        );
        // (2,1) back.
        f.swap_blocks(0, 2, 1).unwrap();
        assert!(
            (eig(&f, 0) - c(-1.0, 0.0)).norm() < tol && (eig(&f, 1) - c(2.0, 3.0)).norm() < tol
        );
        // (2,2): 2 ± 3j with −0.5 ± 1j.
        f.swap_blocks(1, 2, 2).unwrap();
        assert!(
            (eig(&f, 1) - c(-0.5, 1.0)).norm() < tol && (eig(&f, 3) - c(2.0, 3.0)).norm() < tol
        );
        // (1,2) and (2,1) again further down: 4 past 5 ± 0.5j and back.
        f.swap_blocks(5, 1, 2).unwrap();
        assert!((eig(&f, 5) - c(5.0, 0.5)).norm() < tol && (eig(&f, 7) - c(4.0, 0.0)).norm() < tol);
        f.swap_blocks(5, 2, 1).unwrap();
        assert!((eig(&f, 5) - c(4.0, 0.0)).norm() < tol);
        assert_valid_schur(&t, &f);
        // (1,1) on a triangular matrix.
        let tri: SMatrix<f64, 3, 3> = block_triangular(&[&[1.0], &[-2.0], &[3.0]], &mut rng);
        let mut g = RealSchur {
            t: tri,
            u: SMatrix::identity(),
        };
        g.swap_blocks(0, 1, 1).unwrap();
        assert_eq!((g.t[(0, 0)], g.t[(1, 1)]), (-2.0, 1.0));
        assert_valid_schur(&tri, &g);
    }

    fn check_reorder<const N: usize>(a: &SMatrix<f64, N, N>) -> usize {
        let mut f = RealSchur::new(a).unwrap();
        let before = f.eigenvalues();
        let stable = before.iter().filter(|l| l.re < 0.0).count();
        let placed = f.reorder(|l| l.re < 0.0).unwrap();
        assert_eq!(placed, stable);
        assert_valid_schur(a, &f);
        let after = f.eigenvalues();
        assert!(
            after[..placed].iter().all(|l| l.re < 0.0),
            "leading block: {:?}",
            &after[..placed]
        );
        assert!(
            after[placed..].iter().all(|l| l.re >= 0.0),
            "trailing block: {:?}",
            &after[placed..]
        );
        // Swaps move eigenvalues; they must not change them.
        assert_same_spectrum(&after, &before, 1e-10);
        // The leading block is exactly the stable part of the original spectrum.
        let stable_before: Vec<_> = before.iter().copied().filter(|l| l.re < 0.0).collect();
        assert_same_spectrum(&after[..placed], &stable_before, 1e-10);
        placed
    }

    #[test]
    fn reorders_random_matrices_stable_first() {
        for seed in 1..=40 {
            let a: SMatrix<f64, 14, 14> = Lcg(seed).matrix();
            check_reorder(&a);
        }
    }

    #[test]
    fn reorders_hamiltonians_to_half_stable() {
        // Random Hamiltonians [A, −G; −Q, −Aᵀ] with G, Q ≻ 0: exactly half the spectrum is
        // stable, with many complex pairs to move.
        for seed in 1..=20 {
            let mut rng = Lcg(100 + seed);
            let a: SMatrix<f64, 7, 7> = rng.matrix();
            let gb: SMatrix<f64, 7, 7> = rng.matrix();
            let qc: SMatrix<f64, 7, 7> = rng.matrix();
            let mut z = SMatrix::<f64, 14, 14>::zeros();
            z.fixed_view_mut::<7, 7>(0, 0).copy_from(&a);
            z.fixed_view_mut::<7, 7>(0, 7)
                .copy_from(&-(gb * gb.transpose()));
            z.fixed_view_mut::<7, 7>(7, 0)
                .copy_from(&-(qc * qc.transpose()));
            z.fixed_view_mut::<7, 7>(7, 7).copy_from(&-a.transpose());
            assert_eq!(check_reorder(&z), 7);
        }
    }

    #[test]
    fn reorders_already_ordered_and_reversed() {
        let mut rng = Lcg(3);
        let ordered: SMatrix<f64, 6, 6> =
            block_triangular(&[&[-1.0], &[-2.0, 1.0], &[3.0], &[1.0, 2.0]], &mut rng);
        let reversed: SMatrix<f64, 6, 6> =
            block_triangular(&[&[1.0, 2.0], &[3.0], &[-2.0, 1.0], &[-1.0]], &mut rng);
        assert_eq!(check_reorder(&ordered), 3);
        assert_eq!(check_reorder(&reversed), 3);
    }

    #[test]
    fn lanv2_standardizes() {
        // Complex pair, real pair, b = 0, c = 0.
        for (a, b, c, d) in [
            (1.0, 2.0, -3.0, 4.0),
            (1.0, 2.0, 3.0, 4.0),
            (1.0, 0.0, 3.0, 4.0),
            (1.0, 2.0, 0.0, 4.0),
        ] {
            let (aa, bb, cc, dd, cs, sn) = lanv2(a, b, c, d);
            let rot = nalgebra::Matrix2::new(cs, -sn, sn, cs);
            let back = rot * nalgebra::Matrix2::new(aa, bb, cc, dd) * rot.transpose();
            assert!(
                (back - nalgebra::Matrix2::new(a, b, c, d)).amax() < 1e-14,
                "{back}"
            );
            assert!(
                cc == 0.0 || (aa == dd && bb * cc < 0.0),
                "({aa}, {bb}, {cc}, {dd})"
            );
        }
    }
}
