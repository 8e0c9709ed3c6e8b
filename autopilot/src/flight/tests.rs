//! The core as a whole, case by case: what no single stage can show.

#[path = "manual_tests.rs"]
mod manual;

#[path = "offboard_tests.rs"]
mod offboard;

#[path = "fence_tests.rs"]
mod fence;

/// A core with the default vehicle and these parameters set by name.
fn core_with(params: &[(&str, f64)]) -> crate::flight::FlightCore {
    let mut p = params::ParamSet::default();
    for (n, v) in params {
        p.set_by_name(n, *v).unwrap();
    }
    crate::flight::FlightCore::new(params::Vehicle::default(), p).unwrap()
}

/// A still, level vehicle: IMU every tick, range and magnetometer every 10 ms, a GPS fix
/// every 100 ms, the receiver at `throttle_us` with the arm switch up.
fn still(t_us: u64, lidar_m: f64, throttle_us: u16) -> crate::types::Sensors {
    use crate::types::{ImuSample, PositionFix, RcInput, Sensors};
    use nalgebra::Vector3;
    let i = t_us / 1000;
    Sensors {
        imu: Some(ImuSample::level(
            i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
        )),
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
        // A waypoint first takes off by itself (mission_commands below); a delay cannot.
        let delay_first = Mission::new(vec![MissionItem::Delay { delay_s: 1.0 }]).unwrap();
        c.command(Command::SetMission(delay_first), t).unwrap();
        let got = refused(&mut c, Command::StartMission, t);
        assert_eq!(
            (got.0, got.1, got.2.as_str()),
            (
                Denied,
                R::FirstItemNotTakeoff,
                "Mission start denied: on the ground and item 0 is neither a take-off nor a waypoint"
            ),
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

    /// A finite but diverged state (the largest velocity a float holds) passes the
    /// navigator's check and every input check, and overflows in the position loop: only
    /// `Control::guard_output` stands between that and the mixer. (The largest position
    /// no longer overflows: the position term is bounded, see the next test.)
    #[test]
    fn a_diverged_navigator_overflowing_the_controllers_is_caught_before_the_mixer() {
        let (mut c, mut t) = holding();
        c.sense
            .nav
            .inject_velocity_fault(Vector2::new(f64::MAX, 0.0));
        assert!(c.sense.nav.vel_ned_m_s().iter().all(|v| v.is_finite()));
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

    /// The largest position a float holds is a bounded position term, toward the setpoint.
    #[test]
    fn a_diverged_position_asks_a_bounded_tilt_toward_the_setpoint() {
        let (mut c, mut t) = holding();
        c.sense
            .nav
            .inject_position_fault(Vector2::new(f64::MAX, 0.0));
        t += 1000;
        let act = c.step(&sensors(t, 1.0), t);
        assert!(finite_pulses(&act), "{act:?}");
        let q_ref = c.telemetry().q_ref;
        let lean = q_ref * -Vector3::z();
        // Leaning back south, no further than the 25° tilt limit.
        assert!(lean.x < -0.01, "{lean}");
        assert!(lean.z < -(25f64.to_radians().cos()) + 1e-9, "{lean}");
    }
}

/// Missions as PX4 flies them for MAVSDK: the take-off before a waypoint, pause and resume,
/// and the DO_CHANGE_SPEED and CONDITION_YAW commands.
mod mission_commands {
    use crate::flight::*;
    use crate::mission::{
        Mission, MissionItem, MissionProgress, MissionState, PositionTarget, SpeedChange,
        YawDirection,
    };
    use link_protocol::{ModeRequest, RefusalReason as R};
    use nalgebra::Vector3;
    use params::{ParamSet, Vehicle};

    struct Sim {
        c: FlightCore,
        t: u64,
        lidar: f64,
    }

    impl Sim {
        /// Converged at rest on the ground, disarmed.
        fn new() -> Self {
            let mut s = Sim {
                c: FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap(),
                t: 0,
                lidar: 0.0,
            };
            s.run(4000, 0.0);
            s
        }

        /// `ms` ticks with the range finder moving toward `to_m` at 1 m/s.
        fn run(&mut self, ms: u32, to_m: f64) {
            for _ in 0..ms {
                self.t += 1000;
                self.lidar += (to_m - self.lidar).clamp(-0.001, 0.001);
                self.c.step(&super::still(self.t, self.lidar, 1000), self.t);
            }
        }

        fn cmd(&mut self, cmd: Command) -> Result<(), Refusal> {
            self.c.command(cmd, self.t)
        }

        /// Armed and 1 m up after a take-off command, holding.
        fn airborne() -> Self {
            let mut s = Sim::new();
            s.cmd(Command::Arm).unwrap();
            s.cmd(Command::Takeoff { alt_m: Some(1.0) }).unwrap();
            s.run(3000, 1.0);
            assert!(!s.c.telemetry().landed);
            s.cmd(Command::Hold).unwrap();
            s.c.drain_events().for_each(drop);
            s
        }
    }

    #[test]
    fn arming_waits_for_the_gyro_bias_and_the_tilt_at_rest_and_names_it() {
        let mut s = Sim {
            c: FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap(),
            t: 0,
            lidar: 0.0,
        };
        // Rest is found 1.5 s after power-on; arming waits 0.5 s more, for the tilt.
        s.run(1700, 0.0);
        let e = s.cmd(Command::Arm).unwrap_err();
        assert_eq!(
            e.text,
            "Arming denied: gyro bias still being learned (keep the vehicle still)"
        );
        s.run(400, 0.0);
        s.cmd(Command::Arm).unwrap();
    }

    #[test]
    fn arming_waits_for_the_gps_home_survey_and_names_it() {
        let mut s = Sim::new();
        s.c.set_home_survey(true);
        let e = s.cmd(Command::Arm).unwrap_err();
        assert_eq!(
            e.text,
            "Arming denied: GPS home survey under way (the first good fixes are averaged)"
        );
        assert!(!s.c.telemetry().armed);
        s.c.set_home_survey(false);
        s.cmd(Command::Arm).unwrap();
    }

    fn waypoint(n: f64, e: f64, up: f64) -> MissionItem {
        MissionItem::Waypoint {
            ned_m: Vector3::new(n, e, -up),
            z_from_home: true,
            yaw_rad: None,
            hold_s: 0.0,
            acceptance_m: None,
        }
    }

    #[test]
    fn a_waypoint_mission_on_the_ground_takes_off_to_it_first_and_says_so() {
        let mut s = Sim::new();
        let m = Mission::new(vec![waypoint(2.0, 0.0, 1.5), waypoint(0.0, 0.0, 1.5)]).unwrap();
        s.cmd(Command::SetMission(m)).unwrap();
        let e = s.cmd(Command::StartMission).unwrap_err();
        assert_eq!(
            (e.code(), e.text.as_str()),
            (R::Disarmed, "Mission start denied: disarmed")
        );
        s.cmd(Command::Arm).unwrap();
        s.c.drain_events().for_each(drop);
        s.cmd(Command::StartMission).unwrap();
        let events: Vec<_> = s.c.drain_events().collect();
        assert_eq!(
            events,
            vec![Event::MissionTakeoff {
                alt_m: 1.5,
                before: 0
            }]
        );
        s.run(500, 0.5);
        let t = s.c.telemetry();
        assert_eq!(
            (t.mode, t.mission_current, t.mission_state),
            (Mode::Mission, 0, MissionState::Active)
        );
        // Straight up over the take-off point, 0.5 m/s (MIS_CLIMB_SPEED).
        assert!(
            t.target.pos_ned_m.xy().norm() < 1e-9,
            "{}",
            t.target.pos_ned_m
        );
        assert!(t.target.pos_ned_m.z < -0.1, "{}", t.target.pos_ned_m);

        // Below MIS_TAKEOFF_ALT (0.4 m) it climbs to MIS_TAKEOFF_ALT.
        let mut s = Sim::new();
        let low = Mission::new(vec![waypoint(1.0, 0.0, 0.2)]).unwrap();
        s.cmd(Command::SetMission(low)).unwrap();
        s.cmd(Command::Arm).unwrap();
        s.c.drain_events().for_each(drop);
        s.cmd(Command::StartMission).unwrap();
        let alt = match s.c.drain_events().next() {
            Some(Event::MissionTakeoff { alt_m, .. }) => alt_m,
            other => panic!("{other:?}"),
        };
        assert!((alt - 0.4).abs() < 1e-6, "{alt}");
    }

    fn paused_mission() -> (Sim, Mission) {
        let mut s = Sim::airborne();
        let m = Mission::new(vec![
            MissionItem::ChangeSpeed {
                speed_type: 1,
                speed: SpeedChange::Set(1.0),
            },
            MissionItem::Delay { delay_s: 30.0 },
            waypoint(0.0, 0.0, 1.0),
        ])
        .unwrap();
        s.cmd(Command::SetMission(m.clone())).unwrap();
        s.cmd(Command::StartMission).unwrap();
        s.run(100, 1.0);
        let reached: Vec<_> = s.c.drain_events().collect();
        assert_eq!(reached, vec![Event::MissionItemReached(0)]);
        assert_eq!(
            s.c.mission_progress(),
            MissionProgress {
                current: 1,
                state: MissionState::Active
            }
        );
        (s, m)
    }

    #[test]
    fn hold_pauses_the_mission_and_a_start_resumes_its_item() {
        let (mut s, _) = paused_mission();
        s.cmd(Command::Mode(ModeRequest::Hold)).unwrap();
        s.run(10, 1.0);
        assert_eq!(s.c.mission_progress().state, MissionState::Paused);
        assert_eq!(s.c.telemetry().mission_current, 1);
        s.run(1000, 1.0);
        s.cmd(Command::Mode(ModeRequest::Mission)).unwrap();
        s.run(100, 1.0);
        // Item 1 again, not 0: no second reached for the speed item.
        assert_eq!(
            s.c.mission_progress(),
            MissionProgress {
                current: 1,
                state: MissionState::Active
            }
        );
        assert_eq!(s.c.drain_events().count(), 0);
        // A start while flying it changes nothing.
        s.cmd(Command::StartMission).unwrap();
        assert_eq!(s.c.mission_progress().current, 1);
    }

    #[test]
    fn pause_continue_pauses_in_place_and_continues_the_item() {
        let (mut s, _) = paused_mission();
        let here = s.c.telemetry().target.pos_ned_m;
        s.cmd(Command::PauseContinue { resume: false }).unwrap();
        s.run(10, 1.0);
        let t = s.c.telemetry();
        assert_eq!(
            (t.mode, t.mission_state),
            (Mode::Hold, MissionState::Paused)
        );
        assert!(
            (t.target.pos_ned_m.xy() - here.xy()).norm() < 0.05,
            "{}",
            t.target.pos_ned_m
        );
        s.cmd(Command::PauseContinue { resume: true }).unwrap();
        s.run(10, 1.0);
        let t = s.c.telemetry();
        assert_eq!(
            (t.mode, t.mission_current, t.mission_state),
            (Mode::Mission, 1, MissionState::Active)
        );
        // Nothing paused: continue is refused, with the reason.
        s.cmd(Command::Hold).unwrap();
        s.cmd(Command::ClearMission).unwrap();
        let e = s.cmd(Command::PauseContinue { resume: true }).unwrap_err();
        assert_eq!(e.text, "Continue denied: no mission paused in Hold");
    }

    #[test]
    fn a_changed_speed_flies_the_reposition_as_a_leg_at_that_speed() {
        let mut s = Sim::airborne();
        let start = s.c.telemetry().target.pos_ned_m;
        let goal = start + Vector3::new(4.0, 0.0, 0.0);
        // Without a speed the reposition is a step, as before.
        s.cmd(Command::Reposition(PositionTarget::hold(goal, 0.0)))
            .unwrap();
        s.run(10, 1.0);
        assert!((s.c.telemetry().target.pos_ned_m - goal).norm() < 1e-9);
        s.cmd(Command::Reposition(PositionTarget::hold(start, 0.0)))
            .unwrap();
        s.run(10, 1.0);
        let e = s
            .cmd(Command::ChangeSpeed {
                speed_type: 1,
                speed: SpeedChange::Set(20.0),
            })
            .unwrap_err();
        assert_eq!(
            (e.code(), e.text.as_str()),
            (
                R::BadParameter,
                "Speed change denied: 20 m/s is outside (0, 10] (-1 no change, -2 default)"
            )
        );
        s.cmd(Command::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Set(1.5),
        })
        .unwrap();
        s.cmd(Command::Reposition(PositionTarget::hold(goal, 0.0)))
            .unwrap();
        // 1 m/s² to 1.5 m/s: 1.5 s, 1.125 m; then 1.5 m/s. The acceleration ramps in over
        // 0.5 s (MPC_JERK_AUTO 2), which puts the leg a quarter second behind: 2.625 − 0.375.
        s.run(2500, 1.0);
        let t = s.c.telemetry();
        assert_eq!(t.mode, Mode::Hold);
        let flown = (t.target.pos_ned_m - start).x;
        assert!((flown - 2.25).abs() < 0.01, "{flown}");
        assert!(
            (t.target.vel_ned_m_s.x - 1.5).abs() < 1e-9,
            "{}",
            t.target.vel_ned_m_s
        );
        // Back to the default: the next reposition is a step again.
        s.cmd(Command::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Default,
        })
        .unwrap();
        s.cmd(Command::Reposition(PositionTarget::hold(start, 0.0)))
            .unwrap();
        s.run(10, 1.0);
        assert!((s.c.telemetry().target.pos_ned_m - start).norm() < 1e-9);
    }

    #[test]
    fn condition_yaw_turns_in_place_at_its_rate_in_hold() {
        let mut s = Sim::new();
        let yaw = Command::Yaw {
            angle_rad: 90f64.to_radians(),
            rate_rad_s: Some(30f64.to_radians()),
            direction: YawDirection::Shortest,
            relative: false,
        };
        let e = s.cmd(yaw.clone()).unwrap_err();
        assert_eq!(
            (e.code(), e.text.as_str()),
            (R::NotFlying, "Yaw denied: not flying")
        );
        let mut s = Sim::airborne();
        let here = s.c.telemetry().target;
        s.cmd(yaw).unwrap();
        // The setpoint turns at 30 deg/s; the flown heading follows within MIS_YAW_ACC
        // (30 deg/s², so 0.5 s behind): 45 deg after 2 s, 90 after 4 s.
        s.run(2000, 1.0);
        let t = s.c.telemetry();
        assert_eq!(t.mode, Mode::Hold);
        let turned = (t.target.yaw_rad - here.yaw_rad).to_degrees();
        assert!((turned - 45.0).abs() < 1.0, "{turned}");
        assert!((t.target.pos_ned_m - here.pos_ned_m).norm() < 1e-9);
        s.run(2500, 1.0);
        let turned = (s.c.telemetry().target.yaw_rad - here.yaw_rad).to_degrees();
        assert!((turned - 90.0).abs() < 0.5, "{turned}");
        // Not in a manual mode.
        s.cmd(Command::Mode(ModeRequest::Altitude)).unwrap();
        let e = s
            .cmd(Command::Yaw {
                angle_rad: 0.0,
                rate_rad_s: None,
                direction: YawDirection::Shortest,
                relative: true,
            })
            .unwrap_err();
        assert_eq!(
            e.text,
            "Yaw denied: turns only in Hold or Mission (now Altitude)"
        );
    }
}

/// The horizontal filter's accelerometer bias (the estimate's tilt error times g, mostly)
/// is asked for on top of the position loop's command: 0.0981 m/s² north tilts the thrust
/// 0.01 rad further north, so that the true acceleration is the command's, up to a limit.
#[test]
fn the_horizontal_filters_bias_is_asked_for_on_top_of_the_command() {
    use super::control::ControlInput;
    use super::types::Setpoint;
    use crate::mission::PositionTarget;
    use nalgebra::{UnitQuaternion, Vector2, Vector3};
    let mut c = core_with(&[]);
    let hold = PositionTarget::hold(Vector3::zeros(), 0.0);
    let mut input = ControlInput {
        attitude: UnitQuaternion::identity(),
        rate_rad_s: Vector3::zeros(),
        pos_ned_m: Vector3::zeros(),
        vel_ned_m_s: Vector3::zeros(),
        dt_s: 0.001,
        airborne: true,
        mass_kg: c.vehicle.mass_kg,
        accel_bias_ne_m_s2: Vector2::zeros(),
        last_target: hold,
    };
    let thrust_axis = |c: &mut crate::flight::FlightCore, input: &ControlInput| {
        let tick = c.tick;
        c.ctl
            .run(Some(&Setpoint::Position(hold)), input, &tick)
            .q_ref
            * -Vector3::z()
    };
    let level = thrust_axis(&mut c, &input);
    input.accel_bias_ne_m_s2 = Vector2::new(0.0981, 0.0);
    let tilted = thrust_axis(&mut c, &input);
    assert!(level.xy().norm() < 1e-9, "{level}");
    assert!(
        (tilted.x - 0.01).abs() < 1e-4 && tilted.y.abs() < 1e-9,
        "{tilted}"
    );
    // A bias learned from a bad fix is fed forward only up to 0.4 m/s² (0.0408 rad), in
    // its own direction; a non-finite one not at all.
    input.accel_bias_ne_m_s2 = Vector2::new(0.0, -3.0);
    let limited = thrust_axis(&mut c, &input);
    assert!(
        (limited.y + 0.4 / 9.81).abs() < 1e-3 && limited.x.abs() < 1e-9,
        "{limited}"
    );
    input.accel_bias_ne_m_s2 = Vector2::new(f64::NAN, 0.0);
    let ignored = thrust_axis(&mut c, &input);
    assert!(ignored.xy().norm() < 1e-9, "{ignored}");
}
