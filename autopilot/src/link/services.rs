//! The vehicle's MAVLink microservices as a pure engine: messages and times in, messages
//! out. Heartbeat and telemetry streams, COMMAND_LONG/COMMAND_INT with COMMAND_ACK, the
//! parameter protocol, and the mission upload/download protocol. The link glue owns the
//! sockets and the clocks and calls [`Services::handle`] and [`Services::poll`].
//!
//! Two clocks come in: `now_us`, the vehicle's (simulated time in SITL), which paces the
//! telemetry so that a log has the same density at any speed-up; and `wall_us`, which
//! paces protocol timeouts and the ground-station loss timer, since the peers run on it.

// Clients still send the superseded commands and messages (MAVSDK asks for capabilities with
// MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES first), so they are answered on purpose.
#![allow(deprecated)]

use super::manual_control; // manual
use super::protocol::{self, GeoOrigin, ItemRefusal, ModeRequest, FORCE_ARM_DISARM};
use super::raw::{ItemProblem, RawCommandAck, Unparsed};
use crate::flight::{AutoDisarm, Command, Event, FlightCore, LandedState, Refusal, SetParamError};
use crate::mission::{Mission, PositionTarget, MAX_ITEMS};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;
use params::TABLE;

/// One telemetry stream: message id and interval in vehicle time (0 = off).
#[derive(Clone, Copy, Debug)]
struct Stream {
    id: u32,
    interval_us: u64,
    default_us: u64,
    next_us: u64,
}

const fn stream(id: u32, hz: u64) -> Stream {
    Stream {
        id,
        interval_us: 1_000_000 / hz,
        default_us: 1_000_000 / hz,
        next_us: 0,
    }
}

/// Message ids of the streams, with PX4-like default rates.
const STREAMS: [Stream; 16] = [
    stream(0, 1),   // HEARTBEAT
    stream(1, 2),   // SYS_STATUS
    stream(24, 2),  // GPS_RAW_INT
    stream(30, 25), // ATTITUDE
    stream(31, 25), // ATTITUDE_QUATERNION
    stream(32, 10), // LOCAL_POSITION_NED
    stream(33, 5),  // GLOBAL_POSITION_INT
    stream(36, 10), // SERVO_OUTPUT_RAW
    stream(42, 1),  // MISSION_CURRENT
    stream(65, 5),  // RC_CHANNELS
    stream(85, 10), // POSITION_TARGET_LOCAL_NED
    stream(132, 5), // DISTANCE_SENSOR
    stream(242, 1), // HOME_POSITION (when known)
    stream(245, 2), // EXTENDED_SYS_STATE
    stream(251, 1), // NAMED_VALUE_FLOAT "LQR_AGE": age of the attitude gain in use, s
    stream(252, 1), // NAMED_VALUE_INT "LQR_FAIL": attitude re-solve failures since boot
];

/// Least wall time between two "attitude re-solve failed" STATUSTEXTs, µs.
const LQR_WARN_INTERVAL_US: u64 = 5_000_000;

/// Mission protocol timing (MAVLink mission service): a request unanswered this long is
/// sent again, at most this many times.
pub const MISSION_TIMEOUT_US: u64 = 1_500_000;
pub const MISSION_RETRIES: u32 = 5;
/// PARAM_VALUEs sent per poll while streaming the whole table.
const PARAMS_PER_POLL: usize = 8;

#[derive(Clone, Debug)]
struct Upload {
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    partner: (u8, u8),
    last_request_wall_us: u64,
    retries: u32,
}

/// What the services noticed that the glue must act on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Effects {
    /// A parameter changed: persist the table.
    pub params_changed: bool,
}

pub struct Services {
    streams: [Stream; 16],
    /// Next table index to stream after PARAM_REQUEST_LIST.
    param_cursor: Option<usize>,
    upload: Option<Upload>,
    /// The last accepted upload as received, with the mission made from it: a download
    /// returns these items (frames, commands, params, x/y/z) while that mission is loaded.
    uploaded: Option<(Mission, Vec<MISSION_ITEM_INT_DATA>)>,
    home: Option<GeoOrigin>,
    last_gcs_heartbeat_wall_us: Option<u64>,
    last_heartbeat_wall_us: u64,
    statustext_id: u16,
    last_mission_current: Option<u16>,
    /// Attitude re-solve failures already announced, and when the last warning went.
    lqr_failures_reported: u64,
    lqr_warned_wall_us: Option<u64>,
    effects: Effects,
    /// Motor pulses last output, µs (SERVO_OUTPUT_RAW).
    pub motor_pw_us: [f64; 4],
    /// Last LIDAR range, m (DISTANCE_SENSOR).
    pub lidar_range_m: Option<f64>,
    /// The hardware layer's health, from the flight loop (SYS_STATUS health bits).
    pub hal_health: Option<crate::hal::Health>,
    /// manual: MANUAL_CONTROL's arrival time.
    manual_control: manual_control::ManualControlLink,
}

impl Default for Services {
    fn default() -> Self {
        Self::new()
    }
}

fn header_target_ok(target_system: u8) -> bool {
    target_system == 0 || target_system == protocol::VEHICLE_SYSTEM_ID
}

fn cmd_ack(command: MavCmd, result: MavResult, to: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}

fn mission_ack(result: MavMissionResult, to: (u8, u8), mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: to.0,
        target_component: to.1,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}

fn request_item(seq: u16, to: (u8, u8)) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: to.0,
        target_component: to.1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

impl Services {
    pub fn new() -> Self {
        Services {
            streams: STREAMS,
            param_cursor: None,
            upload: None,
            uploaded: None,
            home: None,
            last_gcs_heartbeat_wall_us: None,
            last_heartbeat_wall_us: 0,
            statustext_id: 0,
            last_mission_current: None,
            lqr_failures_reported: 0,
            lqr_warned_wall_us: None,
            effects: Effects::default(),
            motor_pw_us: [1000.0; 4],
            lidar_range_m: None,
            hal_health: None,
            manual_control: Default::default(),
        }
    }

    /// The local frame's origin on the globe, once a position source has given it.
    pub fn set_home(&mut self, home: GeoOrigin) {
        self.home = Some(home);
    }

    pub fn home(&self) -> Option<GeoOrigin> {
        self.home
    }

    /// Effects since the last call.
    pub fn take_effects(&mut self) -> Effects {
        std::mem::take(&mut self.effects)
    }

    /// STATUSTEXT, split into 50-character chunks as MAVLink 2 allows.
    pub fn statustext(&mut self, severity: MavSeverity, text: &str, out: &mut Vec<MavMessage>) {
        let bytes = text.as_bytes();
        let chunks = bytes.len().div_ceil(50).max(1);
        let id = if chunks > 1 {
            self.statustext_id = self.statustext_id.wrapping_add(1).max(1);
            self.statustext_id
        } else {
            0
        };
        for (i, chunk) in bytes.chunks(50).enumerate().take(chunks) {
            let mut buf = [0u8; 50];
            buf[..chunk.len()].copy_from_slice(chunk);
            out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: buf.into(),
                id,
                chunk_seq: i as u8,
            }));
        }
        if bytes.is_empty() {
            out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: [0u8; 50].into(),
                id: 0,
                chunk_seq: 0,
            }));
        }
    }

    fn refusal(&mut self, r: &Refusal, out: &mut Vec<MavMessage>) -> MavResult {
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &r.to_string(), out);
        match r {
            Refusal::Denied(_) => MavResult::MAV_RESULT_DENIED,
            Refusal::NotNow(_) => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        }
    }

    fn run(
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

    /// Handles one inbound message.
    pub fn handle(
        &mut self,
        core: &mut FlightCore,
        header: &MavHeader,
        msg: &MavMessage,
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let from = (header.system_id as u8, header.component_id);
        match msg {
            MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_GCS => {
                self.last_gcs_heartbeat_wall_us = Some(wall_us);
            }
            // manual: MANUAL_CONTROL (link/manual_control.rs).
            MavMessage::MANUAL_CONTROL(m) if header_target_ok(m.target) => {
                self.manual_control.handle(core, m, wall_us);
            }
            MavMessage::COMMAND_LONG(c) if header_target_ok(c.target_system) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let result = self.command(core, c.command, p, None, now_us, out);
                out.push(cmd_ack(c.command, result, from));
            }
            MavMessage::COMMAND_INT(c) if header_target_ok(c.target_system) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let result = self.command(core, c.command, p, Some(c), now_us, out);
                out.push(cmd_ack(c.command, result, from));
            }
            MavMessage::PARAM_REQUEST_LIST(r) if header_target_ok(r.target_system) => {
                self.param_cursor = Some(0);
            }
            MavMessage::PARAM_REQUEST_READ(r) if header_target_ok(r.target_system) => {
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < TABLE.len())
                } else {
                    params::index_of(&protocol::param_name(&r.param_id))
                };
                match index {
                    Some(i) => out.push(param_value(core, i)),
                    None => {
                        let name = protocol::param_name(&r.param_id);
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("no parameter {name}"),
                            out,
                        );
                    }
                }
            }
            MavMessage::PARAM_SET(s) if header_target_ok(s.target_system) => {
                let name = protocol::param_name(&s.param_id);
                let Some(index) = params::index_of(&name) else {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Param set refused: no parameter {name}"),
                        out,
                    );
                    return;
                };
                let value = protocol::decode_param(s.param_type, s.param_value);
                match core.set_param(&name, value) {
                    Ok(_) => self.effects.params_changed = true,
                    Err(e) => {
                        let why = match &e {
                            SetParamError::Param(p) => p.to_string(),
                            other => other.to_string(),
                        };
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_ERROR,
                            &format!("Param set refused: {why}"),
                            out,
                        );
                    }
                }
                // Accepted or refused, the answer is the value now in force.
                out.push(param_value(core, index));
            }
            MavMessage::MISSION_COUNT(c) if header_target_ok(c.target_system) => {
                self.mission_count(core, c, from, wall_us, out);
            }
            MavMessage::MISSION_ITEM_INT(item) if header_target_ok(item.target_system) => {
                self.mission_item(core, item, from, now_us, wall_us, out);
            }
            // The float item is deprecated: ask for the INT form of the same item.
            MavMessage::MISSION_ITEM(item)
                if header_target_ok(item.target_system) && self.upload.is_some() =>
            {
                out.push(request_item(item.seq, from));
            }
            MavMessage::MISSION_REQUEST_LIST(r) if header_target_ok(r.target_system) => {
                let count = if r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION {
                    core.mission().map_or(0, |m| m.len() as u16)
                } else {
                    0
                };
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: from.0,
                    target_component: from.1,
                    mission_type: r.mission_type,
                    opaque_id: 0,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) if header_target_ok(r.target_system) => {
                self.send_item(core, r.seq, r.mission_type, from, out);
            }
            MavMessage::MISSION_REQUEST(r) if header_target_ok(r.target_system) => {
                self.send_item(core, r.seq, r.mission_type, from, out);
            }
            MavMessage::MISSION_CLEAR_ALL(c) if header_target_ok(c.target_system) => {
                let result = if c.mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION
                    && c.mission_type != MavMissionType::MAV_MISSION_TYPE_ALL
                {
                    MavMissionResult::MAV_MISSION_ACCEPTED
                } else {
                    match core.command(Command::ClearMission, now_us) {
                        Ok(()) => {
                            self.uploaded = None;
                            MavMissionResult::MAV_MISSION_ACCEPTED
                        }
                        Err(r) => {
                            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &r.to_string(), out);
                            MavMissionResult::MAV_MISSION_DENIED
                        }
                    }
                };
                out.push(mission_ack(result, from, c.mission_type));
            }
            _ => {}
        }
    }

    /// A CRC-valid frame the dialect could not parse. A command with an id common.xml lacks
    /// is answered MAV_RESULT_UNSUPPORTED (returned: the ack needs hand encoding); a
    /// mission item with an unknown frame, command or type cancels the upload with
    /// MAV_MISSION_UNSUPPORTED_FRAME, MAV_MISSION_UNSUPPORTED or MAV_MISSION_INVALID.
    pub fn handle_unparsed(
        &mut self,
        header: &MavHeader,
        u: &Unparsed,
        _wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Option<RawCommandAck> {
        let from = (header.system_id as u8, header.component_id);
        match *u {
            Unparsed::Command {
                command,
                target_system,
                ..
            } if header_target_ok(target_system) => Some(RawCommandAck {
                command,
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                target_system: from.0,
                target_component: from.1,
            }),
            Unparsed::MissionItem {
                seq,
                target_system,
                problem,
                ..
            } if header_target_ok(target_system) => {
                let up = self.upload.as_ref()?;
                if seq != up.items.len() as u16 {
                    return None;
                }
                self.upload = None;
                let (result, why) = match problem {
                    ItemProblem::Frame(f) => (
                        MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                        format!("unknown frame {f}"),
                    ),
                    ItemProblem::Command(c) => (
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                        format!("unknown command {c}"),
                    ),
                    ItemProblem::Other => (
                        MavMissionResult::MAV_MISSION_INVALID,
                        "unknown mission type".to_string(),
                    ),
                };
                self.statustext(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("Mission refused: item {seq}: {why}"),
                    out,
                );
                out.push(mission_ack(
                    result,
                    from,
                    MavMissionType::MAV_MISSION_TYPE_MISSION,
                ));
                None
            }
            _ => None,
        }
    }

    fn send_item(
        &mut self,
        core: &FlightCore,
        seq: u16,
        mission_type: MavMissionType,
        to: (u8, u8),
        out: &mut Vec<MavMessage>,
    ) {
        let converted;
        let items = match (core.mission(), &self.uploaded) {
            (Some(m), Some((up, items))) if m == up => items.as_slice(),
            (m, _) => {
                // Loaded some other way (TOML through sim-bridge, a take-off command).
                converted = m.map(protocol::mission_to_items).unwrap_or_default();
                converted.as_slice()
            }
        };
        match items.get(seq as usize) {
            Some(item) if mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION => {
                let mut item = item.clone();
                item.target_system = to.0;
                item.target_component = to.1;
                item.current = (seq as usize == core.telemetry().mission_current) as u8;
                out.push(MavMessage::MISSION_ITEM_INT(item));
            }
            _ => out.push(mission_ack(
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                to,
                mission_type,
            )),
        }
    }

    fn mission_count(
        &mut self,
        core: &mut FlightCore,
        c: &MISSION_COUNT_DATA,
        from: (u8, u8),
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        if c.mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
            // No geofence or rally points: an empty list is fine, anything else is not.
            let result = if c.count == 0 {
                MavMissionResult::MAV_MISSION_ACCEPTED
            } else {
                MavMissionResult::MAV_MISSION_UNSUPPORTED
            };
            out.push(mission_ack(result, from, c.mission_type));
            return;
        }
        if c.count == 0 {
            let result = match core.command(Command::ClearMission, 0) {
                Ok(()) => {
                    self.uploaded = None;
                    MavMissionResult::MAV_MISSION_ACCEPTED
                }
                Err(_) => MavMissionResult::MAV_MISSION_DENIED,
            };
            out.push(mission_ack(result, from, c.mission_type));
            return;
        }
        if c.count as usize > MAX_ITEMS {
            self.statustext(
                MavSeverity::MAV_SEVERITY_ERROR,
                &format!(
                    "Mission refused: {} items, at most {MAX_ITEMS} fit",
                    c.count
                ),
                out,
            );
            out.push(mission_ack(
                MavMissionResult::MAV_MISSION_NO_SPACE,
                from,
                c.mission_type,
            ));
            return;
        }
        self.upload = Some(Upload {
            count: c.count,
            items: Vec::with_capacity(c.count as usize),
            partner: from,
            last_request_wall_us: wall_us,
            retries: 0,
        });
        out.push(request_item(0, from));
    }

    fn mission_item(
        &mut self,
        core: &mut FlightCore,
        item: &MISSION_ITEM_INT_DATA,
        from: (u8, u8),
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let Some(up) = self.upload.as_mut() else {
            return;
        };
        let expected = up.items.len() as u16;
        if item.seq != expected {
            // Out of order: drop it and ask again for the one we need.
            up.last_request_wall_us = wall_us;
            out.push(request_item(expected, up.partner));
            return;
        }
        up.items.push(item.clone());
        up.last_request_wall_us = wall_us;
        up.retries = 0;
        if up.items.len() < up.count as usize {
            out.push(request_item(up.items.len() as u16, up.partner));
            return;
        }
        let up = self.upload.take().expect("checked above");
        let result = match protocol::items_to_mission(&up.items, self.home.as_ref()) {
            Ok(mission) => {
                let result = self.store_mission(core, mission.clone(), now_us, out);
                if result == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.uploaded = Some((mission, up.items));
                }
                result
            }
            Err(ItemRefusal { seq, result, why }) => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("Mission refused: item {seq}: {why}"),
                    out,
                );
                result
            }
        };
        out.push(mission_ack(
            result,
            from,
            MavMissionType::MAV_MISSION_TYPE_MISSION,
        ));
    }

    fn store_mission(
        &mut self,
        core: &mut FlightCore,
        mission: Mission,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavMissionResult {
        match core.command(Command::SetMission(mission), now_us) {
            Ok(()) => MavMissionResult::MAV_MISSION_ACCEPTED,
            Err(r) => {
                self.statustext(MavSeverity::MAV_SEVERITY_ERROR, &r.to_string(), out);
                MavMissionResult::MAV_MISSION_DENIED
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn command(
        &mut self,
        core: &mut FlightCore,
        command: MavCmd,
        p: [f32; 7],
        int: Option<&COMMAND_INT_DATA>,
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
                // param7 is an altitude above mean sea level (PX4); NaN means MIS_TAKEOFF_ALT.
                let alt = match (p[6].is_finite(), self.home) {
                    (true, Some(home)) => Some(p[6] as f64 - home.alt_m).filter(|a| *a > 0.0),
                    _ => None,
                };
                self.run(core, Command::Takeoff { alt_m: alt }, now_us, out)
            }
            MAV_CMD_NAV_LAND => self.run(core, Command::Land, now_us, out),
            // manual: return to launch (link/manual_control.rs).
            MAV_CMD_NAV_RETURN_TO_LAUNCH => self.run(
                core,
                manual_control::mode_command(ModeRequest::Return),
                now_us,
                out,
            ),
            MAV_CMD_MISSION_START => self.run(core, Command::StartMission, now_us, out),
            MAV_CMD_DO_SET_MODE => {
                let (main, sub) = (p[1] as u8, p[2] as u8);
                match protocol::mode_request(main, sub) {
                    None => {
                        let name = protocol::mode_name(protocol::px4::custom_mode(main, sub));
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Mode {name} is not supported"),
                            out,
                        );
                        MavResult::MAV_RESULT_DENIED
                    }
                    // manual: every mode request goes to the core (link/manual_control.rs).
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
                let Some(home) = self.home else {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Reposition denied: home not known",
                        out,
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                };
                let here = core.telemetry().target;
                let mut pos = home.to_ned(c.x as f64 * 1e-7, c.y as f64 * 1e-7, 0.0);
                pos.z = if c.z.is_finite() {
                    home.alt_m - c.z as f64
                } else {
                    here.pos_ned_m.z
                };
                if c.x == 0 && c.y == 0 {
                    pos.x = here.pos_ned_m.x;
                    pos.y = here.pos_ned_m.y;
                }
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
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(autopilot_version());
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                out.push(protocol_version());
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_GET_HOME_POSITION => match self.stream_message(core, 242, now_us) {
                Some(m) => {
                    out.push(m);
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            },
            MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                let msg = match id {
                    148 => Some(autopilot_version()),
                    300 => Some(protocol_version()),
                    _ => self.stream_message(core, id, now_us),
                };
                match msg {
                    Some(m) => {
                        out.push(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None if self.streams.iter().any(|s| s.id == id) => {
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let Some(s) = self.streams.iter_mut().find(|s| s.id == id) else {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                };
                s.interval_us = match p[1] {
                    0.0 => s.default_us,
                    v if v < 0.0 => 0,
                    v if v.is_finite() => (v as u64).max(1000),
                    _ => return MavResult::MAV_RESULT_DENIED,
                };
                s.next_us = now_us;
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Streams, queued parameters, mission timeouts, flight events and the GCS-loss timer.
    pub fn poll(
        &mut self,
        core: &mut FlightCore,
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let gcs_age = self
            .last_gcs_heartbeat_wall_us
            .map(|t| wall_us.saturating_sub(t) as f64 * 1e-6);
        core.set_gcs_heartbeat_age(gcs_age, now_us);
        self.manual_control.poll(core, wall_us); // manual
        let events: Vec<Event> = core.drain_events().collect();
        let mut arming_changed = false;
        for e in events {
            arming_changed |= matches!(
                e,
                Event::Armed | Event::Disarmed | Event::TookOff | Event::Landed
            );
            self.event(core, e, out);
        }
        // Clients time arming and landing from the heartbeat and EXTENDED_SYS_STATE (the
        // ground station's auto-disarm countdown): send both at once, not up to 1 s late.
        if arming_changed {
            out.push(heartbeat(core));
            out.extend(self.stream_message(
                core,
                <EXTENDED_SYS_STATE_DATA as mavlink::MessageData>::ID,
                now_us,
            ));
        }
        let tel = core.telemetry();
        let quiet = self
            .lqr_warned_wall_us
            .is_none_or(|t| wall_us.saturating_sub(t) >= LQR_WARN_INTERVAL_US);
        if tel.att_solve_failures > self.lqr_failures_reported && quiet {
            let text = format!(
                "Attitude LQR re-solve failed {} times; flying a gain {:.2} s old",
                tel.att_solve_failures, tel.att_gain_age_s
            );
            self.lqr_failures_reported = tel.att_solve_failures;
            self.lqr_warned_wall_us = Some(wall_us);
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, out);
        }
        let current = core.telemetry().mission_current as u16;
        if self.last_mission_current != Some(current) && core.mission().is_some() {
            self.last_mission_current = Some(current);
            if let Some(m) = self.stream_message(core, 42, now_us) {
                out.push(m);
            }
        }
        for i in 0..self.streams.len() {
            let s = self.streams[i];
            // The heartbeat also keeps a 1 Hz wall-clock floor: peers drop links after 3 s.
            let wall_due =
                s.id == 0 && wall_us.saturating_sub(self.last_heartbeat_wall_us) >= 1_000_000;
            if (s.interval_us == 0 || now_us < s.next_us) && !wall_due {
                continue;
            }
            self.streams[i].next_us = now_us + s.interval_us.max(1);
            if s.id == 0 {
                self.last_heartbeat_wall_us = wall_us;
            }
            if let Some(m) = self.stream_message(core, s.id, now_us) {
                out.push(m);
            }
        }
        if let Some(start) = self.param_cursor {
            let end = (start + PARAMS_PER_POLL).min(TABLE.len());
            for i in start..end {
                out.push(param_value(core, i));
            }
            self.param_cursor = (end < TABLE.len()).then_some(end);
        }
        let mut cancelled = None;
        if let Some(up) = self.upload.as_mut() {
            if wall_us.saturating_sub(up.last_request_wall_us) >= MISSION_TIMEOUT_US {
                if up.retries >= MISSION_RETRIES {
                    cancelled = Some(up.partner);
                } else {
                    up.retries += 1;
                    up.last_request_wall_us = wall_us;
                    out.push(request_item(up.items.len() as u16, up.partner));
                }
            }
        }
        if let Some(partner) = cancelled {
            self.upload = None;
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Mission upload timed out; the old mission stays",
                out,
            );
            out.push(mission_ack(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                partner,
                MavMissionType::MAV_MISSION_TYPE_MISSION,
            ));
        }
    }

    fn event(&mut self, core: &FlightCore, e: Event, out: &mut Vec<MavMessage>) {
        use MavSeverity::*;
        match e {
            Event::Armed => {
                // Say when the ground timer will disarm, so nobody is surprised by it.
                let prflt_s = core.params().get("COM_DISARM_PRFLT");
                let text = if prflt_s > 0.0 {
                    format!("Armed: disarms in {prflt_s:.0} s unless it takes off")
                } else {
                    "Armed".to_string()
                };
                self.statustext(MAV_SEVERITY_INFO, &text, out)
            }
            Event::AutoDisarmed(why) => {
                let text = match why {
                    AutoDisarm::Preflight => format!(
                        "Auto-disarm: no take-off within {:.0} s of arming (COM_DISARM_PRFLT)",
                        core.params().get("COM_DISARM_PRFLT")
                    ),
                    AutoDisarm::Landed => format!(
                        "Auto-disarm: landed for {:.1} s (COM_DISARM_LAND)",
                        core.params().get("COM_DISARM_LAND")
                    ),
                };
                self.statustext(MAV_SEVERITY_INFO, &text, out)
            }
            Event::Disarmed => self.statustext(MAV_SEVERITY_INFO, "Disarmed", out),
            Event::Killed(reason) => self.statustext(
                MAV_SEVERITY_EMERGENCY,
                &format!("Motors cut: {}", reason.as_str()),
                out,
            ),
            Event::TookOff => self.statustext(MAV_SEVERITY_INFO, "Takeoff detected", out),
            Event::Landed => self.statustext(MAV_SEVERITY_INFO, "Landing detected", out),
            Event::MissionItemReached(i) => {
                out.push(MavMessage::MISSION_ITEM_REACHED(
                    MISSION_ITEM_REACHED_DATA { seq: i as u16 },
                ));
            }
            Event::MissionFinished => self.statustext(MAV_SEVERITY_INFO, "Mission finished", out),
            // manual: the manual-flight events' texts (link/manual_control.rs).
            Event::GcsLost(_)
            | Event::StickSource(_)
            | Event::PilotLost(_)
            | Event::StickOverride(_)
            | Event::PositionFallback
            | Event::RtlLandingInPlace
            | Event::SwitchRefused(_) => {
                if let Some((sev, text)) = manual_control::event_text(&e) {
                    self.statustext(sev, &text, out);
                }
            }
            Event::LoopStalled(ms) => self.statustext(
                MAV_SEVERITY_CRITICAL,
                &format!("Control loop stalled for {:.2} s", ms as f64 * 1e-3),
                out,
            ),
            Event::GcsRegained => {
                self.statustext(MAV_SEVERITY_INFO, "Ground station regained", out)
            }
            Event::NonFiniteLanding(stage) => self.statustext(
                MAV_SEVERITY_CRITICAL,
                &format!(
                    "Failsafe: non-finite {}, state reset, landing",
                    stage.as_str()
                ),
                out,
            ),
        }
    }

    /// One message of a stream, built from the core's telemetry; `None` if it has no data.
    pub fn stream_message(&self, core: &FlightCore, id: u32, now_us: u64) -> Option<MavMessage> {
        let t = core.telemetry();
        let time_boot_ms = (now_us / 1000) as u32;
        let (roll, pitch, yaw) = t.attitude.euler_angles();
        Some(match id {
            0 => heartbeat(core),
            1 => sys_status(core, self.hal_health, now_us),
            24 => {
                let home = self.home?;
                let (lat, lon, rel) = home.to_global(&t.pos_ned_m);
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: now_us,
                    lat: (lat * 1e7) as i32,
                    lon: (lon * 1e7) as i32,
                    alt: ((home.alt_m + rel) * 1000.0) as i32,
                    eph: 50,
                    epv: 80,
                    vel: (t.vel_ned_m_s.xy().norm() * 100.0) as u16,
                    cog: u16::MAX,
                    fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    satellites_visible: 12,
                    ..GPS_RAW_INT_DATA::DEFAULT
                })
            }
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: t.rate_rad_s.x as f32,
                pitchspeed: t.rate_rad_s.y as f32,
                yawspeed: t.rate_rad_s.z as f32,
            }),
            31 => {
                let q = t.attitude.into_inner();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: t.rate_rad_s.x as f32,
                    pitchspeed: t.rate_rad_s.y as f32,
                    yawspeed: t.rate_rad_s.z as f32,
                    repr_offset_q: [0.0; 4],
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: t.pos_ned_m.x as f32,
                y: t.pos_ned_m.y as f32,
                z: t.pos_ned_m.z as f32,
                vx: t.vel_ned_m_s.x as f32,
                vy: t.vel_ned_m_s.y as f32,
                vz: t.vel_ned_m_s.z as f32,
            }),
            33 => {
                let home = self.home?;
                let (lat, lon, rel) = home.to_global(&t.pos_ned_m);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: (lat * 1e7) as i32,
                    lon: (lon * 1e7) as i32,
                    alt: ((home.alt_m + rel) * 1000.0) as i32,
                    relative_alt: (rel * 1000.0) as i32,
                    vx: (t.vel_ned_m_s.x * 100.0) as i16,
                    vy: (t.vel_ned_m_s.y * 100.0) as i16,
                    vz: (t.vel_ned_m_s.z * 100.0) as i16,
                    hdg: ((yaw.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                })
            }
            36 => {
                let pw = t
                    .motor_pw_us
                    .map(|v| v.round().clamp(0.0, u16::MAX as f64) as u16);
                MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
                    time_usec: now_us as u32,
                    servo1_raw: pw[0],
                    servo2_raw: pw[1],
                    servo3_raw: pw[2],
                    servo4_raw: pw[3],
                    ..SERVO_OUTPUT_RAW_DATA::DEFAULT
                })
            }
            42 => {
                let total = core.mission().map_or(0, |m| m.len() as u16);
                let state = match (total, t.mode) {
                    (0, _) => MissionState::MISSION_STATE_NO_MISSION,
                    (_, crate::flight::Mode::Mission) => MissionState::MISSION_STATE_ACTIVE,
                    _ => MissionState::MISSION_STATE_NOT_STARTED,
                };
                MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                    seq: t.mission_current as u16,
                    total,
                    mission_state: state,
                    ..MISSION_CURRENT_DATA::DEFAULT
                })
            }
            65 => {
                let rc = core.last_rc()?;
                let c = rc.channels_us;
                MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
                    time_boot_ms,
                    chan1_raw: c[0],
                    chan2_raw: c[1],
                    chan3_raw: c[2],
                    chan4_raw: c[3],
                    chan5_raw: c[4],
                    chan6_raw: c[5],
                    chan7_raw: c[6],
                    chan8_raw: c[7],
                    chancount: c.iter().filter(|w| **w != 0).count() as u8,
                    rssi: 255,
                    ..RC_CHANNELS_DATA::DEFAULT
                })
            }
            85 => MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms,
                x: t.target.pos_ned_m.x as f32,
                y: t.target.pos_ned_m.y as f32,
                z: t.target.pos_ned_m.z as f32,
                vx: t.target.vel_ned_m_s.x as f32,
                vy: t.target.vel_ned_m_s.y as f32,
                vz: t.target.vel_ned_m_s.z as f32,
                yaw: t.target.yaw_rad as f32,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
            }),
            132 => {
                let range = self.lidar_range_m?;
                MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms,
                    min_distance: 1,
                    max_distance: 4000,
                    current_distance: (range * 100.0).round().clamp(0.0, 65535.0) as u16,
                    mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    covariance: 255,
                    ..DISTANCE_SENSOR_DATA::DEFAULT
                })
            }
            242 => {
                let home = self.home?;
                let h: Vector3<f64> = core.home_ned_m();
                let (lat, lon, rel) = home.to_global(&h);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7) as i32,
                    longitude: (lon * 1e7) as i32,
                    altitude: ((home.alt_m + rel) * 1000.0) as i32,
                    x: h.x as f32,
                    y: h.y as f32,
                    z: h.z as f32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: now_us,
                    ..HOME_POSITION_DATA::DEFAULT
                })
            }
            251 => MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms,
                value: t.att_gain_age_s as f32,
                name: "LQR_AGE".into(),
            }),
            252 => MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                time_boot_ms,
                value: t.att_solve_failures.min(i32::MAX as u64) as i32,
                name: "LQR_FAIL".into(),
            }),
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: match core.landed_state() {
                    LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                    LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                    LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                    LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                },
            }),
            _ => return None,
        })
    }
}

fn param_value(core: &FlightCore, index: usize) -> MavMessage {
    let (def, value) = core
        .params()
        .get_index(index)
        .expect("index within the table");
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: protocol::encode_param(def.kind, value),
        param_count: TABLE.len() as u16,
        param_index: index as u16,
        param_id: protocol::param_id(def.name),
        param_type: protocol::param_type(def.kind),
    })
}

pub fn heartbeat(core: &FlightCore) -> MavMessage {
    let t = core.telemetry();
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
    if t.armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let status = match (
        t.armed,
        t.last_kill.is_some() && !t.armed,
        core.gcs_failsafe(),
    ) {
        (true, _, true) => MavState::MAV_STATE_CRITICAL,
        (true, _, false) => MavState::MAV_STATE_ACTIVE,
        (false, _, _) => MavState::MAV_STATE_STANDBY,
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: protocol::custom_mode(t.mode),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: status,
        mavlink_version: 3,
    })
}

fn sys_status(core: &FlightCore, hal: Option<crate::hal::Health>, now_us: u64) -> MavMessage {
    use MavSysStatusSensor as S;
    let ages = core.ages(now_us);
    let fresh = |a: Option<f64>, limit: f64| a.is_some_and(|a| a <= limit);
    let p = core.params();
    let t = core.telemetry();
    let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_3D_MAG
        | S::MAV_SYS_STATUS_SENSOR_LASER_POSITION
        | S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        | S::MAV_SYS_STATUS_AHRS
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_PREARM_CHECK;
    if core.position_valid() {
        present |= S::MAV_SYS_STATUS_SENSOR_GPS;
    }
    let mut health = S::empty();
    if fresh(ages.imu_s, p.get("IMU_LOSS_T")) {
        health |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG;
    }
    if fresh(ages.lidar_s, p.get("LIDAR_LOSS_T")) {
        health |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
    }
    if fresh(ages.rc_s, p.get("RC_LOSS_T")) {
        health |= S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER;
    }
    if t.estimator_converged {
        health |= S::MAV_SYS_STATUS_AHRS;
    }
    if core.position_valid() {
        health |= S::MAV_SYS_STATUS_SENSOR_GPS;
    }
    health |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    if core.prearm_failures(now_us).is_empty() {
        health |= S::MAV_SYS_STATUS_PREARM_CHECK;
    }
    if let Some(h) = hal {
        health &= !hal_unhealthy(h);
    }
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: u16::MAX,
        current_battery: -1,
        battery_remaining: -1,
        ..SYS_STATUS_DATA::DEFAULT
    })
}

/// The SYS_STATUS sensors a hardware fault makes unhealthy.
pub fn hal_unhealthy(h: crate::hal::Health) -> MavSysStatusSensor {
    use crate::hal::Health as H;
    use MavSysStatusSensor as S;
    let mut bad = S::empty();
    if h.has(H::IMU_BUS) {
        bad |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
    }
    if h.has(H::MAG) {
        bad |= S::MAV_SYS_STATUS_SENSOR_3D_MAG;
    }
    if h.has(H::RC_LOST) {
        bad |= S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER;
    }
    if h.has(H::LIDAR_LOST) {
        bad |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
    }
    if h.has(H::MOTOR_OUTPUT) || h.has(H::WATCHDOG) {
        bad |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    }
    bad
}

/// A STATUSTEXT for latched hardware faults that have just appeared (`new` = flags not seen
/// before). Receiver and LIDAR loss have their own failsafe messages; overruns are in the
/// loop statistics sent every 5 s.
pub fn hal_fault_text(new: u32) -> Option<String> {
    use crate::hal::Health as H;
    let names: Vec<&str> = [
        (H::IMU_BUS, "IMU read failed"),
        (H::MAG, "magnetometer read failed"),
        (H::MOTOR_OUTPUT, "motor write failed"),
        (H::WATCHDOG, "watchdog cut the motors"),
    ]
    .iter()
    .filter(|(f, _)| new & f != 0)
    .map(|(_, n)| *n)
    .collect();
    (!names.is_empty()).then(|| format!("HAL: {}", names.join(", ")))
}

pub fn autopilot_version() -> MavMessage {
    use MavProtocolCapability as C;
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        // PX4's version layout: major.minor.patch.type (0xff = release).
        flight_sw_version: 0x0001_00ff,
        uid: 0x5049_5155_4144,
        ..AUTOPILOT_VERSION_DATA::DEFAULT
    })
}

fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

#[cfg(test)]
mod mission_tests {

    #[test]
    fn hardware_faults_clear_their_sys_status_health_bits_and_are_announced_once() {
        use crate::hal::Health as H;
        use MavSysStatusSensor as S;
        let mut h = H::default();
        assert!(hal_unhealthy(h).is_empty());
        h.set(H::IMU_BUS);
        h.set(H::WATCHDOG);
        let bad = hal_unhealthy(h);
        assert_eq!(
            bad,
            S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        );
        assert_eq!(
            hal_fault_text(H::IMU_BUS | H::WATCHDOG).as_deref(),
            Some("HAL: IMU read failed, watchdog cut the motors")
        );
        // Receiver and LIDAR loss speak through their failsafes, overruns through the stats.
        assert_eq!(
            hal_fault_text(H::RC_LOST | H::LIDAR_LOST | H::OVERRUN),
            None
        );
    }
    use super::*;
    use crate::link::protocol::GeoOrigin;
    use crate::mission::MissionItem;

    const HOME: GeoOrigin = GeoOrigin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    fn gcs() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    fn item(
        seq: u16,
        command: MavCmd,
        frame: MavFrame,
        x: i32,
        y: i32,
        z: f32,
    ) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            seq,
            command,
            frame,
            x,
            y,
            z,
            target_system: 1,
            target_component: 1,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..MISSION_ITEM_INT_DATA::DEFAULT
        }
    }

    fn upload(
        s: &mut Services,
        core: &mut FlightCore,
        items: &[MISSION_ITEM_INT_DATA],
    ) -> MavMissionResult {
        let mut out = vec![];
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        s.handle(core, &gcs(), &count, 0, 0, &mut out);
        for it in items {
            s.handle(
                core,
                &gcs(),
                &MavMessage::MISSION_ITEM_INT(it.clone()),
                0,
                0,
                &mut out,
            );
        }
        out.iter()
            .find_map(|m| match m {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            })
            .expect("an ACK")
    }

    fn download(s: &mut Services, core: &mut FlightCore, n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
        (0..n)
            .map(|seq| {
                let mut out = vec![];
                let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                });
                s.handle(core, &gcs(), &req, 0, 0, &mut out);
                match out.pop() {
                    Some(MavMessage::MISSION_ITEM_INT(i)) => i,
                    other => panic!("{other:?}"),
                }
            })
            .collect()
    }

    #[test]
    fn uploaded_items_download_as_received() {
        let mut core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        let mut s = Services::new();
        s.set_home(HOME);
        let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
        let (lat, lon) = ((HOME.lat_deg * 1e7) as i32, (HOME.lon_deg * 1e7) as i32);
        let mut wp = item(
            1,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            rel,
            lat + 99,
            lon - 50,
            1.5,
        );
        wp.param4 = f32::NAN;
        wp.param2 = 0.25;
        let mut loiter = item(2, MavCmd::MAV_CMD_NAV_LOITER_TIME, rel, lat + 99, lon, 1.2);
        loiter.param1 = 3.0;
        let items = vec![
            item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, rel, 0, 0, 1.0),
            wp,
            loiter,
            item(
                3,
                MavCmd::MAV_CMD_NAV_LAND,
                MavFrame::MAV_FRAME_MISSION,
                0,
                0,
                0.0,
            ),
        ];
        assert_eq!(
            upload(&mut s, &mut core, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        let back = download(&mut s, &mut core, 4);
        for (a, b) in items.iter().zip(&back) {
            assert_eq!(
                (a.seq, a.frame, a.command, a.x, a.y, a.autocontinue),
                (b.seq, b.frame, b.command, b.x, b.y, b.autocontinue)
            );
            for (p, q) in [a.param1, a.param2, a.param3, a.param4, a.z]
                .iter()
                .zip([b.param1, b.param2, b.param3, b.param4, b.z])
            {
                assert!(p.to_bits() == q.to_bits(), "{a:?} vs {b:?}");
            }
        }
        // The loiter flies to its point: 99e-7° of latitude north, 1.2 m up.
        let MissionItem::Hold { at: Some(at), .. } = core.mission().unwrap().items()[2] else {
            panic!()
        };
        let ne = at.ne_m.unwrap();
        assert!((ne.x - 1.1008).abs() < 1e-3 && ne.y.abs() < 1e-9, "{ne}");
        assert!((at.down_m + 1.2).abs() < 1e-6);

        // A refused upload keeps the mission, and its items as received.
        let mut bad = items.clone();
        bad[1].command = MavCmd::MAV_CMD_DO_SET_SERVO;
        assert_eq!(
            upload(&mut s, &mut core, &bad),
            MavMissionResult::MAV_MISSION_UNSUPPORTED
        );
        assert_eq!(download(&mut s, &mut core, 4)[1].frame, rel);

        // A refusal by the mission's checks says which check, in the STATUSTEXT.
        let mut far = items.clone();
        far[1].x = lat + 200_000; // 2.2 km north
        let mut out = vec![];
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 4,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        s.handle(&mut core, &gcs(), &count, 0, 0, &mut out);
        for it in &far {
            let msg = MavMessage::MISSION_ITEM_INT(it.clone());
            s.handle(&mut core, &gcs(), &msg, 0, 0, &mut out);
        }
        let text: String = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => {
                    Some(String::from_utf8_lossy(&t.text.to_vec()).into_owned())
                }
                _ => None,
            })
            .collect();
        assert!(
            text.contains("item 1: waypoint must be finite and within 1000 m"),
            "{text}"
        );
        assert_eq!(download(&mut s, &mut core, 4)[1].x, items[1].x);
    }
}
