//! What an automatic mode flies when its horizontal position is lost in flight: the
//! setpoint's vertical part, heading held, at the trim tilt the position controller
//! needed while it still had a position (level, plus what the estimator's tilt error
//! and a steady wind required; PX4's altitude-only fallback flies level). The timer that
//! lands after COM_POS_LAND_T is in `FlightCore::without_position`.

use crate::flight::{Setpoint, Vertical};
use crate::mission::PositionTarget;
use nalgebra::UnitQuaternion;

/// Time constant of the trim tilt's average, s: long beside the position loop's swings.
pub const TRIM_TAU_S: f64 = 2.0;
/// The trim is never more than this, rad (5°): a trim is small by definition.
pub const TRIM_MAX_RAD: f64 = 0.087;

/// Averages the attitude setpoint's roll and pitch while the position holds, rad.
pub fn update_trim(trim: &mut [f64; 2], q_ref: &UnitQuaternion<f64>, dt_s: f64) {
    let (r, p, _) = q_ref.euler_angles();
    let a = (dt_s / TRIM_TAU_S).clamp(0.0, 1.0);
    for (t, v) in trim.iter_mut().zip([r, p]) {
        if v.is_finite() {
            *t = (*t + a * (v - *t)).clamp(-TRIM_MAX_RAD, TRIM_MAX_RAD);
        }
    }
}

/// At the trim tilt and the target's heading, holding (or following) its height and
/// climb rate.
pub fn level_setpoint(t: &PositionTarget, trim: [f64; 2]) -> Setpoint {
    Setpoint::Manual {
        q_ref: UnitQuaternion::from_euler_angles(trim[0], trim[1], t.yaw_rad),
        yaw_rate_rad_s: 0.0,
        vertical: Vertical::Climb {
            z_sp_m: t.pos_ned_m.z,
            climb_m_s: -t.vel_ned_m_s.z,
            climb_acc_m_s2: -t.acc_ned_m_s2.z,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn keeps_the_vertical_and_the_heading_drops_the_horizontal() {
        let mut t = PositionTarget::hold(Vector3::new(5.0, -3.0, -2.0), 0.7);
        t.vel_ned_m_s = Vector3::new(1.0, 1.0, 0.3);
        match level_setpoint(&t, [0.0; 2]) {
            Setpoint::Manual {
                q_ref,
                yaw_rate_rad_s,
                vertical:
                    Vertical::Climb {
                        z_sp_m, climb_m_s, ..
                    },
            } => {
                let (r, p, y) = q_ref.euler_angles();
                assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 0.7).abs() < 1e-12);
                assert_eq!(yaw_rate_rad_s, 0.0);
                assert_eq!(z_sp_m, -2.0);
                assert!((climb_m_s + 0.3).abs() < 1e-12);
            }
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn the_trim_follows_the_average_tilt_within_its_limit() {
        let mut trim = [0.0; 2];
        let q = UnitQuaternion::from_euler_angles(0.02, -0.01, 1.0);
        for _ in 0..20_000 {
            update_trim(&mut trim, &q, 0.001);
        }
        assert!(
            (trim[0] - 0.02).abs() < 1e-4 && (trim[1] + 0.01).abs() < 1e-4,
            "{trim:?}"
        );
        let steep = UnitQuaternion::from_euler_angles(0.5, 0.0, 0.0);
        for _ in 0..20_000 {
            update_trim(&mut trim, &steep, 0.001);
        }
        assert_eq!(trim[0], TRIM_MAX_RAD);
    }
}
