//! Height held while tilted: Altitude mode with full roll stick at MPC_MAN_TILT_MAX = 30°,
//! the LIDAR reading 1/cos 30° = 15 % long, so only the altitude filter's tilt compensation
//! keeps the estimate, and so the height, where it was
//! (`cargo test --release -p sim-bridge --test tilt_altitude -- --nocapture`).

use autopilot::flight::{Command, Mode};
use autopilot::RcInput;
use link_protocol::ModeRequest;
use sim_bridge::experiments::ClosedLoop;

/// Roll −1..1, throttle 0..1 as receiver pulses, switch at ARM.
fn sticks_us(roll: f64, throttle: f64) -> [u16; RcInput::COUNT] {
    let roll_us = (1500.0 + 500.0 * roll).round() as u16;
    let throttle_us = (1000.0 + 1000.0 * throttle) as u16;
    RcInput::five([roll_us, 1500, 1500, throttle_us, 2000]).channels_us
}

struct Tilted {
    max_roll_deg: f64,
    /// Time beyond 25° of roll, s.
    tilted_s: f64,
    /// Largest true height change from before the stick, through the roll and back, m.
    height_m: f64,
    /// Largest |estimated − true height| over the same time, m.
    estimate_m: f64,
}

/// Hovering in Altitude at 1 m, full right roll stick for 2 s, then centred for 2 s.
fn roll_30_deg(seed: u64) -> Tilted {
    let mut cl = ClosedLoop::on_ground(0.0, seed);
    cl.core
        .set_param(params::Param::MPC_MAN_TILT_MAX, 30.0)
        .unwrap();
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0));
    cl.take_off_and_settle(1.0, 0.5);
    // Centred throttle first (a stick movement: the pilot takes over), then Altitude.
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.5));
    cl.run(1.0, |_| {});
    cl.command(Command::Mode(ModeRequest::Altitude));
    cl.run(2.0, |_| {});
    assert_eq!(cl.core.telemetry().mode, Mode::Altitude);
    let z0 = cl.sim.truth().pos_ned_m.z;
    let mut f = Tilted {
        max_roll_deg: 0.0,
        tilted_s: 0.0,
        height_m: 0.0,
        estimate_m: 0.0,
    };
    let mut last_t = cl.sim.time_s();
    for roll_stick in [1.0, 0.0] {
        cl.sim.set_rc_channels_us(sticks_us(roll_stick, 0.5));
        cl.run(2.0, |s| {
            let roll = s.truth.attitude.euler_angles().0.to_degrees();
            f.max_roll_deg = f.max_roll_deg.max(roll);
            if roll > 25.0 {
                f.tilted_s += s.t_s - last_t;
            }
            last_t = s.t_s;
            f.height_m = f.height_m.max((s.truth.pos_ned_m.z - z0).abs());
            f.estimate_m = f.estimate_m.max((s.est_alt_m + s.truth.pos_ned_m.z).abs());
        });
    }
    assert_eq!(cl.core.telemetry().mode, Mode::Altitude);
    f
}

#[test]
fn altitude_mode_at_30_deg_of_roll_holds_the_height() {
    for seed in [41, 42, 43] {
        let f = roll_30_deg(seed);
        println!(
            "altitude at 30 deg roll (seed {seed}): max roll {:.1} deg, {:.2} s beyond 25 deg, height within {:.2} cm, estimate within {:.2} cm of the truth",
            f.max_roll_deg,
            f.tilted_s,
            f.height_m * 100.0,
            f.estimate_m * 100.0
        );
        assert!(
            (28.0..32.0).contains(&f.max_roll_deg) && f.tilted_s > 1.5,
            "the test must tilt to 30 deg: {:.1} deg, {:.2} s",
            f.max_roll_deg,
            f.tilted_s
        );
        // Measured 1.03–1.25 cm over the three seeds; margin 0.25 cm, about their spread.
        // Without the compensation the estimate reads ~15 cm high at 1 m and 30°.
        assert!(
            f.estimate_m < 0.015,
            "estimate off by {:.3} m",
            f.estimate_m
        );
        // Measured 9.40–9.90 cm (a climb on the roll-in: the controller's, the estimate
        // follows it); margin 0.6 cm, about the seeds' spread.
        assert!(f.height_m < 0.105, "height moved {:.3} m", f.height_m);
    }
}
