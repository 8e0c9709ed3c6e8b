//! The manual modes flown in one process, with the receiver's sticks as a pilot moves them
//! (50 Hz frames, noise and delays on): the figures the README quotes, each asserted with
//! its margin (`cargo test --release -p sim-bridge --test manual_modes -- --nocapture`).

use autopilot::flight::{Command, Event, Mode, StickSource};
use autopilot::RcInput;
use link_protocol::ModeRequest;
use nalgebra::{UnitQuaternion, Vector3};
use sim_bridge::experiments::ClosedLoop;

/// Roll, pitch, yaw −1..1, throttle 0..1 as receiver pulses, switch at ARM.
fn sticks_us(roll: f64, pitch: f64, yaw: f64, throttle: f64) -> [u16; RcInput::COUNT] {
    let c = |v: f64| (1500.0 + 500.0 * v).round() as u16;
    RcInput::five([
        c(roll),
        c(pitch),
        c(yaw),
        (1000.0 + 1000.0 * throttle) as u16,
        2000,
    ])
    .channels_us
}

/// Hovering at 1 m in Hold, sticks centred (the pilot raised the throttle to its centre
/// before take-off, so no override).
fn hovering(seed: u64) -> ClosedLoop {
    let mut cl = ClosedLoop::on_ground(0.0, seed);
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.0));
    cl.take_off_and_settle(1.0, 0.5);
    cl.core.drain_events().for_each(drop);
    // Centring the throttle in Hold is a stick movement: the pilot takes over.
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.5));
    cl.run(0.1, |_| {});
    let events: Vec<Event> = cl.core.drain_events().collect();
    assert!(
        events.contains(&Event::StickOverride(Mode::Position)),
        "{events:?}"
    );
    assert_eq!(cl.core.telemetry().mode, Mode::Position);
    assert_eq!(cl.core.telemetry().stick_source, Some(StickSource::Rc));
    cl.run(1.0, |_| {});
    cl
}

/// Hovering (seed `seed`), switched to `mode`, `settle_s` later.
fn hovering_in(seed: u64, mode: ModeRequest, settle_s: f64) -> ClosedLoop {
    let mut cl = hovering(seed);
    set_mode(&mut cl, mode);
    cl.run(settle_s, |_| {});
    cl
}

fn set_mode(cl: &mut ClosedLoop, req: ModeRequest) {
    cl.command(Command::Mode(req));
}

fn roll_deg(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().0.to_degrees()
}

#[test]
fn stabilized_half_roll_stick_gives_half_the_tilt_fast_without_overshoot_and_centring_levels() {
    let mut cl = hovering_in(21, ModeRequest::Stabilized, 0.5);
    let tilt_max = cl.core.params().get(params::Param::MPC_MAN_TILT_MAX);
    let want = 0.5 * tilt_max;
    cl.sim.set_rc_channels_us(sticks_us(0.5, 0.0, 0.0, 0.5));
    let t0 = cl.sim.time_s();
    let mut resp = vec![];
    cl.run(1.0, |s| {
        resp.push((s.t_s - t0, roll_deg(&s.truth.attitude)))
    });
    let peak = resp.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    let t90 = resp
        .iter()
        .find(|p| p.1 >= 0.9 * want)
        .map(|p| p.0)
        .unwrap();
    let settled = resp[resp.len() - 200..].iter().map(|p| p.1).sum::<f64>() / 200.0;
    let overshoot_pct = ((peak - want) / want * 100.0).max(0.0);
    // Centre: it levels.
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.5));
    let t1 = cl.sim.time_s();
    let mut back = vec![];
    cl.run(1.0, |s| {
        back.push((s.t_s - t1, roll_deg(&s.truth.attitude)))
    });
    let level_t = back
        .iter()
        .find(|p| p.1.abs() <= 0.1 * want)
        .map(|p| p.0)
        .unwrap();
    let undershoot = back.iter().map(|p| p.1).fold(f64::MAX, f64::min);
    let final_roll = back[back.len() - 200..]
        .iter()
        .map(|p| p.1.abs())
        .fold(0.0, f64::max);
    println!(
        "stabilized: 0.5 roll -> {want:.1} deg: 90 % at {t90:.3} s (from the stick), peak {peak:.2} deg ({overshoot_pct:.2} % over), settled {settled:.2} deg; centred: within 10 % in {level_t:.3} s, beyond level {:.2} deg, last 0.2 s |roll| <= {final_roll:.2} deg",
        (-undershoot).max(0.0)
    );
    // README: 90 % in 0.28 s counted from the stick (20 ms receiver frames included),
    // no overshoot; asserted: the 0.3 s and 5 %.
    assert!(t90 <= 0.3, "90 % of the tilt at {t90:.3} s");
    assert!(overshoot_pct < 5.0, "overshoot {overshoot_pct:.2} %");
    assert!(
        (settled - want).abs() < 0.05 * want,
        "settled at {settled:.2} deg"
    );
    assert!(level_t <= 0.3, "levelled to 10 % in {level_t:.3} s");
    assert!(
        -undershoot < 0.05 * want,
        "swung {undershoot:.2} deg past level"
    );
    // Measured 0.04° at this seed, 0.002–0.18° over seeds 21–28; margin 0.02° over that.
    assert!(final_roll < 0.2, "still rolled {final_roll:.2} deg");
}

#[test]
fn altitude_centred_throttle_holds_and_full_throttle_climbs_at_the_configured_rate() {
    let mut cl = hovering_in(22, ModeRequest::Altitude, 1.0);
    let z0 = cl.sim.truth().pos_ned_m.z;
    let mut worst: f64 = 0.0;
    cl.run(20.0, |s| {
        worst = worst.max((s.truth.pos_ned_m.z - z0).abs())
    });
    let climb_max = cl.core.params().get(params::Param::MPC_Z_VEL_MAX_UP);
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 1.0));
    cl.run(1.0, |_| {});
    let (za, ta) = (cl.sim.truth().pos_ned_m.z, cl.sim.time_s());
    cl.run(1.5, |_| {});
    let rate = -(cl.sim.truth().pos_ned_m.z - za) / (cl.sim.time_s() - ta);
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.5));
    cl.run(2.0, |_| {});
    assert_eq!(cl.core.telemetry().mode, Mode::Altitude);
    println!(
        "altitude: centred 20 s max error {:.2} cm; full throttle climbs {rate:.3} m/s (MPC_Z_VEL_MAX_UP {climb_max})",
        worst * 100.0
    );
    // README: 1.2 cm (the issue: 2 cm); asserted with a 0.4 cm margin.
    assert!(worst < 0.016, "held within {:.3} m", worst);
    // README: 1.00 m/s from 1 s to 2.5 s of full throttle; margin 5 %.
    assert!(
        (rate - climb_max).abs() < 0.05 * climb_max,
        "climbed {rate:.3} m/s"
    );
}

#[test]
fn position_release_at_1_m_s_stops_within_half_a_metre_and_holds() {
    let mut cl = hovering(23);
    // Full stick is 1 m/s.
    cl.core
        .set_param(params::Param::MPC_VEL_MANUAL, 1.0)
        .unwrap();
    cl.sim.set_rc_channels_us(sticks_us(0.0, 1.0, 0.0, 0.5));
    cl.run(3.0, |_| {});
    let v = cl.sim.truth().vel_ned_m_s;
    let p_release = cl.sim.truth().pos_ned_m;
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.5));
    let mut farthest: f64 = 0.0;
    cl.run(4.0, |s| {
        farthest = farthest.max((s.truth.pos_ned_m - p_release).xy().norm())
    });
    let p_rest = cl.sim.truth().pos_ned_m;
    let mut drift: f64 = 0.0;
    cl.run(1.0, |s| {
        drift = drift.max((s.truth.pos_ned_m - p_rest).xy().norm())
    });
    let p_end = cl.sim.truth().pos_ned_m;
    let rest = (p_rest - p_release).xy().norm();
    let z_dev = (p_end.z - p_release.z).abs();
    println!(
        "position: released at {:.3} m/s north, farthest {farthest:.3} m on, {rest:.3} m on 4 s later; the next 1 s within {drift:.3} m, height change {z_dev:.3} m",
        v.x
    );
    assert!((v.x - 1.0).abs() < 0.05 && v.y.abs() < 0.05, "flew {v}");
    // README: 0.33 m (the issue: 0.5 m); asserted with a 0.07 m margin.
    assert!(farthest < 0.4, "stopped in {farthest:.3} m");
    // README: 4-5 s after the release it moves < 1 cm; margin 1 cm.
    assert!(drift < 0.02, "drifted {drift:.3} m after stopping");
    assert!(z_dev < 0.03, "height changed {z_dev:.3} m");
}

#[test]
fn rtl_from_3_m_climbs_comes_home_and_lands_within_10_cm() {
    let mut cl = three_m_out(24);
    let home = Vector3::zeros();
    let away = cl.sim.truth().pos_ned_m;
    set_mode(&mut cl, ModeRequest::Return);
    cl.run(0.01, |_| {});
    assert_eq!(cl.core.telemetry().mode, Mode::Rtl);
    let ret_alt = cl.core.params().get(params::Param::RTL_RETURN_ALT);
    let mut top: f64 = 0.0;
    let mut landed = false;
    let mut waited = 0.0;
    while !landed {
        cl.run(0.1, |s| top = top.max(-s.truth.pos_ned_m.z));
        landed = cl.core.drain_events().any(|e| e == Event::Landed);
        waited += 0.1;
        assert!(waited < 40.0, "no landing; at {}", cl.sim.truth().pos_ned_m);
    }
    let end = cl.sim.truth().pos_ned_m;
    let miss = (end - home).xy().norm();
    println!(
        "rtl: from {:.2} m away, climbed to {top:.2} m (RTL_RETURN_ALT {ret_alt}), landed {miss:.3} m from home after {waited:.1} s",
        (away - home).xy().norm()
    );
    assert!((away - home).xy().norm() > 2.9);
    assert!((top - ret_alt).abs() < 0.05, "climbed to {top:.2} m");
    // README: 1.2 cm (the issue: 10 cm); asserted with a 1.8 cm margin.
    assert!(miss < 0.03, "landed {miss:.3} m from home");
}

#[test]
fn receiver_loss_in_a_manual_mode_lands_by_default_and_the_kill_switch_still_cuts() {
    let mut cl = hovering_in(25, ModeRequest::Altitude, 0.5);
    cl.core.drain_events().for_each(drop);
    cl.sim.faults_mut().rc_lost = true;
    cl.run(1.0, |_| {});
    let events: Vec<Event> = cl.core.drain_events().collect();
    assert!(
        events.contains(&Event::PilotLost(autopilot::flight::FailsafeAction::Land)),
        "{events:?}"
    );
    assert!(
        cl.core.telemetry().armed,
        "NAV_RCL_ACT 3 lands, it does not cut"
    );
    assert_eq!(cl.core.telemetry().mode, Mode::Land);
    // The receiver comes back with the switch at KILL: the switch wins over the failsafe.
    cl.sim.faults_mut().rc_lost = false;
    cl.sim.faults_mut().rc_kill = true;
    cl.run(0.1, |_| {});
    assert!(!cl.core.telemetry().armed);
    assert_eq!(
        cl.core.telemetry().last_kill,
        Some(autopilot::safety::KillReason::RcSwitch)
    );

    // NAV_RCL_ACT 5 keeps the report's rule: receiver loss cuts.
    let mut cl = hovering(26);
    cl.core.set_param(params::Param::NAV_RCL_ACT, 5.0).unwrap();
    set_mode(&mut cl, ModeRequest::Stabilized);
    cl.run(0.2, |_| {});
    cl.sim.faults_mut().rc_lost = true;
    cl.run(1.0, |_| {});
    assert!(!cl.core.telemetry().armed);
}

/// Feeds the autopilot power-monitor readings of a 3S pack at `remaining` (the estimator's
/// linear 3.5..4.05 V/cell), 50 Hz, while flying `seconds`.
fn fly_on_pack(cl: &mut ClosedLoop, remaining: f64, seconds: f64) -> Vec<Event> {
    let reading = autopilot::bringup::battery::BatterySample {
        voltage_v: 3.0 * (3.5 + 0.55 * remaining),
        current_a: 0.0,
    };
    let mut events = Vec::new();
    for _ in 0..(seconds / 0.02).round() as usize {
        let now = cl.now_us();
        cl.core.battery_sample(&reading, now);
        cl.run(0.02, |_| {});
        events.extend(cl.core.drain_events());
    }
    events
}

/// Flies 3 m north of home in Position mode and releases the sticks.
fn three_m_out(seed: u64) -> ClosedLoop {
    let mut cl = hovering(seed);
    cl.core
        .set_param(params::Param::MPC_VEL_MANUAL, 1.0)
        .unwrap();
    cl.sim.set_rc_channels_us(sticks_us(0.0, 1.0, 0.0, 0.5));
    cl.run(3.0, |_| {});
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0, 0.0, 0.5));
    cl.run(3.0, |_| {});
    assert!(cl.sim.truth().pos_ned_m.xy().norm() > 2.9);
    cl.core.drain_events().for_each(drop);
    cl
}

#[test]
fn a_critical_battery_returns_home_by_default_and_an_emergency_one_lands_where_it_is() {
    use autopilot::bringup::battery::BatteryLevel;
    use autopilot::flight::FailsafeAction;
    let mut cl = three_m_out(26);
    let events = fly_on_pack(&mut cl, 0.06, 1.0);
    let said = |events: &[Event], level, action| {
        assert!(
            events.contains(&Event::Battery(level, action)),
            "{events:?}"
        )
    };
    said(&events, BatteryLevel::Critical, FailsafeAction::Return);
    assert_eq!(cl.core.telemetry().mode, Mode::Rtl);
    // On its way home the pack reaches Emergency: it lands at once, short of home.
    let events = fly_on_pack(&mut cl, 0.06, 1.0);
    assert_eq!(cl.core.telemetry().mode, Mode::Rtl, "{events:?}");
    let at = cl.sim.truth().pos_ned_m;
    let events = fly_on_pack(&mut cl, 0.04, 1.0);
    said(&events, BatteryLevel::Emergency, FailsafeAction::Land);
    assert_eq!(cl.core.telemetry().mode, Mode::Land);
    let mut waited = 0.0;
    while cl.core.telemetry().armed {
        cl.run(0.1, |_| {});
        waited += 0.1;
        assert!(waited < 30.0, "no landing; at {}", cl.sim.truth().pos_ned_m);
    }
    let end = cl.sim.truth().pos_ned_m;
    println!(
        "battery: critical at 3 m out returned; emergency at {:.2} m from home landed {:.2} m from there",
        at.xy().norm(),
        (end - at).xy().norm()
    );
    assert!(end.xy().norm() > 0.5, "it went home instead: {end}");
    assert!(
        (end - at).xy().norm() < 0.5,
        "landed at {end}, emergency at {at}"
    );
}

#[test]
fn com_low_bat_act_2_lands_in_place_and_0_only_warns() {
    use autopilot::bringup::battery::BatteryLevel;
    use autopilot::flight::FailsafeAction;
    for (act, seed, action, mode) in [
        (0.0, 27, FailsafeAction::None, Mode::Position),
        (2.0, 28, FailsafeAction::Land, Mode::Land),
    ] {
        let mut cl = three_m_out(seed);
        cl.core
            .set_param(params::Param::COM_LOW_BAT_ACT, act)
            .unwrap();
        let events = fly_on_pack(&mut cl, 0.06, 1.0);
        assert!(
            events.contains(&Event::Battery(BatteryLevel::Critical, action)),
            "COM_LOW_BAT_ACT {act}: {events:?}"
        );
        assert_eq!(cl.core.telemetry().mode, mode, "COM_LOW_BAT_ACT {act}");
    }
}
