//! Rest detection for the calibrations that need the vehicle still: low-passed deviation of
//! the gyro and accelerometer from their own low-passed means.

use super::Step;
use crate::types::ImuSample;
use nalgebra::Vector3;

/// Low-pass weight per sample (1 kHz: a ~50 ms time constant).
const ALPHA: f64 = 0.02;
/// Still below these deviations (rad/s, m/s²); PX4's accel calibration uses similar.
pub const GYRO_MOTION_RAD_S: f64 = 0.05;
pub const ACCEL_MOTION_M_S2: f64 = 0.35;
/// Samples before the detector trusts its means.
const WARMUP: u32 = 100;

#[derive(Clone, Copy, Debug, Default)]
pub struct Still {
    gyro_mean: Vector3<f64>,
    accel_mean: Vector3<f64>,
    gyro_dev: f64,
    accel_dev: f64,
    n: u32,
}

impl Still {
    /// Feeds a sample; true while the vehicle is still.
    pub fn update(&mut self, imu: &ImuSample) -> bool {
        if self.n == 0 {
            self.gyro_mean = imu.gyro_rad_s;
            self.accel_mean = imu.accel_m_s2;
        }
        self.n = self.n.saturating_add(1);
        self.gyro_mean += (imu.gyro_rad_s - self.gyro_mean) * ALPHA;
        self.accel_mean += (imu.accel_m_s2 - self.accel_mean) * ALPHA;
        self.gyro_dev += ((imu.gyro_rad_s - self.gyro_mean).norm() - self.gyro_dev) * ALPHA;
        self.accel_dev += ((imu.accel_m_s2 - self.accel_mean).norm() - self.accel_dev) * ALPHA;
        self.still()
    }

    pub fn still(&self) -> bool {
        // A turning body has a large rate even if it is steady: the rate itself must be
        // small too (a gyro bias is far below this).
        self.n >= WARMUP
            && self.gyro_dev < GYRO_MOTION_RAD_S
            && self.gyro_mean.norm() < 4.0 * GYRO_MOTION_RAD_S
            && self.accel_dev < ACCEL_MOTION_M_S2
    }

    /// The low-passed specific force, body, m/s².
    pub fn accel_mean(&self) -> Vector3<f64> {
        self.accel_mean
    }
}

/// The mean of a vector over `samples` samples taken while still: motion restarts it (PX4's
/// "motion, retrying") and is remembered, so a vehicle that never stops can be told apart.
#[derive(Clone, Copy, Debug)]
pub struct StillMean {
    still: Still,
    sum: Vector3<f64>,
    n: u32,
    samples: u32,
    moved: bool,
}

impl StillMean {
    pub fn new(samples: u32) -> Self {
        StillMean {
            still: Still::default(),
            sum: Vector3::zeros(),
            n: 0,
            samples,
            moved: false,
        }
    }

    /// Judges `imu` for motion and adds `value` to the mean while still.
    pub fn feed(&mut self, imu: &ImuSample, value: Vector3<f64>) -> Step {
        if !self.still.update(imu) {
            self.moved |= self.n > 0;
            self.sum = Vector3::zeros();
            self.n = 0;
            return Step::Running;
        }
        self.sum += value;
        self.n += 1;
        if self.n >= self.samples {
            Step::Collected
        } else {
            Step::Running
        }
    }

    /// Whether motion restarted a mean that had begun.
    pub fn moved(&self) -> bool {
        self.moved
    }

    pub fn progress(&self) -> u8 {
        (self.n * 100 / self.samples).min(100) as u8
    }

    pub fn mean(&self) -> Vector3<f64> {
        self.sum / self.n.max(1) as f64
    }
}
