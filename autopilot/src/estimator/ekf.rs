//! Quaternion EKF for attitude (report section 4.1.2), as a multiplicative error-state filter
//! with gyro-bias estimation and disturbance rejection.
//!
//! How it maps to the report:
//! - Process model (eqs. 24–27): `q ← q ⊗ exp(½(ω − b)Δt)`, the exact exponential of eq. 26
//!   instead of the linearised eq. 27, so the norm is kept without ad-hoc renormalising.
//! - Process noise (eqs. 28–29): the report maps gyro noise into 4-D quaternion space with
//!   `G_t`; in 3-D error coordinates that map is the rotation matrix, and for the NED-frame
//!   error used here an isotropic gyro noise stays isotropic: `Q_θ = σ_g²·Δt·I`.
//! - Measurement `z = q_est` from the FQA (eq. 30): the residual is the error rotation between
//!   the FQA attitude and the prediction, in NED: `q_fqa ⊗ q_pred*` (the body-frame
//!   `q_pred* ⊗ q_fqa` rotated into NED), split into its horizontal part (tilt, from the FQA's
//!   elevation–roll factor, eqs. 19–20) and its vertical part (heading, from the azimuth step,
//!   eqs. 21–22), each with its own noise. The azimuth step tilt-compensates the magnetometer
//!   with the filter's tilt rather than the accelerometer's, so external acceleration does not
//!   leak into heading, and the magnetometer never tilts the estimate.
//!
//! What the report lacked:
//! - Gyro bias: three more states, a random walk, observed through the tilt and heading
//!   residuals in motion and directly (zero-rate update) when the vehicle is at rest.
//! - Sign: residuals are formed from vectors, so the FQA's ±q ambiguity cannot reach them;
//!   the published FQA quaternion is put in the estimate's hemisphere.
//! - External acceleration: the accelerometer is low-passed in a gyro-propagated (almost
//!   inertial) frame, where gravity is constant and a bounded-velocity motion averages out,
//!   and the tilt update is skipped when the filtered norm still departs from g.
//! - Magnetic disturbance: the field norm and dip are tracked; the heading update is skipped
//!   while they depart from the learned reference, and a new field that stays consistent is
//!   adopted after a while. With `mag: None` heading follows the gyro alone.
//!
//! The report's 30 Hz accel/mag low-pass (IMU_ACC_CUTOFF, eqs. 57–58) runs in the same
//! gyro-propagated frame, so it removes vibration without delaying the attitude it measures.

use super::fqa;
use super::lowpass::LowPass;
use crate::types::ImuSample;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Standard gravity, m/s².
const G_M_S2: f64 = params::GRAVITY_M_S2;
/// One-sigma initial tilt error after the first FQA solution, rad: the vehicle may be moving.
const INIT_TILT_SIGMA_RAD: f64 = 0.1;
/// One-sigma initial heading error with a magnetometer, rad.
const INIT_HEADING_SIGMA_RAD: f64 = 0.2;
/// Heading sigma beyond which a magnetometer reading resets heading outright, rad (30°):
/// the linearised update is poor for large errors (e.g. first mag after a start without one).
const HEADING_RESET_SIGMA_RAD: f64 = 0.52;
/// One-sigma initial gyro bias, rad/s (0.6 °/s, a MEMS gyro after its factory trim).
const INIT_BIAS_SIGMA_RAD_S: f64 = 0.01;
/// Largest gyro bias the filter accepts, rad/s (5 °/s): beyond this it is motion, not bias.
const MAX_BIAS_RAD_S: f64 = 0.0873;
/// Time constant of the low-pass filters that judge rest and field consistency, s.
const DETECTOR_TAU_S: f64 = 0.5;
/// Time the rest conditions must hold before the gyro is taken as bias, s.
const REST_MIN_S: f64 = 1.5;
/// Time constant with which the reference field norm and dip follow an undisturbed field, s.
const MAG_REF_TAU_S: f64 = 20.0;
/// Time a disturbed but self-consistent field must persist before it becomes the reference, s.
const MAG_NEW_FIELD_S: f64 = 20.0;
/// Longest step integrated as one, s; longer gaps are clamped (and show as process noise).
const MAX_DT_S: f64 = 0.1;

/// Tuning of the attitude estimator. Noises are densities, so the filter behaves the same
/// at any IMU rate. `Default` is the one fixed parameter set (the parameter-table defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeEstimatorConfig {
    /// Accel/mag low-pass cut-off before the FQA, Hz (IMU_ACC_CUTOFF; report: 30 Hz).
    pub imu_cutoff_hz: f64,
    /// Gyro angle random walk, rad/√s (EKF_GYRO_NOISE).
    pub gyro_noise: f64,
    /// Gyro rate error as a fraction of the rate (scale factor, misalignment), 1
    /// (EKF_GYRO_SCALE). It enters as extra process noise with a 1 s correlation time.
    pub gyro_scale_noise: f64,
    /// Gyro-bias random walk, rad/s/√s (EKF_BIAS_NOISE).
    pub bias_noise: f64,
    /// Tilt measurement noise density of the filtered accelerometer, rad·√s (EKF_TILT_NOISE).
    pub tilt_noise: f64,
    /// Heading measurement noise density of the magnetometer, rad·√s (EKF_HEAD_NOISE).
    pub heading_noise: f64,
    /// Time constant of the accelerometer low-pass in the gyro-propagated frame that averages
    /// out external acceleration, s (EKF_ACC_TAU); 0 disables it.
    pub acc_tau_s: f64,
    /// Tilt update is skipped while the filtered specific force departs from g by more, m/s²
    /// (EKF_ACC_GATE).
    pub acc_gate_m_s2: f64,
    /// Heading update is skipped while the field norm departs from its reference by more than
    /// this fraction (EKF_MAG_NORM_TOL).
    pub mag_norm_tol: f64,
    /// ... or the field dip departs from its reference by more, rad (EKF_MAG_DIP_TOL, in deg).
    pub mag_dip_tol_rad: f64,
    /// At rest the low-passed gyro stays within this of its mean and bias, rad/s
    /// (EKF_REST_GYRO, in deg/s).
    pub rest_gyro_rad_s: f64,
    /// ... and the accelerometer within this of its mean, m/s² (EKF_REST_ACC).
    pub rest_accel_m_s2: f64,
}

impl Default for AttitudeEstimatorConfig {
    fn default() -> Self {
        Self::from_params(&params::ParamSet::default())
    }
}

impl AttitudeEstimatorConfig {
    /// Reads the IMU_ and EKF_ rows of the parameter table.
    pub fn from_params(p: &params::ParamSet) -> Self {
        AttitudeEstimatorConfig {
            imu_cutoff_hz: p.get("IMU_ACC_CUTOFF"),
            gyro_noise: p.get("EKF_GYRO_NOISE"),
            gyro_scale_noise: p.get("EKF_GYRO_SCALE"),
            bias_noise: p.get("EKF_BIAS_NOISE"),
            tilt_noise: p.get("EKF_TILT_NOISE"),
            heading_noise: p.get("EKF_HEAD_NOISE"),
            acc_tau_s: p.get("EKF_ACC_TAU"),
            acc_gate_m_s2: p.get("EKF_ACC_GATE"),
            mag_norm_tol: p.get("EKF_MAG_NORM_TOL"),
            mag_dip_tol_rad: p.get("EKF_MAG_DIP_TOL").to_radians(),
            rest_gyro_rad_s: p.get("EKF_REST_GYRO").to_radians(),
            rest_accel_m_s2: p.get("EKF_REST_ACC"),
        }
    }
}

/// Gravity in a rotating frame, seen through two cascaded first-order low-passes (the
/// report's filter) applied in the gyro-propagated frame and rotated back into the body.
#[derive(Clone, Copy, Debug)]
struct FrameFilter {
    vibration: LowPass<Vector3<f64>>,
    motion_1: LowPass<Vector3<f64>>,
    motion_2: LowPass<Vector3<f64>>,
}

impl FrameFilter {
    fn new(vibration_hz: f64, motion_tau_s: f64) -> Self {
        let motion_hz = motion_cutoff_hz(motion_tau_s);
        FrameFilter {
            vibration: LowPass::new(vibration_hz),
            motion_1: LowPass::new(motion_hz),
            motion_2: LowPass::new(motion_hz),
        }
    }

    fn configure(&mut self, vibration_hz: f64, motion_tau_s: f64) {
        self.vibration.set_cutoff_hz(vibration_hz);
        let motion_hz = motion_cutoff_hz(motion_tau_s);
        self.motion_1.set_cutoff_hz(motion_hz);
        self.motion_2.set_cutoff_hz(motion_hz);
    }

    /// Filters `v_frame` (already rotated into the gyro-propagated frame).
    fn update(&mut self, v_frame: Vector3<f64>, dt_s: f64, with_motion: bool) -> Vector3<f64> {
        let v = self.vibration.update(v_frame, dt_s);
        if with_motion {
            let v = self.motion_1.update(v, dt_s);
            self.motion_2.update(v, dt_s)
        } else {
            v
        }
    }

    fn reset(&mut self) {
        self.vibration.reset();
        self.motion_1.reset();
        self.motion_2.reset();
    }
}

/// Cut-off of each of two cascaded stages whose combined time constant (the time to reach
/// 1 − 1/e… of a step's integral, i.e. the summed RC) is `tau_s`; 0 disables the stage.
fn motion_cutoff_hz(tau_s: f64) -> f64 {
    if tau_s > 0.0 {
        2.0 / (2.0 * core::f64::consts::PI * tau_s)
    } else {
        0.0
    }
}

/// Decides rest from the spread of gyro and accelerometer about their recent means.
#[derive(Clone, Copy, Debug)]
struct RestDetector {
    gyro_mean: LowPass<Vector3<f64>>,
    accel_mean: LowPass<Vector3<f64>>,
    rest_s: f64,
}

impl RestDetector {
    fn new() -> Self {
        let hz = 1.0 / (2.0 * core::f64::consts::PI * DETECTOR_TAU_S);
        RestDetector { gyro_mean: LowPass::new(hz), accel_mean: LowPass::new(hz), rest_s: 0.0 }
    }

    /// True once the vehicle has been still for [`REST_MIN_S`].
    fn update(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>, bias: &Vector3<f64>, dt_s: f64, cfg: &AttitudeEstimatorConfig) -> bool {
        let gm = self.gyro_mean.update(*gyro, dt_s);
        let am = self.accel_mean.update(*accel, dt_s);
        let still = (gyro - gm).norm() < cfg.rest_gyro_rad_s
            && (gm - bias).norm() < cfg.rest_gyro_rad_s
            && gm.amax() < MAX_BIAS_RAD_S
            && (accel - am).norm() < cfg.rest_accel_m_s2;
        self.rest_s = if still { self.rest_s + dt_s } else { 0.0 };
        self.rest_s >= REST_MIN_S
    }
}

/// Tracks the Earth field's norm and dip and flags readings that depart from them.
#[derive(Clone, Copy, Debug)]
struct MagMonitor {
    norm_now: LowPass<f64>,
    dip_now: LowPass<f64>,
    ref_norm: Option<f64>,
    ref_dip_rad: f64,
    candidate_norm: f64,
    candidate_dip_rad: f64,
    candidate_s: f64,
    disturbed: bool,
}

impl MagMonitor {
    fn new() -> Self {
        let hz = 1.0 / (2.0 * core::f64::consts::PI * DETECTOR_TAU_S);
        MagMonitor {
            norm_now: LowPass::new(hz),
            dip_now: LowPass::new(hz),
            ref_norm: None,
            ref_dip_rad: 0.0,
            candidate_norm: 0.0,
            candidate_dip_rad: 0.0,
            candidate_s: 0.0,
            disturbed: false,
        }
    }

    /// Feeds the field in NED (levelled by the current tilt); returns true if it is usable.
    fn update(&mut self, m_ned: &Vector3<f64>, dt_s: f64, cfg: &AttitudeEstimatorConfig) -> bool {
        let n = m_ned.norm();
        if !(n > 0.0) {
            return false;
        }
        let dip = (m_ned.z / n).clamp(-1.0, 1.0).asin();
        let n_now = self.norm_now.update(n, dt_s);
        let dip_now = self.dip_now.update(dip, dt_s);
        let Some(ref_norm) = self.ref_norm else {
            self.ref_norm = Some(n_now);
            self.ref_dip_rad = dip_now;
            return true;
        };
        let off = |norm: f64, dip: f64, r_norm: f64, r_dip: f64| {
            (norm - r_norm).abs() > cfg.mag_norm_tol * r_norm || (dip - r_dip).abs() > cfg.mag_dip_tol_rad
        };
        self.disturbed = off(n_now, dip_now, ref_norm, self.ref_dip_rad);
        if !self.disturbed {
            let a = super::lowpass::alpha(1.0 / (2.0 * core::f64::consts::PI * MAG_REF_TAU_S), dt_s);
            self.ref_norm = Some(ref_norm + a * (n_now - ref_norm));
            self.ref_dip_rad += a * (dip_now - self.ref_dip_rad);
            self.candidate_s = 0.0;
            return true;
        }
        // A disturbed field that stays the same is a new place, not a passing magnet.
        if self.candidate_s == 0.0 || off(n_now, dip_now, self.candidate_norm, self.candidate_dip_rad) {
            self.candidate_norm = n_now;
            self.candidate_dip_rad = dip_now;
            self.candidate_s = dt_s;
        } else {
            self.candidate_s += dt_s;
            if self.candidate_s >= MAG_NEW_FIELD_S {
                self.ref_norm = Some(self.candidate_norm);
                self.ref_dip_rad = self.candidate_dip_rad;
                self.candidate_s = 0.0;
                self.disturbed = false;
                return true;
            }
        }
        false
    }
}

/// Attitude (body→NED) and gyro-bias estimator fed by the IMU. Pure: no I/O, no clock, no
/// allocation.
#[derive(Clone, Debug)]
pub struct AttitudeEstimator {
    cfg: AttitudeEstimatorConfig,
    initialized: bool,
    /// Attitude, body→NED.
    q: UnitQuaternion<f64>,
    /// Gyro bias, rad/s, body frame.
    bias: Vector3<f64>,
    /// Covariance blocks of the error state (NED attitude error rad, body bias error rad/s).
    p_aa: Matrix3<f64>,
    p_ab: Matrix3<f64>,
    p_bb: Matrix3<f64>,
    /// Gyro-propagated frame in which accel and mag are low-passed (body→frame).
    q_frame: UnitQuaternion<f64>,
    accel_filter: FrameFilter,
    mag_filter: FrameFilter,
    rest: RestDetector,
    mag_monitor: MagMonitor,
    rate: Vector3<f64>,
    at_rest: bool,
    mag_used: bool,
    tilt_used: bool,
    last_fqa: Option<UnitQuaternion<f64>>,
    tilt_residual_lp: LowPass<f64>,
    time_s: f64,
    /// Time since the previous magnetometer reading, s (the magnetometer may run slower).
    mag_dt_s: f64,
}

impl AttitudeEstimator {
    pub fn new(cfg: AttitudeEstimatorConfig) -> Self {
        AttitudeEstimator {
            cfg,
            initialized: false,
            q: UnitQuaternion::identity(),
            bias: Vector3::zeros(),
            p_aa: Matrix3::identity() * (INIT_TILT_SIGMA_RAD * INIT_TILT_SIGMA_RAD),
            p_ab: Matrix3::zeros(),
            p_bb: Matrix3::identity() * (INIT_BIAS_SIGMA_RAD_S * INIT_BIAS_SIGMA_RAD_S),
            q_frame: UnitQuaternion::identity(),
            accel_filter: FrameFilter::new(cfg.imu_cutoff_hz, cfg.acc_tau_s),
            mag_filter: FrameFilter::new(cfg.imu_cutoff_hz, 0.0),
            rest: RestDetector::new(),
            mag_monitor: MagMonitor::new(),
            rate: Vector3::zeros(),
            at_rest: false,
            mag_used: false,
            tilt_used: false,
            last_fqa: None,
            tilt_residual_lp: LowPass::new(1.0 / (2.0 * core::f64::consts::PI * DETECTOR_TAU_S)),
            time_s: 0.0,
            mag_dt_s: 0.0,
        }
    }

    /// Changes the tuning live; the state and covariance are kept.
    pub fn set_config(&mut self, cfg: AttitudeEstimatorConfig) {
        self.cfg = cfg;
        self.accel_filter.configure(cfg.imu_cutoff_hz, cfg.acc_tau_s);
        self.mag_filter.configure(cfg.imu_cutoff_hz, 0.0);
    }

    pub fn config(&self) -> &AttitudeEstimatorConfig {
        &self.cfg
    }

    /// Starts again from the next sample's FQA solution.
    pub fn reset(&mut self) {
        *self = AttitudeEstimator::new(self.cfg);
    }

    /// Attitude, body→NED.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.q
    }

    /// Bias-corrected angular rate, rad/s, body frame.
    pub fn rate_rad_s(&self) -> Vector3<f64> {
        self.rate
    }

    /// Estimated gyro bias, rad/s, body frame.
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.bias
    }

    /// One-sigma attitude uncertainty about NED north, east and down, rad.
    pub fn attitude_sigma_rad(&self) -> Vector3<f64> {
        self.p_aa.diagonal().map(f64::sqrt)
    }

    /// One-sigma gyro-bias uncertainty, rad/s, body frame.
    pub fn bias_sigma_rad_s(&self) -> Vector3<f64> {
        self.p_bb.diagonal().map(f64::sqrt)
    }

    /// The last FQA solution (from the filtered accel and mag), in the estimate's hemisphere.
    pub fn fqa_measurement(&self) -> Option<UnitQuaternion<f64>> {
        self.last_fqa
    }

    /// Whether the last step judged the vehicle at rest (and used the gyro as bias).
    pub fn at_rest(&self) -> bool {
        self.at_rest
    }

    /// Whether the last step used the magnetometer for heading (false while disturbed).
    pub fn mag_used(&self) -> bool {
        self.mag_used
    }

    /// Whether the last step used the accelerometer for tilt (false under acceleration).
    pub fn tilt_used(&self) -> bool {
        self.tilt_used
    }

    /// True when tilt is known within 2°, heading within 10° (or there is no magnetometer
    /// and heading is relative), bias within 0.3 °/s, and the tilt residual has settled.
    pub fn converged(&self) -> bool {
        let sigma = self.attitude_sigma_rad();
        let bias = self.bias_sigma_rad_s();
        self.initialized
            && self.time_s > REST_MIN_S
            && sigma.x.max(sigma.y) < 2f64.to_radians()
            && (sigma.z < 10f64.to_radians() || self.mag_monitor.ref_norm.is_none())
            && bias.amax() < 0.3f64.to_radians()
            && self.tilt_residual_lp.value().is_some_and(|r| r < 3f64.to_radians())
    }

    /// Processes one IMU sample taken `dt_s` after the previous one; returns the attitude,
    /// body→NED. Before the first usable accelerometer reading it returns the identity.
    pub fn update(&mut self, imu: &ImuSample, dt_s: f64) -> UnitQuaternion<f64> {
        let dt = if dt_s.is_finite() && dt_s > 0.0 { dt_s.min(MAX_DT_S) } else { 0.0 };
        let gyro_ok = imu.gyro_rad_s.iter().all(|v| v.is_finite());
        let accel_ok = imu.accel_m_s2.iter().all(|v| v.is_finite()) && imu.accel_m_s2.norm() > 0.1 * G_M_S2;
        let mag = imu.mag.filter(|m| m.iter().all(|v| v.is_finite()) && m.norm() > 0.0);

        if !self.initialized {
            if accel_ok {
                self.initialize(&imu.accel_m_s2, mag.as_ref());
            }
            self.rate = if gyro_ok { imu.gyro_rad_s - self.bias } else { Vector3::zeros() };
            return self.q;
        }
        self.time_s += dt;

        // Predict (eqs. 24–29).
        if gyro_ok {
            self.rate = imu.gyro_rad_s - self.bias;
            self.predict(dt);
        }

        // Low-pass accel and mag in the gyro-propagated frame, then back into the body.
        let frame_inv = self.q_frame.inverse();
        let accel = if accel_ok {
            let a = self.accel_filter.update(self.q_frame * imu.accel_m_s2, dt, true);
            Some(frame_inv * a)
        } else {
            None
        };
        self.mag_dt_s = (self.mag_dt_s + dt).min(MAX_DT_S);
        let mag_dt = self.mag_dt_s;
        let mag = mag.map(|m| {
            self.mag_dt_s = 0.0;
            frame_inv * self.mag_filter.update(self.q_frame * m, mag_dt, false)
        });

        let mut dx_att = Vector3::zeros();
        let mut dx_bias = Vector3::zeros();

        // Tilt: the FQA's down axis, mapped by the prediction, should be NED down.
        self.tilt_used = false;
        if let Some(a) = accel {
            let gate_ok = (a.norm() - G_M_S2).abs() < self.cfg.acc_gate_m_s2;
            let down_ned = self.q * (-a / a.norm());
            let r = shortest_arc_to_down(&down_ned);
            self.tilt_residual_lp.update(r.norm(), dt);
            if gate_ok && dt > 0.0 {
                let var = self.cfg.tilt_noise * self.cfg.tilt_noise / dt;
                self.scalar_update(0, r.x, var, &mut dx_att, &mut dx_bias);
                self.scalar_update(1, r.y, var, &mut dx_att, &mut dx_bias);
                self.tilt_used = true;
            }
            self.inject(&mut dx_att, &mut dx_bias);
        }

        // Heading: the horizontal field, levelled by the filter's tilt, should point north.
        self.mag_used = false;
        if let Some(m) = mag {
            let m_ned = self.q * m;
            let usable = self.mag_monitor.update(&m_ned, mag_dt, &self.cfg);
            let horizontal = m_ned.x.hypot(m_ned.y);
            if usable && horizontal > 0.017 * m_ned.norm() && mag_dt > 0.0 {
                let residual = -m_ned.y.atan2(m_ned.x);
                if self.p_aa[(2, 2)].sqrt() > HEADING_RESET_SIGMA_RAD {
                    self.reset_heading(residual);
                } else {
                    let var = self.cfg.heading_noise * self.cfg.heading_noise / mag_dt;
                    self.scalar_update(2, residual, var, &mut dx_att, &mut dx_bias);
                }
                self.mag_used = true;
            }
        }

        // Zero-rate update: at rest the gyro reads its bias.
        self.at_rest = false;
        if gyro_ok && accel_ok && dt > 0.0 {
            self.at_rest = self.rest.update(&imu.gyro_rad_s, &imu.accel_m_s2, &self.bias, dt, &self.cfg);
            if self.at_rest {
                let var = self.cfg.gyro_noise * self.cfg.gyro_noise / dt;
                for i in 0..3 {
                    let residual = imu.gyro_rad_s[i] - self.bias[i];
                    self.scalar_update(3 + i, residual, var, &mut dx_att, &mut dx_bias);
                }
            }
        }
        self.inject(&mut dx_att, &mut dx_bias);

        if let (Some(a), Some(m)) = (accel, mag) {
            self.last_fqa = fqa::fqa(&a, &m).map(|q| fqa::same_hemisphere(&q, &self.q));
        }
        self.q
    }

    fn initialize(&mut self, accel: &Vector3<f64>, mag: Option<&Vector3<f64>>) {
        let Some(tilt) = fqa::tilt(accel) else { return };
        let with_heading = mag.and_then(|m| fqa::azimuth(&tilt, m));
        self.q = match with_heading {
            Some(psi) => fqa::azimuth_quaternion(psi) * tilt,
            None => tilt,
        };
        let heading_sigma = if with_heading.is_some() { INIT_HEADING_SIGMA_RAD } else { core::f64::consts::PI };
        self.p_aa = Matrix3::from_diagonal(&Vector3::new(
            INIT_TILT_SIGMA_RAD.powi(2),
            INIT_TILT_SIGMA_RAD.powi(2),
            heading_sigma.powi(2),
        ));
        self.p_ab = Matrix3::zeros();
        self.p_bb = Matrix3::identity() * INIT_BIAS_SIGMA_RAD_S.powi(2);
        self.q_frame = self.q;
        self.accel_filter.reset();
        self.mag_filter.reset();
        self.accel_filter.update(self.q_frame * accel, 0.0, true);
        if let Some(m) = mag {
            self.mag_filter.update(self.q_frame * m, 0.0, false);
        }
        self.initialized = true;
        self.time_s = 0.0;
    }

    fn predict(&mut self, dt: f64) {
        let step = UnitQuaternion::from_scaled_axis(self.rate * dt);
        self.q = renormalized(self.q * step);
        self.q_frame = renormalized(self.q_frame * step);
        // World-frame error: δθ' = δθ − R·Δt·δb + noise (the bias error rotates into NED).
        let r_dt = self.q.to_rotation_matrix().into_inner() * dt;
        let rate_noise = self.cfg.gyro_scale_noise * self.rate.norm();
        // A rate-proportional error is correlated over about a second, not white: its
        // variance per step is (k·|ω|)²·Δt·(1 s).
        let q_att = (self.cfg.gyro_noise * self.cfg.gyro_noise + rate_noise * rate_noise) * dt;
        let q_bias = self.cfg.bias_noise * self.cfg.bias_noise * dt;
        let rp_bb = r_dt * self.p_bb;
        let rp_ba = r_dt * self.p_ab.transpose();
        self.p_aa += -rp_ba - rp_ba.transpose() + rp_bb * r_dt.transpose() + Matrix3::identity() * q_att;
        self.p_ab -= rp_bb;
        self.p_bb += Matrix3::identity() * q_bias;
    }

    /// Kalman update with one scalar measurement of error-state component `index`
    /// (0–2 NED attitude, 3–5 body bias): `residual = z − h(x_pred)`, `var` its variance.
    fn scalar_update(&mut self, index: usize, residual: f64, var: f64, dx_att: &mut Vector3<f64>, dx_bias: &mut Vector3<f64>) {
        let (col_a, col_b) = if index < 3 {
            (self.p_aa.column(index).into_owned(), self.p_ab.row(index).transpose())
        } else {
            (self.p_ab.column(index - 3).into_owned(), self.p_bb.column(index - 3).into_owned())
        };
        let s = if index < 3 { col_a[index] } else { col_b[index - 3] } + var;
        if !(s > 0.0) || !residual.is_finite() {
            return;
        }
        let innovation = residual - if index < 3 { dx_att[index] } else { dx_bias[index - 3] };
        *dx_att += col_a * (innovation / s);
        *dx_bias += col_b * (innovation / s);
        self.p_aa -= col_a * col_a.transpose() / s;
        self.p_ab -= col_a * col_b.transpose() / s;
        self.p_bb -= col_b * col_b.transpose() / s;
    }

    /// Moves the error state into the nominal state and zeroes it.
    fn inject(&mut self, dx_att: &mut Vector3<f64>, dx_bias: &mut Vector3<f64>) {
        if dx_att.iter().chain(dx_bias.iter()).all(|v| *v == 0.0) {
            return;
        }
        self.q = renormalized(UnitQuaternion::from_scaled_axis(*dx_att) * self.q);
        self.bias += *dx_bias;
        self.bias = self.bias.map(|b| b.clamp(-MAX_BIAS_RAD_S, MAX_BIAS_RAD_S));
        *dx_att = Vector3::zeros();
        *dx_bias = Vector3::zeros();
        // Keep P symmetric against rounding.
        self.p_aa = (self.p_aa + self.p_aa.transpose()) * 0.5;
        self.p_bb = (self.p_bb + self.p_bb.transpose()) * 0.5;
    }

    /// Turns the estimate about NED down by `angle_rad` and restarts heading uncertainty.
    fn reset_heading(&mut self, angle_rad: f64) {
        self.q = renormalized(UnitQuaternion::from_scaled_axis(Vector3::z() * angle_rad) * self.q);
        let heading_var = INIT_HEADING_SIGMA_RAD * INIT_HEADING_SIGMA_RAD;
        for i in 0..3 {
            self.p_aa[(2, i)] = 0.0;
            self.p_aa[(i, 2)] = 0.0;
            self.p_ab[(2, i)] = 0.0;
        }
        self.p_aa[(2, 2)] = heading_var;
    }
}

/// Rotation vector (NED, horizontal) that turns the unit vector `down_ned` onto NED down.
fn shortest_arc_to_down(down_ned: &Vector3<f64>) -> Vector3<f64> {
    // Axis down_ned × e_D = (y, −x, 0); angle from its sine and cosine.
    let s = down_ned.x.hypot(down_ned.y);
    let angle = s.atan2(down_ned.z);
    if s < 1e-12 {
        // Exactly up: any horizontal axis turns it down; exactly down: nothing to do.
        return if down_ned.z < 0.0 { Vector3::new(angle, 0.0, 0.0) } else { Vector3::zeros() };
    }
    Vector3::new(down_ned.y, -down_ned.x, 0.0) * (angle / s)
}

fn renormalized(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let c = q.into_inner();
    UnitQuaternion::new_unchecked(Quaternion::from(c.coords / c.coords.norm()))
}
