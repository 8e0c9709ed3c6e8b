//! The MAVLink link: a rust-mavlink connection chosen by address string (`udpin:`,
//! `udpout:`, `tcpout:` …) and three tokio tasks, so nothing else ever waits on the
//! network: one receives and parses frames, one serializes and sends ours (from
//! 255/190, with our own sequence numbers), and one sends our HEARTBEAT at 1 Hz (the
//! vehicle counts ground-station loss from it). Every frame, both ways, goes to the tlog.
//!
//! A `tcpout:` link whose connection drops (the vehicle restarted, the network went away)
//! reconnects by itself, retrying every 0.25 s doubling to 2 s, and says so on
//! [`Link::status`]: "Link lost: …; reconnecting to …" and "Link reconnected to … after
//! N s". Messages sent while it is down are dropped, as on a radio link.

use crate::tlog::{unix_now_us, TlogWriter};
use anyhow::Context;
use link_protocol::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};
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

type Conn = Arc<mavlink::AsyncConnection<MavMessage>>;

/// First and longest wait between reconnection attempts.
const RECONNECT_FIRST: Duration = Duration::from_millis(250);
const RECONNECT_MAX: Duration = Duration::from_secs(2);

pub struct Link {
    tx: mpsc::UnboundedSender<MavMessage>,
    pub rx: mpsc::UnboundedReceiver<LinkEvent>,
    /// Human-readable link state changes (lost, reconnected), for the log.
    pub status: mpsc::UnboundedReceiver<String>,
    tasks: Vec<JoinHandle<()>>,
    tlog: Option<SharedTlog>,
}

/// Our HEARTBEAT: a ground station, not an autopilot (QGC's); shared with sim-bridge.
pub use link_protocol::gcs_heartbeat;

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
        let conn = connect(address)
            .await
            .with_context(|| format!("cannot open {address}"))?;
        let reconnects = address.starts_with("tcpout:");
        let current: Arc<tokio::sync::RwLock<Option<Conn>>> =
            Arc::new(tokio::sync::RwLock::new(Some(conn.clone())));
        let (tx, mut out_rx) = mpsc::unbounded_channel::<MavMessage>();
        let (ev_tx, rx) = mpsc::unbounded_channel();
        let (status_tx, status) = mpsc::unbounded_channel();
        let mut tasks = Vec::new();

        let (log, cur, address) = (tlog.clone(), current.clone(), address.to_string());
        tasks.push(tokio::spawn(async move {
            let mut c = conn;
            loop {
                let why = match receive(&c, &log, &ev_tx).await {
                    Ok(()) => return,
                    Err(why) => why,
                };
                if !reconnects {
                    let _ = ev_tx.send(LinkEvent::Closed(why));
                    return;
                }
                *cur.write().await = None;
                if status_tx
                    .send(format!("Link lost: {why}; reconnecting to {address}"))
                    .is_err()
                {
                    return;
                }
                let down = std::time::Instant::now();
                let mut wait = RECONNECT_FIRST;
                c = loop {
                    tokio::time::sleep(wait).await;
                    match connect(&address).await {
                        Ok(c) => break c,
                        Err(_) => wait = (wait * 2).min(RECONNECT_MAX),
                    }
                };
                *cur.write().await = Some(c.clone());
                let _ = status_tx.send(format!(
                    "Link reconnected to {address} after {:.1} s",
                    down.elapsed().as_secs_f64()
                ));
            }
        }));

        let (cur, log) = (current.clone(), tlog.clone());
        tasks.push(tokio::spawn(async move {
            let mut seq: u8 = 0;
            while let Some(msg) = out_rx.recv().await {
                let Some(c) = cur.read().await.clone() else {
                    // Down: dropped, as a radio would.
                    continue;
                };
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
            status,
            tasks,
            tlog,
        })
    }

    pub fn send(&self, msg: MavMessage) {
        // The send task lives as long as the link.
        let _ = self.tx.send(msg);
    }
}

async fn connect(address: &str) -> std::io::Result<Conn> {
    let mut conn = mavlink::connect_async::<MavMessage>(address).await?;
    conn.set_allow_recv_any_version(true);
    Ok(Arc::new(conn))
}

/// Receives until the transport fails (`Err(why)`) or nobody listens any more (`Ok`).
async fn receive(
    c: &Conn,
    log: &Option<SharedTlog>,
    ev_tx: &mpsc::UnboundedSender<LinkEvent>,
) -> Result<(), String> {
    loop {
        let raw = c.recv_raw().await.map_err(|e| e.to_string())?;
        let frame = match &raw {
            MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
            MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
        };
        log_frame(log, frame);
        let header = MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        // Messages outside the common dialect are logged but not parsed.
        if let Ok(msg) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            if ev_tx.send(LinkEvent::Message(header, msg)).is_err() {
                return Ok(());
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::TcpListener;

    fn vehicle_heartbeat() -> Vec<u8> {
        let mut v = Vec::new();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            ..HEARTBEAT_DATA::DEFAULT
        });
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        mavlink::write_v2_msg(&mut v, h, &hb).unwrap();
        v
    }

    async fn next_message(link: &mut Link) -> MavHeader {
        let ev = tokio::time::timeout(Duration::from_secs(5), link.rx.recv())
            .await
            .expect("a message within 5 s")
            .expect("link alive");
        match ev {
            LinkEvent::Message(h, _) => h,
            LinkEvent::Closed(why) => panic!("a tcpout link must not close: {why}"),
        }
    }

    async fn next_status(link: &mut Link) -> String {
        tokio::time::timeout(Duration::from_secs(5), link.status.recv())
            .await
            .expect("a status within 5 s")
            .expect("link alive")
    }

    #[tokio::test(flavor = "current_thread")]
    async fn tcp_link_reconnects_by_itself_and_says_so() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut link = Link::open(&format!("tcpout:{addr}"), None).await.unwrap();
        let (mut sock, _) = listener.accept().await.unwrap();
        sock.write_all(&vehicle_heartbeat()).await.unwrap();
        assert_eq!(next_message(&mut link).await.system_id, 1);

        // The vehicle goes away.
        drop(sock);
        let lost = next_status(&mut link).await;
        assert!(
            lost.starts_with("Link lost") && lost.contains(&addr.to_string()),
            "{lost}"
        );

        // It comes back: the link reconnects without being asked and says so.
        let (mut sock, _) = tokio::time::timeout(Duration::from_secs(5), listener.accept())
            .await
            .expect("reconnected within 5 s")
            .unwrap();
        let back = next_status(&mut link).await;
        assert!(back.starts_with("Link reconnected to"), "{back}");
        sock.write_all(&vehicle_heartbeat()).await.unwrap();
        assert_eq!(next_message(&mut link).await.system_id, 1);
        // And our side talks again: the 1 Hz GCS heartbeat arrives on the new connection.
        let mut buf = [0u8; 64];
        let n = tokio::time::timeout(Duration::from_secs(3), sock.read(&mut buf))
            .await
            .expect("our heartbeat within 3 s")
            .unwrap();
        assert!(n > 0 && buf[0] == mavlink::MAV_STX_V2, "{:?}", &buf[..n]);
    }
}
