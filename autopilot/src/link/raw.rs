//! Frames the common dialect cannot represent, recovered from their raw bytes.
//!
//! A CRC-valid COMMAND_LONG whose command id is not in common.xml (31999, ardupilotmega's
//! 42424) fails to parse into `MavCmd` and used to be dropped, so the sender never got the
//! COMMAND_ACK the command protocol requires. The fields needed to answer sit at fixed
//! offsets of the wire payload, so they are read from there; the reply is encoded by hand
//! because `COMMAND_ACK_DATA::command` cannot hold an unknown id either.

use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MAVLinkMessageRaw, MavHeader, Message, MessageData};

/// Message ids with a field layout read here.
const MISSION_ITEM: u32 = 39;
const MISSION_ITEM_INT: u32 = 73;
const COMMAND_INT: u32 = 75;
const COMMAND_LONG: u32 = 76;

/// What could not be parsed, with what is needed to answer it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unparsed {
    /// COMMAND_LONG or COMMAND_INT with a command id (or, for COMMAND_INT, a frame)
    /// that common.xml lacks.
    Command {
        command: u16,
        target_system: u8,
        target_component: u8,
    },
    /// MISSION_ITEM(_INT) with an enum value common.xml lacks.
    MissionItem {
        seq: u16,
        target_system: u8,
        target_component: u8,
        problem: ItemProblem,
    },
}

/// The field of a mission item that held an unknown enum value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ItemProblem {
    Frame(u8),
    Command(u16),
    /// Another enum field (the mission type).
    Other,
}

/// One CRC-valid frame: parsed, or recovered from its bytes.
// Messages are nearly all the frames; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Received {
    Message(MavHeader, MavMessage),
    Unparsed(MavHeader, Unparsed),
}

/// A COMMAND_ACK for any command id, common.xml's or not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawCommandAck {
    pub command: u16,
    pub result: MavResult,
    pub target_system: u8,
    pub target_component: u8,
}

/// Every CRC-valid frame in `bytes`, in order; garbage between frames is skipped and a
/// frame that fails to parse does not hide the ones after it.
pub fn parse_frames(bytes: &[u8]) -> Vec<Received> {
    let mut reader = link_protocol::wire::datagram_reader(bytes);
    let mut out = Vec::new();
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        out.extend(decode(&raw));
    }
    out
}

/// One CRC-valid frame parsed, or recovered from its bytes; `None` if neither.
pub fn decode(raw: &MAVLinkMessageRaw) -> Option<Received> {
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
        Ok(m) => Some(Received::Message(header, m)),
        Err(_) => recover(raw).map(|u| Received::Unparsed(header, u)),
    }
}

/// The payload zero-extended to `len` (MAVLink 2 drops trailing zero bytes).
fn padded<const LEN: usize>(payload: &[u8]) -> [u8; LEN] {
    let mut p = [0u8; LEN];
    let n = payload.len().min(LEN);
    p[..n].copy_from_slice(&payload[..n]);
    p
}

fn recover(raw: &MAVLinkMessageRaw) -> Option<Unparsed> {
    let id = raw.message_id();
    match id {
        // Both: params/x/y/z in bytes 0..28, command u16 at 28, targets at 30 and 31.
        COMMAND_LONG | COMMAND_INT => {
            let p = padded::<35>(raw.payload());
            Some(Unparsed::Command {
                command: u16::from_le_bytes([p[28], p[29]]),
                target_system: p[30],
                target_component: p[31],
            })
        }
        // params/x/y/z in 0..28, seq u16 at 28, command u16 at 30, targets 32 and 33,
        // frame 34, current 35, autocontinue 36, mission_type 37.
        MISSION_ITEM | MISSION_ITEM_INT => {
            let mut p = padded::<38>(raw.payload());
            let seq = u16::from_le_bytes([p[28], p[29]]);
            let command = u16::from_le_bytes([p[30], p[31]]);
            let frame = p[34];
            // Which field was unknown: put a known value in each and see whether it parses.
            let parses = |p: &[u8]| MavMessage::parse(raw.version(), id, p).is_ok();
            p[34] = 0; // MAV_FRAME_GLOBAL
            let problem = if parses(&p) {
                ItemProblem::Frame(frame)
            } else {
                p[34] = frame;
                p[30..32].copy_from_slice(&16u16.to_le_bytes()); // MAV_CMD_NAV_WAYPOINT
                if parses(&p) {
                    ItemProblem::Command(command)
                } else {
                    ItemProblem::Other
                }
            };
            Some(Unparsed::MissionItem {
                seq,
                target_system: p[32],
                target_component: p[33],
                problem,
            })
        }
        _ => None,
    }
}

/// A MAVLink 2 COMMAND_ACK frame for `ack`, from `header`.
pub fn encode_command_ack(header: MavHeader, ack: &RawCommandAck) -> Vec<u8> {
    use mavlink::dialects::common::COMMAND_ACK_DATA;
    // Fields in wire order: command u16, result u8, progress u8, result_param2 i32,
    // target_system u8, target_component u8.
    let mut payload = [0u8; COMMAND_ACK_DATA::ENCODED_LEN];
    payload[0..2].copy_from_slice(&ack.command.to_le_bytes());
    payload[2] = ack.result as u8;
    payload[8] = ack.target_system;
    payload[9] = ack.target_component;
    // MAVLink 2 truncates trailing zeros but keeps at least one byte.
    let len = payload.iter().rposition(|&b| b != 0).map_or(1, |i| i + 1);
    let mut frame = Vec::with_capacity(12 + len);
    frame.push(mavlink::MAV_STX_V2);
    frame.push(len as u8);
    frame.extend_from_slice(&[
        0,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
    ]);
    frame.extend_from_slice(&COMMAND_ACK_DATA::ID.to_le_bytes()[..3]);
    frame.extend_from_slice(&payload[..len]);
    let crc = mavlink::calculate_crc(&frame[1..], COMMAND_ACK_DATA::EXTRA_CRC);
    frame.extend_from_slice(&crc.to_le_bytes());
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 3,
        }
    }

    fn frame(msg: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        mavlink::write_v2_msg(&mut v, hdr(), msg).unwrap();
        v
    }

    /// A COMMAND_LONG frame with any command id, re-checksummed after patching.
    pub fn command_long_with_id(id: u16) -> Vec<u8> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            param1: 1.0,
            ..COMMAND_LONG_DATA::DEFAULT
        });
        let mut v = frame(&msg);
        v[10 + 28..10 + 30].copy_from_slice(&id.to_le_bytes());
        let n = v.len();
        let crc = mavlink::calculate_crc(&v[1..n - 2], COMMAND_LONG_DATA::EXTRA_CRC);
        v[n - 2..].copy_from_slice(&crc.to_le_bytes());
        v
    }

    #[test]
    fn unknown_command_id_is_recovered_and_the_next_frame_still_parses() {
        let mut bytes = command_long_with_id(31999);
        bytes.extend(frame(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT)));
        let got = parse_frames(&bytes);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(
            got[0],
            Received::Unparsed(
                hdr(),
                Unparsed::Command {
                    command: 31999,
                    target_system: 1,
                    target_component: 1
                }
            )
        );
        assert!(matches!(
            got[1],
            Received::Message(_, MavMessage::HEARTBEAT(_))
        ));
    }

    #[test]
    fn hand_encoded_ack_parses_as_a_common_ack_when_the_id_is_known() {
        let ack = RawCommandAck {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16,
            result: MavResult::MAV_RESULT_UNSUPPORTED,
            target_system: 255,
            target_component: 190,
        };
        let bytes = encode_command_ack(hdr(), &ack);
        let got = parse_frames(&bytes);
        let Received::Message(h, MavMessage::COMMAND_ACK(a)) = &got[0] else {
            panic!("{got:?}")
        };
        assert_eq!(*h, hdr());
        assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(a.result, MavResult::MAV_RESULT_UNSUPPORTED);
        assert_eq!((a.target_system, a.target_component), (255, 190));
        // Byte for byte what the crate writes.
        let reference = frame(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_UNSUPPORTED,
            progress: 0,
            result_param2: 0,
            target_system: 255,
            target_component: 190,
        }));
        assert_eq!(bytes, reference);
    }

    #[test]
    fn mission_item_with_unknown_frame_or_command_names_the_field() {
        let item = MISSION_ITEM_INT_DATA {
            seq: 2,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            target_system: 1,
            target_component: 1,
            z: -1.0,
            ..MISSION_ITEM_INT_DATA::DEFAULT
        };
        let patch = |offset: usize, bytes: &[u8]| {
            let mut v = frame(&MavMessage::MISSION_ITEM_INT(item.clone()));
            // Re-pad: the truncated payload may end before the patched field.
            let len = v[1] as usize;
            let mut payload = v[10..10 + len].to_vec();
            payload.resize(38, 0);
            payload[offset..offset + bytes.len()].copy_from_slice(bytes);
            let new_len = payload.iter().rposition(|&b| b != 0).unwrap() + 1;
            v.truncate(10);
            v[1] = new_len as u8;
            v.extend_from_slice(&payload[..new_len]);
            let crc = mavlink::calculate_crc(&v[1..], MISSION_ITEM_INT_DATA::EXTRA_CRC);
            v.extend_from_slice(&crc.to_le_bytes());
            v
        };
        let unknown_frame = parse_frames(&patch(34, &[99]));
        assert!(
            matches!(
                unknown_frame[..],
                [Received::Unparsed(
                    _,
                    Unparsed::MissionItem {
                        seq: 2,
                        problem: ItemProblem::Frame(99),
                        ..
                    }
                )]
            ),
            "{unknown_frame:?}"
        );
        let unknown_cmd = parse_frames(&patch(30, &42424u16.to_le_bytes()));
        assert!(
            matches!(
                unknown_cmd[..],
                [Received::Unparsed(
                    _,
                    Unparsed::MissionItem {
                        seq: 2,
                        problem: ItemProblem::Command(42424),
                        ..
                    }
                )]
            ),
            "{unknown_cmd:?}"
        );
        let unknown_type = parse_frames(&patch(37, &[77]));
        assert!(
            matches!(
                unknown_type[..],
                [Received::Unparsed(
                    _,
                    Unparsed::MissionItem {
                        problem: ItemProblem::Other,
                        ..
                    }
                )]
            ),
            "{unknown_type:?}"
        );
    }
}
