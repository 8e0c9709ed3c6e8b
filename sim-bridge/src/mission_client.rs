//! The headless ground station behind `sim-bridge --mission`: over MAVLink UDP to the
//! autopilot's ground-station port it uploads the mission, arms, starts it and waits for
//! the landing and disarm, as a pilot with QGroundControl would.

use autopilot::link::protocol::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use autopilot::mission::{Mission, MissionItem};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The autopilot's ground-station port (PX4 SITL layout).
const VEHICLE: &str = "127.0.0.1:18570";

/// Altitude the first hold item holds: that of the take-off or waypoint before it.
pub fn hold_altitude(m: &Mission) -> Option<f64> {
    let i = m
        .items()
        .iter()
        .position(|it| matches!(it, MissionItem::Hold { .. }))?;
    if let MissionItem::Hold { at: Some(at), .. } = m.items()[i] {
        return Some(-at.down_m);
    }
    m.items()[..i].iter().rev().find_map(|it| match it {
        MissionItem::Takeoff { alt_m } => Some(*alt_m),
        MissionItem::Waypoint { ned_m, .. } => Some(-ned_m.z),
        _ => None,
    })
}

struct Client {
    sock: UdpSocket,
    seq: u8,
    last_hb: Instant,
}

impl Client {
    fn send(&mut self, msg: &MavMessage) {
        let mut buf = Vec::with_capacity(300);
        let h = MavHeader {
            system_id: GCS_SYSTEM_ID as u32,
            component_id: GCS_COMPONENT_ID,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        if mavlink::write_v2_msg(&mut buf, h, msg).is_ok() {
            let _ = self.sock.send_to(&buf, VEHICLE);
        }
    }

    /// Next message from the vehicle, keeping our own heartbeat going.
    fn recv(&mut self, until: Instant) -> Option<MavMessage> {
        let mut buf = [0u8; 2048];
        loop {
            if self.last_hb.elapsed() >= Duration::from_secs(1) {
                self.last_hb = Instant::now();
                self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    mavtype: MavType::MAV_TYPE_GCS,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    ..HEARTBEAT_DATA::DEFAULT
                }));
            }
            if Instant::now() >= until {
                return None;
            }
            if let Ok(n) = self.sock.recv(&mut buf) {
                if let Some((_, m)) = autopilot::link::udp::parse_datagram(&buf[..n])
                    .into_iter()
                    .next()
                {
                    return Some(m);
                }
            }
        }
    }

    fn command(&mut self, command: MavCmd, p1: f32, p2: f32) -> Result<(), String> {
        for attempt in 0..10u8 {
            self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p1,
                param2: p2,
                param3: f32::NAN,
                param4: f32::NAN,
                param5: f32::NAN,
                param6: f32::NAN,
                param7: f32::NAN,
                command,
                target_system: 1,
                target_component: 1,
                confirmation: attempt,
            }));
            let until = Instant::now() + Duration::from_secs(1);
            let mut last_text = String::new();
            while let Some(m) = self.recv(until) {
                match m {
                    MavMessage::STATUSTEXT(t) => last_text = text_of(&t),
                    MavMessage::COMMAND_ACK(a) if a.command == command => {
                        if a.result == MavResult::MAV_RESULT_ACCEPTED {
                            return Ok(());
                        }
                        if attempt == 9 {
                            return Err(format!(
                                "{command:?} refused ({:?}): {last_text}",
                                a.result
                            ));
                        }
                        // Not ready yet (estimator settling): try again shortly.
                        std::thread::sleep(Duration::from_millis(500));
                        break;
                    }
                    _ => {}
                }
            }
        }
        Err(format!("{command:?}: no answer"))
    }

    fn upload(&mut self, items: &[MISSION_ITEM_INT_DATA]) -> Result<(), String> {
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        self.send(&count);
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut last = Instant::now();
        loop {
            let m = self.recv(Instant::now() + Duration::from_millis(300));
            match m {
                Some(MavMessage::MISSION_REQUEST_INT(r)) => {
                    last = Instant::now();
                    let Some(item) = items.get(r.seq as usize) else {
                        return Err(format!("vehicle asked for item {}", r.seq));
                    };
                    self.send(&MavMessage::MISSION_ITEM_INT(item.clone()));
                }
                Some(MavMessage::MISSION_ACK(a)) => {
                    return if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                        Ok(())
                    } else {
                        Err(format!("mission refused: {:?}", a.mavtype))
                    };
                }
                _ if Instant::now() > deadline => return Err("mission upload timed out".into()),
                _ if last.elapsed() > Duration::from_millis(1500) => {
                    last = Instant::now();
                    self.send(&count);
                }
                _ => {}
            }
        }
    }
}

fn text_of(t: &STATUSTEXT_DATA) -> String {
    let bytes: [u8; 50] = t.text.into();
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(50);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Starts the client thread; it sets `done` when the vehicle has landed and disarmed,
/// and `hold_active` while a hold item is being flown. `items` are uploaded as they are
/// (a file's frames kept); `mission` is what the vehicle makes of them.
pub fn start(
    mission: Mission,
    items: Vec<MISSION_ITEM_INT_DATA>,
    done: Arc<AtomicBool>,
    hold_active: Arc<AtomicBool>,
) -> JoinHandle<Result<(), String>> {
    std::thread::spawn(move || {
        let result = fly(&mission, &items, &hold_active);
        done.store(true, Ordering::Relaxed);
        result
    })
}

fn fly(
    mission: &Mission,
    items: &[MISSION_ITEM_INT_DATA],
    hold_active: &AtomicBool,
) -> Result<(), String> {
    let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(|e| e.to_string())?;
    let mut c = Client {
        sock,
        seq: 0,
        last_hb: Instant::now() - Duration::from_secs(2),
    };
    let start = Instant::now();
    // Wait for the vehicle, then for its pre-arm checks (the estimator converging).
    let mut seen = false;
    while start.elapsed() < Duration::from_secs(60) {
        match c.recv(Instant::now() + Duration::from_millis(200)) {
            Some(MavMessage::HEARTBEAT(_)) => seen = true,
            Some(MavMessage::SYS_STATUS(s))
                if s.onboard_control_sensors_health
                    .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK) =>
            {
                break
            }
            _ => {}
        }
    }
    if !seen {
        return Err("no heartbeat from the autopilot on UDP 18570".into());
    }
    c.upload(items)?;
    c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)?;
    c.command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0)?;
    let holds: Vec<u16> = mission
        .items()
        .iter()
        .enumerate()
        .filter(|(_, it)| matches!(it, MissionItem::Hold { .. }))
        .map(|(i, _)| i as u16)
        .collect();
    let mut last_reached = None;
    let deadline = Instant::now() + Duration::from_secs(600);
    while Instant::now() < deadline {
        match c.recv(Instant::now() + Duration::from_millis(200)) {
            Some(MavMessage::MISSION_CURRENT(m)) => {
                hold_active.store(holds.contains(&m.seq), Ordering::Relaxed)
            }
            Some(MavMessage::MISSION_ITEM_REACHED(r)) => {
                last_reached = Some(r.seq);
                if holds.contains(&r.seq) {
                    hold_active.store(false, Ordering::Relaxed);
                }
            }
            Some(MavMessage::STATUSTEXT(t)) => eprintln!("vehicle: {}", text_of(&t)),
            Some(MavMessage::HEARTBEAT(h))
                if !h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED) =>
            {
                let last = mission.len() as u16 - 1;
                return if last_reached == Some(last) {
                    Ok(())
                } else {
                    Err(format!("disarmed before the mission finished (last item reached: {last_reached:?})"))
                };
            }
            _ => {}
        }
    }
    Err("the mission did not finish within 600 s".into())
}
