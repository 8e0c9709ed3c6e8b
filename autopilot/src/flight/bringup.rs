//! Bring-up on the core: sensor calibration fed by the tick, and the bench output: the motor test and the ESC calibration's pulses go out
//! through `step`'s Actuators while disarmed, so every backend (the Pi's PCA9685, SITL's
//! HIL_ACTUATOR_CONTROLS) puts them out the same way.

use super::types::Refusal;
use super::FlightCore;
use crate::bringup::calibration::{CalConfig, CalFailure, CalKind, CalValues, Calibration};
use crate::bringup::motor_test::{Bench, MotorTest};
use crate::types::ImuSample;
use link_protocol::RefusalReason as R;
use params::Param;

/// Still IMU samples (0.5 s at 1 kHz) before the filter restarts after a calibration.
const NAV_RESET_STILL_TICKS: u32 = 500;

impl FlightCore {
    /// Whether the power monitor has given readings and then stopped for BAT_STALE_T.
    pub fn power_monitor_stale(&self, now_us: u64) -> bool {
        let stale_us = (self.params.get(Param::BAT_STALE_T) * 1e6) as u64;
        self.pack_seen
            .is_some_and(|(t, _)| now_us.saturating_sub(t) > stale_us)
    }

    /// The pack voltage on the power monitor, V (0 with no pack); `None` before any reading.
    pub fn pack_voltage_v(&self) -> Option<f64> {
        self.pack_seen.map(|(_, v)| v)
    }

    /// Why bench output may not start now, or `None`.
    fn bench_refusal(&self, what: &str) -> Option<Refusal> {
        if self.armed {
            return Some(Refusal::not_now(R::Armed, format!("{what} denied: armed")));
        }
        if self.safety.rc_required && self.sense.rc_switch_armed {
            return Some(Refusal::not_now(
                R::RcSwitchAtArm,
                format!("{what} denied: RC switch at ARM"),
            ));
        }
        None
    }

    /// MAV_CMD_DO_MOTOR_TEST: spins `test`'s motors in turn, each for its time capped at
    /// COM_MOT_TEST_T. Disarmed only, and not with the RC switch at ARM.
    pub fn start_motor_test(&mut self, test: MotorTest, now_us: u64) -> Result<(), Refusal> {
        if let Some(p) = test.problem(4) {
            return Err(Refusal::denied(
                R::BadParameter,
                format!("Command denied: {p}"),
            ));
        }
        if let Some(r) = self.bench_refusal("Motor test") {
            return Err(r);
        }
        let cap_s = self.params.get(Param::COM_MOT_TEST_T);
        self.bench = Some(Bench::motor_test(test, cap_s, now_us));
        Ok(())
    }

    /// Puts `pw_us` out until `until_us` unless renewed (the ESC calibration's sequencer
    /// renews it as it runs). Same conditions as the motor test.
    pub fn bench_lease(&mut self, pw_us: [f64; 4], until_us: u64) -> Result<(), Refusal> {
        if let Some(r) = self.bench_refusal("ESC calibration") {
            self.bench = None;
            return Err(r);
        }
        self.bench = Some(Bench::Lease { pw_us, until_us });
        Ok(())
    }

    /// Ends any bench output now.
    pub fn stop_bench(&mut self) {
        self.bench = None;
    }

    /// The bench output in progress, if any.
    pub fn bench(&self) -> Option<&Bench> {
        self.bench.as_ref()
    }

    /// This tick's bench pulses; ends the bench output when it is over or no longer allowed.
    pub(super) fn bench_pulses(&mut self, now_us: u64) -> Option<[f64; 4]> {
        let b = self.bench?;
        let allowed = self.bench_refusal("").is_none();
        match b.pulses(now_us) {
            Some(pw) if allowed => Some(pw),
            _ => {
                self.bench = None;
                None
            }
        }
    }
}

impl FlightCore {
    /// Starts a sensor calibration (MAV_CMD_PREFLIGHT_CALIBRATION): refused while armed or
    /// while another runs. Its buffers are allocated here, not in the tick.
    pub fn start_calibration(&mut self, kind: CalKind) -> Result<(), Refusal> {
        if self.armed {
            return Err(Refusal::not_now(R::Armed, "Calibration denied: armed"));
        }
        if let Some(c) = &self.calibration {
            return Err(Refusal::not_now(
                R::Other,
                format!("Calibration denied: {} calibration running", c.kind()),
            ));
        }
        self.calibration = Some(Calibration::new(kind, CalConfig::from_params(&self.params)));
        Ok(())
    }

    /// Cancels the running calibration, keeping every old value; which one it was.
    pub fn cancel_calibration(&mut self) -> Option<CalKind> {
        self.calibration.take().map(|c| c.kind())
    }

    /// The running calibration (its progress events), if any.
    pub fn calibration_mut(&mut self) -> Option<&mut Calibration> {
        self.calibration.as_mut()
    }

    /// Pre-arm refuses a sensor whose CAL_*_ID is 0 (the vehicle binaries turn this on;
    /// in-process tests fly the table's defaults).
    pub fn set_calibration_required(&mut self, required: bool) {
        self.calibration_required = required;
    }

    /// Once the running calibration has ended: fits (the mag's ellipsoid), checks, and on
    /// success writes its CAL_* values together (all or none). Call it outside the tick.
    pub fn finish_calibration(&mut self) -> Option<(CalKind, Result<CalValues, CalFailure>)> {
        let result = self.calibration.as_ref()?.finish()?;
        let kind = self.calibration.take()?.kind();
        let result = result.and_then(|values| {
            self.set_params(values.as_slice())
                .map(|()| values)
                .map_err(|_| CalFailure::OutOfRange(kind))
        });
        if result.is_ok() && kind != CalKind::Gyro {
            // The filter learned its field reference (norm, dip) and tilt from the old
            // corrections (and a mag or accel calibration turned it over by hand): it starts
            // again from the corrected sensors once the vehicle is still (PX4 resets its EKF
            // too); left alone it takes tens of seconds to walk a 3° level change out.
            self.nav_reset_still_ticks = Some(0);
        }
        Some((kind, result))
    }

    /// Restarts the navigation filter after NAV_RESET_STILL_TICKS still samples (raw gyro
    /// within 0.05 rad/s of its calibrated offset), disarmed only.
    pub(super) fn nav_reset_when_still(&mut self, imu: Option<&ImuSample>) {
        let (Some(n), Some(imu)) = (self.nav_reset_still_ticks, imu) else {
            return;
        };
        let off = nalgebra::Vector3::new(
            self.params.get(Param::CAL_GYRO_XOFF),
            self.params.get(Param::CAL_GYRO_YOFF),
            self.params.get(Param::CAL_GYRO_ZOFF),
        );
        let still = (imu.gyro_rad_s - off).norm() < 0.05;
        let n = if still { n + 1 } else { 0 };
        if self.armed {
            self.nav_reset_still_ticks = None;
        } else if n >= NAV_RESET_STILL_TICKS {
            self.sense.reset_nav(&self.params);
            self.nav_reset_still_ticks = None;
        } else {
            self.nav_reset_still_ticks = Some(n);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use crate::bringup::motor_test::MotorTest;
    use crate::flight::{Command, FlightCore, Refusal};
    use crate::types::{ImuSample, RcInput, Sensors};
    use link_protocol::RefusalReason as R;
    use nalgebra::Vector3;
    use params::Param;

    /// Level on the ground, sticks centred, throttle down, with the receiver's five channels.
    pub(crate) fn on_the_ground(rc: [u16; 5]) -> Sensors {
        Sensors {
            imu: Some(ImuSample::level(Some(Vector3::new(0.2, 0.0, 0.4)))),
            lidar_range_m: Some(0.05),
            position: None,
            rc: Some(RcInput::five(rc)),
        }
    }

    fn sensors(switch_us: u16) -> Sensors {
        on_the_ground([1500, 1500, 1500, 1000, switch_us])
    }

    fn test(motor: usize, pct: f64, s: f64) -> MotorTest {
        MotorTest {
            first: motor,
            count: 1,
            throttle_pct: pct,
            each_s: s,
        }
    }

    fn core() -> FlightCore {
        FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap()
    }

    #[test]
    fn a_motor_test_spins_the_named_motor_then_stops_by_itself() {
        let mut c = core();
        let mut t = 0u64;
        for _ in 0..100 {
            c.step(&sensors(1000), t);
            t += 1000;
        }
        c.start_motor_test(test(2, 20.0, 0.5), t).unwrap();
        let a = c.step(&sensors(1000), t);
        assert!(a.armed);
        assert_eq!(a.motor_pw_us, [1000.0, 1200.0, 1000.0, 1000.0]);
        assert!(!c.telemetry().armed, "the vehicle itself stays disarmed");
        t += 499_000;
        assert_eq!(c.step(&sensors(1000), t).motor_pw_us[1], 1200.0);
        t += 1000;
        let a = c.step(&sensors(1000), t);
        assert!(!a.armed);
        assert_eq!(a.motor_pw_us, [1000.0; 4]);
        assert!(c.bench().is_none());
    }

    #[test]
    fn refused_armed_or_at_arm_and_stopped_by_the_switch_an_arm_request_or_a_kill() {
        let mut c = core();
        c.step(&sensors(2000), 0);
        assert_eq!(
            c.start_motor_test(test(1, 10.0, 2.0), 1000),
            Err(Refusal::not_now(
                R::RcSwitchAtArm,
                "Motor test denied: RC switch at ARM"
            ))
        );
        assert_eq!(
            c.start_motor_test(test(7, 10.0, 2.0), 1000),
            Err(Refusal::denied(
                R::BadParameter,
                "Command denied: motor test instance 7 not in 1..4"
            ))
        );
        c.step(&sensors(1000), 2000);
        c.start_motor_test(test(1, 10.0, 2.0), 3000).unwrap();
        assert!(c.step(&sensors(1000), 4000).armed);
        // The switch moves to ARM: the test ends at once.
        assert!(!c.step(&sensors(2000), 5000).armed);
        assert!(c.bench().is_none());
        // An arming request ends it (even a refused one), as does a kill.
        for cmd in [Command::Arm, Command::Kill] {
            c.step(&sensors(1000), 6000);
            c.start_motor_test(test(4, 10.0, 2.0), 7000).unwrap();
            let _ = c.command(cmd, 8000);
            assert!(!c.step(&sensors(1000), 9000).armed);
        }
    }

    #[test]
    fn a_power_monitor_that_stops_is_stale_and_refuses_arming() {
        use crate::bringup::battery::BatterySample;
        let mut c = core();
        assert!(
            !c.power_monitor_stale(10_000_000),
            "never seen: no monitor, not stale"
        );
        let pack = BatterySample {
            voltage_v: 12.3,
            current_a: 0.5,
        };
        c.battery_sample(&pack, 0);
        assert!(!c.power_monitor_stale(1_000_000));
        assert!(c.power_monitor_stale(1_000_001));
        assert!(c
            .prearm_failures(1_000_001)
            .contains(&"power monitor stale (no reading for BAT_STALE_T)"));
        c.battery_sample(&pack, 1_100_000);
        assert!(!c.power_monitor_stale(1_200_000));
        // A disconnected pack reads 0 V: seen, but not an empty battery.
        c.battery_sample(
            &BatterySample {
                voltage_v: 0.0,
                current_a: 0.0,
            },
            1_300_000,
        );
        assert_eq!(c.pack_voltage_v(), Some(0.0));
        assert!(!c.prearm_failures(1_300_000).contains(&"battery critical"));
    }

    #[test]
    fn the_duration_is_capped_by_com_mot_test_t() {
        let mut c = core();
        c.set_param(Param::COM_MOT_TEST_T, 1.0).unwrap();
        c.step(&sensors(1000), 0);
        c.start_motor_test(test(3, 10.0, 30.0), 0).unwrap();
        assert!(c.step(&sensors(1000), 999_000).armed);
        assert!(!c.step(&sensors(1000), 1_000_000).armed);
    }
}
