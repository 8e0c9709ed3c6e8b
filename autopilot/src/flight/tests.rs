//! The core as a whole, case by case: what no single stage can show.

#[path = "manual_tests.rs"]
mod manual;

#[path = "offboard_tests.rs"]
mod offboard;

/// A still, level vehicle: IMU every tick, range and magnetometer every 10 ms, a GPS fix
/// every 100 ms, the receiver at `throttle_us` with the arm switch up.
fn still(t_us: u64, lidar_m: f64, throttle_us: u16) -> crate::types::Sensors {
    use crate::types::{ImuSample, PositionFix, RcInput, Sensors};
    use nalgebra::Vector3;
    let i = t_us / 1000;
    Sensors {
        imu: Some(ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2),
            mag: i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
        }),
        lidar_range_m: i.is_multiple_of(10).then_some(lidar_m),
        position: i.is_multiple_of(100).then(PositionFix::default),
        rc: Some(RcInput::five([1500, 1500, 1500, throttle_us, 2000])),
    }
}

mod non_finite {
    use crate::flight::*;
    use crate::mission::PositionTarget;
    use crate::safety::finite::Stage;
    use crate::types::Sensors;
    use nalgebra::Vector3;
    use params::{ParamSet, Vehicle};

    fn sensors(t_us: u64, lidar_m: f64) -> Sensors {
        super::still(t_us, lidar_m, 1000)
    }

    /// A setpoint that got past the command checks (a runner bug, memory corruption) is
    /// caught before control: the named failsafe lands, and pulses stay finite.
    #[test]
    fn non_finite_setpoint_in_flight_is_the_named_landing_failsafe() {
        let mut c = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut t = 0u64;
        let mut lidar = 0.0;
        let step = |c: &mut FlightCore, t: &mut u64, lidar: f64| {
            *t += 1000;
            let act = c.step(&sensors(*t, lidar), *t);
            assert!(act.motor_pw_us.iter().all(|p| p.is_finite()), "{act:?}");
        };
        for _ in 0..4000 {
            step(&mut c, &mut t, 0.0);
        }
        c.command(Command::Arm, t).unwrap();
        c.command(Command::Takeoff { alt_m: Some(1.0) }, t).unwrap();
        for _ in 0..3000 {
            lidar = f64::min(lidar + 0.001, 1.0);
            step(&mut c, &mut t, lidar);
        }
        assert!(!c.land.landed);
        c.drain_events().for_each(drop);
        let mut bad = PositionTarget::hold(Vector3::zeros(), 0.0);
        bad.pos_ned_m.z = f64::NAN;
        c.offboard.set_internal(Setpoint::Position(bad));
        c.mode = Mode::Offboard;
        step(&mut c, &mut t, lidar);
        let events: Vec<_> = c.drain_events().collect();
        assert_eq!(events, vec![Event::NonFiniteLanding(Stage::Setpoint)]);
        assert_eq!(c.telemetry().mode, Mode::Land);
        assert_eq!(c.telemetry().last_non_finite, Some(Stage::Setpoint));
        assert_eq!(c.telemetry().non_finite_ticks, 1);
        assert!(c.telemetry().armed);
        // The land runner's setpoints are clean: no more non-finite ticks.
        for _ in 0..100 {
            step(&mut c, &mut t, lidar);
        }
        assert_eq!(c.telemetry().non_finite_ticks, 1);
        assert!(c.telemetry().target.pos_ned_m.iter().all(|v| v.is_finite()));
    }
}

/// Each refusal carries its code from where it is decided; the link sends that code as
/// COMMAND_ACK.result_param2, and nothing reads it back from the text.
mod refusal_codes {
    use crate::flight::*;
    use crate::mission::{Mission, MissionItem};
    use crate::types::Sensors;
    use link_protocol::RefusalReason as R;
    use nalgebra::Vector3;
    use params::{ParamSet, Vehicle};

    fn sensors(t_us: u64, lidar_m: f64) -> Sensors {
        super::still(t_us, lidar_m, 1000)
    }

    fn refused(c: &mut FlightCore, cmd: Command, t: u64) -> (RefusalKind, R, String) {
        let e = c.command(cmd.clone(), t).expect_err(&format!("{cmd:?}"));
        (e.kind, e.code(), e.text)
    }

    #[test]
    fn every_refusal_of_the_commander_carries_its_code() {
        use RefusalKind::{Denied, NotNow};
        let mut c = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut t = 0u64;
        let waypoints = Mission::new(vec![MissionItem::Waypoint {
            ned_m: Vector3::new(1.0, 0.0, -1.0),
            z_from_home: true,
            yaw_rad: None,
            hold_s: 0.0,
            acceptance_m: None,
        }])
        .unwrap();
        let hold = PositionTarget::hold(Vector3::zeros(), 0.0);
        let nan_takeoff = Command::Takeoff {
            alt_m: Some(f64::NAN),
        };
        // At once, before the estimator has converged.
        assert_eq!(refused(&mut c, Command::Arm, t).1, R::PrearmFailed);
        for _ in 0..4000 {
            t += 1000;
            c.step(&sensors(t, 0.0), t);
        }
        let disarmed = [
            (
                nan_takeoff.clone(),
                Denied,
                R::BadParameter,
                "Command denied:",
            ),
            (
                Command::Takeoff { alt_m: None },
                NotNow,
                R::Disarmed,
                "Takeoff denied: disarmed",
            ),
            (
                Command::Land,
                NotNow,
                R::NotFlying,
                "Land denied: not flying",
            ),
            (
                Command::Hold,
                NotNow,
                R::NotFlying,
                "Hold denied: not flying",
            ),
            (
                Command::Reposition(hold),
                NotNow,
                R::NotFlying,
                "Reposition denied: not flying",
            ),
            (
                Command::StartMission,
                Denied,
                R::NoMission,
                "Mission start denied: no mission",
            ),
            (
                Command::Offboard(Setpoint::Position(hold)),
                NotNow,
                R::Disarmed,
                "Offboard denied: disarmed",
            ),
            (
                Command::Mode(link_protocol::ModeRequest::Offboard),
                NotNow,
                R::NoSetpointStream,
                "Offboard denied: no setpoint stream",
            ),
        ];
        for (cmd, kind, code, text) in disarmed {
            let got = refused(&mut c, cmd, t);
            assert_eq!((got.0, got.1), (kind, code), "{}", got.2);
            assert!(got.2.starts_with(text), "{}", got.2);
        }
        c.command(Command::SetMission(waypoints.clone()), t)
            .unwrap();
        let got = refused(&mut c, Command::StartMission, t);
        assert_eq!((got.0, got.1), (NotNow, R::Disarmed), "{}", got.2);
        c.command(Command::Arm, t).unwrap();
        let got = refused(&mut c, Command::StartMission, t);
        assert_eq!(
            (got.0, got.1),
            (Denied, R::FirstItemNotTakeoff),
            "{}",
            got.2
        );
        let too_high = Command::Takeoff { alt_m: Some(500.0) };
        assert_eq!(refused(&mut c, too_high, t).1, R::BadParameter);

        // In flight, on a take-off mission.
        let mission = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Hold {
                duration_s: 30.0,
                at: None,
            },
        ])
        .unwrap();
        c.command(Command::SetMission(mission), t).unwrap();
        c.command(Command::StartMission, t).unwrap();
        let mut lidar = 0.0;
        for _ in 0..3000 {
            t += 1000;
            lidar = f64::min(lidar + 0.001, 1.0);
            c.step(&sensors(t, lidar), t);
        }
        assert!(!c.telemetry().landed, "{:?}", c.telemetry());
        let flying = [
            (Command::Takeoff { alt_m: None }, NotNow, R::InFlight),
            (Command::Disarm, Denied, R::InFlight),
            (Command::ClearMission, NotNow, R::MissionRunning),
            (Command::SetMission(waypoints), NotNow, R::MissionRunning),
        ];
        for (cmd, kind, code) in flying {
            let got = refused(&mut c, cmd, t);
            assert_eq!((got.0, got.1), (kind, code), "{}", got.2);
        }
    }
}

/// The thrust scale learns only clear of the ground: a touchdown the land detector
/// misses (in Stabilized it looks for a throttle below the deadzone) must not teach it
/// g per command, the audit's walk from 1 to 1.11 at 0.9 × hover.
mod thrust_scale_on_the_ground {
    use crate::flight::*;
    use crate::types::Sensors;
    use link_protocol::ModeRequest;

    use params::{ParamSet, Vehicle};

    fn sensors(t_us: u64, lidar_m: f64, throttle_us: u16) -> Sensors {
        super::still(t_us, lidar_m, throttle_us)
    }

    #[test]
    fn a_missed_touchdown_in_stabilized_leaves_the_scale_where_it_was() {
        let mut c = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut t = 0u64;
        let mut run = |c: &mut FlightCore, ms: u32, lidar: &mut dyn FnMut() -> f64, thr: u16| {
            for _ in 0..ms {
                t += 1000;
                let l = lidar();
                c.step(&sensors(t, l, thr), t);
            }
            t
        };
        run(&mut c, 4000, &mut || 0.0, 1000);
        let t0 = run(&mut c, 1, &mut || 0.0, 1000);
        c.command(Command::Mode(ModeRequest::Stabilized), t0)
            .unwrap();
        c.command(Command::Arm, t0).unwrap();
        // Up on the throttle: the range finder climbs to 1 m and take-off is detected.
        let mut up = 0.0;
        run(
            &mut c,
            1500,
            &mut || {
                up = f64::min(up + 0.001, 1.0);
                up
            },
            1600,
        );
        assert!(!c.telemetry().landed, "{:?}", c.telemetry());
        // Set down at 0.46 throttle, above the deadzone: about 0.93 × hover, in the
        // learning band, and not "descending", so the detector keeps it airborne.
        let mut down = 1.0;
        run(
            &mut c,
            2000,
            &mut || {
                down = f64::max(down - 0.0005, 0.0);
                down
            },
            1460,
        );
        run(&mut c, 1000, &mut || 0.0, 1460);
        assert!(c.telemetry().alt_m < 0.05, "{}", c.telemetry().alt_m);
        assert!(
            !c.telemetry().landed,
            "the detector missed it, as in the audit"
        );
        let before = c.telemetry().thrust_scale;
        run(&mut c, 5000, &mut || 0.0, 1460);
        let after = c.telemetry().thrust_scale;
        assert!(c.telemetry().armed && !c.telemetry().landed);
        assert!((after - before).abs() < 1e-9, "{before} -> {after}");
    }
}

/// Faults past `finite::sanitize` (a diverged or corrupted filter state): each guard of the
/// core is the one that catches its fault, so removing any of them fails a test here.
mod guards {
    use crate::flight::*;
    use crate::safety::finite::Stage;
    use crate::types::Sensors;
    use nalgebra::Vector2;
    use params::{ParamSet, Vehicle};

    fn sensors(t_us: u64, lidar_m: f64) -> Sensors {
        super::still(t_us, lidar_m, 1000)
    }

    /// Armed and holding at 1 m (the LIDAR ramped as a take-off would read it); µs now.
    fn holding() -> (FlightCore, u64) {
        let mut c = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut t = 0u64;
        for _ in 0..4000 {
            t += 1000;
            c.step(&sensors(t, 0.0), t);
        }
        c.command(Command::Arm, t).unwrap();
        c.command(Command::Takeoff { alt_m: Some(1.0) }, t).unwrap();
        let mut lidar = 0.0;
        for _ in 0..3000 {
            t += 1000;
            lidar = f64::min(lidar + 0.001, 1.0);
            c.step(&sensors(t, lidar), t);
        }
        assert!(!c.land.landed && c.telemetry().armed);
        assert_eq!(c.telemetry().non_finite_ticks, 0);
        c.drain_events().for_each(drop);
        (c, t)
    }

    fn finite_pulses(act: &crate::types::Actuators) -> bool {
        act.motor_pw_us.iter().all(|p| p.is_finite())
    }

    /// A NaN in the filter's state never leaves it by itself: `Sensing::nav_finite` must see
    /// it and start the filter again, and name the estimator as the stage.
    #[test]
    fn a_poisoned_navigator_is_restarted_and_named_the_estimator() {
        let (mut c, mut t) = holding();
        c.sense
            .nav
            .inject_position_fault(Vector2::new(f64::NAN, 0.0));
        assert!(c.sense.nav.pos_ned_m().x.is_nan(), "the fault is injected");
        t += 1000;
        let act = c.step(&sensors(t, 1.0), t);
        assert!(finite_pulses(&act), "{act:?}");
        // The restarted filter has no position until the next fix: that is reported too.
        let events: Vec<_> = c.drain_events().collect();
        let named: Vec<_> = events
            .iter()
            .filter(|e| matches!(e, Event::NonFiniteLanding(_)))
            .collect();
        assert_eq!(
            named,
            [&Event::NonFiniteLanding(Stage::Estimator)],
            "{events:?}"
        );
        assert_eq!(c.telemetry().last_non_finite, Some(Stage::Estimator));
        // Started again: finite from this tick on, and the later ticks are clean.
        for _ in 0..200 {
            assert!(c.sense.nav.pos_ned_m().iter().all(|v| v.is_finite()));
            t += 1000;
            let act = c.step(&sensors(t, 1.0), t);
            assert!(finite_pulses(&act), "{act:?}");
        }
        assert_eq!(c.telemetry().non_finite_ticks, 1);
    }

    /// A finite but diverged state (the largest position a float holds) passes the
    /// navigator's check and every input check, and overflows in the position loop: only
    /// `Control::guard_output` stands between that and the mixer.
    #[test]
    fn a_diverged_navigator_overflowing_the_controllers_is_caught_before_the_mixer() {
        let (mut c, mut t) = holding();
        c.sense
            .nav
            .inject_position_fault(Vector2::new(f64::MAX, 0.0));
        assert!(c.sense.nav.pos_ned_m().iter().all(|v| v.is_finite()));
        t += 1000;
        let act = c.step(&sensors(t, 1.0), t);
        assert!(finite_pulses(&act), "{act:?}");
        let events: Vec<_> = c.drain_events().collect();
        assert_eq!(events, vec![Event::NonFiniteLanding(Stage::Torque)]);
        assert_eq!(c.telemetry().last_non_finite, Some(Stage::Torque));
        assert_eq!(c.telemetry().mode, Mode::Land);
        // Level-neutral at hover: the four pulses equal.
        let pw = act.motor_pw_us;
        assert!(pw.iter().all(|p| (p - pw[0]).abs() < 1e-9), "{pw:?}");
    }
}
