//! Offboard through the whole core, without physics: the mode's gate and its refusals,
//! and the loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) case by case.

use crate::flight::*;
use crate::types::{ImuSample, PositionFix, RcInput, Sensors};
use link_protocol::setpoint::{AttitudeSetpoint, RateSetpoint, TargetSetpoint};
use link_protocol::{ModeRequest, RefusalReason as R};
use nalgebra::{UnitQuaternion, Vector3};

struct Bench {
    core: FlightCore,
    t_us: u64,
    lidar_m: f64,
    rc: bool,
    fix: bool,
    /// Stream a setpoint every 50 ms (20 Hz, as MAVSDK does).
    stream: Option<OffboardSetpoint>,
}

fn hold_at(z: f64) -> OffboardSetpoint {
    OffboardSetpoint::Target(TargetSetpoint {
        pos_ned_m: Vector3::new(0.0, 0.0, z),
        vel_ned_m_s: Vector3::repeat(f64::NAN),
        acc_ned_m_s2: Vector3::repeat(f64::NAN),
        yaw_rad: Some(0.0),
        yaw_rate_rad_s: None,
    })
}

impl Bench {
    fn new(params: &[(&str, f64)]) -> Self {
        let mut b = Bench {
            core: super::core_with(params),
            t_us: 0,
            lidar_m: 0.0,
            rc: true,
            fix: true,
            stream: None,
        };
        b.run(4.0);
        b
    }

    /// Steps `s` seconds; the wall clock is the vehicle's here. The range finder climbs
    /// toward `lidar_m` as a take-off would.
    fn run(&mut self, s: f64) {
        for _ in 0..(s * 1000.0).round() as u64 {
            self.t_us += 1000;
            let i = self.t_us / 1000;
            if let Some(sp) = self.stream.filter(|_| i.is_multiple_of(50)) {
                self.core.offboard_setpoint(sp, self.t_us);
            }
            self.core.set_offboard_clock(self.t_us);
            let sensors = Sensors {
                imu: Some(ImuSample::level(
                    i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
                )),
                lidar_range_m: i.is_multiple_of(10).then_some(self.lidar_m),
                position: (self.fix && i.is_multiple_of(100)).then(PositionFix::default),
                rc: (self.rc && i.is_multiple_of(20))
                    .then(|| RcInput::five([1500, 1500, 1500, 1000, 2000])),
            };
            self.core.step(&sensors, self.t_us);
        }
    }

    fn cmd(&mut self, c: Command) -> Result<(), Refusal> {
        self.core.command(c, self.t_us)
    }

    /// Armed, taken off and holding 1 m up, streaming a hold there.
    fn flying(params: &[(&str, f64)]) -> Self {
        let mut b = Bench::new(params);
        b.cmd(Command::Arm).unwrap();
        b.cmd(Command::Takeoff { alt_m: Some(1.0) }).unwrap();
        for _ in 0..100 {
            b.lidar_m = (b.lidar_m + 0.01).min(1.0);
            b.run(0.03);
        }
        assert!(!b.core.telemetry().landed, "{:?}", b.core.telemetry());
        b.stream = Some(hold_at(-1.0));
        b.run(0.5);
        b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap();
        b.run(0.01);
        assert_eq!(b.core.telemetry().mode, Mode::Offboard);
        b.core.drain_events().for_each(drop);
        b
    }

    /// Stops the stream and returns when the loss failsafe fired, s after the last
    /// setpoint, and the event.
    fn lose_stream(&mut self) -> (f64, Event) {
        self.stream = None;
        let last_us = self.t_us - self.t_us % 50_000;
        for _ in 0..3000 {
            self.run(0.001);
            let lost = self
                .core
                .drain_events()
                .find(|e| matches!(e, Event::OffboardLost(..)));
            if let Some(e) = lost {
                return ((self.t_us - last_us) as f64 * 1e-6, e);
            }
        }
        panic!("no loss failsafe in 3 s");
    }
}

#[test]
fn offboard_needs_a_live_stream_and_a_position_estimate_for_a_position_setpoint() {
    use RefusalKind::NotNow;
    let mut b = Bench::new(&[]);
    let e = b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap_err();
    assert_eq!((e.kind, e.code()), (NotNow, R::NoSetpointStream), "{e}");
    assert!(
        e.text.starts_with("Offboard denied: no setpoint stream"),
        "{e}"
    );
    // A setpoint every 0.8 s is no stream (1.25 Hz), however fresh the last one.
    b.stream = Some(hold_at(-1.0));
    b.run(0.06);
    b.stream = None;
    b.run(0.74);
    b.stream = Some(hold_at(-1.0));
    b.run(0.06);
    b.stream = None;
    let e = b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap_err();
    assert_eq!(e.code(), R::NoSetpointStream, "{e}");
    // Without a position fix for COM_POS_FS_DELAY a position setpoint is refused...
    b.fix = false;
    b.stream = Some(hold_at(-1.0));
    b.run(1.5);
    let e = b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap_err();
    assert_eq!((e.kind, e.code()), (NotNow, R::Other), "{e}");
    assert!(
        e.text.starts_with("Offboard denied: no position estimate"),
        "{e}"
    );
    // ...and an attitude setpoint is not: it needs none.
    b.stream = Some(OffboardSetpoint::Attitude(AttitudeSetpoint {
        q: UnitQuaternion::identity(),
        thrust: 0.3,
        yaw_rate_rad_s: 0.0,
    }));
    b.run(0.2);
    b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Offboard);
    // Chosen on the ground, it arms into Offboard (PX4); stopping it (Hold) leaves it.
    b.cmd(Command::Arm).unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Offboard);
    assert!(b.core.offboard_flies_attitude());
    b.cmd(Command::Disarm).unwrap();
    b.cmd(Command::Mode(ModeRequest::Hold)).unwrap();
    b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Idle);
}

#[test]
fn a_rate_setpoint_is_echoed_as_flown_and_other_setpoints_have_no_rates() {
    let mut b = Bench::flying(&[]);
    assert_eq!(b.core.offboard_rates(), None, "a position setpoint");
    let rates = |x: f64, z: f64| {
        OffboardSetpoint::Rates(RateSetpoint {
            rate_rad_s: Vector3::new(x, 0.0, z),
            thrust: 0.5,
        })
    };
    b.stream = Some(rates(0.0, 0.5));
    b.run(0.1);
    assert_eq!(b.core.offboard_rates(), Some(Vector3::new(0.0, 0.0, 0.5)));
    // Past the limit it flies, and says, the limit.
    b.stream = Some(rates(10.0, -10.0));
    b.run(0.1);
    let max = crate::flight::offboard::MAX_RATE_RAD_S;
    assert_eq!(b.core.offboard_rates(), Some(Vector3::new(max, 0.0, -max)));
    b.stream = Some(OffboardSetpoint::Attitude(AttitudeSetpoint {
        q: UnitQuaternion::identity(),
        thrust: 0.5,
        yaw_rate_rad_s: 0.0,
    }));
    b.run(0.1);
    assert!(b.core.offboard_flies_attitude());
    assert_eq!(b.core.offboard_rates(), None, "an attitude setpoint");
}

#[test]
fn a_streamed_position_is_flown_and_the_stream_keeps_offboard_alive() {
    let mut b = Bench::flying(&[]);
    b.stream = Some(hold_at(-2.5));
    b.run(2.0);
    let t = b.core.telemetry();
    assert_eq!(t.mode, Mode::Offboard);
    assert_eq!(t.target.pos_ned_m, Vector3::new(0.0, 0.0, -2.5));
    assert!(!b
        .core
        .drain_events()
        .any(|e| matches!(e, Event::OffboardLost(..))));
}

#[test]
fn a_lost_stream_flies_position_with_sticks_after_com_of_loss_t() {
    let mut b = Bench::flying(&[]);
    let (after_s, e) = b.lose_stream();
    // Lost once its age passes COM_OF_LOSS_T (1 s): within a tick and a stream period.
    assert!((1.0..=1.06).contains(&after_s), "{after_s}");
    assert_eq!(
        e,
        Event::OffboardLost(OffboardLossAction::Position, Mode::Position)
    );
    assert_eq!(b.core.telemetry().mode, Mode::Position);
}

#[test]
fn com_of_loss_t_sets_when_the_stream_counts_as_lost() {
    let mut b = Bench::flying(&[("COM_OF_LOSS_T", 0.3)]);
    let (after_s, _) = b.lose_stream();
    assert!((0.3..=0.36).contains(&after_s), "{after_s}");
}

#[test]
fn com_obl_rc_act_land_return_and_hold_as_set() {
    for (act, action, mode) in [
        (1.0, OffboardLossAction::Altitude, Mode::Altitude),
        (2.0, OffboardLossAction::Stabilized, Mode::Stabilized),
        (3.0, OffboardLossAction::Return, Mode::Rtl),
        (4.0, OffboardLossAction::Land, Mode::Land),
        (5.0, OffboardLossAction::Hold, Mode::Hold),
    ] {
        let mut b = Bench::flying(&[("COM_OBL_RC_ACT", act)]);
        let (_, e) = b.lose_stream();
        assert_eq!(e, Event::OffboardLost(action, mode), "COM_OBL_RC_ACT {act}");
        assert_eq!(b.core.telemetry().mode, mode);
    }
}

#[test]
fn without_sticks_a_manual_loss_action_holds() {
    let mut b = Bench::flying(&[("COM_RC_REQ", 0.0)]);
    b.rc = false;
    b.run(0.6);
    assert_eq!(b.core.telemetry().stick_source, None);
    b.core.drain_events().for_each(drop);
    let (_, e) = b.lose_stream();
    assert_eq!(
        e,
        Event::OffboardLost(OffboardLossAction::Position, Mode::Hold)
    );
}

#[test]
fn on_the_ground_a_lost_stream_leaves_offboard_for_hold() {
    let mut b = Bench::new(&[]);
    b.stream = Some(hold_at(-1.0));
    b.run(0.5);
    b.cmd(Command::Mode(ModeRequest::Offboard)).unwrap();
    b.run(0.01);
    let (_, e) = b.lose_stream();
    assert_eq!(
        e,
        Event::OffboardLost(OffboardLossAction::Position, Mode::Idle)
    );
}
