//! Mode selection and arming in the manual modes, case by case, without physics.

use crate::flight::*;
use crate::manual::Sticks;
use crate::types::{ImuSample, PositionFix, RcInput, Sensors};
use link_protocol::{ModeRequest, RefusalReason};
use nalgebra::Vector3;
use params::ParamSet;

/// A still, level vehicle on the ground; `rc` is the receiver frame (every 20 ms) and
/// `fix` whether position fixes arrive (every 100 ms).
fn sensors(t_us: u64, rc: Option<RcInput>, fix: bool) -> Sensors {
    let i = t_us / 1000;
    Sensors {
        imu: Some(ImuSample::level(
            i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
        )),
        lidar_range_m: i.is_multiple_of(10).then_some(0.0),
        position: (fix && i.is_multiple_of(100)).then(PositionFix::default),
        rc: rc.filter(|_| i.is_multiple_of(20)),
    }
}

struct Bench {
    core: FlightCore,
    t_us: u64,
    rc: Option<RcInput>,
    fix: bool,
}

impl Bench {
    fn new(params: &[(&str, f64)]) -> Self {
        let mut b = Bench {
            core: super::core_with(params),
            t_us: 0,
            rc: Some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
            fix: true,
        };
        b.run(4.0);
        b
    }

    fn run(&mut self, s: f64) {
        for _ in 0..(s * 1000.0) as u64 {
            self.t_us += 1000;
            let sn = sensors(self.t_us, self.rc, self.fix);
            self.core.step(&sn, self.t_us);
        }
    }

    fn cmd(&mut self, c: Command) -> Result<(), Refusal> {
        self.core.command(c, self.t_us)
    }
}

fn rc(throttle_us: u16, mode_us: u16) -> RcInput {
    let mut r = RcInput::five([1500, 1500, 1500, throttle_us, 2000]);
    r.channels_us[5] = mode_us;
    r
}

#[test]
fn arming_in_a_manual_mode_needs_the_throttle_low_and_says_so() {
    // MANUAL_CONTROL only, no receiver: the manual-mode rule, not the receiver's.
    let mut b = Bench::new(&[("COM_RC_REQ", 0.0)]);
    b.rc = None;
    b.core.set_manual_control(Sticks {
        throttle: 0.8,
        ..Sticks::CENTRED
    });
    b.core.set_manual_control_age(Some(0.0));
    b.run(0.6);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Gcs));
    b.cmd(Command::Mode(ModeRequest::Altitude)).unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
    let e = b.cmd(Command::Arm).unwrap_err();
    assert_eq!(
        e,
        Refusal::not_now(
            RefusalReason::PrearmFailed,
            "Arming denied: throttle not low (a manual mode arms with the throttle down)"
        )
    );
    b.core.set_manual_control(Sticks {
        throttle: 0.0,
        ..Sticks::CENTRED
    });
    b.run(0.01);
    b.cmd(Command::Arm).unwrap();
    b.run(0.01);
    // Armed in Altitude it stays in Altitude, idle on the ground until the stick goes up.
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
    assert!(b.core.telemetry().motor_pw_us.iter().all(|p| *p < 1100.0));
    // Without any stick source a manual mode does not arm.
    b.cmd(Command::Disarm).unwrap();
    b.core.set_manual_control_age(Some(5.0));
    b.run(0.01);
    let e = b.cmd(Command::Arm).unwrap_err().to_string();
    assert!(e.contains("no stick input for a manual mode"), "{e}");
}

#[test]
fn position_mode_needs_a_position_source_and_altitude_does_not() {
    let mut b = Bench::new(&[]);
    b.fix = false;
    b.run(1.5);
    let e = b.cmd(Command::Mode(ModeRequest::Position)).unwrap_err();
    assert!(e.to_string().contains("no position source"), "{e}");
    b.cmd(Command::Mode(ModeRequest::Altitude)).unwrap();
    b.fix = true;
    b.run(0.2);
    b.cmd(Command::Mode(ModeRequest::Position)).unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Position);
    // Losing the fixes drops Position to Altitude, and says so.
    b.core.drain_events().for_each(drop);
    b.fix = false;
    b.run(1.2);
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
    assert!(b.core.drain_events().any(|e| e == Event::PositionFallback));
    // Return without a position source is refused on the ground, never flown elsewhere.
    assert!(b.cmd(Command::Mode(ModeRequest::Return)).is_err());
}

#[test]
fn the_mode_switch_selects_on_movement_and_do_set_mode_still_works() {
    let mut b = Bench::new(&[]);
    b.rc = Some(rc(1000, 1000));
    b.run(0.1);
    // COM_FLTMODE1 = 8: Stabilized.
    assert_eq!(b.core.telemetry().mode, Mode::Stabilized);
    b.rc = Some(rc(1000, 1500));
    b.run(0.1);
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
    // DO_SET_MODE Hold on the ground; the switch has not moved, so it stays.
    b.cmd(Command::Mode(ModeRequest::Hold)).unwrap();
    b.run(0.5);
    assert_eq!(b.core.telemetry().mode, Mode::Idle);
    b.rc = Some(rc(1000, 2000));
    b.run(0.1);
    assert_eq!(b.core.telemetry().mode, Mode::Position);
    // Position without a source from the switch flies Altitude and says so.
    b.rc = Some(rc(1000, 1000));
    b.run(0.1);
    b.fix = false;
    b.run(1.2);
    b.core.drain_events().for_each(drop);
    b.rc = Some(rc(1000, 2000));
    b.run(0.1);
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
    assert!(b.core.drain_events().any(|e| e == Event::PositionFallback));
    // RC_MAP_FLTMODE 0: no switch.
    b.core
        .set_param(params::Param::RC_MAP_FLTMODE, 0.0)
        .unwrap();
    b.rc = Some(rc(1000, 1000));
    b.run(0.1);
    assert_eq!(b.core.telemetry().mode, Mode::Altitude);
}

#[test]
fn manual_control_flies_while_the_receiver_rests_and_each_change_is_announced() {
    let mut b = Bench::new(&[("COM_RC_REQ", 0.0)]);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Rc));
    b.core.drain_events().for_each(drop);
    let gcs = Sticks {
        roll: 0.7,
        ..Sticks::CENTRED
    };
    b.core.set_manual_control(gcs);
    b.core.set_manual_control_age(Some(0.0));
    b.run(0.1);
    // The receiver rests (sticks centred, throttle low): MANUAL_CONTROL flies.
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Gcs));
    assert_eq!(b.core.telemetry().sticks.unwrap().roll, 0.7);
    let ev: Vec<_> = b.core.drain_events().collect();
    assert!(
        ev.contains(&Event::StickSource(Some(StickSource::Gcs)))
            && ev.contains(&Event::SticksIgnored(
                StickSource::Rc,
                IgnoredWhy::ReceiverResting
            )),
        "{ev:?}"
    );
    // A stick moved less than COM_RC_STICK_OV (30 % of half the travel) leaves it so.
    b.rc.as_mut().unwrap().channels_us[0] = 1640;
    b.run(0.1);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Gcs));
    // More, and the transmitter takes the sticks back, and keeps them when it rests again.
    b.rc.as_mut().unwrap().channels_us[0] = 1700;
    b.run(0.1);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Rc));
    let ev: Vec<_> = b.core.drain_events().collect();
    assert!(
        ev.contains(&Event::SticksIgnored(
            StickSource::Gcs,
            IgnoredWhy::ReceiverMoved
        )),
        "{ev:?}"
    );
    b.rc.as_mut().unwrap().channels_us[0] = 1500;
    b.run(0.1);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Rc));
    assert_eq!(b.core.telemetry().sticks.unwrap().roll, 0.0);
    // MANUAL_CONTROL stops (MAN_LOSS_T) and comes back: it flies again while the receiver rests.
    b.core.set_manual_control_age(Some(10.0));
    b.run(0.1);
    b.core.set_manual_control_age(Some(0.0));
    b.run(0.1);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Gcs));
    // No receiver: MANUAL_CONTROL alone, nothing ignored.
    b.rc = None;
    b.run(0.6);
    assert_eq!(b.core.telemetry().stick_source, Some(StickSource::Gcs));
    // COM_RC_IN_MODE 0: the receiver only.
    b.core
        .set_param(params::Param::COM_RC_IN_MODE, 0.0)
        .unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().stick_source, None);
}

#[test]
fn stick_source_rules_by_com_rc_in_mode() {
    use crate::flight::pilot::{Pilot, Sources};
    let p = ParamSet::default();
    let cfg = crate::manual::ManualConfig::from_params(&p);
    let rc = Some(RcInput::five([1500, 1500, 1500, 1000, 2000]));
    let both = |mode, flying| Sources {
        rc_fresh: true,
        gcs_fresh: true,
        rc_in_mode: mode,
        manual_flying: flying,
    };
    let fresh = |pilot: &mut Pilot| {
        pilot.gcs_sticks = Some(Sticks::CENTRED);
        pilot.gcs_sticks_age_s = Some(0.0);
    };
    // A receiver flying a manual mode when MANUAL_CONTROL comes keeps the sticks.
    let mut pilot = Pilot::new(cfg);
    fresh(&mut pilot);
    pilot.select(
        rc,
        Sources {
            gcs_fresh: false,
            ..both(2, true)
        },
    );
    let ev = pilot.select(rc, both(2, true));
    assert_eq!(pilot.stick_source, Some(StickSource::Rc));
    assert_eq!(
        ev[1],
        Some(Event::SticksIgnored(
            StickSource::Gcs,
            IgnoredWhy::ReceiverFlying
        ))
    );
    // COM_RC_IN_MODE 1: MANUAL_CONTROL only, the receiver named as ignored.
    let mut pilot = Pilot::new(cfg);
    fresh(&mut pilot);
    let ev = pilot.select(rc, both(1, false));
    assert_eq!(pilot.stick_source, Some(StickSource::Gcs));
    assert_eq!(
        ev[1],
        Some(Event::SticksIgnored(
            StickSource::Rc,
            IgnoredWhy::ManualControlOnly
        ))
    );
    // COM_RC_IN_MODE 3: the first keeps them, whichever it was.
    for first_rc in [true, false] {
        let mut pilot = Pilot::new(cfg);
        fresh(&mut pilot);
        let alone = Sources {
            rc_fresh: first_rc,
            gcs_fresh: !first_rc,
            ..both(3, false)
        };
        pilot.select(rc, alone);
        let ev = pilot.select(rc, both(3, false));
        let (kept, other) = if first_rc {
            (StickSource::Rc, StickSource::Gcs)
        } else {
            (StickSource::Gcs, StickSource::Rc)
        };
        assert_eq!(pilot.stick_source, Some(kept));
        assert_eq!(
            ev[1],
            Some(Event::SticksIgnored(other, IgnoredWhy::KeptFirst))
        );
    }
}

#[test]
fn failsafe_actions_read_px4_numbers() {
    assert_eq!(FailsafeAction::from_param(0.0), FailsafeAction::None);
    assert_eq!(FailsafeAction::from_param(1.0), FailsafeAction::Hold);
    assert_eq!(FailsafeAction::from_param(2.0), FailsafeAction::Return);
    assert_eq!(FailsafeAction::from_param(3.0), FailsafeAction::Land);
    assert_eq!(FailsafeAction::from_param(4.0), FailsafeAction::Land);
    assert_eq!(FailsafeAction::from_param(5.0), FailsafeAction::Kill);
}
