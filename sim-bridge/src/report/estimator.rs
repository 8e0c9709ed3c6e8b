//! The report's attitude estimator as it flew (§4.1, §6.4): the IMU low-passed at 30 Hz
//! (eqs. 57–58), FQA (eqs. 19–23) on the filtered accelerometer and magnetometer, and a
//! four-state quaternion EKF (eqs. 24–30) with the gyro as its process input and
//! `z = q_FQA` as its measurement: no gyro-bias state, no gating of external
//! acceleration, constant measurement noise. The hemisphere rule (§5.4.5) forces the
//! estimate's real part negative. Built from the autopilot's FQA and low-pass filter.

use autopilot::estimator::fqa;
use autopilot::estimator::LowPass;
use nalgebra::{Matrix4, Matrix4x3, Quaternion, UnitQuaternion, Vector3, Vector4};

/// Constant "empirical" noise levels of the report's EKF.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReportEstimatorConfig {
    /// IMU low-pass cut-off, Hz (the report's 30 Hz).
    pub lowpass_hz: f64,
    /// Also low-pass the gyro (the report says "the IMU"; its periodogram is the accelerometer's).
    pub filter_gyro: bool,
    /// Σ_g of eq. 28, per axis, rad/s (white noise plus rotor vibration on the gyro).
    pub gyro_noise_rad_s: f64,
    /// Σ_z of eq. 30, per quaternion component (FQA scatter in flight with the 30 Hz filter).
    pub fqa_noise: f64,
}

impl Default for ReportEstimatorConfig {
    fn default() -> Self {
        ReportEstimatorConfig {
            lowpass_hz: 30.0,
            filter_gyro: false,
            gyro_noise_rad_s: 0.01,
            fqa_noise: 0.01,
        }
    }
}

/// The EKF's belief: attitude (body→NED, real part ≤ 0) and the rate it feeds the controller.
#[derive(Clone, Copy, Debug)]
pub struct ReportEstimate {
    pub attitude: UnitQuaternion<f64>,
    pub rate_rad_s: Vector3<f64>,
}

#[derive(Clone, Debug)]
pub struct ReportEstimator {
    cfg: ReportEstimatorConfig,
    accel: LowPass<Vector3<f64>>,
    mag: LowPass<Vector3<f64>>,
    gyro: LowPass<Vector3<f64>>,
    q: Option<Vector4<f64>>,
    p: Matrix4<f64>,
    rate: Vector3<f64>,
}

/// Components (w, x, y, z) of a unit quaternion (nalgebra stores x, y, z, w).
pub fn wxyz(q: &UnitQuaternion<f64>) -> Vector4<f64> {
    Vector4::new(q.w, q.i, q.j, q.k)
}

/// `q` with its real part made non-positive (the report's stable hemisphere).
pub fn negative_hemisphere(q: Vector4<f64>) -> Vector4<f64> {
    if q[0] > 0.0 {
        -q
    } else {
        q
    }
}

/// Ω(ω) of eq. 25 (rows and columns w, x, y, z): q̇ = ½ Ω q for q̇ = ½ q ⊗ ω.
pub fn omega_matrix(w: &Vector3<f64>) -> Matrix4<f64> {
    Matrix4::new(
        0.0, -w.x, -w.y, -w.z, //
        w.x, 0.0, w.z, -w.y, //
        w.y, -w.z, 0.0, w.x, //
        w.z, w.y, -w.x, 0.0,
    )
}

/// Ξ(q) with q̇ = ½ Ξ(q) ω (the correct ∂q̇/∂ω times 2; eq. 29's G up to sign).
pub fn xi_matrix(q: &Vector4<f64>) -> Matrix4x3<f64> {
    Matrix4x3::new(
        -q[1], -q[2], -q[3], //
        q[0], -q[3], q[2], //
        q[3], q[0], -q[1], //
        -q[2], q[1], q[0],
    )
}

impl ReportEstimator {
    pub fn new(cfg: ReportEstimatorConfig) -> Self {
        ReportEstimator {
            accel: LowPass::new(cfg.lowpass_hz),
            mag: LowPass::new(cfg.lowpass_hz),
            gyro: LowPass::new(if cfg.filter_gyro { cfg.lowpass_hz } else { 0.0 }),
            cfg,
            q: None,
            p: Matrix4::identity() * 1e-2,
            rate: Vector3::zeros(),
        }
    }

    /// One pass of the loop, `dt_s` after the last: filter, FQA, predict, update.
    /// `mag` is the latest magnetometer reading (it updates at 100 Hz, the loop faster).
    pub fn update(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        mag: &Vector3<f64>,
        dt_s: f64,
    ) -> Option<ReportEstimate> {
        let a = self.accel.update(*accel, dt_s);
        let m = self.mag.update(*mag, dt_s);
        let w = self.gyro.update(*gyro, dt_s);
        self.rate = w;
        let z = fqa::fqa(&a, &m).map(|q| negative_hemisphere(wxyz(&q)));
        let Some(mut q) = self.q else {
            self.q = z;
            return self.estimate();
        };
        // Predict, eq. 27, with the process noise of eqs. 28–29.
        let f = Matrix4::identity() + omega_matrix(&w) * (0.5 * dt_s);
        q = (f * q).normalize();
        let g = xi_matrix(&q);
        let sg2 = self.cfg.gyro_noise_rad_s.powi(2);
        let qt = g * g.transpose() * (sg2 * dt_s * dt_s / 4.0);
        self.p = f * self.p * f.transpose() + qt;
        // Update with z = q_FQA, H = I (eq. 30), in z's hemisphere of the prediction.
        if let Some(mut z) = z {
            if z.dot(&q) < 0.0 {
                z = -z;
            }
            let r = Matrix4::identity() * self.cfg.fqa_noise.powi(2);
            if let Some(s_inv) = (self.p + r).try_inverse() {
                let k = self.p * s_inv;
                q = (q + k * (z - q)).normalize();
                self.p = (Matrix4::identity() - k) * self.p;
                self.p = (self.p + self.p.transpose()) * 0.5;
            }
        }
        self.q = Some(negative_hemisphere(q));
        self.estimate()
    }

    pub fn estimate(&self) -> Option<ReportEstimate> {
        self.q.map(|q| ReportEstimate {
            attitude: UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3])),
            rate_rad_s: self.rate,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(q: &UnitQuaternion<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let g = Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2);
        let field = Vector3::new(0.5, 0.0, 0.866);
        (q.inverse() * g, q.inverse() * field)
    }

    #[test]
    fn at_rest_it_converges_on_the_attitude_in_the_negative_hemisphere() {
        let truth = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        let (a, m) = reading(&truth);
        let mut est = ReportEstimator::new(ReportEstimatorConfig::default());
        let mut e = None;
        for _ in 0..500 {
            e = est.update(&Vector3::zeros(), &a, &m, 0.004);
        }
        let e = e.unwrap();
        assert!(e.attitude.w <= 0.0);
        assert!(e.attitude.angle_to(&truth) < 1e-6);
    }

    #[test]
    fn the_gyro_carries_fast_motion_and_the_fqa_pulls_slowly() {
        // Level and at rest, then the body turns 10° in pitch in 0.1 s: the EKF follows
        // the gyro. Then the accelerometer keeps saying level (thrust along body z while
        // accelerating), and the estimate leaks toward it over seconds, with no gating.
        let level = UnitQuaternion::identity();
        let (a0, m0) = reading(&level);
        let mut est = ReportEstimator::new(ReportEstimatorConfig::default());
        for _ in 0..500 {
            est.update(&Vector3::zeros(), &a0, &m0, 0.004);
        }
        let rate = Vector3::new(0.0, 10f64.to_radians() / 0.1, 0.0);
        let mut truth = level;
        for _ in 0..25 {
            truth *= UnitQuaternion::from_scaled_axis(rate * 0.004);
            let (a, m) = reading(&truth);
            est.update(&rate, &a, &m, 0.004);
        }
        let pitch = |e: &ReportEstimate| e.attitude.euler_angles().1.to_degrees();
        let after_turn = pitch(&est.estimate().unwrap());
        assert!(
            (after_turn - 10.0).abs() < 0.5,
            "after the turn {after_turn}"
        );
        let m = truth.inverse() * Vector3::new(0.5, 0.0, 0.866);
        for _ in 0..250 {
            est.update(&Vector3::zeros(), &a0, &m, 0.004);
        }
        let after_1s = pitch(&est.estimate().unwrap());
        assert!(after_1s < 9.0 && after_1s > 2.0, "after 1 s {after_1s}");
    }
}
