//! Horizontal position sources over MAVLink, as a companion computer sends them to PX4:
//! VISION_POSITION_ESTIMATE, ODOMETRY and ATT_POS_MOCAP (vision / motion capture) and
//! OPTICAL_FLOW_RAD; their STATUSTEXT; and their SYS_STATUS bits. Samples go to the
//! flight core's fixed slots and are fused at the next step, stamped with their arrival
//! on the vehicle clock (the estimator subtracts each source's delay parameter).

use crate::estimator::sources::{FlowSample, VisionSample};
use crate::flight::{Event, FlightCore};
use mavlink::dialects::common::*;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Variances from a MAVLink 21-element upper-triangle 6×6 covariance (x, y, z, roll,
/// pitch, yaw): the larger of x and y, and yaw; `None` when the first element is NaN.
fn pose_variances(c: &[f32; 21]) -> (Option<f64>, Option<f64>) {
    if c[0].is_nan() {
        return (None, None);
    }
    (
        Some((c[0] as f64).max(c[6] as f64)),
        Some(c[20] as f64).filter(|v| v.is_finite()),
    )
}

fn quat(q: &[f32; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
    (q.coords.iter().all(|v| v.is_finite()) && q.norm() > 0.5)
        .then(|| UnitQuaternion::from_quaternion(q))
}

/// The vision sample a message carries, if it is one of the three.
pub fn vision_sample(msg: &MavMessage) -> Option<VisionSample> {
    Some(match msg {
        MavMessage::VISION_POSITION_ESTIMATE(v) => {
            let (pos_var, yaw_var) = pose_variances(&v.covariance);
            VisionSample {
                pos_m: Vector3::new(v.x as f64, v.y as f64, v.z as f64),
                vel_m_s: None,
                yaw_rad: Some(v.yaw as f64).filter(|y| y.is_finite()),
                pos_var_m2: pos_var,
                vel_var_m2_s2: None,
                yaw_var_rad2: yaw_var,
                quality: None,
            }
        }
        MavMessage::ATT_POS_MOCAP(m) => {
            let (pos_var, yaw_var) = pose_variances(&m.covariance);
            VisionSample {
                pos_m: Vector3::new(m.x as f64, m.y as f64, m.z as f64),
                vel_m_s: None,
                yaw_rad: quat(&m.q).map(|q| q.euler_angles().2),
                pos_var_m2: pos_var,
                vel_var_m2_s2: None,
                yaw_var_rad2: yaw_var,
                quality: None,
            }
        }
        MavMessage::ODOMETRY(o) => {
            let q = quat(&o.q);
            let (pos_var, yaw_var) = pose_variances(&o.pose_covariance);
            let (vel_var, _) = pose_variances(&o.velocity_covariance);
            let v = Vector3::new(o.vx as f64, o.vy as f64, o.vz as f64);
            // Velocity in the body frame (PX4's usual) is turned into the vision frame.
            let vel = match o.child_frame_id {
                MavFrame::MAV_FRAME_BODY_FRD => q.map(|q| q * v),
                MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD => Some(v),
                _ => None,
            };
            VisionSample {
                pos_m: Vector3::new(o.x as f64, o.y as f64, o.z as f64),
                vel_m_s: vel,
                yaw_rad: q.map(|q| q.euler_angles().2),
                pos_var_m2: pos_var,
                vel_var_m2_s2: vel_var,
                yaw_var_rad2: yaw_var,
                quality: Some(o.quality),
            }
        }
        _ => return None,
    })
}

/// OPTICAL_FLOW_RAD as a flow sample.
pub fn flow_sample(f: &OPTICAL_FLOW_RAD_DATA) -> FlowSample {
    FlowSample {
        integration_time_us: f.integration_time_us,
        integrated_x_rad: f.integrated_x as f64,
        integrated_y_rad: f.integrated_y as f64,
        integrated_xgyro_rad: f.integrated_xgyro as f64,
        integrated_ygyro_rad: f.integrated_ygyro as f64,
        quality: f.quality,
        distance_m: f.distance as f64,
    }
}

/// GPS_RAW_INT from the last fix as received (local NED of `home`) and its quality.
pub fn gps_raw_int(
    fix: &crate::types::PositionFix,
    home: link_protocol::GeoOrigin,
    now_us: u64,
) -> MavMessage {
    let (lat, lon, rel) = home.to_global(&fix.pos_ned_m);
    let cm = |m: f64| {
        if m.is_finite() {
            (m * 100.0).round().clamp(0.0, 65534.0) as u16
        } else {
            u16::MAX
        }
    };
    let (fix_type, sats, eph, epv) = match fix.quality {
        Some(q) => (q.fix_type, q.satellites, cm(q.eph_m), cm(q.epv_m)),
        None => (3, u8::MAX, u16::MAX, u16::MAX),
    };
    let fix_type = match fix_type {
        0 => GpsFixType::GPS_FIX_TYPE_NO_GPS,
        1 => GpsFixType::GPS_FIX_TYPE_NO_FIX,
        2 => GpsFixType::GPS_FIX_TYPE_2D_FIX,
        3 => GpsFixType::GPS_FIX_TYPE_3D_FIX,
        4 => GpsFixType::GPS_FIX_TYPE_DGPS,
        5 => GpsFixType::GPS_FIX_TYPE_RTK_FLOAT,
        _ => GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
    };
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: now_us,
        lat: (lat * 1e7) as i32,
        lon: (lon * 1e7) as i32,
        alt: ((home.alt_m + rel) * 1000.0) as i32,
        eph,
        epv,
        vel: (fix.vel_ned_m_s.xy().norm() * 100.0) as u16,
        cog: u16::MAX,
        fix_type,
        satellites_visible: sats,
        ..GPS_RAW_INT_DATA::DEFAULT
    })
}

/// Hands a position-source message to the core; false for any other message.
pub fn handle(core: &mut FlightCore, msg: &MavMessage, now_us: u64) -> bool {
    if let Some(v) = vision_sample(msg) {
        core.vision_sample(v, now_us);
        return true;
    }
    if let MavMessage::OPTICAL_FLOW_RAD(f) = msg {
        core.flow_sample(flow_sample(f), now_us);
        return true;
    }
    false
}

/// STATUSTEXT for the position-loss events; `None` for the others.
pub fn event_text(e: &Event) -> Option<(MavSeverity, String)> {
    use MavSeverity::*;
    Some(match *e {
        Event::PositionLost(why) => (
            MAV_SEVERITY_CRITICAL,
            format!("Failsafe: no position source: {why}, holding level and height"),
        ),
        Event::PositionLossLanding => (
            MAV_SEVERITY_CRITICAL,
            "Failsafe: no position source for COM_POS_LAND_T, landing".to_string(),
        ),
        Event::PositionRegained => (MAV_SEVERITY_INFO, "Position source regained".to_string()),
        _ => return None,
    })
}

/// SYS_STATUS bits of the horizontal sources: (present, enabled, healthy). Present once
/// a sample was seen; enabled by EKF2_*_CTRL; healthy while fused within COM_POS_FS_DELAY.
pub fn sensor_bits(core: &FlightCore, now_us: u64) -> [MavSysStatusSensor; 3] {
    use MavSysStatusSensor as S;
    let st = core.position_sources();
    let c = core.position_source_config();
    let timeout = core.params().get(params::Param::COM_POS_FS_DELAY);
    let mut bits = [S::empty(); 3];
    for (status, enabled, bit) in [
        (
            &st.vision,
            c.vision_enabled(),
            S::MAV_SYS_STATUS_SENSOR_VISION_POSITION,
        ),
        (&st.gps, c.gps_enabled(), S::MAV_SYS_STATUS_SENSOR_GPS),
        (
            &st.flow,
            c.of_enabled,
            S::MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW,
        ),
    ] {
        if status.last_sample_us.is_some() {
            bits[0] |= bit;
        }
        if enabled {
            bits[1] |= bit;
        }
        if enabled && status.healthy(now_us, timeout) {
            bits[2] |= bit;
        }
    }
    bits
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vision_messages_become_samples() {
        let mut cov = [0.0f32; 21];
        cov[0] = 0.0004;
        cov[6] = 0.0009;
        cov[20] = 0.01;
        let v = vision_sample(&MavMessage::VISION_POSITION_ESTIMATE(
            VISION_POSITION_ESTIMATE_DATA {
                usec: 5,
                x: 1.0,
                y: -2.0,
                z: -0.5,
                yaw: 0.3,
                covariance: cov,
                ..VISION_POSITION_ESTIMATE_DATA::DEFAULT
            },
        ))
        .unwrap();
        assert_eq!(v.pos_m, Vector3::new(1.0, -2.0, -0.5));
        assert!((v.yaw_rad.unwrap() - 0.3).abs() < 1e-6);
        assert!((v.pos_var_m2.unwrap() - 0.0009).abs() < 1e-9);
        // A NaN first element means no covariance.
        let mut nan = [0.0f32; 21];
        nan[0] = f32::NAN;
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0);
        let m = vision_sample(&MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            x: 3.0,
            covariance: nan,
            ..ATT_POS_MOCAP_DATA::DEFAULT
        }))
        .unwrap();
        assert_eq!(m.pos_var_m2, None);
        assert!((m.yaw_rad.unwrap() - 1.0).abs() < 1e-6);
        // ODOMETRY's body-frame velocity turns into the vision frame: heading 90°, forward
        // 1 m/s is +y.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let o = vision_sample(&MavMessage::ODOMETRY(ODOMETRY_DATA {
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: 1.0,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            pose_covariance: nan,
            velocity_covariance: nan,
            quality: 80,
            ..ODOMETRY_DATA::DEFAULT
        }))
        .unwrap();
        let v = o.vel_m_s.unwrap();
        assert!((v - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-6, "{v}");
        assert_eq!(o.quality, Some(80));
    }
}
