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
//! 4. verify: residual small relative to the problem's scale and `A − G S` Hurwitz.
//!
//! Before step 1, `Q` and `G` are scaled by a common factor `c` and `1/c` so that
//! `‖cQ‖_F = ‖G/c‖_F`: the solution scales by `c` and the gain not at all, but the
//! Hamiltonian is balanced, so a Q weighted by 1e4 or an R with cond(R) = 1e6 no longer
//! drowns the small blocks in rounding. Where the residual of step 3 is marginal,
//! Newton steps on the Riccati equation (each a Lyapunov solve by Bartels–Stewart on the
//! closed loop's real Schur form) refine `S` before it is judged.
//!
//! Problems with no stabilizing solution (a Hamiltonian eigenvalue on the imaginary axis,
//! i.e. a mode on the axis that is uncontrollable or unobservable; or an unstable mode that
//! is uncontrollable) are refused with a [`CareError`] instead of returning a wrong `S`.
//! Everything is fixed-size and on the stack, so it can run in the control loop.

use nalgebra::{Cholesky, Complex, Const, SMatrix};

use super::schur::{self, RealSchur, SchurError};

/// Hamiltonian eigenvalues with `|Re λ| ≤ IMAG_AXIS_TOL·|λ| + ZERO_FLOOR·ε·‖Z‖_F` (of the
/// balanced Hamiltonian) are on the imaginary axis: a simple eigenvalue is computed to
/// about ε relative to its size, so this refuses near-axis modes without refusing a slow,
/// stable mode of a heavily weighted problem. A defective (Jordan) axis eigenvalue can
/// split by up to `√ε·‖Z‖` = IMAG_AXIS_TOL/10·‖Z‖ and pass this test; the solve then fails
/// its residual or closed-loop check and is reported against that eigenvalue.
pub const IMAG_AXIS_TOL: f64 = 1.5e-7;

/// Floor of the axis test near `λ = 0`, in units of `ε·‖Z‖_F`.
const ZERO_FLOOR: f64 = 100.0;

/// Relative residuals above this (marginal: within three orders of [`RESIDUAL_TOL`]) are
/// refined by Newton steps before they are judged. The attitude problem solves to ~1e-13,
/// so a lower threshold would refine every tick (6.6 µs → 14 µs per solve, measured).
pub const REFINE_TOL: f64 = 1e-11;

/// Newton steps tried at most when refining.
const REFINE_STEPS: usize = 4;

/// Largest accepted `‖AᵀS + SA − SGS + Q‖_F / (‖Q‖_F + 2‖A‖_F‖S‖_F + ‖S‖_F²‖G‖_F)`
/// ([`problem_residual`]): the residual against the size the problem gives its terms (the
/// norm products bound the rounding of forming them), so a large, near-uncontrollable `S`
/// is judged by its own scale and not refused by the cancellation inside `SGS`.
pub const RESIDUAL_TOL: f64 = 1e-8;

/// A `U11` whose smallest LU pivot (‖U11‖₂ ≤ 1) is at most this is not a graph to working
/// precision: `S`'s error grows as ε/pivot (5e-6 here, measured on `refusals`' family).
const SINGULAR_PIVOT: f64 = 1e-10;

/// Between [`SINGULAR_PIVOT`] and this (√ε) a failed residual or closed-loop check is the
/// missing graph, not accuracy, and is named so.
const GRAPH_PIVOT_TOL: f64 = 1.5e-8;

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
        "no stabilizing solution exists: Hamiltonian eigenvalue {re:.3e} {im:+.6e}j is on (within {tolerance:.3e} of) \
         the imaginary axis, an imaginary-axis mode is uncontrollable or unobservable"
    )]
    ImaginaryAxisEigenvalue { re: f64, im: f64, tolerance: f64 },
    /// The stable invariant subspace does not have dimension `N`.
    #[error("no stabilizing solution exists: Hamiltonian has {found} stable eigenvalues, expected {expected}")]
    StableSubspaceDimension { found: usize, expected: usize },
    /// `U11` is singular to working precision: the stable subspace is not the graph of any
    /// `S`, which happens when `(A, B)` is not stabilizable (an unstable mode has no input).
    #[error("no stabilizing solution exists: U11 is singular (smallest LU pivot {min_pivot:.3e}), the stable subspace is not a graph: (A, B) is not stabilizable to working precision")]
    SingularU11 { min_pivot: f64 },
    /// The Hessenberg QR iteration did not converge.
    #[error("ill-conditioned: Schur iteration did not converge (rows 0..={row} after {iterations} iterations)")]
    SchurNotConverged { row: usize, iterations: usize },
    /// A block swap while ordering the Schur form was rejected as unstable.
    #[error("ill-conditioned: reordering the Hamiltonian's Schur form failed at row {row}, eigenvalues too close to separate")]
    ReorderFailed { row: usize },
    /// The computed `S` does not satisfy the equation to [`RESIDUAL_TOL`].
    #[error("ill-conditioned: CARE residual {relative:.3e} (relative) exceeds {tolerance:.1e} after refinement")]
    ResidualTooLarge { relative: f64, tolerance: f64 },
    /// `A − B K` has the eigenvalue `re + j·im` with `re` not safely negative.
    #[error("no stabilizing solution exists: closed loop A − BK is not Hurwitz, eigenvalue {re:.3e} {im:+.6e}j")]
    ClosedLoopNotHurwitz { re: f64, im: f64 },
}

impl CareError {
    /// True when the problem was refused for want of accuracy (it may have a stabilizing
    /// solution that double precision cannot deliver), false when it has none.
    pub fn is_ill_conditioned(&self) -> bool {
        matches!(
            self,
            Self::SchurNotConverged { .. }
                | Self::ReorderFailed { .. }
                | Self::ResidualTooLarge { .. }
        )
    }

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
    let (q, chol) = checked_inputs(a, b, q, r, None)?;
    let l_diag = chol.l_dirty().diagonal();
    let (l_min, l_max) = (l_diag.min(), l_diag.max());
    if l_min * l_min <= M as f64 * EPS * l_max * l_max {
        return Err(CareError::RNotPositiveDefinite);
    }
    let (w, g) = input_gram(&chol, b)?;
    // Common scaling: Q → cQ, R → cR leaves K unchanged and makes S → cS; balances Z.
    let (g_norm, q_norm) = (g.norm(), q.norm());
    let c = if g_norm > 0.0 && q_norm > 0.0 {
        (g_norm / q_norm).sqrt()
    } else {
        1.0
    };
    let (gs, qs) = (g / c, q * c);

    let mut z = SMatrix::<f64, N2, N2>::zeros();
    z.fixed_view_mut::<N, N>(0, 0).copy_from(a);
    z.fixed_view_mut::<N, N>(0, N).copy_from(&(-gs));
    z.fixed_view_mut::<N, N>(N, 0).copy_from(&(-qs));
    z.fixed_view_mut::<N, N>(N, N).copy_from(&(-a.transpose()));

    let mut schur = RealSchur::new(&z).map_err(CareError::from_schur)?;
    let eigenvalues = schur.eigenvalues();
    let z_norm = z.norm();
    check_spectrum::<N, N2>(&eigenvalues, z_norm)?;
    let s = stabilizing_solution::<N, N2>(a, &gs, &qs, &mut schur)
        .map_err(|e| blame_axis::<N2>(e, &eigenvalues, z_norm))?;
    // Undo the scaling: S of the scaled problem is c·S.
    let s = s / c;
    Ok((gain(&chol, &w, &s)?, s))
}

/// Relative residual a warm-started solve must reach to be accepted ([`lqr_warm`]); the
/// exact solve reaches ~1e-13 on the attitude problem, and [`REFINE_TOL`] is its own target.
pub const WARM_TOL: f64 = REFINE_TOL;

/// LQR gain and Riccati solution by Newton–Kleinman steps from a nearby solution `s0`
/// (e.g. the previous tick's, for a slightly moved linearization point): each step is one
/// Lyapunov solve on the N×N closed loop `A − G S` instead of the 2N×2N Hamiltonian's
/// ordered Schur form. Takes at most `max_steps` steps and returns how many it took.
///
/// Accepted only with a relative residual ≤ [`WARM_TOL`] and a closed loop verified
/// Hurwitz exactly as [`lqr`] verifies it; otherwise an error, and the caller re-solves
/// with [`lqr`]. Newton–Kleinman converges (quadratically) from any stabilizing `s0`, so a
/// refusal means `s0` was too far away, not that the problem has no solution. Does not
/// allocate.
///
/// Not used by the attitude tick: each step factors the 7×7 closed loop afresh, and the
/// three steps a move of two reuse radii needs cost about as much as the exact solve
/// (bench `care/attitude_warm` against `care/attitude_tilted`).
pub fn lqr_warm<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    s0: &SMatrix<f64, N, N>,
    max_steps: usize,
) -> Result<(SMatrix<f64, M, N>, SMatrix<f64, N, N>, usize), CareError> {
    let (q, chol) = checked_inputs(a, b, q, r, Some(s0))?;
    let (w, g) = input_gram(&chol, b)?;
    let mut s = *s0;
    let (mut residual, mut relative) = riccati_residual(a, &g, &q, &s);
    let mut steps = 0;
    while relative > WARM_TOL && steps < max_steps {
        steps += 1;
        let x = lyapunov_solve(&(a - g * s), &(-residual)).ok_or(CareError::ResidualTooLarge {
            relative,
            tolerance: WARM_TOL,
        })?;
        s += (x + x.transpose()) * 0.5;
        (residual, relative) = riccati_residual(a, &g, &q, &s);
    }
    if relative.is_nan() || relative > WARM_TOL {
        return Err(CareError::ResidualTooLarge {
            relative,
            tolerance: WARM_TOL,
        });
    }
    check_closed_loop(&(a - g * s), &s)?;
    Ok((gain(&chol, &w, &s)?, s, steps))
}

/// Checks a problem's inputs, in this order: A, B, Q, R (and a warm start's S0) finite,
/// Q and R symmetric; returns the symmetrized Q and R = LLᵀ.
fn checked_inputs<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    s0: Option<&SMatrix<f64, N, N>>,
) -> Result<(SMatrix<f64, N, N>, Cholesky<f64, Const<M>>), CareError> {
    check_finite(a, "A")?;
    check_finite(b, "B")?;
    check_finite(q, "Q")?;
    check_finite(r, "R")?;
    if let Some(s0) = s0 {
        check_finite(s0, "S0")?;
    }
    let q = symmetrized(q).map_err(|asymmetry| CareError::QNotSymmetric { asymmetry })?;
    let r = symmetrized(r).map_err(|asymmetry| CareError::RNotSymmetric { asymmetry })?;
    let chol = Cholesky::new(r).ok_or(CareError::RNotPositiveDefinite)?;
    Ok((q, chol))
}

/// W = L⁻¹Bᵀ (R = LLᵀ) and G = WᵀW: symmetric positive semidefinite by construction.
fn input_gram<const N: usize, const M: usize>(
    chol: &Cholesky<f64, Const<M>>,
    b: &SMatrix<f64, N, M>,
) -> Result<(SMatrix<f64, M, N>, SMatrix<f64, N, N>), CareError> {
    let w = chol
        .l_dirty()
        .solve_lower_triangular(&b.transpose())
        .ok_or(CareError::RNotPositiveDefinite)?;
    let g = w.tr_mul(&w);
    Ok((w, (g + g.transpose()) * 0.5))
}

/// K = R⁻¹BᵀS = L⁻ᵀ(W S).
fn gain<const N: usize, const M: usize>(
    chol: &Cholesky<f64, Const<M>>,
    w: &SMatrix<f64, M, N>,
    s: &SMatrix<f64, N, N>,
) -> Result<SMatrix<f64, M, N>, CareError> {
    chol.l_dirty()
        .tr_solve_lower_triangular(&(w * s))
        .ok_or(CareError::RNotPositiveDefinite)
}

/// An accuracy failure (residual, reordering) of a Hamiltonian that has an eigenvalue
/// within `IMAG_AXIS_TOL·‖Z‖_F` of the axis is blamed on that eigenvalue: a defective axis
/// eigenvalue splits by up to `√ε·‖Z‖` whatever its size, so the relative test of
/// [`check_spectrum`] lets it through and only the failed solve shows it was one.
fn blame_axis<const N2: usize>(
    e: CareError,
    eigenvalues: &[Complex<f64>; N2],
    z_norm: f64,
) -> CareError {
    // Every failure after the spectrum test, accuracy or graph, is blamed on an axis mode.
    let after_spectrum = e.is_ill_conditioned()
        || matches!(
            e,
            CareError::SingularU11 { .. } | CareError::ClosedLoopNotHurwitz { .. }
        );
    if !after_spectrum {
        return e;
    }
    let tolerance = IMAG_AXIS_TOL * z_norm;
    match eigenvalues
        .iter()
        .min_by(|x, y| x.re.abs().total_cmp(&y.re.abs()))
    {
        Some(l) if l.re.abs() <= tolerance => CareError::ImaginaryAxisEigenvalue {
            re: l.re,
            im: l.im,
            tolerance,
        },
        _ => e,
    }
}

/// Steps 2–4 on the balanced problem: reorder, `S = U21 U11⁻¹`, refine, verify.
fn stabilizing_solution<const N: usize, const N2: usize>(
    a: &SMatrix<f64, N, N>,
    gs: &SMatrix<f64, N, N>,
    qs: &SMatrix<f64, N, N>,
    schur: &mut RealSchur<N2>,
) -> Result<SMatrix<f64, N, N>, CareError> {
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
    if min_pivot.is_nan() || min_pivot <= SINGULAR_PIVOT {
        return Err(CareError::SingularU11 { min_pivot });
    }
    let mut s = (s + s.transpose()) * 0.5;
    if !s.iter().all(|x| x.is_finite()) {
        return Err(CareError::SingularU11 { min_pivot });
    }

    let (mut residual, mut relative) = riccati_residual(a, gs, qs, &s);
    let mut steps = 0;
    while relative > REFINE_TOL && steps < REFINE_STEPS {
        steps += 1;
        // Newton: (A − GS)ᵀX + X(A − GS) = −R(S), then S + X.
        let Some(x) = lyapunov_solve(&(a - gs * s), &(-residual)) else {
            break;
        };
        let next = s + (x + x.transpose()) * 0.5;
        let (next_res, next_rel) = riccati_residual(a, gs, qs, &next);
        // Stop when a step no longer helps (NaN included).
        if next_rel.is_nan() || next_rel >= relative {
            break;
        }
        (s, residual, relative) = (next, next_res, next_rel);
    }
    let g_s = gs * s;
    // NaN must fail too, hence the explicit test.
    let relative = problem_residual(a, gs, qs, &s, &residual);
    let checked = if relative.is_nan() || relative > RESIDUAL_TOL {
        Err(CareError::ResidualTooLarge {
            relative,
            tolerance: RESIDUAL_TOL,
        })
    } else {
        check_closed_loop(&(a - g_s), &s)
    };
    match checked {
        // A failed check on a numerically singular U11 is the missing graph, not accuracy.
        Err(_) if min_pivot <= GRAPH_PIVOT_TOL => Err(CareError::SingularU11 { min_pivot }),
        Err(e) => Err(e),
        Ok(()) => Ok(s),
    }
}

/// `R(S) = AᵀS + SA − SGS + Q` and `‖R‖_F / (2‖AᵀS‖_F + ‖SGS‖_F + ‖Q‖_F)`, the target of
/// the Newton refinement (the computed terms' size, so it refines to full accuracy).
fn riccati_residual<const N: usize>(
    a: &SMatrix<f64, N, N>,
    g: &SMatrix<f64, N, N>,
    q: &SMatrix<f64, N, N>,
    s: &SMatrix<f64, N, N>,
) -> (SMatrix<f64, N, N>, f64) {
    let at_s = a.transpose() * s;
    let s_g_s = s * g * s;
    let residual = at_s + at_s.transpose() - s_g_s + q;
    let scale = 2.0 * at_s.norm() + s_g_s.norm() + q.norm();
    let norm = residual.norm();
    (residual, if scale > 0.0 { norm / scale } else { norm })
}

/// `‖R(S)‖_F / (‖Q‖_F + 2‖A‖_F‖S‖_F + ‖S‖_F²‖G‖_F)`, judged against [`RESIDUAL_TOL`].
fn problem_residual<const N: usize>(
    a: &SMatrix<f64, N, N>,
    g: &SMatrix<f64, N, N>,
    q: &SMatrix<f64, N, N>,
    s: &SMatrix<f64, N, N>,
    residual: &SMatrix<f64, N, N>,
) -> f64 {
    let s_norm = s.norm();
    let scale = q.norm() + 2.0 * a.norm() * s_norm + s_norm * s_norm * g.norm();
    let norm = residual.norm();
    if scale > 0.0 {
        norm / scale
    } else {
        norm
    }
}

/// Solves `FᵀX + XF = C` (Bartels–Stewart): `F = U T Uᵀ` in real Schur form, then the
/// quasi-triangular `TᵀY + YT = UᵀCU` block by block, `X = U Y Uᵀ`. `None` if the Schur
/// iteration fails or `F` has eigenvalues `λᵢ + λⱼ ≈ 0` (never for a Hurwitz `F`).
fn lyapunov_solve<const N: usize>(
    f: &SMatrix<f64, N, N>,
    c: &SMatrix<f64, N, N>,
) -> Option<SMatrix<f64, N, N>> {
    let schur = RealSchur::new(f).ok()?;
    let t = &schur.t;
    let ct = schur.u.transpose() * c * schur.u;
    let mut y = SMatrix::<f64, N, N>::zeros();
    let mut i = 0;
    while i < N {
        let p = schur.block_size(i);
        let mut j = 0;
        while j < N {
            let q = schur.block_size(j);
            // T_iiᵀ Y_ij + Y_ij T_jj = C_ij − Σ_{k<i} T_kiᵀ Y_kj − Σ_{l<j} Y_il T_lj.
            let mut rhs = [0.0; 4];
            for (cj, jj) in (j..j + q).enumerate() {
                for (ci, ii) in (i..i + p).enumerate() {
                    let mut v = ct[(ii, jj)];
                    for k in 0..i {
                        v -= t[(k, ii)] * y[(k, jj)];
                    }
                    for l in 0..j {
                        v -= y[(ii, l)] * t[(l, jj)];
                    }
                    rhs[ci + p * cj] = v;
                }
            }
            // The pq×pq system (I_q ⊗ T_iiᵀ + T_jjᵀ ⊗ I_p) vec(Y_ij) = vec(rhs).
            let n = p * q;
            let mut m = [[0.0; 4]; 4];
            for cj in 0..q {
                for ci in 0..p {
                    let row = ci + p * cj;
                    for ck in 0..p {
                        m[row][ck + p * cj] += t[(i + ck, i + ci)];
                    }
                    for cl in 0..q {
                        m[row][ci + p * cl] += t[(j + cl, j + cj)];
                    }
                }
            }
            let sol = small_solve(&mut m, &mut rhs, n)?;
            for cj in 0..q {
                for ci in 0..p {
                    y[(i + ci, j + cj)] = sol[ci + p * cj];
                }
            }
            j += q;
        }
        i += p;
    }
    let x = schur.u * y * schur.u.transpose();
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Gaussian elimination with partial pivoting on the leading `n ≤ 4` rows of `m`.
// Row k and row i are read and written together: indices say it plainest.
#[allow(clippy::needless_range_loop)]
fn small_solve(m: &mut [[f64; 4]; 4], b: &mut [f64; 4], n: usize) -> Option<[f64; 4]> {
    let scale = m.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs()));
    for k in 0..n {
        let p = (k..n).max_by(|&x, &y| m[x][k].abs().total_cmp(&m[y][k].abs()))?;
        m.swap(k, p);
        b.swap(k, p);
        if m[k][k].abs() <= EPS * scale || m[k][k].is_nan() {
            return None;
        }
        for i in k + 1..n {
            let f = m[i][k] / m[k][k];
            for j in k..n {
                m[i][j] -= f * m[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0.0; 4];
    for k in (0..n).rev() {
        let mut v = b[k];
        for j in k + 1..n {
            v -= m[k][j] * x[j];
        }
        x[k] = v / m[k][k];
    }
    Some(x)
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

/// Refuses a Hamiltonian spectrum with an eigenvalue on the imaginary axis (within
/// [`IMAG_AXIS_TOL`] relative to its own magnitude, or to `‖Z‖_F` near the origin) or
/// without exactly `N` stable eigenvalues.
fn check_spectrum<const N: usize, const N2: usize>(
    eigenvalues: &[Complex<f64>; N2],
    z_norm: f64,
) -> Result<(), CareError> {
    let tolerance = |l: &Complex<f64>| IMAG_AXIS_TOL * l.norm() + ZERO_FLOOR * EPS * z_norm;
    // The eigenvalue nearest the axis relative to its tolerance.
    let nearest = eigenvalues
        .iter()
        .min_by(|x, y| (x.re.abs() / tolerance(x)).total_cmp(&(y.re.abs() / tolerance(y))));
    if let Some(lambda) = nearest {
        let tol = tolerance(lambda);
        if lambda.re.is_nan() || lambda.re.abs() <= tol {
            return Err(CareError::ImaginaryAxisEigenvalue {
                re: lambda.re,
                im: lambda.im,
                tolerance: tol,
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
    use crate::control::test_support::{kleinman, Lcg};
    use nalgebra::{DMatrix, Matrix1, Matrix2, SMatrix, Vector2};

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

    /// Asserts `(k, s)` solves the problem: relative residual ≤ 1e-9, A − BK Hurwitz.
    fn assert_solves<const N: usize, const M: usize>(
        a: &SMatrix<f64, N, N>,
        b: &SMatrix<f64, N, M>,
        q: &SMatrix<f64, N, N>,
        r: &SMatrix<f64, M, M>,
        k: &SMatrix<f64, M, N>,
        s: &SMatrix<f64, N, N>,
        what: &str,
    ) {
        let residual = relative_residual(a, b, q, r, s);
        assert!(residual <= 1e-9, "{what}: relative residual {residual:e}");
        assert!(
            spectral_abscissa(&(a - b * k)) < 0.0,
            "{what}: closed loop not Hurwitz"
        );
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
            assert_solves(&a, &b, &q, &r, &k, &s, &format!("case {case}"));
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

            assert_solves(&a, &b, &q, &r, &k, &s, &format!("seed {seed}"));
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
        assert!(matches!(err, CareError::SingularU11 { .. }), "{err}");
        assert!(
            err.to_string().starts_with("no stabilizing solution"),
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

/// Against Kleinman's Newton iteration (an independent solver) on random stabilizable
/// problems, badly scaled ones included, and the hard cases of issue 14.
#[cfg(test)]
mod robustness {
    use super::*;
    use crate::control::test_support::{kleinman, lyapunov, Lcg};
    use nalgebra::DMatrix;

    /// A stabilizable random problem: A = F + B·K0 with F Hurwitz, so K0 stabilizes it;
    /// R with condition number `r_cond` (random orientation) and Q = q_scale·(CᵀC + 0.01 I).
    #[allow(clippy::type_complexity)]
    fn problem<const N: usize, const M: usize>(
        seed: usize,
        r_cond: f64,
        q_scale: f64,
    ) -> (
        SMatrix<f64, N, N>,
        SMatrix<f64, N, M>,
        SMatrix<f64, N, N>,
        SMatrix<f64, M, M>,
        SMatrix<f64, M, N>,
    ) {
        let mut rng = Lcg(seed as u64);
        let f0: SMatrix<f64, N, N> = rng.matrix();
        // Shift F so its spectral abscissa is −0.1·(1 + |rand|).
        let abscissa = DMatrix::from_column_slice(N, N, f0.as_slice())
            .complex_eigenvalues()
            .iter()
            .map(|l| l.re)
            .fold(f64::NEG_INFINITY, f64::max);
        let f = f0 - SMatrix::<f64, N, N>::identity() * (abscissa + 0.1 * (1.0 + rng.next().abs()));
        let b: SMatrix<f64, N, M> = rng.matrix();
        let k0: SMatrix<f64, M, N> = rng.matrix() * 2.0;
        let a = f + b * k0;
        let c: SMatrix<f64, N, N> = rng.matrix();
        let q = (c.transpose() * c + SMatrix::<f64, N, N>::identity() * 0.01) * q_scale;
        let u: SMatrix<f64, M, M> = rng.orthogonal();
        let d = SMatrix::<f64, M, 1>::from_fn(|i, _| {
            if M == 1 {
                1.0
            } else {
                r_cond.powf(i as f64 / (M - 1) as f64)
            }
        });
        let r = u * SMatrix::from_diagonal(&d) * u.transpose();
        let r = (r + r.transpose()) * 0.5;
        // The test's sign convention is u = −Kx with A − BK stable: A − B·K0 = F.
        (a, b, q, r, k0)
    }

    fn check<const N: usize, const M: usize, const N2: usize>(
        seed: usize,
        r_cond: f64,
        q_scale: f64,
    ) -> Result<f64, String> {
        let (a, b, q, r, k0) = problem::<N, M>(seed, r_cond, q_scale);
        let reference = kleinman(&a, &b, &q, &r, k0);
        let (_, s) = lqr::<N, M, N2>(&a, &b, &q, &r).map_err(|e| {
            format!("n={N} m={M} seed={seed} cond(R)={r_cond:e} Q×{q_scale:e}: {e}")
        })?;
        let err = (s - reference).amax() / reference.amax();
        if err > 1e-7 {
            let g = b * r.try_inverse().unwrap() * b.transpose();
            let (_, ours) = riccati_residual(&a, &g, &q, &s);
            let (_, theirs) = riccati_residual(&a, &g, &q, &reference);
            crate::say!("n={N} seed={seed} cond(R)={r_cond:e}: err {err:e} residual ours {ours:e} reference {theirs:e}");
        }
        Ok(err)
    }

    macro_rules! sweep {
        ($fails:ident, $worst:ident, $n:literal, $m:literal, $n2:literal) => {
            for seed in 1..=(if $n > 10 { 3 } else { 6 }) {
                for (r_cond, q_scale) in [(1.0, 1.0), (1e6, 1.0), (1e8, 1.0), (1.0, 1e4), (1.0, 1e-4), (1e6, 1e4)] {
                    // At cond(R) = 1e8 the reference itself (and the residual, which needs
                    // R⁻¹) is good to about cond(R)·ε only.
                    let tol = if r_cond > 1e6 { 1e-7 } else { 1e-9 };
                    match check::<$n, $m, $n2>(seed + 100 * $n, r_cond, q_scale) {
                        Ok(err) => {
                            if err > tol {
                                $fails.push(format!("n={} seed={seed} cond(R)={r_cond:e} Q×{q_scale:e}: error {err:e}", $n));
                            }
                            $worst = f64::max($worst, err);
                        }
                        Err(e) => $fails.push(e),
                    }
                }
            }
        };
    }

    #[test]
    fn hard_cases_are_told_apart() {
        use nalgebra::{Matrix1, Matrix2, Matrix3, Vector2, Vector3};
        // Stable but uncontrollable slow mode (λ = −1e-4) with Q weighted 1e4: the old
        // ‖Z‖-relative axis test (1.5e-7·‖Z‖ ≈ 1.5e-3) called it an axis eigenvalue.
        let a = Matrix2::new(-1e-4, 0.0, 0.0, 1.0);
        let b = Vector2::new(0.0, 1.0);
        let q = Matrix2::identity() * 1e4;
        let r = Matrix1::new(1.0);
        let (k, s) = lqr::<2, 1, 4>(&a, &b, &q, &r).expect("stable uncontrollable mode");
        // Decoupled: s11 = q/(2·1e-4), s22 = r(1 + √(1 + q/r)).
        assert!((s[(0, 0)] / (1e4 / 2e-4) - 1.0).abs() < 1e-9, "{s}");
        assert!((s[(1, 1)] - (1.0 + (1.0f64 + 1e4).sqrt())).abs() < 1e-9 * s[(1, 1)]);
        assert!(s[(0, 1)].abs() < 1e-9 && k[(0, 0)].abs() < 1e-9, "{s} {k}");

        // Indefinite Q with a 1e4 scale (CAREX 11 at d = 1, X = 1e4·[2 1; 1 1]), and
        // cond(R) = 1e6 on a 3-input version of CAREX 12-like decoupled problem.
        let q11 = Matrix2::new(-7.0, -3.0, -3.0, 0.0);
        let s = solve_care::<2, 1, 4>(
            &Matrix2::new(2.0, 1.0, 4.0, 1.0),
            &(Vector2::new(1.0, 1.0) * 1e-2),
            &(q11 * 1e4),
            &Matrix1::new(1.0),
        )
        .expect("indefinite Q");
        let want = Matrix2::new(2.0, 1.0, 1.0, 1.0) * 1e4;
        assert!((s - want).amax() / want.amax() < 1e-11, "{s}");
        let r = Matrix3::from_diagonal(&Vector3::new(1e-3, 1.0, 1e3));
        let a = Matrix3::from_diagonal(&Vector3::new(1.0, -2.0, 0.5));
        let (_, s) = lqr::<3, 3, 6>(&a, &Matrix3::identity(), &Matrix3::identity(), &r)
            .expect("cond(R) = 1e6");
        for i in 0..3 {
            // Scalar: s = r(a + √(a² + q/r)).
            let want = r[(i, i)] * (a[(i, i)] + (a[(i, i)].powi(2) + 1.0 / r[(i, i)]).sqrt());
            assert!(
                (s[(i, i)] / want - 1.0).abs() < 1e-10,
                "{i}: {} vs {want}",
                s[(i, i)]
            );
        }

        // An uncontrollable unstable mode and an imaginary-axis mode have no stabilizing
        // solution, and say so rather than blame the conditioning.
        for q_scale in [1.0, 1e4, 1e-4] {
            let unstable = lqr::<2, 1, 4>(
                &Matrix2::new(1.0, 0.0, 0.0, -1.0),
                &Vector2::new(0.0, 1.0),
                &(Matrix2::identity() * q_scale),
                &Matrix1::new(1.0),
            )
            .unwrap_err();
            assert!(!unstable.is_ill_conditioned(), "{unstable}");
            assert!(
                unstable.to_string().starts_with("no stabilizing solution"),
                "{unstable}"
            );
            let axis = lqr::<2, 1, 4>(
                &Matrix2::new(0.0, 1.0, -1.0, 0.0),
                &Vector2::zeros(),
                &(Matrix2::identity() * q_scale),
                &Matrix1::new(1.0),
            )
            .unwrap_err();
            assert!(
                matches!(axis, CareError::ImaginaryAxisEigenvalue { .. }),
                "{axis}"
            );
            assert!(
                axis.to_string().starts_with("no stabilizing solution"),
                "{axis}"
            );
        }
        assert!(CareError::ResidualTooLarge {
            relative: 1e-6,
            tolerance: RESIDUAL_TOL
        }
        .to_string()
        .starts_with("ill-conditioned"));
    }

    #[test]
    fn lyapunov_solver_matches_kronecker() {
        let mut rng = Lcg(7);
        let f0: SMatrix<f64, 9, 9> = rng.matrix();
        let f = f0 - SMatrix::<f64, 9, 9>::identity() * 3.0;
        let c0: SMatrix<f64, 9, 9> = rng.matrix();
        let c = c0 + c0.transpose();
        let x = lyapunov_solve(&f, &c).unwrap();
        let want = lyapunov(&f, &(-c));
        assert!((x - want).amax() / want.amax() < 1e-12);
        assert!((f.transpose() * x + x * f - c).amax() < 1e-12 * c.amax());
    }

    #[test]
    fn random_badly_scaled_problems_up_to_n14_match_newton_kleinman() {
        let mut fails: Vec<String> = vec![];
        let mut worst = 0.0f64;
        sweep!(fails, worst, 2, 1, 4);
        sweep!(fails, worst, 3, 2, 6);
        sweep!(fails, worst, 5, 2, 10);
        sweep!(fails, worst, 7, 4, 14);
        sweep!(fails, worst, 10, 3, 20);
        sweep!(fails, worst, 14, 4, 28);
        assert!(
            fails.is_empty(),
            "{} failures (worst error {worst:e}):\n{}",
            fails.len(),
            fails.join("\n")
        );
        crate::say!("worst relative error vs Newton–Kleinman: {worst:e}");
    }
}

#[cfg(test)]
mod refusals {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    /// A rotation of R³ so the solver sees a coupled problem.
    fn rotation() -> Matrix3<f64> {
        *nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1).matrix()
    }

    /// Three decoupled scalar problems (a_i, b_i; q = r = 1), rotated: S is known in closed
    /// form, s_i = (a_i + √(a_i² + b_i²)) / b_i².
    fn decoupled(
        a: [f64; 3],
        b: [f64; 3],
    ) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
        let v = rotation();
        let s = Matrix3::from_diagonal(&Vector3::from_fn(|i, _| {
            (a[i] + (a[i] * a[i] + b[i] * b[i]).sqrt()) / (b[i] * b[i])
        }));
        let am = v * Matrix3::from_diagonal(&Vector3::from(a)) * v.transpose();
        let bm = v * Matrix3::from_diagonal(&Vector3::from(b));
        (am, bm, v * s * v.transpose(), v)
    }

    #[test]
    fn an_uncontrollable_undamped_oscillator_unweighted_has_no_stabilizing_solution() {
        // Modes ±j with no input and Q zero on them: the Hamiltonian keeps ±j exactly.
        let a = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
        let b = Vector3::new(0.0, 0.0, 1.0);
        let q = Matrix3::from_diagonal(&Vector3::new(0.0, 0.0, 1.0));
        let err = lqr::<3, 1, 6>(&a, &b, &q, &nalgebra::Matrix1::new(1.0)).unwrap_err();
        let CareError::ImaginaryAxisEigenvalue { im, .. } = err else {
            panic!("{err}");
        };
        assert!((im.abs() - 1.0).abs() < 1e-6, "{err}");
        assert!(
            err.to_string().starts_with("no stabilizing solution"),
            "{err}"
        );
    }

    #[test]
    fn a_near_uncontrollable_unstable_mode_solves_and_an_uncontrollable_one_is_named() {
        let (q, r) = (Matrix3::identity(), Matrix3::identity());
        // δ = 3e-5: S ~ 2/δ² = 2e9. Against the terms' size the exact S's residual is
        // 3.9e-8, so the old fixed 1e-8 refused it ("ill-conditioned: 7.5e-8").
        let (a, b, s_true, _) = decoupled([1.0, -2.0, 0.5], [3e-5, 1.0, 2.0]);
        let (_, terms_residual) = riccati_residual(&a, &(b * b.transpose()), &q, &s_true);
        assert!(terms_residual > RESIDUAL_TOL, "{terms_residual:e}");
        let (_, s) = lqr::<3, 3, 6>(&a, &b, &q, &r).unwrap_or_else(|e| panic!("{e}"));
        // Measured 4.1e-7: within the ε/pivot the graph test allows (5e-6).
        let err = (s - s_true).norm() / s_true.norm();
        assert!(err < 5e-6, "{err:e}");
        // δ = 1e-6 (pivot 5e-13): S would be 6e-4 wrong; refused as no graph, as is δ = 0.
        for delta in [1e-6_f64, 0.0] {
            let (a, b, _, _) = decoupled([1.0, -2.0, 0.5], [delta.max(1e-300), 1.0, 2.0]);
            let b = if delta == 0.0 {
                rotation() * Matrix3::from_diagonal(&Vector3::new(0.0, 1.0, 2.0))
            } else {
                b
            };
            let e = lqr::<3, 3, 6>(&a, &b, &q, &r).unwrap_err();
            assert!(matches!(e, CareError::SingularU11 { .. }), "{delta}: {e}");
            assert!(e.to_string().starts_with("no stabilizing solution"), "{e}");
            assert!(!e.is_ill_conditioned());
        }
    }
}
