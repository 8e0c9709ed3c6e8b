//! The report's flight loop on this crate's vehicle model: its estimator, controller,
//! loop timing, PWM and thrust-model reading, each a switch, so the ablation can add them
//! one at a time to the shipped model. The pilot holds the throttle (the report's attitude
//! tests: "I controlled only the throttle and arm/kill switch"): trimmed to hover, raised
//! with the tilt, and nudged back toward the starting height with a 1 rad/s, ζ = 0.7
//! correction, slow next to the attitude loop.

use crate::{RigidBodyState, Sim, SimConfig};
use nalgebra::{UnitQuaternion, Vector3};
use params::Vehicle;

use super::controller::{ReportController, ReportControllerConfig};
use super::estimator::{ReportEstimator, ReportEstimatorConfig};
use super::timing::{LoopClock, LoopTiming};

/// How the controller's allocation reads the thrust fit T = 5.73·PW (+ 1.16).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ThrustReading {
    /// 5.73 N per ms above 1 ms, as the plant (the shipped reading).
    NewtonPerMs,
    /// 5.73 kg per ms: the code turns its N·m into kgf·m before dividing by 5.73, so the
    /// rotors deliver 1/g of the torque asked for (the plant is still 5.73 N/ms).
    KgPerMs,
    /// 5.73 N/ms plus the 1.16 N intercept; with the pilot trimming the throttle to hover
    /// the intercept cancels from the differential pulses (it only shifts the pilot's
    /// tilt and height corrections a little).
    NewtonPerMsWithIntercept,
    /// The plant really is 5.73 kgf/ms (56 N/ms, 225 N at full throttle) and the code
    /// reads N/ms: g times the torque. Physically implausible for a 1 kg Phantom.
    PlantKgPerMs,
}

impl ThrustReading {
    /// Torque delivered per N·m commanded (the ratio of plant to believed slope).
    pub fn torque_gain(self) -> f64 {
        match self {
            ThrustReading::NewtonPerMs | ThrustReading::NewtonPerMsWithIntercept => 1.0,
            ThrustReading::KgPerMs => 1.0 / params::GRAVITY_M_S2,
            ThrustReading::PlantKgPerMs => params::GRAVITY_M_S2,
        }
    }
}

/// One experimental condition set. [`Conditions::shipped`] is the shipped model with the
/// report's controller and perfect attitude knowledge; each field adds one condition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conditions {
    pub controller: ReportControllerConfig,
    /// The report's estimator (None: the true attitude and the gyro's reading).
    pub estimator: Option<ReportEstimatorConfig>,
    /// The report's loop timing (None: a fixed 1 ms loop, the shipped flight core's).
    pub timing: Option<LoopTiming>,
    /// pigpio's 8-bit duty cycle at 400 Hz: 2.5 ms / 255 = 9.8 µs pulse steps.
    pub pwm_quantized: bool,
    pub thrust_reading: ThrustReading,
    /// Rotor spin-up time constant, s (shipped: 0.03).
    pub motor_lag_s: f64,
    /// Plant thrust per pulse relative to a full battery (≈ (V/V_full)²).
    pub battery_thrust_scale: f64,
    /// Plant inertia relative to the vehicle file's (the controller keeps the file's).
    pub plant_inertia_scale: f64,
    /// ESC update rate, Hz (the report's and the shipped: 400).
    pub esc_rate_hz: f64,
}

impl Conditions {
    pub fn shipped() -> Self {
        Conditions {
            controller: ReportControllerConfig::flight(),
            estimator: None,
            timing: None,
            pwm_quantized: false,
            thrust_reading: ThrustReading::NewtonPerMs,
            motor_lag_s: 0.03,
            battery_thrust_scale: 1.0,
            plant_inertia_scale: 1.0,
            esc_rate_hz: 400.0,
        }
    }
}

/// Height of the step, m: high enough that the pilot's slow height hold never meets the ground.
pub const START_ALT_M: f64 = 3.0;

/// pigpio's pulse step at 400 Hz with range 255, µs.
pub const PIGPIO_STEP_US: f64 = 2500.0 / 255.0;

/// A flown step: the true and the estimated pitch after the step.
#[derive(Clone, Debug)]
pub struct FlightStep {
    /// (s since the step, true pitch deg).
    pub truth: Vec<(f64, f64)>,
    /// (s since the step, estimated pitch deg), what the report's logs held.
    pub estimate: Vec<(f64, f64)>,
    /// Mean loop period, s.
    pub mean_period_s: f64,
    pub care_refusals: u32,
    /// Share of passes after the step with a pulse clipped to 1–2 ms.
    pub saturated_share: f64,
}

/// Hover at [`START_ALT_M`] for `settle_s` holding level, then a `step_deg` pitch step for
/// `duration_s`, with `vehicle` as the plant and `cond` as the report's conditions.
pub fn pitch_step(
    vehicle: &Vehicle,
    cond: &Conditions,
    step_deg: f64,
    settle_s: f64,
    duration_s: f64,
    seed: u64,
) -> FlightStep {
    let mut plant = vehicle.clone();
    plant.motor.time_constant_s = cond.motor_lag_s;
    plant.motor.esc_rate_hz = cond.esc_rate_hz;
    plant.motor.thrust_slope_n_per_ms *= cond.battery_thrust_scale;
    plant.inertia_kg_m2 = plant.inertia_kg_m2.map(|j| j * cond.plant_inertia_scale);
    if cond.thrust_reading == ThrustReading::PlantKgPerMs {
        plant.motor.thrust_slope_n_per_ms *= params::GRAVITY_M_S2;
    }
    let mut sim = Sim::new(
        &plant,
        SimConfig {
            seed,
            // The report subtracted its measured gyro bias and calibrated the magnetometer.
            sensor_offsets: false,
            ..SimConfig::default()
        },
    );
    let hover_pw_ms = plant.hover_pw_ms();
    sim.set_state(RigidBodyState::hovering_at(START_ALT_M));
    sim.set_motors_steady([hover_pw_ms * 1000.0; 4]);
    // The allocation's belief: slope and intercept of the fit as the code read it.
    let believed_slope = vehicle.motor.thrust_slope_n_per_ms
        * if cond.thrust_reading == ThrustReading::KgPerMs {
            params::GRAVITY_M_S2
        } else {
            1.0
        };
    let intercept_n = if cond.thrust_reading == ThrustReading::NewtonPerMsWithIntercept {
        1.16
    } else {
        0.0
    };
    let pw_min_ms = vehicle.motor.pw_min_ms;
    // The pilot trims the throttle so that zero torque gives the plant's hover pulse.
    let trim_n = 4.0 * (believed_slope * (hover_pw_ms - pw_min_ms) + intercept_n);
    let arm = vehicle.arm_m;
    let rotor_xy = [(arm, -arm), (-arm, -arm), (-arm, arm), (arm, arm)];

    let mut ctrl = ReportController::new(cond.controller, vehicle.inertia_kg_m2);
    let mut est = cond.estimator.map(ReportEstimator::new);
    let mut clock = cond.timing.map(|t| LoopClock::new(t, seed));
    let (mut last_gyro, mut last_accel, mut last_mag) = (
        Vector3::zeros(),
        Vector3::zeros(),
        Vector3::new(1.0, 0.0, 0.0),
    );
    let level = UnitQuaternion::identity();
    let step_ref = UnitQuaternion::from_euler_angles(0.0, step_deg.to_radians(), 0.0);
    let (mut truth, mut estimate) = (vec![], vec![]);
    let (mut saturated, mut passes, mut step_passes) = (0u32, 0u64, 0u32);
    let mut dt_s = 0.001;
    let t_step = settle_s;
    let t_end = settle_s + duration_s;
    while sim.time_s() < t_end {
        let s = sim.sensors();
        if let Some(imu) = s.imu {
            last_gyro = imu.gyro_rad_s;
            last_accel = imu.accel_m_s2;
            if let Some(m) = imu.mag {
                last_mag = m;
            }
        }
        let (q_est, w_est) = match est.as_mut() {
            Some(e) => match e.update(&last_gyro, &last_accel, &last_mag, dt_s) {
                Some(x) => (x.attitude, x.rate_rad_s),
                None => (level, last_gyro),
            },
            None => (sim.truth().attitude, last_gyro),
        };
        let now = sim.time_s();
        let after_step = now >= t_step;
        let tilt_ref = if after_step { step_ref } else { level };
        let tau = ctrl.torque(&q_est, &w_est, &tilt_ref, dt_s);
        let body = sim.truth();
        let cos_tilt = (q_est * Vector3::z()).z.max(0.5);
        let height_error_m = START_ALT_M + body.pos_ned_m.z;
        let pilot = 1.0 / cos_tilt
            + (1.0 * height_error_m + 1.4 * body.vel_ned_m_s.z) / params::GRAVITY_M_S2;
        let collective_n = trim_n * pilot;
        let mut pw_us = [0.0; 4];
        let mut sat = false;
        for (i, &(x, y)) in rotor_xy.iter().enumerate() {
            let t_i = collective_n / 4.0 + (-y * tau.x + x * tau.y) / (4.0 * arm * arm);
            let mut pw_ms = pw_min_ms + (t_i - intercept_n) / believed_slope;
            if !(vehicle.motor.pw_min_ms..=vehicle.motor.pw_max_ms).contains(&pw_ms) {
                sat = true;
                pw_ms = pw_ms.clamp(vehicle.motor.pw_min_ms, vehicle.motor.pw_max_ms);
            }
            let mut us = pw_ms * 1000.0;
            if cond.pwm_quantized {
                us = (us / PIGPIO_STEP_US).round() * PIGPIO_STEP_US;
            }
            pw_us[i] = us;
        }
        passes += 1;
        if after_step {
            saturated += sat as u32;
            step_passes += 1;
            let t = now - t_step;
            truth.push((t, sim.truth().attitude.euler_angles().1.to_degrees()));
            estimate.push((t, q_est.euler_angles().1.to_degrees()));
        }
        // The pass takes dt_s; its pulses reach the ESCs at its end.
        dt_s = clock.as_mut().map_or(0.001, |c| c.next_period_s());
        sim.advance(dt_s);
        sim.set_motor_pw_us(pw_us);
    }
    FlightStep {
        truth,
        estimate,
        mean_period_s: sim.time_s() / passes.max(1) as f64,
        care_refusals: ctrl.refusals,
        saturated_share: saturated as f64 / step_passes.max(1) as f64,
    }
}
