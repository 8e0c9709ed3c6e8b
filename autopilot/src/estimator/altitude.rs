//! Altitude and climb rate from a downward LIDAR (report sections 4.2 and 6.4), plus the
//! per-axis Kalman filter that also serves north and east from a position fix.
//!
//! The LIDAR measures range along body z. Over flat ground the height is
//! `range · (R(q) e_z)·e_D` (the report used the raw range, which reads long when tilted);
//! readings beyond a tilt or range limit are rejected. Two estimators:
//! - [`ReportAltitudeFilter`]: the report's 1 Hz low-pass on altitude, numerical
//!   differentiation and a 1.5 Hz low-pass on the rate (ALT_LPF_CUTOFF, VZ_LPF_CUTOFF);
//! - [`AxisKf`] on the vertical: altitude, climb rate and accelerometer bias, driven by the
//!   NED vertical specific force (`R(q)·a + g`) and corrected by the tilt-compensated range.
//!
//! Altitude is height above the ground under the vehicle, m, positive up; climb rate is its
//! derivative, m/s, positive up (the negative of NED down velocity).

use super::lowpass::LowPass;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

const G_M_S2: f64 = params::GRAVITY_M_S2;
/// Innovations beyond this many sigmas are treated as outliers (a range to an obstacle).
const OUTLIER_SIGMAS: f64 = 5.0;
/// After this long with every reading rejected, the filter believes the sensor again (the
/// ground really did change, e.g. a step), s.
const OUTLIER_RESET_S: f64 = 0.5;

/// Readings down to this far below the ground are the sensor's noise there (after its
/// mounting offset, SENS_LIDAR_OFF): refusing them, and zero, biased the height on the
/// ground up by half the noise and every take-off target with it, m.
const GROUND_NOISE_M: f64 = 0.05;

/// Height above flat ground from a range along body z, m (positive up), or `None` when the
/// reading is not finite, not positive, beyond `max_range_m`, or the body z axis is more than
/// `max_tilt_rad` from the vertical.
pub fn tilt_compensated_altitude(
    range_m: f64,
    attitude: &UnitQuaternion<f64>,
    max_tilt_rad: f64,
    max_range_m: f64,
) -> Option<f64> {
    if !(range_m.is_finite() && range_m >= -GROUND_NOISE_M && range_m <= max_range_m) {
        return None;
    }
    // (R(q) e_z)·e_D: the cosine of the angle between body z and NED down.
    let cos_tilt = (attitude * Vector3::z()).z;
    if cos_tilt.is_nan() || cos_tilt < max_tilt_rad.cos() {
        return None;
    }
    Some(range_m * cos_tilt)
}

/// Position, velocity and accelerometer bias along one axis, driven by the measured
/// acceleration along that axis. Units are m, m/s, m/s²; the sign convention is the caller's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisKf {
    pub pos: f64,
    pub vel: f64,
    /// Bias of the acceleration input: the true acceleration is `accel − accel_bias`.
    pub accel_bias: f64,
    /// Covariance of (pos, vel, accel_bias).
    p: Matrix3<f64>,
    /// White acceleration noise density, m/s²/√Hz.
    accel_noise: f64,
    /// Bias random walk, m/s²/√s.
    bias_noise: f64,
}

impl AxisKf {
    /// A filter at `pos` with one-sigma uncertainties `pos_sigma`, `vel_sigma`, `bias_sigma`.
    pub fn new(
        pos: f64,
        pos_sigma: f64,
        vel_sigma: f64,
        bias_sigma: f64,
        accel_noise: f64,
        bias_noise: f64,
    ) -> Self {
        AxisKf {
            pos,
            vel: 0.0,
            accel_bias: 0.0,
            p: Matrix3::from_diagonal(&Vector3::new(
                pos_sigma.powi(2),
                vel_sigma.powi(2),
                bias_sigma.powi(2),
            )),
            accel_noise,
            bias_noise,
        }
    }

    pub fn set_noise(&mut self, accel_noise: f64, bias_noise: f64) {
        self.accel_noise = accel_noise;
        self.bias_noise = bias_noise;
    }

    /// Propagates by `dt_s` with the measured acceleration `accel` (m/s², bias included).
    pub fn predict(&mut self, accel: f64, dt_s: f64) {
        if !(dt_s > 0.0 && accel.is_finite()) {
            return;
        }
        let dt = dt_s;
        let a = accel - self.accel_bias;
        self.pos += self.vel * dt + 0.5 * a * dt * dt;
        self.vel += a * dt;
        // Continuous white acceleration integrated over the step.
        self.p =
            super::horizontal::predict_covariance(&self.p, dt, self.accel_noise, self.bias_noise);
    }

    /// Corrects with a position measurement `z` of one-sigma `sigma`; returns the innovation.
    pub fn update_position(&mut self, z: f64, sigma: f64) -> f64 {
        self.update(0, z, sigma)
    }

    /// Corrects with a velocity measurement `z` of one-sigma `sigma`; returns the innovation.
    pub fn update_velocity(&mut self, z: f64, sigma: f64) -> f64 {
        self.update(1, z, sigma)
    }

    /// Innovation `z − x[index]` and its variance, without changing anything.
    pub fn innovation(&self, index: usize, z: f64, sigma: f64) -> (f64, f64) {
        let x = [self.pos, self.vel, self.accel_bias][index];
        (z - x, self.p[(index, index)] + sigma * sigma)
    }

    fn update(&mut self, index: usize, z: f64, sigma: f64) -> f64 {
        let (innovation, s) = self.innovation(index, z, sigma);
        if !(s > 0.0 && innovation.is_finite()) {
            return 0.0;
        }
        let col: Vector3<f64> = self.p.column(index).into_owned();
        let k = col / s;
        self.pos += k.x * innovation;
        self.vel += k.y * innovation;
        self.accel_bias += k.z * innovation;
        self.p -= k * col.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
        innovation
    }

    /// Jumps the position to `z` with one-sigma `sigma`, keeping velocity and bias.
    pub fn reset_position(&mut self, z: f64, sigma: f64) {
        self.pos = z;
        for i in 0..3 {
            self.p[(0, i)] = 0.0;
            self.p[(i, 0)] = 0.0;
        }
        self.p[(0, 0)] = sigma * sigma;
    }

    pub fn pos_sigma(&self) -> f64 {
        self.p[(0, 0)].sqrt()
    }

    pub fn vel_sigma(&self) -> f64 {
        self.p[(1, 1)].sqrt()
    }

    pub fn bias_sigma(&self) -> f64 {
        self.p[(2, 2)].sqrt()
    }
}

/// The report's altitude filter: low-pass the altitude, differentiate, low-pass the rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReportAltitudeFilter {
    alt: LowPass<f64>,
    climb: LowPass<f64>,
    /// Time since the last accepted reading, s.
    since_last_s: f64,
}

impl ReportAltitudeFilter {
    pub fn new(alt_cutoff_hz: f64, climb_cutoff_hz: f64) -> Self {
        ReportAltitudeFilter {
            alt: LowPass::new(alt_cutoff_hz),
            climb: LowPass::with_state(climb_cutoff_hz, 0.0),
            since_last_s: 0.0,
        }
    }

    pub fn set_cutoffs(&mut self, alt_cutoff_hz: f64, climb_cutoff_hz: f64) {
        self.alt.set_cutoff_hz(alt_cutoff_hz);
        self.climb.set_cutoff_hz(climb_cutoff_hz);
    }

    /// Advances by `dt_s` with an optional altitude reading (m, up); returns (alt, climb).
    pub fn update(&mut self, alt_m: Option<f64>, dt_s: f64) -> (f64, f64) {
        self.since_last_s += dt_s.max(0.0);
        if let Some(z) = alt_m {
            let dt = self.since_last_s;
            let prev = self.alt.value();
            let now = self.alt.update(z, dt);
            if let (Some(prev), true) = (prev, dt > 0.0) {
                self.climb.update((now - prev) / dt, dt);
            }
            self.since_last_s = 0.0;
        }
        (
            self.alt.value().unwrap_or(0.0),
            self.climb.value().unwrap_or(0.0),
        )
    }
}

/// Which estimate [`AltitudeEstimator`] reports (ALT_EST_MODE).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AltitudeMode {
    /// Kalman filter fusing the accelerometer (0).
    Kalman,
    /// The report's two low-pass filters (1).
    Report,
}

/// Tuning of the altitude estimators. `Default` is the parameter-table defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AltitudeConfig {
    pub mode: AltitudeMode,
    /// Report filter: altitude low-pass cut-off, Hz (ALT_LPF_CUTOFF).
    pub alt_cutoff_hz: f64,
    /// Report filter: climb-rate low-pass cut-off, Hz (VZ_LPF_CUTOFF).
    pub climb_cutoff_hz: f64,
    /// Largest angle between body z and the vertical for a usable range, rad (ALT_MAX_TILT, deg).
    pub max_tilt_rad: f64,
    /// Longest usable range, m (ALT_MAX_RANGE).
    pub max_range_m: f64,
    /// One-sigma LIDAR noise, m (ALT_LIDAR_NOISE).
    pub lidar_noise_m: f64,
    /// Vertical accelerometer noise density incl. vibration, m/s²/√Hz (ALT_ACC_NOISE).
    pub accel_noise: f64,
    /// Vertical accelerometer bias random walk, m/s²/√s (ALT_BIAS_NOISE).
    pub bias_noise: f64,
}

impl Default for AltitudeConfig {
    fn default() -> Self {
        Self::from_params(&params::ParamSet::default())
    }
}

impl AltitudeConfig {
    /// Reads the ALT_ and VZ_ rows of the parameter table.
    pub fn from_params(p: &params::ParamSet) -> Self {
        AltitudeConfig {
            mode: if p.get(params::Param::ALT_EST_MODE) == 1.0 {
                AltitudeMode::Report
            } else {
                AltitudeMode::Kalman
            },
            alt_cutoff_hz: p.get(params::Param::ALT_LPF_CUTOFF),
            climb_cutoff_hz: p.get(params::Param::VZ_LPF_CUTOFF),
            max_tilt_rad: p.get(params::Param::ALT_MAX_TILT).to_radians(),
            max_range_m: p.get(params::Param::ALT_MAX_RANGE),
            lidar_noise_m: p.get(params::Param::ALT_LIDAR_NOISE),
            accel_noise: p.get(params::Param::ALT_ACC_NOISE),
            bias_noise: p.get(params::Param::ALT_BIAS_NOISE),
        }
    }
}

/// One altitude estimate, m and m/s, positive up.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AltitudeEstimate {
    pub alt_m: f64,
    pub climb_m_s: f64,
    /// Whether a LIDAR reading has been accepted yet (before that the altitude means nothing).
    pub valid: bool,
}

/// Runs both altitude estimators and reports the one `mode` selects, so switching is seamless.
#[derive(Clone, Copy, Debug)]
pub struct AltitudeEstimator {
    cfg: AltitudeConfig,
    kf: Option<AxisKf>,
    report: ReportAltitudeFilter,
    rejected_s: f64,
    last_lidar_alt_m: Option<f64>,
    /// This update's range test ratio, ν²/(gate²·S): above 1 rejected (`None` without one).
    range_test_ratio: Option<f64>,
}

impl AltitudeEstimator {
    pub fn new(cfg: AltitudeConfig) -> Self {
        AltitudeEstimator {
            cfg,
            kf: None,
            report: ReportAltitudeFilter::new(cfg.alt_cutoff_hz, cfg.climb_cutoff_hz),
            rejected_s: 0.0,
            last_lidar_alt_m: None,
            range_test_ratio: None,
        }
    }

    pub fn set_config(&mut self, cfg: AltitudeConfig) {
        self.cfg = cfg;
        self.report
            .set_cutoffs(cfg.alt_cutoff_hz, cfg.climb_cutoff_hz);
        if let Some(kf) = self.kf.as_mut() {
            kf.set_noise(cfg.accel_noise, cfg.bias_noise);
        }
    }

    /// Advances by `dt_s` with the specific force (m/s², body FRD), the attitude (body→NED)
    /// and, when there is a new one, the LIDAR range along body z (m).
    pub fn update(
        &mut self,
        accel_body_m_s2: &Vector3<f64>,
        attitude: &UnitQuaternion<f64>,
        lidar_range_m: Option<f64>,
        dt_s: f64,
    ) -> AltitudeEstimate {
        let dt = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
        let alt = lidar_range_m.and_then(|r| {
            tilt_compensated_altitude(r, attitude, self.cfg.max_tilt_rad, self.cfg.max_range_m)
        });
        self.last_lidar_alt_m = alt.or(self.last_lidar_alt_m);
        let report = self.report.update(alt, dt);

        // Upward acceleration: −(R(q)·a + g)_down.
        let climb_accel = -((attitude * accel_body_m_s2).z + G_M_S2);
        let cfg = self.cfg;
        self.range_test_ratio = None;
        match (self.kf.as_mut(), alt) {
            (None, Some(z)) => {
                self.kf = Some(AxisKf::new(
                    z,
                    cfg.lidar_noise_m,
                    0.5,
                    0.5,
                    cfg.accel_noise,
                    cfg.bias_noise,
                ));
            }
            (Some(kf), _) => {
                kf.predict(climb_accel, dt);
                if let Some(z) = alt {
                    let (innovation, s) = kf.innovation(0, z, cfg.lidar_noise_m);
                    let ratio = innovation * innovation / (OUTLIER_SIGMAS * OUTLIER_SIGMAS * s);
                    self.range_test_ratio = ratio.is_finite().then_some(ratio);
                    if innovation * innovation <= OUTLIER_SIGMAS * OUTLIER_SIGMAS * s {
                        kf.update_position(z, cfg.lidar_noise_m);
                        self.rejected_s = 0.0;
                    } else {
                        self.rejected_s += dt;
                        if self.rejected_s >= OUTLIER_RESET_S {
                            kf.reset_position(z, cfg.lidar_noise_m);
                            self.rejected_s = 0.0;
                        }
                    }
                } else {
                    self.rejected_s += dt;
                }
            }
            (None, None) => {}
        }
        self.estimate_from(report)
    }

    /// The last update's range innovation test ratio (PX4's hagl test ratio), if it
    /// fused or rejected a range.
    pub fn range_test_ratio(&self) -> Option<f64> {
        self.range_test_ratio
    }

    /// One-sigma uncertainty of the Kalman altitude, m (`None` before the first range).
    pub fn pos_sigma_m(&self) -> Option<f64> {
        self.kf.as_ref().map(AxisKf::pos_sigma)
    }

    fn estimate_from(&self, report: (f64, f64)) -> AltitudeEstimate {
        match (self.cfg.mode, self.kf.as_ref()) {
            (_, None) => AltitudeEstimate::default(),
            (AltitudeMode::Kalman, Some(kf)) => AltitudeEstimate {
                alt_m: kf.pos,
                climb_m_s: kf.vel,
                valid: true,
            },
            (AltitudeMode::Report, Some(_)) => AltitudeEstimate {
                alt_m: report.0,
                climb_m_s: report.1,
                valid: true,
            },
        }
    }

    /// The Kalman filter's state, once a reading has started it.
    pub fn kalman(&self) -> Option<&AxisKf> {
        self.kf.as_ref()
    }

    /// The report filter's (altitude, climb rate).
    pub fn report(&self) -> (f64, f64) {
        (
            self.report.alt.value().unwrap_or(0.0),
            self.report.climb.value().unwrap_or(0.0),
        )
    }

    /// The last accepted tilt-compensated LIDAR altitude, m.
    pub fn last_lidar_alt_m(&self) -> Option<f64> {
        self.last_lidar_alt_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    #[test]
    fn tilt_compensation_and_rejection() {
        let level = UnitQuaternion::identity();
        assert_eq!(tilt_compensated_altitude(2.0, &level, 0.5, 40.0), Some(2.0));
        // Rolled 30°: the beam is long by 1/cos 30°.
        let rolled = UnitQuaternion::from_euler_angles(30f64.to_radians(), 0.0, 0.0);
        let alt =
            tilt_compensated_altitude(2.0 / 30f64.to_radians().cos(), &rolled, 0.7, 40.0).unwrap();
        assert!((alt - 2.0).abs() < 1e-12);
        // Heading does not matter.
        let turned = UnitQuaternion::from_euler_angles(0.2, -0.1, 2.5);
        let alt = tilt_compensated_altitude(1.0, &turned, 0.7, 40.0).unwrap();
        assert!((alt - 0.2f64.cos() * 0.1f64.cos()).abs() < 1e-12);
        assert_eq!(
            tilt_compensated_altitude(2.0, &rolled, 25f64.to_radians(), 40.0),
            None
        );
        assert_eq!(tilt_compensated_altitude(50.0, &level, 0.5, 40.0), None);
        assert_eq!(tilt_compensated_altitude(-1.0, &level, 0.5, 40.0), None);
        // At the ground, the noise's zero and negative readings count.
        assert_eq!(tilt_compensated_altitude(0.0, &level, 0.5, 40.0), Some(0.0));
        assert_eq!(
            tilt_compensated_altitude(-0.02, &level, 0.5, 40.0),
            Some(-0.02)
        );
        assert_eq!(tilt_compensated_altitude(f64::NAN, &level, 0.5, 40.0), None);
        // Upside down reads nothing.
        let inverted = UnitQuaternion::from_euler_angles(PI, 0.0, 0.0);
        assert_eq!(tilt_compensated_altitude(2.0, &inverted, 1.5, 40.0), None);
    }

    #[test]
    fn resting_on_the_ground_the_height_is_unbiased_by_the_noise_about_zero() {
        // A LIDAR at the ground with 1 cm of noise reads about 0, half the time below (after
        // its mounting offset). Refusing those readings put the estimate 0.8 cm up here (1.2
        // cm in SITL, whose cm rounding keeps its zeros) and every take-off target with it.
        let mut est = AltitudeEstimator::new(AltitudeConfig::default());
        let level = UnitQuaternion::identity();
        let rest = Vector3::new(0.0, 0.0, -G_M_S2);
        // A fixed normal-ish sequence: the sum of four uniform draws of an LCG, 1 cm sigma.
        let mut x: u64 = 12345;
        let mut uniform = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..8000 {
            let range = (k % 10 == 0)
                .then(|| 0.01 * (uniform() + uniform() + uniform() + uniform()) * 3f64.sqrt());
            let e = est.update(&rest, &level, range, 0.001);
            if k >= 4000 {
                sum += e.alt_m;
                n += 1;
            }
        }
        let mean = sum / n as f64;
        assert!(mean.abs() < 0.001, "height on the ground {mean:.4} m");
    }

    #[test]
    fn axis_kf_learns_accelerometer_bias() {
        // At rest, the accelerometer reads a bias of 0.2 m/s² and position fixes read 0.
        let mut kf = AxisKf::new(0.0, 0.1, 0.1, 0.5, 0.05, 0.001);
        for _ in 0..4000 {
            kf.predict(0.2, 0.0025);
            kf.update_position(0.0, 0.01);
        }
        assert!((kf.accel_bias - 0.2).abs() < 0.01, "bias {}", kf.accel_bias);
        assert!(kf.vel.abs() < 0.01 && kf.pos.abs() < 0.01);
        // A velocity fix moves the velocity.
        let before = kf.vel;
        kf.update_velocity(1.0, 0.01);
        assert!(kf.vel > before + 0.5);
    }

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
    }

    /// Smooth step from 0 to 1 over x ∈ [0, 1] with zero rate at both ends: (s, s', s'').
    fn smooth_step(x: f64) -> (f64, f64, f64) {
        let x = x.clamp(0.0, 1.0);
        let inside = if x > 0.0 && x < 1.0 { 1.0 } else { 0.0 };
        (
            x - (2.0 * PI * x).sin() / (2.0 * PI),
            inside * (1.0 - (2.0 * PI * x).cos()),
            inside * 2.0 * PI * (2.0 * PI * x).sin(),
        )
    }

    /// Height (m), climb rate (m/s) and upward acceleration (m/s²): climb 2 m in 4 s, hover
    /// 5 s, descend 2 m in 4 s, hover 3 s.
    fn trajectory(t: f64) -> (f64, f64, f64) {
        let (h0, dh, climb_t) = (0.3, 2.0, 4.0);
        let (up, v_up, a_up) = smooth_step((t - 1.0) / climb_t);
        let (down, v_down, a_down) = smooth_step((t - 10.0) / climb_t);
        (
            h0 + dh * (up - down),
            dh / climb_t * (v_up - v_down),
            dh / (climb_t * climb_t) * (a_up - a_down),
        )
    }

    #[test]
    fn kalman_beats_the_report_filter_on_a_climb_hover_descent() {
        let imu_hz = 400.0;
        let lidar_every = 4; // 100 Hz
        let dt = 1.0 / imu_hz;
        let accel_bias = Vector3::new(0.05, -0.08, 0.15);
        let accel_sigma = 0.1; // m/s² per sample at 400 Hz, incl. vibration
        let lidar_sigma = 0.01;
        let mut rng = Lcg(3);
        for mode in [AltitudeMode::Kalman, AltitudeMode::Report] {
            assert!(AltitudeEstimator::new(AltitudeConfig {
                mode,
                ..Default::default()
            })
            .kalman()
            .is_none());
        }
        let mut est = AltitudeEstimator::new(AltitudeConfig::default());
        let (mut sq_alt_kf, mut sq_vz_kf, mut sq_alt_rep, mut sq_vz_rep, mut n) =
            (0.0, 0.0, 0.0, 0.0, 0usize);
        let steps = (16.0 * imu_hz) as usize;
        for k in 0..steps {
            let t = k as f64 * dt;
            let (h, vz, az) = trajectory(t);
            // Rock ±8° in roll and ±5° in pitch, as a hovering quadrotor does.
            let q = UnitQuaternion::from_euler_angles(
                8f64.to_radians() * (1.3 * t).sin(),
                5f64.to_radians() * (0.7 * t).cos(),
                0.3 * t,
            );
            let f_ned = Vector3::new(0.0, 0.0, -az - G_M_S2);
            let accel = q.inverse() * f_ned
                + accel_bias
                + Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * accel_sigma;
            let lidar = (k % lidar_every == 0)
                .then(|| h / (q * Vector3::z()).z + lidar_sigma * rng.gauss());
            let kf_est = est.update(&accel, &q, lidar, if k == 0 { 0.0 } else { dt });
            assert!(kf_est.valid);
            let (rep_alt, rep_vz) = est.report();
            if t > 1.0 {
                sq_alt_kf += (kf_est.alt_m - h).powi(2);
                sq_vz_kf += (kf_est.climb_m_s - vz).powi(2);
                sq_alt_rep += (rep_alt - h).powi(2);
                sq_vz_rep += (rep_vz - vz).powi(2);
                n += 1;
            }
        }
        let rms = |s: f64| (s / n as f64).sqrt();
        let (alt_kf, vz_kf, alt_rep, vz_rep) = (
            rms(sq_alt_kf),
            rms(sq_vz_kf),
            rms(sq_alt_rep),
            rms(sq_vz_rep),
        );
        println!(
            "altitude RMS: Kalman {:.4} m, report LPF {:.4} m",
            alt_kf, alt_rep
        );
        println!(
            "climb rate RMS: Kalman {:.4} m/s, report LPF {:.4} m/s",
            vz_kf, vz_rep
        );
        assert!(
            alt_kf < alt_rep,
            "altitude: KF {alt_kf} vs report {alt_rep}"
        );
        assert!(vz_kf < vz_rep, "climb rate: KF {vz_kf} vs report {vz_rep}");
        // The filter also finds the accelerometer bias along the (mostly) vertical body axis;
        // body +z is down, so it shows as an upward bias of −b_z.
        let bias = est.kalman().unwrap().accel_bias;
        assert!((bias + accel_bias.z).abs() < 0.05, "vertical bias {bias}");
    }

    #[test]
    fn outlier_is_rejected_then_a_real_step_is_accepted() {
        let mut est = AltitudeEstimator::new(AltitudeConfig::default());
        let q = UnitQuaternion::identity();
        let rest = Vector3::new(0.0, 0.0, -G_M_S2);
        let dt = 0.01;
        for _ in 0..200 {
            est.update(&rest, &q, Some(1.0), dt);
        }
        // One reading off a passing bird.
        let e = est.update(&rest, &q, Some(0.3), dt);
        assert!((e.alt_m - 1.0).abs() < 0.01, "{e:?}");
        // Flying over a 0.5 m step: after a moment it is believed.
        for _ in 0..100 {
            est.update(&rest, &q, Some(0.5), dt);
        }
        let e = est.update(&rest, &q, Some(0.5), dt);
        assert!((e.alt_m - 0.5).abs() < 0.02, "{e:?}");
    }
}
