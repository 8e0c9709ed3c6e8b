//! The MAVLink link: a rust-mavlink connection chosen by address string (`udpin:`,
//! `udpout:`, `tcpout:` …) and three tokio tasks, so nothing else ever waits on the
//! network: one receives and parses frames, one serializes and sends ours (from
//! 255/190, with our own sequence numbers), and one sends our HEARTBEAT at 1 Hz (the
//! vehicle counts ground-station loss from it). Every frame, both ways, goes to the tlog.
//!
//! A `tcpout:` link whose connection drops (the vehicle restarted, the network went away)
//! reconnects by itself, retrying every 0.25 s doubling to 2 s, and says so on
//! [`Link::status`] as a [`LinkStatus`] (lost, reconnected); the words are the TUI's.
//! Messages sent while it is down are dropped, as on a radio link.
//!
//! With a signing key ([`use_signing_key`], `gcs --signing-key FILE`) every frame we send
//! is MAVLink 2 signed and a received frame is read only if it verifies (or is HEARTBEAT
//! or RADIO_STATUS), with the vehicle's own policy (`link_protocol::signing`);
//! refusals are counted and said on [`Link::status`].

use crate::tlog::{unix_now_us, TlogWriter};
use anyhow::Context;
use link_protocol::signing::{self, Key, KeyFile, Signing};
use link_protocol::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use mavlink::dialects::common::*;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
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

/// What the link reports about itself. A code, not words: the TUI words it where it is shown.
#[derive(Clone, Debug, PartialEq)]
pub enum LinkStatus {
    /// A `tcpout:` connection dropped (`why`), and the link is reconnecting to `address`.
    Lost { address: String, why: String },
    /// Connected again to `address`, after `down_s` seconds down.
    Reconnected { address: String, down_s: f64 },
    /// `frames` refused by signing since the last report; the last one's reason and origin.
    SigningRefused {
        frames: u64,
        last: signing::Refusal,
        message_id: u32,
        system_id: u32,
        component_id: u8,
    },
}

type SharedTlog = Arc<Mutex<TlogWriter<BufWriter<File>>>>;

/// The transport: rust-mavlink's, or for `udpin:` our own that answers every vehicle heard.
#[derive(Clone)]
enum Conn {
    Mav(Arc<mavlink::AsyncConnection<MavMessage>>),
    Peers(Arc<crate::udp_peers::UdpPeers>),
}

impl Conn {
    async fn recv_raw(&self) -> Result<MAVLinkMessageRaw, String> {
        match self {
            Conn::Mav(c) => c.recv_raw().await.map_err(|e| e.to_string()),
            Conn::Peers(p) => p.recv_raw().await.map_err(|e| e.to_string()),
        }
    }

    /// Bytes sent; 0 when there is no peer yet.
    async fn send_raw(&self, raw: &MAVLinkV2MessageRaw) -> Result<usize, String> {
        match self {
            Conn::Mav(c) => c
                .send_raw(&MAVLinkMessageRaw::V2(*raw))
                .await
                .map_err(|e| e.to_string()),
            Conn::Peers(p) => p.send(raw.raw_bytes()).await.map_err(|e| e.to_string()),
        }
    }
}

/// The key every link of this process signs with. Process-wide because every entry point
/// (TUI, subcommands, SITL) opens its link through [`Link::open`].
static SIGNING_KEY: OnceLock<Key> = OnceLock::new();

/// Reads the signing key file; links opened afterwards sign and verify with it.
pub fn use_signing_key(path: &Path) -> anyhow::Result<()> {
    let file = KeyFile::load(path)
        .map_err(anyhow::Error::msg)?
        .ok_or_else(|| anyhow::anyhow!("signing key file {} does not exist (write it with `autopilot signing setup --key-file FILE`)", path.display()))?;
    if file.key.is_zero() {
        anyhow::bail!(
            "signing key file {}: the key is all zeros (signing off)",
            path.display()
        );
    }
    let _ = SIGNING_KEY.set(file.key);
    Ok(())
}

/// Refusals are said on the status channel at most this often.
const REFUSAL_REPORT_PERIOD: Duration = Duration::from_secs(5);

/// First and longest wait between reconnection attempts.
const RECONNECT_FIRST: Duration = Duration::from_millis(250);
const RECONNECT_MAX: Duration = Duration::from_secs(2);

pub struct Link {
    tx: mpsc::UnboundedSender<MavMessage>,
    pub rx: mpsc::UnboundedReceiver<LinkEvent>,
    /// Link state changes (lost, reconnected) and signing refusals, for the log.
    pub status: mpsc::UnboundedReceiver<LinkStatus>,
    tasks: Vec<JoinHandle<()>>,
    tlog: Option<SharedTlog>,
    /// Frames refused by signing (unsigned, bad signature, replayed) since the link opened.
    pub refused: Arc<AtomicU64>,
}

type SharedSigning = Option<Arc<Mutex<Signing>>>;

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
        // The vehicle's address syntax and refusals: `file:` and the like are not links.
        let parsed = link_protocol::address::Address::parse(address).map_err(anyhow::Error::msg)?;
        if let link_protocol::address::Address::Serial { path, .. } = &parsed {
            if !path.exists() {
                anyhow::bail!("serial device {} does not exist", path.display());
            }
        }
        let conn = connect(address)
            .await
            .with_context(|| format!("cannot open {address}"))?;
        let signing: SharedSigning = SIGNING_KEY
            .get()
            .map(|k| Arc::new(Mutex::new(Signing::new(*k, signing::timestamp_now()))));
        let refused = Arc::new(AtomicU64::new(0));
        let reconnects = address.starts_with("tcpout:");
        let current: Arc<tokio::sync::RwLock<Option<Conn>>> =
            Arc::new(tokio::sync::RwLock::new(Some(conn.clone())));
        let (tx, mut out_rx) = mpsc::unbounded_channel::<MavMessage>();
        let (ev_tx, rx) = mpsc::unbounded_channel();
        let (status_tx, status) = mpsc::unbounded_channel();
        let mut tasks = Vec::new();

        let (log, cur, address) = (tlog.clone(), current.clone(), address.to_string());
        let (rx_signing, rx_refused) = (signing.clone(), refused.clone());
        tasks.push(tokio::spawn(async move {
            let mut c = conn;
            let verify = Verify {
                signing: rx_signing,
                refused: rx_refused,
                status: status_tx.clone(),
                reported: Mutex::new((0, None)),
            };
            loop {
                let why = match receive(&c, &log, &ev_tx, &verify).await {
                    Ok(()) => return,
                    Err(why) => why,
                };
                if !reconnects {
                    let _ = ev_tx.send(LinkEvent::Closed(why));
                    return;
                }
                *cur.write().await = None;
                let lost = LinkStatus::Lost {
                    address: address.clone(),
                    why,
                };
                if status_tx.send(lost).is_err() {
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
                let _ = status_tx.send(LinkStatus::Reconnected {
                    address: address.clone(),
                    down_s: down.elapsed().as_secs_f64(),
                });
            }
        }));

        let (cur, log, tx_signing) = (current.clone(), tlog.clone(), signing.clone());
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
                if let Some(s) = &tx_signing {
                    let signed = s.lock().expect("signing state").sign(
                        raw.raw_bytes(),
                        0,
                        signing::timestamp_now(),
                    );
                    match signed {
                        Some(r) => raw = r,
                        None => continue,
                    }
                }
                // Ok(0) is a udpin link that has heard no peer yet: nothing went out.
                if let Ok(n) = c.send_raw(&raw).await {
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
            refused,
        })
    }

    pub fn send(&self, msg: MavMessage) {
        // The send task lives as long as the link.
        let _ = self.tx.send(msg);
    }
}

async fn connect(address: &str) -> std::io::Result<Conn> {
    if let Ok(link_protocol::address::Address::UdpIn(at)) =
        link_protocol::address::Address::parse(address)
    {
        return Ok(Conn::Peers(Arc::new(
            crate::udp_peers::UdpPeers::bind(at).await?,
        )));
    }
    let mut conn = mavlink::connect_async::<MavMessage>(address).await?;
    conn.set_allow_recv_any_version(true);
    Ok(Conn::Mav(Arc::new(conn)))
}

/// The receive side's signing check and its refusal reports.
struct Verify {
    signing: SharedSigning,
    refused: Arc<AtomicU64>,
    status: mpsc::UnboundedSender<LinkStatus>,
    /// Refusals already reported, and when.
    reported: Mutex<(u64, Option<std::time::Instant>)>,
}

impl Verify {
    /// Whether a received frame may be read.
    fn admit(&self, raw: &MAVLinkMessageRaw) -> bool {
        let Some(s) = &self.signing else {
            return true;
        };
        let why = match s
            .lock()
            .expect("signing state")
            .verify(raw, signing::timestamp_now())
        {
            Ok(()) => return true,
            Err(signing::Refusal::Unsigned | signing::Refusal::Mavlink1)
                if signing::unsigned_allowed(raw.message_id()) =>
            {
                return true
            }
            Err(why) => why,
        };
        let total = self.refused.fetch_add(1, Ordering::Relaxed) + 1;
        let mut r = self.reported.lock().expect("refusal reports");
        if r.1.is_none_or(|t| t.elapsed() >= REFUSAL_REPORT_PERIOD) {
            let _ = self.status.send(LinkStatus::SigningRefused {
                frames: total - r.0,
                last: why,
                message_id: raw.message_id(),
                system_id: raw.system_id(),
                component_id: raw.component_id(),
            });
            *r = (total, Some(std::time::Instant::now()));
        }
        false
    }
}

/// Receives until the transport fails (`Err(why)`) or nobody listens any more (`Ok`).
async fn receive(
    c: &Conn,
    log: &Option<SharedTlog>,
    ev_tx: &mpsc::UnboundedSender<LinkEvent>,
    verify: &Verify,
) -> Result<(), String> {
    loop {
        let raw = c.recv_raw().await?;
        let frame = match &raw {
            MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
            MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
        };
        log_frame(log, frame);
        if !verify.admit(&raw) {
            continue;
        }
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
    use crate::app::update::link::status_text;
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

    async fn next_status(link: &mut Link) -> LinkStatus {
        tokio::time::timeout(Duration::from_secs(5), link.status.recv())
            .await
            .expect("a status within 5 s")
            .expect("link alive")
    }

    fn raw(bytes: &[u8]) -> MAVLinkMessageRaw {
        mavlink::MavlinkReader::new(bytes)
            .read_any_raw_message::<MavMessage>()
            .unwrap()
    }

    #[test]
    fn with_a_key_only_signed_frames_and_heartbeats_are_read_and_refusals_are_told() {
        let key = Key::from_passphrase("k");
        let now = signing::timestamp_now();
        let (status_tx, mut status) = mpsc::unbounded_channel();
        let verify = Verify {
            signing: Some(Arc::new(Mutex::new(Signing::new(key, now)))),
            refused: Arc::new(AtomicU64::new(0)),
            status: status_tx,
            reported: Mutex::new((0, None)),
        };
        let ack = {
            let mut v = Vec::new();
            let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA::DEFAULT);
            mavlink::write_v2_msg(&mut v, MavHeader::default(), &msg).unwrap();
            v
        };
        assert!(
            verify.admit(&raw(&vehicle_heartbeat())),
            "HEARTBEAT may come unsigned"
        );
        assert!(
            !verify.admit(&raw(&ack)),
            "an unsigned COMMAND_ACK is not read"
        );
        let mut vehicle = Signing::new(key, now);
        let signed = vehicle.sign(&ack, 0, now).unwrap();
        assert!(verify.admit(&raw(signed.raw_bytes())));
        assert!(
            !verify.admit(&raw(signed.raw_bytes())),
            "a replay is not read"
        );
        let mut wrong = Signing::new(Key::from_passphrase("other"), now);
        assert!(!verify.admit(&raw(wrong.sign(&ack, 0, now + 10).unwrap().raw_bytes())));
        assert_eq!(verify.refused.load(Ordering::Relaxed), 3);
        // Told once at the first refusal, then at most every 5 s.
        let told = status.try_recv().unwrap();
        assert!(matches!(
            told,
            LinkStatus::SigningRefused {
                frames: 1,
                last: signing::Refusal::Unsigned,
                message_id: 77,
                ..
            }
        ));
        let told = status_text(&told);
        assert!(
            told.starts_with("Signing: refused 1 frame(s), last unsigned message 77"),
            "{told}"
        );
        assert!(status.try_recv().is_err());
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
            matches!(&lost, LinkStatus::Lost { address, .. } if address.ends_with(&addr.to_string()))
        );
        let lost = status_text(&lost);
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
        assert!(matches!(back, LinkStatus::Reconnected { .. }));
        let back = status_text(&back);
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
