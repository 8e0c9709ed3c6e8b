//! A listening UDP link (`udpin:`) that answers every vehicle it hears, as QGroundControl
//! does: several SITL instances push to one port 14550 from their own ports (18570 + N),
//! and each must get our heartbeat and the commands addressed to it. rust-mavlink's
//! `udpin:` answers only the last sender, so a vehicle would miss what was meant for it.

use link_protocol::wire::datagram_reader;
use mavlink::dialects::common::MavMessage;
use mavlink::MAVLinkMessageRaw;
use std::collections::VecDeque;
use std::net::SocketAddr;
use tokio::net::UdpSocket;
use tokio::sync::Mutex;

/// Most peers answered: a ground station's vehicles (a stray sender cannot grow it past this).
const MAX_PEERS: usize = 64;

pub struct UdpPeers {
    sock: UdpSocket,
    peers: std::sync::Mutex<Vec<SocketAddr>>,
    /// Frames of the last datagram not handed out yet.
    pending: Mutex<VecDeque<MAVLinkMessageRaw>>,
}

impl UdpPeers {
    pub async fn bind(addr: SocketAddr) -> std::io::Result<UdpPeers> {
        Ok(UdpPeers {
            sock: UdpSocket::bind(addr).await?,
            peers: std::sync::Mutex::new(Vec::new()),
            pending: Mutex::new(VecDeque::new()),
        })
    }

    /// The next frame from any peer; the sender becomes a peer.
    pub async fn recv_raw(&self) -> std::io::Result<MAVLinkMessageRaw> {
        let mut pending = self.pending.lock().await;
        let mut buf = vec![0u8; 65536];
        loop {
            if let Some(raw) = pending.pop_front() {
                return Ok(raw);
            }
            let (n, from) = self.sock.recv_from(&mut buf).await?;
            let mut reader = datagram_reader(&buf[..n]);
            while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
                pending.push_back(raw);
            }
            if !pending.is_empty() {
                remember(&mut self.peers.lock().expect("peers"), from);
            }
        }
    }

    /// Sends `frame` to every peer heard; 0 before any was.
    pub async fn send(&self, frame: &[u8]) -> std::io::Result<usize> {
        let peers = self.peers.lock().expect("peers").clone();
        for p in &peers {
            self.sock.send_to(frame, p).await?;
        }
        Ok(if peers.is_empty() { 0 } else { frame.len() })
    }
}

/// Adds `from` to `peers` once, keeping at most [`MAX_PEERS`] (the oldest goes).
fn remember(peers: &mut Vec<SocketAddr>, from: SocketAddr) {
    if !peers.contains(&from) {
        if peers.len() == MAX_PEERS {
            peers.remove(0);
        }
        peers.push(from);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;
    use mavlink::MavHeader;

    fn frame(system_id: u32) -> Vec<u8> {
        let mut buf = Vec::new();
        let h = MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        };
        mavlink::write_v2_msg(
            &mut buf,
            h,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
        .unwrap();
        buf
    }

    #[tokio::test]
    async fn answers_every_vehicle_it_has_heard() {
        let gcs = UdpPeers::bind("127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let at = gcs.sock.local_addr().unwrap();
        assert_eq!(gcs.send(b"x").await.unwrap(), 0, "no peer yet");
        let v1 = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let v2 = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        v1.send_to(&frame(1), at).await.unwrap();
        v2.send_to(&frame(2), at).await.unwrap();
        assert_eq!(gcs.recv_raw().await.unwrap().system_id(), 1);
        assert_eq!(gcs.recv_raw().await.unwrap().system_id(), 2);
        let ours = frame(255);
        assert_eq!(gcs.send(&ours).await.unwrap(), ours.len());
        let mut buf = [0u8; 300];
        for (i, v) in [&v1, &v2].into_iter().enumerate() {
            let got =
                tokio::time::timeout(std::time::Duration::from_secs(2), v.recv_from(&mut buf));
            let (n, _) = got
                .await
                .unwrap_or_else(|_| panic!("vehicle {} got nothing", i + 1))
                .unwrap();
            assert_eq!(&buf[..n], &ours[..]);
        }
    }

    #[test]
    fn a_peer_is_kept_once_and_the_list_is_bounded() {
        let mut peers = Vec::new();
        let a: SocketAddr = "127.0.0.1:18570".parse().unwrap();
        remember(&mut peers, a);
        remember(&mut peers, a);
        assert_eq!(peers, [a]);
        for port in 0..MAX_PEERS as u16 {
            remember(&mut peers, SocketAddr::from(([127, 0, 0, 2], 20000 + port)));
        }
        assert_eq!(peers.len(), MAX_PEERS);
        assert!(!peers.contains(&a), "the oldest went");
    }
}
