//! The ground link as the control loop sees it: drains received messages into the
//! services, sends what they produce, and hands parameter changes to a writer thread.
//! Shared by `--hal sim` and `--hal pi`; it never blocks the loop.

use super::services::Services;
use super::transport::{self, LinkSpec, SigningShared};
use super::udp::{self, Link};
use crate::flight::{FlightCore, ParamCheck};
use crate::hal::control_loop::{LinkPort, LoopStatus};
use mavlink::dialects::common::{MavMessage, MavSeverity};
use std::path::PathBuf;
use std::time::Instant;

/// Loop-time statistics go out as STATUSTEXT this often, µs of vehicle time.
const LOOP_STATS_PERIOD_US: u64 = 5_000_000;

pub struct MavlinkPort {
    link: Link,
    pub services: Services,
    out: Vec<MavMessage>,
    persist: Option<std::sync::mpsc::SyncSender<String>>,
    /// The geofence and rally lists' writer, beside the parameter file.
    persist_fence: Option<std::sync::mpsc::SyncSender<String>>,
    checker: ParamChecker,
    wall0: Instant,
    next_stats_us: u64,
    /// Hardware fault flags already announced.
    hal_flags_reported: u32,
    /// Signing refusals already announced, and when (wall µs), for the rate limit.
    refusals_reported: u64,
    refusals_reported_wall_us: u64,
    next_refusal_counter_wall_us: u64,
}

/// Signing refusals are announced at most this often (STATUSTEXT), wall µs.
const REFUSAL_TEXT_PERIOD_US: u64 = 5_000_000;
/// The refusal counter (NAMED_VALUE_INT "SIGN_REJ") goes out this often, wall µs.
const REFUSAL_COUNTER_PERIOD_US: u64 = 1_000_000;
/// The counter's name, as a GCS shows it (MAVProxy, QGC's MAVLink inspector).
pub const REFUSAL_COUNTER_NAME: &str = "SIGN_REJ";

impl MavlinkPort {
    /// Opens the links; `params_path` receives every accepted parameter change.
    pub fn start(
        links: Vec<LinkSpec>,
        signing: SigningShared,
        params_path: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let mut services = Services::new();
        services.offload_param_checks(true);
        let fence_path = params_path.as_deref().map(fence_file);
        let mut out = Vec::with_capacity(256);
        if let Some(text) = fence_path
            .as_ref()
            .and_then(|p| std::fs::read_to_string(p).ok())
        {
            if let Err(e) = services.restore_lists(&text) {
                let path = fence_path.as_ref().expect("read above").display();
                let text = format!("Geofence file {path} not restored: {e}");
                crate::say!("autopilot: {text}");
                services.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, &mut out);
            }
        }
        Ok(MavlinkPort {
            link: transport::start(links, signing)?,
            services,
            out,
            persist_fence: fence_path.map(|p| persistence_thread(p, "geofence")),
            persist: params_path.map(|p| persistence_thread(p, "params")),
            checker: ParamChecker::start(),
            wall0: Instant::now(),
            next_stats_us: LOOP_STATS_PERIOD_US,
            hal_flags_reported: 0,
            refusals_reported: 0,
            refusals_reported_wall_us: 0,
            next_refusal_counter_wall_us: 0,
        })
    }

    /// The link's send queue, for threads off the control loop (log download, disk
    /// warnings: link/log_transfer.rs).
    pub fn outbound(&self) -> tokio::sync::mpsc::Sender<udp::Outgoing> {
        self.link.outbound.clone()
    }

    pub fn warn(&mut self, text: &str) {
        self.services
            .statustext(MavSeverity::MAV_SEVERITY_WARNING, text, &mut self.out);
    }

    /// One pass after a control tick: inbound messages, streams, events, persistence.
    pub fn service(&mut self, core: &mut FlightCore, now_us: u64) {
        let wall_us = self.wall0.elapsed().as_micros() as u64;
        while let Ok(inb) = self.link.inbound.try_recv() {
            match inb {
                udp::Inbound::Message(header, message) => {
                    self.services
                        .handle(core, &header, &message, now_us, wall_us, &mut self.out)
                }
                udp::Inbound::Unparsed(header, u) => {
                    if let Some(ack) =
                        self.services
                            .handle_unparsed(&header, &u, wall_us, &mut self.out)
                    {
                        let _ = self.link.outbound.try_send(udp::Outgoing::CommandAck(ack));
                    }
                }
            }
        }
        // Attitude-weight changes are checked over the flight envelope on their own thread.
        if let Ok(done) = self.checker.done.try_recv() {
            self.services.finish_param_check(core, &done, &mut self.out);
        }
        if let Some(check) = self.services.next_param_check(core, &mut self.out) {
            self.checker.send(check);
        }
        self.signing_reports(wall_us);
        self.services.poll(core, now_us, wall_us, &mut self.out);
        let effects = self.services.take_effects();
        if effects.params_changed {
            if let Some(p) = &self.persist {
                let _ = p.try_send(core.params().to_toml());
            }
        }
        if effects.fence_changed {
            if let Some(p) = &self.persist_fence {
                let _ = p.try_send(self.services.lists_text());
            }
        }
        for m in self.out.drain(..) {
            // A full queue drops telemetry rather than stall the control loop.
            let _ = self.link.outbound.try_send(m.into());
        }
    }
}

impl MavlinkPort {
    /// Link notices as STATUSTEXT; signing refusals counted on NAMED_VALUE_INT
    /// "SIGN_REJ" (1 Hz while signing is on) and told in a STATUSTEXT at most every 5 s.
    fn signing_reports(&mut self, wall_us: u64) {
        while let Ok(n) = self.link.notices.try_recv() {
            let severity = match n.severity {
                0..=2 => MavSeverity::MAV_SEVERITY_CRITICAL,
                3 => MavSeverity::MAV_SEVERITY_ERROR,
                4 => MavSeverity::MAV_SEVERITY_WARNING,
                5 => MavSeverity::MAV_SEVERITY_NOTICE,
                _ => MavSeverity::MAV_SEVERITY_INFO,
            };
            self.services.statustext(severity, &n.text, &mut self.out);
        }
        let (on, refused, last) = {
            let s = self.link.signing.lock().expect("signing state");
            (s.signing.is_some(), s.refused, s.last_refusal)
        };
        if (on || refused > 0) && wall_us >= self.next_refusal_counter_wall_us {
            self.next_refusal_counter_wall_us = wall_us + REFUSAL_COUNTER_PERIOD_US;
            let mut name = [0u8; 10];
            name[..REFUSAL_COUNTER_NAME.len()].copy_from_slice(REFUSAL_COUNTER_NAME.as_bytes());
            self.out.push(MavMessage::NAMED_VALUE_INT(
                mavlink::dialects::common::NAMED_VALUE_INT_DATA {
                    time_boot_ms: (wall_us / 1000) as u32,
                    name: name.into(),
                    value: refused.min(i32::MAX as u64) as i32,
                },
            ));
        }
        if refused > self.refusals_reported
            && (self.refusals_reported == 0
                || wall_us >= self.refusals_reported_wall_us + REFUSAL_TEXT_PERIOD_US)
        {
            let new = refused - self.refusals_reported;
            self.refusals_reported = refused;
            self.refusals_reported_wall_us = wall_us;
            let detail = last.map_or(String::new(), |(why, id, sys, _)| {
                let name = <MavMessage as mavlink::Message>::default_message_from_id(id)
                    .map(|m| mavlink::Message::message_name(&m).to_string())
                    .unwrap_or_else(|| format!("id {id}"));
                format!(": {} {name} from {sys}", why.text())
            });
            // "Signing refused 1: unsigned COMMAND_LONG from 255": one STATUSTEXT.
            let text = format!("Signing refused {new}{detail}");
            self.services
                .statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, &mut self.out);
        }
    }
}

impl LinkPort for MavlinkPort {
    fn after_step(&mut self, core: &mut FlightCore, status: &LoopStatus<'_>, now_us: u64) {
        if now_us >= self.next_stats_us {
            self.next_stats_us = now_us + LOOP_STATS_PERIOD_US;
            let mut text = [0u8; 50];
            let line = status.stats.status_text(&mut text).to_string();
            self.services
                .statustext(MavSeverity::MAV_SEVERITY_INFO, &line, &mut self.out);
        }
        // What the hardware layer knows reaches the services: no side channels.
        if let Some(origin) = status.origin {
            if self.services.home().is_none() {
                self.services.set_home(origin);
            }
        }
        self.services.lidar_range_m = status.lidar_range_m;
        self.services.hal_health = Some(status.health);
        let new_faults = status.health.flags & !self.hal_flags_reported;
        if new_faults != 0 {
            self.hal_flags_reported |= new_faults;
            if let Some(text) = super::services::hal_fault_text(new_faults) {
                self.services
                    .statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text, &mut self.out);
            }
        }
        self.service(core, now_us);
    }
}

/// Runs [`ParamCheck`]s (milliseconds of Riccati solves each) off the control thread.
struct ParamChecker {
    todo: std::sync::mpsc::SyncSender<ParamCheck>,
    done: std::sync::mpsc::Receiver<ParamCheck>,
}

impl ParamChecker {
    fn start() -> Self {
        // The services hand out one check at a time, so one slot each way never blocks.
        let (todo, rx) = std::sync::mpsc::sync_channel::<ParamCheck>(1);
        let (tx, done) = std::sync::mpsc::sync_channel::<ParamCheck>(1);
        std::thread::Builder::new()
            .name("param-check".into())
            .spawn(move || {
                while let Ok(mut check) = rx.recv() {
                    check.run();
                    if tx.send(check).is_err() {
                        break;
                    }
                }
            })
            .expect("spawn the parameter checker");
        ParamChecker { todo, done }
    }

    fn send(&self, check: ParamCheck) {
        self.todo
            .try_send(check)
            .expect("one check at a time: the slot is free");
    }
}

/// Saves the parameter table off the control thread, newest first, atomically.
/// The geofence and rally lists are kept beside the parameter file: `params.fence.json`.
pub fn fence_file(params_path: &std::path::Path) -> PathBuf {
    params_path.with_extension("fence.json")
}

/// Writes the newest text it is sent to `path`, atomically, off the control thread.
fn persistence_thread(path: PathBuf, what: &str) -> std::sync::mpsc::SyncSender<String> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<String>(4);
    let what = what.to_string();
    std::thread::Builder::new()
        .name(what.clone())
        .spawn(move || {
            while let Ok(mut text) = rx.recv() {
                // Only the newest table matters.
                while let Ok(newer) = rx.try_recv() {
                    text = newer;
                }
                if let Err(e) = params::write_atomic(&path, text.as_bytes()) {
                    crate::say!("autopilot: cannot save {what} to {}: {e}", path.display());
                }
            }
        })
        .expect("spawn a file writer");
    tx
}
