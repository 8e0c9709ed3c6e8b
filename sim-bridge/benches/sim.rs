//! Simulator benchmarks. Add new benches to the one `benches` group below.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use sim_bridge::{RigidBodyState, Sim, SimConfig};
use std::hint::black_box;

/// One control tick, s (the autopilot's 1 kHz loop).
const TICK_S: f64 = 0.001;

/// A fresh sim hovering at 10 m with the rotors already at hover speed.
fn hovering_sim(vehicle: &params::Vehicle) -> Sim {
    let mut sim = Sim::new(vehicle, SimConfig::default());
    sim.set_state(RigidBodyState::hovering_at(10.0));
    sim.set_motors_steady([vehicle.hover_pw_ms() * 1000.0; 4]);
    sim
}

/// One simulated second of open-loop hover at a 1 kHz tick, sensors sampled each tick.
fn physics_1s(c: &mut Criterion) {
    let vehicle = params::Vehicle::default();
    let hover = [vehicle.hover_pw_ms() * 1000.0; 4];
    c.bench_function("sim/physics_1s", |b| {
        b.iter_batched(
            || hovering_sim(&vehicle),
            |mut sim| {
                for _ in 0..1000 {
                    black_box(sim.sensors());
                    sim.set_motor_pw_us(hover);
                    sim.advance(TICK_S);
                }
                sim
            },
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, physics_1s);
criterion_main!(benches);
