//! Simulator benchmarks. Add new benches to the one `benches` group below.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use sim_bridge::experiments::ClosedLoop;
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

/// One simulated second of the whole closed loop in hover: physics, sensors and the
/// autopilot's full tick (EKF, navigation, mission, LQR re-solve, mixer) at 1 kHz.
/// `sim/closed_loop_1s` flies the defaults (ATT_LQR_SOLVE = 1); `sim/closed_loop_1s_exact`
/// re-solves exactly every tick (ATT_LQR_SOLVE = 0), as before issue 16.
fn closed_loop_1s(c: &mut Criterion) {
    for (name, solve) in [
        ("sim/closed_loop_1s", 1.0),
        ("sim/closed_loop_1s_exact", 0.0),
    ] {
        closed_loop_1s_with(c, name, solve);
    }
}

fn closed_loop_1s_with(c: &mut Criterion, name: &str, solve: f64) {
    let mut params = params::ParamSet::default();
    params
        .set(params::Param::ATT_LQR_SOLVE, solve)
        .expect("in range");
    let mut hovering = ClosedLoop::with(params::Vehicle::default(), params, 0.0, 7);
    hovering.take_off_and_settle(1.0, 1.0);
    c.bench_function(name, |b| {
        b.iter(|| {
            // Continue the same flight: every iteration is another second of hover.
            hovering.run(1.0, |s| {
                black_box(s);
            });
        })
    });
}

criterion_group!(benches, physics_1s, closed_loop_1s);
criterion_main!(benches);
