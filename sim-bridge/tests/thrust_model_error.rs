//! A vehicle whose rotors give 12 % less or more thrust than its vehicle file says (a sagging
//! or fresh battery, other propellers): the in-flight thrust scale (MPC_USE_HTE) lets it
//! take off and hold as the exact model does. Without it, a 12 % shortfall leaves it hanging
//! ~0.4 m low with the position integrator, which runs only near the setpoint, never started.

use autopilot::flight::{Command, Mode};
use params::{ParamSet, Vehicle};
use sim_bridge::experiments::{ClosedLoop, GROUND_SETTLE_S};
use sim_bridge::SimConfig;

struct Flight {
    took_off_s: Option<f64>,
    hold_max_error_m: f64,
    scale: f64,
}

fn take_off_to_1_m(thrust_factor: f64, use_hte: bool, seed: u64) -> Flight {
    let model = Vehicle::default();
    let mut plant = model.clone();
    plant.motor.thrust_slope_n_per_ms *= thrust_factor;
    let mut params = ParamSet::default();
    params
        .set(params::Param::MPC_USE_HTE, if use_hte { 1.0 } else { 0.0 })
        .unwrap();
    let cfg = SimConfig {
        seed,
        ..SimConfig::default()
    };
    let mut cl = ClosedLoop::with_plant(plant, model, params, 0.0, cfg);
    cl.run(GROUND_SETTLE_S, |_| {});
    cl.command(Command::Arm);
    cl.command(Command::Takeoff { alt_m: Some(1.0) });
    let start_s = cl.sim.time_s();
    let mut took_off_s = None;
    while cl.sim.time_s() - start_s < 12.0 {
        cl.run(0.01, |_| {});
        if cl.core.telemetry().mode == Mode::Hold {
            took_off_s = Some(cl.sim.time_s() - start_s);
            break;
        }
    }
    let mut hold_max_error_m: f64 = 0.0;
    if took_off_s.is_some() {
        cl.run(3.0, |_| {});
        cl.run(5.0, |s| {
            hold_max_error_m = hold_max_error_m.max((-s.truth.pos_ned_m.z - 1.0).abs())
        });
    } else {
        cl.run(0.01, |s| {
            hold_max_error_m = (-s.truth.pos_ned_m.z - 1.0).abs()
        });
    }
    Flight {
        took_off_s,
        hold_max_error_m,
        scale: cl.core.telemetry().thrust_scale,
    }
}

#[test]
fn twelve_percent_thrust_error_takes_off_and_holds_within_2_cm() {
    let exact = take_off_to_1_m(1.0, true, 30);
    let nominal_s = exact.took_off_s.expect("the exact model takes off");
    println!(
        "thrust x1: take-off done in {nominal_s:.2} s, hold max error {:.4} m, learned scale {:.4}",
        exact.hold_max_error_m, exact.scale
    );
    // Measured 1.30 cm at this seed (2.44 cm before the climb's drag feed-forward, which
    // had left the take-off 3 cm behind its setpoint): the claim, 2 cm, is the bound.
    assert!(
        exact.hold_max_error_m < 0.02,
        "exact model: hold error {:.4} m",
        exact.hold_max_error_m
    );
    // Measured −0.0006 here; −0.0004 to −0.0009 over seeds 30–37 and all three factors.
    assert!(
        (exact.scale - 1.0).abs() < 0.002,
        "learned {:.4}",
        exact.scale
    );
    for (factor, seed) in [(0.88, 31), (1.12, 32)] {
        let f = take_off_to_1_m(factor, true, seed);
        println!(
            "thrust x{factor}: take-off done in {:?} s, hold max error {:.4} m, learned scale {:.4}",
            f.took_off_s, f.hold_max_error_m, f.scale
        );
        let t = f.took_off_s.expect("the take-off never finished");
        // Lift-off waits for the position error to build; learning starts once airborne.
        assert!(
            t < nominal_s + 5.0,
            "take-off took {t:.1} s against {nominal_s:.1} s"
        );
        // Measured 1.19 / 0.70 cm (1.30 / 0.70 before the drag feed-forward): the claim, 2 cm,
        // is the bound.
        assert!(
            f.hold_max_error_m < 0.02,
            "hold error {:.4} m",
            f.hold_max_error_m
        );
        // Measured −0.0007 / −0.0007 (0.8793 / 1.1193); −0.0004 to −0.0009 over seeds 30–37;
        // margin 0.0011 over that spread's top, so the claim (≤ 0.001) plus 0.001.
        assert!((f.scale - factor).abs() < 0.002, "learned {:.4}", f.scale);
    }
}

#[test]
fn without_the_thrust_scale_a_weak_battery_never_finishes_the_take_off() {
    let f = take_off_to_1_m(0.88, false, 31);
    println!(
        "thrust x0.88, MPC_USE_HTE = 0: take-off {:?}, error {:.3} m",
        f.took_off_s, f.hold_max_error_m
    );
    assert!(f.took_off_s.is_none() && f.hold_max_error_m > 0.2);
}
