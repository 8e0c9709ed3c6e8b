//! The MAVLink link: a rust-mavlink connection chosen by address string (`udpin:`,
//! `udpout:`, `tcpout:` …) and three tokio tasks, so nothing else ever waits on the
//! network: one receives and parses frames, one serializes and sends ours (from
//! 255/190, with our own sequence numbers), and one sends our HEARTBEAT at 1 Hz (the
//! vehicle counts ground-station loss from it). Every frame, both ways, goes to the tlog.

use crate::tlog::{unix_now_us, TlogWriter};
use anyhow::Context;
use autopilot::link::protocol::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use mavlink::dialects::common::*;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

// Messages are nearly all the events; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
pub enum LinkEvent {
    Message(MavHeader, MavMessage),
    /// The transport failed for good (a closed TCP connection); UDP never ends.
    Closed(String),
}

type SharedTlog = Arc<Mutex<TlogWriter<BufWriter<File>>>>;

pub struct Link {
    tx: mpsc::UnboundedSender<MavMessage>,
    pub rx: mpsc::UnboundedReceiver<LinkEvent>,
    tasks: Vec<JoinHandle<()>>,
    tlog: Option<SharedTlog>,
}

/// Our HEARTBEAT: a ground station, not an autopilot (QGC's).
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn log_frame(tlog: &Option<SharedTlog>, frame: &[u8]) {
    if let Some(t) = tlog {
        // A full disk must not stop the link; the log is best effort.
        let _ = t.lock().expect("tlog lock").write(unix_now_us(), frame);
    }
}

impl Link {
    /// Opens `address` and starts the tasks; `tlog` records every frame there.
    pub async fn open(address: &str, tlog: Option<&Path>) -> anyhow::Result<Link> {
        let tlog = match tlog {
            Some(path) => {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create {}", dir.display()))?;
                }
                let file = File::create(path)
                    .with_context(|| format!("cannot create the tlog {}", path.display()))?;
                Some(Arc::new(Mutex::new(TlogWriter::new(BufWriter::new(file)))))
            }
            None => None,
        };
        let mut conn = mavlink::connect_async::<MavMessage>(address)
            .await
            .with_context(|| format!("cannot open {address}"))?;
        conn.set_allow_recv_any_version(true);
        let conn = Arc::new(conn);
        let (tx, mut out_rx) = mpsc::unbounded_channel::<MavMessage>();
        let (ev_tx, rx) = mpsc::unbounded_channel();
        let mut tasks = Vec::new();

        let (c, log) = (conn.clone(), tlog.clone());
        tasks.push(tokio::spawn(async move {
            loop {
                match c.recv_raw().await {
                    Ok(raw) => {
                        let frame = match &raw {
                            MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
                            MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
                        };
                        log_frame(&log, frame);
                        let header = MavHeader {
                            system_id: raw.system_id(),
                            component_id: raw.component_id(),
                            sequence: raw.sequence(),
                        };
                        // Messages outside the common dialect are logged but not parsed.
                        if let Ok(msg) =
                            MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
                        {
                            if ev_tx.send(LinkEvent::Message(header, msg)).is_err() {
                                break;
                            }
                        }
                    }
                    Err(e) => {
                        let _ = ev_tx.send(LinkEvent::Closed(e.to_string()));
                        break;
                    }
                }
            }
        }));

        let (c, log) = (conn.clone(), tlog.clone());
        tasks.push(tokio::spawn(async move {
            let mut seq: u8 = 0;
            while let Some(msg) = out_rx.recv().await {
                let mut raw = MAVLinkV2MessageRaw::new();
                let header = MavHeader {
                    system_id: GCS_SYSTEM_ID as u32,
                    component_id: GCS_COMPONENT_ID,
                    sequence: seq,
                };
                raw.serialize_message(header, &msg);
                // Ok(0) is a udpin link that has heard no peer yet: nothing went out.
                if let Ok(n) = c.send_raw(&MAVLinkMessageRaw::V2(raw)).await {
                    if n > 0 {
                        log_frame(&log, raw.raw_bytes());
                        seq = seq.wrapping_add(1);
                    }
                }
            }
        }));

        let (htx, log) = (tx.clone(), tlog.clone());
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tick.tick().await;
                if htx.send(gcs_heartbeat()).is_err() {
                    break;
                }
                if let Some(t) = &log {
                    let _ = t.lock().expect("tlog lock").flush();
                }
            }
        }));

        Ok(Link {
            tx,
            rx,
            tasks,
            tlog,
        })
    }

    pub fn send(&self, msg: MavMessage) {
        // The send task lives as long as the link.
        let _ = self.tx.send(msg);
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        if let Some(t) = &self.tlog {
            if let Ok(mut w) = t.lock() {
                let _ = w.flush();
            }
        }
    }
}
