//! The simulator's side of PX4's HIL protocol: one step's sensor samples as messages.

use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;

/// Appends one frame to `buf`: a step's frames go out in one write.
pub fn encode_msg(msg: &MavMessage, seq: &mut u8, buf: &mut Vec<u8>) -> std::io::Result<()> {
    let header = MavHeader {
        system_id: 1,
        component_id: 51,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    mavlink::write_v2_msg(buf, header, msg)
        .map(|_| ())
        .map_err(|e| std::io::Error::other(e.to_string()))
}

/// The HIL messages for one step's sensor samples.
pub fn hil_messages(
    s: &autopilot::Sensors,
    time_usec: u64,
    home: &link_protocol::GeoOrigin,
    out: &mut Vec<MavMessage>,
) {
    if let Some(rc) = s.rc {
        out.push(rc_inputs(&rc, time_usec));
    }
    if let Some(r) = s.lidar_range_m {
        out.push(distance_sensor(r, time_usec));
    }
    if let Some(fix) = s.position {
        out.push(hil_gps(&fix, time_usec, home));
    }
    out.push(hil_sensor(s.imu.as_ref(), time_usec));
}

/// The receiver's first eight channels, µs.
fn rc_inputs(rc: &autopilot::RcInput, time_usec: u64) -> MavMessage {
    let c = rc.channels_us;
    MavMessage::HIL_RC_INPUTS_RAW(HIL_RC_INPUTS_RAW_DATA {
        time_usec,
        chan1_raw: c[0],
        chan2_raw: c[1],
        chan3_raw: c[2],
        chan4_raw: c[3],
        chan5_raw: c[4],
        chan6_raw: c[5],
        chan7_raw: c[6],
        chan8_raw: c[7],
        rssi: 255,
        ..HIL_RC_INPUTS_RAW_DATA::DEFAULT
    })
}

/// The downward LIDAR's range, cm.
fn distance_sensor(range_m: f64, time_usec: u64) -> MavMessage {
    MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
        time_boot_ms: (time_usec / 1000) as u32,
        min_distance: 0,
        max_distance: 4000,
        current_distance: (range_m * 100.0).round().clamp(0.0, 65535.0) as u16,
        mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        covariance: 255,
        ..DISTANCE_SENSOR_DATA::DEFAULT
    })
}

/// A 3D fix: the NED position as latitude, longitude and altitude from `home`, with the
/// receiver's quality: eph/epv in cm (PX4 reads them so), fix type and satellites; a fix
/// without one says "unknown" (UINT16_MAX), not a made-up accuracy.
fn hil_gps(
    fix: &autopilot::PositionFix,
    time_usec: u64,
    home: &link_protocol::GeoOrigin,
) -> MavMessage {
    let (lat, lon, rel) = home.to_global(&fix.pos_ned_m);
    let v: Vector3<f64> = fix.vel_ned_m_s * 100.0;
    // At least 1 cm: 0 would read as a perfect fix.
    let cm = |m: f64| (m * 100.0).round().clamp(1.0, 65534.0) as u16;
    MavMessage::HIL_GPS(HIL_GPS_DATA {
        time_usec,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((home.alt_m + rel) * 1000.0).round() as i32,
        eph: fix.quality.map_or(u16::MAX, |q| cm(q.eph_m)),
        epv: fix.quality.map_or(u16::MAX, |q| cm(q.epv_m)),
        vel: (v.xy().norm()).round() as u16,
        vn: v.x.round() as i16,
        ve: v.y.round() as i16,
        vd: v.z.round() as i16,
        cog: u16::MAX,
        fix_type: fix.quality.map_or(3, |q| q.fix_type),
        satellites_visible: fix.quality.map_or(12, |q| q.satellites),
        ..HIL_GPS_DATA::DEFAULT
    })
}

/// The IMU sample (gyro, accelerometer and, when due, magnetometer), flagged as updated;
/// sent every step, empty without one.
fn hil_sensor(imu: Option<&autopilot::ImuSample>, time_usec: u64) -> MavMessage {
    use HilSensorUpdatedFlags as F;
    let mut data = HIL_SENSOR_DATA {
        time_usec,
        ..HIL_SENSOR_DATA::DEFAULT
    };
    let mut fields = F::empty();
    if let Some(imu) = imu {
        data.xacc = imu.accel_m_s2.x as f32;
        data.yacc = imu.accel_m_s2.y as f32;
        data.zacc = imu.accel_m_s2.z as f32;
        data.xgyro = imu.gyro_rad_s.x as f32;
        data.ygyro = imu.gyro_rad_s.y as f32;
        data.zgyro = imu.gyro_rad_s.z as f32;
        fields |= F::HIL_SENSOR_UPDATED_XACC
            | F::HIL_SENSOR_UPDATED_YACC
            | F::HIL_SENSOR_UPDATED_ZACC
            | F::HIL_SENSOR_UPDATED_XGYRO
            | F::HIL_SENSOR_UPDATED_YGYRO
            | F::HIL_SENSOR_UPDATED_ZGYRO;
        if let Some(m) = imu.mag {
            data.xmag = m.x as f32;
            data.ymag = m.y as f32;
            data.zmag = m.z as f32;
            fields |= F::HIL_SENSOR_UPDATED_XMAG
                | F::HIL_SENSOR_UPDATED_YMAG
                | F::HIL_SENSOR_UPDATED_ZMAG;
        }
    }
    data.fields_updated = fields;
    MavMessage::HIL_SENSOR(data)
}
