//! ESCs, motors and rotors: pulse width → rotor speed → thrust and torque on the body.
//!
//! Each ESC latches its pulse width at its update instants (a zero-order hold at
//! `esc_rate_hz`, instants at multiples of its period from t = 0). The steady rotor speed
//! squared is linear in the pulse width, so the thrust `T = k ω²` is linear in it, as the
//! vehicle file says; the rotor speed follows with a first-order lag. Rotor i sits at
//! `(±L, ±L, 0)` in the body (FRD) and pushes along body −z; spin +1 (clockwise seen from
//! above, i.e. positive about body +z) puts a reaction torque `−b ω²` about body +z.

use crate::rigid_body::Wrench;
use nalgebra::Vector3;
use std::f64::consts::TAU;

/// Rotor positions in body FRD, in units of the arm: 1 front-left, 2 rear-left,
/// 3 rear-right, 4 front-right.
const ROTOR_POSITIONS: [[f64; 2]; 4] = [[1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]];

/// Starting rotor angles, rad; spread unevenly so the four vibrations do not cancel.
const INITIAL_PHASE_RAD: [f64; 4] = [0.0, 0.7, 1.9, 2.6];

/// The four ESC + motor + rotor sets.
#[derive(Clone, Debug)]
pub struct Motors {
    /// k in T = k ω², N/(rad/s)².
    thrust_coeff: f64,
    omega_max_rad_s: f64,
    time_constant_s: f64,
    torque_per_thrust_m: f64,
    pw_min_us: f64,
    pw_max_us: f64,
    spin: [f64; 4],
    rotor_pos_body_m: [Vector3<f64>; 4],
    esc_period_ns: u64,
    next_esc_update_ns: u64,
    commanded_pw_us: [f64; 4],
    latched_pw_us: [f64; 4],
    omega_rad_s: [f64; 4],
    phase_rad: [f64; 4],
    /// exp(−h/τ) for the last step length, cached because h rarely changes.
    lag_cache: (f64, f64),
    /// Rotor speed relative to the vehicle file's, from the pack voltage (1: as fitted).
    omega_scale: f64,
}

impl Motors {
    /// Motors at rest, every ESC at the off pulse.
    pub fn new(vehicle: &params::Vehicle) -> Self {
        let m = &vehicle.motor;
        let arm = vehicle.arm_m;
        let rotor_pos_body_m = ROTOR_POSITIONS.map(|[x, y]| Vector3::new(x * arm, y * arm, 0.0));
        let pw_min_us = m.pw_min_ms * 1000.0;
        Motors {
            thrust_coeff: vehicle.thrust_coeff(),
            omega_max_rad_s: m.omega_max_rad_s,
            time_constant_s: m.time_constant_s,
            torque_per_thrust_m: m.torque_per_thrust_m,
            pw_min_us,
            pw_max_us: m.pw_max_ms * 1000.0,
            spin: m.spin.map(f64::from),
            rotor_pos_body_m,
            esc_period_ns: period_ns(m.esc_rate_hz),
            next_esc_update_ns: 0,
            commanded_pw_us: [pw_min_us; 4],
            latched_pw_us: [pw_min_us; 4],
            omega_rad_s: [0.0; 4],
            phase_rad: INITIAL_PHASE_RAD,
            lag_cache: (f64::NAN, 0.0),
            omega_scale: 1.0,
        }
    }

    /// The supply's effect on rotor speed: pack voltage over the voltage the thrust slope
    /// was fitted at. Non-finite or negative values are taken as 0 (no supply).
    pub fn set_omega_scale(&mut self, scale: f64) {
        self.omega_scale = if scale.is_finite() {
            scale.max(0.0)
        } else {
            0.0
        };
    }

    /// Throttle of each ESC, 0..1, from its latched pulse.
    pub fn throttle(&self) -> [f64; 4] {
        self.latched_pw_us.map(|pw| {
            if pw.is_finite() {
                ((pw - self.pw_min_us) / (self.pw_max_us - self.pw_min_us)).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    }

    /// Sets the pulse widths the ESCs will latch at their next update instant, µs.
    pub fn command(&mut self, pw_us: [f64; 4]) {
        self.commanded_pw_us = pw_us;
    }

    /// Sets the command, latches it and puts every rotor at its steady speed: for
    /// starting a test already in flight.
    pub fn set_steady(&mut self, pw_us: [f64; 4]) {
        self.commanded_pw_us = pw_us;
        self.latched_pw_us = pw_us;
        self.omega_rad_s = pw_us.map(|pw| self.steady_omega_rad_s(pw));
    }

    /// Rotor speed the ESC settles at for a pulse width, rad/s. Below the off pulse, or
    /// for a non-finite pulse (no valid signal), the motor stops.
    pub fn steady_omega_rad_s(&self, pw_us: f64) -> f64 {
        if !pw_us.is_finite() {
            return 0.0;
        }
        let throttle =
            ((pw_us - self.pw_min_us) / (self.pw_max_us - self.pw_min_us)).clamp(0.0, 1.0);
        self.omega_max_rad_s * throttle.sqrt()
    }

    /// Advances `h_s` seconds from `now_ns`: latches the command if an ESC instant has
    /// come (at the step's start, so the hold is exact when h divides the ESC period),
    /// then moves each rotor speed toward its steady value with the exact solution of
    /// the first-order lag.
    pub fn step(&mut self, now_ns: u64, h_s: f64) {
        if now_ns >= self.next_esc_update_ns {
            self.latched_pw_us = self.commanded_pw_us;
            self.next_esc_update_ns =
                (now_ns / self.esc_period_ns + 1).saturating_mul(self.esc_period_ns);
        }
        if self.lag_cache.0 != h_s {
            self.lag_cache = (h_s, 1.0 - (-h_s / self.time_constant_s).exp());
        }
        let blend = self.lag_cache.1;
        for i in 0..4 {
            let target = self.steady_omega_rad_s(self.latched_pw_us[i]) * self.omega_scale;
            let before = self.omega_rad_s[i];
            let after = before + (target - before) * blend;
            self.omega_rad_s[i] = after;
            self.phase_rad[i] = (self.phase_rad[i] + 0.5 * (before + after) * h_s).rem_euclid(TAU);
        }
    }

    /// Rotor speeds, rad/s, motors 1..4 (always ≥ 0; the spin direction is separate).
    pub fn omega_rad_s(&self) -> [f64; 4] {
        self.omega_rad_s
    }

    /// Rotor angles, rad in [0, 2π), for the vibration model.
    pub fn phase_rad(&self) -> [f64; 4] {
        self.phase_rad
    }

    /// Spin directions, +1 clockwise seen from above.
    pub fn spin(&self) -> [f64; 4] {
        self.spin
    }

    pub fn omega_max_rad_s(&self) -> f64 {
        self.omega_max_rad_s
    }

    /// The pulse widths the ESCs are holding, µs.
    pub fn latched_pw_us(&self) -> [f64; 4] {
        self.latched_pw_us
    }

    /// Thrust of each rotor, N.
    pub fn thrust_n(&self) -> [f64; 4] {
        self.omega_rad_s.map(|w| self.thrust_coeff * w * w)
    }

    /// Total force and torque on the body from the rotors, body FRD (eq. 9–10, built
    /// from the rotor positions and spins).
    pub fn wrench(&self) -> Wrench {
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for (i, thrust) in self.thrust_n().into_iter().enumerate() {
            let f = Vector3::new(0.0, 0.0, -thrust);
            force += f;
            torque += self.rotor_pos_body_m[i].cross(&f);
            torque.z -= self.spin[i] * self.torque_per_thrust_m * thrust;
        }
        Wrench {
            force_body_n: force,
            torque_body_n_m: torque,
        }
    }
}

/// Period of a rate in integer nanoseconds; a zero or negative rate never fires.
pub(crate) fn period_ns(rate_hz: f64) -> u64 {
    if rate_hz > 0.0 && rate_hz.is_finite() {
        ((1e9 / rate_hz).round() as u64).max(1)
    } else {
        u64::MAX
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Sim, SimConfig};
    use params::Vehicle;

    const OFF: f64 = 1000.0;

    fn hover_us(v: &Vehicle) -> f64 {
        v.hover_pw_ms() * 1000.0
    }

    #[test]
    fn thrust_is_linear_in_pulse_width_as_the_vehicle_file_says() {
        let v = Vehicle::default();
        let mut motors = Motors::new(&v);
        for pw in [1000.0, 1250.0, 1428.0, 1700.0, 2000.0] {
            motors.set_steady([pw; 4]);
            let expected = v.motor.thrust_slope_n_per_ms * (pw / 1000.0 - v.motor.pw_min_ms);
            let got = motors.thrust_n()[0];
            assert!(
                (got - expected).abs() < 1e-9,
                "pw {pw}: {got} N, expected {expected}"
            );
        }
        motors.set_steady([2500.0, 500.0, f64::NAN, 1000.0]);
        assert_eq!(
            motors.omega_rad_s(),
            [v.motor.omega_max_rad_s, 0.0, 0.0, 0.0]
        );
    }

    #[test]
    fn left_motors_above_right_roll_right_wing_down() {
        let v = Vehicle::default();
        let mut motors = Motors::new(&v);
        motors.set_steady([1500.0, 1500.0, 1400.0, 1400.0]);
        let w = motors.wrench();
        let dt = v.motor.thrust_slope_n_per_ms * 0.1;
        assert!(
            (w.torque_body_n_m.x - 2.0 * v.arm_m * dt).abs() < 1e-9,
            "{w:?}"
        );
        assert!(w.torque_body_n_m.y.abs() < 1e-12 && w.torque_body_n_m.z.abs() < 1e-12);
        // And in the full sim the right wing goes down.
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_state(crate::RigidBodyState::hovering_at(10.0));
        let h = hover_us(&v);
        sim.set_motors_steady([h + 20.0, h + 20.0, h - 20.0, h - 20.0]);
        sim.advance(0.2);
        let roll = sim.truth().attitude.euler_angles().0;
        assert!(roll > 0.01, "roll {roll}");
        assert!(sim.truth().rate_rad_s.x > 0.0);
    }

    #[test]
    fn front_motors_above_rear_pitch_nose_up() {
        let v = Vehicle::default();
        let mut motors = Motors::new(&v);
        motors.set_steady([1500.0, 1400.0, 1400.0, 1500.0]);
        let w = motors.wrench();
        assert!(
            w.torque_body_n_m.y > 0.0 && w.torque_body_n_m.x.abs() < 1e-12,
            "{w:?}"
        );
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_state(crate::RigidBodyState::hovering_at(10.0));
        let h = hover_us(&v);
        sim.set_motors_steady([h + 20.0, h - 20.0, h - 20.0, h + 20.0]);
        sim.advance(0.2);
        let nose_ned = sim.truth().attitude * Vector3::x();
        assert!(nose_ned.z < -0.01, "nose at {nose_ned:?} (NED z < 0 is up)");
    }

    #[test]
    fn yaw_torque_opposes_the_faster_rotors_spin() {
        let v = Vehicle::default();
        assert_eq!(v.motor.spin, [1, -1, 1, -1]);
        let mut motors = Motors::new(&v);
        // Clockwise rotors 1 and 3 faster: the frame is pushed counter-clockwise
        // seen from above, negative about body +z (down).
        motors.set_steady([1500.0, 1400.0, 1500.0, 1400.0]);
        let w = motors.wrench();
        let t = motors.thrust_n();
        let expected = v.motor.torque_per_thrust_m * (-t[0] + t[1] - t[2] + t[3]);
        assert!(w.torque_body_n_m.z < 0.0, "{w:?}");
        assert!((w.torque_body_n_m.z - expected).abs() < 1e-12);
        assert!(w.torque_body_n_m.x.abs() < 1e-12 && w.torque_body_n_m.y.abs() < 1e-12);
        // b = k · torque_per_thrust_m.
        let b = v.thrust_coeff() * v.motor.torque_per_thrust_m;
        let om = motors.omega_rad_s();
        assert!(
            (expected - b * (-om[0].powi(2) + om[1].powi(2) - om[2].powi(2) + om[3].powi(2))).abs()
                < 1e-12
        );
    }

    #[test]
    fn lag_reaches_63_percent_at_the_time_constant() {
        let v = Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_motor_pw_us([2000.0; 4]);
        let target = v.motor.omega_max_rad_s;
        let mut t63 = None;
        for _ in 0..300 {
            sim.advance(0.001);
            if t63.is_none() && sim.motor_omega_rad_s()[0] >= (1.0 - (-1.0_f64).exp()) * target {
                t63 = Some(sim.time_s());
            }
        }
        let t63 = t63.expect("reached 63 %");
        assert!(
            (t63 - v.motor.time_constant_s).abs() <= 0.001 + 1e-9,
            "63 % at {t63} s"
        );
        assert!((sim.motor_omega_rad_s()[0] - target).abs() < 1e-3 * target);
    }

    #[test]
    fn esc_holds_its_pulse_until_the_next_update() {
        let v = Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_motor_pw_us([OFF; 4]);
        sim.advance(0.001); // the t = 0 instant latched the off pulse
        sim.set_motor_pw_us([1800.0; 4]);
        sim.advance(0.0015);
        assert_eq!(
            sim.motor_omega_rad_s(),
            [0.0; 4],
            "changed before the 2.5 ms update"
        );
        sim.advance(0.0005);
        assert!(
            sim.motor_omega_rad_s()[0] > 0.0,
            "no change after the 2.5 ms update"
        );
    }

    #[test]
    fn hover_pulse_holds_altitude_within_a_millimetre() {
        let v = Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_state(crate::RigidBodyState::hovering_at(5.0));
        let h = hover_us(&v);
        sim.set_motors_steady([h; 4]);
        for _ in 0..2000 {
            let _ = sim.sensors();
            sim.set_motor_pw_us([h; 4]);
            sim.advance(0.001);
        }
        let drift_m = (sim.truth().pos_ned_m - Vector3::new(0.0, 0.0, -5.0)).norm();
        assert!(drift_m < 1e-3, "drifted {drift_m} m");
        assert!(sim.truth().attitude.angle() < 1e-9);
    }
}
