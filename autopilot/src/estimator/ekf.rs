//! Quaternion EKF for attitude (report section 4.1.2), as a multiplicative error-state filter
//! with gyro-bias estimation and disturbance rejection.
//!
//! How it maps to the report:
//! - Process model (eqs. 24–27): `q ← q ⊗ exp(½(ω − b)Δt)`, the exact exponential of eq. 26
//!   instead of the linearised eq. 27, which does not keep the norm.
//! - Process noise (eqs. 28–29): the report maps gyro noise into 4-D quaternion space with
//!   `G_t`; in 3-D error coordinates that map is the rotation matrix, and for the NED-frame
//!   error used here an isotropic gyro noise stays isotropic: `Q_θ = σ_θ²·Δt·I`, where
//!   `σ_θ² = σ_g² + (k·|ω|)²·1 s` adds a rate-proportional (scale-factor) error to the noise.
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
//! - Magnetic disturbance (as VQF, Laidig & Seel 2023): the field norm and dip are tracked;
//!   the heading update is skipped while they depart from the learned reference, and a new
//!   field that stays consistent is adopted once it has persisted for MAG_NEW_FIELD_S of
//!   turning: at rest a magnet carried along looks as steady as a new place.
//! - A magnet carried along (`carried`): while the field is rejected and the body turns,
//!   its body-frame offset is learned, and the reading less it is used once it matches the
//!   reference norm and dip; the gyro alone drifts (about 0.1 °/s at 200 °/s on BROAD).
//!   With `mag: None` heading follows the gyro alone.
//! - Field trust: in motion the heading noise is EKF_HEAD_STEADY scaled by the field's
//!   steadiness score (`steady`: norm, dip and heading-residual wander against their
//!   tolerances), at most EKF_HEAD_NOISE, large because the body may cross an uneven indoor
//!   field and tilt errors reach heading times tan(dip); a steady field lets heading follow
//!   it out of a gyro scale error. At rest the
//!   tilt is exact and the field cannot change, so the smaller EKF_HEAD_REST applies, and the
//!   heading variance is held at the field's own direction error (3°) or more, so a long rest
//!   keeps taking out the heading error carried from motion instead of growing sure of it.
//! - Rest: detected from gyro and accelerometer spread (EKF_REST_*); the gyro then reads its
//!   bias on all three axes (zero-rate update with the measured scatter as noise), so heading
//!   does not drift however long the rest.
//!
//! - Over-confidence: a tilt or heading residual that persists far beyond what the covariance
//!   explains (a corrupted first reading, a gyro glitch) widens the covariance to match.
//!
//! The report's 30 Hz accel/mag low-pass (IMU_ACC_CUTOFF, eqs. 57–58) runs in the same
//! gyro-propagated frame, so it removes vibration without delaying the attitude it measures.
//! Noises are densities, so the tuning does not depend on the IMU rate; at low rates the
//! tilt and heading time constants are about `σ_tilt/σ_g` and `σ_head/σ_g`.

use super::carried::{CarriedMagnet, FieldReference};
use super::fqa;
use super::lowpass::LowPass;
use super::rest::{RestDetector, DETECTOR_TAU_S, MAX_BIAS_RAD_S, REST_MIN_S};
use super::steady::{SteadyField, SteadyTolerance};
use crate::types::ImuSample;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Standard gravity, m/s².
const G_M_S2: f64 = params::GRAVITY_M_S2;
/// One-sigma initial tilt error after the first FQA solution, rad: the vehicle may be moving.
const INIT_TILT_SIGMA_RAD: f64 = 0.1;
/// One-sigma initial heading error with a magnetometer, rad: one reading, whose tilt error
/// reaches heading amplified by tan(dip), and which may be disturbed.
const INIT_HEADING_SIGMA_RAD: f64 = 0.5;
/// Heading sigma beyond which a magnetometer reading resets heading outright, rad (30°):
/// the linearised update is poor for large errors (e.g. first mag after a start without one).
const HEADING_RESET_SIGMA_RAD: f64 = 0.52;
/// One-sigma initial gyro bias, rad/s (1.1 °/s; the report's MPU-9250 had 0.0185 rad/s).
const INIT_BIAS_SIGMA_RAD_S: f64 = 0.02;
/// Gyro-bias uncertainty below which arming is allowed, rad/s (0.02 °/s: 0.013° of tilt at
/// the default tilt time constant); a few hundred samples of rest reach it.
const BIAS_ARM_SIGMA_RAD_S: f64 = 3.5e-4;
/// Time into a rest before arming is allowed, s: the tilt's time constant at rest
/// (EKF_TILT_REST / EKF_GYRO_NOISE), so the drift an unlearnt bias left is gone.
const REST_ARM_S: f64 = 0.5;
/// Time constant of the low-pass filters on the field norm and dip, s: short, so a magnet
/// is caught within a few samples, yet it halves the magnetometer's noise.
const MAG_DETECT_TAU_S: f64 = 0.05;
/// Floor of the gyro noise assumed at rest, rad/√s, should the measured scatter be zero
/// (a quantised gyro can read the same value for a while).
const REST_GYRO_NOISE_FLOOR: f64 = 1e-5;
/// Time constant with which the reference field norm and dip follow an undisturbed field, s.
const MAG_REF_TAU_S: f64 = 20.0;
/// Time a disturbed but self-consistent field must persist before it becomes the reference, s.
const MAG_NEW_FIELD_S: f64 = 20.0;
/// Time the field must agree with the provisional start-up reference before that reference
/// is trusted and disturbances are rejected, s.
const MAG_FIRST_FIELD_S: f64 = 5.0;
/// Time constant with which the provisional reference follows the field, s.
const MAG_FIRST_REF_TAU_S: f64 = 1.0;
/// Time a field must agree with the reference again after a disturbance before it is used,
/// s: a magnet carried along a turning body lines up with the Earth field only in passing
/// (well under a second at 20°/s), while an Earth field that is back stays back.
const MAG_CLEAR_S: f64 = 2.0;
/// A candidate field gathers time only while the body turns faster than this, rad/s (20°/s,
/// VQF's magNewMinGyr): a magnet carried along keeps norm and dip fixed until the body turns.
const MAG_NEW_MIN_RATE_RAD_S: f64 = 0.349;
/// Direction error of an indoor field at one spot, rad (3°): at rest the same error is read
/// again and again, so no amount of averaging makes heading surer than this.
const MAG_FIELD_SIGMA_RAD: f64 = 0.052;
/// Heading is not updated while the tilt is less certain than this, rad (3°).
const HEADING_MAX_TILT_SIGMA_RAD: f64 = 0.052;
/// Time constant of the heading divergence guard's average, s.
const HEADING_GUARD_TAU_S: f64 = 10.0;
/// 15°: a heading residual persisting beyond this (and 3 expected sigmas) widens P.
const HEADING_DIVERGENCE_MIN_RAD: f64 = 0.26;
/// A persistent tilt residual (low-passed over twice EKF_ACC_TAU) beyond this many expected
/// sigmas, and beyond DIVERGENCE_MIN_RAD, widens the tilt covariance to match it.
const DIVERGENCE_SIGMAS: f64 = 3.0;
/// 5°: ten times the steady tilt uncertainty, more than any averaged-out motion leaves.
const DIVERGENCE_MIN_RAD: f64 = 0.087;
/// Longest step integrated as one, s; longer gaps are clamped (and show as process noise).
const MAX_DT_S: f64 = 0.1;

/// Tuning of the attitude estimator. Noises are densities, so the filter behaves the same
/// at any IMU rate. `Default` is the one fixed parameter set (the parameter-table defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeEstimatorConfig {
    /// Accel/mag low-pass cut-off before the FQA, Hz (IMU_ACC_CUTOFF; report: 30 Hz).
    pub imu_cutoff_hz: f64,
    /// Gyro angle random walk in flight (rotor vibration included), rad/√s (EKF_GYRO_NOISE).
    pub gyro_noise: f64,
    /// Gyro rate error as a fraction of the rate (scale factor, misalignment), 1
    /// (EKF_GYRO_SCALE). It enters as extra process noise with a 1 s correlation time.
    pub gyro_scale_noise: f64,
    /// Gyro-bias random walk, rad/s/√s (EKF_BIAS_NOISE).
    pub bias_noise: f64,
    /// Tilt measurement noise density of the filtered accelerometer, rad·√s (EKF_TILT_NOISE).
    pub tilt_noise: f64,
    /// ... at rest, rad·√s (EKF_TILT_REST): the accelerometer then reads gravity alone.
    pub tilt_noise_rest: f64,
    /// ... and while the acceleration taken off the accelerometer is the trajectory's own
    /// (a position setpoint flown without fix velocities), rad·√s (EKF_TILT_PLAN).
    pub tilt_noise_planned: f64,
    /// The motion stages' time constant then, s (EKF_ACC_TAU_PLAN).
    pub acc_tau_planned_s: f64,
    /// Heading measurement noise density of the magnetometer in motion, rad·√s
    /// (EKF_HEAD_NOISE).
    pub heading_noise: f64,
    /// ... and at rest, rad·√s (EKF_HEAD_REST): the tilt is then exact and the field does
    /// not change, so heading follows the magnetometer faster.
    pub heading_noise_rest: f64,
    /// ... and in motion while the field is steady, rad·√s (EKF_HEAD_STEADY).
    pub heading_noise_steady: f64,
    /// What counts as a steady field (EKF_STEADY_NORM, EKF_STEADY_DIP, EKF_STEADY_HEAD).
    pub steady: SteadyTolerance,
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
    /// At rest the gyro stays within this of its 0.5 s mean, and that mean within this of
    /// the bias, rad/s (EKF_REST_GYRO, in deg/s).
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
            imu_cutoff_hz: p.get(params::Param::IMU_ACC_CUTOFF),
            gyro_noise: p.get(params::Param::EKF_GYRO_NOISE),
            gyro_scale_noise: p.get(params::Param::EKF_GYRO_SCALE),
            bias_noise: p.get(params::Param::EKF_BIAS_NOISE),
            tilt_noise: p.get(params::Param::EKF_TILT_NOISE),
            tilt_noise_rest: p.get(params::Param::EKF_TILT_REST),
            tilt_noise_planned: p.get(params::Param::EKF_TILT_PLAN),
            acc_tau_planned_s: p.get(params::Param::EKF_ACC_TAU_PLAN),
            heading_noise: p.get(params::Param::EKF_HEAD_NOISE),
            heading_noise_rest: p.get(params::Param::EKF_HEAD_REST),
            heading_noise_steady: p.get(params::Param::EKF_HEAD_STEADY),
            steady: SteadyTolerance {
                norm: p.get(params::Param::EKF_STEADY_NORM),
                dip_rad: p.get(params::Param::EKF_STEADY_DIP).to_radians(),
                heading_rad: p.get(params::Param::EKF_STEADY_HEAD).to_radians(),
            },
            acc_tau_s: p.get(params::Param::EKF_ACC_TAU),
            acc_gate_m_s2: p.get(params::Param::EKF_ACC_GATE),
            mag_norm_tol: p.get(params::Param::EKF_MAG_NORM_TOL),
            mag_dip_tol_rad: p.get(params::Param::EKF_MAG_DIP_TOL).to_radians(),
            rest_gyro_rad_s: p.get(params::Param::EKF_REST_GYRO).to_radians(),
            rest_accel_m_s2: p.get(params::Param::EKF_REST_ACC),
        }
    }
}

/// A vector fixed in a rotating frame, seen through the report's low-pass against vibration
/// and two more against motion, all applied in the gyro-propagated frame. The motion stages
/// start as a running mean, so a disturbed first reading is forgotten within a few samples.
#[derive(Clone, Copy, Debug)]
struct FrameFilter {
    vibration: LowPass<Vector3<f64>>,
    motion_1: LowPass<Vector3<f64>>,
    motion_2: LowPass<Vector3<f64>>,
    samples: u32,
    /// A rest has begun: the motion stages follow the reading instead of averaging it.
    still: bool,
}

impl FrameFilter {
    fn new(vibration_hz: f64, motion_tau_s: f64) -> Self {
        let motion_hz = motion_cutoff_hz(motion_tau_s);
        FrameFilter {
            vibration: LowPass::new(vibration_hz),
            motion_1: LowPass::new(motion_hz),
            motion_2: LowPass::new(motion_hz),
            samples: 0,
            still: false,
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
        if with_motion && self.still {
            // At rest there is no motion to average out: the motion stages would only keep
            // the frame's drift under a not yet learnt gyro bias (τ × bias, 2° at 1 °/s).
            self.samples = self.samples.saturating_add(1);
            self.motion_1.reset_to(v);
            self.motion_2.reset_to(v);
            v
        } else if with_motion {
            self.samples = self.samples.saturating_add(1);
            let a = super::lowpass::alpha(self.motion_1.cutoff_hz(), dt_s)
                .max(1.0 / self.samples as f64);
            let v = self.motion_1.update_with_alpha(v, a);
            self.motion_2.update_with_alpha(v, a)
        } else {
            v
        }
    }

    fn reset(&mut self) {
        self.vibration.reset();
        self.motion_1.reset();
        self.motion_2.reset();
        self.samples = 0;
    }
}

/// Cut-off of each of two cascaded first-order stages whose time constants add up to
/// `tau_s` (the pair's delay at low frequency); 0 disables them.
fn motion_cutoff_hz(tau_s: f64) -> f64 {
    if tau_s > 0.0 {
        2.0 / (2.0 * core::f64::consts::PI * tau_s)
    } else {
        0.0
    }
}

/// Cut-off of the divergence guard's average: a time constant of twice EKF_ACC_TAU.
fn guard_cutoff_hz(acc_tau_s: f64) -> f64 {
    1.0 / (2.0 * core::f64::consts::PI * 2.0 * acc_tau_s.max(DETECTOR_TAU_S))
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
    /// Whether a reference has been confirmed, other than the start-up reading.
    confirmed: bool,
    /// Time the field has agreed with the reference, s (since start-up, then since the last
    /// disturbance).
    undisturbed_s: f64,
}

impl MagMonitor {
    fn new() -> Self {
        let hz = 1.0 / (2.0 * core::f64::consts::PI * MAG_DETECT_TAU_S);
        MagMonitor {
            norm_now: LowPass::new(hz),
            dip_now: LowPass::new(hz),
            ref_norm: None,
            ref_dip_rad: 0.0,
            candidate_norm: 0.0,
            candidate_dip_rad: 0.0,
            candidate_s: 0.0,
            disturbed: false,
            confirmed: false,
            undisturbed_s: 0.0,
        }
    }

    /// The confirmed reference field, if any (the start-up reading is not one).
    fn reference(&self, cfg: &AttitudeEstimatorConfig) -> Option<FieldReference> {
        let norm = self.ref_norm.filter(|_| self.confirmed)?;
        Some(FieldReference {
            norm,
            dip_rad: self.ref_dip_rad,
            norm_tol: cfg.mag_norm_tol,
            dip_tol_rad: cfg.mag_dip_tol_rad,
        })
    }

    /// Feeds the field in NED (levelled by the current tilt) and the body rate (rad/s);
    /// returns true if the field is usable.
    fn update(
        &mut self,
        m_ned: &Vector3<f64>,
        dt_s: f64,
        rate_rad_s: f64,
        cfg: &AttitudeEstimatorConfig,
    ) -> bool {
        let n = m_ned.norm();
        if n.is_nan() || n <= 0.0 {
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
            (norm - r_norm).abs() > cfg.mag_norm_tol * r_norm
                || (dip - r_dip).abs() > cfg.mag_dip_tol_rad
        };
        let tau_hz = |tau_s: f64| 1.0 / (2.0 * core::f64::consts::PI * tau_s);
        self.disturbed = off(n_now, dip_now, ref_norm, self.ref_dip_rad);
        if !self.confirmed {
            // Until a field has held steady for a while the reference is provisional: it
            // follows the field quickly (the first reading may be disturbed or badly levelled).
            let a = super::lowpass::alpha(tau_hz(MAG_FIRST_REF_TAU_S), dt_s);
            self.ref_norm = Some(ref_norm + a * (n_now - ref_norm));
            self.ref_dip_rad += a * (dip_now - self.ref_dip_rad);
            self.undisturbed_s = if self.disturbed {
                0.0
            } else {
                self.undisturbed_s + dt_s
            };
            self.confirmed = self.undisturbed_s >= MAG_FIRST_FIELD_S;
            self.disturbed = false;
            return true;
        }
        if !self.disturbed {
            let a = super::lowpass::alpha(tau_hz(MAG_REF_TAU_S), dt_s);
            self.ref_norm = Some(ref_norm + a * (n_now - ref_norm));
            self.ref_dip_rad += a * (dip_now - self.ref_dip_rad);
            self.candidate_s = 0.0;
            self.undisturbed_s += dt_s;
            return self.undisturbed_s >= MAG_CLEAR_S;
        }
        self.undisturbed_s = 0.0;
        // A disturbed field that stays the same is a new place, not a passing magnet.
        if self.candidate_s == 0.0
            || off(n_now, dip_now, self.candidate_norm, self.candidate_dip_rad)
        {
            self.candidate_norm = n_now;
            self.candidate_dip_rad = dip_now;
            self.candidate_s = dt_s;
        } else {
            // Only turning proves the field is the place's and not a magnet carried along.
            if rate_rad_s >= MAG_NEW_MIN_RATE_RAD_S {
                self.candidate_s += dt_s;
            }
            if self.candidate_s >= MAG_NEW_FIELD_S {
                self.ref_norm = Some(self.candidate_norm);
                self.ref_dip_rad = self.candidate_dip_rad;
                self.candidate_s = 0.0;
                self.disturbed = false;
                self.undisturbed_s = MAG_CLEAR_S;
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
    /// See [`AttitudeEstimator::set_motion_planned`].
    motion_planned: bool,
    accel_filter: FrameFilter,
    mag_filter: FrameFilter,
    rest: RestDetector,
    mag_monitor: MagMonitor,
    /// The offset of a magnet carried along, learned while the field is rejected.
    carried: CarriedMagnet,
    /// Whether the field in motion is steady enough to follow closely.
    steady: SteadyField,
    field_score: f64,
    rate: Vector3<f64>,
    at_rest: bool,
    mag_used: bool,
    tilt_used: bool,
    last_fqa: Option<UnitQuaternion<f64>>,
    tilt_residual_lp: LowPass<f64>,
    /// The tilt residual averaged over seconds, NED, rad: the divergence guard.
    tilt_guard: LowPass<Vector3<f64>>,
    /// The heading residual averaged over HEADING_GUARD_TAU_S, rad.
    heading_guard: LowPass<f64>,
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
            motion_planned: false,
            mag_filter: FrameFilter::new(cfg.imu_cutoff_hz, 0.0),
            rest: RestDetector::new(),
            mag_monitor: MagMonitor::new(),
            carried: CarriedMagnet::new(),
            steady: SteadyField::new(),
            field_score: f64::INFINITY,
            rate: Vector3::zeros(),
            at_rest: false,
            mag_used: false,
            tilt_used: false,
            last_fqa: None,
            tilt_residual_lp: LowPass::new(1.0 / (2.0 * core::f64::consts::PI * DETECTOR_TAU_S)),
            tilt_guard: LowPass::with_state(guard_cutoff_hz(cfg.acc_tau_s), Vector3::zeros()),
            heading_guard: LowPass::with_state(
                1.0 / (2.0 * core::f64::consts::PI * HEADING_GUARD_TAU_S),
                0.0,
            ),
            time_s: 0.0,
            mag_dt_s: 0.0,
        }
    }

    /// Changes the tuning live; the state and covariance are kept.
    pub fn set_config(&mut self, cfg: AttitudeEstimatorConfig) {
        self.cfg = cfg;
        self.accel_filter
            .configure(cfg.imu_cutoff_hz, self.motion_tau_s());
        self.mag_filter.configure(cfg.imu_cutoff_hz, 0.0);
        self.tilt_guard
            .set_cutoff_hz(guard_cutoff_hz(cfg.acc_tau_s));
    }

    pub fn config(&self) -> &AttitudeEstimatorConfig {
        &self.cfg
    }

    /// Whether the acceleration taken off the accelerometer is the trajectory's planned one
    /// (see [`AttitudeEstimatorConfig::tilt_noise_planned`]): what is left of the motion is
    /// then the tracking error, so the tilt averages less and trusts more. In SITL with
    /// vision the in-flight tilt error, regrowing from the gyro's bias walk, held 0.1–0.15°;
    /// now it averages 0.06° (seed 1). With fixes the plan is corrected by what they saw
    /// it miss ([`crate::estimator::motion`]); without a setpoint the fixes' differenced
    /// acceleration alone is taken off, whose noise and lag the default averaging is for.
    pub fn set_motion_planned(&mut self, planned: bool) {
        if planned != self.motion_planned {
            self.motion_planned = planned;
            self.accel_filter
                .configure(self.cfg.imu_cutoff_hz, self.motion_tau_s());
        }
    }

    pub fn motion_planned(&self) -> bool {
        self.motion_planned
    }

    fn motion_tau_s(&self) -> f64 {
        if self.motion_planned {
            self.cfg.acc_tau_planned_s
        } else {
            self.cfg.acc_tau_s
        }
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

    /// True when the gyro bias is known to [`BIAS_ARM_SIGMA_RAD_S`] on every axis: what
    /// arming waits for. The tilt correction trails an unknown bias by about its time
    /// constant, so the 1.1 °/s of the report's gyro, still unlearnt at a quick arming, left
    /// the estimate 0.7° off level, which the position loop flew as 4 cm of offset.
    /// At rest it also waits [`REST_ARM_S`] into the rest, for the tilt to follow.
    pub fn bias_settled(&self) -> bool {
        self.bias_sigma_rad_s().amax() < BIAS_ARM_SIGMA_RAD_S
            && (!self.at_rest || self.rest.rest_s >= REST_MIN_S + REST_ARM_S)
    }

    /// True when tilt is known within 2°, heading within 15° (or there is no magnetometer
    /// and heading is relative), bias within 0.3 °/s, and the tilt residual has settled.
    pub fn converged(&self) -> bool {
        let sigma = self.attitude_sigma_rad();
        let bias = self.bias_sigma_rad_s();
        self.initialized
            && self.time_s > REST_MIN_S
            && sigma.x.max(sigma.y) < 2f64.to_radians()
            && (sigma.z < 15f64.to_radians() || self.mag_monitor.ref_norm.is_none())
            && bias.amax() < 0.3f64.to_radians()
            && self
                .tilt_residual_lp
                .value()
                .is_some_and(|r| r < 3f64.to_radians())
    }

    /// Processes one IMU sample taken `dt_s` after the previous one; returns the attitude,
    /// body→NED. Before the first usable accelerometer reading it returns the identity.
    pub fn update(&mut self, imu: &ImuSample, dt_s: f64) -> UnitQuaternion<f64> {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s.min(MAX_DT_S)
        } else {
            0.0
        };
        let gyro_ok = imu.gyro_rad_s.iter().all(|v| v.is_finite());
        let accel_ok =
            imu.accel_m_s2.iter().all(|v| v.is_finite()) && imu.accel_m_s2.norm() > 0.1 * G_M_S2;
        let mag = imu
            .mag
            .filter(|m| m.iter().all(|v| v.is_finite()) && m.norm() > 0.0);

        if !self.initialized {
            if accel_ok {
                self.initialize(&imu.accel_m_s2, mag.as_ref());
            }
            self.rate = if gyro_ok {
                imu.gyro_rad_s - self.bias
            } else {
                Vector3::zeros()
            };
            return self.q;
        }
        self.time_s += dt;

        // Predict (eqs. 24–29).
        if gyro_ok {
            self.rate = imu.gyro_rad_s - self.bias;
            self.predict(dt);
        }

        // Rest first: it sets how far the magnetometer and the
        // accelerometer are trusted.
        self.at_rest = false;
        if gyro_ok && accel_ok && dt > 0.0 {
            // The bias test allows for the bias's own uncertainty, so a bias larger than the
            // rest threshold can still be found at the first rest.
            let bias_tol = self.cfg.rest_gyro_rad_s + 3.0 * self.bias_sigma_rad_s().amax();
            self.at_rest = self.rest.update(
                &imu.gyro_rad_s,
                &imu.accel_m_s2,
                &self.bias,
                bias_tol,
                dt,
                (self.cfg.rest_gyro_rad_s, self.cfg.rest_accel_m_s2),
            );
        }
        // Only as a rest begins: after that the frame holds still and averaging helps.
        self.accel_filter.still = self.at_rest && self.rest.rest_s < REST_MIN_S + REST_ARM_S;

        // Low-pass accel and mag in the gyro-propagated frame, then back into the body.
        let frame_inv = self.q_frame.inverse();
        let accel = if accel_ok {
            let a = self
                .accel_filter
                .update(self.q_frame * imu.accel_m_s2, dt, true);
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
            // At rest the accelerometer reads gravity alone: the tilt is exact.
            let density = if self.at_rest {
                self.cfg.tilt_noise_rest
            } else if self.motion_planned {
                self.cfg.tilt_noise_planned
            } else {
                self.cfg.tilt_noise
            };
            if gate_ok && dt > 0.0 {
                // A residual that persists far beyond what P and the noise explain means the
                // filter is wrong and too sure (a bad first reading, a gyro glitch): widen P.
                // Averaged over seconds, so passing accelerations do not trigger it.
                let guard_tau_s = 2.0 * self.cfg.acc_tau_s.max(DETECTOR_TAU_S);
                let persistent = self.tilt_guard.update(r, dt).norm_squared();
                let expected = 0.5 * (self.p_aa[(0, 0)] + self.p_aa[(1, 1)])
                    + density * density / (2.0 * guard_tau_s);
                if persistent
                    > (DIVERGENCE_SIGMAS * DIVERGENCE_SIGMAS * expected)
                        .max(DIVERGENCE_MIN_RAD * DIVERGENCE_MIN_RAD)
                {
                    for i in 0..2 {
                        self.p_aa[(i, i)] = self.p_aa[(i, i)].max(persistent);
                    }
                }
                let var = density * density / dt;
                self.scalar_update(0, r.x, var, &mut dx_att, &mut dx_bias);
                self.scalar_update(1, r.y, var, &mut dx_att, &mut dx_bias);
                self.tilt_used = true;
            }
            self.inject(&mut dx_att, &mut dx_bias);
        }

        // Heading: the horizontal field, levelled by the filter's tilt, should point north.
        self.mag_used = false;
        if let Some(m) = mag {
            let mut m_ned = self.q * m;
            let mut usable = self
                .mag_monitor
                .update(&m_ned, mag_dt, self.rate.norm(), &self.cfg);
            // A magnet carried along: the reading less its learned body-frame offset.
            match (usable, self.mag_monitor.reference(&self.cfg)) {
                (false, Some(reference)) => {
                    let turning = !self.at_rest && self.rate.norm() >= MAG_NEW_MIN_RATE_RAD_S;
                    if let Some(c) = self
                        .carried
                        .update(&m, &self.q, &reference, turning, mag_dt)
                    {
                        m_ned = c;
                        usable = true;
                    }
                }
                _ => self.carried.clear(),
            }
            let horizontal = m_ned.x.hypot(m_ned.y);
            // Levelling the field needs the tilt: a tilt error reaches heading times tan(dip).
            let tilt_known =
                self.p_aa[(0, 0)].max(self.p_aa[(1, 1)]) < HEADING_MAX_TILT_SIGMA_RAD.powi(2);
            if usable && tilt_known && horizontal > 0.017 * m_ned.norm() && mag_dt > 0.0 {
                let residual = -m_ned.y.atan2(m_ned.x);
                self.field_score = match self.mag_monitor.reference(&self.cfg) {
                    Some(r) => {
                        let n = m_ned.norm();
                        let dip = (m_ned.z / n).clamp(-1.0, 1.0).asin();
                        self.steady.update(
                            n / r.norm - 1.0,
                            dip - r.dip_rad,
                            residual,
                            mag_dt,
                            &self.cfg.steady,
                        )
                    }
                    None => f64::INFINITY,
                };
                // As for tilt: a heading residual that persists far beyond P widens P.
                let persistent = self.heading_guard.update(residual, mag_dt);
                let expected = self.p_aa[(2, 2)]
                    + self.cfg.heading_noise * self.cfg.heading_noise / (2.0 * HEADING_GUARD_TAU_S);
                let limit = (DIVERGENCE_SIGMAS * DIVERGENCE_SIGMAS * expected)
                    .max(HEADING_DIVERGENCE_MIN_RAD * HEADING_DIVERGENCE_MIN_RAD);
                if persistent * persistent > limit {
                    self.p_aa[(2, 2)] = self.p_aa[(2, 2)].max(persistent * persistent);
                }
                if self.p_aa[(2, 2)].sqrt() > HEADING_RESET_SIGMA_RAD {
                    self.reset_heading(residual);
                } else {
                    let var = self.heading_noise_density2() / mag_dt;
                    self.scalar_update(2, residual, var, &mut dx_att, &mut dx_bias);
                    if self.at_rest {
                        self.p_aa[(2, 2)] = self.p_aa[(2, 2)].max(MAG_FIELD_SIGMA_RAD.powi(2));
                    }
                }
                self.mag_used = true;
            } else {
                self.steady.clear();
                self.field_score = f64::INFINITY;
            }
        }

        // Zero-rate update: at rest (found only with good gyro, accel and dt) the gyro reads
        // its bias.
        if self.at_rest {
            // The gyro's own scatter at rest is its noise; the samples are independent.
            let floor = REST_GYRO_NOISE_FLOOR * REST_GYRO_NOISE_FLOOR / dt;
            let var = self.rest.gyro_var.value().unwrap_or_default();
            for i in 0..3 {
                let residual = imu.gyro_rad_s[i] - self.bias[i];
                self.scalar_update(
                    3 + i,
                    residual,
                    var[i].max(floor),
                    &mut dx_att,
                    &mut dx_bias,
                );
            }
        }
        self.inject(&mut dx_att, &mut dx_bias);

        if let (Some(a), Some(m)) = (accel, mag) {
            self.last_fqa = fqa::fqa(&a, &m).map(|q| fqa::same_hemisphere(&q, &self.q));
        }
        self.q
    }

    /// An external heading (vision, motion capture), rad about NED down, one sigma
    /// `sigma_rad`: used instead of the magnetometer with EKF2_EV_CTRL bit 3. A heading
    /// far off (or not yet known) is reset outright, as a first magnetometer reading is.
    pub fn heading_update(&mut self, yaw_rad: f64, sigma_rad: f64) {
        if !(self.initialized && yaw_rad.is_finite() && sigma_rad > 0.0) {
            return;
        }
        let (_, _, yaw) = self.q.euler_angles();
        let residual = (yaw_rad - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        if self.p_aa[(2, 2)].sqrt() > HEADING_RESET_SIGMA_RAD || residual.abs() > 0.5 {
            self.reset_heading(residual);
            self.p_aa[(2, 2)] = sigma_rad * sigma_rad;
            return;
        }
        let (mut dx_att, mut dx_bias) = (Vector3::zeros(), Vector3::zeros());
        self.scalar_update(
            2,
            residual,
            sigma_rad * sigma_rad,
            &mut dx_att,
            &mut dx_bias,
        );
        self.inject(&mut dx_att, &mut dx_bias);
    }

    /// Squared heading noise density of the magnetometer, rad²·s. At rest the tilt is exact
    /// and the field cannot change, so the field is trusted more than in motion, where the
    /// body crosses an uneven field and tilt errors reach heading times tan(dip).
    fn heading_noise_density2(&self) -> f64 {
        let d = if self.at_rest {
            self.cfg.heading_noise_rest
        } else {
            // The further the field departs from steady, the less it is trusted.
            (self.cfg.heading_noise_steady * self.field_score.max(1.0)).min(self.cfg.heading_noise)
        };
        d * d
    }

    fn initialize(&mut self, accel: &Vector3<f64>, mag: Option<&Vector3<f64>>) {
        let Some(tilt) = fqa::tilt(accel) else { return };
        let with_heading = mag.and_then(|m| fqa::azimuth(&tilt, m));
        self.q = match with_heading {
            Some(psi) => fqa::azimuth_quaternion(psi) * tilt,
            None => tilt,
        };
        let heading_sigma = if with_heading.is_some() {
            INIT_HEADING_SIGMA_RAD
        } else {
            core::f64::consts::PI
        };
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
        self.p_aa +=
            -rp_ba - rp_ba.transpose() + rp_bb * r_dt.transpose() + Matrix3::identity() * q_att;
        self.p_ab -= rp_bb;
        self.p_bb += Matrix3::identity() * q_bias;
    }

    /// Kalman update with one scalar measurement of error-state component `index`
    /// (0–2 NED attitude, 3–5 body bias): `residual = z − h(x_pred)`, `var` its variance.
    fn scalar_update(
        &mut self,
        index: usize,
        residual: f64,
        var: f64,
        dx_att: &mut Vector3<f64>,
        dx_bias: &mut Vector3<f64>,
    ) {
        let (col_a, col_b) = if index < 3 {
            (
                self.p_aa.column(index).into_owned(),
                self.p_ab.row(index).transpose(),
            )
        } else {
            (
                self.p_ab.column(index - 3).into_owned(),
                self.p_bb.column(index - 3).into_owned(),
            )
        };
        let s = if index < 3 {
            col_a[index]
        } else {
            col_b[index - 3]
        } + var;
        if s.is_nan() || s <= 0.0 || !residual.is_finite() {
            return;
        }
        let innovation = residual
            - if index < 3 {
                dx_att[index]
            } else {
                dx_bias[index - 3]
            };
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
        self.heading_guard.reset_to(0.0);
    }
}

/// Rotation vector (NED, horizontal) that turns the unit vector `down_ned` onto NED down.
fn shortest_arc_to_down(down_ned: &Vector3<f64>) -> Vector3<f64> {
    // Axis down_ned × e_D = (y, −x, 0); angle from its sine and cosine.
    let s = down_ned.x.hypot(down_ned.y);
    let angle = s.atan2(down_ned.z);
    if s < 1e-12 {
        // Exactly up: any horizontal axis turns it down; exactly down: nothing to do.
        return if down_ned.z < 0.0 {
            Vector3::new(angle, 0.0, 0.0)
        } else {
            Vector3::zeros()
        };
    }
    Vector3::new(down_ned.y, -down_ned.x, 0.0) * (angle / s)
}

fn renormalized(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let c = q.into_inner();
    UnitQuaternion::new_unchecked(Quaternion::from(c.coords / c.coords.norm()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    const RATE_HZ: f64 = 400.0;
    const DT: f64 = 1.0 / RATE_HZ;

    struct Lcg(u64);
    impl Lcg {
        fn gauss(&mut self) -> f64 {
            let mut u = || {
                self.0 = self
                    .0
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (2.0 * PI * b).cos()
        }
        fn vec(&mut self, sigma: f64) -> Vector3<f64> {
            Vector3::new(self.gauss(), self.gauss(), self.gauss()) * sigma
        }
    }

    /// A body with a true attitude and sensors: gyro with bias and noise (about the
    /// benchmark IMU's levels), accelerometer and magnetometer with noise.
    struct Sim {
        q: UnitQuaternion<f64>,
        gyro_bias: Vector3<f64>,
        /// Gyro scale-factor error, 1: the gyro reads `(1 + gyro_scale)·ω`.
        gyro_scale: f64,
        field_ned: Vector3<f64>,
        rng: Lcg,
    }

    impl Sim {
        fn new(q: UnitQuaternion<f64>) -> Self {
            Sim {
                q,
                gyro_bias: Vector3::zeros(),
                gyro_scale: 0.0,
                field_ned: Vector3::new(18.0, 0.0, 45.0),
                rng: Lcg(11),
            }
        }

        /// Rotates by body rate `omega` over one step and returns the readings, with external
        /// acceleration `accel_ned` (m/s²) and a field disturbance `mag_extra_ned` added.
        fn step(
            &mut self,
            omega: Vector3<f64>,
            accel_ned: Vector3<f64>,
            mag_extra_ned: Vector3<f64>,
            with_mag: bool,
        ) -> ImuSample {
            self.q *= UnitQuaternion::from_scaled_axis(omega * DT);
            let inv = self.q.inverse();
            let f_ned = accel_ned - Vector3::new(0.0, 0.0, G_M_S2);
            ImuSample {
                gyro_rad_s: omega * (1.0 + self.gyro_scale)
                    + self.gyro_bias
                    + self.rng.vec(1e-4 / DT.sqrt()),
                accel_m_s2: inv * f_ned + self.rng.vec(0.05),
                mag: with_mag.then(|| inv * (self.field_ned + mag_extra_ned) + self.rng.vec(0.3)),
            }
        }

        fn still(&mut self) -> ImuSample {
            self.step(Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), true)
        }
    }

    /// (tilt, heading) errors of `est` against `truth`, degrees.
    fn errors_deg(est: &UnitQuaternion<f64>, truth: &UnitQuaternion<f64>) -> (f64, f64) {
        let (_, heading, tilt) =
            super::super::metrics::attitude_errors_rad(est, truth.quaternion());
        (tilt.to_degrees(), heading.to_degrees())
    }

    fn run(
        est: &mut AttitudeEstimator,
        sim: &mut Sim,
        seconds: f64,
        mut sample: impl FnMut(&mut Sim, f64) -> ImuSample,
    ) -> (f64, f64) {
        let (mut worst_tilt, mut worst_heading): (f64, f64) = (0.0, 0.0);
        for k in 0..(seconds * RATE_HZ) as usize {
            let imu = sample(sim, k as f64 * DT);
            let q = est.update(&imu, DT);
            let (t, h) = errors_deg(&q, &sim.q);
            worst_tilt = worst_tilt.max(t);
            worst_heading = worst_heading.max(h);
        }
        (worst_tilt, worst_heading)
    }

    #[test]
    fn heading_residual_is_the_fqa_azimuth_with_the_predicted_tilt() {
        // The update's heading residual −atan2(m_E, m_N) equals the twist about NED down of
        // q_fqa ⊗ q_pred*, where q_fqa is the FQA (eqs. 19–23) run with the predicted tilt:
        // the report's z = q_est residual, restricted to heading.
        let mut rng = Lcg(5);
        let field = Vector3::new(18.0, 0.0, 45.0);
        for _ in 0..200 {
            let q_pred = UnitQuaternion::from_scaled_axis(rng.vec(1.5));
            let truth = UnitQuaternion::from_scaled_axis(Vector3::z() * rng.gauss()) * q_pred;
            let m = truth.inverse() * field;
            let m_ned = q_pred * m;
            let residual = -m_ned.y.atan2(m_ned.x);
            let tilt = fqa::tilt(&(q_pred.inverse() * Vector3::new(0.0, 0.0, -G_M_S2))).unwrap();
            let q_fqa = fqa::azimuth_quaternion(fqa::azimuth(&tilt, &m).unwrap()) * tilt;
            let e = fqa::same_hemisphere(&(q_fqa * q_pred.inverse()), &UnitQuaternion::identity());
            assert!(
                e.i.abs() < 1e-9 && e.j.abs() < 1e-9,
                "not a pure heading error: {e:?}"
            );
            let twist = 2.0 * e.k.atan2(e.w);
            assert!((twist - residual).abs() < 1e-9, "{twist} vs {residual}");
            // And it is the heading error of the prediction.
            assert!(
                (UnitQuaternion::from_scaled_axis(Vector3::z() * residual) * q_pred)
                    .angle_to(&truth)
                    < 1e-9
            );
        }
    }

    #[test]
    fn default_config_is_the_parameter_table() {
        let cfg = AttitudeEstimatorConfig::default();
        assert_eq!(cfg.imu_cutoff_hz, 30.0);
        assert_eq!(
            cfg,
            AttitudeEstimatorConfig::from_params(&params::ParamSet::default())
        );
        let mut set = params::ParamSet::default();
        set.set(params::Param::EKF_MAG_DIP_TOL, 5.0).unwrap();
        assert!(
            (AttitudeEstimatorConfig::from_params(&set).mag_dip_tol_rad - 5f64.to_radians()).abs()
                < 1e-12
        );
    }

    #[test]
    fn starts_from_the_first_fqa_solution() {
        let truth = UnitQuaternion::from_euler_angles(0.3, -0.2, 2.0);
        let mut sim = Sim::new(truth);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        assert!(!est.converged());
        let q = est.update(&sim.still(), DT);
        let (tilt, heading) = errors_deg(&q, &truth);
        assert!(
            tilt < 1.0 && heading < 3.0,
            "tilt {tilt}°, heading {heading}°"
        );
        run(&mut est, &mut sim, 5.0, |s, _| s.still());
        assert!(est.converged());
    }

    #[test]
    fn converges_from_a_wrong_first_reading() {
        // The first sample is taken during a knock: 6 m/s² sideways and a stray field put the
        // FQA's first solution about 30° off in tilt and far off in heading.
        let truth = UnitQuaternion::from_euler_angles(0.1, 0.05, -1.0);
        let mut sim = Sim::new(truth);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        let first = sim.step(
            Vector3::zeros(),
            Vector3::new(0.0, 6.0, 0.0),
            Vector3::new(0.0, 20.0, 0.0),
            true,
        );
        let (tilt0, heading0) = errors_deg(&est.update(&first, DT), &truth);
        assert!(
            tilt0 > 25.0 && heading0 > 30.0,
            "start {tilt0}° {heading0}°"
        );
        run(&mut est, &mut sim, 10.0, |s, _| s.still());
        let (tilt, heading) = errors_deg(&est.attitude(), &sim.q);
        assert!(
            tilt < 0.5 && heading < 15.0,
            "after 10 s: tilt {tilt}°, heading {heading}°"
        );
        run(&mut est, &mut sim, 30.0, |s, _| s.still());
        let (tilt, heading_40) = errors_deg(&est.attitude(), &sim.q);
        println!("wrong start: {tilt0:.1}°/{heading0:.1}° → after 10 s heading {heading:.2}°, after 40 s {tilt:.3}°/{heading_40:.2}°");
        // Heading converges as the average of the (noisy, distrusted) magnetometer grows.
        assert!(
            tilt < 0.2 && heading_40 < 4.0,
            "after 40 s: tilt {tilt}°, heading {heading_40}°"
        );
        assert!(est.converged());
    }

    #[test]
    fn estimates_gyro_bias_at_rest() {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(-0.2, 0.1, 0.5));
        sim.gyro_bias = Vector3::new(0.01, -0.02, 0.015);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        // 1.1 °/s of bias drifts the attitude until rest is detected (1.5 s) and the bias known.
        let (tilt, heading) = run(&mut est, &mut sim, 2.0, |s, _| s.still());
        assert!(
            tilt < 2.5 && heading < 3.0,
            "worst tilt {tilt}°, heading {heading}° while learning"
        );
        run(&mut est, &mut sim, 18.0, |s, _| s.still());
        let err = est.gyro_bias() - sim.gyro_bias;
        assert!(est.at_rest());
        assert!(err.amax() < 1e-4, "bias error {err} rad/s");
        assert!(est.rate_rad_s().amax() < 0.01);
        // The drift is then taken out by the tilt and heading updates.
        run(&mut est, &mut sim, 30.0, |s, _| s.still());
        let (tilt, heading) = errors_deg(&est.attitude(), &sim.q);
        println!(
            "bias at rest: error {:.1e} rad/s; after 50 s tilt {tilt:.2}°, heading {heading:.2}°",
            err.amax()
        );
        assert!(
            tilt < 0.3 && heading < 1.5,
            "after 50 s: tilt {tilt}°, heading {heading}°"
        );
    }

    #[test]
    fn the_tilt_an_unlearnt_bias_caused_is_gone_when_arming_is_allowed() {
        // The report's bias, level and still from power-on, as a script arms at once: the
        // tilt drifts until rest is found (1.5 s); by the time the bias is settled enough to
        // arm, the tilt must be back (it was 0.7° at the SITL's quick arming, decaying over
        // ~10 s of flight, when the motion stages and the in-flight tilt noise ran at rest).
        let mut sim = Sim::new(UnitQuaternion::identity());
        sim.gyro_bias = Vector3::new(0.0043, 0.0185, -0.0064);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        assert!(!est.bias_settled());
        let mut t = 0.0;
        let mut worst: f64 = 0.0;
        while !(est.converged() && est.bias_settled()) {
            let imu = sim.still();
            worst = worst.max(errors_deg(&est.update(&imu, DT), &sim.q).0);
            t += DT;
            assert!(t < 3.0, "arming still refused after {t:.2} s");
        }
        let (tilt, _) = errors_deg(&est.attitude(), &sim.q);
        println!("arming allowed at {t:.2} s: tilt {tilt:.3}° (worst {worst:.2}° before)");
        assert!(worst > 0.5, "the bias never drifted the tilt: {worst}°");
        assert!(tilt < 0.05, "tilt {tilt}° when arming is allowed");
    }

    /// Mean tilt error, deg, over 20 s of a slow turn (never at rest) after a gyro bias of
    /// 0.002 rad/s about x appears unknown, with the planned-motion tilt `planned` or not.
    fn tilt_error_after_a_bias_appears(planned: bool) -> f64 {
        let mut sim = Sim::new(UnitQuaternion::identity());
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 5.0, |s, _| s.still());
        est.set_motion_planned(planned);
        sim.gyro_bias = Vector3::new(0.002, 0.0, 0.0);
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..(20.0 * RATE_HZ) as usize {
            let imu = sim.step(
                Vector3::new(0.0, 0.0, 0.2),
                Vector3::zeros(),
                Vector3::zeros(),
                true,
            );
            let q = est.update(&imu, DT);
            assert!(!est.at_rest());
            if k as f64 * DT >= 5.0 {
                sum += errors_deg(&q, &sim.q).0;
                n += 1;
            }
        }
        sum / n as f64
    }

    #[test]
    fn a_planned_motion_lets_the_tilt_follow_a_bias_change_faster() {
        // In flight with the trajectory's acceleration taken off, what is left of the motion
        // is the tracking error: the tilt takes EKF_TILT_PLAN and EKF_ACC_TAU_PLAN.
        let default = tilt_error_after_a_bias_appears(false);
        let planned = tilt_error_after_a_bias_appears(true);
        println!(
            "tilt error after a 0.002 rad/s bias: {default:.3}° default, {planned:.3}° planned"
        );
        assert!(
            planned < 0.5 * default,
            "{planned}° planned, {default}° default"
        );
    }

    #[test]
    fn estimates_gyro_bias_in_motion() {
        // Never still: the bias is seen only through the tilt and heading residuals.
        let mut sim = Sim::new(UnitQuaternion::identity());
        sim.gyro_bias = Vector3::new(0.01, -0.02, 0.015);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        let omega = |t: f64| {
            Vector3::new(
                0.6 * (0.7 * t).sin(),
                0.5 * (0.5 * t + 1.0).sin(),
                0.4 * (0.3 * t).cos(),
            )
        };
        run(&mut est, &mut sim, 150.0, |s, t| {
            s.step(omega(t), Vector3::zeros(), Vector3::zeros(), true)
        });
        let err = est.gyro_bias() - sim.gyro_bias;
        let (tilt, heading) = run(&mut est, &mut sim, 30.0, |s, t| {
            s.step(omega(t + 150.0), Vector3::zeros(), Vector3::zeros(), true)
        });
        println!("bias error in motion {:.5} rad/s, last 30 s worst tilt {tilt:.2}°, heading {heading:.2}°", err.amax());
        assert!(!est.at_rest());
        assert!(err.amax() < 0.002, "bias error {err} rad/s");
        assert!(
            tilt < 1.0 && heading < 3.0,
            "worst tilt {tilt}°, heading {heading}°"
        );
    }

    #[test]
    fn upside_down_rolls_and_fqa_sign_flips_are_handled() {
        // Roll continuously at 1 rad/s with some pitch and yaw motion: the body passes upside
        // down again and again, and the FQA's quaternion changes sign along the way.
        let mut sim = Sim::new(UnitQuaternion::identity());
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 2.0, |s, _| s.still());
        let (mut flips, mut prev_fqa, mut prev_est) =
            (0, None::<UnitQuaternion<f64>>, est.attitude());
        let mut worst: f64 = 0.0;
        for k in 0..(30.0 * RATE_HZ) as usize {
            let t = k as f64 * DT;
            let imu = sim.step(
                Vector3::new(1.0, 0.3 * (0.5 * t).sin(), 0.2),
                Vector3::zeros(),
                Vector3::zeros(),
                true,
            );
            let q = est.update(&imu, DT);
            // The raw FQA of the noise-free readings, to count its sign jumps.
            let raw = fqa::fqa(
                &(sim.q.inverse() * Vector3::new(0.0, 0.0, -G_M_S2)),
                &(sim.q.inverse() * sim.field_ned),
            )
            .unwrap();
            if prev_fqa.is_some_and(|p| p.coords.dot(&raw.coords) < 0.0) {
                flips += 1;
            }
            prev_fqa = Some(raw);
            assert!(
                q.coords.dot(&prev_est.coords) > 0.99,
                "estimate jumped at {t} s"
            );
            prev_est = q;
            assert!(est
                .fqa_measurement()
                .is_none_or(|f| f.coords.dot(&q.coords) >= 0.0));
            let (tilt, heading) = errors_deg(&q, &sim.q);
            worst = worst.max(tilt.max(heading));
        }
        assert!(
            flips >= 3,
            "only {flips} FQA sign flips: the test does not exercise them"
        );
        assert!(worst < 1.0, "worst error {worst}° while rolling");
    }

    #[test]
    fn external_acceleration_barely_tilts_the_estimate() {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7));
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 10.0, |s, _| s.still());
        // Shaken back and forth at 1 Hz, ±3 m/s² (the FQA alone would tilt by 17°).
        let (shake_tilt, shake_heading) = run(&mut est, &mut sim, 10.0, |s, t| {
            s.step(
                Vector3::zeros(),
                Vector3::new(3.0 * (2.0 * PI * t).sin(), 1.5 * (2.0 * PI * t).cos(), 0.0),
                Vector3::zeros(),
                true,
            )
        });
        // A dash: 2 s at +2 m/s², 2 s at −2 m/s² (the FQA alone would tilt by 11.5°).
        let (dash_tilt, dash_heading) = run(&mut est, &mut sim, 6.0, |s, t| {
            let a = if t < 2.0 {
                2.0
            } else if t < 4.0 {
                -2.0
            } else {
                0.0
            };
            s.step(
                Vector3::zeros(),
                Vector3::new(a, 0.0, 0.0),
                Vector3::zeros(),
                true,
            )
        });
        println!("external acceleration: shake {shake_tilt:.2}°/{shake_heading:.2}°, dash {dash_tilt:.2}°/{dash_heading:.2}° (tilt/heading)");
        assert!(
            shake_tilt < 0.5 && shake_heading < 1.5,
            "shake: {shake_tilt}°, {shake_heading}°"
        );
        assert!(
            dash_tilt < 2.5 && dash_heading < 2.0,
            "dash: {dash_tilt}°, {dash_heading}°"
        );
    }

    #[test]
    fn a_magnet_barely_turns_the_estimate() {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.1, -0.1, 0.0));
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 10.0, |s, _| s.still());
        // Yawing slowly past a magnet that adds 25 units sideways (the FQA alone would turn
        // by over 50°).
        let yaw = Vector3::new(0.0, 0.0, 0.2);
        let (tilt, heading) = run(&mut est, &mut sim, 10.0, |s, _| {
            s.step(yaw, Vector3::zeros(), Vector3::new(5.0, 25.0, 0.0), true)
        });
        assert!(!est.mag_used(), "the disturbance went unnoticed");
        println!("magnet: worst tilt {tilt:.2}°, heading {heading:.2}°");
        assert!(tilt < 0.5 && heading < 1.5, "magnet: {tilt}°, {heading}°");
        run(&mut est, &mut sim, 3.0, |s, _| {
            s.step(yaw, Vector3::zeros(), Vector3::zeros(), true)
        });
        assert!(est.mag_used(), "the clean field was not taken back");
        // A weak magnet that changes neither norm nor dip enough to be noticed, 20° off, for
        // 10 s: once the heading filter has settled (two minutes in), its slow update keeps
        // the error small.
        run(&mut est, &mut sim, 120.0, |s, _| {
            s.step(yaw, Vector3::zeros(), Vector3::zeros(), true)
        });
        let (_, heading) = run(&mut est, &mut sim, 10.0, |s, _| {
            s.step(yaw, Vector3::zeros(), Vector3::new(-2.0, 6.5, 0.0), true)
        });
        println!("unnoticed 20° magnet: worst heading {heading:.2}°");
        assert!(heading < 3.0, "unnoticed magnet: {heading}°");
    }

    #[test]
    fn long_rests_with_a_gyro_bias_do_not_turn_the_heading() {
        // Motion and rests in turn, a 0.5 °/s z bias (and some on x and y) unknown at start
        // and no magnetometer: only the rests can find the bias, and they must hold heading.
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.1, -0.1, 0.3));
        sim.gyro_bias = Vector3::new(0.004, -0.003, 0.0087);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        let no_mag = |s: &mut Sim, omega: Vector3<f64>| {
            s.step(omega, Vector3::zeros(), Vector3::zeros(), false)
        };
        run(&mut est, &mut sim, 10.0, |s, _| no_mag(s, Vector3::zeros()));
        let bias_err = (est.gyro_bias() - sim.gyro_bias).amax();
        let mut worst_drift: f64 = 0.0;
        for _ in 0..3 {
            run(&mut est, &mut sim, 5.0, |s, t| {
                no_mag(s, Vector3::new(0.4 * (t).sin(), 0.3, 0.5 * (0.7 * t).cos()))
            });
            // A minute at rest: the heading at its start must hold to the end.
            run(&mut est, &mut sim, 3.0, |s, _| no_mag(s, Vector3::zeros()));
            let start = errors_deg(&est.attitude(), &sim.q).1;
            let (_, worst) = run(&mut est, &mut sim, 60.0, |s, _| no_mag(s, Vector3::zeros()));
            assert!(est.at_rest());
            worst_drift = worst_drift.max(worst - start);
        }
        println!(
            "rests with bias: bias error after 10 s {bias_err:.1e} rad/s, worst heading drift in a 60 s rest {worst_drift:.3}°"
        );
        assert!(bias_err < 2e-4, "bias error {bias_err} rad/s after 10 s");
        // 0.5 °/s unseen would turn 30° in a minute.
        assert!(worst_drift < 0.05, "heading drifted {worst_drift}° at rest");
    }

    #[test]
    fn a_rest_takes_out_the_heading_error_carried_from_motion() {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.05, 0.1, 1.0));
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 20.0, |s, _| s.still());
        // 20 s of turning with a 0.3 °/s bias that appears with the motion: the distrusted
        // field in motion leaves a few degrees of heading error.
        sim.gyro_bias = Vector3::new(0.0, 0.0, 0.005);
        run(&mut est, &mut sim, 20.0, |s, t| {
            s.step(
                Vector3::new(0.3 * t.sin(), 0.2, 0.4),
                Vector3::zeros(),
                Vector3::zeros(),
                true,
            )
        });
        let carried = errors_deg(&est.attitude(), &sim.q).1;
        run(&mut est, &mut sim, 20.0, |s, _| s.still());
        let after = errors_deg(&est.attitude(), &sim.q).1;
        println!("heading error carried into a rest {carried:.3}°, after 20 s of rest {after:.4}°");
        assert!(
            carried > 2.0,
            "only {carried}°: the test does not exercise the rest"
        );
        // Measured 0.0402° (deterministic synthetic data; 0.0267° before the tilt took
        // EKF_TILT_REST at rest); margin 0.015°.
        assert!(after < 0.055, "after 20 s at rest {after}°");
    }

    #[test]
    fn a_magnet_carried_along_is_not_taken_for_the_field() {
        // A magnet fixed to the body (hard iron): at rest its field is as steady as a new
        // place's, but only turning can tell them apart, so it must not be adopted.
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5));
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 20.0, |s, _| s.still());
        let magnet_body = Vector3::new(12.0, -8.0, 5.0);
        let with_magnet = |s: &mut Sim, omega: Vector3<f64>| {
            let extra = s.q * magnet_body;
            s.step(omega, Vector3::zeros(), extra, true)
        };
        let (_, rest_worst) = run(&mut est, &mut sim, 60.0, |s, _| {
            with_magnet(s, Vector3::zeros())
        });
        assert!(!est.mag_used(), "a carried magnet was adopted at rest");
        // Then turning with it: norm and dip change with the attitude, so it stays rejected.
        let (_, turn_worst) = run(&mut est, &mut sim, 30.0, |s, t| {
            with_magnet(s, Vector3::new(0.3 * t.sin(), 0.2 * t.cos(), 0.5))
        });
        println!(
            "carried magnet: worst heading at rest {rest_worst:.2}°, turning {turn_worst:.2}°"
        );
        assert!(
            rest_worst < 1.0 && turn_worst < 1.0,
            "{rest_worst}°, {turn_worst}°"
        );
    }

    #[test]
    fn a_magnet_carried_along_is_taken_out_while_turning() {
        // A gyro reading 0.5 % high turns heading ~0.2 °/s at 0.8 rad/s while the field is
        // rejected; the carried magnet's learned offset gives the field back, so heading ends
        // as it does in the same run without the magnet.
        let heading_after = |magnet_body: Vector3<f64>| {
            let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5));
            sim.gyro_scale = 0.005;
            let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
            run(&mut est, &mut sim, 20.0, |s, _| s.still());
            run(&mut est, &mut sim, 120.0, |s, t| {
                let extra = s.q * magnet_body;
                let omega = Vector3::new(0.3 * t.sin(), 0.2 * t.cos(), 0.8);
                s.step(omega, Vector3::zeros(), extra, true)
            });
            (errors_deg(&est.attitude(), &sim.q).1, est.mag_used())
        };
        let (clean, _) = heading_after(Vector3::zeros());
        let (carried, used) = heading_after(Vector3::new(12.0, -8.0, 5.0));
        println!(
            "after 120 s of turning: heading {carried:.2}° with the magnet, {clean:.2}° without"
        );
        assert!(used, "the corrected field is not used");
        assert!(
            (carried - clean).abs() < 0.5,
            "{carried:.2}° against {clean:.2}°"
        );
    }

    /// Turns for 120 s (0.8 rad/s about down, wobbling) with a gyro scale error `scale`, in
    /// the field plus `uneven(t)` (NED); returns the heading RMS error over the last 60 s, deg.
    fn turning_heading_rms(
        cfg: AttitudeEstimatorConfig,
        scale: f64,
        uneven: impl Fn(f64) -> Vector3<f64>,
    ) -> f64 {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5));
        sim.gyro_scale = scale;
        let mut est = AttitudeEstimator::new(cfg);
        run(&mut est, &mut sim, 20.0, |s, _| s.still());
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..(120.0 * RATE_HZ) as usize {
            let t = k as f64 * DT;
            let omega = Vector3::new(0.3 * t.sin(), 0.2 * t.cos(), 0.8);
            let imu = sim.step(omega, Vector3::zeros(), uneven(t), true);
            let q = est.update(&imu, DT);
            if t >= 60.0 {
                sum += errors_deg(&q, &sim.q).1.powi(2);
                n += 1;
            }
        }
        (sum / n as f64).sqrt()
    }

    #[test]
    fn a_steady_field_takes_out_a_gyro_scale_error() {
        // The clean field is steady, so heading follows it closely instead of lagging the
        // gyro's drift; with the steady trust removed (EKF_HEAD_STEADY = EKF_HEAD_NOISE) it lags.
        let cfg = AttitudeEstimatorConfig::default();
        let steady = turning_heading_rms(cfg, 0.005, |_| Vector3::zeros());
        let without = turning_heading_rms(
            AttitudeEstimatorConfig {
                heading_noise_steady: cfg.heading_noise,
                ..cfg
            },
            0.005,
            |_| Vector3::zeros(),
        );
        println!(
            "heading RMS over the last 60 s: {steady:.2}° steady trust, {without:.2}° without"
        );
        assert!(steady < 0.6 * without, "{steady:.2}° against {without:.2}°");
    }

    #[test]
    fn an_uneven_field_is_not_followed_closely() {
        // Crossing an uneven field: 3 units (6 % of the field) swinging with a 40 s period,
        // which turns the field's heading by ±9° and changes its norm. The steadiness score
        // keeps the slow in-motion trust; trusting it as steady (EKF_HEAD_NOISE =
        // EKF_HEAD_STEADY) lets heading follow the swing.
        let uneven = |t: f64| {
            let w = t * std::f64::consts::TAU / 40.0;
            Vector3::new(3.0 * w.cos(), 3.0 * w.sin(), 1.5 * w.sin())
        };
        let cfg = AttitudeEstimatorConfig::default();
        let scored = turning_heading_rms(cfg, 0.0, uneven);
        let trusting = turning_heading_rms(
            AttitudeEstimatorConfig {
                heading_noise: cfg.heading_noise_steady,
                ..cfg
            },
            0.0,
            uneven,
        );
        println!(
            "heading RMS over the last 60 s: {scored:.2}° scored, {trusting:.2}° trusted as steady"
        );
        // Deterministic data (seeded noise): the margin is two thirds of the measured 0.23°.
        assert!(
            scored < trusting - 0.15,
            "{scored:.2}° against {trusting:.2}°"
        );
    }

    #[test]
    fn without_a_magnetometer_heading_follows_the_gyro() {
        let truth = UnitQuaternion::from_euler_angles(0.05, 0.02, 0.0);
        let mut sim = Sim::new(truth);
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        let no_mag = |s: &mut Sim, omega: Vector3<f64>| {
            s.step(omega, Vector3::zeros(), Vector3::zeros(), false)
        };
        // With no magnetometer heading starts at zero: the truth here starts at zero too.
        run(&mut est, &mut sim, 5.0, |s, _| no_mag(s, Vector3::zeros()));
        let (tilt, heading) = run(&mut est, &mut sim, PI, |s, _| {
            no_mag(s, Vector3::new(0.0, 0.0, 0.5))
        });
        assert!(
            tilt < 0.3 && heading < 0.5,
            "tilt {tilt}°, heading {heading}° after a 90° turn"
        );
        assert!(!est.mag_used() && est.fqa_measurement().is_none());
        // The first magnetometer reading then sets heading outright if it was unknown.
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.0, 0.0, 2.0));
        run(&mut est, &mut sim, 1.0, |s, _| no_mag(s, Vector3::zeros()));
        assert!(errors_deg(&est.attitude(), &sim.q).1 > 100.0);
        run(&mut est, &mut sim, 0.1, |s, _| s.still());
        assert!(errors_deg(&est.attitude(), &sim.q).1 < 5.0);
    }

    #[test]
    fn set_config_keeps_the_state() {
        let mut sim = Sim::new(UnitQuaternion::from_euler_angles(0.2, 0.0, 1.0));
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 2.0, |s, _| s.still());
        let before = est.attitude();
        est.set_config(AttitudeEstimatorConfig {
            heading_noise: 0.1,
            imu_cutoff_hz: 10.0,
            ..Default::default()
        });
        assert_eq!(est.config().heading_noise, 0.1);
        let after = est.update(&sim.still(), DT);
        assert!(before.angle_to(&after) < 1e-3);
    }

    #[test]
    fn bad_samples_are_survived() {
        let mut sim = Sim::new(UnitQuaternion::identity());
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
        run(&mut est, &mut sim, 1.0, |s, _| s.still());
        let mut bad = sim.still();
        bad.gyro_rad_s.x = f64::NAN;
        bad.accel_m_s2 = Vector3::zeros();
        bad.mag = Some(Vector3::new(f64::INFINITY, 0.0, 0.0));
        let q = est.update(&bad, DT);
        let q = est
            .update(&sim.still(), f64::NAN)
            .angle_to(&q)
            .max(est.update(&sim.still(), -1.0).angle_to(&q));
        assert!(q < 1e-3);
        assert!(est.attitude().coords.iter().all(|v| v.is_finite()));
    }
}
