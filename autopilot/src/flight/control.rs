//! Control: the setpoint into collective thrust and body torques (the attitude and
//! position LQRs), the output guard, the heading slew, and the mix into motor pulses with
//! the learned thrust scale and the pack-voltage scale.

use super::config::TickParams;
use super::types::{yaw_of, Setpoint, Vertical};
use crate::bringup::battery::BatteryState;
use crate::control::attitude::AttitudeLqr;
use crate::control::mixer::Mixer;
use crate::control::position::PositionLqr;
use crate::control::thrust_scale::{Freeze, LearnGate, Outcome, ThrustSample, ThrustScale};
use crate::mission::PositionTarget;
use crate::safety::finite::{self, Stage};
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use params::GRAVITY_M_S2;

/// What the control stage reads of the vehicle this tick.
#[derive(Clone, Copy, Debug)]
pub struct ControlInput {
    pub attitude: UnitQuaternion<f64>,
    pub rate_rad_s: Vector3<f64>,
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub dt_s: f64,
    pub airborne: bool,
    pub mass_kg: f64,
    /// The horizontal filter's accelerometer bias, NED, m/s² (`Navigator::accel_bias_ne_m_s2`).
    pub accel_bias_ne_m_s2: Vector2<f64>,
    /// The target flown last tick: kept while there is no setpoint.
    pub last_target: PositionTarget,
}

/// The most of the horizontal filter's bias asked for on top of the command, m/s² (PX4's
/// EKF2_ABL_LIM default, 2.3° of tilt): a bias learned from a bad fix cannot tilt it far.
const BIAS_FEED_FORWARD_LIMIT_M_S2: f64 = 0.4;

/// The filter's bias as fed forward: limited in length, and none if it is not finite.
fn bias_feed_forward(b: Vector2<f64>) -> Vector2<f64> {
    let n = b.norm();
    if !n.is_finite() {
        Vector2::zeros()
    } else if n > BIAS_FEED_FORWARD_LIMIT_M_S2 {
        b * (BIAS_FEED_FORWARD_LIMIT_M_S2 / n)
    } else {
        b
    }
}

/// The controllers' output before mixing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput {
    pub thrust_n: f64,
    pub torque_n_m: Vector3<f64>,
    pub q_ref: UnitQuaternion<f64>,
    pub target: PositionTarget,
}

/// The mixer's pulses and whether any motor hit a bound.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mixed {
    pub pw_us: [f64; 4],
    pub saturated: bool,
}

pub struct Control {
    pub att: AttitudeLqr,
    pub pos: PositionLqr,
    pub mixer: Mixer,
    /// Real thrust per commanded thrust, learned in flight.
    pub thrust_scale: ThrustScale,
    /// Heading of the setpoint after the slew limits and its rate, rad and rad/s.
    yaw_sp_rad: Option<(f64, f64)>,
    /// The collective thrust sent to the mixer last tick, N.
    last_thrust_cmd_n: f64,
    /// When the attitude gain in use was solved, µs.
    att_gain_since_us: u64,
    /// Last tick's learner was out of its band: the alarm is raised when it starts.
    scale_out_of_band: bool,
    /// The drop freeze was announced (it lasts until the next arming).
    scale_drop_said: bool,
}

/// What the thrust-scale learner needs the core to act on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScaleAlarm {
    /// The ratio asked for this scale, outside the band: the named failsafe.
    OutOfBand(f64),
    /// A drop faster than a battery sags: frozen (a motor fault suspected).
    Dropped,
}

impl Control {
    pub fn new(att: AttitudeLqr, pos: PositionLqr, mixer: Mixer) -> Self {
        Control {
            att,
            pos,
            mixer,
            thrust_scale: ThrustScale::default(),
            yaw_sp_rad: None,
            last_thrust_cmd_n: 0.0,
            att_gain_since_us: 0,
            scale_out_of_band: false,
            scale_drop_said: false,
        }
    }

    /// Forgets the heading slew: the next position setpoint starts it from the vehicle.
    pub fn restart_yaw_slew(&mut self) {
        self.yaw_sp_rad = None;
    }

    pub fn reset_integrators(&mut self) {
        self.att.reset_integrator();
        self.pos.reset_integrator();
    }

    /// Starts the thrust scale afresh at arming: a scale learned on a bad flight must
    /// not start the next take-off at the wrong thrust.
    pub fn arm(&mut self) {
        self.thrust_scale.arm(None);
        self.scale_out_of_band = false;
        self.scale_drop_said = false;
    }

    /// Learns the thrust scale from last tick's command and this tick's specific force,
    /// only in flight (take-off detected, no landing since) and unsaturated; an alarm the
    /// first tick it is raised.
    pub fn learn_thrust_scale(
        &mut self,
        specific_force_z_m_s2: f64,
        mass_kg: f64,
        dt_s: f64,
        in_flight: bool,
        saturated: bool,
    ) -> Option<ScaleAlarm> {
        let sample = ThrustSample {
            commanded_n: self.last_thrust_cmd_n,
            specific_force_z_body_m_s2: specific_force_z_m_s2,
            mass_kg,
            dt_s,
        };
        let gate = LearnGate {
            in_flight,
            saturated,
            killed: false,
            motor_fault: false,
        };
        let outcome = self.thrust_scale.learn(&sample, &gate);
        let was_out = std::mem::replace(
            &mut self.scale_out_of_band,
            matches!(outcome, Outcome::OutOfBand { .. }),
        );
        match outcome {
            Outcome::OutOfBand { wanted } if !was_out => Some(ScaleAlarm::OutOfBand(wanted)),
            Outcome::Frozen(Freeze::ThrustDropped) if !self.scale_drop_said => {
                self.scale_drop_said = true;
                Some(ScaleAlarm::Dropped)
            }
            _ => None,
        }
    }

    /// The thrust, torques and targets that fly `setpoint`; with none, zero at the
    /// vehicle's attitude and last tick's target.
    pub fn run(
        &mut self,
        setpoint: Option<&Setpoint>,
        v: &ControlInput,
        tick: &TickParams,
    ) -> ControlOutput {
        let (q, rate, dt_s, airborne) = (v.attitude, v.rate_rad_s, v.dt_s, v.airborne);
        match setpoint.copied() {
            None => ControlOutput {
                thrust_n: 0.0,
                torque_n_m: Vector3::zeros(),
                q_ref: q,
                target: v.last_target,
            },
            Some(Setpoint::Position(mut t)) => {
                // Slew the heading with rate and acceleration limits: a yaw step would saturate
                // the small yaw authority, lag, and overshoot.
                let (yaw_sp, yaw_rate) = self.slew_yaw(t.yaw_rad, yaw_of(&q), dt_s, tick);
                t.yaw_rad = yaw_sp;
                let acc = self.pos.track(
                    &(v.pos_ned_m - t.pos_ned_m),
                    &(v.vel_ned_m_s - t.vel_ned_m_s),
                    &t.vel_ned_m_s,
                    &t.acc_ned_m_s2,
                    yaw_rate,
                    dt_s,
                    airborne,
                );
                // The acceleration the estimate would show beyond the true one: asked for on
                // top, the true one is the command's (the bias turns with the heading, which
                // the integrator's NED value cannot).
                let b = bias_feed_forward(v.accel_bias_ne_m_s2);
                let acc = acc + Vector3::new(b.x, b.y, 0.0);
                let ts = self.pos.thrust_setpoint(&acc, t.yaw_rad, &q);
                let yaw_rate_ref = ts.q_ref.inverse() * Vector3::new(0.0, 0.0, yaw_rate);
                let torque = self
                    .att
                    .update(&q, &rate, &ts.q_ref, &yaw_rate_ref, dt_s, airborne);
                ControlOutput {
                    thrust_n: ts.thrust_n,
                    torque_n_m: torque,
                    q_ref: ts.q_ref,
                    target: t,
                }
            }
            Some(Setpoint::AttitudeAltitude { q_ref, alt_m }) => {
                let z_err = Vector3::new(0.0, 0.0, v.pos_ned_m.z + alt_m);
                let vz_err = Vector3::new(0.0, 0.0, v.vel_ned_m_s.z);
                let acc =
                    self.pos
                        .accel_command(&z_err, &vz_err, &Vector3::zeros(), dt_s, airborne);
                let torque = self
                    .att
                    .update(&q, &rate, &q_ref, &Vector3::zeros(), dt_s, airborne);
                let mut t = PositionTarget::hold(v.pos_ned_m, yaw_of(&q_ref));
                t.pos_ned_m.z = -alt_m;
                ControlOutput {
                    thrust_n: tilted_thrust_n(v.mass_kg, acc.z, &q),
                    torque_n_m: torque,
                    q_ref,
                    target: t,
                }
            }
            Some(Setpoint::Manual {
                q_ref,
                yaw_rate_rad_s,
                vertical,
            }) => {
                // The heading slew belongs to the position path; start it afresh from here.
                self.yaw_sp_rad = None;
                let yaw_rate_ref = q_ref.inverse() * Vector3::new(0.0, 0.0, yaw_rate_rad_s);
                let torque = self
                    .att
                    .update(&q, &rate, &q_ref, &yaw_rate_ref, dt_s, airborne);
                let mut t = PositionTarget::hold(v.pos_ned_m, yaw_of(&q_ref));
                let thrust_n = match vertical {
                    Vertical::Thrust(n) => n,
                    Vertical::Climb {
                        z_sp_m,
                        climb_m_s,
                        climb_acc_m_s2,
                    } => {
                        let z_err = Vector3::new(0.0, 0.0, v.pos_ned_m.z - z_sp_m);
                        let vz_err = Vector3::new(0.0, 0.0, v.vel_ned_m_s.z + climb_m_s);
                        let climb = Vector3::new(0.0, 0.0, -climb_m_s);
                        let acc = self.pos.accel_command(
                            &z_err,
                            &vz_err,
                            &(Vector3::new(0.0, 0.0, -climb_acc_m_s2)
                                + self.pos.drag_feed_forward(&climb)),
                            dt_s,
                            airborne,
                        );
                        t.pos_ned_m.z = z_sp_m;
                        t.vel_ned_m_s.z = -climb_m_s;
                        tilted_thrust_n(v.mass_kg, acc.z, &q)
                    }
                };
                ControlOutput {
                    thrust_n,
                    torque_n_m: torque,
                    q_ref,
                    target: t,
                }
            }
        }
    }

    /// The output guard before mixing: a non-finite thrust or torque resets the
    /// integrators that may have stored it, and the tick flies level-neutral at hover.
    pub fn guard_output(&mut self, out: &mut ControlOutput, hover_n: f64) -> Option<Stage> {
        let thrust_bad = !out.thrust_n.is_finite();
        let torque_bad = !finite::finite3(&out.torque_n_m);
        if !(thrust_bad || torque_bad) {
            return None;
        }
        self.reset_integrators();
        out.torque_n_m = Vector3::zeros();
        if thrust_bad {
            out.thrust_n = hover_n;
            return Some(Stage::Thrust);
        }
        Some(Stage::Torque)
    }

    /// Notes whether this tick re-solved the attitude gain; its age in s at `now_us`.
    pub fn attitude_gain_age_s(&mut self, now_us: u64) -> f64 {
        if self.att.stale_ticks() == 0 {
            self.att_gain_since_us = now_us;
        }
        now_us.saturating_sub(self.att_gain_since_us) as f64 * 1e-6
    }

    /// The motor pulses for `out`. Thrust and torques both come from the rotors' thrust, so
    /// both get the learned scale (MPC_USE_HTE) and the voltage scale.
    pub fn mix(&mut self, out: &ControlOutput, tick: &TickParams, volts_scale: f64) -> Mixed {
        let learned = if tick.use_thrust_scale {
            self.thrust_scale.scale()
        } else {
            1.0
        };
        let scale = learned * volts_scale;
        let cmd_n = out.thrust_n / scale;
        // The learner sees what the rotors should give at this voltage, so it learns only
        // what the voltage does not explain.
        self.last_thrust_cmd_n = cmd_n * volts_scale;
        let m = self.mixer.mix(cmd_n, &(out.torque_n_m / scale));
        Mixed {
            pw_us: m.pw_us,
            saturated: m.saturated,
        }
    }

    /// Nothing went to the mixer this tick (disarmed, or armed at idle).
    pub fn no_thrust_command(&mut self) {
        self.last_thrust_cmd_n = 0.0;
    }

    /// Moves the heading setpoint toward `target_rad` at most at MIS_YAW_RATE, speeding up
    /// and braking at MIS_YAW_ACC, so it arrives without overshoot. Returns (yaw, rate).
    fn slew_yaw(
        &mut self,
        target_rad: f64,
        yaw_now_rad: f64,
        dt_s: f64,
        tick: &TickParams,
    ) -> (f64, f64) {
        let (rate_max, acc_max) = (tick.yaw_rate_rad_s, tick.yaw_acc_rad_s2);
        let (yaw, rate) = self.yaw_sp_rad.unwrap_or((yaw_now_rad, 0.0));
        let err = super::types::wrap_pi(target_rad - yaw);
        // The fastest rate from which the setpoint can still stop at the target.
        let wanted = err.signum() * rate_max.min((2.0 * acc_max * err.abs()).sqrt());
        let dv = acc_max * dt_s;
        let rate = rate + (wanted - rate).clamp(-dv, dv);
        let step = rate * dt_s;
        // Land exactly on the target rather than dither around it.
        let (yaw, rate) = if step.abs() >= err.abs() && (wanted - rate).abs() <= dv {
            (target_rad, 0.0)
        } else {
            (super::types::wrap_pi(yaw + step), rate)
        };
        self.yaw_sp_rad = Some((yaw, rate));
        (yaw, rate)
    }
}

/// The collective thrust that gives vertical acceleration `acc_z_m_s2` (NED) at tilt `q`,
/// N; the tilt correction is capped at 60° so a tumble cannot ask for unbounded thrust.
fn tilted_thrust_n(mass_kg: f64, acc_z_m_s2: f64, q: &UnitQuaternion<f64>) -> f64 {
    let body_down_z = (q * Vector3::z()).z.max(0.5);
    mass_kg * (GRAVITY_M_S2 - acc_z_m_s2) / body_down_z
}

/// Rotor thrust at the measured pack voltage relative to the vehicle file's
/// (`battery.thrust_ref_v`): thrust goes with the square of the voltage. 1 without a
/// power monitor or with MC_BAT_SCALE_EN off; bounded so a bad reading cannot run away.
pub fn voltage_thrust_scale(battery: Option<&BatteryState>, enabled: bool, ref_v: f64) -> f64 {
    match battery {
        Some(b) if enabled && b.voltage_v.is_finite() && b.voltage_v > 0.0 => {
            (b.voltage_v / ref_v).powi(2).clamp(0.5, 1.5)
        }
        _ => 1.0,
    }
}
