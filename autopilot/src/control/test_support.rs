//! Test helpers shared by the Riccati and Schur tests: a seeded random source and an
//! independent CARE solver (Kleinman's Newton iteration on Kronecker-form Lyapunov solves).

use nalgebra::{DMatrix, DVector, SMatrix};

/// Fixed-seed 64-bit LCG (Knuth's MMIX constants), uniform in [−1, 1).
pub(crate) struct Lcg(pub u64);

impl Lcg {
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    pub fn matrix<const R: usize, const C: usize>(&mut self) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|_, _| self.next())
    }

    /// Random orthogonal matrix (QR of a random one).
    pub fn orthogonal<const K: usize>(&mut self) -> SMatrix<f64, K, K> {
        let m = DMatrix::from_fn(K, K, |_, _| self.next());
        let q = m.qr().q();
        SMatrix::from_fn(|i, j| q[(i, j)])
    }
}

/// Solves AᵀP + PA + W = 0 through the N²×N² Kronecker system.
pub(crate) fn lyapunov<const N: usize>(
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

/// Kleinman's Newton iteration from the stabilizing gain `k0`: an independent CARE solver.
pub(crate) fn kleinman<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    k0: SMatrix<f64, M, N>,
) -> SMatrix<f64, N, N> {
    let r_dyn = DMatrix::from_column_slice(M, M, r.as_slice());
    let chol = r_dyn.cholesky().expect("R positive definite");
    let mut k = k0;
    let mut p = SMatrix::<f64, N, N>::zeros();
    for _ in 0..100 {
        let next = lyapunov(&(a - b * k), &(q + k.transpose() * r * k));
        let next = (next + next.transpose()) * 0.5;
        let step = (next - p).amax();
        p = next;
        let btp = DMatrix::from_column_slice(M, N, (b.transpose() * p).as_slice());
        let kd = chol.solve(&btp);
        k = SMatrix::from_column_slice(kd.as_slice());
        if step <= 1e-14 * p.amax() {
            break;
        }
    }
    p
}
