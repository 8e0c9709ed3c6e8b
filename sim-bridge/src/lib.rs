//! Quadrotor physics and sensor models for SITL and in-process tests.
//!
//! A [`Sim`] owns the rigid body, the motors, the wind and the sensors. The intended
//! loop, once per control tick:
//!
//! ```
//! # use sim_bridge::{Sim, SimConfig};
//! # let vehicle = params::Vehicle::default();
//! let mut sim = Sim::new(&vehicle, SimConfig::default());
//! for _ in 0..10 {
//!     let sensors = sim.sensors();           // what the hardware delivers now
//!     # let _ = sensors;
//!     let motor_pw_us = [1000.0; 4];         // autopilot.step(&sensors, now).motor_pw_us
//!     sim.set_motor_pw_us(motor_pw_us);
//!     sim.advance(0.001);
//! }
//! ```
//!
//! Frames: world NED (ground at z = 0, altitude = −z), body FRD, attitude body→NED.

pub mod battery;
pub mod cal_dance;
pub mod companion;
pub mod experiments;
pub mod motor;
pub mod report;
pub mod rigid_body;
pub mod rotor_log;
pub mod scenario;
pub mod sensors;
pub mod tune;
pub mod wind;

pub use motor::Motors;
pub use rigid_body::{RigidBody, RigidBodyState, Wrench};
pub use sensors::{Faults, SensorErrors, SensorSuite, SensorTruth};
pub use wind::{Gust, Turbulence, Wind};

use nalgebra::Vector3;

/// How the simulation runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimConfig {
    /// Largest physics integration step, s; `advance` splits its interval into equal
    /// steps no longer than this.
    pub physics_step_s: f64,
    /// Sensor white noise, bias random walk and rotor vibration.
    pub noise: bool,
    /// The vehicle file's constant sensor biases and magnetometer hard/soft iron.
    pub sensor_offsets: bool,
    /// Seed of every random draw (sensor noise, turbulence).
    pub seed: u64,
    /// The pack's voltage reaches the rotors: thrust falls as it sags and drains. Off (the
    /// default, so the in-process experiments fly the plant the vehicle file fits), the
    /// rotors give the fitted thrust at any charge; the battery still drains and reports.
    /// The SITL binary turns it on.
    pub battery_sag: bool,
}

impl SimConfig {
    /// The default without sensor noise: for runs whose numbers must be exact.
    pub fn noiseless() -> Self {
        SimConfig {
            noise: false,
            ..Default::default()
        }
    }
}

impl Default for SimConfig {
    /// 0.5 ms step (it divides the 2.5 ms ESC period), noise and offsets on, seed 1.
    fn default() -> Self {
        SimConfig {
            physics_step_s: 0.0005,
            noise: true,
            sensor_offsets: true,
            seed: 1,
            battery_sag: false,
        }
    }
}

/// The vehicle in its world.
#[derive(Debug)]
pub struct Sim {
    time_ns: u64,
    max_step_ns: u64,
    body: RigidBody,
    motors: Motors,
    /// The motors' wrench now, kept so each step's start reuses the last step's end.
    wrench: Wrench,
    wind: Wind,
    sensors: SensorSuite,
    faults: Faults,
    battery: battery::Battery,
    /// When the power monitor's next reading is due, ns.
    next_battery_ns: u64,
    battery_sag: bool,
    /// A calibration's hand motions, while they run (cal_dance.rs).
    dance: Option<cal_dance::Dance>,
    /// A calibration's start starts the dance (`cal dance auto|off`).
    dance_auto: bool,
}

impl Sim {
    /// The vehicle at rest on the ground at the origin, level, facing north, motors off,
    /// calm air, at t = 0.
    pub fn new(vehicle: &params::Vehicle, cfg: SimConfig) -> Self {
        let errors = SensorErrors {
            noise: cfg.noise,
            offsets: cfg.sensor_offsets,
        };
        let motors = Motors::new(vehicle);
        let max_step_ns = ((cfg.physics_step_s * 1e9).round() as u64).max(1);
        Sim {
            time_ns: 0,
            max_step_ns,
            body: RigidBody::from_vehicle(vehicle),
            wrench: motors.wrench(),
            motors,
            wind: Wind::calm(cfg.seed ^ 0x5749_4e44),
            sensors: SensorSuite::new(vehicle, errors, cfg.seed),
            faults: Faults::default(),
            battery: battery::Battery::new(&vehicle.battery),
            next_battery_ns: 0,
            battery_sag: cfg.battery_sag,
            dance: None,
            dance_auto: true,
        }
    }

    /// ESC pulse widths, µs, motors 1..4 (1000 off … 2000 full); each ESC takes the new
    /// value at its next update instant.
    pub fn set_motor_pw_us(&mut self, pw: [f64; 4]) {
        self.motors.command(pw);
    }

    /// Commands `pw` and puts the rotors at its steady speed at once (tests that start
    /// in flight).
    pub fn set_motors_steady(&mut self, pw: [f64; 4]) {
        self.motors.set_steady(pw);
        self.wrench = self.motors.wrench();
    }

    /// Integrates motors, wind and body over `dt_s` seconds (rounded to whole ns).
    pub fn advance(&mut self, dt_s: f64) {
        // Also refuses NaN.
        if dt_s.is_nan() || dt_s <= 0.0 {
            return;
        }
        let total_ns = (dt_s * 1e9).round() as u64;
        let steps = total_ns.div_ceil(self.max_step_ns);
        let start_ns = self.time_ns;
        for k in 0..steps {
            // Equal steps, with the rounding spread so the total is exact.
            let t0 = start_ns + total_ns * k / steps;
            let t1 = start_ns + total_ns * (k + 1) / steps;
            let h_s = (t1 - t0) as f64 * 1e-9;
            let wind_start = self.wind.velocity_ned_m_s(t0 as f64 * 1e-9);
            let wrench_start = self.wrench;
            self.motors.step(t0, h_s);
            self.battery.step(self.motors.throttle(), h_s);
            if self.battery_sag {
                self.motors.set_omega_scale(self.battery.omega_scale());
            }
            self.wind.step(h_s);
            self.wrench = self.motors.wrench();
            let wind_end = self.wind.velocity_ned_m_s(t1 as f64 * 1e-9);
            self.body
                .step(h_s, &wrench_start, &self.wrench, &wind_start, &wind_end);
            self.time_ns = t1;
        }
        self.follow_dance();
    }

    /// Starts turning the vehicle through a calibration's motions (on the ground,
    /// disarmed: the rotors must be off, else it is ignored).
    pub fn start_dance(&mut self, kind: cal_dance::DanceKind) {
        if self.on_ground() {
            let d = cal_dance::Dance::new(kind, self.time_s(), &self.truth().attitude);
            self.dance = Some(d);
            self.follow_dance();
        }
    }

    /// Ends the dance: the vehicle is put back down level, facing where it faced.
    pub fn stop_dance(&mut self) {
        if let Some(d) = self.dance.take() {
            self.body
                .turn_on_ground(d.home_attitude(), Vector3::zeros());
        }
    }

    pub fn set_dance_auto(&mut self, on: bool) {
        self.dance_auto = on;
    }

    /// Whether a calibration's start should start the dance.
    pub fn dance_auto(&self) -> bool {
        self.dance_auto
    }

    pub fn dance(&self) -> Option<cal_dance::DanceKind> {
        self.dance.map(|d| d.kind)
    }

    fn follow_dance(&mut self) {
        let Some(d) = self.dance else { return };
        match d.pose(self.time_s()) {
            Some((q, rate)) if self.body.on_ground() => self.body.turn_on_ground(q, rate),
            _ => self.stop_dance(),
        }
    }

    /// The sensor samples due now (`None` for those not due or faulted). Each sample is
    /// returned once, so call this once per tick.
    pub fn sensors(&mut self) -> autopilot::Sensors {
        let truth = SensorTruth {
            state: *self.body.state(),
            specific_force_ned_m_s2: self
                .body
                .specific_force_ned_m_s2(&self.wrench, &self.wind_ned_m_s()),
            rotor_omega_rad_s: self.motors.omega_rad_s(),
            rotor_phase_rad: self.motors.phase_rad(),
            rotor_spin: self.motors.spin(),
        };
        self.sensors.sample(self.time_ns, &truth, &self.faults)
    }

    /// The power monitor's reading when one is due (at [`battery::READING_HZ`]), else
    /// `None`; like [`Sim::sensors`], call it once per tick.
    pub fn battery_reading(&mut self) -> Option<autopilot::bringup::battery::BatterySample> {
        if self.time_ns < self.next_battery_ns {
            return None;
        }
        let period_ns = (1e9 / battery::READING_HZ) as u64;
        self.next_battery_ns = (self.time_ns / period_ns + 1) * period_ns;
        Some(self.battery.reading())
    }

    /// The battery model (state of charge, voltage, current).
    pub fn battery(&self) -> &battery::Battery {
        &self.battery
    }

    pub fn battery_mut(&mut self) -> &mut battery::Battery {
        &mut self.battery
    }

    /// Simulation time, s.
    pub fn time_s(&self) -> f64 {
        self.time_ns as f64 * 1e-9
    }

    /// Simulation time, µs (the autopilot's `now`).
    pub fn time_us(&self) -> u64 {
        self.time_ns / 1000
    }

    /// The true state of the body.
    pub fn truth(&self) -> &RigidBodyState {
        self.body.state()
    }

    /// Places the body (for tests that start in the air). At or below z = 0 it rests on
    /// the ground, level. Motors are untouched: see [`Sim::set_motors_steady`].
    pub fn set_state(&mut self, state: RigidBodyState) {
        self.body.set_state(state);
    }

    pub fn on_ground(&self) -> bool {
        self.body.on_ground()
    }

    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    pub fn faults_mut(&mut self) -> &mut Faults {
        &mut self.faults
    }

    pub fn wind(&self) -> &Wind {
        &self.wind
    }

    pub fn wind_mut(&mut self) -> &mut Wind {
        &mut self.wind
    }

    /// The air's velocity now, NED, m/s.
    pub fn wind_ned_m_s(&self) -> Vector3<f64> {
        self.wind.velocity_ned_m_s(self.time_s())
    }

    /// Aerodynamic drag on the body now, NED, N.
    pub fn drag_force_ned_n(&self) -> Vector3<f64> {
        self.body.drag_force_ned_n(&self.wind_ned_m_s())
    }

    /// Rotor speeds, rad/s, motors 1..4.
    pub fn motor_omega_rad_s(&self) -> [f64; 4] {
        self.motors.omega_rad_s()
    }

    /// Spin directions, +1 clockwise seen from above, motors 1..4 (the vehicle file's).
    pub fn motor_spin(&self) -> [f64; 4] {
        self.motors.spin()
    }

    /// Rotor thrusts, N, motors 1..4.
    pub fn motor_thrust_n(&self) -> [f64; 4] {
        self.motors.thrust_n()
    }

    /// The transmitter's channels, µs: roll, pitch, yaw, throttle, switch, mode switch
    /// (6), two unused. Defaults to sticks centred (1500), throttle low (1000), switch at
    /// ARM (2000), no pulse on 6–8.
    pub fn set_rc_channels_us(&mut self, channels_us: [u16; autopilot::RcInput::COUNT]) {
        self.sensors.rc_channels_us = channels_us;
    }

    /// The transmitter's channels as set, µs.
    pub fn rc_channels_us(&self) -> [u16; autopilot::RcInput::COUNT] {
        self.sensors.rc_channels_us
    }

    /// The sensor models, to read their current biases.
    pub fn sensor_models(&self) -> &SensorSuite {
        &self.sensors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use params::Vehicle;

    #[test]
    fn the_power_monitor_reads_at_50_hz_and_a_drained_pack_loses_thrust_with_sag_on() {
        let v = Vehicle::default();
        let hover = 1000.0 * v.hover_pw_ms();
        let thrust_at = |sag: bool, soc: f64| {
            let mut sim = Sim::new(
                &v,
                SimConfig {
                    battery_sag: sag,
                    ..SimConfig::noiseless()
                },
            );
            sim.battery_mut().set_soc(soc);
            sim.set_state(crate::RigidBodyState::hovering_at(5.0));
            sim.set_motors_steady([hover; 4]);
            let mut readings = 0;
            for _ in 0..1000 {
                readings += sim.battery_reading().is_some() as u32;
                sim.set_motor_pw_us([hover; 4]);
                sim.advance(0.001);
            }
            let r = sim.battery().reading();
            (sim.motor_thrust_n().iter().sum::<f64>(), readings, r)
        };
        let weight = v.mass_kg * params::GRAVITY_M_S2;
        let (full, readings, r) = thrust_at(true, 1.0);
        assert_eq!(readings, 50);
        assert!((r.current_a - 11.70).abs() < 0.05, "{}", r.current_a);
        assert!((full / weight - 1.0).abs() < 0.01, "{}", full / weight);
        let (drained, _, r) = thrust_at(true, 0.10);
        assert!(
            (r.voltage_v - (10.8 - 0.29)).abs() < 0.02,
            "{}",
            r.voltage_v
        );
        assert!(
            (drained / weight - 0.724).abs() < 0.005,
            "{}",
            drained / weight
        );
        let (off, _, _) = thrust_at(false, 0.10);
        assert!((off / weight - 1.0).abs() < 1e-3, "{}", off / weight);
    }

    #[test]
    fn sensors_arrive_at_their_rates() {
        let v = Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::default());
        let (mut imu, mut mag, mut lidar, mut pos, mut rc) = (0, 0, 0, 0, 0);
        for _ in 0..1000 {
            let s = sim.sensors();
            imu += s.imu.is_some() as u32;
            mag += s.imu.and_then(|i| i.mag).is_some() as u32;
            lidar += s.lidar_range_m.is_some() as u32;
            pos += s.position.is_some() as u32;
            rc += s.rc.is_some() as u32;
            sim.advance(0.001);
        }
        assert_eq!((imu, mag, lidar, pos, rc), (1000, 100, 100, 10, 50));
        assert!((sim.time_s() - 1.0).abs() < 1e-12);
        assert_eq!(sim.time_us(), 1_000_000);
    }

    #[test]
    fn a_second_call_at_the_same_instant_returns_nothing_new() {
        let mut sim = Sim::new(&Vehicle::default(), SimConfig::default());
        assert!(sim.sensors().imu.is_some());
        assert_eq!(sim.sensors(), autopilot::Sensors::default());
    }

    #[test]
    fn faults_silence_their_sources_and_recover() {
        let mut sim = Sim::new(&Vehicle::default(), SimConfig::default());
        *sim.faults_mut() = Faults {
            imu_lost: true,
            lidar_lost: true,
            position_lost: true,
            rc_lost: true,
            rc_kill: false,
            ..Faults::default()
        };
        for _ in 0..200 {
            assert_eq!(sim.sensors(), autopilot::Sensors::default());
            sim.advance(0.001);
        }
        *sim.faults_mut() = Faults::default();
        let mut got = autopilot::Sensors::default();
        for _ in 0..100 {
            let s = sim.sensors();
            got.imu = got.imu.or(s.imu);
            got.lidar_range_m = got.lidar_range_m.or(s.lidar_range_m);
            got.position = got.position.or(s.position);
            got.rc = got.rc.or(s.rc);
            sim.advance(0.001);
        }
        assert!(
            got.imu.is_some()
                && got.lidar_range_m.is_some()
                && got.position.is_some()
                && got.rc.is_some()
        );
    }

    #[test]
    fn rc_defaults_to_armed_and_the_kill_switch_disarms() {
        let mut sim = Sim::new(&Vehicle::default(), SimConfig::default());
        let rc = sim.sensors().rc.unwrap();
        assert_eq!(rc, autopilot::RcInput::five([1500, 1500, 1500, 1000, 2000]));
        assert!(rc.switch_armed());
        sim.faults_mut().rc_kill = true;
        sim.advance(0.02);
        let rc = sim.sensors().rc.unwrap();
        assert_eq!(rc.channels_us[autopilot::RcInput::SWITCH], 1000);
        assert!(!rc.switch_armed());
        sim.faults_mut().rc_kill = false;
        sim.set_rc_channels_us(
            autopilot::RcInput::five([1600, 1400, 1500, 1300, 2000]).channels_us,
        );
        sim.advance(0.02);
        assert_eq!(
            sim.sensors().rc.unwrap(),
            autopilot::RcInput::five([1600, 1400, 1500, 1300, 2000])
        );
    }

    #[test]
    fn motors_off_on_the_ground_nothing_moves_and_the_imu_reads_gravity() {
        let v = Vehicle::default();
        let mut sim = Sim::new(
            &v,
            SimConfig {
                sensor_offsets: false,
                ..SimConfig::noiseless()
            },
        );
        for _ in 0..3000 {
            let s = sim.sensors();
            if let Some(imu) = s.imu {
                assert!(
                    (imu.accel_m_s2 - Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2)).norm() < 1e-12
                );
                assert_eq!(imu.gyro_rad_s, Vector3::zeros());
            }
            sim.set_motor_pw_us([1000.0; 4]);
            sim.advance(0.001);
        }
        assert!(sim.on_ground());
        assert_eq!(*sim.truth(), RigidBodyState::default());
        assert_eq!(sim.sensors().lidar_range_m, Some(0.0));
    }

    #[test]
    fn full_throttle_takes_off_and_cutting_it_lands() {
        let v = Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_motor_pw_us([1600.0; 4]);
        sim.advance(1.0);
        assert!(!sim.on_ground());
        let alt = -sim.truth().pos_ned_m.z;
        assert!(alt > 0.5, "climbed only {alt} m");
        // Untilted: the four equal rotors give no torque, yaw included.
        assert!(sim.truth().attitude.angle() < 1e-9);
        sim.set_motor_pw_us([1000.0; 4]);
        sim.advance(3.0);
        assert!(sim.on_ground());
        assert_eq!(sim.truth().pos_ned_m.z, 0.0);
    }

    #[test]
    fn same_seed_same_run_other_seed_other_noise() {
        let v = Vehicle::default();
        let run = |seed| {
            let mut sim = Sim::new(
                &v,
                SimConfig {
                    seed,
                    ..Default::default()
                },
            );
            sim.wind_mut().turbulence = Some(Turbulence::default());
            sim.set_state(RigidBodyState::hovering_at(5.0));
            sim.set_motors_steady([1430.0; 4]);
            let mut last = None;
            for _ in 0..500 {
                last = sim.sensors().imu.or(last);
                sim.advance(0.001);
            }
            (last.unwrap(), sim.truth().pos_ned_m)
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3).0, run(4).0);
        assert_ne!(run(3).1, run(4).1);
    }

    #[test]
    fn advance_keeps_whole_nanoseconds_and_ignores_non_positive_intervals() {
        let v = Vehicle::default();
        // 1.7 ms at a 0.3 ms limit: six equal steps, the clock lands exactly.
        let mut sim = Sim::new(
            &v,
            SimConfig {
                physics_step_s: 0.0003,
                ..Default::default()
            },
        );
        sim.set_state(RigidBodyState::hovering_at(50.0));
        sim.advance(0.0017);
        assert_eq!(sim.time_us(), 1700);
        let fallen = sim.truth().pos_ned_m.z + 50.0;
        let drag_free = 0.5 * params::GRAVITY_M_S2 * 0.0017f64.powi(2);
        assert!((fallen / drag_free - 1.0).abs() < 1e-3, "fell {fallen} m");
        sim.advance(0.0);
        sim.advance(-1.0);
        sim.advance(f64::NAN);
        assert_eq!(sim.time_us(), 1700);
    }
}
