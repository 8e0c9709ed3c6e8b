//! Pilot sticks to setpoints, pure: normalising the receiver and MANUAL_CONTROL, PX4's
//! deadzone and expo, the stick-to-tilt, climb-rate and velocity maps of the manual
//! modes, the throttle curve of Stabilized, the 3-position mode switch and the stick
//! override of the automatic modes.

use crate::types::RcInput;
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use params::ParamSet;

/// Stick positions, normalised. Roll right, pitch forward (nose down) and yaw right
/// (clockwise seen from above) are positive, −1..1; throttle is 0 (low) ..1 (high), and
/// 0.5 is the centre that holds height in Altitude and Position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sticks {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub throttle: f64,
}

impl Sticks {
    /// Sticks centred, throttle centred.
    pub const CENTRED: Sticks = Sticks {
        roll: 0.0,
        pitch: 0.0,
        yaw: 0.0,
        throttle: 0.5,
    };

    /// Clamped into range; a NaN reads as centred (it cannot come from a real stick).
    pub fn clamped(self) -> Self {
        let c = |v: f64, lo: f64, hi: f64, centre: f64| {
            if v.is_finite() {
                v.clamp(lo, hi)
            } else {
                centre
            }
        };
        Sticks {
            roll: c(self.roll, -1.0, 1.0, 0.0),
            pitch: c(self.pitch, -1.0, 1.0, 0.0),
            yaw: c(self.yaw, -1.0, 1.0, 0.0),
            throttle: c(self.throttle, 0.0, 1.0, 0.5),
        }
    }

    /// The receiver's sticks: 1000–2000 µs, 1500 centred; throttle 1000 low. Pitch above
    /// 1500 is stick forward.
    pub fn from_rc(rc: &RcInput) -> Self {
        let c = |i: usize| (f64::from(rc.channels_us[i]) - 1500.0) / 500.0;
        Sticks {
            roll: c(RcInput::ROLL),
            pitch: c(RcInput::PITCH),
            yaw: c(RcInput::YAW),
            throttle: (f64::from(rc.channels_us[RcInput::THROTTLE]) - 1000.0) / 1000.0,
        }
        .clamped()
    }

    /// MANUAL_CONTROL as QGC's virtual joystick and MAVSDK send it (PX4 convention):
    /// x pitch forward, y roll right, r yaw right, each −1000..1000; z throttle 0..1000
    /// (500 centred).
    pub fn from_manual_control(x: i16, y: i16, z: i16, r: i16) -> Self {
        Sticks {
            roll: f64::from(y) / 1000.0,
            pitch: f64::from(x) / 1000.0,
            yaw: f64::from(r) / 1000.0,
            throttle: f64::from(z) / 1000.0,
        }
        .clamped()
    }

    /// How far the sticks have moved from `from`, the largest of the four axes, in units of
    /// half a stick's travel (throttle counts double: its travel is 0..1).
    pub fn moved_from(&self, from: &Sticks) -> f64 {
        (self.roll - from.roll)
            .abs()
            .max((self.pitch - from.pitch).abs())
            .max((self.yaw - from.yaw).abs())
            .max(2.0 * (self.throttle - from.throttle).abs())
    }
}

/// PX4's `math::deadzone`: 0 inside ±dz, then linear to ±1.
pub fn deadzone(x: f64, dz: f64) -> f64 {
    let x = x.clamp(-1.0, 1.0);
    if x.abs() <= dz || dz >= 1.0 {
        0.0
    } else {
        (x - dz * x.signum()) / (1.0 - dz)
    }
}

/// PX4's `math::expo`: (1 − e)·x + e·x³, so small deflections are finer and full
/// deflection is still full.
pub fn expo(x: f64, e: f64) -> f64 {
    let x = x.clamp(-1.0, 1.0);
    let e = e.clamp(0.0, 1.0);
    (1.0 - e) * x + e * x * x * x
}

/// PX4's `math::expo_deadzone`.
pub fn expo_deadzone(x: f64, e: f64, dz: f64) -> f64 {
    expo(deadzone(x, dz), e)
}

/// The manual modes' shaping and limits (parameters MPC_*, MAN_*).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ManualConfig {
    /// Stick deadzone of the velocity modes (MPC_HOLD_DZ), 0..1.
    pub deadzone: f64,
    /// Expo of the horizontal sticks in Position (MPC_XY_MAN_EXPO).
    pub xy_expo: f64,
    /// Expo of the throttle stick in Altitude and Position (MPC_Z_MAN_EXPO).
    pub z_expo: f64,
    /// Expo of the yaw stick (MPC_YAW_EXPO).
    pub yaw_expo: f64,
    /// Tilt at full roll or pitch stick in Stabilized and Altitude, rad (MPC_MAN_TILT_MAX).
    pub tilt_max_rad: f64,
    /// Yaw rate at full yaw stick, rad/s (MPC_MAN_Y_MAX).
    pub yaw_rate_max_rad_s: f64,
    /// Climb and descent rate at full throttle up / down, m/s (MPC_Z_VEL_MAX_UP/_DN).
    pub climb_max_m_s: f64,
    pub descent_max_m_s: f64,
    /// Horizontal speed at full stick in Position, m/s (MPC_VEL_MANUAL).
    pub vel_max_m_s: f64,
    /// Horizontal acceleration and braking of the Position setpoint, m/s² (MPC_ACC_HOR).
    pub acc_hor_m_s2: f64,
    /// Largest change of the climb-rate setpoint toward up / down, m/s²
    /// (MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX).
    pub acc_up_m_s2: f64,
    pub acc_down_m_s2: f64,
    /// Lowest collective thrust in Stabilized, fraction of the rotors' full thrust
    /// (MPC_MANTHR_MIN).
    pub thrust_min_frac: f64,
    /// Stick deflection that takes over from Hold, Mission or Take-off (COM_RC_STICK_OV), 0..1.
    pub override_deflection: f64,
}

impl ManualConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        ManualConfig {
            deadzone: p.get(params::Param::MPC_HOLD_DZ),
            xy_expo: p.get(params::Param::MPC_XY_MAN_EXPO),
            z_expo: p.get(params::Param::MPC_Z_MAN_EXPO),
            yaw_expo: p.get(params::Param::MPC_YAW_EXPO),
            tilt_max_rad: p.get(params::Param::MPC_MAN_TILT_MAX).to_radians(),
            yaw_rate_max_rad_s: p.get(params::Param::MPC_MAN_Y_MAX).to_radians(),
            climb_max_m_s: p.get(params::Param::MPC_Z_VEL_MAX_UP),
            descent_max_m_s: p.get(params::Param::MPC_Z_VEL_MAX_DN),
            vel_max_m_s: p.get(params::Param::MPC_VEL_MANUAL),
            acc_hor_m_s2: p.get(params::Param::MPC_ACC_HOR),
            acc_up_m_s2: p.get(params::Param::MPC_ACC_UP_MAX),
            acc_down_m_s2: p.get(params::Param::MPC_ACC_DOWN_MAX),
            thrust_min_frac: p.get(params::Param::MPC_MANTHR_MIN),
            override_deflection: p.get(params::Param::COM_RC_STICK_OV) / 100.0,
        }
    }

    /// The tilt the roll and pitch sticks ask for, as (roll, pitch) Euler-like angles of
    /// a tilt vector whose length is at most MPC_MAN_TILT_MAX, rad; no deadzone or expo,
    /// as in PX4's Stabilized. Pitch is nose up positive, so stick forward is negative.
    pub fn tilt_rad(&self, s: &Sticks) -> Vector2<f64> {
        let v = Vector2::new(s.roll, -s.pitch);
        let n = v.norm();
        let v = if n > 1.0 { v / n } else { v };
        v * self.tilt_max_rad
    }

    /// Yaw rate from the yaw stick, rad/s, clockwise from above positive.
    pub fn yaw_rate_rad_s(&self, s: &Sticks) -> f64 {
        expo_deadzone(s.yaw, self.yaw_expo, self.deadzone) * self.yaw_rate_max_rad_s
    }

    /// Climb rate from the throttle stick, m/s, up positive: 0 inside the deadzone about
    /// the centre, MPC_Z_VEL_MAX_UP at full and MPC_Z_VEL_MAX_DN at low throttle.
    pub fn climb_rate_m_s(&self, s: &Sticks) -> f64 {
        let x = expo_deadzone(2.0 * s.throttle - 1.0, self.z_expo, self.deadzone);
        if x >= 0.0 {
            x * self.climb_max_m_s
        } else {
            x * self.descent_max_m_s
        }
    }

    /// Horizontal velocity from the roll and pitch sticks, NED m/s: stick forward flies
    /// along the heading `yaw_rad`, right to its right; at most MPC_VEL_MANUAL.
    pub fn velocity_ned_m_s(&self, s: &Sticks, yaw_rad: f64) -> Vector2<f64> {
        let fwd = expo_deadzone(s.pitch, self.xy_expo, self.deadzone);
        let right = expo_deadzone(s.roll, self.xy_expo, self.deadzone);
        let v = Vector2::new(fwd, right);
        let n = v.norm();
        let v = if n > 1.0 { v / n } else { v } * self.vel_max_m_s;
        let (sn, cs) = yaw_rad.sin_cos();
        Vector2::new(cs * v.x - sn * v.y, sn * v.x + cs * v.y)
    }

    /// Collective thrust in Stabilized, N: a curve through MPC_MANTHR_MIN of full at low
    /// throttle, hover at the centre and full thrust at the top (PX4 MPC_THR_CURVE = 0),
    /// so a centred stick hovers whatever the vehicle's thrust-to-weight.
    pub fn stabilized_thrust_n(&self, s: &Sticks, hover_n: f64, max_n: f64) -> f64 {
        let min_n = self.thrust_min_frac * max_n;
        let hover_n = hover_n.clamp(min_n, max_n);
        let t = s.throttle.clamp(0.0, 1.0);
        if t <= 0.5 {
            min_n + (hover_n - min_n) * 2.0 * t
        } else {
            hover_n + (max_n - hover_n) * (2.0 * t - 1.0)
        }
    }

    /// Whether the sticks have moved far enough from where they were when the automatic
    /// mode began to take over from it (PX4 COM_RC_OVERRIDE with COM_RC_STICK_OV). Moved,
    /// not deflected: a throttle resting low is not a pilot taking over.
    pub fn overrides(&self, s: &Sticks, at_entry: &Sticks) -> bool {
        s.moved_from(at_entry) > self.override_deflection
    }
}

/// The attitude setpoint of Stabilized and Altitude: heading `yaw_rad`, then the stick
/// tilt about an axis in the level heading frame. Body → NED.
pub fn tilt_attitude(tilt_rad: &Vector2<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
    let axis_angle = Vector3::new(tilt_rad.x, tilt_rad.y, 0.0);
    yaw * UnitQuaternion::from_scaled_axis(axis_angle)
}

/// Moves `current` toward `target` by at most `max_step` (norm): the Position mode's
/// acceleration and braking limit on its velocity setpoint.
pub fn slew2(current: &Vector2<f64>, target: &Vector2<f64>, max_step: f64) -> Vector2<f64> {
    let d = target - current;
    let n = d.norm();
    if n <= max_step || n == 0.0 {
        *target
    } else {
        current + d * (max_step / n)
    }
}

/// The 3-position mode switch's position (1, 2, 3) from its pulse: below 1333 µs, up to
/// 1666 µs, above (PX4's three equal slots of RC_MAP_FLTMODE).
pub fn switch_position(pulse_us: u16) -> u8 {
    match pulse_us {
        0..=1333 => 1,
        1334..=1666 => 2,
        _ => 3,
    }
}

/// The pulse that selects switch position `n` (1..3), as a simulator sends it.
pub fn switch_pulse_us(n: u8) -> u16 {
    match n {
        1 => 1000,
        2 => 1500,
        _ => 2000,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> ManualConfig {
        ManualConfig::from_params(&ParamSet::default())
    }

    #[test]
    fn deadzone_and_expo_match_px4() {
        assert_eq!(deadzone(0.05, 0.1), 0.0);
        assert_eq!(deadzone(-0.1, 0.1), 0.0);
        assert!((deadzone(0.55, 0.1) - 0.5).abs() < 1e-12);
        assert!((deadzone(-1.0, 0.1) + 1.0).abs() < 1e-12);
        assert!((expo(0.5, 0.6) - (0.4 * 0.5 + 0.6 * 0.125)).abs() < 1e-12);
        assert_eq!(expo(1.0, 0.6), 1.0);
        assert_eq!(expo(-1.0, 0.3), -1.0);
        assert_eq!(expo(0.0, 1.0), 0.0);
        // Monotonic, so a pilot never meets a reversal.
        let mut last = -2.0;
        for i in -100..=100 {
            let v = expo_deadzone(i as f64 / 100.0, 0.6, 0.1);
            assert!(v >= last, "{i}");
            last = v;
        }
    }

    #[test]
    fn receiver_and_manual_control_normalise_alike() {
        let rc = RcInput::five([1750, 1250, 2000, 1500, 2000]);
        let s = Sticks::from_rc(&rc);
        assert_eq!(
            s,
            Sticks {
                roll: 0.5,
                pitch: -0.5,
                yaw: 1.0,
                throttle: 0.5
            }
        );
        assert_eq!(Sticks::from_manual_control(-500, 500, 500, 1000), s);
        // Out of range pulses and values clamp.
        let s = Sticks::from_rc(&RcInput::five([2300, 700, 1500, 900, 2000]));
        assert_eq!((s.roll, s.pitch, s.throttle), (1.0, -1.0, 0.0));
        let s = Sticks::from_manual_control(i16::MIN, 0, -200, 0);
        assert_eq!((s.pitch, s.throttle), (-1.0, 0.0));
        let nan = Sticks {
            roll: f64::NAN,
            pitch: 0.2,
            yaw: f64::INFINITY,
            throttle: f64::NAN,
        }
        .clamped();
        assert_eq!(
            nan,
            Sticks {
                roll: 0.0,
                pitch: 0.2,
                yaw: 0.0,
                throttle: 0.5
            }
        );
    }

    #[test]
    fn half_roll_stick_is_half_the_tilt_and_the_tilt_vector_is_bounded() {
        let c = cfg();
        let s = Sticks {
            roll: 0.5,
            ..Sticks::CENTRED
        };
        let t = c.tilt_rad(&s);
        assert!((t.x - 0.5 * c.tilt_max_rad).abs() < 1e-12 && t.y == 0.0);
        let q = tilt_attitude(&t, 0.0);
        let (roll, pitch, yaw) = q.euler_angles();
        assert!((roll - 0.5 * c.tilt_max_rad).abs() < 1e-9, "{roll}");
        assert!(pitch.abs() < 1e-12 && yaw.abs() < 1e-12);
        // Stick forward pitches nose down, and a right-wing-down roll tips body y down.
        let fwd = tilt_attitude(
            &c.tilt_rad(&Sticks {
                pitch: 1.0,
                ..Sticks::CENTRED
            }),
            0.0,
        );
        assert!(fwd.euler_angles().1 < 0.0);
        assert!((q * Vector3::y()).z > 0.0);
        // Full diagonal stick tilts no further than full stick on one axis.
        let corner = Sticks {
            roll: 1.0,
            pitch: 1.0,
            ..Sticks::CENTRED
        };
        assert!((c.tilt_rad(&corner).norm() - c.tilt_max_rad).abs() < 1e-12);
        // The tilt is relative to the heading: at 90° yaw, roll still tips the right side.
        let q90 = tilt_attitude(&t, std::f64::consts::FRAC_PI_2);
        assert!((q90 * Vector3::y()).z > 0.0);
        assert!(((q90 * Vector3::z()).z - t.x.cos()).abs() < 1e-12);
    }

    #[test]
    fn throttle_centre_holds_and_the_ends_give_the_configured_rates() {
        let c = cfg();
        let at = |t: f64| {
            c.climb_rate_m_s(&Sticks {
                throttle: t,
                ..Sticks::CENTRED
            })
        };
        assert_eq!(at(0.5), 0.0);
        // Inside the deadzone (MPC_HOLD_DZ of the ±1 stick) it still holds.
        assert_eq!(at(0.5 + 0.49 * c.deadzone), 0.0);
        assert_eq!(at(0.5 - 0.49 * c.deadzone), 0.0);
        assert!((at(1.0) - c.climb_max_m_s).abs() < 1e-12);
        assert!((at(0.0) + c.descent_max_m_s).abs() < 1e-12);
        assert!(at(0.75) > 0.0 && at(0.75) < c.climb_max_m_s);
    }

    #[test]
    fn position_sticks_fly_along_the_heading() {
        let c = cfg();
        let fwd = Sticks {
            pitch: 1.0,
            ..Sticks::CENTRED
        };
        let v = c.velocity_ned_m_s(&fwd, 0.0);
        assert!((v.x - c.vel_max_m_s).abs() < 1e-12 && v.y.abs() < 1e-12);
        // Facing east, forward is east; right stick is south.
        let v = c.velocity_ned_m_s(&fwd, std::f64::consts::FRAC_PI_2);
        assert!(v.x.abs() < 1e-12 && (v.y - c.vel_max_m_s).abs() < 1e-12);
        let right = Sticks {
            roll: 1.0,
            ..Sticks::CENTRED
        };
        let v = c.velocity_ned_m_s(&right, std::f64::consts::FRAC_PI_2);
        assert!((v.x + c.vel_max_m_s).abs() < 1e-12);
        assert_eq!(c.velocity_ned_m_s(&Sticks::CENTRED, 1.0), Vector2::zeros());
        let corner = Sticks {
            roll: 1.0,
            pitch: 1.0,
            ..Sticks::CENTRED
        };
        assert!((c.velocity_ned_m_s(&corner, 0.3).norm() - c.vel_max_m_s).abs() < 1e-12);
    }

    #[test]
    fn stabilized_throttle_curve_hovers_at_centre() {
        let c = cfg();
        let th = |t: f64| {
            c.stabilized_thrust_n(
                &Sticks {
                    throttle: t,
                    ..Sticks::CENTRED
                },
                9.81,
                30.0,
            )
        };
        assert!((th(0.5) - 9.81).abs() < 1e-12);
        assert!((th(1.0) - 30.0).abs() < 1e-12);
        assert!((th(0.0) - c.thrust_min_frac * 30.0).abs() < 1e-12);
        assert!(th(0.25) < th(0.5) && th(0.5) < th(0.75));
    }

    #[test]
    fn slew_limits_the_step_and_arrives() {
        let a = Vector2::new(1.0, 0.0);
        let b = Vector2::zeros();
        let s = slew2(&a, &b, 0.1);
        assert!((s - Vector2::new(0.9, 0.0)).norm() < 1e-12);
        assert_eq!(slew2(&Vector2::new(0.05, 0.0), &b, 0.1), b);
    }

    #[test]
    fn mode_switch_slots_and_override_threshold() {
        assert_eq!(switch_position(1000), 1);
        assert_eq!(switch_position(1333), 1);
        assert_eq!(switch_position(1500), 2);
        assert_eq!(switch_position(1667), 3);
        for n in 1..=3 {
            assert_eq!(switch_position(switch_pulse_us(n)), n);
        }
        let c = cfg();
        let rest = Sticks::CENTRED;
        assert!(!c.overrides(&rest, &rest));
        let small = Sticks {
            roll: 0.5 * c.override_deflection,
            ..rest
        };
        assert!(!c.overrides(&small, &rest));
        let big = Sticks {
            yaw: -(c.override_deflection + 0.05),
            ..rest
        };
        assert!(c.overrides(&big, &rest));
        // A throttle resting low is no override; raising it is.
        let low = Sticks {
            throttle: 0.0,
            ..rest
        };
        assert!(!c.overrides(&low, &low));
        assert!(c.overrides(&rest, &low));
    }
}
