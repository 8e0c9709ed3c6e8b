//! A small fake vehicle for the subcommand tests: a tokio UDP task that answers like the
//! autopilot (PX4 identity from 1/1, COMMAND_ACK with a STATUSTEXT reason before a refusal,
//! bytewise PARAM_VALUE with count/index, missions in MAV_FRAME_LOCAL_NED) and streams a
//! little telemetry to whoever wrote to it last.

use link_protocol::{
    self, decode_param, encode_param, items_to_mission, mission_to_items, param_id, param_name,
    param_type,
};
use link_protocol::mission::{Mission, MissionItem};
use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use params::{ParamSet, TABLE};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::task::JoinHandle;

#[derive(Clone, Default)]
pub struct FakeConfig {
    /// Refuse arming with this reason (STATUSTEXT, then TEMPORARILY_REJECTED).
    pub arm_refusal: Option<&'static str>,
    /// Indices left out of the first PARAM_REQUEST_LIST stream.
    pub skip_in_list: Vec<usize>,
    /// COMMAND_LONGs to ignore before answering, to exercise retries.
    pub ignore_commands: u32,
}

#[derive(Default)]
pub struct FakeState {
    pub params: ParamSet,
    pub armed: bool,
    pub mission: Option<Mission>,
    /// Everything the ground station sent, in order.
    pub received: Vec<(MavHeader, MavMessage)>,
    upload: Option<(u16, Vec<MISSION_ITEM_INT_DATA>)>,
    /// The mission being flown: (item, seconds in it).
    flight: Option<(usize, f64)>,
    alt_m: f64,
    vz_m_s: f64,
    in_air: bool,
    /// Seconds until the disarm after touchdown.
    disarm_in: Option<f64>,
    lists_served: u32,
    seq: u8,
    peer: Option<SocketAddr>,
}

pub struct FakeVehicle {
    pub port: u16,
    pub state: Arc<Mutex<FakeState>>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for FakeVehicle {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

fn heartbeat(armed: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: protocol::px4::custom_mode(
            protocol::px4::MAIN_AUTO,
            protocol::px4::AUTO_LOITER,
        ),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.into(),
        id: 0,
        chunk_seq: 0,
    })
}

fn param_value(set: &ParamSet, index: usize) -> MavMessage {
    let (d, v) = set.get_index(index).unwrap();
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: encode_param(d.kind, v),
        param_count: TABLE.len() as u16,
        param_index: index as u16,
        param_id: param_id(d.name),
        param_type: param_type(d.kind),
    })
}

fn ack(result: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 255,
        target_component: 190,
        mavtype: result,
        ..MISSION_ACK_DATA::DEFAULT
    })
}

fn request(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: 255,
        target_component: 190,
        ..MISSION_REQUEST_INT_DATA::DEFAULT
    })
}

async fn send_all(sock: &UdpSocket, state: &Mutex<FakeState>, msgs: Vec<MavMessage>) {
    let (peer, frames) = {
        let mut s = state.lock().unwrap();
        let Some(peer) = s.peer else { return };
        let mut frames = Vec::new();
        for m in &msgs {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(
                MavHeader {
                    system_id: 1,
                    component_id: 1,
                    sequence: s.seq,
                },
                m,
            );
            s.seq = s.seq.wrapping_add(1);
            frames.push(raw.raw_bytes().to_vec());
        }
        (peer, frames)
    };
    for f in frames {
        let _ = sock.send_to(&f, peer).await;
    }
}

const TICK_MS: u64 = 50;

/// One telemetry tick: flies the mission a step (climb 0.5 m/s, hold with a 1 cm wobble,
/// land at 0.2 m/s, disarm 0.3 s after touchdown) and streams what the vehicle would.
fn telemetry(g: &mut FakeState, n: u32) -> Vec<MavMessage> {
    let dt = TICK_MS as f64 * 1e-3;
    let mut out = Vec::new();
    if let (Some((item, t)), Some(mission)) = (g.flight, g.mission.clone()) {
        let t = t + dt;
        let mut next = false;
        match mission.items().get(item) {
            Some(MissionItem::Takeoff { alt_m }) => {
                g.in_air = true;
                g.vz_m_s = -0.5;
                g.alt_m += 0.5 * dt;
                if g.alt_m >= *alt_m {
                    (g.alt_m, g.vz_m_s, next) = (*alt_m, 0.0, true);
                }
            }
            Some(MissionItem::Hold { duration_s, .. }) => {
                let base = mission.items()[..item].iter().rev().find_map(|i| match i {
                    MissionItem::Takeoff { alt_m } => Some(*alt_m),
                    _ => None,
                });
                g.alt_m = base.unwrap_or(g.alt_m) + 0.01 * (std::f64::consts::TAU * t).sin();
                next = t >= *duration_s;
            }
            Some(MissionItem::Land) => {
                g.vz_m_s = 0.2;
                g.alt_m -= 0.2 * dt;
                if g.alt_m <= 0.0 {
                    (g.alt_m, g.vz_m_s, g.in_air, next) = (0.0, 0.0, false, true);
                    g.disarm_in = Some(0.3);
                }
            }
            _ => next = true,
        }
        g.flight = Some((item, t));
        if next {
            out.push(MavMessage::MISSION_ITEM_REACHED(
                MISSION_ITEM_REACHED_DATA { seq: item as u16 },
            ));
            g.flight = (item + 1 < mission.len()).then_some((item + 1, 0.0));
            let seq = (item + 1).min(mission.len() - 1) as u16;
            out.push(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq,
                total: mission.len() as u16,
                ..MISSION_CURRENT_DATA::DEFAULT
            }));
        }
    }
    if let Some(left) = g.disarm_in {
        if left <= 0.0 {
            g.disarm_in = None;
            g.armed = false;
            out.push(statustext(MavSeverity::MAV_SEVERITY_INFO, "Disarmed"));
            out.push(heartbeat(false));
        } else {
            g.disarm_in = Some(left - dt);
        }
    }
    out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        z: -g.alt_m as f32,
        vz: g.vz_m_s as f32,
        ..LOCAL_POSITION_NED_DATA::DEFAULT
    }));
    if n.is_multiple_of(4) {
        out.push(MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK,
            onboard_control_sensors_health: MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK,
            ..SYS_STATUS_DATA::DEFAULT
        }));
        let landed_state = if g.in_air {
            MavLandedState::MAV_LANDED_STATE_IN_AIR
        } else {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        };
        out.push(MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state,
            ..EXTENDED_SYS_STATE_DATA::DEFAULT
        }));
    }
    if n.is_multiple_of(20) {
        out.push(heartbeat(g.armed));
    }
    out
}

/// The vehicle's answers to one message from the ground station.
fn respond(
    g: &mut FakeState,
    cfg: &FakeConfig,
    ignored: &mut u32,
    header: &MavHeader,
    msg: &MavMessage,
    out: &mut Vec<MavMessage>,
) {
    match &msg {
        MavMessage::COMMAND_LONG(c) => {
            if *ignored < cfg.ignore_commands {
                *ignored += 1;
            } else {
                let result = match c.command {
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if c.param1 >= 0.5 => {
                        match cfg.arm_refusal {
                            Some(why) => {
                                out.push(statustext(MavSeverity::MAV_SEVERITY_CRITICAL, why));
                                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                            }
                            None => {
                                g.armed = true;
                                MavResult::MAV_RESULT_ACCEPTED
                            }
                        }
                    }
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                        g.armed = false;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    MavCmd::MAV_CMD_MISSION_START => {
                        if g.mission.is_none() {
                            out.push(statustext(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                "Mission start denied: no mission",
                            ));
                            MavResult::MAV_RESULT_DENIED
                        } else if !g.armed {
                            out.push(statustext(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                "Mission start denied: disarmed",
                            ));
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        } else {
                            g.flight = Some((0, 0.0));
                            MavResult::MAV_RESULT_ACCEPTED
                        }
                    }
                    _ => MavResult::MAV_RESULT_ACCEPTED,
                };
                out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                    ..COMMAND_ACK_DATA::DEFAULT
                }));
                out.push(heartbeat(g.armed));
            }
        }
        MavMessage::PARAM_REQUEST_LIST(_) => {
            let skip = if g.lists_served == 0 {
                cfg.skip_in_list.clone()
            } else {
                Vec::new()
            };
            g.lists_served += 1;
            out.extend(
                (0..TABLE.len())
                    .filter(|i| !skip.contains(i))
                    .map(|i| param_value(&g.params, i)),
            );
        }
        MavMessage::PARAM_REQUEST_READ(r) => {
            let index = if r.param_index >= 0 {
                Some(r.param_index as usize)
            } else {
                params::index_of(&param_name(&r.param_id))
            };
            match index {
                Some(i) => out.push(param_value(&g.params, i)),
                None => out.push(statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("no parameter {}", param_name(&r.param_id)),
                )),
            }
        }
        MavMessage::PARAM_SET(p) => {
            let name = param_name(&p.param_id);
            if let Some(i) = params::index_of(&name) {
                if let Err(e) = g
                    .params
                    .set(&name, decode_param(p.param_type, p.param_value))
                {
                    out.push(statustext(
                        MavSeverity::MAV_SEVERITY_ERROR,
                        &format!("Param set refused: {e}"),
                    ));
                }
                out.push(param_value(&g.params, i));
            }
        }
        MavMessage::MISSION_COUNT(c) => {
            g.upload = Some((c.count, Vec::new()));
            out.push(request(0));
        }
        MavMessage::MISSION_ITEM_INT(it) => {
            if let Some((count, mut items)) = g.upload.take() {
                if it.seq as usize == items.len() {
                    items.push(it.clone());
                }
                if items.len() < count as usize {
                    out.push(request(items.len() as u16));
                    g.upload = Some((count, items));
                } else {
                    match items_to_mission(&items, None) {
                        Ok(m) => {
                            g.mission = Some(m);
                            out.push(ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                        }
                        Err(r) => {
                            out.push(statustext(
                                MavSeverity::MAV_SEVERITY_ERROR,
                                &format!("Mission refused: item {}: {}", r.seq, r.why),
                            ));
                            out.push(ack(r.result));
                        }
                    }
                }
            }
        }
        MavMessage::MISSION_REQUEST_LIST(_) => {
            let count = g.mission.as_ref().map_or(0, |m| m.len() as u16);
            out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: 255,
                target_component: 190,
                ..MISSION_COUNT_DATA::DEFAULT
            }));
        }
        MavMessage::MISSION_REQUEST_INT(r) => {
            let items = g.mission.as_ref().map(mission_to_items).unwrap_or_default();
            match items.get(r.seq as usize) {
                Some(it) => {
                    let mut it = it.clone();
                    it.target_system = 255;
                    it.target_component = 190;
                    out.push(MavMessage::MISSION_ITEM_INT(it));
                }
                None => out.push(ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)),
            }
        }
        MavMessage::MISSION_CLEAR_ALL(_) => {
            g.mission = None;
            out.push(ack(MavMissionResult::MAV_MISSION_ACCEPTED));
        }
        _ => {}
    }
}

impl FakeVehicle {
    pub async fn start(cfg: FakeConfig) -> FakeVehicle {
        Self::start_at(cfg, "127.0.0.1:0").await
    }

    /// On a given local address, for manual runs of the TUI against it.
    pub async fn start_at(cfg: FakeConfig, addr: &str) -> FakeVehicle {
        let sock = Arc::new(UdpSocket::bind(addr).await.unwrap());
        let port = sock.local_addr().unwrap().port();
        let state = Arc::new(Mutex::new(FakeState::default()));
        let mut tasks = Vec::new();

        let (s, st) = (sock.clone(), state.clone());
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(TICK_MS));
            let mut n = 0u32;
            loop {
                tick.tick().await;
                n += 1;
                let out = telemetry(&mut st.lock().unwrap(), n);
                send_all(&s, &st, out).await;
            }
        }));

        let (s, st) = (sock.clone(), state.clone());
        tasks.push(tokio::spawn(async move {
            let mut buf = vec![0u8; 2048];
            let mut ignored = 0;
            loop {
                let Ok((n, from)) = s.recv_from(&mut buf).await else {
                    continue;
                };
                let Some((header, msg)) = gcs::tlog::decode_frame(&buf[..n]) else {
                    continue;
                };
                let first = {
                    let mut g = st.lock().unwrap();
                    let first = g.peer.is_none();
                    g.peer = Some(from);
                    g.received.push((header, msg.clone()));
                    first
                };
                let mut out = Vec::new();
                if first {
                    out.push(heartbeat(false));
                }
                respond(
                    &mut st.lock().unwrap(),
                    &cfg,
                    &mut ignored,
                    &header,
                    &msg,
                    &mut out,
                );
                send_all(&s, &st, out).await;
            }
        }));
        FakeVehicle { port, state, tasks }
    }

    pub fn address(&self) -> String {
        format!("udpout:127.0.0.1:{}", self.port)
    }

    /// What the ground station sent of one message type.
    pub fn count_received(&self, pred: impl Fn(&MavMessage) -> bool) -> usize {
        self.state
            .lock()
            .unwrap()
            .received
            .iter()
            .filter(|(_, m)| pred(m))
            .count()
    }
}
