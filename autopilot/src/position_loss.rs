//! What an automatic mode flies when its horizontal position is lost in flight: the
//! setpoint's vertical part, level, heading held (PX4's altitude-only fallback). The
//! timer that lands after COM_POS_LAND_T is in `FlightCore::without_position`.

use crate::flight::{Setpoint, Vertical};
use crate::mission::PositionTarget;
use nalgebra::UnitQuaternion;

/// Level at the target's heading, holding (or following) its height and climb rate.
pub fn level_setpoint(t: &PositionTarget) -> Setpoint {
    Setpoint::Manual {
        q_ref: UnitQuaternion::from_euler_angles(0.0, 0.0, t.yaw_rad),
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
        match level_setpoint(&t) {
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
}
