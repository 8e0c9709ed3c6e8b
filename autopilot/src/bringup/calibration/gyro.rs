//! Gyro offsets: the mean rate over GYRO_SAMPLES while still; motion restarts the mean.

use super::still::StillMean;
use super::{CalFailure, CalValues, Step, DEVICE_ID};
use crate::types::ImuSample;
use params::Param;

/// Samples averaged (2 s at 1 kHz): the mean of noise 0.003 rad/s is then 7e-5 rad/s.
pub const GYRO_SAMPLES: u32 = 2000;

#[derive(Clone, Debug)]
pub struct GyroCal {
    mean: StillMean,
}

impl Default for GyroCal {
    fn default() -> Self {
        GyroCal {
            mean: StillMean::new(GYRO_SAMPLES),
        }
    }
}

impl GyroCal {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn feed(&mut self, imu: &ImuSample) -> Step {
        self.mean.feed(imu, imu.gyro_rad_s)
    }

    pub fn moved(&self) -> bool {
        self.mean.moved()
    }

    pub fn progress(&self) -> u8 {
        self.mean.progress()
    }

    pub fn result(&self) -> Result<CalValues, CalFailure> {
        let m = self.mean.mean();
        if m.iter().any(|v| v.abs() > 0.5) {
            return Err(CalFailure::OutOfRange(super::CalKind::Gyro));
        }
        Ok(CalValues::from([
            (Param::CAL_GYRO_XOFF, m.x),
            (Param::CAL_GYRO_YOFF, m.y),
            (Param::CAL_GYRO_ZOFF, m.z),
            (Param::CAL_GYRO_ID, DEVICE_ID),
        ]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn motion_restarts_the_average() {
        let mut g = GyroCal::new();
        let s = |w: f64| ImuSample {
            gyro_rad_s: Vector3::new(w, 0.0, 0.0),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.8),
            mag: None,
        };
        for _ in 0..1500 {
            assert_eq!(g.feed(&s(0.02)), Step::Running);
        }
        let before = g.progress();
        assert!(before > 50, "{before}");
        // A knock: 1 rad/s for 50 ms.
        for _ in 0..50 {
            g.feed(&s(1.0));
        }
        assert!(g.moved());
        assert!(g.progress() < 5, "{}", g.progress());
        let mut n = 0;
        while g.feed(&s(0.02)) == Step::Running {
            n += 1;
        }
        assert!(n >= GYRO_SAMPLES as usize);
        let v = g.result().unwrap();
        assert!(
            (v.as_slice()[0].1 - 0.02).abs() < 1e-9,
            "{:?}",
            v.as_slice()[0]
        );
    }
}
