//! The vehicle's ground links, each chosen by a rust-mavlink address (`udpin:`,
//! `udpout:`, `udpbcast:`, `tcpin:`, `tcpout:`, `serial:PATH:BAUD`), and MAVLink 2
//! signing on all of them. Any other scheme is refused at start-up, by name.
//!
//! Runs on its own tokio runtime thread; the control loop talks to it through channels
//! and never waits. Every frame received passes [`admit`] (signing policy) before it is
//! parsed; every frame sent is signed per link when a key is set.

use super::raw::{self, RawCommandAck, Received};
use link_protocol::signing::{self, Key, KeyFile, Refusal, Signing};
use mavlink::dialects::common::{MavMessage, SETUP_SIGNING_DATA};
use mavlink::{MAVLinkMessageRaw, MavHeader, Message, MessageData};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::broadcast;

pub use link_protocol::address::{Address, SUPPORTED};

/// One ground link as the command line gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkSpec {
    /// For messages: "gcs", "api".
    pub name: String,
    pub address: Address,
    /// The local UDP port of a `udpout:`/`udpbcast:` link (PX4: 18570 for the gcs link);
    /// `None` is any free port.
    pub bind: Option<SocketAddr>,
    /// SETUP_SIGNING is accepted here (serial, or from this machine over UDP/TCP).
    pub secure: bool,
}

impl LinkSpec {
    /// The link for `--NAME ADDR` with `--NAME-bind ADDR` (only for `udpout:`/`udpbcast:`,
    /// where `default_bind` applies when it is not given).
    pub fn from_cli(
        name: &str,
        address: &str,
        bind: Option<&str>,
        default_bind: &str,
        secure: bool,
    ) -> Result<LinkSpec, String> {
        let address = Address::parse(address).map_err(|e| format!("--{name}: {e}"))?;
        let pushes = matches!(address, Address::UdpOut(_) | Address::UdpBcast(_));
        let bind = match (bind, pushes) {
            (Some(b), false) => {
                return Err(format!(
                    "--{name}-bind {b} applies only to udpout:/udpbcast: links, not {address}"
                ))
            }
            (b, true) => {
                let b = b.unwrap_or(default_bind);
                match Address::parse(b).map_err(|e| format!("--{name}-bind: {e}"))? {
                    Address::UdpIn(a) => Some(a),
                    other => {
                        return Err(format!(
                            "--{name}-bind takes udpin:HOST:PORT (the local port), not {other}"
                        ))
                    }
                }
            }
            (None, false) => None,
        };
        Ok(LinkSpec {
            name: name.to_string(),
            address,
            bind,
            secure,
        })
    }
}

/// A frame received from a peer: parsed, or recovered from its bytes.
pub type Inbound = Received;

/// What the control loop sends.
// Messages are nearly all of it; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Outgoing {
    Message(MavMessage),
    /// A COMMAND_ACK for a command id the dialect lacks, encoded by hand.
    CommandAck(RawCommandAck),
}

impl From<MavMessage> for Outgoing {
    fn from(m: MavMessage) -> Self {
        Outgoing::Message(m)
    }
}

/// Something the link wants said on the link (STATUSTEXT) and in the log.
#[derive(Clone, Debug, PartialEq)]
pub struct Notice {
    /// MAV_SEVERITY: 2 critical, 4 warning, 5 notice, 6 info.
    pub severity: u8,
    pub text: String,
}

/// Signing as the link threads share it.
#[derive(Debug, Default)]
pub struct SigningShared {
    /// `None`: signing off, everything accepted and nothing signed.
    pub signing: Option<Signing>,
    /// Where the key and timestamp are kept.
    pub key_file: Option<PathBuf>,
    /// Frames refused since start, by the signing policy.
    pub refused: u64,
    /// The last refusal: why, message id, system, component.
    pub last_refusal: Option<(Refusal, u32, u32, u8)>,
    /// The timestamp last written to the key file.
    saved_timestamp: u64,
}

impl SigningShared {
    /// Loads the key file (if any). Our timestamp starts at the stored one (a bound on
    /// every timestamp used before, see [`SigningShared::save`]), or the clock if later.
    pub fn load(key_file: Option<PathBuf>) -> Result<SigningShared, String> {
        let mut s = SigningShared {
            key_file: key_file.clone(),
            ..Default::default()
        };
        if let Some(path) = &key_file {
            if let Some(f) = KeyFile::load(path)? {
                use std::os::unix::fs::PermissionsExt;
                let mode = std::fs::metadata(path).map_or(0, |m| m.permissions().mode());
                if mode & 0o077 != 0 {
                    crate::say!(
                        "autopilot: warning: signing key file {} is readable by others (mode {:o}): chmod 600 it",
                        path.display(),
                        mode & 0o777
                    );
                }
                let start = (f.timestamp + 1).max(signing::timestamp_now());
                s.signing = (!f.key.is_zero()).then(|| Signing::new(f.key, start));
                s.saved_timestamp = f.timestamp;
            }
        }
        Ok(s)
    }

    /// Writes the key file with our timestamp plus `ahead` (10 µs units). While running,
    /// `ahead` is one save period: the file then bounds every timestamp used until the
    /// next save, so a crash (or a Pi whose clock restarts in the past) never signs
    /// backwards. At exit `ahead` is 0: the exact last timestamp, so quick restarts do not
    /// push the clock ahead. Skipped when nothing moved.
    pub fn save(&mut self, ahead: u64) -> Result<(), String> {
        let (Some(path), Some(s)) = (&self.key_file, &self.signing) else {
            return Ok(());
        };
        let bound = s.timestamp() + ahead;
        if bound == self.saved_timestamp || (ahead > 0 && bound < self.saved_timestamp) {
            return Ok(());
        }
        let f = KeyFile {
            key: s.key(),
            timestamp: bound,
        };
        f.save(path)
            .map_err(|e| format!("cannot save signing key file {}: {e}", path.display()))?;
        self.saved_timestamp = bound;
        Ok(())
    }

    fn refuse(&mut self, why: Refusal, raw: &MAVLinkMessageRaw) {
        self.refused += 1;
        self.last_refusal = Some((why, raw.message_id(), raw.system_id(), raw.component_id()));
    }
}

/// The key file is rewritten this often while the timestamp moves, wall time.
pub const SAVE_PERIOD: Duration = Duration::from_secs(10);
pub const SAVE_PERIOD_TS: u64 = 10 * 100_000;

/// Handle for the control loop.
pub struct Link {
    pub inbound: mpsc::Receiver<Inbound>,
    pub outbound: tokio::sync::mpsc::Sender<Outgoing>,
    /// Datagrams that held no valid MAVLink frame (garbage, truncated, bad CRC).
    pub rejected: Arc<AtomicU64>,
    /// Things to tell the ground station (link up/down, signing changes).
    pub notices: mpsc::Receiver<Notice>,
    pub signing: Arc<Mutex<SigningShared>>,
}

impl Drop for Link {
    fn drop(&mut self) {
        // At exit: the timestamp must not go back at the next start.
        if let Ok(mut s) = self.signing.lock() {
            if let Err(e) = s.save(0) {
                crate::say!("autopilot: {e}");
            }
        }
    }
}

/// Where a frame came from, for the secure-link rule.
#[derive(Clone, Copy, Debug)]
pub enum Peer {
    Net(SocketAddr),
    Serial,
}

impl Peer {
    fn on_this_machine(&self) -> bool {
        match self {
            Peer::Net(a) => a.ip().is_loopback(),
            Peer::Serial => true,
        }
    }
}

/// What happens to one received frame.
#[derive(Debug, PartialEq)]
pub enum Admission {
    /// Hand it to the services.
    Accept,
    /// A SETUP_SIGNING on a secure link: the transport applies it.
    Provision(SETUP_SIGNING_DATA),
    /// Not for us (a SETUP_SIGNING to another system): dropped.
    Ignore,
    Refuse(Refusal),
}

/// The signing policy for one received frame (pure apart from the shared state):
/// signing off accepts everything; on, a frame must verify, or be HEARTBEAT or
/// RADIO_STATUS. SETUP_SIGNING is obeyed only on a secure link from this machine (or a
/// serial port), signed or not, as the spec's "secure channel" for provisioning.
pub fn admit(
    shared: &mut SigningShared,
    raw: &MAVLinkMessageRaw,
    secure_link: bool,
    peer: Peer,
    now: u64,
) -> Admission {
    if raw.message_id() == SETUP_SIGNING_DATA::ID {
        if !(secure_link && peer.on_this_machine()) {
            shared.refuse(Refusal::InsecureSetup, raw);
            return Admission::Refuse(Refusal::InsecureSetup);
        }
        return match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            Ok(MavMessage::SETUP_SIGNING(d))
                if d.target_system == 0 || d.target_system == link_protocol::VEHICLE_SYSTEM_ID =>
            {
                Admission::Provision(d)
            }
            // Another vehicle's key on a shared link is none of ours.
            _ => Admission::Ignore,
        };
    }
    let Some(s) = shared.signing.as_mut() else {
        return Admission::Accept;
    };
    match s.verify(raw, now) {
        Ok(()) => Admission::Accept,
        Err(Refusal::Unsigned | Refusal::Mavlink1)
            if signing::unsigned_allowed(raw.message_id()) =>
        {
            Admission::Accept
        }
        Err(why) => {
            shared.refuse(why, raw);
            Admission::Refuse(why)
        }
    }
}

/// Applies a SETUP_SIGNING: a zero key turns signing off (the spec), any other sets it,
/// with a timestamp never behind ours or the clock. The key file is written first.
pub fn provision(
    shared: &mut SigningShared,
    d: &SETUP_SIGNING_DATA,
    link: &str,
    now: u64,
) -> Notice {
    let key = Key(d.secret_key);
    if key.is_zero() {
        shared.signing = None;
        if let Some(path) = &shared.key_file {
            let _ = std::fs::remove_file(path);
        }
        return Notice {
            severity: 5,
            text: format!("Signing off (SETUP_SIGNING on {link})"),
        };
    }
    let previous = shared.signing.as_ref().map_or(0, |s| s.timestamp());
    let start = d.initial_timestamp.max(previous).max(now);
    let Some(path) = shared.key_file.clone() else {
        return Notice {
            severity: 4,
            text: "SETUP_SIGNING ignored: no --signing-key file".into(),
        };
    };
    let f = KeyFile {
        key,
        timestamp: start,
    };
    if let Err(e) = f.save(&path) {
        return Notice {
            severity: 3,
            text: format!("SETUP_SIGNING not applied: cannot save key: {e}"),
        };
    }
    shared.saved_timestamp = start;
    shared.signing = Some(Signing::new(key, start));
    Notice {
        severity: 5,
        text: format!("Signing on: key set on {link} link"),
    }
}

/// Peers forgotten after this long without a datagram from them.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// Outbound messages waiting to be sent; beyond this, telemetry is dropped, not queued.
const OUTBOUND_QUEUE: usize = 4096;
/// Frames waiting for a slow stream (a 57600-baud radio); beyond, the oldest are dropped.
const STREAM_QUEUE: usize = 1024;
/// First and longest wait between `tcpout:` connection attempts.
const RECONNECT_FIRST: Duration = Duration::from_millis(250);
const RECONNECT_MAX: Duration = Duration::from_secs(2);

/// The peers that wrote to one UDP endpoint, with when they last did.
type Peers = Arc<Mutex<Vec<(SocketAddr, Instant)>>>;

enum Sink {
    Udp {
        socket: Arc<UdpSocket>,
        peers: Peers,
        push_to: Option<SocketAddr>,
    },
    /// TCP connections and serial ports: every writer task subscribes.
    Stream(broadcast::Sender<Arc<Vec<u8>>>),
}

/// An opened transport, before the thread starts.
enum Opened {
    Udp(Arc<UdpSocket>, Option<SocketAddr>),
    TcpIn(TcpListener),
    TcpOut(String),
    Serial(tokio_serial::SerialStream),
}

/// Shared by every receive task of the thread.
#[derive(Clone)]
struct Rx {
    in_tx: mpsc::Sender<Inbound>,
    notices: mpsc::Sender<Notice>,
    signing: Arc<Mutex<SigningShared>>,
}

struct LinkCtx {
    name: String,
    secure: bool,
    /// When a refused SETUP_SIGNING was last told: a flood of them must not flood STATUSTEXT.
    setup_refusal_told: Mutex<Option<Instant>>,
}

/// A refused SETUP_SIGNING is told at most this often per link (all are counted).
const SETUP_REFUSAL_TEXT_PERIOD: Duration = Duration::from_secs(5);

impl Rx {
    /// Admits one frame and passes it on; `false` once the control loop has gone.
    fn frame(&self, link: &LinkCtx, peer: Peer, raw: &MAVLinkMessageRaw) -> bool {
        let now = signing::timestamp_now();
        let admission = {
            let mut s = self.signing.lock().expect("signing state");
            admit(&mut s, raw, link.secure, peer, now)
        };
        match admission {
            Admission::Accept => match raw::decode(raw) {
                Some(r) => self.in_tx.send(r).is_ok(),
                None => true,
            },
            Admission::Provision(d) => {
                let notice = provision(
                    &mut self.signing.lock().expect("signing state"),
                    &d,
                    &link.name,
                    now,
                );
                crate::say!("autopilot: {}", notice.text);
                let _ = self.notices.send(notice);
                true
            }
            Admission::Refuse(Refusal::InsecureSetup) => {
                let mut told = link.setup_refusal_told.lock().expect("refusal time");
                if told.is_none_or(|t| t.elapsed() >= SETUP_REFUSAL_TEXT_PERIOD) {
                    *told = Some(Instant::now());
                    let _ = self.notices.send(Notice {
                        severity: 4,
                        text: format!("SETUP_SIGNING refused: {} link not secure", link.name),
                    });
                }
                true
            }
            Admission::Refuse(_) | Admission::Ignore => true,
        }
    }

    fn notice(&self, severity: u8, text: String) {
        crate::say!("autopilot: {text}");
        let _ = self.notices.send(Notice { severity, text });
    }
}

/// Opens every link (binding ports and opening serial devices, so a taken port or a
/// missing device fails here, by name) and starts the link thread.
pub fn start(specs: Vec<LinkSpec>, signing: SigningShared) -> anyhow::Result<Link> {
    let (in_tx, in_rx) = mpsc::channel();
    let (notice_tx, notice_rx) = mpsc::channel();
    let (out_tx, mut out_rx) = tokio::sync::mpsc::channel::<Outgoing>(OUTBOUND_QUEUE);
    let rejected = Arc::new(AtomicU64::new(0));
    let signing = Arc::new(Mutex::new(signing));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let opened: Vec<Opened> = rt.block_on(async {
        let mut v = Vec::new();
        for spec in &specs {
            v.push(
                open(spec)
                    .await
                    .map_err(|e| anyhow::anyhow!("{} link: {e}", spec.name))?,
            );
        }
        anyhow::Ok(v)
    })?;
    let rx = Rx {
        in_tx,
        notices: notice_tx,
        signing: signing.clone(),
    };
    let rejected_count = rejected.clone();
    let signing_saver = signing.clone();
    std::thread::Builder::new()
        .name("mavlink".into())
        .spawn(move || {
            rt.block_on(async move {
                let mut sinks = Vec::new();
                for (spec, o) in specs.iter().zip(opened) {
                    let ctx = Arc::new(LinkCtx {
                        name: spec.name.clone(),
                        secure: spec.secure,
                        setup_refusal_told: Mutex::new(None),
                    });
                    sinks.push(spawn_link(o, ctx, rx.clone(), rejected_count.clone()));
                }
                tokio::spawn(async move {
                    let mut tick = tokio::time::interval(SAVE_PERIOD);
                    // The first tick is immediate; a restart within a period keeps the file.
                    // The write (with its fsync) holds the link thread for its duration,
                    // never the control loop, which only try-sends to it.
                    tick.tick().await;
                    loop {
                        tick.tick().await;
                        let saved = signing_saver
                            .lock()
                            .expect("signing state")
                            .save(SAVE_PERIOD_TS);
                        if let Err(e) = saved {
                            crate::say!("autopilot: {e}");
                        }
                    }
                });
                send_loop(&mut out_rx, &sinks, &rx.signing).await;
            });
        })?;
    Ok(Link {
        inbound: in_rx,
        outbound: out_tx,
        rejected,
        notices: notice_rx,
        signing,
    })
}

async fn open(spec: &LinkSpec) -> Result<Opened, String> {
    Ok(match &spec.address {
        Address::UdpIn(a) => {
            let s = UdpSocket::bind(a)
                .await
                .map_err(|e| format!("cannot bind UDP {a}: {e}"))?;
            Opened::Udp(Arc::new(s), None)
        }
        Address::UdpOut(to) | Address::UdpBcast(to) => {
            let local = spec
                .bind
                .unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], 0)));
            let s = UdpSocket::bind(local)
                .await
                .map_err(|e| format!("cannot bind UDP {local}: {e}"))?;
            if matches!(spec.address, Address::UdpBcast(_)) {
                s.set_broadcast(true)
                    .map_err(|e| format!("cannot broadcast from UDP {local}: {e}"))?;
            }
            Opened::Udp(Arc::new(s), Some(*to))
        }
        Address::TcpIn(a) => Opened::TcpIn(
            TcpListener::bind(a)
                .await
                .map_err(|e| format!("cannot listen on TCP {a}: {e}"))?,
        ),
        Address::TcpOut(a) => Opened::TcpOut(a.clone()),
        Address::Serial { path, baud } => {
            if !path.exists() {
                return Err(format!(
                    "serial device {} does not exist (is the UART enabled, e.g. enable_uart=1 and no serial console on a Pi, or the radio plugged in?)",
                    path.display()
                ));
            }
            use tokio_serial::SerialPortBuilderExt;
            // 8N1 without flow control: what SiK and other telemetry radios use by default.
            let port = tokio_serial::new(path.to_string_lossy(), *baud)
                .data_bits(tokio_serial::DataBits::Eight)
                .parity(tokio_serial::Parity::None)
                .stop_bits(tokio_serial::StopBits::One)
                .flow_control(tokio_serial::FlowControl::None)
                .open_native_async()
                .map_err(|e| {
                    format!("cannot open serial {} at {baud} baud: {e}", path.display())
                })?;
            Opened::Serial(port)
        }
    })
}

/// Starts the receive (and, for streams, connection) tasks of one link.
fn spawn_link(o: Opened, ctx: Arc<LinkCtx>, rx: Rx, rejected: Arc<AtomicU64>) -> Sink {
    match o {
        Opened::Udp(socket, push_to) => {
            let peers: Peers = Default::default();
            let (sock, p) = (socket.clone(), peers.clone());
            tokio::spawn(async move {
                let mut buf = vec![0u8; 2048];
                loop {
                    let Ok((n, from)) = sock.recv_from(&mut buf).await else {
                        continue;
                    };
                    let mut reader = link_protocol::wire::datagram_reader(&buf[..n]);
                    let mut any = false;
                    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
                        any = true;
                        if !rx.frame(&ctx, Peer::Net(from), &raw) {
                            return;
                        }
                    }
                    if !any {
                        rejected.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    let mut p = p.lock().expect("peer list");
                    match p.iter_mut().find(|(a, _)| *a == from) {
                        Some(entry) => entry.1 = Instant::now(),
                        None => p.push((from, Instant::now())),
                    }
                }
            });
            Sink::Udp {
                socket,
                peers,
                push_to,
            }
        }
        Opened::TcpIn(listener) => {
            let (tx, _) = broadcast::channel(STREAM_QUEUE);
            let out = tx.clone();
            tokio::spawn(async move {
                loop {
                    let Ok((stream, from)) = listener.accept().await else {
                        continue;
                    };
                    let _ = stream.set_nodelay(true);
                    rx.notice(6, format!("{} link: TCP client {from} connected", ctx.name));
                    let (ctx, rx, sub) = (ctx.clone(), rx.clone(), out.subscribe());
                    tokio::spawn(async move {
                        let why = serve_stream(stream, Peer::Net(from), &ctx, &rx, sub).await;
                        rx.notice(
                            6,
                            format!("{} link: TCP client {from} left: {why}", ctx.name),
                        );
                    });
                }
            });
            Sink::Stream(tx)
        }
        Opened::TcpOut(address) => {
            let (tx, _) = broadcast::channel(STREAM_QUEUE);
            let out = tx.clone();
            tokio::spawn(async move {
                let mut wait = RECONNECT_FIRST;
                let mut said_waiting = false;
                loop {
                    match TcpStream::connect(address.as_str()).await {
                        Ok(stream) => {
                            wait = RECONNECT_FIRST;
                            said_waiting = false;
                            let _ = stream.set_nodelay(true);
                            let peer = stream
                                .peer_addr()
                                .map(Peer::Net)
                                .unwrap_or(Peer::Net(SocketAddr::from(([0, 0, 0, 0], 0))));
                            rx.notice(
                                6,
                                format!("{} link: connected to tcpout:{address}", ctx.name),
                            );
                            let why = serve_stream(stream, peer, &ctx, &rx, out.subscribe()).await;
                            rx.notice(
                                4,
                                format!(
                                    "{} link: tcpout:{address} lost: {why}; reconnecting",
                                    ctx.name
                                ),
                            );
                        }
                        Err(e) => {
                            if !said_waiting {
                                crate::say!(
                                    "autopilot: {} link: no ground station at tcpout:{address} yet ({e}); retrying",
                                    ctx.name
                                );
                                said_waiting = true;
                            }
                            tokio::time::sleep(wait).await;
                            wait = (wait * 2).min(RECONNECT_MAX);
                        }
                    }
                }
            });
            Sink::Stream(tx)
        }
        Opened::Serial(port) => {
            let (tx, sub) = broadcast::channel(STREAM_QUEUE);
            tokio::spawn(async move {
                let why = serve_stream(port, Peer::Serial, &ctx, &rx, sub).await;
                rx.notice(2, format!("{} link: serial port failed: {why}", ctx.name));
            });
            Sink::Stream(tx)
        }
    }
}

/// Reads frames from a byte stream and writes ours to it until either side fails.
async fn serve_stream<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(
    stream: S,
    peer: Peer,
    ctx: &LinkCtx,
    rx: &Rx,
    mut outgoing: broadcast::Receiver<Arc<Vec<u8>>>,
) -> String {
    let (read, mut write) = tokio::io::split(stream);
    let mut reader = mavlink::AsyncMavlinkReader::new(read);
    let writer = async move {
        loop {
            match outgoing.recv().await {
                Ok(frame) => {
                    if let Err(e) = write.write_all(&frame).await {
                        return format!("write failed: {e}");
                    }
                }
                // A slow radio drops the oldest telemetry rather than fall behind.
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return "link closed".to_string(),
            }
        }
    };
    let reader = async {
        loop {
            match reader.read_any_raw_message::<MavMessage>().await {
                Ok(raw) => {
                    if !rx.frame(ctx, peer, &raw) {
                        return "the control loop stopped".to_string();
                    }
                }
                Err(mavlink::error::MessageReadError::Io(e)) => {
                    return if e.kind() == std::io::ErrorKind::UnexpectedEof {
                        "closed by the peer".to_string()
                    } else {
                        format!("read failed: {e}")
                    };
                }
                // Garbage or a bad CRC: the reader resynchronises on the next frame.
                Err(_) => continue,
            }
        }
    };
    tokio::select! {
        why = writer => why,
        why = reader => why,
    }
}

async fn send_loop(
    out_rx: &mut tokio::sync::mpsc::Receiver<Outgoing>,
    sinks: &[Sink],
    signing: &Arc<Mutex<SigningShared>>,
) {
    let mut sequence: u8 = 0;
    let mut frame = Vec::with_capacity(300);
    while let Some(msg) = out_rx.recv().await {
        frame.clear();
        let header = MavHeader {
            system_id: super::identity::system_id() as u32,
            component_id: link_protocol::VEHICLE_COMPONENT_ID,
            sequence,
        };
        sequence = sequence.wrapping_add(1);
        match &msg {
            Outgoing::Message(m) => {
                if mavlink::write_v2_msg(&mut frame, header, m).is_err() {
                    continue;
                }
            }
            Outgoing::CommandAck(ack) => frame.extend(raw::encode_command_ack(header, ack)),
        }
        let now = signing::timestamp_now();
        for (link_id, sink) in sinks.iter().enumerate() {
            // Each link signs with its own link id (the spec's per-channel stream).
            let signed = signing
                .lock()
                .expect("signing state")
                .signing
                .as_mut()
                .and_then(|s| s.sign(&frame, link_id as u8, now));
            let bytes: &[u8] = match &signed {
                Some(raw) => raw.raw_bytes(),
                None => &frame,
            };
            match sink {
                Sink::Udp {
                    socket,
                    peers,
                    push_to,
                } => {
                    let mut targets: Vec<SocketAddr> = {
                        let mut p = peers.lock().expect("peer list");
                        p.retain(|(_, seen)| seen.elapsed() < PEER_TIMEOUT);
                        p.iter().map(|(a, _)| *a).collect()
                    };
                    if let Some(d) = push_to {
                        if !targets.contains(d) {
                            targets.push(*d);
                        }
                    }
                    for t in targets {
                        // A peer that is not listening is not an error worth reporting.
                        let _ = socket.send_to(bytes, t).await;
                    }
                }
                Sink::Stream(tx) => {
                    // No subscriber: nobody connected yet; the frame is dropped, as on a radio.
                    let _ = tx.send(Arc::new(bytes.to_vec()));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use std::net::IpAddr;

    #[test]
    fn every_rust_mavlink_scheme_parses_and_others_are_refused_by_name() {
        assert_eq!(
            Address::parse("udpin:0.0.0.0:18570").unwrap(),
            Address::UdpIn("0.0.0.0:18570".parse().unwrap())
        );
        assert_eq!(
            Address::parse("udpout:127.0.0.1:14550").unwrap(),
            Address::UdpOut("127.0.0.1:14550".parse().unwrap())
        );
        assert_eq!(
            Address::parse("udpbcast:192.168.1.255:14550").unwrap(),
            Address::UdpBcast("192.168.1.255:14550".parse().unwrap())
        );
        assert_eq!(
            Address::parse("tcpin:0.0.0.0:5760").unwrap(),
            Address::TcpIn("0.0.0.0:5760".parse().unwrap())
        );
        assert_eq!(
            Address::parse("tcpout:localhost:5760").unwrap(),
            Address::TcpOut("localhost:5760".into())
        );
        assert_eq!(
            Address::parse("serial:/dev/ttyAMA0:57600").unwrap(),
            Address::Serial {
                path: "/dev/ttyAMA0".into(),
                baud: 57600
            }
        );
        for (bad, says) in [
            ("file:/tmp/x.tlog", "scheme \"file\""),
            ("ws:host:80", "scheme \"ws\""),
            ("192.168.1.10:14550", "no scheme"),
            ("udpout:host", "expected udpout:HOST:PORT"),
            ("udpout:127.0.0.1:99999", "port \"99999\""),
            ("tcpout::5760", "no host"),
            ("serial:/dev/ttyAMA0", "expected serial:PATH:BAUD"),
            ("serial:/dev/ttyAMA0:fast", "baud rate \"fast\""),
            ("serial:/dev/ttyAMA0:0", "baud rate \"0\""),
        ] {
            let e = Address::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
        let e = Address::parse("file:/tmp/x").unwrap_err();
        assert!(e.contains(SUPPORTED), "{e}");
        for a in [
            "udpin:0.0.0.0:18570",
            "tcpout:localhost:5760",
            "serial:/dev/ttyS0:115200",
        ] {
            assert_eq!(Address::parse(a).unwrap().to_string(), a);
        }
    }

    #[test]
    fn bind_applies_only_to_links_that_push() {
        let l = LinkSpec::from_cli(
            "gcs",
            "udpout:127.0.0.1:14550",
            None,
            "udpin:0.0.0.0:18570",
            false,
        )
        .unwrap();
        assert_eq!(l.bind, Some("0.0.0.0:18570".parse().unwrap()));
        let l = LinkSpec::from_cli(
            "gcs",
            "tcpout:10.0.0.2:5760",
            None,
            "udpin:0.0.0.0:18570",
            false,
        )
        .unwrap();
        assert_eq!(l.bind, None);
        assert_eq!(l.address, Address::TcpOut("10.0.0.2:5760".into()));
        let e = LinkSpec::from_cli(
            "gcs",
            "serial:/dev/ttyAMA0:57600",
            Some("udpin:0.0.0.0:1"),
            "udpin:0.0.0.0:18570",
            false,
        )
        .unwrap_err();
        assert!(
            e.contains("--gcs-bind") && e.contains("serial:/dev/ttyAMA0:57600"),
            "{e}"
        );
        let e = LinkSpec::from_cli(
            "api",
            "udpout:127.0.0.1:14540",
            Some("tcpin:0.0.0.0:1"),
            "udpin:0.0.0.0:14580",
            false,
        )
        .unwrap_err();
        assert!(e.contains("--api-bind takes udpin:"), "{e}");
    }

    fn raw(bytes: &[u8]) -> MAVLinkMessageRaw {
        mavlink::MavlinkReader::new(bytes)
            .read_any_raw_message::<MavMessage>()
            .unwrap()
    }

    fn frame(msg: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        mavlink::write_v2_msg(&mut v, h, msg).unwrap();
        v
    }

    fn setup(key: [u8; 32]) -> MavMessage {
        MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: 5,
            target_system: 1,
            target_component: 1,
            secret_key: key,
        })
    }

    const LOCAL: Peer = Peer::Net(SocketAddr::new(
        IpAddr::V4(std::net::Ipv4Addr::LOCALHOST),
        5000,
    ));
    const REMOTE: Peer = Peer::Net(SocketAddr::new(
        IpAddr::V4(std::net::Ipv4Addr::new(10, 0, 0, 2)),
        5000,
    ));

    #[test]
    fn signing_policy_refuses_and_counts_and_lets_heartbeats_through() {
        let now = signing::timestamp_now();
        let key = Key::from_passphrase("k");
        let mut shared = SigningShared::default();
        let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            ..COMMAND_LONG_DATA::DEFAULT
        });
        // Off: everything passes.
        assert_eq!(
            admit(&mut shared, &raw(&frame(&arm)), false, REMOTE, now),
            Admission::Accept
        );
        shared.signing = Some(Signing::new(key, now));
        assert_eq!(
            admit(&mut shared, &raw(&frame(&arm)), false, REMOTE, now),
            Admission::Refuse(Refusal::Unsigned)
        );
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT);
        assert_eq!(
            admit(&mut shared, &raw(&frame(&hb)), false, REMOTE, now),
            Admission::Accept
        );
        let mut gcs = Signing::new(key, now);
        let signed = gcs.sign(&frame(&arm), 0, now).unwrap();
        assert_eq!(
            admit(&mut shared, &raw(signed.raw_bytes()), false, REMOTE, now),
            Admission::Accept
        );
        assert_eq!(
            admit(&mut shared, &raw(signed.raw_bytes()), false, REMOTE, now),
            Admission::Refuse(Refusal::Replayed)
        );
        assert_eq!(shared.refused, 2);
        assert_eq!(
            shared.last_refusal,
            Some((Refusal::Replayed, COMMAND_LONG_DATA::ID, 255, 190))
        );
    }

    #[test]
    fn setup_signing_only_on_a_secure_link_from_this_machine() {
        let dir = std::env::temp_dir().join(format!("qp-prov-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("signing.toml");
        let mut shared = SigningShared {
            key_file: Some(path.clone()),
            ..Default::default()
        };
        let now = signing::timestamp_now();
        let msg = raw(&frame(&setup([7; 32])));
        assert_eq!(
            admit(&mut shared, &msg, false, LOCAL, now),
            Admission::Refuse(Refusal::InsecureSetup)
        );
        assert_eq!(
            admit(&mut shared, &msg, true, REMOTE, now),
            Admission::Refuse(Refusal::InsecureSetup)
        );
        let Admission::Provision(d) = admit(&mut shared, &msg, true, LOCAL, now) else {
            panic!("a secure local link provisions")
        };
        let n = provision(&mut shared, &d, "gcs", now);
        assert!(n.text.starts_with("Signing on"), "{n:?}");
        let s = shared.signing.as_ref().unwrap();
        assert_eq!(s.key(), Key([7; 32]));
        // initial_timestamp 5 is far behind the clock: the clock wins, never backwards.
        assert!(s.timestamp() >= now);
        let f = KeyFile::load(&path).unwrap().unwrap();
        assert_eq!(f.key, Key([7; 32]));
        // While running the file is a period ahead; at exit it is exact; a restart starts
        // after whichever was written last.
        let used = shared.signing.as_ref().unwrap().timestamp();
        shared.save(SAVE_PERIOD_TS).unwrap();
        assert_eq!(
            KeyFile::load(&path).unwrap().unwrap().timestamp,
            used + SAVE_PERIOD_TS
        );
        let reloaded = SigningShared::load(Some(path.clone())).unwrap();
        assert!(reloaded.signing.unwrap().timestamp() > used + SAVE_PERIOD_TS);
        shared.save(0).unwrap();
        assert_eq!(KeyFile::load(&path).unwrap().unwrap().timestamp, used);
        let reloaded = SigningShared::load(Some(path.clone())).unwrap();
        assert!(reloaded.signing.unwrap().timestamp() > used);
        // A SETUP_SIGNING for another system is not ours to obey.
        let mut other = SETUP_SIGNING_DATA {
            target_system: 7,
            ..SETUP_SIGNING_DATA::DEFAULT
        };
        other.secret_key = [9; 32];
        let msg = raw(&frame(&MavMessage::SETUP_SIGNING(other)));
        assert_eq!(
            admit(&mut shared, &msg, true, LOCAL, now),
            Admission::Ignore
        );
        // A zero key turns signing off and removes the file.
        let Admission::Provision(d) = admit(
            &mut shared,
            &raw(&frame(&setup([0; 32]))),
            true,
            Peer::Serial,
            now,
        ) else {
            panic!()
        };
        assert!(provision(&mut shared, &d, "gcs", now)
            .text
            .starts_with("Signing off"));
        assert!(shared.signing.is_none() && !path.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
