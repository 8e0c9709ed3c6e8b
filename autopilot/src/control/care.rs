//! Continuous-time algebraic Riccati equation by the ordered real Schur method.
//!
//! Solves `0 = AᵀS + SA − S G S + Q` with `G = B R⁻¹ Bᵀ` for the stabilizing `S` (the one
//! that makes `A − G S` Hurwitz), by Laub's method (IEEE TAC 24(6), 1979; report §5.4.2):
//!
//! 1. form the Hamiltonian `Z = [A, −G; −Q, −Aᵀ]` (order `2N`), whose eigenvalues come in
//!    pairs `±λ`;
//! 2. compute its real Schur form `Uᵀ Z U = T` and reorder it so that the `N` eigenvalues
//!    with negative real part lead ([`schur`](super::schur));
//! 3. the leading `N` columns `[U11; U21]` of `U` span the stable invariant subspace, which
//!    is the graph of `S`: `S = U21 U11⁻¹`;
//! 4. verify: relative residual small and `A − G S` Hurwitz.
//!
//! Problems with no stabilizing solution (a Hamiltonian eigenvalue on the imaginary axis,
//! i.e. a mode on the axis that is uncontrollable or unobservable; or an unstable mode that
//! is uncontrollable) are refused with a [`CareError`] instead of returning a wrong `S`.
//! Everything is fixed-size and on the stack, so it can run in the control loop.

use nalgebra::{Cholesky, Complex, SMatrix};

use super::schur::{self, RealSchur, SchurError};

/// Hamiltonian eigenvalues with `|Re λ| ≤ IMAG_AXIS_TOL · ‖Z‖_F` count as on the imaginary
/// axis. An axis eigenvalue of a Hamiltonian is typically a 2×2 Jordan block, which rounding
/// splits by up to `√ε·‖Z‖`; ten times that keeps such a pair from passing as stable/unstable.
pub const IMAG_AXIS_TOL: f64 = 1.5e-7;

/// Largest accepted `‖AᵀS + SA − SGS + Q‖_F / (2‖AᵀS‖_F + ‖SGS‖_F + ‖Q‖_F)`. A backward
/// stable solve gives about `ε·cond(U11)`; above this `U11` was too ill-conditioned to trust.
pub const RESIDUAL_TOL: f64 = 1e-8;

/// Largest accepted relative asymmetry `max|X − Xᵀ| / max|X|` of `Q` and `R`.
pub const SYMMETRY_TOL: f64 = 1e-10;

const EPS: f64 = f64::EPSILON;

/// Why no stabilizing solution was returned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CareError {
    /// An input matrix holds a NaN or an infinity.
    #[error("CARE input {matrix} has a NaN or infinite entry")]
    NonFinite { matrix: &'static str },
    /// `R` differs from `Rᵀ` by more than [`SYMMETRY_TOL`] (relative).
    #[error("R is not symmetric: max|R − Rᵀ| / max|R| = {asymmetry:.3e}")]
    RNotSymmetric { asymmetry: f64 },
    /// `R` is not (numerically) positive definite, so `R⁻¹` in `G = B R⁻¹ Bᵀ` is undefined.
    #[error("R is not positive definite (Cholesky failed or cond(R) > 1/ε)")]
    RNotPositiveDefinite,
    /// `Q` differs from `Qᵀ` by more than [`SYMMETRY_TOL`] (relative).
    #[error("Q is not symmetric: max|Q − Qᵀ| / max|Q| = {asymmetry:.3e}")]
    QNotSymmetric { asymmetry: f64 },
    /// The Hamiltonian has the eigenvalue `re + j·im` within `tolerance` of the imaginary
    /// axis: a mode on the axis is uncontrollable or unobservable (e.g. the quaternion's
    /// norm mode without the virtual input), so no stabilizing solution exists.
    #[error(
        "Hamiltonian eigenvalue {re:.3e} {im:+.6e}j is on (within {tolerance:.3e} of) the imaginary axis: \
         an imaginary-axis mode is uncontrollable or unobservable, no stabilizing solution exists"
    )]
    ImaginaryAxisEigenvalue { re: f64, im: f64, tolerance: f64 },
    /// The stable invariant subspace does not have dimension `N`.
    #[error("Hamiltonian has {found} stable eigenvalues, expected {expected}: not stabilizable/detectable")]
    StableSubspaceDimension { found: usize, expected: usize },
    /// `U11` is singular: the stable subspace is not the graph of any `S`, which happens when
    /// `(A, B)` is not stabilizable (an unstable mode has no input).
    #[error("U11 is singular (smallest LU pivot {min_pivot:.3e}): (A, B) is not stabilizable")]
    SingularU11 { min_pivot: f64 },
    /// The Hessenberg QR iteration did not converge.
    #[error("Schur iteration on the Hamiltonian did not converge (rows 0..={row} after {iterations} iterations)")]
    SchurNotConverged { row: usize, iterations: usize },
    /// A block swap while ordering the Schur form was rejected as unstable.
    #[error("reordering the Hamiltonian's Schur form failed at row {row}: eigenvalues too close to separate")]
    ReorderFailed { row: usize },
    /// The computed `S` does not satisfy the equation to [`RESIDUAL_TOL`].
    #[error("CARE residual {relative:.3e} (relative) exceeds {tolerance:.1e}: the problem is too ill-conditioned")]
    ResidualTooLarge { relative: f64, tolerance: f64 },
    /// `A − B K` has the eigenvalue `re + j·im` with `re` not safely negative.
    #[error("closed loop A − BK is not Hurwitz: eigenvalue {re:.3e} {im:+.6e}j")]
    ClosedLoopNotHurwitz { re: f64, im: f64 },
}

impl CareError {
    fn from_schur(e: SchurError) -> Self {
        match e {
            SchurError::NotConverged { row, iterations } => {
                Self::SchurNotConverged { row, iterations }
            }
            SchurError::SwapRejected { row } => Self::ReorderFailed { row },
        }
    }
}

/// The stabilizing solution `S` (N×N, symmetric) of `0 = AᵀS + SA − S B R⁻¹ Bᵀ S + Q`.
///
/// `A` is N×N, `B` N×M, `Q` N×N symmetric (usually ⪰ 0), `R` M×M symmetric positive
/// definite. `N2` must be `2·N` (the Hamiltonian's order; stable Rust cannot write `2 * N`
/// in a type) and is checked at compile time. Does not allocate.
pub fn solve_care<const N: usize, const M: usize, const N2: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
) -> Result<SMatrix<f64, N, N>, CareError> {
    lqr::<N, M, N2>(a, b, q, r).map(|(_, s)| s)
}

/// LQR gain and Riccati solution: `K = R⁻¹ Bᵀ S` (M×N) so that `u = −K x` minimizes
/// `∫ xᵀQx + uᵀRu dt` for `ẋ = Ax + Bu`, and `S` from [`solve_care`]. `A − B K` is
/// verified Hurwitz.
pub fn lqr<const N: usize, const M: usize, const N2: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
) -> Result<(SMatrix<f64, M, N>, SMatrix<f64, N, N>), CareError> {
    const { assert!(N2 == 2 * N, "the Hamiltonian order N2 must equal 2·N") };
    check_finite(a, "A")?;
    check_finite(b, "B")?;
    check_finite(q, "Q")?;
    check_finite(r, "R")?;
    let q = symmetrized(q).map_err(|asymmetry| CareError::QNotSymmetric { asymmetry })?;
    let r = symmetrized(r).map_err(|asymmetry| CareError::RNotSymmetric { asymmetry })?;

    let chol = Cholesky::new(r).ok_or(CareError::RNotPositiveDefinite)?;
    let l_diag = chol.l_dirty().diagonal();
    let (l_min, l_max) = (l_diag.min(), l_diag.max());
    if l_min * l_min <= M as f64 * EPS * l_max * l_max {
        return Err(CareError::RNotPositiveDefinite);
    }
    // G = WᵀW with W = L⁻¹Bᵀ (R = LLᵀ): symmetric positive semidefinite by construction.
    let w = chol
        .l_dirty()
        .solve_lower_triangular(&b.transpose())
        .ok_or(CareError::RNotPositiveDefinite)?;
    let g = w.tr_mul(&w);
    let g = (g + g.transpose()) * 0.5;

    let mut z = SMatrix::<f64, N2, N2>::zeros();
    z.fixed_view_mut::<N, N>(0, 0).copy_from(a);
    z.fixed_view_mut::<N, N>(0, N).copy_from(&(-g));
    z.fixed_view_mut::<N, N>(N, 0).copy_from(&(-q));
    z.fixed_view_mut::<N, N>(N, N).copy_from(&(-a.transpose()));

    let mut schur = RealSchur::new(&z).map_err(CareError::from_schur)?;
    check_spectrum::<N, N2>(&schur.eigenvalues(), IMAG_AXIS_TOL * z.norm())?;
    let stable = schur
        .reorder(|lambda| lambda.re < 0.0)
        .map_err(CareError::from_schur)?;
    if stable != N {
        return Err(CareError::StableSubspaceDimension {
            found: stable,
            expected: N,
        });
    }

    // S U11 = U21 with S symmetric is U11ᵀ S = U21ᵀ: one LU, no inverse.
    let u11t = schur.u.fixed_view::<N, N>(0, 0).transpose();
    let u21t = schur.u.fixed_view::<N, N>(N, 0).transpose();
    let (s, min_pivot) = lu_solve(u11t, u21t);
    // ‖U11‖₂ ≤ 1 (U is orthogonal), so an absolute pivot threshold is meaningful.
    if min_pivot.is_nan() || min_pivot <= N as f64 * EPS {
        return Err(CareError::SingularU11 { min_pivot });
    }
    let s = (s + s.transpose()) * 0.5;
    if !s.iter().all(|x| x.is_finite()) {
        return Err(CareError::SingularU11 { min_pivot });
    }

    let at_s = a.transpose() * s;
    let g_s = g * s;
    let s_g_s = s * g_s;
    let residual = at_s + at_s.transpose() - s_g_s + q;
    let scale = 2.0 * at_s.norm() + s_g_s.norm() + q.norm();
    let relative = if scale > 0.0 {
        residual.norm() / scale
    } else {
        residual.norm()
    };
    // NaN must fail too, hence the explicit test.
    if relative.is_nan() || relative > RESIDUAL_TOL {
        return Err(CareError::ResidualTooLarge {
            relative,
            tolerance: RESIDUAL_TOL,
        });
    }

    check_closed_loop(&(a - g_s), &s)?;
    // K = R⁻¹BᵀS = L⁻ᵀ(W S).
    let k = chol
        .l_dirty()
        .tr_solve_lower_triangular(&(w * s))
        .ok_or(CareError::RNotPositiveDefinite)?;
    Ok((k, s))
}

/// Solves `A X = B` by Gaussian elimination with partial pivoting; also returns the smallest
/// pivot magnitude (0 if `A` is exactly singular, in which case `X` is meaningless).
/// nalgebra's `LU` needs a concrete size, so it cannot be used with a generic `N`.
fn lu_solve<const N: usize>(
    mut a: SMatrix<f64, N, N>,
    mut b: SMatrix<f64, N, N>,
) -> (SMatrix<f64, N, N>, f64) {
    let mut min_pivot = f64::INFINITY;
    for k in 0..N {
        let (offset, _) = a.view_range(k.., k).iamax_full();
        let p = k + offset;
        a.swap_rows(k, p);
        b.swap_rows(k, p);
        let pivot = a[(k, k)];
        min_pivot = min_pivot.min(pivot.abs());
        if pivot == 0.0 {
            return (b, 0.0);
        }
        for i in k + 1..N {
            let f = a[(i, k)] / pivot;
            for j in k + 1..N {
                a[(i, j)] -= f * a[(k, j)];
            }
            for j in 0..N {
                b[(i, j)] -= f * b[(k, j)];
            }
        }
    }
    for k in (0..N).rev() {
        for j in 0..N {
            let mut x = b[(k, j)];
            for i in k + 1..N {
                x -= a[(k, i)] * b[(i, j)];
            }
            b[(k, j)] = x / a[(k, k)];
        }
    }
    (b, min_pivot)
}

fn check_finite<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    matrix: &'static str,
) -> Result<(), CareError> {
    if m.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(CareError::NonFinite { matrix })
    }
}

/// `(X + Xᵀ)/2`, or the relative asymmetry if it exceeds [`SYMMETRY_TOL`].
fn symmetrized<const K: usize>(x: &SMatrix<f64, K, K>) -> Result<SMatrix<f64, K, K>, f64> {
    let xt = x.transpose();
    let scale = x.amax();
    let asymmetry = if scale > 0.0 {
        (x - xt).amax() / scale
    } else {
        0.0
    };
    if asymmetry > SYMMETRY_TOL {
        return Err(asymmetry);
    }
    Ok((x + xt) * 0.5)
}

/// Refuses a Hamiltonian spectrum with an eigenvalue within `tolerance` of the imaginary
/// axis (reporting the nearest) or without exactly `N` stable eigenvalues.
fn check_spectrum<const N: usize, const N2: usize>(
    eigenvalues: &[Complex<f64>; N2],
    tolerance: f64,
) -> Result<(), CareError> {
    let nearest = eigenvalues
        .iter()
        .min_by(|x, y| x.re.abs().total_cmp(&y.re.abs()));
    if let Some(lambda) = nearest {
        if lambda.re.is_nan() || lambda.re.abs() <= tolerance {
            return Err(CareError::ImaginaryAxisEigenvalue {
                re: lambda.re,
                im: lambda.im,
                tolerance,
            });
        }
    }
    let stable = eigenvalues.iter().filter(|lambda| lambda.re < 0.0).count();
    if stable != N {
        return Err(CareError::StableSubspaceDimension {
            found: stable,
            expected: N,
        });
    }
    Ok(())
}

/// Requires every eigenvalue of the closed loop `A_cl = A − G S` to have
/// `Re λ < −√ε·‖A_cl‖_F`, so that an uncontrolled axis mode (a Jordan block at 0 rounds to
/// about `√ε·‖A‖`) cannot pass as stable. Tries the cheap Lyapunov certificate first and
/// computes eigenvalues only when it is inconclusive (e.g. `Q` singular or indefinite).
fn check_closed_loop<const N: usize>(
    a_cl: &SMatrix<f64, N, N>,
    s: &SMatrix<f64, N, N>,
) -> Result<(), CareError> {
    let margin = EPS.sqrt() * a_cl.norm();
    if lyapunov_certificate(a_cl, s, margin) {
        return Ok(());
    }
    let eigenvalues = schur::eigenvalues(a_cl).map_err(CareError::from_schur)?;
    let worst = eigenvalues.iter().max_by(|x, y| x.re.total_cmp(&y.re));
    match worst {
        Some(lambda) if lambda.re.is_nan() || lambda.re >= -margin => {
            Err(CareError::ClosedLoopNotHurwitz {
                re: lambda.re,
                im: lambda.im,
            })
        }
        _ => Ok(()),
    }
}

/// True if `S ≻ 0` and `W = −(A_clᵀS + S A_cl) ≻ 2·margin·‖S‖_F·I`, each with room for the
/// rounding of forming them. That proves `Re λ < −margin` for every eigenvalue of `A_cl`:
/// for `A_cl v = λ v`, `2 Re λ · vᴴSv = −vᴴWv`, so `Re λ ≤ −λmin(W) / (2 λmax(S))`.
fn lyapunov_certificate<const N: usize>(
    a_cl: &SMatrix<f64, N, N>,
    s: &SMatrix<f64, N, N>,
    margin: f64,
) -> bool {
    let eye = SMatrix::<f64, N, N>::identity();
    let rounding = 10.0 * N as f64 * EPS;
    let s_norm = s.norm();
    if Cholesky::new(s - eye * (rounding * s_norm)).is_none() {
        return false;
    }
    let at_s = a_cl.transpose() * s;
    let w = -(at_s + at_s.transpose());
    let shift = 2.0 * margin * s_norm + rounding * (w.norm() + 2.0 * a_cl.norm() * s_norm);
    Cholesky::new(w - eye * shift).is_some()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector, Matrix1, Matrix2, SMatrix, Vector2};

    /// Residual relative to the size of the terms, computed independently of the solver.
    fn relative_residual<const N: usize, const M: usize>(
        a: &SMatrix<f64, N, N>,
        b: &SMatrix<f64, N, M>,
        q: &SMatrix<f64, N, N>,
        r: &SMatrix<f64, M, M>,
        s: &SMatrix<f64, N, N>,
    ) -> f64 {
        let r_inv = r.try_inverse().unwrap();
        let sa = s * a;
        let sgs = s * b * r_inv * b.transpose() * s;
        let res = a.transpose() * s + sa - sgs + q;
        res.norm() / (2.0 * sa.norm() + sgs.norm() + q.norm())
    }

    /// Max real part of the eigenvalues, by nalgebra's (independent) eigenvalue solver.
    fn spectral_abscissa<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
        DMatrix::from_column_slice(N, N, m.as_slice())
            .complex_eigenvalues()
            .iter()
            .map(|l| l.re)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    fn assert_close<const R: usize, const C: usize>(
        got: &SMatrix<f64, R, C>,
        want: &SMatrix<f64, R, C>,
        rel: f64,
    ) {
        let err = (got - want).amax() / want.amax();
        assert!(
            err <= rel,
            "relative error {err:e} > {rel:e}\n got {got}\nwant {want}"
        );
    }

    /// Attitude model linearized at q = (1,0,0,0), ω = 0; x = [qw qx qy qz ωx ωy ωz].
    fn attitude_a() -> SMatrix<f64, 7, 7> {
        let mut a = SMatrix::<f64, 7, 7>::zeros();
        // q̇ = ½ q ⊗ (0, ω): ∂q̇_xyz/∂ω = ½ I at the identity quaternion.
        for axis in 0..3 {
            a[(1 + axis, 4 + axis)] = 0.5;
        }
        a
    }

    const INERTIA_KG_M2: [f64; 3] = [0.081, 0.081, 0.142];

    /// B = [0₄ₓ₃, q; I⁻¹, 0] with the virtual input along q (Lustosa et al.).
    fn attitude_b() -> SMatrix<f64, 7, 4> {
        let mut b = SMatrix::<f64, 7, 4>::zeros();
        for axis in 0..3 {
            b[(4 + axis, axis)] = 1.0 / INERTIA_KG_M2[axis];
        }
        b[(0, 3)] = 1.0;
        b
    }

    fn attitude_problem() -> (
        SMatrix<f64, 7, 7>,
        SMatrix<f64, 7, 4>,
        SMatrix<f64, 7, 7>,
        SMatrix<f64, 4, 4>,
    ) {
        (
            attitude_a(),
            attitude_b(),
            SMatrix::identity() * 100.0,
            SMatrix::identity() * 0.1,
        )
    }

    /// Solves AᵀP + PA + W = 0 through the N²×N² Kronecker system.
    fn lyapunov<const N: usize>(
        a: &SMatrix<f64, N, N>,
        w: &SMatrix<f64, N, N>,
    ) -> SMatrix<f64, N, N> {
        let at = DMatrix::from_fn(N, N, |i, j| a[(j, i)]);
        let eye = DMatrix::<f64>::identity(N, N);
        let op = eye.kronecker(&at) + at.kronecker(&eye);
        let rhs = -DVector::from_iterator(N * N, w.iter().copied());
        let p = op.lu().solve(&rhs).expect("Lyapunov operator singular");
        SMatrix::from_iterator(p.iter().copied())
    }

    /// Kleinman's Newton iteration from a stabilizing gain: an independent CARE solver.
    fn kleinman<const N: usize, const M: usize>(
        a: &SMatrix<f64, N, N>,
        b: &SMatrix<f64, N, M>,
        q: &SMatrix<f64, N, N>,
        r: &SMatrix<f64, M, M>,
        k0: SMatrix<f64, M, N>,
    ) -> SMatrix<f64, N, N> {
        let r_inv = r.try_inverse().unwrap();
        let mut k = k0;
        let mut p = SMatrix::<f64, N, N>::zeros();
        for _ in 0..60 {
            let ak = a - b * k;
            let next = lyapunov(&ak, &(q + k.transpose() * r * k));
            let next = (next + next.transpose()) * 0.5;
            let step = (next - p).amax();
            p = next;
            k = r_inv * b.transpose() * p;
            if step <= 1e-15 * p.amax() {
                break;
            }
        }
        p
    }

    /// Fixed-seed 64-bit LCG (Knuth's MMIX constants), uniform in [−1, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
        fn matrix<const R: usize, const C: usize>(&mut self) -> SMatrix<f64, R, C> {
            SMatrix::from_fn(|_, _| self.next())
        }
    }

    #[test]
    fn scalar_matches_closed_form() {
        // 2as − s²b²/r + q = 0 ⇒ s = r(a + √(a² + b²q/r))/b², for unstable and stable a.
        for (a, b, q, r) in [
            (1.0, 2.0, 3.0, 0.5),
            (-2.0, 0.5, 10.0, 4.0),
            (0.0, 1.0, 1.0, 1.0),
        ] {
            let s = solve_care::<1, 1, 2>(
                &Matrix1::new(a),
                &Matrix1::new(b),
                &Matrix1::new(q),
                &Matrix1::new(r),
            )
            .unwrap();
            let want = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!(
                (s[0] - want).abs() <= 1e-14 * want,
                "a={a}: s = {} want {want}",
                s[0]
            );
        }
    }

    #[test]
    fn double_integrator_matches_closed_form() {
        // ẋ1 = x2, ẋ2 = u: s12 = √(q1 r), s22 = √(r(q2 + 2 s12)), s11 = s12 s22 / r.
        let (q1, q2, r) = (4.0, 3.0, 0.25);
        let a = Matrix2::new(0.0, 1.0, 0.0, 0.0);
        let b = Vector2::new(0.0, 1.0);
        let (k, s) =
            lqr::<2, 1, 4>(&a, &b, &Matrix2::new(q1, 0.0, 0.0, q2), &Matrix1::new(r)).unwrap();
        let s12 = (q1 * r).sqrt();
        let s22 = (r * (q2 + 2.0 * s12)).sqrt();
        let s11 = s12 * s22 / r;
        assert_close(&s, &Matrix2::new(s11, s12, s12, s22), 1e-14);
        assert_close(&k, &SMatrix::<f64, 1, 2>::new(s12 / r, s22 / r), 1e-14);
    }

    #[test]
    fn carex_benchmarks_match_published_solutions() {
        // Benner, Laub & Mehrmann, "A collection of benchmark examples for the numerical
        // solution of algebraic Riccati equations I: continuous-time case" (CAREX), 1995.
        // Example 1: X = [2 1; 1 2].
        let s = solve_care::<2, 1, 4>(
            &Matrix2::new(0.0, 1.0, 0.0, 0.0),
            &Vector2::new(0.0, 1.0),
            &Matrix2::new(1.0, 0.0, 0.0, 2.0),
            &Matrix1::new(1.0),
        )
        .unwrap();
        assert_close(&s, &Matrix2::new(2.0, 1.0, 1.0, 2.0), 1e-14);

        // Example 2: X = (1 + √2)·Q.
        let q = Matrix2::new(9.0, 6.0, 6.0, 4.0);
        let s = solve_care::<2, 1, 4>(
            &Matrix2::new(4.0, 3.0, -4.5, -3.5),
            &Vector2::new(1.0, -1.0),
            &q,
            &Matrix1::new(1.0),
        )
        .unwrap();
        assert_close(&s, &(q * (1.0 + 2f64.sqrt())), 1e-13);

        // Example 11: A = [3−d 1; 4 2−d], G = 11ᵀ, Q = [4d−11 2d−5; 2d−5 2d−2] (indefinite),
        // X = [2 1; 1 1] for every d, with closed-loop poles −d ± j.
        let carex11 = |d: f64| {
            solve_care::<2, 1, 4>(
                &Matrix2::new(3.0 - d, 1.0, 4.0, 2.0 - d),
                &Vector2::new(1.0, 1.0),
                &Matrix2::new(4.0 * d - 11.0, 2.0 * d - 5.0, 2.0 * d - 5.0, 2.0 * d - 2.0),
                &Matrix1::new(1.0),
            )
        };
        assert_close(
            &carex11(1.0).unwrap(),
            &Matrix2::new(2.0, 1.0, 1.0, 1.0),
            1e-13,
        );
        // At d = 0 the poles sit on ±j: X exists but is not stabilizing, so it is refused.
        let err = carex11(0.0).unwrap_err();
        let CareError::ImaginaryAxisEigenvalue { im, .. } = err else {
            panic!("{err}")
        };
        assert!((im.abs() - 1.0).abs() < 1e-6, "{err}");

        // Example 12 (3×3) with d = 2: C = I − ⅔·11ᵀ is orthogonal and decouples the problem,
        // X = C·diag(d² + √(1 + d⁴), 2d² + √(d + 4d⁴), 3d² + d√(1 + 9d²))·C.
        let d: f64 = 2.0;
        let c = SMatrix::<f64, 3, 3>::identity() - SMatrix::<f64, 3, 3>::repeat(2.0 / 3.0);
        let a =
            c * SMatrix::<f64, 3, 3>::from_diagonal(&nalgebra::Vector3::new(1.0, 2.0, 3.0)) * c * d;
        let q =
            c * SMatrix::<f64, 3, 3>::from_diagonal(&nalgebra::Vector3::new(1.0 / d, 1.0, d)) * c;
        let q = (q + q.transpose()) * 0.5;
        let dd = d * d;
        let x_diag = nalgebra::Vector3::new(
            dd + (1.0 + dd * dd).sqrt(),
            2.0 * dd + (d + 4.0 * dd * dd).sqrt(),
            3.0 * dd + d * (1.0 + 9.0 * dd).sqrt(),
        );
        let want = c * SMatrix::<f64, 3, 3>::from_diagonal(&x_diag) * c;
        // G = I/d from B = I, R = d·I.
        let s = solve_care::<3, 3, 6>(&a, &SMatrix::identity(), &q, &(SMatrix::identity() * d))
            .unwrap();
        assert_close(&s, &want, 1e-13);
    }

    #[test]
    fn attitude_problem_is_solved_accurately() {
        let (a, b, q, r) = attitude_problem();
        let (k, s) = lqr::<7, 4, 14>(&a, &b, &q, &r).unwrap();

        let residual = relative_residual(&a, &b, &q, &r, &s);
        assert!(residual <= 1e-9, "relative residual {residual:e}");
        assert_eq!(s, s.transpose());
        let s_eigs = s.symmetric_eigenvalues();
        assert!(s_eigs.min() > 0.0, "S not positive definite: {s_eigs}");
        assert!(Cholesky::new(s).is_some());
        let abscissa = spectral_abscissa(&(a - b * k));
        assert!(abscissa < -0.1, "closed loop spectral abscissa {abscissa}");
        assert_close(&k, &(r.try_inverse().unwrap() * b.transpose() * s), 1e-14);

        // The qw channel decouples: q̇w = u_a with q = 100, r = 0.1 gives s = √(q r).
        assert!(
            (s[(0, 0)] - 10f64.sqrt()).abs() < 1e-12,
            "S[0,0] = {}",
            s[(0, 0)]
        );

        // Independent check: Newton–Kleinman from a stabilizing PD gain
        // τ = −I(kp·q_v + kd·ω), u_a = −qw.
        let mut k0 = SMatrix::<f64, 4, 7>::zeros();
        for axis in 0..3 {
            k0[(axis, 1 + axis)] = 4.0 * INERTIA_KG_M2[axis];
            k0[(axis, 4 + axis)] = 4.0 * INERTIA_KG_M2[axis];
        }
        k0[(3, 0)] = 1.0;
        assert!(spectral_abscissa(&(a - b * k0)) < 0.0);
        let newton = kleinman(&a, &b, &q, &r, k0);
        assert_close(&s, &newton, 1e-8);
    }

    /// Attitude model linearized at a general unit `q` (w,x,y,z) and body rate `ω`, rad/s:
    /// q̇ = ½ q ⊗ (0, ω) gives ∂q̇/∂q = ½[0 −ωᵀ; ω −[ω]×] and ∂q̇/∂ω = ½[−vᵀ; wI + [v]×];
    /// ω̇ = I⁻¹(τ − ω × Iω) gives ∂ω̇/∂ω = I⁻¹([Iω]× − [ω]× I). The virtual input is along q.
    fn attitude_at(q: [f64; 4], w: [f64; 3]) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 4>) {
        let cross = |v: [f64; 3]| {
            nalgebra::Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)
        };
        let inertia = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::from(INERTIA_KG_M2));
        let inertia_inv = inertia.try_inverse().unwrap();
        let mut a = SMatrix::<f64, 7, 7>::zeros();
        let mut b = SMatrix::<f64, 7, 4>::zeros();
        for i in 0..3 {
            a[(0, 1 + i)] = -0.5 * w[i];
            a[(1 + i, 0)] = 0.5 * w[i];
            a[(0, 4 + i)] = -0.5 * q[1 + i];
        }
        a.fixed_view_mut::<3, 3>(1, 1).copy_from(&(cross(w) * -0.5));
        a.fixed_view_mut::<3, 3>(1, 4)
            .copy_from(&((nalgebra::Matrix3::identity() * q[0] + cross([q[1], q[2], q[3]])) * 0.5));
        let iw = inertia * nalgebra::Vector3::from(w);
        a.fixed_view_mut::<3, 3>(4, 4)
            .copy_from(&(inertia_inv * (cross([iw[0], iw[1], iw[2]]) - cross(w) * inertia)));
        b.fixed_view_mut::<3, 3>(4, 0).copy_from(&inertia_inv);
        for i in 0..4 {
            b[(i, 3)] = q[i];
        }
        (a, b)
    }

    #[test]
    fn attitude_model_solves_across_linearization_points() {
        // The flight controller re-solves at the current attitude error and rate every tick.
        let (a0, b0) = attitude_at([1.0, 0.0, 0.0, 0.0], [0.0; 3]);
        assert_eq!((a0, b0), (attitude_a(), attitude_b()));
        let (_, _, q, r) = attitude_problem();
        let mut rng = Lcg(42);
        for case in 0..200 {
            let raw = [rng.next(), rng.next(), rng.next(), rng.next()];
            let norm = raw.iter().map(|x| x * x).sum::<f64>().sqrt();
            let quat = raw.map(|x| x / norm);
            // Up to ±5 rad/s on each axis, well past what the vehicle flies.
            let rate = [5.0 * rng.next(), 5.0 * rng.next(), 5.0 * rng.next()];
            let (a, b) = attitude_at(quat, rate);
            let (k, s) = lqr::<7, 4, 14>(&a, &b, &q, &r)
                .unwrap_or_else(|e| panic!("case {case} q={quat:?} ω={rate:?}: {e}"));
            let residual = relative_residual(&a, &b, &q, &r, &s);
            assert!(
                residual <= 1e-9,
                "case {case}: relative residual {residual:e}"
            );
            assert!(
                spectral_abscissa(&(a - b * k)) < 0.0,
                "case {case}: closed loop not Hurwitz"
            );
        }
    }

    #[test]
    fn oscillator_with_complex_hamiltonian_eigenvalues() {
        // A = [0 1; −w² −c], B = e2, Q = I, R = 1: closed-loop poles are complex, so the
        // Hamiltonian's Schur form has 2×2 blocks that the reordering must swap.
        let (w2, c) = (4.0, 0.1);
        let a = Matrix2::new(0.0, 1.0, -w2, -c);
        let b = Vector2::new(0.0, 1.0);
        let q = Matrix2::identity();
        let r = Matrix1::new(1.0);
        let s = solve_care::<2, 1, 4>(&a, &b, &q, &r).unwrap();

        let mut z = SMatrix::<f64, 4, 4>::zeros();
        z.fixed_view_mut::<2, 2>(0, 0).copy_from(&a);
        z.fixed_view_mut::<2, 2>(0, 2)
            .copy_from(&-(b * b.transpose()));
        z.fixed_view_mut::<2, 2>(2, 0).copy_from(&-q);
        z.fixed_view_mut::<2, 2>(2, 2).copy_from(&-a.transpose());
        assert!(RealSchur::new(&z)
            .unwrap()
            .eigenvalues()
            .iter()
            .all(|l| l.im != 0.0));

        // Closed form from the three scalar equations (q1 = q2 = r = 1).
        let s12 = -w2 + (w2 * w2 + 1.0).sqrt();
        let s22 = -c + (c * c + 2.0 * s12 + 1.0).sqrt();
        let s11 = c * s12 + w2 * s22 + s12 * s22;
        assert_close(&s, &Matrix2::new(s11, s12, s12, s22), 1e-13);
        assert!(relative_residual(&a, &b, &q, &r, &s) <= 1e-14);
        assert!(spectral_abscissa(&(a - b * b.transpose() * s)) < 0.0);
    }

    #[test]
    fn random_six_state_systems() {
        let mut with_complex_pairs = 0;
        for seed in 1..=40u64 {
            let mut rng = Lcg(seed);
            // Entries in [−1.5, 1.5): a mix of stable and unstable, real and complex modes.
            let a: SMatrix<f64, 6, 6> = rng.matrix() * 1.5;
            let b: SMatrix<f64, 6, 2> = rng.matrix();
            let c: SMatrix<f64, 3, 6> = rng.matrix();
            let q = c.transpose() * c + SMatrix::<f64, 6, 6>::identity() * 0.1;
            let d: SMatrix<f64, 2, 2> = rng.matrix();
            let r = d.transpose() * d + SMatrix::<f64, 2, 2>::identity() * 0.5;
            let (k, s) =
                lqr::<6, 2, 12>(&a, &b, &q, &r).unwrap_or_else(|e| panic!("seed {seed}: {e}"));

            let residual = relative_residual(&a, &b, &q, &r, &s);
            assert!(
                residual <= 1e-9,
                "seed {seed}: relative residual {residual:e}"
            );
            assert!(
                spectral_abscissa(&(a - b * k)) < 0.0,
                "seed {seed}: closed loop not Hurwitz"
            );
            assert!(
                s.symmetric_eigenvalues().min() > 0.0,
                "seed {seed}: S not positive definite"
            );

            let g = b * r.try_inverse().unwrap() * b.transpose();
            let mut z = SMatrix::<f64, 12, 12>::zeros();
            z.fixed_view_mut::<6, 6>(0, 0).copy_from(&a);
            z.fixed_view_mut::<6, 6>(0, 6).copy_from(&-g);
            z.fixed_view_mut::<6, 6>(6, 0).copy_from(&-q);
            z.fixed_view_mut::<6, 6>(6, 6).copy_from(&-a.transpose());
            if RealSchur::new(&z)
                .unwrap()
                .eigenvalues()
                .iter()
                .any(|l| l.im != 0.0)
            {
                with_complex_pairs += 1;
            }
        }
        assert!(
            with_complex_pairs >= 20,
            "only {with_complex_pairs} seeds exercised 2×2 swaps"
        );
    }

    #[test]
    fn refuses_quaternion_model_without_virtual_input() {
        // B = [0₄ₓ₃; I⁻¹]: nothing moves qw, a zero mode that Q weights, so the Hamiltonian
        // has a double eigenvalue at 0 and no stabilizing solution exists.
        let a = attitude_a();
        let b = attitude_b().fixed_view::<7, 3>(0, 0).into_owned();
        let err = solve_care::<7, 3, 14>(
            &a,
            &b,
            &(SMatrix::identity() * 100.0),
            &(SMatrix::identity() * 0.1),
        )
        .unwrap_err();
        match err {
            CareError::ImaginaryAxisEigenvalue { re, im, tolerance } => {
                assert!(re.abs() <= tolerance && im.abs() <= tolerance, "{err}");
            }
            other => panic!("expected an imaginary-axis refusal, got {other}"),
        }
    }

    #[test]
    fn refuses_undamped_oscillator_without_input() {
        // Eigenvalues ±j with B = 0: the Hamiltonian has ±j (twice each).
        let a = Matrix2::new(0.0, 1.0, -1.0, 0.0);
        let err = solve_care::<2, 1, 4>(
            &a,
            &Vector2::zeros(),
            &Matrix2::identity(),
            &Matrix1::new(1.0),
        )
        .unwrap_err();
        let CareError::ImaginaryAxisEigenvalue { re, im, tolerance } = err else {
            panic!("expected an imaginary-axis refusal, got {err}");
        };
        assert!(re.abs() <= tolerance);
        assert!((im.abs() - 1.0).abs() < 1e-6, "im = {im}");
        assert!(err.to_string().contains("imaginary axis"), "{err}");
    }

    #[test]
    fn refuses_uncontrollable_unstable_mode() {
        // ẋ1 = x1 has no input: the stable subspace has no component along x1, U11 singular.
        let err = solve_care::<2, 1, 4>(
            &Matrix2::new(1.0, 0.0, 0.0, -1.0),
            &Vector2::new(0.0, 1.0),
            &Matrix2::identity(),
            &Matrix1::new(1.0),
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                CareError::SingularU11 { .. }
                    | CareError::ResidualTooLarge { .. }
                    | CareError::ClosedLoopNotHurwitz { .. }
            ),
            "{err}"
        );
    }

    #[test]
    fn closed_loop_check_refuses_marginal_and_unstable_loops() {
        let s = Matrix2::identity();
        // Stable: the Lyapunov certificate alone passes it.
        let stable = Matrix2::new(-1.0, 2.0, -2.0, -1.0);
        assert!(lyapunov_certificate(&stable, &s, 1e-8));
        assert_eq!(check_closed_loop(&stable, &s), Ok(()));
        // Stable but far from normal: the certificate with S = I fails, eigenvalues pass it.
        let skewed = Matrix2::new(-0.1, 10.0, 0.0, -0.2);
        assert!(!lyapunov_certificate(&skewed, &s, 1e-8));
        assert_eq!(check_closed_loop(&skewed, &s), Ok(()));
        // A double integrator left uncontrolled, an undamped pair, and an unstable pole.
        for a_cl in [
            Matrix2::new(0.0, 1.0, 0.0, 0.0),
            Matrix2::new(0.0, 1.0, -1.0, 0.0),
            Matrix2::new(0.5, 0.0, 0.0, -1.0),
        ] {
            let err = check_closed_loop(&a_cl, &s).unwrap_err();
            assert!(
                matches!(err, CareError::ClosedLoopNotHurwitz { re, .. } if re >= -1e-7),
                "{err}"
            );
            assert!(err.to_string().contains("not Hurwitz"));
        }
    }

    #[test]
    fn refuses_bad_weights_and_non_finite_input() {
        let (a, b, q, r) = attitude_problem();
        let indefinite =
            SMatrix::<f64, 4, 4>::from_diagonal(&nalgebra::Vector4::new(0.1, 0.1, -0.1, 0.1));
        assert_eq!(
            lqr::<7, 4, 14>(&a, &b, &q, &indefinite).unwrap_err(),
            CareError::RNotPositiveDefinite
        );
        assert_eq!(
            lqr::<7, 4, 14>(&a, &b, &q, &SMatrix::zeros()).unwrap_err(),
            CareError::RNotPositiveDefinite
        );
        let mut asymmetric = r;
        asymmetric[(0, 1)] = 0.05;
        assert!(matches!(
            lqr::<7, 4, 14>(&a, &b, &q, &asymmetric),
            Err(CareError::RNotSymmetric { .. })
        ));
        let mut q_asym = q;
        q_asym[(2, 5)] = 1.0;
        assert!(matches!(
            lqr::<7, 4, 14>(&a, &b, &q_asym, &r),
            Err(CareError::QNotSymmetric { .. })
        ));

        let mut a_nan = a;
        a_nan[(3, 2)] = f64::NAN;
        assert_eq!(
            lqr::<7, 4, 14>(&a_nan, &b, &q, &r).unwrap_err(),
            CareError::NonFinite { matrix: "A" }
        );
        let mut b_inf = b;
        b_inf[(6, 2)] = f64::INFINITY;
        assert_eq!(
            lqr::<7, 4, 14>(&a, &b_inf, &q, &r).unwrap_err(),
            CareError::NonFinite { matrix: "B" }
        );
        let mut q_nan = q;
        q_nan[(0, 0)] = f64::NAN;
        assert_eq!(
            lqr::<7, 4, 14>(&a, &b, &q_nan, &r).unwrap_err(),
            CareError::NonFinite { matrix: "Q" }
        );
    }
}
