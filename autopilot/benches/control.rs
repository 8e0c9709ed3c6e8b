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
use nalgebra::SMatrix;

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

type AttitudeProblem = (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 4>, SMatrix<f64, 7, 7>, SMatrix<f64, 4, 4>);

/// The attitude LQR problem at hover: x = [qw qx qy qz ωx ωy ωz], u = [τx τy τz u_virtual],
/// A = [0₄ₓ₄ ½E; 0 0], B = [0₄ₓ₃ q; I⁻¹ 0] at q = (1,0,0,0), Q = 100·I₇, R = 0.1·I₄.
fn attitude_problem() -> AttitudeProblem {
    let mut a = SMatrix::<f64, 7, 7>::zeros();
    let mut b = SMatrix::<f64, 7, 4>::zeros();
    for axis in 0..3 {
        a[(1 + axis, 4 + axis)] = 0.5;
        b[(4 + axis, axis)] = 1.0 / INERTIA_KG_M2[axis];
    }
    b[(0, 3)] = 1.0;
    (a, b, SMatrix::identity() * 100.0, SMatrix::identity() * 0.1)
}

fn attitude_hamiltonian() -> SMatrix<f64, 14, 14> {
    let (a, b, q, r) = attitude_problem();
    let g = b * r.try_inverse().expect("R invertible") * b.transpose();
    let mut z = SMatrix::<f64, 14, 14>::zeros();
    z.fixed_view_mut::<7, 7>(0, 0).copy_from(&a);
    z.fixed_view_mut::<7, 7>(0, 7).copy_from(&-g);
    z.fixed_view_mut::<7, 7>(7, 0).copy_from(&-q);
    z.fixed_view_mut::<7, 7>(7, 7).copy_from(&-a.transpose());
    z
}

fn bench_care(c: &mut Criterion) {
    let (a, b, q, r) = attitude_problem();
    assert_no_allocation("lqr", || lqr::<7, 4, 14>(&a, &b, &q, &r)).expect("attitude LQR solves");
    let mut group = c.benchmark_group("care");
    group.bench_function("attitude", |bench| {
        bench.iter(|| lqr::<7, 4, 14>(black_box(&a), black_box(&b), black_box(&q), black_box(&r)))
    });
    group.finish();
}

/// The 14×14 Schur factorization alone, ours against nalgebra's (which cannot reorder).
fn bench_schur(c: &mut Criterion) {
    let z = attitude_hamiltonian();
    let mut group = c.benchmark_group("schur");
    group.bench_function("attitude_hamiltonian", |bench| bench.iter(|| RealSchur::new(black_box(&z))));
    group.bench_function("attitude_hamiltonian_nalgebra", |bench| bench.iter(|| nalgebra::Schur::new(black_box(z))));
    group.finish();
}

criterion_group!(benches, bench_care, bench_schur);
criterion_main!(benches);
