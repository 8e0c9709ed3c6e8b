//! Board level (PX4's level calibration): with the airframe level and still, the
//! accelerometer's mean direction (after CAL_ACC_*OFF) is the IMU board's tilt. It becomes
//! SENS_BOARD_X_OFF / _Y_OFF (roll, pitch, degrees), which the navigator turns back out of
//! every sample: body = R(roll, pitch, 0) · sensor.

use super::still::StillMean;
use super::{CalFailure, CalValues, Step};
use crate::types::ImuSample;
use nalgebra::{Rotation3, Vector3};
use params::Param;

/// Samples averaged (1 s at 1 kHz).
pub const LEVEL_SAMPLES: u32 = 1000;
/// A tilt beyond this is no mounting error: the airframe is not level, degrees.
pub const LEVEL_MAX_TILT_DEG: f64 = 20.0;

#[derive(Clone, Debug)]
pub struct LevelCal {
    mean: StillMean,
    accel_offset: Vector3<f64>,
}

/// The board rotation (roll, pitch; rad) that maps a sensor-frame specific force `f` at
/// rest onto the level body's (0, 0, −|f|).
pub fn board_tilt(f: &Vector3<f64>) -> (f64, f64) {
    let roll = (-f.y).atan2(-f.z);
    let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
    (roll, pitch)
}

/// The rotation SENS_BOARD_X_OFF / _Y_OFF (degrees) describe: body = R · sensor.
pub fn board_rotation(roll_deg: f64, pitch_deg: f64) -> Rotation3<f64> {
    Rotation3::from_euler_angles(roll_deg.to_radians(), pitch_deg.to_radians(), 0.0)
}

impl LevelCal {
    pub fn new(accel_offset: Vector3<f64>) -> Self {
        LevelCal {
            mean: StillMean::new(LEVEL_SAMPLES),
            accel_offset,
        }
    }

    pub fn feed(&mut self, imu: &ImuSample) -> Step {
        self.mean.feed(imu, imu.accel_m_s2 - self.accel_offset)
    }

    pub fn moved(&self) -> bool {
        self.mean.moved()
    }

    pub fn progress(&self) -> u8 {
        self.mean.progress()
    }

    pub fn result(&self) -> Result<CalValues, CalFailure> {
        let f = self.mean.mean();
        let (roll, pitch) = board_tilt(&f);
        let tilt_deg = (f.z / f.norm()).clamp(-1.0, 1.0).acos().to_degrees();
        let tilt_deg = 180.0 - tilt_deg;
        if !tilt_deg.is_finite() || tilt_deg > LEVEL_MAX_TILT_DEG {
            return Err(CalFailure::TooTilted {
                tilt_deg,
                max_deg: LEVEL_MAX_TILT_DEG,
            });
        }
        Ok(CalValues::from([
            (Param::SENS_BOARD_X_OFF, roll.to_degrees()),
            (Param::SENS_BOARD_Y_OFF, pitch.to_degrees()),
        ]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use params::GRAVITY_M_S2;

    #[test]
    fn a_tilted_board_is_found_and_its_rotation_levels_the_reading() {
        // A board rolled 2° and pitched -2.2° (3° in all) on a level airframe, with an
        // accelerometer offset that CAL_ACC already holds.
        let mount = board_rotation(2.0, -2.2);
        let offset = Vector3::new(0.05, -0.04, 0.08);
        let sensor_f = mount.inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_S2) + offset;
        let mut l = LevelCal::new(offset);
        let imu = ImuSample {
            gyro_rad_s: Vector3::new(0.004, 0.018, -0.006),
            accel_m_s2: sensor_f,
            mag: None,
        };
        while l.feed(&imu) == Step::Running {}
        let v = l.result().unwrap();
        let (r, p) = (v.as_slice()[0].1, v.as_slice()[1].1);
        assert!((r - 2.0).abs() < 1e-9 && (p + 2.2).abs() < 1e-9, "{r} {p}");
        let levelled = board_rotation(r, p) * (sensor_f - offset);
        let residual_deg = levelled.xy().norm().atan2(-levelled.z).to_degrees();
        assert!(residual_deg < 1e-9, "{residual_deg}");
    }

    #[test]
    fn an_airframe_on_its_side_is_refused_naming_the_tilt() {
        let mut l = LevelCal::new(Vector3::zeros());
        let imu = ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(0.0, GRAVITY_M_S2 * 0.5, -GRAVITY_M_S2 * 0.866),
            mag: None,
        };
        while l.feed(&imu) == Step::Running {}
        match l.result() {
            Err(CalFailure::TooTilted { tilt_deg, .. }) => assert!((tilt_deg - 30.0).abs() < 0.1),
            other => panic!("{other:?}"),
        }
    }
}
