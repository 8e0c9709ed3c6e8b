//! Positions as they arrive, each in its MAV_FRAME, to the vehicle's local NED frame: the one
//! conversion that COMMAND_INT (DO_REPOSITION, NAV_TAKEOFF), mission items and the offboard
//! setpoints (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT) all go through, so that an
//! altitude is never read in the wrong frame.
//!
//! The frames, as common.xml defines them:
//! - `GLOBAL` (and `_INT`): latitude, longitude, altitude above mean sea level.
//! - `GLOBAL_RELATIVE_ALT` (and `_INT`): latitude, longitude, altitude above home.
//! - `LOCAL_NED`, and `BODY_NED` ("same as LOCAL_NED when used to represent position
//!   values"): north, east, down of the local origin.
//! - `LOCAL_OFFSET_NED`: north, east, down from the vehicle.
//! - `BODY_FRD`, and `BODY_OFFSET_NED` ("the same as BODY_FRD"): forward, right, down from
//!   the vehicle, turned by its heading only (a tilted "forward" would aim into the ground).
//!
//! `GLOBAL_TERRAIN_ALT` (and `_INT`) need a terrain source, which the vehicle lacks; every
//! other frame is refused by name. Velocities and accelerations ([`vector_to_local_ned`])
//! turn with the heading in the body frames, BODY_NED included (PX4's reading of it).

use crate::geo::GeoOrigin;
use mavlink::dialects::common::{
    MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;

/// What a frame's position is measured from, and in which axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameKind {
    /// Latitude, longitude (deg) and altitude above mean sea level (m, up).
    GlobalAmsl,
    /// Latitude, longitude (deg) and altitude above home, the take-off point (m, up).
    GlobalAboveHome,
    /// North, east, down of the local origin, m.
    LocalNed,
    /// North, east, down from the vehicle, m.
    OffsetNed,
    /// Forward, right, down from the vehicle, turned by its heading, m.
    BodyFrd,
}

/// Why a position cannot be put in the local frame; the text names the frame.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("{0:?}: no terrain source")]
    NoTerrain(MavFrame),
    #[error("{0:?}: not a coordinate frame")]
    NotAFrame(MavFrame),
    #[error("{0:?}: frame not supported")]
    Unsupported(MavFrame),
    /// A global frame before a position source has placed the local origin on the globe.
    #[error("{0:?}: home position not known yet")]
    NoHome(MavFrame),
    /// A frame the message's fields cannot carry (a global frame in a local setpoint).
    #[error("{0:?}: not a frame of {1}")]
    WrongMessage(MavFrame, &'static str),
}

impl FrameKind {
    #[allow(deprecated)]
    pub fn of(frame: MavFrame) -> Result<FrameKind, FrameError> {
        use MavFrame::*;
        match frame {
            MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => Ok(FrameKind::GlobalAmsl),
            MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                Ok(FrameKind::GlobalAboveHome)
            }
            MAV_FRAME_LOCAL_NED | MAV_FRAME_BODY_NED => Ok(FrameKind::LocalNed),
            MAV_FRAME_LOCAL_OFFSET_NED => Ok(FrameKind::OffsetNed),
            MAV_FRAME_BODY_FRD | MAV_FRAME_BODY_OFFSET_NED => Ok(FrameKind::BodyFrd),
            MAV_FRAME_GLOBAL_TERRAIN_ALT | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => {
                Err(FrameError::NoTerrain(frame))
            }
            MAV_FRAME_MISSION => Err(FrameError::NotAFrame(frame)),
            _ => Err(FrameError::Unsupported(frame)),
        }
    }

    /// x, y are latitude and longitude.
    pub fn is_global(self) -> bool {
        matches!(self, FrameKind::GlobalAmsl | FrameKind::GlobalAboveHome)
    }

    /// Measured from the vehicle: only meaningful where the vehicle is when it arrives.
    pub fn is_vehicle_relative(self) -> bool {
        matches!(self, FrameKind::OffsetNed | FrameKind::BodyFrd)
    }

    /// The x, y of COMMAND_INT and MISSION_ITEM_INT in degrees (global frames, ×1e7 on
    /// the wire) or metres (the others, ×1e4 on the wire).
    pub fn int_xy(self, x: i32, y: i32) -> (f64, f64) {
        let scale = if self.is_global() { 1e-7 } else { 1e-4 };
        (x as f64 * scale, y as f64 * scale)
    }
}

/// What the frames are measured from: the globe, home and the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// The local frame's origin on the globe; `None` until a position source gives it.
    pub origin: Option<GeoOrigin>,
    /// Home, the take-off point, local NED, m: "above home" altitudes are from its height.
    pub home_ned_m: Vector3<f64>,
    /// The vehicle's position, local NED, m.
    pub pos_ned_m: Vector3<f64>,
    /// The vehicle's heading, rad clockwise from north.
    pub yaw_rad: f64,
}

impl Reference {
    /// Only the globe: home at the local origin and no vehicle, for positions kept
    /// for later (mission items resolve "above home" when they are flown).
    pub fn fixed(origin: Option<GeoOrigin>) -> Reference {
        Reference {
            origin,
            home_ned_m: Vector3::zeros(),
            pos_ned_m: Vector3::zeros(),
            yaw_rad: 0.0,
        }
    }
}

/// The local NED position (m) of (x, y, z) given in `frame`: x, y in degrees for the global
/// frames, metres otherwise; z an altitude (up) for the global frames, down otherwise.
/// A NaN component stays NaN (for the callers' "keep this axis"); in BODY_FRD a NaN x or y
/// makes both north and east NaN.
pub fn to_local_ned(
    frame: MavFrame,
    x: f64,
    y: f64,
    z: f64,
    r: &Reference,
) -> Result<Vector3<f64>, FrameError> {
    let kind = FrameKind::of(frame)?;
    Ok(match kind {
        FrameKind::GlobalAmsl | FrameKind::GlobalAboveHome => {
            let origin = r.origin.ok_or(FrameError::NoHome(frame))?;
            let mut p = origin.to_ned(x, y, 0.0);
            p.z = match kind {
                FrameKind::GlobalAmsl => origin.alt_m - z,
                _ => r.home_ned_m.z - z,
            };
            p
        }
        FrameKind::LocalNed => Vector3::new(x, y, z),
        FrameKind::OffsetNed => r.pos_ned_m + Vector3::new(x, y, z),
        FrameKind::BodyFrd => {
            let (s, c) = r.yaw_rad.sin_cos();
            r.pos_ned_m + Vector3::new(c * x - s * y, s * x + c * y, z)
        }
    })
}

/// A velocity or acceleration given in `frame`, in local NED axes: the body frames
/// (BODY_NED, as MAVSDK's `set_velocity_body` sends it, BODY_FRD, BODY_OFFSET_NED) are
/// turned by the heading, as PX4 turns them; the local and global frames' are NED already.
/// NaN components stay NaN (in a body frame a NaN x or y makes north and east NaN).
#[allow(deprecated)]
pub fn vector_to_local_ned(
    frame: MavFrame,
    v: Vector3<f64>,
    r: &Reference,
) -> Result<Vector3<f64>, FrameError> {
    let kind = FrameKind::of(frame)?;
    let body = frame == MavFrame::MAV_FRAME_BODY_NED || kind == FrameKind::BodyFrd;
    if !body {
        return Ok(v);
    }
    let (s, c) = r.yaw_rad.sin_cos();
    Ok(Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z))
}

/// A position command's target (COMMAND_INT x, y, z, as DO_REPOSITION sends it): x = y = 0
/// keeps `keep`'s north and east and a NaN z keeps its down (MAVLink's "0 / NaN: unchanged").
pub fn command_int_position(
    frame: MavFrame,
    x: i32,
    y: i32,
    z: f32,
    keep: &Vector3<f64>,
    r: &Reference,
) -> Result<Vector3<f64>, FrameError> {
    let kind = FrameKind::of(frame)?;
    let here = x == 0 && y == 0;
    let (xf, yf) = if here {
        (f64::NAN, f64::NAN)
    } else {
        kind.int_xy(x, y)
    };
    // Only the height: a global frame's z needs no origin, so home need not be known.
    let p = if here && kind == FrameKind::GlobalAboveHome {
        Vector3::new(f64::NAN, f64::NAN, r.home_ned_m.z - z as f64)
    } else {
        to_local_ned(frame, xf, yf, z as f64, r)?
    };
    let or_keep = |v: f64, k: f64| if v.is_finite() { v } else { k };
    Ok(Vector3::new(
        or_keep(p.x, keep.x),
        or_keep(p.y, keep.y),
        or_keep(p.z, keep.z),
    ))
}

/// Ignored axes (type_mask) are NaN.
fn masked(mask: PositionTargetTypemask, p: [f64; 3]) -> [f64; 3] {
    let bits = [
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE,
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE,
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    ];
    std::array::from_fn(|i| {
        if mask.contains(bits[i]) {
            f64::NAN
        } else {
            p[i]
        }
    })
}

/// SET_POSITION_TARGET_LOCAL_NED's position in local NED (ignored axes NaN); its frames are
/// the local ones (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD).
pub fn local_target_position(
    m: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    r: &Reference,
) -> Result<Vector3<f64>, FrameError> {
    if FrameKind::of(m.coordinate_frame)?.is_global() {
        return Err(FrameError::WrongMessage(
            m.coordinate_frame,
            "SET_POSITION_TARGET_LOCAL_NED",
        ));
    }
    let [x, y, z] = masked(m.type_mask, [m.x as f64, m.y as f64, m.z as f64]);
    to_local_ned(m.coordinate_frame, x, y, z, r)
}

/// SET_POSITION_TARGET_GLOBAL_INT's position in local NED (ignored axes NaN); its frames
/// are the global ones.
pub fn global_target_position(
    m: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    r: &Reference,
) -> Result<Vector3<f64>, FrameError> {
    let kind = FrameKind::of(m.coordinate_frame)?;
    if !kind.is_global() {
        return Err(FrameError::WrongMessage(
            m.coordinate_frame,
            "SET_POSITION_TARGET_GLOBAL_INT",
        ));
    }
    let (lat, lon) = kind.int_xy(m.lat_int, m.lon_int);
    let [x, y, z] = masked(m.type_mask, [lat, lon, m.alt as f64]);
    to_local_ned(m.coordinate_frame, x, y, z, r)
}

#[cfg(test)]
#[allow(deprecated)]
pub(crate) mod tests {
    use super::*;
    use MavFrame::*;

    /// sim-bridge's default home; the setpoint tests share it.
    pub(crate) const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;

    /// Hovering 2 m up, 4 m north and 1 m west of the origin, heading east.
    pub(crate) fn hovering() -> Reference {
        Reference {
            origin: Some(HOME),
            home_ned_m: Vector3::zeros(),
            pos_ned_m: Vector3::new(4.0, -1.0, -2.0),
            yaw_rad: std::f64::consts::FRAC_PI_2,
        }
    }

    fn close(a: Vector3<f64>, b: Vector3<f64>, tol: f64) {
        assert!((a - b).norm() < tol, "{a} vs {b}");
    }

    /// (lat, lon) × 1e7 of a point `ned` of HOME.
    fn latlon_e7(n: f64, e: f64) -> (i32, i32) {
        let (lat, lon, _) = HOME.to_global(&Vector3::new(n, e, 0.0));
        ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32)
    }

    #[test]
    fn relative_alt_is_above_home_not_above_sea_level() {
        // The crash of issue 30: z = 3 must be 3 m up, not 485 m underground.
        let keep = Vector3::new(4.0, -1.0, -2.0);
        for f in [
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ] {
            let p = command_int_position(f, 0, 0, 3.0, &keep, &hovering()).unwrap();
            close(p, Vector3::new(4.0, -1.0, -3.0), 1e-9);
        }
        // Home 0.5 m above the origin (it took off from a box): 3 m above it is z = -3.5.
        let r = Reference {
            home_ned_m: Vector3::new(0.0, 0.0, -0.5),
            ..hovering()
        };
        let (lat, lon) = latlon_e7(10.0, 5.0);
        let p = command_int_position(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lat, lon, 3.0, &keep, &r)
            .unwrap();
        close(p, Vector3::new(10.0, 5.0, -3.5), 0.02);
    }

    #[test]
    fn global_is_above_mean_sea_level() {
        let keep = Vector3::new(4.0, -1.0, -2.0);
        for f in [MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL] {
            let p = command_int_position(f, 0, 0, 491.0, &keep, &hovering()).unwrap();
            close(p, Vector3::new(4.0, -1.0, -3.0), 1e-9);
        }
        let (lat, lon) = latlon_e7(-20.0, 30.0);
        let p = command_int_position(MAV_FRAME_GLOBAL_INT, lat, lon, 490.5, &keep, &hovering())
            .unwrap();
        close(p, Vector3::new(-20.0, 30.0, -2.5), 0.02);
        // Float degrees (as SET_POSITION_TARGET_GLOBAL_INT and missions give them).
        let p = to_local_ned(
            MAV_FRAME_GLOBAL,
            HOME.lat_deg,
            HOME.lon_deg,
            488.0,
            &hovering(),
        );
        close(p.unwrap(), Vector3::zeros(), 1e-9);
    }

    #[test]
    fn global_frames_need_the_origin_but_a_height_above_home_does_not() {
        let r = Reference::fixed(None);
        let keep = Vector3::new(1.0, 2.0, -2.0);
        let e = command_int_position(MAV_FRAME_GLOBAL_INT, 1, 1, 3.0, &keep, &r).unwrap_err();
        assert_eq!(e, FrameError::NoHome(MAV_FRAME_GLOBAL_INT));
        assert_eq!(
            e.to_string(),
            "MAV_FRAME_GLOBAL_INT: home position not known yet"
        );
        let p = command_int_position(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 0, 3.0, &keep, &r);
        close(p.unwrap(), Vector3::new(1.0, 2.0, -3.0), 1e-9);
        // Local frames never need it.
        let p = to_local_ned(MAV_FRAME_LOCAL_NED, 1.0, 2.0, -3.0, &r).unwrap();
        close(p, Vector3::new(1.0, 2.0, -3.0), 1e-12);
    }

    #[test]
    fn nan_height_and_zero_position_keep_the_current_ones() {
        let keep = Vector3::new(4.0, -1.0, -2.0);
        let (lat, lon) = latlon_e7(10.0, 0.0);
        let p = command_int_position(MAV_FRAME_GLOBAL_INT, lat, lon, f32::NAN, &keep, &hovering());
        close(p.unwrap(), Vector3::new(10.0, 0.0, -2.0), 0.02);
        let p = command_int_position(MAV_FRAME_LOCAL_NED, 0, 0, f32::NAN, &keep, &hovering());
        close(p.unwrap(), keep, 1e-12);
    }

    #[test]
    fn local_frames_in_metres() {
        let r = hovering();
        let keep = Vector3::zeros();
        // COMMAND_INT / MISSION_ITEM_INT carry local x, y in 1e-4 m.
        let p = command_int_position(MAV_FRAME_LOCAL_NED, 15_000, -20_000, -3.0, &keep, &r);
        close(p.unwrap(), Vector3::new(1.5, -2.0, -3.0), 1e-9);
        // BODY_NED positions are LOCAL_NED ones (common.xml).
        let p = to_local_ned(MAV_FRAME_BODY_NED, 1.5, -2.0, -3.0, &r).unwrap();
        close(p, Vector3::new(1.5, -2.0, -3.0), 1e-12);
        // An offset from the vehicle, NED axes.
        let p = to_local_ned(MAV_FRAME_LOCAL_OFFSET_NED, 1.0, 2.0, -1.0, &r).unwrap();
        close(p, Vector3::new(5.0, 1.0, -3.0), 1e-12);
    }

    #[test]
    fn body_frd_turns_with_the_heading() {
        // Heading east: forward is east, right is south.
        let r = hovering();
        for f in [MAV_FRAME_BODY_FRD, MAV_FRAME_BODY_OFFSET_NED] {
            let p = to_local_ned(f, 2.0, 1.0, -0.5, &r).unwrap();
            close(p, Vector3::new(4.0 - 1.0, -1.0 + 2.0, -2.5), 1e-12);
        }
        // Heading 30° (north-north-east): 1 m forward is (cos 30°, sin 30°).
        let r = Reference {
            yaw_rad: 30f64.to_radians(),
            pos_ned_m: Vector3::zeros(),
            ..hovering()
        };
        let p = to_local_ned(MAV_FRAME_BODY_FRD, 1.0, 0.0, 0.0, &r).unwrap();
        close(p, Vector3::new(0.75f64.sqrt(), 0.5, 0.0), 1e-12);
    }

    #[test]
    fn velocities_turn_in_the_body_frames_and_stay_ned_elsewhere() {
        let r = hovering(); // heading east
        let v = Vector3::new(1.0, 0.5, -0.2);
        for f in [
            MAV_FRAME_LOCAL_NED,
            MAV_FRAME_LOCAL_OFFSET_NED,
            MAV_FRAME_GLOBAL_INT,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ] {
            close(vector_to_local_ned(f, v, &r).unwrap(), v, 1e-12);
        }
        // Forward is east, right is south.
        for f in [
            MAV_FRAME_BODY_NED,
            MAV_FRAME_BODY_FRD,
            MAV_FRAME_BODY_OFFSET_NED,
        ] {
            let got = vector_to_local_ned(f, v, &r).unwrap();
            close(got, Vector3::new(-0.5, 1.0, -0.2), 1e-12);
        }
        assert_eq!(
            vector_to_local_ned(MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, v, &r),
            Err(FrameError::NoTerrain(MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
        );
    }

    #[test]
    fn terrain_and_other_frames_are_refused_by_name() {
        let keep = Vector3::zeros();
        for (f, text) in [
            (
                MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                "MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: no terrain source",
            ),
            (
                MAV_FRAME_GLOBAL_TERRAIN_ALT,
                "MAV_FRAME_GLOBAL_TERRAIN_ALT: no terrain source",
            ),
            (
                MAV_FRAME_LOCAL_ENU,
                "MAV_FRAME_LOCAL_ENU: frame not supported",
            ),
            (
                MAV_FRAME_LOCAL_FRD,
                "MAV_FRAME_LOCAL_FRD: frame not supported",
            ),
            (
                MAV_FRAME_MISSION,
                "MAV_FRAME_MISSION: not a coordinate frame",
            ),
        ] {
            let e = command_int_position(f, 1, 1, 3.0, &keep, &hovering()).unwrap_err();
            assert_eq!(e.to_string(), text);
        }
    }

    #[test]
    fn offboard_setpoints_convert_in_their_own_frames() {
        let r = hovering();
        let local = |frame, mask| SET_POSITION_TARGET_LOCAL_NED_DATA {
            coordinate_frame: frame,
            type_mask: mask,
            x: 1.0,
            y: 2.0,
            z: -1.0,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        };
        let all = PositionTargetTypemask::empty();
        let p = local_target_position(&local(MAV_FRAME_LOCAL_NED, all), &r).unwrap();
        close(p, Vector3::new(1.0, 2.0, -1.0), 1e-6);
        let p = local_target_position(&local(MAV_FRAME_LOCAL_OFFSET_NED, all), &r).unwrap();
        close(p, Vector3::new(5.0, 1.0, -3.0), 1e-6);
        let p = local_target_position(&local(MAV_FRAME_BODY_OFFSET_NED, all), &r).unwrap();
        close(p, Vector3::new(2.0, 0.0, -3.0), 1e-6);
        let z_only = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE;
        let p = local_target_position(&local(MAV_FRAME_LOCAL_NED, z_only), &r).unwrap();
        assert!(p.x.is_nan() && p.y.is_nan() && p.z == -1.0, "{p}");
        assert_eq!(
            local_target_position(&local(MAV_FRAME_GLOBAL_INT, all), &r)
                .unwrap_err()
                .to_string(),
            "MAV_FRAME_GLOBAL_INT: not a frame of SET_POSITION_TARGET_LOCAL_NED"
        );

        let (lat_int, lon_int) = latlon_e7(3.0, -4.0);
        let global = |frame, alt| SET_POSITION_TARGET_GLOBAL_INT_DATA {
            coordinate_frame: frame,
            type_mask: all,
            lat_int,
            lon_int,
            alt,
            ..SET_POSITION_TARGET_GLOBAL_INT_DATA::DEFAULT
        };
        let p = global_target_position(&global(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3.0), &r);
        close(p.unwrap(), Vector3::new(3.0, -4.0, -3.0), 0.02);
        let p = global_target_position(&global(MAV_FRAME_GLOBAL_INT, 491.0), &r);
        close(p.unwrap(), Vector3::new(3.0, -4.0, -3.0), 0.02);
        assert_eq!(
            global_target_position(&global(MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 3.0), &r),
            Err(FrameError::NoTerrain(MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
        );
        assert_eq!(
            global_target_position(&global(MAV_FRAME_LOCAL_NED, 3.0), &r)
                .unwrap_err()
                .to_string(),
            "MAV_FRAME_LOCAL_NED: not a frame of SET_POSITION_TARGET_GLOBAL_INT"
        );
    }
}
