//! Position LQR (report eq. 52) and the reference attitude and thrust from the thrust
//! vector (report eq. 53).
//!
//! The model is a double integrator per axis with force input, ṗ = v, v̇ = u/m; the gains
//! are solved once per weight change (the model does not depend on the state). Its closed
//! loop is s² + (k_v/m)s + k_p/m per axis; the default weights put both poles on the real
//! axis, which is the report's "zero overshoot" requirement for landing.

use super::care::{lqr, CareError};
use nalgebra::{SMatrix, UnitQuaternion, Vector3};
use params::GRAVITY_M_S2;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionWeights {
    pub q_pos: f64,
    pub q_vel: f64,
    pub r: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionLimits {
    /// Largest tilt the controller asks for, rad.
    pub max_tilt_rad: f64,
    /// Largest vertical acceleration either way, m/s².
    pub max_acc_z_m_s2: f64,
    /// Integrator gain, 1/s, on the acceleration command.
    pub i_gain: f64,
}

/// What the position loop hands to the attitude loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustSetpoint {
    /// Reference attitude, body→NED.
    pub q_ref: UnitQuaternion<f64>,
    /// Collective thrust along −z body, N.
    pub thrust_n: f64,
    /// Commanded acceleration, NED, m/s² (for logs).
    pub accel_ned_m_s2: Vector3<f64>,
}

/// A setpoint slower than this, m/s, accelerating less, m/s², and turning slower, rad/s
/// (0.6 °/s), holds still.
const SETPOINT_STILL_M_S: f64 = 0.01;
const SETPOINT_STILL_M_S2: f64 = 0.01;
const SETPOINT_STILL_RAD_S: f64 = 0.01;

pub struct PositionLqr {
    mass_kg: f64,
    weights: PositionWeights,
    limits: PositionLimits,
    /// Per-axis gains (k_p, k_v) in N/m and N/(m/s).
    k_pos: f64,
    k_vel: f64,
    integral_m_s2: Vector3<f64>,
    /// The airframe's linear drag, N per m/s (`[drag]` of the vehicle file).
    drag_n_per_m_s: f64,
}

/// Gains of one axis: u = −k_p·p_e − k_v·v_e.
pub fn axis_gains(mass_kg: f64, w: &PositionWeights) -> Result<(f64, f64), CareError> {
    let a = SMatrix::<f64, 2, 2>::new(0.0, 1.0, 0.0, 0.0);
    let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0 / mass_kg);
    let q = SMatrix::<f64, 2, 2>::new(w.q_pos, 0.0, 0.0, w.q_vel);
    let r = SMatrix::<f64, 1, 1>::new(w.r);
    let (k, _) = lqr::<2, 1, 4>(&a, &b, &q, &r)?;
    Ok((k[(0, 0)], k[(0, 1)]))
}

impl PositionLqr {
    pub fn new(
        mass_kg: f64,
        weights: PositionWeights,
        limits: PositionLimits,
    ) -> Result<Self, CareError> {
        let (k_pos, k_vel) = axis_gains(mass_kg, &weights)?;
        Ok(PositionLqr {
            mass_kg,
            weights,
            limits,
            k_pos,
            k_vel,
            integral_m_s2: Vector3::zeros(),
            drag_n_per_m_s: 0.0,
        })
    }

    /// The airframe's linear drag, N per m/s, which [`Self::drag_feed_forward`] cancels.
    pub fn set_drag(&mut self, drag_n_per_m_s: f64) {
        self.drag_n_per_m_s = if drag_n_per_m_s.is_finite() {
            drag_n_per_m_s.max(0.0)
        } else {
            0.0
        };
    }

    /// The vertical acceleration that cancels the drag at the setpoint's climb rate (still
    /// air), NED, m/s². Without it the loop paid the drag with a position lag (3 cm climbing
    /// at 0.5 m/s at the defaults) that it was still closing through the hold after. Level
    /// legs are left to the loop: the same term there made the SITL legs overshoot 2-4 cm.
    pub fn drag_feed_forward(&self, vel_sp_ned_m_s: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            0.0,
            0.0,
            vel_sp_ned_m_s.z * (self.drag_n_per_m_s / self.mass_kg),
        )
    }

    /// Live weight change; refused weights keep the old gains.
    pub fn set_weights(&mut self, weights: PositionWeights) -> Result<(), CareError> {
        let (k_pos, k_vel) = axis_gains(self.mass_kg, &weights)?;
        self.weights = weights;
        self.k_pos = k_pos;
        self.k_vel = k_vel;
        Ok(())
    }

    pub fn weights(&self) -> PositionWeights {
        self.weights
    }

    pub fn set_limits(&mut self, limits: PositionLimits) {
        self.limits = limits;
    }

    pub fn gains(&self) -> (f64, f64) {
        (self.k_pos, self.k_vel)
    }

    pub fn reset_integrator(&mut self) {
        self.integral_m_s2 = Vector3::zeros();
    }

    /// Acceleration command, NED, m/s², for a position and velocity error (estimate minus
    /// setpoint) plus a feed-forward acceleration.
    pub fn accel_command(
        &mut self,
        pos_err_m: &Vector3<f64>,
        vel_err_m_s: &Vector3<f64>,
        accel_ff_m_s2: &Vector3<f64>,
        dt_s: f64,
        integrate: bool,
    ) -> Vector3<f64> {
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        // A non-finite error must not reach the integrator (see AttitudeLqr::update).
        if !(finite(pos_err_m) && finite(vel_err_m_s) && finite(accel_ff_m_s2) && dt_s.is_finite())
        {
            return Vector3::repeat(f64::NAN);
        }
        // u = −k_p·e − k_v·ė = k_v·(v_p − ė): the loop flies the velocity the position error
        // asks for, v_p = −(k_p/k_v)·e, and brakes from it at (k_p/k_v)·v. Bounding v_p so
        // that braking needs at most half the acceleration the limits allow keeps a far
        // setpoint's approach within them; saturated, a stiff loop would overshoot a step.
        let lim = &self.limits;
        let ratio = self.k_pos / self.k_vel;
        let v_max_h = 0.5 * GRAVITY_M_S2 * lim.max_tilt_rad.tan() / ratio;
        let v_max_z = 0.5 * lim.max_acc_z_m_s2 / ratio;
        let mut v_p = -ratio * pos_err_m;
        // hypot: a huge but finite error keeps its direction instead of overflowing to 0.
        let n = v_p.x.hypot(v_p.y);
        if n > v_max_h {
            v_p.x *= v_max_h / n;
            v_p.y *= v_max_h / n;
        }
        v_p.z = v_p.z.clamp(-v_max_z, v_max_z);
        let lqr_acc = self.k_vel * (v_p - vel_err_m_s) / self.mass_kg;
        // Integrate only when settled: the tail of a step must not wind it up into overshoot.
        if integrate
            && self.limits.i_gain > 0.0
            && pos_err_m.norm() < 0.05
            && vel_err_m_s.norm() < 0.05
        {
            self.integral_m_s2 -= self.limits.i_gain * pos_err_m * dt_s;
            self.integral_m_s2 = self.integral_m_s2.map(|v| v.clamp(-1.0, 1.0));
        }
        lqr_acc + self.integral_m_s2 + accel_ff_m_s2
    }

    /// Acceleration command, NED, m/s², tracking a setpoint that moves at `vel_sp_m_s` and
    /// `acc_sp_m_s2` (its feed-forward, with the climb's drag) and turns at
    /// `yaw_rate_sp_rad_s`. The integrator learns only while the setpoint holds still, and
    /// keeps its value through a move: a moving setpoint is tracked within the integrator's
    /// 5 cm window, so it wound up on the tracking lag and carried each 1 m SITL leg about
    /// 1 cm past its end. Nor while the heading turns: the tilt error the gyro's bias
    /// leaves is fixed to the body, so it turns in NED, and the integrator wound up on that
    /// transient (SITL, GPS, seed 6: the leg turning to 170° overshot 2.54 cm with it
    /// learning through the turn, 1.69-1.99 cm without).
    #[allow(clippy::too_many_arguments)]
    pub fn track(
        &mut self,
        pos_err_m: &Vector3<f64>,
        vel_err_m_s: &Vector3<f64>,
        vel_sp_m_s: &Vector3<f64>,
        acc_sp_m_s2: &Vector3<f64>,
        yaw_rate_sp_rad_s: f64,
        dt_s: f64,
        integrate: bool,
    ) -> Vector3<f64> {
        let holding = vel_sp_m_s.norm() < SETPOINT_STILL_M_S
            && acc_sp_m_s2.norm() < SETPOINT_STILL_M_S2
            && yaw_rate_sp_rad_s.abs() < SETPOINT_STILL_RAD_S;
        let ff = acc_sp_m_s2 + self.drag_feed_forward(vel_sp_m_s);
        self.accel_command(pos_err_m, vel_err_m_s, &ff, dt_s, integrate && holding)
    }

    /// Thrust vector for an acceleration command, with tilt and vertical limits, turned
    /// into a reference attitude with heading `yaw_rad` and a collective thrust.
    pub fn thrust_setpoint(
        &self,
        accel_ned_m_s2: &Vector3<f64>,
        yaw_rad: f64,
        q_now: &UnitQuaternion<f64>,
    ) -> ThrustSetpoint {
        let lim = &self.limits;
        let mut acc = *accel_ned_m_s2;
        acc.z = acc.z.clamp(
            -lim.max_acc_z_m_s2,
            lim.max_acc_z_m_s2.min(0.8 * GRAVITY_M_S2),
        );
        // Specific force the rotors must produce: f = a − g.
        let mut f = acc - Vector3::new(0.0, 0.0, GRAVITY_M_S2);
        let horiz = (f.x * f.x + f.y * f.y).sqrt();
        let max_horiz = -f.z * lim.max_tilt_rad.tan();
        if horiz > max_horiz {
            // Keep the vertical part (altitude wins over horizontal) and shorten the rest.
            let s = max_horiz / horiz;
            f.x *= s;
            f.y *= s;
        }
        let q_ref = attitude_from_thrust(&f, yaw_rad);
        // Project onto the current body axis so a tilted vehicle does not sink or climb.
        let body_down = q_now * Vector3::z();
        let along = (-f).dot(&body_down).max(0.1 * GRAVITY_M_S2);
        ThrustSetpoint {
            q_ref,
            thrust_n: self.mass_kg * along,
            accel_ned_m_s2: f + Vector3::new(0.0, 0.0, GRAVITY_M_S2),
        }
    }
}

/// Reference attitude whose −z body axis points along the specific force `f_ned` and
/// whose heading is `yaw_rad`: the shortest arc of eq. 53, q' = (ẑ·u + |u|, ẑ × u),
/// taken in the heading frame and composed with the heading.
pub fn attitude_from_thrust(f_ned: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let q_yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad);
    // Desired body z (down) in the heading frame.
    let z_des = q_yaw.inverse() * (-f_ned);
    let n = z_des.norm();
    if n < 1e-9 {
        return q_yaw;
    }
    let u = z_des / n;
    let z = Vector3::z();
    let w = z.dot(&u) + 1.0;
    let v = z.cross(&u);
    let q_tilt = if w < 1e-9 {
        // Thrust straight down: roll over, the arc is not unique.
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
    } else {
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, v.x, v.y, v.z))
    };
    q_yaw * q_tilt
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctl() -> PositionLqr {
        PositionLqr::new(
            1.0,
            PositionWeights {
                q_pos: 9.0,
                q_vel: 10.0,
                r: 1.0,
            },
            PositionLimits {
                max_tilt_rad: 25f64.to_radians(),
                max_acc_z_m_s2: 4.0,
                i_gain: 0.0,
            },
        )
        .unwrap()
    }

    #[test]
    fn the_climb_pays_its_drag_by_feed_forward_and_only_the_climb() {
        let mut c = ctl();
        let v = Vector3::new(0.5, -0.3, -0.5);
        assert_eq!(c.drag_feed_forward(&v), Vector3::zeros());
        c.set_drag(0.25);
        // 0.25 N per m/s on 1 kg climbing at 0.5 m/s: 0.125 m/s² more upward (NED −z).
        let ff = c.drag_feed_forward(&v);
        assert_eq!((ff.x, ff.y), (0.0, 0.0));
        assert!((ff.z + 0.125).abs() < 1e-12, "{ff}");
        for bad in [f64::NAN, f64::INFINITY, -1.0] {
            c.set_drag(bad);
            assert_eq!(c.drag_feed_forward(&v), Vector3::zeros(), "{bad}");
        }
    }

    #[test]
    fn the_integrator_learns_while_the_setpoint_holds_and_keeps_its_value_through_a_move_or_turn() {
        let mut c = ctl();
        c.set_limits(PositionLimits {
            i_gain: 0.5,
            ..c.limits
        });
        // 3 cm behind a setpoint moving north at 0.5 m/s: inside the integrator's window.
        let lag = Vector3::new(-0.03, 0.0, 0.0);
        let (v_sp, still) = (Vector3::new(0.5, 0.0, 0.0), Vector3::zeros());
        let z = Vector3::zeros();
        let first = c.track(&lag, &z, &v_sp, &z, 0.0, 0.001, true);
        for _ in 0..2000 {
            c.track(&lag, &z, &v_sp, &z, 0.0, 0.001, true);
        }
        let moving = c.track(&lag, &z, &v_sp, &z, 0.0, 0.001, true);
        assert!(
            (moving - first).norm() < 1e-12,
            "wound up in a move: {first} → {moving}"
        );
        let first = c.track(&lag, &z, &still, &z, 0.0, 0.001, true);
        for _ in 0..2000 {
            c.track(&lag, &z, &still, &z, 0.0, 0.001, true);
        }
        let held = c.track(&lag, &z, &still, &z, 0.0, 0.001, true);
        // i_gain · 3 cm · 2 s of integration.
        let expect = c.limits.i_gain * 0.03 * 2.0;
        assert!(
            ((held - first).x - expect).abs() < 0.05 * expect,
            "held: {first} → {held}, expected +{expect} north"
        );
        // Held still but turning at 40 °/s: kept, as through a move.
        let turn = 40f64.to_radians();
        for _ in 0..2000 {
            c.track(&lag, &z, &still, &z, turn, 0.001, true);
        }
        let turned = c.track(&lag, &z, &still, &z, turn, 0.001, true);
        assert!(
            (turned - held).norm() < 0.01 * expect,
            "wound up in a turn: {held} → {turned}"
        );
    }

    #[test]
    fn double_integrator_gains_match_closed_form_and_are_overdamped() {
        let (kp, kv) = ctl().gains();
        // k_p = sqrt(q_p/r); k_v = sqrt(q_v/r + 2 k_p m).
        assert!((kp - 3.0).abs() < 1e-9, "{kp}");
        assert!((kv - 4.0).abs() < 1e-9, "{kv}");
        let zeta = kv / (2.0 * kp.sqrt());
        assert!(zeta > 1.1, "damping {zeta}: the poles must be real");
    }

    #[test]
    fn hover_thrust_is_weight_and_level() {
        let c = ctl();
        let sp = c.thrust_setpoint(&Vector3::zeros(), 0.0, &UnitQuaternion::identity());
        assert!((sp.thrust_n - GRAVITY_M_S2).abs() < 1e-9);
        assert!(sp.q_ref.angle() < 1e-12);
    }

    #[test]
    fn north_acceleration_pitches_nose_down_at_any_heading() {
        let c = ctl();
        for yaw_deg in [0.0_f64, 90.0, 170.0, 180.0] {
            let yaw = yaw_deg.to_radians();
            let sp = c.thrust_setpoint(
                &Vector3::new(1.0, 0.0, 0.0),
                yaw,
                &UnitQuaternion::identity(),
            );
            // Thrust (−z body) must lean north.
            let thrust_dir = sp.q_ref * -Vector3::z();
            assert!(
                thrust_dir.x > 0.09 && thrust_dir.y.abs() < 1e-9,
                "{thrust_dir}"
            );
            let (_, _, got_yaw) = sp.q_ref.euler_angles();
            let d = (got_yaw - yaw).rem_euclid(std::f64::consts::TAU);
            // The shortest-arc tilt about a diagonal axis moves the ZYX yaw by a second-order amount.
            assert!(
                d < 1e-3 || (std::f64::consts::TAU - d) < 1e-3,
                "yaw {yaw_deg}: {got_yaw}"
            );
        }
    }

    #[test]
    fn a_stiff_loop_approaches_a_far_step_within_the_limits_without_overshoot() {
        // The stiff weights of params/mocap.toml: a 1 m error alone would ask 7 m/s², past
        // the 25° tilt's 4.6 m/s²; saturated, that flew 53 % past a 1 m step in process.
        let mut c = PositionLqr::new(
            1.0,
            PositionWeights {
                q_pos: 49.0,
                q_vel: 30.0,
                r: 1.0,
            },
            ctl().limits,
        )
        .unwrap();
        let tilt_acc = GRAVITY_M_S2 * 25f64.to_radians().tan();
        // Far away it asks for the speed it can brake from at half the limits: k_p/k_v is
        // 7/6.63, so 2.16 m/s level and 1.89 m/s vertically.
        let (kp, kv) = c.gains();
        let far = c.accel_command(
            &Vector3::new(-100.0, 0.0, 100.0),
            &Vector3::new(0.5 * tilt_acc * kv / kp, 0.0, -2.0 * kv / kp),
            &Vector3::zeros(),
            0.001,
            false,
        );
        assert!(far.norm() < 1e-9, "{far}");
        // A double integrator under the tilt and vertical limits, 1 m north and 1 m up.
        let (mut p, mut v) = (Vector3::zeros(), Vector3::<f64>::zeros());
        let goal = Vector3::new(1.0, 0.0, -1.0);
        let (mut peak_n, mut peak_up) = (0.0f64, 0.0f64);
        for _ in 0..10_000 {
            let mut a = c.accel_command(&(p - goal), &v, &Vector3::zeros(), 0.001, false);
            let h = a.xy().norm();
            if h > tilt_acc {
                a.x *= tilt_acc / h;
                a.y *= tilt_acc / h;
            }
            a.z = a.z.clamp(-4.0, 4.0);
            v += a * 0.001;
            p += v * 0.001;
            peak_n = peak_n.max(p.x);
            peak_up = peak_up.max(-p.z);
        }
        assert!(
            peak_n < 1.001 && peak_up < 1.001,
            "peaks {peak_n} {peak_up}"
        );
        assert!((p - goal).norm() < 1e-3, "{p}");
        // And from 20 m away, at its bounded speed.
        let (mut p, mut v) = (Vector3::zeros(), Vector3::<f64>::zeros());
        let goal = Vector3::new(20.0, 0.0, 0.0);
        let (mut peak, mut top) = (0.0f64, 0.0f64);
        for _ in 0..30_000 {
            let mut a = c.accel_command(&(p - goal), &v, &Vector3::zeros(), 0.001, false);
            let h = a.xy().norm();
            if h > tilt_acc {
                a.x *= tilt_acc / h;
                a.y *= tilt_acc / h;
            }
            v += a * 0.001;
            p += v * 0.001;
            peak = peak.max(p.x);
            top = top.max(v.x);
        }
        assert!(peak < 20.001 && (p - goal).norm() < 1e-3, "{peak} {p}");
        assert!(
            (top - 0.5 * tilt_acc * kv / kp).abs() < 0.01,
            "top speed {top}"
        );
    }

    #[test]
    fn tilt_is_limited() {
        let c = ctl();
        let sp = c.thrust_setpoint(
            &Vector3::new(50.0, 0.0, 0.0),
            0.0,
            &UnitQuaternion::identity(),
        );
        assert!(
            (sp.q_ref.angle() - 25f64.to_radians()).abs() < 1e-9,
            "{}",
            sp.q_ref.angle().to_degrees()
        );
    }
}
