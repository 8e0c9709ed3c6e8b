//! The command microservice: COMMAND_LONG and COMMAND_INT, each answered by one
//! COMMAND_ACK. A refusal also goes out as STATUSTEXT with the reason.

use super::telemetry::{autopilot_version, protocol_version};
use super::{header_target_ok, Services};
use crate::flight::{Command, FlightCore, Refusal, RefusalKind};
use crate::link::manual_control;
use crate::link::raw::RawCommandAck;
use crate::mission::{PositionTarget, SpeedChange, YawDirection};
use link_protocol::frame::{self, FrameError};
use link_protocol::{self as protocol, ModeRequest, RefusalReason, FORCE_ARM_DISARM};
use mavlink::dialects::common::*;
use mavlink::MessageData;

/// COMMAND_ACK; a refusal carries its code in result_param2 (0 otherwise).
fn cmd_ack(
    command: MavCmd,
    result: MavResult,
    why: Option<RefusalReason>,
    to: (u8, u8),
) -> MavMessage {
    let refused = matches!(
        result,
        MavResult::MAV_RESULT_DENIED | MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: why.filter(|_| refused).map_or(0, RefusalReason::code),
        target_system: to.0,
        target_component: to.1,
    })
}

/// The answer to a command id the dialect does not know (hand-encoded by the glue).
pub(super) fn unsupported_ack(command: u16, to: (u8, u8)) -> RawCommandAck {
    RawCommandAck {
        command,
        result: MavResult::MAV_RESULT_UNSUPPORTED,
        target_system: to.0,
        target_component: to.1,
    }
}

/// A resend (`confirmation` > 0) of the last command, this soon after it, is answered
/// with the first ACK and not run again, µs: its ACK was lost, and running a take-off
/// twice would refuse the second ("already flying") though the first worked.
const RESEND_WINDOW_US: u64 =
    protocol::timing::COMMAND_TIMEOUT_US * (protocol::timing::COMMAND_RETRIES as u64 + 2);

/// The last state-changing command and the ACK it got.
#[derive(Clone, Debug)]
pub(super) struct LastCommand {
    from: (u8, u8),
    command: MavCmd,
    params: [u32; 7],
    ack: MavMessage,
    wall_us: u64,
}

/// Commands that change the vehicle's state; requests for messages are simply answered again.
fn changes_state(command: MavCmd) -> bool {
    use MavCmd::*;
    matches!(
        command,
        MAV_CMD_COMPONENT_ARM_DISARM
            | MAV_CMD_NAV_TAKEOFF
            | MAV_CMD_NAV_LAND
            | MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MAV_CMD_MISSION_START
            | MAV_CMD_DO_SET_MODE
            | MAV_CMD_DO_REPOSITION
            | MAV_CMD_PREFLIGHT_CALIBRATION
            | MAV_CMD_DO_CHANGE_SPEED
            | MAV_CMD_CONDITION_YAW
            | MAV_CMD_DO_PAUSE_CONTINUE
            | MAV_CMD_DO_SET_MISSION_CURRENT
    )
}

impl Services {
    /// COMMAND_LONG and COMMAND_INT addressed to us; every one gets a COMMAND_ACK.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn handle_command(
        &mut self,
        core: &mut FlightCore,
        msg: &MavMessage,
        from: (u8, u8),
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        let (command, p, confirmation, int) = match msg {
            MavMessage::COMMAND_LONG(c) if header_target_ok(c.target_system) => (
                c.command,
                [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ],
                c.confirmation,
                None,
            ),
            MavMessage::COMMAND_INT(c) if header_target_ok(c.target_system) => (
                c.command,
                [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ],
                0,
                Some(c),
            ),
            _ => return false,
        };
        let params = p.map(f32::to_bits);
        if confirmation > 0 {
            if let Some(last) = &self.last_command {
                if last.from == from
                    && last.command == command
                    && last.params == params
                    && wall_us.saturating_sub(last.wall_us) < RESEND_WINDOW_US
                {
                    out.push(last.ack.clone());
                    return true;
                }
            }
        }
        self.refusal = None;
        let result = match (command, super::bench_cal::bench_calibration(&p)) {
            (MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, Some(super::bench_cal::BenchCal::Cancel)) => {
                // All zeros cancels whichever runs: a sensor calibration or an RC/ESC one.
                let sensor = self.preflight_calibration(core, p, from, out);
                let bench = self.command(core, command, p, int, from, now_us, out);
                if sensor == MavResult::MAV_RESULT_ACCEPTED {
                    sensor
                } else {
                    bench
                }
            }
            // Gyro, mag, accel and level (calibration.rs): IN_PROGRESS, then a final ACK.
            (MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, None) => {
                self.preflight_calibration(core, p, from, out)
            }
            // RC and ESC (bench_cal.rs) and every other command.
            _ => self.command(core, command, p, int, from, now_us, out),
        };
        let ack = cmd_ack(command, result, self.refusal.take(), from);
        if changes_state(command) {
            self.last_command = Some(LastCommand {
                from,
                command,
                params,
                ack: ack.clone(),
                wall_us,
            });
        }
        out.push(ack);
        true
    }

    pub(super) fn refusal(&mut self, r: &Refusal, out: &mut Vec<MavMessage>) -> MavResult {
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &r.to_string(), out);
        self.refusal = Some(r.code());
        match r.kind {
            RefusalKind::Denied => MavResult::MAV_RESULT_DENIED,
            RefusalKind::NotNow => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        }
    }

    /// What the MAV_FRAMEs of an arriving position are measured from, now.
    pub(super) fn frame_reference(&self, core: &FlightCore) -> frame::Reference {
        let t = core.telemetry();
        frame::Reference {
            origin: self.home,
            home_ned_m: core.home_ned_m(),
            pos_ned_m: t.pos_ned_m,
            yaw_rad: t.attitude.euler_angles().2,
        }
    }

    /// A position in a frame the vehicle cannot fly is refused before the core sees it, so
    /// the vehicle keeps doing what it did: DENIED, or TEMPORARILY_REJECTED until home is
    /// known. (A frame number the dialect lacks never parses: the glue answers UNSUPPORTED.)
    fn frame_refused(
        &mut self,
        what: &str,
        e: &FrameError,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        self.statustext(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("{what} denied: {e}"),
            out,
        );
        match e {
            FrameError::NoHome(_) => {
                self.refusal = Some(RefusalReason::Other);
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            }
            _ => {
                self.refusal = Some(RefusalReason::BadParameter);
                MavResult::MAV_RESULT_DENIED
            }
        }
    }

    /// A command whose parameters mean nothing: DENIED, with the reason.
    fn bad_parameter(&mut self, what: &str, why: &str, out: &mut Vec<MavMessage>) -> MavResult {
        let r = Refusal::denied(RefusalReason::BadParameter, format!("{what} denied: {why}"));
        self.refusal(&r, out)
    }

    pub(super) fn run(
        &mut self,
        core: &mut FlightCore,
        cmd: Command,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        match core.command(cmd, now_us) {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(r) => self.refusal(&r, out),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn command(
        &mut self,
        core: &mut FlightCore,
        command: MavCmd,
        p: [f32; 7],
        int: Option<&COMMAND_INT_DATA>,
        from: (u8, u8),
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        use MavCmd::*;
        match command {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] >= 0.5 {
                    self.run(core, Command::Arm, now_us, out)
                } else if p[1] == FORCE_ARM_DISARM {
                    self.run(core, Command::Kill, now_us, out)
                } else {
                    self.run(core, Command::Disarm, now_us, out)
                }
            }
            MAV_CMD_NAV_TAKEOFF => {
                // COMMAND_LONG's param7 is an altitude above mean sea level (PX4), COMMAND_INT's
                // z one in its frame; NaN (or unknown home) means MIS_TAKEOFF_ALT.
                let frame = int.map_or(MavFrame::MAV_FRAME_GLOBAL, |c| c.frame);
                let r = self.frame_reference(core);
                let alt = match frame::to_local_ned(frame, f64::NAN, f64::NAN, p[6] as f64, &r) {
                    _ if !p[6].is_finite() => None,
                    Ok(target) => Some(r.home_ned_m.z - target.z).filter(|a| *a > 0.0),
                    Err(FrameError::NoHome(_)) => None,
                    Err(e) => return self.frame_refused("Takeoff", &e, out),
                };
                self.run(core, Command::Takeoff { alt_m: alt }, now_us, out)
            }
            MAV_CMD_NAV_LAND => self.run(core, Command::Land, now_us, out),
            MAV_CMD_NAV_RETURN_TO_LAUNCH => self.run(
                core,
                manual_control::mode_command(ModeRequest::Return),
                now_us,
                out,
            ),
            MAV_CMD_MISSION_START => self.run(core, Command::StartMission, now_us, out),
            MAV_CMD_DO_SET_MODE => {
                let (base, main, sub) = (p[0] as u8, p[1] as u8, p[2] as u8);
                let custom = base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() != 0;
                let req = if custom {
                    protocol::mode_request(main, sub)
                } else {
                    protocol::base_mode_request(base)
                };
                match req {
                    None => {
                        let name = if custom {
                            protocol::mode_name(protocol::px4::custom_mode(main, sub)).to_string()
                        } else {
                            format!("of base mode {base}")
                        };
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Mode {name} is not supported"),
                            out,
                        );
                        self.refusal = Some(RefusalReason::UnsupportedMode);
                        MavResult::MAV_RESULT_DENIED
                    }
                    // The core decides every mode request (Hold on the ground included).
                    Some(req) => self.run(core, manual_control::mode_command(req), now_us, out),
                }
            }
            MAV_CMD_DO_REPOSITION => {
                let Some(c) = int else {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "DO_REPOSITION needs COMMAND_INT",
                        out,
                    );
                    return MavResult::MAV_RESULT_COMMAND_INT_ONLY;
                };
                // x = y = 0 keeps the current setpoint's north and east, NaN z its height.
                let here = core.telemetry().target;
                let r = self.frame_reference(core);
                let pos = match frame::command_int_position(
                    c.frame,
                    c.x,
                    c.y,
                    c.z,
                    &here.pos_ned_m,
                    &r,
                ) {
                    Ok(pos) => pos,
                    Err(e) => return self.frame_refused("Reposition", &e, out),
                };
                let yaw = if c.param4.is_finite() {
                    (c.param4 as f64).to_radians()
                } else {
                    here.yaw_rad
                };
                self.run(
                    core,
                    Command::Reposition(PositionTarget::hold(pos, yaw)),
                    now_us,
                    out,
                )
            }
            MAV_CMD_DO_CHANGE_SPEED => match change_speed(&p) {
                Ok(cmd) => self.run(core, cmd, now_us, out),
                Err(why) => self.bad_parameter("Speed change", why, out),
            },
            MAV_CMD_CONDITION_YAW => match condition_yaw(&p) {
                Ok(cmd) => self.run(core, cmd, now_us, out),
                Err(why) => self.bad_parameter("Yaw", why, out),
            },
            // param1 the item; PX4 takes -1 as "no change", which there is nothing to do for.
            MAV_CMD_DO_SET_MISSION_CURRENT if p[0] == -1.0 => MavResult::MAV_RESULT_ACCEPTED,
            MAV_CMD_DO_SET_MISSION_CURRENT if p[0] >= 0.0 && p[0].fract() == 0.0 => {
                self.run(core, Command::SetMissionCurrent(p[0] as usize), now_us, out)
            }
            MAV_CMD_DO_SET_MISSION_CURRENT => {
                self.bad_parameter("Set current", "param1 must be an item number", out)
            }
            // param1: 0 pauses (holds where it is), 1 continues the paused mission.
            MAV_CMD_DO_PAUSE_CONTINUE => match p[0] {
                0.0 => self.run(core, Command::PauseContinue { resume: false }, now_us, out),
                1.0 => self.run(core, Command::PauseContinue { resume: true }, now_us, out),
                _ => self.bad_parameter(
                    "Pause/continue",
                    "param1 must be 0 (pause) or 1 (continue)",
                    out,
                ),
            },
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(autopilot_version());
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                out.push(protocol_version());
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_GET_HOME_POSITION => {
                match self.stream_message(core, HOME_POSITION_DATA::ID, now_us) {
                    Some(m) => {
                        out.push(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                }
            }
            MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                let msg = match id {
                    AUTOPILOT_VERSION_DATA::ID => Some(autopilot_version()),
                    PROTOCOL_VERSION_DATA::ID => Some(protocol_version()),
                    _ => self.stream_message(core, id, now_us),
                };
                match msg {
                    Some(m) => {
                        out.push(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None if self.tele.is_stream(id) => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    None => self.message_refused(
                        "REQUEST_MESSAGE",
                        id,
                        MavResult::MAV_RESULT_UNSUPPORTED,
                        out,
                    ),
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => match self.tele.set_interval(p[0] as u32, p[1], now_us)
            {
                None => self.message_refused(
                    "SET_MESSAGE_INTERVAL",
                    p[0] as u32,
                    MavResult::MAV_RESULT_UNSUPPORTED,
                    out,
                ),
                Some(false) => self.message_refused(
                    "SET_MESSAGE_INTERVAL",
                    p[0] as u32,
                    MavResult::MAV_RESULT_DENIED,
                    out,
                ),
                Some(true) => MavResult::MAV_RESULT_ACCEPTED,
            },
            // rcmotor: motor test, and the RC / ESC calibrations (bench_cal.rs).
            MAV_CMD_DO_MOTOR_TEST => self.motor_test_command(core, p, now_us, out),
            MAV_CMD_PREFLIGHT_CALIBRATION => self
                .bench_calibration_command(core, p, from, now_us, out)
                .unwrap_or(MavResult::MAV_RESULT_UNSUPPORTED),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}

/// MAV_CMD_DO_CHANGE_SPEED as PX4 reads it: param1 SPEED_TYPE (NaN: ground speed), param2
/// the speed, m/s (-1 no change, -2 default); the throttle (param3) is not used.
fn change_speed(p: &[f32; 7]) -> Result<Command, &'static str> {
    let speed_type = if p[0].is_finite() { p[0] } else { 1.0 };
    if !(0.0..=3.0).contains(&speed_type) || speed_type.fract() != 0.0 {
        return Err("param1 (speed type) must be 0 air, 1 ground, 2 climb or 3 descent");
    }
    if !p[1].is_finite() {
        return Err("param2 (speed) is NaN; -1 is no change, -2 the default");
    }
    Ok(Command::ChangeSpeed {
        speed_type: speed_type as u8,
        speed: SpeedChange::from_param(p[1] as f64),
    })
}

/// MAV_CMD_CONDITION_YAW: param1 heading or angle, deg; param2 rate, deg/s (0: MIS_YAW_RATE);
/// param3 direction (-1 counter-clockwise, 1 clockwise, 0 the short way); param4 1 relative.
fn condition_yaw(p: &[f32; 7]) -> Result<Command, &'static str> {
    if !(p[0].is_finite() && p[0].abs() <= 360.0) {
        return Err("param1 (angle) must be within 360 deg");
    }
    if !(p[1].is_nan() || p[1] >= 0.0) || p[1].is_infinite() {
        return Err("param2 (rate) must be 0 (default) or a positive deg/s");
    }
    let direction = if p[2].is_finite() {
        YawDirection::from_param(p[2] as f64).ok_or("param3 (direction) must be -1, 0 or 1")?
    } else {
        YawDirection::Shortest
    };
    Ok(Command::Yaw {
        angle_rad: (p[0] as f64).to_radians(),
        rate_rad_s: (p[1].is_finite() && p[1] > 0.0).then(|| (p[1] as f64).to_radians()),
        direction,
        relative: p[3] == 1.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::core;
    use mavlink::MavHeader;

    fn send(s: &mut Services, c: &mut FlightCore, cmd: COMMAND_LONG_DATA) -> Vec<MavMessage> {
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let mut out = vec![];
        s.handle(c, &gcs, &MavMessage::COMMAND_LONG(cmd), 0, 0, &mut out);
        out
    }

    fn acks(out: &[MavMessage]) -> Vec<(MavCmd, MavResult, u8)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.command, a.result, a.target_system)),
                _ => None,
            })
            .collect()
    }

    fn param2(out: &[MavMessage]) -> Vec<(MavResult, i32)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.result_param2)),
                _ => None,
            })
            .collect()
    }

    fn long(command: MavCmd, param1: f32) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            command,
            param1,
            param3: f32::NAN,
            param7: f32::NAN,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        }
    }

    #[test]
    fn refusals_carry_their_code_in_result_param2() {
        use MavResult::*;
        use RefusalReason as R;
        let (mut s, mut c) = (Services::new(), core());
        let arm = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0);
        // Fresh out of boot the estimator has not converged: pre-arm checks fail.
        assert_eq!(
            param2(&send(&mut s, &mut c, arm)),
            [(MAV_RESULT_TEMPORARILY_REJECTED, 3)]
        );
        let cases = [
            (long(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0), R::Disarmed),
            (long(MavCmd::MAV_CMD_NAV_LAND, 0.0), R::NotFlying),
            (long(MavCmd::MAV_CMD_MISSION_START, 0.0), R::NoMission),
        ];
        for (cmd, why) in cases {
            let out = send(&mut s, &mut c, cmd.clone());
            let got = param2(&out)[0];
            assert_ne!(got.0, MAV_RESULT_ACCEPTED, "{:?}", cmd.command);
            assert_eq!(R::from_code(got.1), Some(why), "{:?}", cmd.command);
        }
        let manual = COMMAND_LONG_DATA {
            param2: protocol::px4::MAIN_MANUAL as f32,
            ..long(MavCmd::MAV_CMD_DO_SET_MODE, 1.0)
        };
        assert_eq!(
            param2(&send(&mut s, &mut c, manual)),
            [(MAV_RESULT_DENIED, R::UnsupportedMode.code())]
        );
        // An accepted command carries no reason.
        let version = long(MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0);
        assert_eq!(
            param2(&send(&mut s, &mut c, version)),
            [(MAV_RESULT_ACCEPTED, 0)]
        );
    }

    #[test]
    fn a_position_in_a_frame_the_vehicle_cannot_fly_is_denied_by_name() {
        let (mut s, mut c) = (Services::new(), core());
        s.set_home(protocol::GeoOrigin::PX4_SITL_HOME);
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let terrain = |command| COMMAND_INT_DATA {
            command,
            frame: MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            param4: f32::NAN,
            z: 3.0,
            target_system: 1,
            ..COMMAND_INT_DATA::DEFAULT
        };
        for (command, what) in [
            (MavCmd::MAV_CMD_DO_REPOSITION, "Reposition"),
            (MavCmd::MAV_CMD_NAV_TAKEOFF, "Takeoff"),
        ] {
            let mut out = vec![];
            let msg = MavMessage::COMMAND_INT(terrain(command));
            s.handle(&mut c, &gcs, &msg, 0, 0, &mut out);
            assert_eq!(
                param2(&out),
                [(
                    MavResult::MAV_RESULT_DENIED,
                    RefusalReason::BadParameter.code()
                )]
            );
            // STATUSTEXT chunks of 50 characters, joined.
            let text = crate::link::services::test_support::joined_text(&out);
            assert_eq!(
                text,
                format!("{what} denied: MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: no terrain source")
            );
        }
    }

    #[test]
    fn a_resend_of_a_command_it_ran_gets_the_first_ack_and_does_not_run_again() {
        let (mut s, mut c) = (Services::new(), core());
        let land = COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_NAV_LAND,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        };
        // On the ground a land is refused: the first answer is kept.
        let first = acks(&send(&mut s, &mut c, land.clone()));
        assert_eq!(first[0].1, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        let resend = COMMAND_LONG_DATA {
            confirmation: 1,
            ..land.clone()
        };
        let out = send(&mut s, &mut c, resend);
        // The same ACK, and no second refusal text: it did not run again.
        assert_eq!(acks(&out), first);
        assert!(!out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
        // A new request (confirmation 0) runs again.
        let out = send(&mut s, &mut c, land);
        assert!(out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
        // Other parameters are another command.
        let arm = COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 0.0,
            confirmation: 1,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        };
        assert_eq!(acks(&send(&mut s, &mut c, arm)).len(), 1);
    }

    #[test]
    fn every_command_to_us_gets_one_ack_and_others_get_none() {
        let (mut s, mut c) = (Services::new(), core());
        let unhandled = COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_SERVO,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        };
        let out = send(&mut s, &mut c, unhandled.clone());
        assert_eq!(
            acks(&out),
            [(
                MavCmd::MAV_CMD_DO_SET_SERVO,
                MavResult::MAV_RESULT_UNSUPPORTED,
                255
            )]
        );
        let other_vehicle = COMMAND_LONG_DATA {
            target_system: 7,
            ..unhandled
        };
        assert!(send(&mut s, &mut c, other_vehicle).is_empty());
    }

    #[test]
    fn request_message_answers_the_message_then_accepts() {
        let (mut s, mut c) = (Services::new(), core());
        let out = send(
            &mut s,
            &mut c,
            COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                param1: AUTOPILOT_VERSION_DATA::ID as f32,
                target_system: 1,
                ..COMMAND_LONG_DATA::DEFAULT
            },
        );
        assert!(matches!(out[0], MavMessage::AUTOPILOT_VERSION(_)));
        assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_ACCEPTED);
        // A message that is neither a stream nor answerable is unsupported.
        let out = send(
            &mut s,
            &mut c,
            COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                param1: 9999.0,
                target_system: 1,
                ..COMMAND_LONG_DATA::DEFAULT
            },
        );
        assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
    }

    #[test]
    fn set_message_interval_changes_a_stream_rate() {
        let (mut s, mut c) = (Services::new(), core());
        let out = send(
            &mut s,
            &mut c,
            COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: ATTITUDE_DATA::ID as f32,
                param2: 100_000.0,
                target_system: 1,
                ..COMMAND_LONG_DATA::DEFAULT
            },
        );
        assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_ACCEPTED);
        let mut out = vec![];
        // 2 s of vehicle time polled at 1 kHz: 10 Hz gives 20 ATTITUDEs (25 Hz would give 50).
        for ms in 0..2000u64 {
            s.poll(&mut c, ms * 1000, ms * 1000, &mut out);
        }
        let n = out
            .iter()
            .filter(|m| matches!(m, MavMessage::ATTITUDE(_)))
            .count();
        assert_eq!(n, 20);
        let bad = send(
            &mut s,
            &mut c,
            COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: 9999.0,
                param2: 100_000.0,
                target_system: 1,
                ..COMMAND_LONG_DATA::DEFAULT
            },
        );
        assert_eq!(acks(&bad)[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
    }

    use crate::link::services::test_support::joined_text as texts;

    #[test]
    fn change_speed_yaw_and_pause_are_answered_and_bad_parameters_named() {
        use MavResult::*;
        let (mut s, mut c) = (Services::new(), core());
        let cmd = |command, p: [f32; 4]| COMMAND_LONG_DATA {
            command,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        };
        // As MAVSDK's Action.set_current_speed sends it: ground speed 2 m/s, no throttle.
        let speed = cmd(MavCmd::MAV_CMD_DO_CHANGE_SPEED, [1.0, 2.0, -1.0, 0.0]);
        assert_eq!(acks(&send(&mut s, &mut c, speed))[0].1, MAV_RESULT_ACCEPTED);
        for (p, why) in [
            (
                [1.0, 12.0, -1.0, 0.0],
                "Speed change denied: 12 m/s is outside (0, 10] (-1 no change, -2 default)",
            ),
            (
                [5.0, 2.0, -1.0, 0.0],
                "Speed change denied: param1 (speed type) must be 0 air, 1 ground, 2 climb or 3 descent",
            ),
            (
                [1.0, f32::NAN, -1.0, 0.0],
                "Speed change denied: param2 (speed) is NaN; -1 is no change, -2 the default",
            ),
        ] {
            let out = send(&mut s, &mut c, cmd(MavCmd::MAV_CMD_DO_CHANGE_SPEED, p));
            assert_eq!(
                param2(&out),
                [(MAV_RESULT_DENIED, RefusalReason::BadParameter.code())]
            );
            assert_eq!(texts(&out), why);
        }
        // On the ground a turn and a pause are refused for now, with the reason.
        let yaw = cmd(MavCmd::MAV_CMD_CONDITION_YAW, [90.0, 20.0, 1.0, 0.0]);
        let out = send(&mut s, &mut c, yaw);
        assert_eq!(
            param2(&out),
            [(
                MAV_RESULT_TEMPORARILY_REJECTED,
                RefusalReason::NotFlying.code()
            )]
        );
        assert_eq!(texts(&out), "Yaw denied: not flying");
        let bad_yaw = cmd(MavCmd::MAV_CMD_CONDITION_YAW, [90.0, 20.0, 3.0, 0.0]);
        let out = send(&mut s, &mut c, bad_yaw);
        assert_eq!(acks(&out)[0].1, MAV_RESULT_DENIED);
        assert_eq!(
            texts(&out),
            "Yaw denied: param3 (direction) must be -1, 0 or 1"
        );
        let pause = cmd(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, [0.0, 0.0, 0.0, 0.0]);
        let out = send(&mut s, &mut c, pause);
        assert_eq!(acks(&out)[0].1, MAV_RESULT_TEMPORARILY_REJECTED);
        assert_eq!(texts(&out), "Hold denied: not flying");
        let resume = cmd(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, [1.0, 0.0, 0.0, 0.0]);
        let out = send(&mut s, &mut c, resume);
        assert_eq!(texts(&out), "Continue denied: no mission paused in Hold");
        let set = cmd(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, [1.0, 0.0, 0.0, 0.0]);
        let out = send(&mut s, &mut c, set);
        assert_eq!(acks(&out)[0].1, MAV_RESULT_DENIED);
        assert_eq!(texts(&out), "Set current denied: no mission");
        let odd = cmd(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, [2.0, 0.0, 0.0, 0.0]);
        let out = send(&mut s, &mut c, odd);
        assert_eq!(acks(&out)[0].1, MAV_RESULT_DENIED);
        assert_eq!(
            texts(&out),
            "Pause/continue denied: param1 must be 0 (pause) or 1 (continue)"
        );
        // All three are state changes: a resend within the window gets the first answer.
        for command in [
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavCmd::MAV_CMD_CONDITION_YAW,
            MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
        ] {
            assert!(changes_state(command), "{command:?}");
        }
    }

    #[test]
    fn mission_current_carries_total_state_and_mode() {
        use crate::mission::{Mission, MissionItem};
        let (mut s, mut c) = (Services::new(), core());
        let current = |s: &mut Services, c: &mut FlightCore| match s.stream_message(
            c,
            MISSION_CURRENT_DATA::ID,
            0,
        ) {
            Some(MavMessage::MISSION_CURRENT(m)) => {
                (m.seq, m.total, m.mission_state, m.mission_mode)
            }
            other => panic!("{other:?}"),
        };
        assert_eq!(
            current(&mut s, &mut c),
            (0, u16::MAX, MissionState::MISSION_STATE_NO_MISSION, 2)
        );
        let m = Mission::new(vec![MissionItem::Takeoff { alt_m: 1.0 }, MissionItem::Land]).unwrap();
        c.command(Command::SetMission(m), 0).unwrap();
        assert_eq!(
            current(&mut s, &mut c),
            (0, 2, MissionState::MISSION_STATE_NOT_STARTED, 2)
        );
    }
}
