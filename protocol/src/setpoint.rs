//! Offboard setpoints as they arrive (SET_POSITION_TARGET_LOCAL_NED, _GLOBAL_INT and
//! SET_ATTITUDE_TARGET), their type masks decoded as PX4 reads them, into the local NED
//! frame through [`crate::frame`]'s one conversion.
//!
//! Per axis, an ignored field is NaN, as PX4's `trajectory_setpoint` has it: position
//! only, velocity only, position with velocity (and acceleration feed-forward), velocity
//! with a height (position z only), and yaw or yaw rate. What this vehicle cannot fly is
//! refused by name: an axis with only an acceleration, a force (FORCE_SET), an attitude
//! target with neither an attitude nor a body rate, or without a thrust.
//!
//! Velocities and accelerations in the body frames (BODY_NED, as MAVSDK's
//! `set_velocity_body` sends it, BODY_FRD and BODY_OFFSET_NED) are turned by the heading,
//! as PX4 does; in the local frames they are NED. A yaw in BODY_FRD / BODY_OFFSET_NED is
//! from the vehicle's heading; in the other frames it is from north.

use crate::frame::{self, FrameError, FrameKind, Reference};
use mavlink::dialects::common::{
    AttitudeTargetTypemask as A, MavFrame, PositionTargetTypemask as P, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_GLOBAL_INT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A position / velocity / acceleration target in local NED; NaN components are not given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetSetpoint {
    /// m, NED.
    pub pos_ned_m: Vector3<f64>,
    /// m/s, NED.
    pub vel_ned_m_s: Vector3<f64>,
    /// m/s², NED: a feed-forward beside a position or velocity on the same axis.
    pub acc_ned_m_s2: Vector3<f64>,
    /// Heading, rad from north; `None` when ignored.
    pub yaw_rad: Option<f64>,
    /// Heading rate, rad/s; `None` when ignored.
    pub yaw_rate_rad_s: Option<f64>,
}

impl TargetSetpoint {
    /// Whether flying it needs a horizontal position estimate (a horizontal position,
    /// velocity or acceleration, which is flown from the estimated velocity: a height alone
    /// flies on the range finder).
    pub fn needs_position(&self) -> bool {
        (0..2).any(|i| {
            !self.pos_ned_m[i].is_nan()
                || !self.vel_ned_m_s[i].is_nan()
                || !self.acc_ned_m_s2[i].is_nan()
        })
    }
}

/// SET_ATTITUDE_TARGET as flown: attitude and collective thrust.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeSetpoint {
    /// Body to NED.
    pub q: UnitQuaternion<f64>,
    /// Collective thrust, 0..1 of the rotors' full thrust.
    pub thrust: f64,
    /// Body yaw rate feed-forward, rad/s (0 when ignored).
    pub yaw_rate_rad_s: f64,
}

/// SET_ATTITUDE_TARGET with ATTITUDE_IGNORE (MAVSDK's `set_attitude_rate`): body rates
/// and collective thrust; a rate whose IGNORE bit is set is 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateSetpoint {
    /// Body roll, pitch and yaw rates, rad/s (FRD).
    pub rate_rad_s: Vector3<f64>,
    /// Collective thrust, 0..1 of the rotors' full thrust.
    pub thrust: f64,
}

/// What a SET_ATTITUDE_TARGET asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AttitudeTarget {
    Attitude(AttitudeSetpoint),
    Rates(RateSetpoint),
}

/// Why a setpoint cannot be flown; the text names what was sent.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum SetpointError {
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("force setpoints (FORCE_SET) are not supported")]
    Force,
    #[error("the type mask ignores every position, velocity, acceleration and yaw field")]
    Empty,
    #[error("a field is infinite")]
    NotFinite,
    #[error("the type mask ignores the attitude and every body rate")]
    NoAttitudeOrRates,
    #[error("an attitude without a thrust (THROTTLE_IGNORE) is not supported")]
    NoThrust,
    #[error("the attitude quaternion is not a rotation")]
    BadQuaternion,
}

const POS: [P; 3] = [
    P::POSITION_TARGET_TYPEMASK_X_IGNORE,
    P::POSITION_TARGET_TYPEMASK_Y_IGNORE,
    P::POSITION_TARGET_TYPEMASK_Z_IGNORE,
];
const VEL: [P; 3] = [
    P::POSITION_TARGET_TYPEMASK_VX_IGNORE,
    P::POSITION_TARGET_TYPEMASK_VY_IGNORE,
    P::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
];
const ACC: [P; 3] = [
    P::POSITION_TARGET_TYPEMASK_AX_IGNORE,
    P::POSITION_TARGET_TYPEMASK_AY_IGNORE,
    P::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
];

/// `v` with the axes `bits` ignores set to NaN.
fn unmasked(mask: P, bits: &[P; 3], v: [f32; 3]) -> Vector3<f64> {
    Vector3::from_fn(|i, _| {
        if mask.contains(bits[i]) {
            f64::NAN
        } else {
            v[i] as f64
        }
    })
}

/// The fields a type mask keeps, in the sender's frame: (velocity, acceleration, yaw,
/// yaw rate); refuses what cannot be flown. Positions are decoded by `frame`.
#[allow(clippy::type_complexity)]
fn decode(
    mask: P,
    vel: [f32; 3],
    acc: [f32; 3],
    yaw: f32,
    yaw_rate: f32,
) -> Result<(Vector3<f64>, Vector3<f64>, Option<f64>, Option<f64>), SetpointError> {
    if mask.contains(P::POSITION_TARGET_TYPEMASK_FORCE_SET) {
        return Err(SetpointError::Force);
    }
    let vel = unmasked(mask, &VEL, vel);
    let acc = unmasked(mask, &ACC, acc);
    let yaw = (!mask.contains(P::POSITION_TARGET_TYPEMASK_YAW_IGNORE)).then_some(yaw as f64);
    let yaw_rate =
        (!mask.contains(P::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)).then_some(yaw_rate as f64);
    let all_pos = POS.iter().fold(P::empty(), |a, b| a | *b);
    let all_vel = VEL.iter().fold(P::empty(), |a, b| a | *b);
    let all_acc = ACC.iter().fold(P::empty(), |a, b| a | *b);
    if mask.contains(all_pos | all_vel | all_acc) && yaw.is_none() && yaw_rate.is_none() {
        return Err(SetpointError::Empty);
    }
    Ok((vel, acc, yaw, yaw_rate))
}

/// Finite where given (NaN is "not given"; an infinity is refused).
fn check(t: TargetSetpoint) -> Result<TargetSetpoint, SetpointError> {
    let vectors = [t.pos_ned_m, t.vel_ned_m_s, t.acc_ned_m_s2];
    let numbers = vectors.iter().flat_map(|v| v.iter().copied());
    let scalars = [t.yaw_rad, t.yaw_rate_rad_s].into_iter().flatten();
    if numbers.chain(scalars).any(f64::is_infinite) {
        return Err(SetpointError::NotFinite);
    }
    Ok(t)
}

/// The yaw in `frame` from north: from the vehicle's heading in the body-offset frames.
fn yaw_from_north(frame: MavFrame, yaw: Option<f64>, r: &Reference) -> Option<f64> {
    let relative = FrameKind::of(frame) == Ok(FrameKind::BodyFrd);
    yaw.map(|y| if relative { y + r.yaw_rad } else { y })
}

/// The fields both position-target messages carry, as decoded from their type mask.
struct TargetFields {
    type_mask: P,
    frame: MavFrame,
    vel: [f32; 3],
    acc: [f32; 3],
    yaw: f32,
    yaw_rate: f32,
}

/// The two messages name these fields alike; a macro, as they are two types.
macro_rules! target_fields {
    ($m:expr) => {
        TargetFields {
            type_mask: $m.type_mask,
            frame: $m.coordinate_frame,
            vel: [$m.vx, $m.vy, $m.vz],
            acc: [$m.afx, $m.afy, $m.afz],
            yaw: $m.yaw,
            yaw_rate: $m.yaw_rate,
        }
    };
}

/// A position target in local NED: the mask decoded first (its refusals win), then the
/// position `pos` gives, then velocity and acceleration turned into NED.
fn target(
    t: TargetFields,
    r: &Reference,
    pos: impl FnOnce() -> Result<Vector3<f64>, SetpointError>,
) -> Result<TargetSetpoint, SetpointError> {
    let (vel, acc, yaw, yaw_rate) = decode(t.type_mask, t.vel, t.acc, t.yaw, t.yaw_rate)?;
    check(TargetSetpoint {
        pos_ned_m: pos()?,
        vel_ned_m_s: frame::vector_to_local_ned(t.frame, vel, r)?,
        acc_ned_m_s2: frame::vector_to_local_ned(t.frame, acc, r)?,
        yaw_rad: yaw_from_north(t.frame, yaw, r),
        yaw_rate_rad_s: yaw_rate,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED in local NED.
pub fn local_target(
    m: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    r: &Reference,
) -> Result<TargetSetpoint, SetpointError> {
    let fields = target_fields!(m);
    target(fields, r, || Ok(frame::local_target_position(m, r)?))
}

/// SET_POSITION_TARGET_GLOBAL_INT in local NED (its velocities are NED).
pub fn global_target(
    m: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    r: &Reference,
) -> Result<TargetSetpoint, SetpointError> {
    let fields = target_fields!(m);
    // A velocity-only global setpoint needs no home: only positions are on the globe.
    let all_pos = POS.iter().fold(P::empty(), |a, b| a | *b);
    target(fields, r, || {
        if m.type_mask.contains(all_pos) {
            FrameKind::of(m.coordinate_frame)?;
            Ok(Vector3::repeat(f64::NAN))
        } else {
            Ok(frame::global_target_position(m, r)?)
        }
    })
}

/// SET_ATTITUDE_TARGET: an attitude and a thrust (THRUST_BODY_SET: the body thrust's
/// upward part, −z); body roll and pitch rates beside an attitude are ignored, as PX4
/// ignores them, and the body yaw rate is a feed-forward. With the attitude ignored, the
/// body rates and the thrust (a rate setpoint, as PX4's offboard rate control).
pub fn attitude_target(m: &SET_ATTITUDE_TARGET_DATA) -> Result<AttitudeTarget, SetpointError> {
    let thrust = if m
        .type_mask
        .contains(A::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET)
    {
        -m.thrust_body[2] as f64
    } else if m
        .type_mask
        .contains(A::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    {
        return Err(SetpointError::NoThrust);
    } else {
        m.thrust as f64
    };
    let rate = |bit: A, v: f32| {
        if m.type_mask.contains(bit) {
            0.0
        } else {
            v as f64
        }
    };
    let yaw_rate = rate(
        A::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        m.body_yaw_rate,
    );
    if !thrust.is_finite() || !yaw_rate.is_finite() {
        return Err(SetpointError::NotFinite);
    }
    if m.type_mask
        .contains(A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    {
        let ignored = A::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | A::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | A::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
        if m.type_mask.contains(ignored) {
            return Err(SetpointError::NoAttitudeOrRates);
        }
        let rate_rad_s = Vector3::new(
            rate(
                A::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                m.body_roll_rate,
            ),
            rate(
                A::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                m.body_pitch_rate,
            ),
            yaw_rate,
        );
        if !rate_rad_s.iter().all(|v| v.is_finite()) {
            return Err(SetpointError::NotFinite);
        }
        return Ok(AttitudeTarget::Rates(RateSetpoint {
            rate_rad_s,
            thrust: thrust.clamp(0.0, 1.0),
        }));
    }
    let [w, x, y, z] = m.q.map(|v| v as f64);
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > 0.1 {
        return Err(SetpointError::BadQuaternion);
    }
    Ok(AttitudeTarget::Attitude(AttitudeSetpoint {
        q: UnitQuaternion::from_quaternion(q),
        thrust: thrust.clamp(0.0, 1.0),
        yaw_rate_rad_s: yaw_rate,
    }))
}

#[cfg(test)]
#[allow(deprecated)]
mod tests {
    use super::*;
    use crate::frame::tests::{hovering, HOME};
    use MavFrame::*;

    fn local(frame: MavFrame, bits: u16) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            coordinate_frame: frame,
            type_mask: P::from_bits_truncate(bits),
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 0.5,
            vy: -0.5,
            vz: 0.25,
            afx: 0.1,
            afy: 0.2,
            afz: 0.3,
            yaw: 0.7,
            yaw_rate: 0.2,
            target_system: 1,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        }
    }

    fn given(v: &Vector3<f64>) -> [bool; 3] {
        [!v.x.is_nan(), !v.y.is_nan(), !v.z.is_nan()]
    }

    /// Every one of the 2^12 type masks: a field is given exactly when its ignore bit is
    /// clear, and a mask is refused exactly for a force or nothing to fly.
    #[test]
    fn every_type_mask_decodes_to_the_fields_it_keeps_or_is_refused_by_name() {
        let r = hovering();
        let mut accepted = 0;
        for bits in 0u16..4096 {
            let mask = P::from_bits_truncate(bits);
            let got = local_target(&local(MAV_FRAME_LOCAL_NED, bits), &r);
            let ign = |b: P| mask.contains(b);
            let empty = POS.iter().chain(&VEL).chain(&ACC).all(|b| ign(*b))
                && ign(P::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
                && ign(P::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
            let want_err = if ign(P::POSITION_TARGET_TYPEMASK_FORCE_SET) {
                Some(SetpointError::Force)
            } else if empty {
                Some(SetpointError::Empty)
            } else {
                None
            };
            match (got, want_err) {
                (Err(e), Some(w)) => assert_eq!(e, w, "mask {bits:#06x}"),
                (Ok(t), None) => {
                    accepted += 1;
                    assert_eq!(given(&t.pos_ned_m), POS.map(|b| !ign(b)), "{bits:#x}");
                    assert_eq!(given(&t.vel_ned_m_s), VEL.map(|b| !ign(b)), "{bits:#x}");
                    assert_eq!(given(&t.acc_ned_m_s2), ACC.map(|b| !ign(b)), "{bits:#x}");
                    let yaw = !ign(P::POSITION_TARGET_TYPEMASK_YAW_IGNORE);
                    let rate = !ign(P::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
                    assert_eq!(t.yaw_rad, yaw.then_some(0.7f32 as f64), "{bits:#x}");
                    assert_eq!(t.yaw_rate_rad_s, rate.then_some(0.2f32 as f64));
                    for i in 0..3 {
                        if given(&t.pos_ned_m)[i] {
                            assert_eq!(t.pos_ned_m[i], [1.0, 2.0, -3.0][i]);
                        }
                    }
                }
                (got, want) => panic!("mask {bits:#06x}: got {got:?}, wanted {want:?}"),
            }
        }
        // 4096 masks; half set FORCE_SET. Of the 2048 others only the empty one is refused
        // (every position, velocity and acceleration bit set, yaw and rate off): 8 ignore
        // combinations per axis, three axes, four yaw / rate combinations, less that one.
        assert_eq!(accepted, 8 * 8 * 8 * 4 - 1);
    }

    #[test]
    fn the_masks_mavsdk_sends_decode_as_meant() {
        let r = hovering();
        // set_position_ned: position and yaw.
        let t = local_target(&local(MAV_FRAME_LOCAL_NED, 0x09F8), &r).unwrap();
        assert_eq!(t.pos_ned_m, Vector3::new(1.0, 2.0, -3.0));
        assert!(t.vel_ned_m_s.iter().all(|v| v.is_nan()));
        assert_eq!((t.yaw_rad.is_some(), t.yaw_rate_rad_s), (true, None));
        assert!(t.needs_position());
        // set_velocity_ned: velocity and yaw.
        let t = local_target(&local(MAV_FRAME_LOCAL_NED, 0x09C7), &r).unwrap();
        assert!(t.pos_ned_m.iter().all(|v| v.is_nan()));
        assert_eq!(t.vel_ned_m_s, Vector3::new(0.5, -0.5, 0.25));
        // Velocity with a height: position z only.
        let t = local_target(&local(MAV_FRAME_LOCAL_NED, 0b1101_1110_0011), &r).unwrap();
        assert_eq!(given(&t.pos_ned_m), [false, false, true]);
        assert_eq!(given(&t.vel_ned_m_s), [true, true, false]);
        // A height alone needs no horizontal position.
        let t = local_target(&local(MAV_FRAME_LOCAL_NED, 0b1101_1111_1011), &r).unwrap();
        assert!(!t.needs_position());
        // set_acceleration_ned: acceleration only, flown from the velocity estimate.
        let t = local_target(&local(MAV_FRAME_LOCAL_NED, 0b1100_0011_1111), &r).unwrap();
        assert_eq!(given(&t.pos_ned_m), [false; 3]);
        assert_eq!(given(&t.vel_ned_m_s), [false; 3]);
        assert_eq!(
            t.acc_ned_m_s2,
            Vector3::new(0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64)
        );
        assert!(t.needs_position());
        // A force is still refused by name.
        let e = local_target(&local(MAV_FRAME_LOCAL_NED, 0b1110_0011_1111), &r).unwrap_err();
        assert_eq!(
            e.to_string(),
            "force setpoints (FORCE_SET) are not supported"
        );
    }

    #[test]
    fn velocities_turn_with_the_heading_in_the_body_frames_only() {
        let r = hovering(); // heading east: forward is east, right is south
        let vel_only = 0b1101_1100_0111;
        for (frame, want) in [
            (MAV_FRAME_LOCAL_NED, Vector3::new(0.5, -0.5, 0.25)),
            (MAV_FRAME_LOCAL_OFFSET_NED, Vector3::new(0.5, -0.5, 0.25)),
            (MAV_FRAME_BODY_NED, Vector3::new(0.5, 0.5, 0.25)),
            (MAV_FRAME_BODY_FRD, Vector3::new(0.5, 0.5, 0.25)),
            (MAV_FRAME_BODY_OFFSET_NED, Vector3::new(0.5, 0.5, 0.25)),
        ] {
            let t = local_target(&local(frame, vel_only), &r).unwrap();
            assert!(
                (t.vel_ned_m_s - want).norm() < 1e-6,
                "{frame:?}: {}",
                t.vel_ned_m_s
            );
        }
        // Positions: BODY_NED is LOCAL_NED's (common.xml), BODY_FRD from the vehicle.
        let pos_only = 0b1101_1111_1000;
        let t = local_target(&local(MAV_FRAME_BODY_NED, pos_only), &r).unwrap();
        assert_eq!(t.pos_ned_m, Vector3::new(1.0, 2.0, -3.0));
        let t = local_target(&local(MAV_FRAME_LOCAL_OFFSET_NED, pos_only), &r).unwrap();
        assert!((t.pos_ned_m - Vector3::new(5.0, 1.0, -5.0)).norm() < 1e-9);
        let t = local_target(&local(MAV_FRAME_BODY_FRD, pos_only), &r).unwrap();
        assert!((t.pos_ned_m - Vector3::new(2.0, 0.0, -5.0)).norm() < 1e-9);
        // A body frame's yaw is from the heading; a local frame's from north.
        let pos_yaw = 0b1001_1111_1000;
        let t = local_target(&local(MAV_FRAME_BODY_FRD, pos_yaw), &r).unwrap();
        assert!((t.yaw_rad.unwrap() - (0.7f32 as f64 + r.yaw_rad)).abs() < 1e-9);
        let t = local_target(&local(MAV_FRAME_BODY_NED, pos_yaw), &r).unwrap();
        assert_eq!(t.yaw_rad, Some(0.7f32 as f64));
        // A global frame is not one of this message's.
        let e = local_target(&local(MAV_FRAME_GLOBAL_INT, pos_only), &r).unwrap_err();
        assert_eq!(
            e.to_string(),
            "MAV_FRAME_GLOBAL_INT: not a frame of SET_POSITION_TARGET_LOCAL_NED"
        );
        let e = local_target(&local(MAV_FRAME_LOCAL_ENU, pos_only), &r).unwrap_err();
        assert_eq!(e.to_string(), "MAV_FRAME_LOCAL_ENU: frame not supported");
    }

    #[test]
    fn global_setpoints_in_both_altitude_frames_and_velocity_without_home() {
        let r = hovering();
        let (lat, lon, _) = HOME.to_global(&Vector3::new(3.0, -4.0, 0.0));
        let global = |frame, alt, bits| SET_POSITION_TARGET_GLOBAL_INT_DATA {
            coordinate_frame: frame,
            type_mask: P::from_bits_truncate(bits),
            lat_int: (lat * 1e7).round() as i32,
            lon_int: (lon * 1e7).round() as i32,
            alt,
            vx: 1.0,
            target_system: 1,
            ..SET_POSITION_TARGET_GLOBAL_INT_DATA::DEFAULT
        };
        let pos_only = 0b1101_1111_1000;
        let t = global_target(
            &global(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3.0, pos_only),
            &r,
        );
        assert!((t.unwrap().pos_ned_m - Vector3::new(3.0, -4.0, -3.0)).norm() < 0.02);
        let t = global_target(&global(MAV_FRAME_GLOBAL_INT, 491.0, pos_only), &r);
        assert!((t.unwrap().pos_ned_m - Vector3::new(3.0, -4.0, -3.0)).norm() < 0.02);
        let no_home = Reference::fixed(None);
        let e = global_target(&global(MAV_FRAME_GLOBAL_INT, 491.0, pos_only), &no_home);
        assert_eq!(
            e.unwrap_err().to_string(),
            "MAV_FRAME_GLOBAL_INT: home position not known yet"
        );
        // Velocity only: NED, and no home needed.
        let vel_only = 0b1101_1100_0111;
        let t = global_target(&global(MAV_FRAME_GLOBAL_INT, 0.0, vel_only), &no_home).unwrap();
        assert_eq!(t.vel_ned_m_s, Vector3::new(1.0, 0.0, 0.0));
        let e = global_target(&global(MAV_FRAME_LOCAL_NED, 3.0, pos_only), &r).unwrap_err();
        assert_eq!(
            e.to_string(),
            "MAV_FRAME_LOCAL_NED: not a frame of SET_POSITION_TARGET_GLOBAL_INT"
        );
    }

    #[test]
    fn attitude_targets_need_an_attitude_or_rates_and_a_thrust() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.05, 1.0);
        let c = q.into_inner();
        let m = |bits: u8| SET_ATTITUDE_TARGET_DATA {
            q: [c.w as f32, c.i as f32, c.j as f32, c.k as f32],
            thrust: 0.6,
            body_roll_rate: 0.5,
            body_pitch_rate: -0.25,
            body_yaw_rate: 0.3,
            thrust_body: [0.0, 0.0, -0.4],
            type_mask: A::from_bits_truncate(bits),
            target_system: 1,
            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
        };
        let attitude = |bits| match attitude_target(&m(bits)) {
            Ok(AttitudeTarget::Attitude(a)) => a,
            other => panic!("{bits:#b}: {other:?}"),
        };
        // MAVSDK's set_attitude: body rates ignored.
        let a = attitude(0b0000_0111);
        assert!(a.q.angle_to(&q) < 1e-6);
        assert_eq!((a.thrust, a.yaw_rate_rad_s), (0.6f32 as f64, 0.0));
        // The yaw rate as a feed-forward; the 3-D body thrust's upward part.
        let a = attitude(0b0010_0011);
        assert_eq!(a.yaw_rate_rad_s, 0.3f32 as f64);
        assert_eq!(a.thrust, 0.4f32 as f64);
        // MAVSDK's set_attitude_rate: the attitude ignored, every rate and the thrust given.
        let rates = |bits| match attitude_target(&m(bits)) {
            Ok(AttitudeTarget::Rates(r)) => r,
            other => panic!("{bits:#b}: {other:?}"),
        };
        let r = rates(0b1000_0000);
        let want = Vector3::new(0.5, -0.25f32 as f64, 0.3f32 as f64);
        assert_eq!((r.rate_rad_s, r.thrust), (want, 0.6f32 as f64));
        // An ignored rate is zero; all three ignored is nothing to fly.
        assert_eq!(rates(0b1000_0010).rate_rad_s.y, 0.0);
        assert_eq!(
            attitude_target(&m(0b1000_0111)).unwrap_err().to_string(),
            "the type mask ignores the attitude and every body rate"
        );
        assert_eq!(
            attitude_target(&m(0b1100_0000)),
            Err(SetpointError::NoThrust)
        );
        assert_eq!(
            attitude_target(&m(0b0100_0111)),
            Err(SetpointError::NoThrust)
        );
        let nan_rate = SET_ATTITUDE_TARGET_DATA {
            body_roll_rate: f32::NAN,
            ..m(0b1000_0000)
        };
        assert_eq!(attitude_target(&nan_rate), Err(SetpointError::NotFinite));
        let zero_q = SET_ATTITUDE_TARGET_DATA {
            q: [0.0; 4],
            ..m(7)
        };
        assert_eq!(attitude_target(&zero_q), Err(SetpointError::BadQuaternion));
    }
}
