//! The offboard microservice: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT
//! and SET_ATTITUDE_TARGET into the core's offboard stream, through the one frame
//! conversion (`link_protocol::setpoint`, `frame`); a setpoint the vehicle cannot fly is
//! refused by name in a STATUSTEXT (these messages have no ACK), at most once per reason
//! every few seconds, since senders stream them at 10-50 Hz. Also ATTITUDE_TARGET, which
//! echoes an attitude setpoint being flown, and the words of the loss failsafe.

use super::Services;
use crate::flight::{Event, FlightCore, Mode, OffboardSetpoint};
use link_protocol::setpoint::{self, SetpointError};
use mavlink::dialects::common::*;
use nalgebra::Vector3;

/// Least wall time between two STATUSTEXTs for the same refused kind of setpoint, µs.
const REFUSAL_TEXT_INTERVAL_US: u64 = 5_000_000;

/// The link's side of the stream: which refusal was said last, and when (wall clock).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct State {
    said: Option<(&'static str, SetpointError, u64)>,
}

impl Services {
    /// An offboard setpoint addressed to this vehicle; `false` for other messages. Setpoints
    /// for other systems are not ours and are ignored.
    pub(super) fn handle_offboard(
        &mut self,
        core: &mut FlightCore,
        msg: &MavMessage,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        let r = self.frame_reference(core);
        let (what, sp) = match msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                if !super::header_target_ok(m.target_system) {
                    return true;
                }
                let sp = setpoint::local_target(m, &r).map(OffboardSetpoint::Target);
                ("SET_POSITION_TARGET_LOCAL_NED", sp)
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => {
                if !super::header_target_ok(m.target_system) {
                    return true;
                }
                let sp = setpoint::global_target(m, &r).map(OffboardSetpoint::Target);
                ("SET_POSITION_TARGET_GLOBAL_INT", sp)
            }
            MavMessage::SET_ATTITUDE_TARGET(m) => {
                if !super::header_target_ok(m.target_system) {
                    return true;
                }
                let sp = setpoint::attitude_target(m).map(|t| match t {
                    setpoint::AttitudeTarget::Attitude(a) => OffboardSetpoint::Attitude(a),
                    setpoint::AttitudeTarget::Rates(r) => OffboardSetpoint::Rates(r),
                });
                ("SET_ATTITUDE_TARGET", sp)
            }
            _ => return false,
        };
        match sp {
            Ok(sp) => core.offboard_setpoint(sp, wall_us),
            Err(e) => self.setpoint_refused(what, e, wall_us, out),
        }
        true
    }

    fn setpoint_refused(
        &mut self,
        what: &'static str,
        e: SetpointError,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let repeat = self.offboard.said.is_some_and(|(w, said, t)| {
            w == what && said == e && wall_us.saturating_sub(t) < REFUSAL_TEXT_INTERVAL_US
        });
        if repeat {
            return;
        }
        self.offboard.said = Some((what, e, wall_us));
        self.statustext(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("{what} refused: {e}"),
            out,
        );
    }

    /// Hands the core the wall clock the stream's loss is timed on; before each poll's
    /// events.
    pub(super) fn poll_offboard(&self, core: &mut FlightCore, wall_us: u64) {
        core.set_offboard_clock(wall_us);
    }
}

/// The loss failsafe's words.
pub fn event_text(core: &FlightCore, e: &Event) -> Option<(MavSeverity, String)> {
    let Event::OffboardLost(wanted, now) = *e else {
        return None;
    };
    let loss_s = core.params().get(params::Param::COM_OF_LOSS_T);
    let flies = protocol_mode_name(now);
    let text = if now == Mode::Idle {
        format!("Offboard setpoints lost for {loss_s:.1} s (COM_OF_LOSS_T): on the ground, Hold")
    } else if flies == wanted.as_str() {
        format!("Failsafe: offboard setpoints lost for {loss_s:.1} s (COM_OF_LOSS_T), {flies}")
    } else {
        format!(
            "Failsafe: offboard setpoints lost for {loss_s:.1} s (COM_OF_LOSS_T), {} unavailable, {flies}",
            wanted.as_str()
        )
    };
    Some((MavSeverity::MAV_SEVERITY_CRITICAL, text))
}

fn protocol_mode_name(mode: Mode) -> &'static str {
    link_protocol::mode_name(crate::link::px4_mode::custom_mode(mode))
}

/// ATTITUDE_TARGET while Offboard flies an attitude setpoint; `None` otherwise (the
/// position controller's target is POSITION_TARGET_LOCAL_NED).
pub fn attitude_target(core: &FlightCore, time_boot_ms: u32) -> Option<MavMessage> {
    if !core.offboard_flies_attitude() {
        return None;
    }
    let t = core.telemetry();
    let q = t.q_ref.into_inner();
    let max_n = core.max_thrust_n();
    // A rate setpoint's rates are what it flies; an attitude setpoint's are not set.
    let (rates, type_mask) = match core.offboard_rates() {
        Some(w) => (w, AttitudeTargetTypemask::empty()),
        None => (
            Vector3::zeros(),
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ),
    };
    Some(MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        body_roll_rate: rates.x as f32,
        body_pitch_rate: rates.y as f32,
        body_yaw_rate: rates.z as f32,
        thrust: (t.thrust_n / max_n).clamp(0.0, 1.0) as f32,
        type_mask,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::core;
    use link_protocol::{px4, RefusalReason};
    use mavlink::MavHeader;

    const API: MavHeader = MavHeader {
        system_id: 245,
        component_id: 190,
        sequence: 0,
    };

    fn position_ned(target_system: u8, bits: u16) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::from_bits_truncate(bits),
            z: -2.5,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        })
    }

    use crate::link::services::test_support::texts;

    fn set_mode_offboard(s: &mut Services, c: &mut FlightCore, wall_us: u64) -> Vec<MavMessage> {
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            param1: 1.0,
            param2: px4::MAIN_OFFBOARD as f32,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        });
        let mut out = vec![];
        s.handle(c, &API, &cmd, wall_us, wall_us, &mut out);
        out
    }

    fn ack(out: &[MavMessage]) -> (MavResult, i32) {
        out.iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.result_param2)),
                _ => None,
            })
            .unwrap()
    }

    #[test]
    fn offboard_mode_is_refused_with_its_reason_until_a_stream_runs() {
        let (mut s, mut c) = (Services::new(), core());
        let out = set_mode_offboard(&mut s, &mut c, 0);
        assert_eq!(
            ack(&out),
            (
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                RefusalReason::NoSetpointStream.code()
            )
        );
        assert_eq!(
            texts(&out).concat(),
            "Offboard denied: no setpoint stream (send setpoints faster than 2 Hz first)"
        );
        // Setpoints for another system are not ours: still no stream.
        let mut out = vec![];
        let global = |target_system| {
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
                target_system,
                coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_INT,
                type_mask: PositionTargetTypemask::from_bits_truncate(0x09C7),
                ..SET_POSITION_TARGET_GLOBAL_INT_DATA::DEFAULT
            })
        };
        let attitude = |target_system| {
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                target_system,
                q: [1.0, 0.0, 0.0, 0.0],
                thrust: 0.5,
                type_mask: AttitudeTargetTypemask::from_bits_truncate(7),
                ..SET_ATTITUDE_TARGET_DATA::DEFAULT
            })
        };
        for k in 0..12u64 {
            for msg in [position_ned(7, 0x09F8), global(7), attitude(7)] {
                s.handle(&mut c, &API, &msg, 0, k * 50_000, &mut out);
            }
        }
        assert_eq!(c.offboard_stream(), None);
        // Each kind, to us, makes a stream.
        for msg in [global(1), attitude(1)] {
            let mut c = core();
            s.handle(&mut c, &API, &msg, 0, 0, &mut out);
            assert!(c.offboard_stream().is_some(), "{msg:?}");
        }
        assert!(out.is_empty(), "{out:?}");
        let out = set_mode_offboard(&mut s, &mut c, 600_000);
        assert_eq!(ack(&out).1, RefusalReason::NoSetpointStream.code());
        // 12 at 20 Hz to us: the stream is there, and the refusal is now the estimate.
        let mut out = vec![];
        for k in 12..24u64 {
            s.handle(
                &mut c,
                &API,
                &position_ned(1, 0x09F8),
                0,
                k * 50_000,
                &mut out,
            );
        }
        assert!(out.is_empty(), "{out:?}");
        assert!(c.offboard_stream().unwrap().1.unwrap() > 19.0);
        let out = set_mode_offboard(&mut s, &mut c, 24 * 50_000);
        assert_eq!(ack(&out).0, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        assert!(
            texts(&out)
                .concat()
                .starts_with("Offboard denied: no position estimate"),
            "{:?}",
            texts(&out)
        );
    }

    #[test]
    fn a_setpoint_it_cannot_fly_is_refused_by_name_once_per_reason_and_interval() {
        let (mut s, mut c) = (Services::new(), core());
        let force = position_ned(1, 0b1110_0011_1111);
        let mut out = vec![];
        for k in 0..20u64 {
            s.handle(&mut c, &API, &force, 0, k * 50_000, &mut out);
        }
        // Once in 1 s of 20 Hz (STATUSTEXT in 50-character chunks).
        assert_eq!(
            texts(&out).concat(),
            "SET_POSITION_TARGET_LOCAL_NED refused: force setpoints (FORCE_SET) are not supported"
        );
        assert_eq!(c.offboard_stream(), None, "a refused setpoint is no stream");
        // Another reason is said at once; the same one again after 5 s.
        out.clear();
        // Neither an attitude nor a rate.
        let rates = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            target_system: 1,
            type_mask: AttitudeTargetTypemask::from_bits_truncate(0b1000_0111),
            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
        });
        s.handle(&mut c, &API, &rates, 0, 1_000_000, &mut out);
        s.handle(&mut c, &API, &force, 0, 1_100_000, &mut out);
        s.handle(&mut c, &API, &force, 0, 6_200_000, &mut out);
        assert_eq!(
            texts(&out).concat(),
            [
                "SET_ATTITUDE_TARGET refused: the type mask ignores the attitude and every body rate",
                "SET_POSITION_TARGET_LOCAL_NED refused: force setpoints (FORCE_SET) are not supported",
                "SET_POSITION_TARGET_LOCAL_NED refused: force setpoints (FORCE_SET) are not supported",
            ]
            .concat()
        );
        // ATTITUDE_TARGET only while an attitude is flown in Offboard.
        assert_eq!(attitude_target(&c, 0), None);
    }

    #[test]
    fn the_loss_failsafe_names_the_action_and_what_it_flies() {
        let c = core();
        use crate::flight::OffboardLossAction as A;
        let said = |e| event_text(&c, &e).unwrap().1;
        assert_eq!(
            said(Event::OffboardLost(A::Position, Mode::Position)),
            "Failsafe: offboard setpoints lost for 1.0 s (COM_OF_LOSS_T), Position"
        );
        assert_eq!(
            said(Event::OffboardLost(A::Position, Mode::Hold)),
            "Failsafe: offboard setpoints lost for 1.0 s (COM_OF_LOSS_T), Position unavailable, Hold"
        );
        assert_eq!(
            said(Event::OffboardLost(A::Land, Mode::Idle)),
            "Offboard setpoints lost for 1.0 s (COM_OF_LOSS_T): on the ground, Hold"
        );
        assert_eq!(event_text(&c, &Event::Landed), None);
    }
}
