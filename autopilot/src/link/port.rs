//! The ground link as the control loop sees it: drains received messages into the
//! services, sends what they produce, and hands parameter changes to a writer thread.
//! Shared by `--hal sim` and `--hal pi`; it never blocks the loop.

use super::services::Services;
use super::udp::{self, Endpoint, Link};
use crate::flight::FlightCore;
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
    wall0: Instant,
    next_stats_us: u64,
    /// Hardware fault flags already announced.
    hal_flags_reported: u32,
}

impl MavlinkPort {
    /// Binds the endpoints; `params_path` receives every accepted parameter change.
    pub fn start(endpoints: Vec<Endpoint>, params_path: Option<PathBuf>) -> anyhow::Result<Self> {
        Ok(MavlinkPort {
            link: udp::start(endpoints)?,
            services: Services::new(),
            out: Vec::with_capacity(256),
            persist: params_path.map(persistence_thread),
            wall0: Instant::now(),
            next_stats_us: LOOP_STATS_PERIOD_US,
            hal_flags_reported: 0,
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
        self.services.poll(core, now_us, wall_us, &mut self.out);
        if self.services.take_effects().params_changed {
            if let Some(p) = &self.persist {
                let _ = p.try_send(core.params().to_toml());
            }
        }
        for m in self.out.drain(..) {
            // A full queue drops telemetry rather than stall the control loop.
            let _ = self.link.outbound.try_send(m.into());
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

/// Saves the parameter table off the control thread, newest first, atomically.
fn persistence_thread(path: PathBuf) -> std::sync::mpsc::SyncSender<String> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<String>(4);
    std::thread::Builder::new()
        .name("params".into())
        .spawn(move || {
            while let Ok(mut text) = rx.recv() {
                // Only the newest table matters.
                while let Ok(newer) = rx.try_recv() {
                    text = newer;
                }
                if let Err(e) = params::write_atomic(&path, text.as_bytes()) {
                    eprintln!(
                        "autopilot: cannot save parameters to {}: {e}",
                        path.display()
                    );
                }
            }
        })
        .expect("spawn the parameter writer");
    tx
}
