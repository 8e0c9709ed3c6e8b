//! Guards against NaN, infinite and physically impossible values, stage by stage.
//!
//! One NaN that reaches a filter or an integrator stays there (`clamp` and `min`/`max`
//! pass it on), so every stage's input and output is checked before it is stored or
//! used. Sensor samples outside what the hardware can report are dropped as if they never
//! arrived: the loss timeouts then decide, by name, when a source counts as lost.

use crate::mission::PositionTarget;
use crate::types::{ImuSample, PositionFix, Sensors};
use nalgebra::{UnitQuaternion, Vector3};

/// Largest body rate accepted, rad/s: the MPU-9250's ±2000 °/s full scale is 34.9 rad/s.
pub const MAX_GYRO_RAD_S: f64 = 40.0;
/// Largest specific force accepted per axis, m/s²: the ±16 g full scale is 157 m/s².
pub const MAX_ACCEL_M_S2: f64 = 160.0;
/// Largest magnetometer reading accepted (any unit the calibration uses; µT is ~50).
pub const MAX_MAG: f64 = 1e6;
/// LIDAR ranges accepted, m (the LIDAR-Lite reads to 40 m).
pub const MAX_LIDAR_M: f64 = 100.0;
/// Position fixes and setpoints farther than this from the origin are refused, m.
pub const MAX_POSITION_M: f64 = 1e4;
/// Largest fix or setpoint velocity accepted, m/s.
pub const MAX_VELOCITY_M_S: f64 = 100.0;
/// Largest setpoint feed-forward acceleration accepted, m/s².
pub const MAX_ACCEL_FF_M_S2: f64 = 100.0;

/// The stage of the tick whose output was non-finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The navigator's attitude, rate, position or velocity.
    Estimator,
    /// The mission runner's or an external setpoint.
    Setpoint,
    /// The position loop's acceleration or the collective thrust.
    Thrust,
    /// The attitude loop's torque (its integrator included).
    Torque,
}

impl Stage {
    pub fn as_str(&self) -> &'static str {
        match self {
            Stage::Estimator => "estimator",
            Stage::Setpoint => "setpoint",
            Stage::Thrust => "thrust",
            Stage::Torque => "torque",
        }
    }
}

/// Which fields of one tick's sensors were dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejected {
    pub imu: bool,
    pub mag: bool,
    pub lidar: bool,
    pub position: bool,
}

impl Rejected {
    pub fn count(&self) -> u32 {
        [self.imu, self.mag, self.lidar, self.position]
            .iter()
            .map(|&b| u32::from(b))
            .sum()
    }
}

fn within(v: &Vector3<f64>, limit: f64) -> bool {
    v.iter().all(|x| x.is_finite() && x.abs() <= limit)
}

/// The sensors with every implausible field removed, and which ones were.
pub fn sanitize(s: &Sensors) -> (Sensors, Rejected) {
    let mut rej = Rejected::default();
    let imu = s.imu.and_then(|imu| {
        if !(within(&imu.gyro_rad_s, MAX_GYRO_RAD_S) && within(&imu.accel_m_s2, MAX_ACCEL_M_S2)) {
            rej.imu = true;
            return None;
        }
        let mag = imu.mag.filter(|m| {
            let ok = within(m, MAX_MAG);
            rej.mag |= !ok;
            ok
        });
        Some(ImuSample { mag, ..imu })
    });
    let lidar_range_m = s.lidar_range_m.filter(|r| {
        let ok = r.is_finite() && (0.0..=MAX_LIDAR_M).contains(r);
        rej.lidar = !ok;
        ok
    });
    let position = s.position.filter(|f: &PositionFix| {
        let ok = within(&f.pos_ned_m, MAX_POSITION_M) && within(&f.vel_ned_m_s, MAX_VELOCITY_M_S);
        rej.position = !ok;
        ok
    });
    (
        Sensors {
            imu,
            lidar_range_m,
            position,
            rc: s.rc,
        },
        rej,
    )
}

/// Why a setpoint was refused, or `None` if it can be flown.
pub fn position_target_problem(t: &PositionTarget) -> Option<&'static str> {
    if !(t.pos_ned_m.iter().all(|v| v.is_finite())
        && t.vel_ned_m_s.iter().all(|v| v.is_finite())
        && t.acc_ned_m_s2.iter().all(|v| v.is_finite())
        && t.yaw_rad.is_finite())
    {
        return Some("setpoint has a NaN or infinite field");
    }
    if !within(&t.pos_ned_m, MAX_POSITION_M) {
        return Some("setpoint position beyond 10 km");
    }
    if !within(&t.vel_ned_m_s, MAX_VELOCITY_M_S) {
        return Some("setpoint velocity beyond 100 m/s");
    }
    if !within(&t.acc_ned_m_s2, MAX_ACCEL_FF_M_S2) {
        return Some("setpoint acceleration beyond 100 m/s²");
    }
    None
}

/// Why an attitude setpoint was refused, or `None`.
pub fn attitude_target_problem(q_ref: &UnitQuaternion<f64>, alt_m: f64) -> Option<&'static str> {
    if !(q_ref.coords.iter().all(|v| v.is_finite()) && alt_m.is_finite()) {
        return Some("setpoint has a NaN or infinite field");
    }
    if (q_ref.coords.norm() - 1.0).abs() > 1e-6 {
        return Some("setpoint quaternion is not unit length");
    }
    if alt_m.abs() > MAX_POSITION_M {
        return Some("setpoint altitude beyond 10 km");
    }
    None
}

pub fn finite3(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::RcInput;

    fn good() -> Sensors {
        Sensors {
            imu: Some(ImuSample {
                gyro_rad_s: Vector3::new(0.1, -0.2, 0.3),
                accel_m_s2: Vector3::new(0.0, 0.0, -9.81),
                mag: Some(Vector3::new(0.5, 0.0, 0.866)),
            }),
            lidar_range_m: Some(1.2),
            position: Some(PositionFix::default()),
            rc: Some(RcInput::five([1500; 5])),
        }
    }

    #[test]
    fn good_sensors_pass_unchanged() {
        assert_eq!(sanitize(&good()), (good(), Rejected::default()));
    }

    #[test]
    fn each_bad_field_is_dropped_alone() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e30] {
            let mut s = good();
            s.imu.as_mut().unwrap().gyro_rad_s.y = bad;
            let (out, rej) = sanitize(&s);
            assert!(out.imu.is_none() && rej.imu && rej.count() == 1, "{bad}");
            assert_eq!(out.lidar_range_m, Some(1.2));

            let mut s = good();
            s.imu.as_mut().unwrap().mag.as_mut().unwrap().z = bad;
            let (out, rej) = sanitize(&s);
            assert!(out.imu.unwrap().mag.is_none() && rej.mag && rej.count() == 1);
            assert_eq!(out.imu.unwrap().gyro_rad_s, good().imu.unwrap().gyro_rad_s);

            let mut s = good();
            s.lidar_range_m = Some(bad);
            let (out, rej) = sanitize(&s);
            assert!(out.lidar_range_m.is_none() && rej.lidar && rej.count() == 1);

            let mut s = good();
            s.position.as_mut().unwrap().vel_ned_m_s.x = bad;
            let (out, rej) = sanitize(&s);
            assert!(out.position.is_none() && rej.position && rej.count() == 1);
        }
        // The full-scale readings themselves are kept.
        let mut s = good();
        s.imu.as_mut().unwrap().gyro_rad_s.x = -34.9;
        s.imu.as_mut().unwrap().accel_m_s2.z = 156.9;
        assert_eq!(sanitize(&s).1, Rejected::default());
    }

    #[test]
    fn setpoints_are_checked_field_by_field() {
        let ok = PositionTarget::hold(Vector3::new(1.0, 2.0, -3.0), 0.5);
        assert_eq!(position_target_problem(&ok), None);
        let mut t = ok;
        t.yaw_rad = f64::NAN;
        assert!(position_target_problem(&t).unwrap().contains("NaN"));
        let mut t = ok;
        t.pos_ned_m.x = 2e4;
        assert!(position_target_problem(&t).unwrap().contains("10 km"));
        let mut t = ok;
        t.acc_ned_m_s2.z = f64::INFINITY;
        assert!(position_target_problem(&t).is_some());
        let q = UnitQuaternion::identity();
        assert_eq!(attitude_target_problem(&q, 1.0), None);
        assert!(attitude_target_problem(&q, f64::NAN).is_some());
        let nan_q =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        assert!(attitude_target_problem(&nan_q, 1.0).is_some());
    }
}
