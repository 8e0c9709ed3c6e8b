//! The headless ground station behind `sim-bridge --mission`: over MAVLink UDP to the
//! autopilot's ground-station port it uploads the mission, arms, starts it and waits for
//! the landing and disarm, as a pilot with QGroundControl would. The conversation is the
//! ground station's own: the client microservices of `link_protocol::client` (the same
//! state machines `gcs` runs), driven here over a blocking socket.

use link_protocol::client::{CommandService, Incoming, MissionUpload, Service, Target};
use link_protocol::codes::RefusalReason;
use link_protocol::mission::{Mission, MissionItem};
use link_protocol::timing::GCS_HEARTBEAT_PERIOD_US;
use link_protocol::{
    gcs_heartbeat, heartbeat, wire, StatusTextJoiner, GCS_COMPONENT_ID, GCS_SYSTEM_ID,
};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::collections::VecDeque;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Arming is retried this long while the pre-arm checks fail (the estimator settling).
const ARM_PATIENCE: Duration = Duration::from_secs(30);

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

/// One message from the vehicle, with the STATUSTEXT it completed.
struct Inbound {
    header: MavHeader,
    msg: MavMessage,
    text: Option<(MavSeverity, String)>,
}

struct Client {
    sock: UdpSocket,
    seq: u8,
    clock: Instant,
    last_hb_us: Option<u64>,
    joiner: StatusTextJoiner,
    /// Messages parsed from a datagram and not yet handed out.
    pending: VecDeque<(MavHeader, MavMessage)>,
    target: Option<Target>,
    /// The vehicle's ground-station port (18570 + instance).
    vehicle: std::net::SocketAddr,
}

impl Client {
    /// A client on an ephemeral local UDP port, polling every 50 ms.
    fn bind(vehicle_port: u16) -> Result<Client, String> {
        let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|e| e.to_string())?;
        Ok(Client {
            sock,
            seq: 0,
            clock: Instant::now(),
            last_hb_us: None,
            joiner: StatusTextJoiner::default(),
            pending: VecDeque::new(),
            target: None,
            vehicle: std::net::SocketAddr::from(([127, 0, 0, 1], vehicle_port)),
        })
    }

    fn now_us(&self) -> u64 {
        self.clock.elapsed().as_micros() as u64
    }

    fn send(&mut self, msg: &MavMessage) {
        let mut buf = Vec::with_capacity(300);
        let h = MavHeader {
            system_id: GCS_SYSTEM_ID as u32,
            component_id: GCS_COMPONENT_ID,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        if mavlink::write_v2_msg(&mut buf, h, msg).is_ok() {
            let _ = self.sock.send_to(&buf, self.vehicle);
        }
    }

    fn send_all(&mut self, out: &mut Vec<MavMessage>) {
        for m in std::mem::take(out) {
            self.send(&m);
        }
    }

    /// Next message from the vehicle before `until`, keeping our own heartbeat going.
    fn recv(&mut self, until: Instant) -> Option<Inbound> {
        let mut buf = [0u8; 2048];
        loop {
            let now = self.now_us();
            if self
                .last_hb_us
                .is_none_or(|t| now.saturating_sub(t) >= GCS_HEARTBEAT_PERIOD_US)
            {
                self.last_hb_us = Some(now);
                self.send(&gcs_heartbeat());
            }
            if let Some((header, msg)) = self.pending.pop_front() {
                if let MavMessage::HEARTBEAT(hb) = &msg {
                    if self.target.is_none() && heartbeat::is_vehicle(hb) {
                        self.target = Some(Target {
                            system: header.system_id as u8,
                            component: header.component_id,
                        });
                    }
                }
                let text = match &msg {
                    MavMessage::STATUSTEXT(st) => self.joiner.push(st).map(|t| (st.severity, t)),
                    _ => None,
                };
                return Some(Inbound { header, msg, text });
            }
            if Instant::now() >= until {
                return None;
            }
            if let Ok(n) = self.sock.recv(&mut buf) {
                self.pending.extend(wire::parse_datagram(&buf[..n]));
            }
        }
    }

    /// Runs one client service to its outcome (services have their own timeouts).
    fn run<S: Service>(&mut self, svc: &mut S) -> S::Output {
        let mut out = Vec::new();
        svc.start(self.now_us(), &mut out);
        self.send_all(&mut out);
        loop {
            if let Some(inb) = self.recv(Instant::now() + Duration::from_millis(20)) {
                if let Some((severity, text)) = &inb.text {
                    autopilot::say!("vehicle: {text}");
                    svc.status_text(*severity, text);
                }
                let rx = Incoming {
                    header: &inb.header,
                    msg: &inb.msg,
                    now_us: self.now_us(),
                };
                let done = svc.handle(rx, &mut out);
                self.send_all(&mut out);
                if let Some(r) = done {
                    return r;
                }
            }
            let done = svc.poll(self.now_us(), &mut out);
            self.send_all(&mut out);
            if let Some(r) = done {
                return r;
            }
        }
    }

    /// A command that must be accepted; `retry_while` refusals are tried again after 0.5 s
    /// until `patience` has passed.
    fn command(
        &mut self,
        make: impl Fn() -> CommandService,
        retry_while: Option<RefusalReason>,
        patience: Duration,
    ) -> Result<(), String> {
        let give_up = Instant::now() + patience;
        loop {
            let reply = self.run(&mut make()).map_err(|e| e.to_string())?;
            if reply.accepted() {
                return Ok(());
            }
            if reply.refusal.is_none() || reply.refusal != retry_while || Instant::now() >= give_up
            {
                return Err(reply.summary());
            }
            // Not ready yet (estimator settling): try again shortly.
            let until = Instant::now() + Duration::from_millis(500);
            while self.recv(until).is_some() {}
        }
    }
}

/// The hold items' windows in the vehicle's time (s), from its telemetry stamps. Each opens
/// at the first stamp after MISSION_CURRENT names a hold and closes at the last stamp before
/// its MISSION_ITEM_REACHED, so it lies inside the hold however far this client's wall
/// clock lags a fast simulation (a flag set as messages arrive let the descent after the
/// hold into the hold error: 0.03-0.06 m in three of eight runs at 40-160x real time,
/// against 0.012-0.015 m).
#[derive(Clone, Debug, Default)]
pub struct HoldWindows {
    pub spans: Vec<(f64, f64)>,
    /// The hold item being flown, once MISSION_CURRENT named it.
    current: Option<u16>,
    /// Its window opens at the next stamp.
    pending: bool,
}

impl HoldWindows {
    pub fn contains(&self, t_s: f64) -> bool {
        self.spans.iter().any(|&(a, b)| t_s >= a && t_s <= b)
    }

    fn stamp(&mut self, t_s: f64) {
        if self.pending {
            self.spans.push((t_s, f64::INFINITY));
            self.pending = false;
        }
    }

    fn current(&mut self, seq: u16, is_hold: bool, now_s: f64) {
        if is_hold && self.current != Some(seq) {
            self.close(now_s);
            self.current = Some(seq);
            self.pending = true;
        } else if !is_hold {
            self.close(now_s);
        }
    }

    fn close(&mut self, last_stamp_s: f64) {
        if let Some(span) = self.spans.last_mut().filter(|s| s.1.is_infinite()) {
            span.1 = last_stamp_s;
        }
        self.current = None;
        self.pending = false;
    }
}

/// Starts the client thread; it sets `done` when the vehicle has landed and disarmed,
/// and keeps `windows` of the hold items flown. `items` are uploaded as they are
/// (a file's frames kept); `mission` is what the vehicle makes of them.
pub fn start(
    mission: Mission,
    items: Vec<MISSION_ITEM_INT_DATA>,
    vehicle_port: u16,
    done: Arc<AtomicBool>,
    windows: Arc<Mutex<HoldWindows>>,
) -> JoinHandle<Result<(), String>> {
    std::thread::spawn(move || {
        let result = fly(&mission, &items, vehicle_port, &windows);
        done.store(true, Ordering::Relaxed);
        result
    })
}

fn fly(
    mission: &Mission,
    items: &[MISSION_ITEM_INT_DATA],
    vehicle_port: u16,
    windows: &Mutex<HoldWindows>,
) -> Result<(), String> {
    let mut c = Client::bind(vehicle_port)?;
    let target = wait_for_prearm(&mut c)?;
    c.run(&mut MissionUpload::new(target, items.to_vec()))
        .map_err(|e| e.to_string())?;
    let patience = ARM_PATIENCE;
    c.command(
        || CommandService::arm(target),
        Some(RefusalReason::PrearmFailed),
        patience,
    )?;
    c.command(
        || CommandService::mission_start(target, Some(items.len() as u16)),
        None,
        Duration::ZERO,
    )?;
    follow(&mut c, target, mission, windows)
}

/// Waits (60 s at most) for the vehicle, then for its pre-arm checks (the estimator
/// converging); the vehicle heard from is the target.
fn wait_for_prearm(c: &mut Client) -> Result<Target, String> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        match c.recv(Instant::now() + Duration::from_millis(200)) {
            Some(Inbound {
                msg: MavMessage::SYS_STATUS(s),
                ..
            }) if c.target.is_some()
                && s.onboard_control_sensors_health
                    .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK) =>
            {
                break
            }
            _ => {}
        }
    }
    c.target.ok_or_else(|| {
        format!(
            "no heartbeat from the autopilot on UDP {}",
            c.vehicle.port()
        )
    })
}

/// Follows the started mission to the disarm, stamping the hold windows; `Ok` if the last
/// item was reached first.
fn follow(
    c: &mut Client,
    target: Target,
    mission: &Mission,
    windows: &Mutex<HoldWindows>,
) -> Result<(), String> {
    let holds: Vec<u16> = mission
        .items()
        .iter()
        .enumerate()
        .filter(|(_, it)| matches!(it, MissionItem::Hold { .. }))
        .map(|(i, _)| i as u16)
        .collect();
    let mut last_reached = None;
    // Simulated time, from the vehicle's own telemetry: a slow machine or speed-up 1 only
    // stretches the wall time, and a stalled simulation is told apart from a long mission.
    let budget_s = flight_budget_s(mission);
    let mut sim_s = 0.0_f64;
    let mut progressed = Instant::now();
    loop {
        if sim_s > budget_s {
            return Err(format!(
                "the mission did not finish within {budget_s:.0} s of simulated flight"
            ));
        }
        if progressed.elapsed() > STALL {
            return Err(format!(
                "the vehicle's clock stood still for {} s: the simulation stalled at {sim_s:.1} s",
                STALL.as_secs()
            ));
        }
        let Some(inb) = c.recv(Instant::now() + Duration::from_millis(200)) else {
            continue;
        };
        if let Some(t) = time_boot_s(&inb.msg) {
            if t > sim_s {
                sim_s = t;
                progressed = Instant::now();
            }
            windows.lock().unwrap_or_else(|p| p.into_inner()).stamp(t);
        }
        if let Some((_, text)) = &inb.text {
            autopilot::say!("vehicle: {text}");
        }
        if inb.header.system_id != target.system as u32 {
            continue;
        }
        match inb.msg {
            MavMessage::MISSION_CURRENT(m) => windows
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .current(m.seq, holds.contains(&m.seq), sim_s),
            MavMessage::MISSION_ITEM_REACHED(r) => {
                last_reached = Some(r.seq);
                if holds.contains(&r.seq) {
                    windows
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .close(sim_s);
                }
            }
            MavMessage::HEARTBEAT(h)
                if inb.header.component_id == target.component
                    && !h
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
}

/// Wall time without the vehicle's clock moving after which the run is called stalled.
const STALL: Duration = Duration::from_secs(60);

/// Simulated seconds a mission may take: its holds twice over, 30 s an item for the rest
/// (climbs, legs, landings), and two minutes for start-up and the pre-arm checks.
pub fn flight_budget_s(mission: &Mission) -> f64 {
    let per_item: f64 = mission
        .items()
        .iter()
        .map(|it| match it {
            MissionItem::Hold { duration_s, .. } => 2.0 * duration_s + 30.0,
            _ => 30.0,
        })
        .sum();
    120.0 + per_item
}

/// The vehicle's boot time a telemetry message carries, s.
fn time_boot_s(msg: &MavMessage) -> Option<f64> {
    let ms = match msg {
        MavMessage::ATTITUDE(m) => m.time_boot_ms,
        MavMessage::LOCAL_POSITION_NED(m) => m.time_boot_ms,
        MavMessage::GLOBAL_POSITION_INT(m) => m.time_boot_ms,
        MavMessage::SYSTEM_TIME(m) => m.time_boot_ms,
        _ => return None,
    };
    Some(f64::from(ms) * 1e-3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hold_window_lies_between_the_stamps_around_its_messages() {
        let mut w = HoldWindows::default();
        w.stamp(1.0);
        // MISSION_CURRENT names the hold (item 1) after the stamp 1.0: it opens at the next
        // stamp, and the repeats of MISSION_CURRENT do not reopen it.
        w.current(1, true, 1.0);
        w.stamp(1.2);
        w.current(1, true, 1.2);
        w.stamp(3.1);
        // MISSION_ITEM_REACHED after the stamp 3.1: it closes there.
        w.close(3.1);
        w.current(2, false, 3.1);
        w.stamp(3.3);
        assert_eq!(w.spans, vec![(1.2, 3.1)]);
        assert!(!w.contains(1.1) && w.contains(1.2) && w.contains(3.1) && !w.contains(3.2));
        // A second hold gets a window of its own.
        w.current(3, true, 3.3);
        w.stamp(5.0);
        w.current(4, false, 7.0);
        assert_eq!(w.spans, vec![(1.2, 3.1), (5.0, 7.0)]);
    }

    #[test]
    fn the_flight_budget_grows_with_the_holds() {
        let short =
            Mission::new(vec![MissionItem::Takeoff { alt_m: 1.0 }, MissionItem::Land]).unwrap();
        assert_eq!(flight_budget_s(&short), 180.0);
        let long = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Hold {
                duration_s: 600.0,
                at: None,
            },
            MissionItem::Land,
        ])
        .unwrap();
        assert_eq!(flight_budget_s(&long), 120.0 + 30.0 + 1230.0 + 30.0);
    }

    #[test]
    fn hold_altitude_is_that_of_the_item_before_the_hold() {
        let m = link_protocol::mission::file::parse(
            include_str!("../../../missions/seed-hover.toml"),
            "seed",
        )
        .unwrap();
        let MissionItem::Takeoff { alt_m } = m.items()[0] else {
            panic!("the seed mission starts with a take-off")
        };
        assert_eq!(hold_altitude(&m), Some(alt_m));
    }
}
