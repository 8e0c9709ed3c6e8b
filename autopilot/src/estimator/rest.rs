//! Rest detection for the attitude estimator: the zero-rate update, the tilt at rest and
//! arming all wait on it.

use super::lowpass::LowPass;
use nalgebra::Vector3;

/// Largest gyro bias the filter accepts, rad/s (5 °/s): beyond this it is motion, not bias.
pub(super) const MAX_BIAS_RAD_S: f64 = 0.0873;
/// Time constant of the low-pass filters that judge rest, s.
pub(super) const DETECTOR_TAU_S: f64 = 0.5;
/// Time the rest conditions must hold before the gyro is taken as bias, s.
pub(super) const REST_MIN_S: f64 = 1.5;

/// Decides rest from the spread of gyro and accelerometer about their recent means, and
/// measures the gyro's scatter, which is the noise of the zero-rate update.
#[derive(Clone, Copy, Debug)]
pub(super) struct RestDetector {
    gyro_mean: LowPass<Vector3<f64>>,
    accel_mean: LowPass<Vector3<f64>>,
    /// Per-axis variance of the gyro about its mean, (rad/s)².
    pub(super) gyro_var: LowPass<Vector3<f64>>,
    /// How long the rest conditions have held, s.
    pub(super) rest_s: f64,
}

impl RestDetector {
    pub(super) fn new() -> Self {
        let hz = 1.0 / (2.0 * core::f64::consts::PI * DETECTOR_TAU_S);
        RestDetector {
            gyro_mean: LowPass::new(hz),
            accel_mean: LowPass::new(hz),
            gyro_var: LowPass::new(hz),
            rest_s: 0.0,
        }
    }

    /// True once the vehicle has been still for [`REST_MIN_S`]: the gyro within
    /// `rest_gyro_rad_s` of its mean and that mean within `bias_tol_rad_s` of the bias, the
    /// accelerometer within `rest_accel_m_s2` of its mean (EKF_REST_GYRO, EKF_REST_ACC).
    pub(super) fn update(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        bias: &Vector3<f64>,
        bias_tol_rad_s: f64,
        dt_s: f64,
        (rest_gyro_rad_s, rest_accel_m_s2): (f64, f64),
    ) -> bool {
        let gm = self.gyro_mean.update(*gyro, dt_s);
        let am = self.accel_mean.update(*accel, dt_s);
        self.gyro_var
            .update((gyro - gm).component_mul(&(gyro - gm)), dt_s);
        let still = (gyro - gm).norm() < rest_gyro_rad_s
            && (gm - bias).norm() < bias_tol_rad_s
            && gm.amax() < MAX_BIAS_RAD_S
            && (accel - am).norm() < rest_accel_m_s2;
        self.rest_s = if still { self.rest_s + dt_s } else { 0.0 };
        self.rest_s >= REST_MIN_S
    }
}
