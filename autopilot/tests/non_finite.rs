//! Property tests: NaN, ±∞ and huge values injected into every sensor field and every
//! command field never reach the motors, and the vehicle flies on once good data returns.
//! The vehicle is on synthetic sensors that read a still hover at 1 m (LIDAR 1 m, IMU at
//! rest), after a take-off the LIDAR ramp made it detect.

use autopilot::flight::{Command, FlightCore, Mode, RefusalKind, Setpoint};
use autopilot::mission::PositionTarget;
use autopilot::safety::KillReason;
use autopilot::{ImuSample, PositionFix, RcInput, Sensors};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use proptest::prelude::*;

struct Bench {
    core: FlightCore,
    t_us: u64,
    lidar_m: f64,
}

/// Which sensor field a fault goes into.
#[derive(Clone, Copy, Debug)]
enum Field {
    Gyro(usize),
    Accel(usize),
    Mag(usize),
    Lidar,
    Pos(usize),
    Vel(usize),
}

impl Bench {
    fn sensors(&self) -> Sensors {
        let i = self.t_us / 1000;
        Sensors {
            imu: Some(ImuSample::level(
                i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
            )),
            lidar_range_m: i.is_multiple_of(10).then_some(self.lidar_m),
            position: i.is_multiple_of(100).then(PositionFix::default),
            rc: i
                .is_multiple_of(20)
                .then_some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
        }
    }

    /// One 1 kHz tick with an optional fault; checks the pulses.
    fn tick(&mut self, fault: Option<(Field, f64)>) -> [f64; 4] {
        self.t_us += 1000;
        let mut s = self.sensors();
        if let Some((field, v)) = fault {
            // A fault arrives with a sample of that source, as a bad bus read would.
            let imu = s.imu.get_or_insert_with(Default::default);
            match field {
                Field::Gyro(k) => imu.gyro_rad_s[k] = v,
                Field::Accel(k) => imu.accel_m_s2[k] = v,
                Field::Mag(k) => imu.mag.get_or_insert(Vector3::new(0.5, 0.0, 0.866))[k] = v,
                Field::Lidar => s.lidar_range_m = Some(v),
                Field::Pos(k) => s.position.get_or_insert_with(Default::default).pos_ned_m[k] = v,
                Field::Vel(k) => s.position.get_or_insert_with(Default::default).vel_ned_m_s[k] = v,
            }
        }
        let act = self.core.step(&s, self.t_us);
        for pw in act.motor_pw_us {
            assert!(
                pw.is_finite() && (1000.0..=2000.0).contains(&pw),
                "pulse {pw} at t = {} µs, fault {fault:?}",
                self.t_us
            );
        }
        act.motor_pw_us
    }

    fn run(&mut self, s: f64) {
        for _ in 0..(s * 1000.0) as u64 {
            self.tick(None);
        }
    }

    /// Converged and armed, on the ground.
    fn armed() -> Self {
        let core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        let mut b = Bench {
            core,
            t_us: 0,
            lidar_m: 0.0,
        };
        b.run(4.0);
        b.core.command(Command::Arm, b.t_us).unwrap();
        b
    }

    /// Converged, armed, and hovering at 1 m in position hold.
    fn hovering() -> Self {
        let mut b = Self::armed();
        b.core
            .command(Command::Takeoff { alt_m: Some(1.0) }, b.t_us)
            .unwrap();
        for _ in 0..1000 {
            b.lidar_m = (b.lidar_m + 0.001).min(1.0);
            b.tick(None);
        }
        b.run(3.0);
        assert!(!b.core.telemetry().landed, "take-off not detected");
        assert_eq!(b.core.telemetry().mode, Mode::Hold);
        b
    }

    fn assert_healthy(&self) {
        let t = self.core.telemetry();
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        assert!(t.attitude.coords.iter().all(|x| x.is_finite()), "{t:?}");
        assert!(finite(&t.rate_rad_s) && finite(&t.pos_ned_m) && finite(&t.vel_ned_m_s));
        assert!(t.thrust_n.is_finite() && finite(&t.torque_n_m), "{t:?}");
        assert!(
            t.attitude.angle() < 3f64.to_radians(),
            "estimate not back at level: {:.2}°",
            t.attitude.angle().to_degrees()
        );
    }
}

fn field() -> impl Strategy<Value = Field> {
    prop_oneof![
        (0..3usize).prop_map(Field::Gyro),
        (0..3usize).prop_map(Field::Accel),
        (0..3usize).prop_map(Field::Mag),
        Just(Field::Lidar),
        (0..3usize).prop_map(Field::Pos),
        (0..3usize).prop_map(Field::Vel),
    ]
}

/// NaN, ±∞, values far beyond full scale, and any float at all.
fn bad_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(-1e300),
        (-1e12..1e12f64),
        any::<f64>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn sensor_faults_never_reach_the_motors_and_flight_resumes(
        field in field(),
        value in bad_value(),
        burst_ticks in 1..40u32,
    ) {
        let mut b = Bench::hovering();
        for _ in 0..burst_ticks {
            b.tick(Some((field, value)));
        }
        b.run(2.0);
        let t = *b.core.telemetry();
        // A burst shorter than the IMU timeout (50 ms) is ridden through in the air.
        prop_assert!(t.armed && !t.landed, "{field:?} = {value}: {t:?}");
        prop_assert_eq!(t.mode, Mode::Hold);
        b.assert_healthy();
    }

    #[test]
    fn a_long_imu_fault_is_the_named_imu_failsafe(value in bad_value(), k in 0..3usize) {
        let mut b = Bench::hovering();
        for _ in 0..100 {
            b.tick(Some((Field::Gyro(k), value)));
        }
        // A value within full scale is flown; anything else is a lost IMU.
        if value.is_finite() && value.abs() <= autopilot::safety::finite::MAX_GYRO_RAD_S {
            return Ok(());
        }
        let t = *b.core.telemetry();
        prop_assert!(!t.armed);
        prop_assert_eq!(t.last_kill, Some(KillReason::ImuLost));
        prop_assert_eq!(t.motor_pw_us, [1000.0; 4]);
        // Good data again: the estimator is healthy and the vehicle may arm again.
        b.run(3.0);
        b.assert_healthy();
        prop_assert!(b.core.prearm_failures(b.t_us).is_empty(), "{:?}", b.core.prearm_failures(b.t_us));
    }

    #[test]
    fn command_faults_are_refused_and_change_nothing(
        which in 0..9usize,
        value in bad_value().prop_filter("beyond the setpoint limits",
            |v| !v.is_finite() || v.abs() > 1e4),
    ) {
        let mut b = Bench::hovering();
        let before = b.core.telemetry().target;
        let mut t = PositionTarget::hold(Vector3::new(0.0, 0.0, -1.0), 0.0);
        let cmd = match which {
            0..=2 => { t.pos_ned_m[which] = value; Command::Offboard(Setpoint::Position(t)) }
            3..=5 => { t.vel_ned_m_s[which - 3] = value; Command::Reposition(t) }
            6 => { t.acc_ned_m_s2.z = value; Command::Offboard(Setpoint::Position(t)) }
            7 => Command::Offboard(Setpoint::AttitudeAltitude {
                q_ref: UnitQuaternion::new_unchecked(Quaternion::new(value, 0.0, 0.0, 0.0)),
                alt_m: 1.0,
            }),
            _ => Command::Offboard(Setpoint::AttitudeAltitude {
                q_ref: UnitQuaternion::identity(),
                alt_m: value,
            }),
        };
        let err = b.core.command(cmd, b.t_us).unwrap_err();
        prop_assert!(err.kind == RefusalKind::Denied, "{err}");
        b.run(0.5);
        prop_assert_eq!(b.core.telemetry().mode, Mode::Hold);
        prop_assert_eq!(b.core.telemetry().target, before);
        b.assert_healthy();
    }
}

#[test]
fn take_off_altitude_nan_is_refused() {
    let mut b = Bench::armed();
    for alt in [f64::NAN, f64::INFINITY] {
        let err = b
            .core
            .command(Command::Takeoff { alt_m: Some(alt) }, b.t_us)
            .unwrap_err();
        assert!(err.to_string().contains("NaN or infinite"), "{err}");
    }
    assert_eq!(b.core.telemetry().mode, Mode::Idle);
}
