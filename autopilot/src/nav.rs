//! The navigation state the controllers use: attitude from the quaternion EKF, altitude
//! from the tilt-compensated LIDAR fused with the accelerometer, and north/east from a
//! position fix fused the same way.

use crate::estimator::altitude::{AltitudeConfig, AltitudeEstimate, AltitudeEstimator, AxisKf};
use crate::estimator::magcal::MagCalibration;
use crate::estimator::{AttitudeEstimator, AttitudeEstimatorConfig};
use crate::types::{ImuSample, PositionFix};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use params::{ParamSet, GRAVITY_M_S2};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavigatorConfig {
    pub attitude: AttitudeEstimatorConfig,
    pub altitude: AltitudeConfig,
    /// Position fix noise, m (1σ) (NAV_POS_NOISE).
    pub position_sigma_m: f64,
    /// Velocity fix noise, m/s (1σ) (NAV_VEL_NOISE).
    pub velocity_sigma_m_s: f64,
    /// Hard- and soft-iron correction applied to every magnetometer sample (CAL_MAG_*).
    pub mag_calibration: MagCalibration,
    /// Subtracted from every accelerometer sample, m/s² (CAL_ACC_*OFF).
    pub accel_offset_m_s2: Vector3<f64>,
    /// Subtracted from every gyro sample, rad/s (CAL_GYRO_*OFF).
    pub gyro_offset_rad_s: Vector3<f64>,
    /// The IMU board's tilt on the airframe (SENS_BOARD_X_OFF/_Y_OFF): body = R · sensor.
    pub board_rotation: nalgebra::Rotation3<f64>,
}

/// Accelerometer offsets from samples taken at rest on a level surface: the mean minus
/// the specific force a level, still body feels, (0, 0, −g). Returns CAL_ACC_* values.
pub fn level_calibration(samples: &[Vector3<f64>]) -> Option<[(params::Param, f64); 3]> {
    if samples.is_empty() {
        return None;
    }
    let mean = samples.iter().sum::<Vector3<f64>>() / samples.len() as f64;
    let off = mean - Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
    Some([
        (params::Param::CAL_ACC_XOFF, off.x),
        (params::Param::CAL_ACC_YOFF, off.y),
        (params::Param::CAL_ACC_ZOFF, off.z),
    ])
}

/// The CAL_MAG_* parameters as a calibration.
pub fn mag_calibration(p: &ParamSet) -> MagCalibration {
    let (xy, xz, yz) = (
        p.get(params::Param::CAL_MAG_XY),
        p.get(params::Param::CAL_MAG_XZ),
        p.get(params::Param::CAL_MAG_YZ),
    );
    MagCalibration {
        hard_iron: Vector3::new(
            p.get(params::Param::CAL_MAG_XOFF),
            p.get(params::Param::CAL_MAG_YOFF),
            p.get(params::Param::CAL_MAG_ZOFF),
        ),
        soft_iron: Matrix3::new(
            p.get(params::Param::CAL_MAG_XX),
            xy,
            xz, //
            xy,
            p.get(params::Param::CAL_MAG_YY),
            yz, //
            xz,
            yz,
            p.get(params::Param::CAL_MAG_ZZ),
        ),
        ..MagCalibration::identity()
    }
}

/// The parameter values that store `cal`.
pub fn mag_calibration_params(cal: &MagCalibration) -> [(params::Param, f64); 9] {
    let (o, s) = (cal.hard_iron, cal.soft_iron);
    [
        (params::Param::CAL_MAG_XOFF, o.x),
        (params::Param::CAL_MAG_YOFF, o.y),
        (params::Param::CAL_MAG_ZOFF, o.z),
        (params::Param::CAL_MAG_XX, s[(0, 0)]),
        (params::Param::CAL_MAG_YY, s[(1, 1)]),
        (params::Param::CAL_MAG_ZZ, s[(2, 2)]),
        (params::Param::CAL_MAG_XY, 0.5 * (s[(0, 1)] + s[(1, 0)])),
        (params::Param::CAL_MAG_XZ, 0.5 * (s[(0, 2)] + s[(2, 0)])),
        (params::Param::CAL_MAG_YZ, 0.5 * (s[(1, 2)] + s[(2, 1)])),
    ]
}

impl NavigatorConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        NavigatorConfig {
            attitude: AttitudeEstimatorConfig::from_params(p),
            altitude: AltitudeConfig::from_params(p),
            position_sigma_m: p.get(params::Param::NAV_POS_NOISE),
            velocity_sigma_m_s: p.get(params::Param::NAV_VEL_NOISE),
            mag_calibration: mag_calibration(p),
            accel_offset_m_s2: Vector3::new(
                p.get(params::Param::CAL_ACC_XOFF),
                p.get(params::Param::CAL_ACC_YOFF),
                p.get(params::Param::CAL_ACC_ZOFF),
            ),
            gyro_offset_rad_s: Vector3::new(
                p.get(params::Param::CAL_GYRO_XOFF),
                p.get(params::Param::CAL_GYRO_YOFF),
                p.get(params::Param::CAL_GYRO_ZOFF),
            ),
            board_rotation: crate::calibration::level::board_rotation(
                p.get(params::Param::SENS_BOARD_X_OFF),
                p.get(params::Param::SENS_BOARD_Y_OFF),
            ),
        }
    }
}

pub struct Navigator {
    cfg: NavigatorConfig,
    attitude: AttitudeEstimator,
    altitude: AltitudeEstimator,
    alt: AltitudeEstimate,
    /// North and east, started by the first fix.
    horizontal: Option<[AxisKf; 2]>,
    /// Horizontal acceleration measured by differencing the fix velocity, low-passed, NED.
    fix_accel_ned_m_s2: Vector3<f64>,
    /// The previous fix's velocity and the time since it, s.
    last_fix: Option<(Vector3<f64>, f64)>,
    /// The last calibrated accelerometer reading (specific force), body FRD, m/s².
    specific_force_body_m_s2: Vector3<f64>,
}

/// Time constant of the fix-derived acceleration, s: long enough to average the fix's
/// velocity noise, short beside the EKF's 2 s accelerometer filter.
const FIX_ACCEL_TAU_S: f64 = 0.3;
/// Without a fix for this long the fix-derived acceleration is dropped, s.
const FIX_ACCEL_STALE_S: f64 = 0.5;

impl Navigator {
    pub fn new(cfg: NavigatorConfig) -> Self {
        Navigator {
            attitude: AttitudeEstimator::new(cfg.attitude),
            altitude: AltitudeEstimator::new(cfg.altitude),
            alt: AltitudeEstimate::default(),
            horizontal: None,
            fix_accel_ned_m_s2: Vector3::zeros(),
            last_fix: None,
            specific_force_body_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            cfg,
        }
    }

    pub fn set_config(&mut self, cfg: NavigatorConfig) {
        self.attitude.set_config(cfg.attitude);
        self.altitude.set_config(cfg.altitude);
        if let Some(h) = self.horizontal.as_mut() {
            h.iter_mut()
                .for_each(|kf| kf.set_noise(cfg.altitude.accel_noise, cfg.altitude.bias_noise));
        }
        self.cfg = cfg;
    }

    /// One tick of estimation from whatever arrived; without an IMU sample the filters
    /// coast on their velocities.
    pub fn update(
        &mut self,
        imu: Option<&ImuSample>,
        lidar_range_m: Option<f64>,
        fix: Option<&PositionFix>,
        dt_s: f64,
    ) {
        let accel_body = match imu {
            Some(imu) => {
                let mut imu = *imu;
                // Offsets and iron are the sensor's own (sensor frame); then the board's tilt.
                let board = &self.cfg.board_rotation;
                imu.accel_m_s2 = board * (imu.accel_m_s2 - self.cfg.accel_offset_m_s2);
                imu.gyro_rad_s = board * (imu.gyro_rad_s - self.cfg.gyro_offset_rad_s);
                imu.mag = imu.mag.map(|m| board * self.cfg.mag_calibration.apply(&m));
                let corrected = imu.accel_m_s2;
                // A multirotor's accelerometer sees thrust, not gravity, while it accelerates:
                // remove the acceleration the position fixes show before the tilt update.
                imu.accel_m_s2 -= self.attitude.attitude().inverse() * self.fix_accel_ned_m_s2;
                self.attitude.update(&imu, dt_s);
                corrected
            }
            // Coasting: the specific force that cancels gravity means no acceleration.
            None => self.attitude.attitude().inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
        };
        self.specific_force_body_m_s2 = accel_body;
        let q = self.attitude.attitude();
        self.alt = self.altitude.update(&accel_body, &q, lidar_range_m, dt_s);
        let acc_ned = q * accel_body + Vector3::new(0.0, 0.0, GRAVITY_M_S2);
        if let Some([n, e]) = self.horizontal.as_mut() {
            n.predict(acc_ned.x, dt_s);
            e.predict(acc_ned.y, dt_s);
        }
        self.track_fix_accel(fix.map(|f| f.vel_ned_m_s), dt_s);
        if let Some(fix) = fix {
            let (ps, vs) = (self.cfg.position_sigma_m, self.cfg.velocity_sigma_m_s);
            let a = &self.cfg.altitude;
            let axes = self.horizontal.get_or_insert_with(|| {
                [
                    AxisKf::new(fix.pos_ned_m.x, ps, vs, 0.5, a.accel_noise, a.bias_noise),
                    AxisKf::new(fix.pos_ned_m.y, ps, vs, 0.5, a.accel_noise, a.bias_noise),
                ]
            });
            for (kf, (p, v)) in axes.iter_mut().zip([
                (fix.pos_ned_m.x, fix.vel_ned_m_s.x),
                (fix.pos_ned_m.y, fix.vel_ned_m_s.y),
            ]) {
                kf.update_position(p, ps);
                kf.update_velocity(v, vs);
            }
        }
    }

    fn track_fix_accel(&mut self, fix_vel: Option<Vector3<f64>>, dt_s: f64) {
        match (fix_vel, self.last_fix.as_mut()) {
            (Some(v), Some((prev, age_s))) => {
                let age = *age_s + dt_s;
                let raw = (v - *prev) / age;
                let alpha = age / (FIX_ACCEL_TAU_S + age);
                let h = Vector3::new(raw.x, raw.y, 0.0);
                self.fix_accel_ned_m_s2 += alpha * (h - self.fix_accel_ned_m_s2);
                self.last_fix = Some((v, 0.0));
            }
            (Some(v), None) => self.last_fix = Some((v, 0.0)),
            (None, Some((_, age_s))) => {
                *age_s += dt_s;
                if *age_s > FIX_ACCEL_STALE_S {
                    self.last_fix = None;
                    self.fix_accel_ned_m_s2 = Vector3::zeros();
                }
            }
            (None, None) => {}
        }
    }

    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.attitude.attitude()
    }

    pub fn rate_rad_s(&self) -> Vector3<f64> {
        self.attitude.rate_rad_s()
    }

    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.attitude.gyro_bias()
    }

    pub fn converged(&self) -> bool {
        self.attitude.converged()
    }

    /// The last calibrated accelerometer reading: the rotors' specific force, body FRD, m/s².
    pub fn specific_force_body_m_s2(&self) -> Vector3<f64> {
        self.specific_force_body_m_s2
    }

    /// Whether a LIDAR reading has started the altitude filter.
    pub fn altitude_valid(&self) -> bool {
        self.alt.valid
    }

    /// Whether a position fix has started the horizontal filter.
    pub fn position_valid(&self) -> bool {
        self.horizontal.is_some()
    }

    /// Height above the ground, m.
    pub fn alt_m(&self) -> f64 {
        self.alt.alt_m
    }

    pub fn pos_ned_m(&self) -> Vector3<f64> {
        let (n, e) = self
            .horizontal
            .as_ref()
            .map_or((0.0, 0.0), |[n, e]| (n.pos, e.pos));
        Vector3::new(n, e, -self.alt.alt_m)
    }

    pub fn vel_ned_m_s(&self) -> Vector3<f64> {
        let (n, e) = self
            .horizontal
            .as_ref()
            .map_or((0.0, 0.0), |[n, e]| (n.vel, e.vel));
        Vector3::new(n, e, -self.alt.climb_m_s)
    }
}
