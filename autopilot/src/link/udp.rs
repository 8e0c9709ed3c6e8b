//! Datagram parsing shared with the simulator's mission client. The links themselves
//! (UDP, TCP, serial) are in [`super::transport`].

use super::raw::{self, Received};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;

pub use super::transport::{Inbound, Link, Outgoing};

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
