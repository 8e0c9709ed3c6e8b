//! The sensor-to-body mounting rotation, q_static (report eq. 56), applied to the raw
//! vectors before estimation.
//!
//! The report estimates the *sensor's* attitude q_est and then corrects it:
//! `q_adj = q_est ⊗ q_static`. With quaternions mapping a frame to the world
//! (`v_world = q ⊗ v ⊗ q*`), this says q_static maps body vectors into the sensor frame:
//! `v_sensor = q_static ⊗ v_body ⊗ q_static*`. So rotating every raw vector by
//! q_static⁻¹ (`v_body = q_static* ⊗ v_sensor ⊗ q_static`) and estimating on those gives
//! q_adj directly, with no correction afterwards: the same attitude as eq. 56, but the
//! gyro, the accelerometer and the magnetometer are all body-frame for the filters, the
//! controllers and the logs (test `rotating_vectors_matches_eq_56`).
//!
//! The report measured q_static = [0.57444037, −0.8178944, 0.01441685, 0.02727644]
//! (w, x, y, z) for its IMU on the side of the frame, about −110° about x. The report is
//! loose about its quaternion convention: if that value leaves a level vehicle's
//! accelerometer far from (0, 0, −9.81) m/s² in the body frame, its conjugate
//! (x, y, z negated) is the one for this convention.

use super::HalError;
use crate::types::ImuSample;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use params::ParamSet;

/// The report's measured q_static (w, x, y, z), for reference and tests.
pub const REPORT_Q_STATIC: [f64; 4] = [0.57444037, -0.8178944, 0.01441685, 0.02727644];

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mounting {
    /// q_static: maps body vectors into the sensor frame.
    q_static: UnitQuaternion<f64>,
}

impl Default for Mounting {
    fn default() -> Self {
        Mounting {
            q_static: UnitQuaternion::identity(),
        }
    }
}

impl Mounting {
    /// From (w, x, y, z); the value is normalised, since hand-copied values rarely have
    /// norm 1 exactly. A quaternion far from unit norm (over 5% off) is a typing error.
    pub fn from_wxyz(q: [f64; 4]) -> Result<Self, HalError> {
        let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
        let n = raw.norm();
        if !n.is_finite() || (n - 1.0).abs() > 0.05 {
            return Err(HalError::Config(format!(
                "SENS_QS_W/X/Y/Z = {q:?} has norm {n:.3}: a rotation quaternion has norm 1"
            )));
        }
        Ok(Mounting {
            q_static: UnitQuaternion::from_quaternion(raw),
        })
    }

    /// From SENS_QS_W, SENS_QS_X, SENS_QS_Y, SENS_QS_Z.
    pub fn from_params(p: &ParamSet) -> Result<Self, HalError> {
        Self::from_wxyz([
            p.get(params::Param::SENS_QS_W),
            p.get(params::Param::SENS_QS_X),
            p.get(params::Param::SENS_QS_Y),
            p.get(params::Param::SENS_QS_Z),
        ])
    }

    pub fn q_static(&self) -> UnitQuaternion<f64> {
        self.q_static
    }

    /// A sensor-frame vector in the body frame: q_static* ⊗ v ⊗ q_static.
    pub fn sensor_to_body(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.q_static.inverse_transform_vector(v)
    }

    /// A body-frame vector in the sensor frame: q_static ⊗ v ⊗ q_static*.
    pub fn body_to_sensor(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.q_static.transform_vector(v)
    }

    /// The sample in the body frame (FRD).
    pub fn apply(&self, s: &ImuSample) -> ImuSample {
        ImuSample {
            gyro_rad_s: self.sensor_to_body(&s.gyro_rad_s),
            accel_m_s2: self.sensor_to_body(&s.accel_m_s2),
            mag: s.mag.map(|m| self.sensor_to_body(&m)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotating_vectors_matches_eq_56() {
        let mount = Mounting::from_wxyz(REPORT_Q_STATIC).unwrap();
        let q_static = mount.q_static();
        // Any sensor attitude, and world vectors (gravity as specific force, a field).
        let q_est = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        for world in [Vector3::new(0.0, 0.0, -9.81), Vector3::new(0.5, 0.1, 0.86)] {
            // What the sensor measures, in its own frame.
            let v_sensor = q_est.inverse_transform_vector(&world);
            // eq. 56: the body attitude; what the body would measure in the body frame.
            let q_adj = q_est * q_static;
            let v_body_expected = q_adj.inverse_transform_vector(&world);
            assert!((mount.sensor_to_body(&v_sensor) - v_body_expected).norm() < 1e-12);
        }
    }

    #[test]
    fn the_reports_value_is_about_minus_110_deg_about_x() {
        let q = Mounting::from_wxyz(REPORT_Q_STATIC).unwrap().q_static();
        let (axis, angle) = q.axis_angle().unwrap();
        assert!(
            (angle.to_degrees() - 109.9).abs() < 0.5,
            "{}",
            angle.to_degrees()
        );
        assert!(axis.x < -0.99, "{axis:?}");
    }

    #[test]
    fn identity_by_default_and_bad_norm_refused() {
        let p = ParamSet::default();
        let m = Mounting::from_params(&p).unwrap();
        let s = ImuSample {
            gyro_rad_s: Vector3::new(1.0, 2.0, 3.0),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.8),
            mag: Some(Vector3::x()),
        };
        assert_eq!(m.apply(&s), s);
        assert!(Mounting::from_wxyz([0.0; 4]).is_err());
        assert!(Mounting::from_wxyz([0.5, 0.0, 0.0, 0.0])
            .unwrap_err()
            .to_string()
            .contains("norm 0.500"));
    }

    #[test]
    fn every_vector_turns_into_the_body_frame() {
        // A sensor turned 90° about body x: gravity it measures must come out body-level.
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let m = Mounting { q_static: q };
        let level_body = Vector3::new(0.0, 0.0, -9.81);
        let in_sensor = m.body_to_sensor(&level_body);
        assert!(
            (in_sensor - Vector3::new(0.0, 9.81, 0.0)).norm() < 1e-9,
            "{in_sensor}"
        );
        let s = ImuSample {
            gyro_rad_s: m.body_to_sensor(&Vector3::z()),
            accel_m_s2: in_sensor,
            mag: Some(m.body_to_sensor(&Vector3::x())),
        };
        let b = m.apply(&s);
        assert!((b.accel_m_s2 - level_body).norm() < 1e-9);
        assert!((b.gyro_rad_s - Vector3::z()).norm() < 1e-12);
        assert!((b.mag.unwrap() - Vector3::x()).norm() < 1e-12);
    }
}
