//! The ground-station side of the link: two UDP endpoints (PX4's SITL layout), each
//! pushing to a default peer and answering any peer that writes to it. Runs on its own
//! tokio runtime thread; the control loop talks to it through channels and never waits.

use super::raw::{self, RawCommandAck, Received};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use std::net::SocketAddr;
use std::sync::mpsc;
use std::time::Duration;
use tokio::net::UdpSocket;

/// One local port and where it pushes by default.
#[derive(Clone, Debug)]
pub struct Endpoint {
    pub bind: SocketAddr,
    pub push_to: Option<SocketAddr>,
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

/// Handle for the control loop.
pub struct Link {
    pub inbound: mpsc::Receiver<Inbound>,
    pub outbound: tokio::sync::mpsc::Sender<Outgoing>,
    /// Datagrams that held no valid MAVLink frame (garbage, truncated, bad CRC).
    pub rejected: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// The peers that wrote to one endpoint, with when they last did.
type Peers = std::sync::Arc<std::sync::Mutex<Vec<(SocketAddr, std::time::Instant)>>>;

/// Peers forgotten after this long without a datagram from them.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// Outbound messages waiting to be sent; beyond this, telemetry is dropped, not queued.
const OUTBOUND_QUEUE: usize = 4096;

/// Every complete, CRC-valid frame in one datagram that the common dialect parses;
/// garbage between frames is skipped, and so is a frame that does not parse.
pub fn parse_datagram(bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    raw::parse_frames(bytes)
        .into_iter()
        .filter_map(|r| match r {
            Received::Message(h, m) => Some((h, m)),
            Received::Unparsed(..) => None,
        })
        .collect()
}

/// Starts the link thread on `endpoints`; fails at once if a port cannot be bound.
pub fn start(endpoints: Vec<Endpoint>) -> anyhow::Result<Link> {
    let (in_tx, in_rx) = mpsc::channel();
    let (out_tx, mut out_rx) = tokio::sync::mpsc::channel::<Outgoing>(OUTBOUND_QUEUE);
    let rejected = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let rejected_count = rejected.clone();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    // Bind before spawning so a taken port is reported to the caller.
    let sockets: Vec<(std::sync::Arc<UdpSocket>, Option<SocketAddr>)> = rt.block_on(async {
        let mut v = Vec::new();
        for ep in &endpoints {
            let s = UdpSocket::bind(ep.bind)
                .await
                .map_err(|e| anyhow::anyhow!("cannot bind UDP {}: {e}", ep.bind))?;
            v.push((std::sync::Arc::new(s), ep.push_to));
        }
        anyhow::Ok(v)
    })?;
    std::thread::Builder::new()
        .name("mavlink".into())
        .spawn(move || {
            rt.block_on(async move {
                let peers: Vec<Peers> = sockets.iter().map(|_| Default::default()).collect();
                for (i, (sock, _)) in sockets.iter().enumerate() {
                    let sock = sock.clone();
                    let peers = peers[i].clone();
                    let in_tx = in_tx.clone();
                    let rejected = rejected_count.clone();
                    tokio::spawn(async move {
                        let mut buf = vec![0u8; 2048];
                        loop {
                            let Ok((n, from)) = sock.recv_from(&mut buf).await else {
                                continue;
                            };
                            let frames = raw::parse_frames(&buf[..n]);
                            if frames.is_empty() {
                                rejected.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                continue;
                            }
                            {
                                let mut p = peers.lock().expect("peer list");
                                match p.iter_mut().find(|(a, _)| *a == from) {
                                    Some(entry) => entry.1 = std::time::Instant::now(),
                                    None => p.push((from, std::time::Instant::now())),
                                }
                            }
                            for frame in frames {
                                if in_tx.send(frame).is_err() {
                                    return;
                                }
                            }
                        }
                    });
                }
                let mut sequence: u8 = 0;
                let mut frame = Vec::with_capacity(300);
                while let Some(msg) = out_rx.recv().await {
                    frame.clear();
                    let header = MavHeader {
                        system_id: super::protocol::VEHICLE_SYSTEM_ID as u32,
                        component_id: super::protocol::VEHICLE_COMPONENT_ID,
                        sequence,
                    };
                    sequence = sequence.wrapping_add(1);
                    match &msg {
                        Outgoing::Message(m) => {
                            if mavlink::write_v2_msg(&mut frame, header, m).is_err() {
                                continue;
                            }
                        }
                        Outgoing::CommandAck(ack) => {
                            frame.extend(raw::encode_command_ack(header, ack));
                        }
                    }
                    for (i, (sock, push_to)) in sockets.iter().enumerate() {
                        let mut targets: Vec<SocketAddr> = {
                            let mut p = peers[i].lock().expect("peer list");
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
                            let _ = sock.send_to(&frame, t).await;
                        }
                    }
                }
            });
        })?;
    Ok(Link {
        inbound: in_rx,
        outbound: out_tx,
        rejected,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn frame(msg: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        mavlink::write_v2_msg(
            &mut v,
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 7,
            },
            msg,
        )
        .unwrap();
        v
    }

    #[test]
    fn garbage_and_truncated_frames_are_skipped() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT);
        let good = frame(&hb);
        assert_eq!(parse_datagram(&good).len(), 1);
        let mut mixed = vec![0x13, 0xFD, 0x09, 0x00];
        mixed.extend_from_slice(&good);
        mixed.extend_from_slice(&good[..good.len() - 3]);
        assert_eq!(parse_datagram(&mixed).len(), 1);
        let mut corrupt = good.clone();
        let mid = corrupt.len() / 2;
        corrupt[mid] ^= 0x55;
        assert!(
            parse_datagram(&corrupt).is_empty(),
            "a bad CRC must not parse"
        );
        assert!(parse_datagram(&[]).is_empty());
    }
}
