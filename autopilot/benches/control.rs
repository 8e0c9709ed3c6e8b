//! Control-loop benchmarks. Each group is one `fn(&mut Criterion)` listed in
//! `criterion_group!`; ids are `group/function` (e.g. `care/attitude`).
//!
//! Run one with `cargo bench -p autopilot --bench control -- care/attitude`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

use autopilot::control::care::lqr;
use autopilot::control::schur::RealSchur;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, SMatrix, Vector3, Vector4};

/// Counts heap allocations, so the benches can assert the control path makes none.
struct CountingAllocator;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Panics if `f` allocates: the 1 kHz loop must not touch the heap.
fn assert_no_allocation<T>(what: &str, f: impl FnOnce() -> T) -> T {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let out = f();
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(after, before, "{what} allocated {} times", after - before);
    out
}

const INERTIA_KG_M2: [f64; 3] = [0.081, 0.081, 0.142];

type AttitudeProblem = (
    SMatrix<f64, 7, 7>,
    SMatrix<f64, 7, 4>,
    SMatrix<f64, 7, 7>,
    SMatrix<f64, 4, 4>,
);

/// The attitude LQR problem at hover: x = [qw qx qy qz ωx ωy ωz], u = [τx τy τz u_virtual],
/// A = [0₄ₓ₄ ½E; 0 0], B = [0₄ₓ₃ q; I⁻¹ 0] at q = (1,0,0,0), Q = 100·I₇, R = 0.1·I₄.
fn attitude_problem() -> AttitudeProblem {
    attitude_problem_at(Vector4::new(1.0, 0.0, 0.0, 0.0), Vector3::zeros())
}

/// The attitude model linearized away from hover, as the controller re-solves it in flight:
/// q = 40° about (1, 2, 3)/√14, ω = (0.5, −0.3, 0.2) rad/s. No decoupling left to exploit.
fn attitude_problem_tilted() -> AttitudeProblem {
    let half_angle = 20f64.to_radians();
    let axis = Vector3::new(1.0, 2.0, 3.0).normalize() * half_angle.sin();
    let q = Vector4::new(half_angle.cos(), axis.x, axis.y, axis.z);
    attitude_problem_at(q, Vector3::new(0.5, -0.3, 0.2))
}

/// Linearization of q̇ = ½ q ⊗ (0, ω), ω̇ = I⁻¹(τ − ω × Iω) at unit `q` (w,x,y,z) and body
/// rate `rate` (rad/s): ∂q̇/∂q = ½[0 −ωᵀ; ω −[ω]×], ∂q̇/∂ω = ½[−vᵀ; wI + [v]×],
/// ∂ω̇/∂ω = I⁻¹([Iω]× − [ω]× I); the virtual input is along q.
fn attitude_problem_at(q: Vector4<f64>, rate: Vector3<f64>) -> AttitudeProblem {
    let (w, v) = (q[0], Vector3::new(q[1], q[2], q[3]));
    let inertia = Matrix3::from_diagonal(&Vector3::from(INERTIA_KG_M2));
    let inertia_inv = inertia.try_inverse().expect("inertia invertible");
    let mut a = SMatrix::<f64, 7, 7>::zeros();
    a.fixed_view_mut::<1, 3>(0, 1)
        .copy_from(&(rate.transpose() * -0.5));
    a.fixed_view_mut::<3, 1>(1, 0).copy_from(&(rate * 0.5));
    a.fixed_view_mut::<3, 3>(1, 1)
        .copy_from(&(rate.cross_matrix() * -0.5));
    a.fixed_view_mut::<1, 3>(0, 4)
        .copy_from(&(v.transpose() * -0.5));
    a.fixed_view_mut::<3, 3>(1, 4)
        .copy_from(&((Matrix3::identity() * w + v.cross_matrix()) * 0.5));
    let gyro = (inertia * rate).cross_matrix() - rate.cross_matrix() * inertia;
    a.fixed_view_mut::<3, 3>(4, 4)
        .copy_from(&(inertia_inv * gyro));
    let mut b = SMatrix::<f64, 7, 4>::zeros();
    b.fixed_view_mut::<3, 3>(4, 0).copy_from(&inertia_inv);
    b.fixed_view_mut::<4, 1>(0, 3).copy_from(&q);
    (a, b, SMatrix::identity() * 100.0, SMatrix::identity() * 0.1)
}

/// The Hamiltonian `[A, −B R⁻¹ Bᵀ; −Q, −Aᵀ]` that the CARE solver factors.
fn hamiltonian((a, b, q, r): AttitudeProblem) -> SMatrix<f64, 14, 14> {
    let g = b * r.try_inverse().expect("R invertible") * b.transpose();
    let mut z = SMatrix::<f64, 14, 14>::zeros();
    z.fixed_view_mut::<7, 7>(0, 0).copy_from(&a);
    z.fixed_view_mut::<7, 7>(0, 7).copy_from(&-g);
    z.fixed_view_mut::<7, 7>(7, 0).copy_from(&-q);
    z.fixed_view_mut::<7, 7>(7, 7).copy_from(&-a.transpose());
    z
}

/// The full LQR solve (Schur, reorder, S, verification, K) that the attitude loop runs
/// every tick: at hover (`care/attitude`) and at a general attitude and rate.
fn bench_care(c: &mut Criterion) {
    let mut group = c.benchmark_group("care");
    for (name, (a, b, q, r)) in [
        ("attitude", attitude_problem()),
        ("attitude_tilted", attitude_problem_tilted()),
    ] {
        assert_no_allocation(name, || lqr::<7, 4, 14>(&a, &b, &q, &r))
            .expect("attitude LQR solves");
        group.bench_function(name, |bench| {
            bench.iter(|| {
                lqr::<7, 4, 14>(black_box(&a), black_box(&b), black_box(&q), black_box(&r))
            })
        });
    }
    group.finish();
}

/// The 14×14 Schur factorization alone (no reordering), ours against nalgebra's `Schur`
/// (which cannot reorder), at hover and tilted.
fn bench_schur(c: &mut Criterion) {
    let mut group = c.benchmark_group("schur");
    for (name, z) in [
        ("hover", hamiltonian(attitude_problem())),
        ("tilted", hamiltonian(attitude_problem_tilted())),
    ] {
        group.bench_function(format!("{name}_own"), |bench| {
            bench.iter(|| RealSchur::new(black_box(&z)))
        });
        group.bench_function(format!("{name}_nalgebra"), |bench| {
            bench.iter(|| nalgebra::Schur::new(black_box(z)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_care, bench_schur);
criterion_main!(benches);
