//! ODOMETRY (331) and ALTITUDE (141) from the core's estimate, as PX4 streams them: both
//! on SET_MESSAGE_INTERVAL and REQUEST_MESSAGE (telemetry.rs holds their streams).

use super::Services;
use crate::flight::FlightCore;
use mavlink::dialects::common::*;
use mavlink::MessageData;

impl Services {
    /// ODOMETRY or ALTITUDE; `None` for any other id.
    pub(super) fn odometry_message(
        &self,
        core: &FlightCore,
        id: u32,
        now_us: u64,
    ) -> Option<MavMessage> {
        match id {
            ODOMETRY_DATA::ID => Some(odometry(core, now_us)),
            ALTITUDE_DATA::ID => Some(self.altitude(core, now_us)),
            _ => None,
        }
    }

    /// Heights up, m: local and monotonic from the estimate, AMSL and relative once the
    /// origin and home are known, terrain and bottom clearance from the LIDAR; NaN unknown.
    fn altitude(&self, core: &FlightCore, now_us: u64) -> MavMessage {
        let t = core.telemetry();
        let up_m = -t.pos_ned_m.z;
        // The LIDAR measures along the body z axis: its vertical share is the clearance.
        let tilt_cos = (t.attitude * nalgebra::Vector3::z()).z;
        let clearance = self.lidar_range_m.map_or(f64::NAN, |r| r * tilt_cos);
        let amsl = self.home.map_or(f64::NAN, |h| h.alt_m + up_m);
        MavMessage::ALTITUDE(ALTITUDE_DATA {
            time_usec: now_us,
            altitude_monotonic: up_m as f32,
            altitude_amsl: amsl as f32,
            altitude_local: up_m as f32,
            altitude_relative: (core.home_ned_m().z - t.pos_ned_m.z) as f32,
            altitude_terrain: clearance as f32,
            bottom_clearance: clearance as f32,
        })
    }
}

/// Pose in the local NED frame, velocity and rates in the body frame (FRD); covariances
/// unknown (NaN in the first element, as the message allows).
fn odometry(core: &FlightCore, now_us: u64) -> MavMessage {
    let t = core.telemetry();
    let q = t.attitude.into_inner();
    let vel_body = t.attitude.inverse() * t.vel_ned_m_s;
    let mut unknown = [0.0f32; 21];
    unknown[0] = f32::NAN;
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: now_us,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        x: t.pos_ned_m.x as f32,
        y: t.pos_ned_m.y as f32,
        z: t.pos_ned_m.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: vel_body.x as f32,
        vy: vel_body.y as f32,
        vz: vel_body.z as f32,
        rollspeed: t.rate_rad_s.x as f32,
        pitchspeed: t.rate_rad_s.y as f32,
        yawspeed: t.rate_rad_s.z as f32,
        pose_covariance: unknown,
        velocity_covariance: unknown,
        reset_counter: 0,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
        // 0: quality unknown.
        quality: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::core;
    use link_protocol::GeoOrigin;

    #[test]
    fn odometry_is_ned_with_body_velocity_and_unknown_covariances() {
        let (s, c) = (Services::new(), core());
        let Some(MavMessage::ODOMETRY(o)) = s.odometry_message(&c, ODOMETRY_DATA::ID, 5) else {
            panic!("no ODOMETRY");
        };
        assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        assert!(o.pose_covariance[0].is_nan() && o.velocity_covariance[0].is_nan());
        let n = o.q.iter().map(|v| v * v).sum::<f32>();
        assert!((n - 1.0).abs() < 1e-5, "{:?}", o.q);
        assert_eq!(o.time_usec, 5);
    }

    #[test]
    fn altitude_is_nan_where_unknown_and_uses_the_origin_once_known() {
        let (mut s, c) = (Services::new(), core());
        let alt = |s: &Services| match s.odometry_message(&c, ALTITUDE_DATA::ID, 0) {
            Some(MavMessage::ALTITUDE(a)) => a,
            m => panic!("{m:?}"),
        };
        let a = alt(&s);
        assert!(a.altitude_amsl.is_nan() && a.bottom_clearance.is_nan());
        assert!(a.altitude_local.abs() < 1e-6 && a.altitude_relative.abs() < 1e-6);
        s.set_home(GeoOrigin {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 488.0,
        });
        s.lidar_range_m = Some(0.12);
        let a = alt(&s);
        assert!((a.altitude_amsl - 488.0).abs() < 1e-3, "{a:?}");
        assert!((a.bottom_clearance - 0.12).abs() < 1e-3, "{a:?}");
        assert!(s.odometry_message(&c, HEARTBEAT_DATA::ID, 0).is_none());
    }
}
