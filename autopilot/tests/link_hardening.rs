//! The link services under issue 14: gain-age telemetry, unknown command ids and mission
//! enum values, answered as the MAVLink protocols require.

use autopilot::flight::FlightCore;
use autopilot::link::services::Services;
use mavlink::dialects::common::*;

fn core() -> FlightCore {
    FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap()
}

#[test]
fn attitude_gain_age_and_solve_failures_are_streamed_at_1_hz() {
    let mut c = core();
    let mut s = Services::new();
    let mut out = vec![];
    for k in 0..=2000u64 {
        let t = k * 1000;
        c.step(&Default::default(), t);
        s.poll(&mut c, t, t, &mut out);
    }
    let age: Vec<f32> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::NAMED_VALUE_FLOAT(v) if v.name.to_str().ok() == Some("LQR_AGE") => {
                Some(v.value)
            }
            _ => None,
        })
        .collect();
    let fails: Vec<i32> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::NAMED_VALUE_INT(v) if v.name.to_str().ok() == Some("LQR_FAIL") => {
                Some(v.value)
            }
            _ => None,
        })
        .collect();
    // t = 0, 1, 2 s.
    assert_eq!(age.len(), 3, "{age:?}");
    assert_eq!(fails, vec![0, 0, 0]);
    assert!(age.iter().all(|a| a.is_finite() && *a >= 0.0));
}

use autopilot::link::raw::{self, Received, Unparsed};
use mavlink::{MavHeader, MessageData};

mod common;

fn gcs() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 9,
    }
}

/// A CRC-valid COMMAND_LONG (76) or COMMAND_INT (75) frame carrying any command id.
fn command_frame(id: u16, int: bool) -> Vec<u8> {
    let msg = if int {
        MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            ..COMMAND_INT_DATA::DEFAULT
        })
    } else {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        })
    };
    let mut v = Vec::new();
    mavlink::write_v2_msg(&mut v, gcs(), &msg).unwrap();
    // The command id sits at payload bytes 28..30 in both messages.
    v[10 + 28..10 + 30].copy_from_slice(&id.to_le_bytes());
    let extra = if int {
        COMMAND_INT_DATA::EXTRA_CRC
    } else {
        COMMAND_LONG_DATA::EXTRA_CRC
    };
    let n = v.len();
    let crc = mavlink::calculate_crc(&v[1..n - 2], extra);
    v[n - 2..].copy_from_slice(&crc.to_le_bytes());
    v
}

/// Sends the frame through the vehicle's parsing and services; the ACK as the wire
/// carries it: (command id, result byte, target system, target component).
fn ack_for(frame: &[u8], c: &mut FlightCore, s: &mut Services) -> Option<(u16, u8, u8, u8)> {
    let mut out = vec![];
    for r in raw::parse_frames(frame) {
        match r {
            Received::Message(h, m) => s.handle(c, &h, &m, 0, 0, &mut out),
            Received::Unparsed(h, u) => {
                let ack = s.handle_unparsed(&h, &u, 0, &mut out)?;
                let bytes = raw::encode_command_ack(
                    MavHeader {
                        system_id: 1,
                        component_id: 1,
                        sequence: 0,
                    },
                    &ack,
                );
                // Read back the bytes a client would get (payload zero-extended).
                let len = bytes[1] as usize;
                let mut p = [0u8; 10];
                p[..len].copy_from_slice(&bytes[10..10 + len]);
                assert_eq!(&bytes[7..10], &[77, 0, 0], "COMMAND_ACK id");
                let n = bytes.len();
                let crc = mavlink::calculate_crc(&bytes[1..n - 2], COMMAND_ACK_DATA::EXTRA_CRC);
                assert_eq!(bytes[n - 2..], crc.to_le_bytes(), "CRC");
                return Some((u16::from_le_bytes([p[0], p[1]]), p[2], p[8], p[9]));
            }
        }
    }
    None
}

#[test]
fn commands_outside_common_xml_get_unsupported_with_their_own_id() {
    let mut c = core();
    let mut s = Services::new();
    let mut sampled = 0;
    // Every 61st id, plus the examples and the ends of the range.
    let ids = (0..=u16::MAX)
        .step_by(61)
        .chain([31999, 42424, 65535, 1, 255, 256]);
    for id in ids {
        for int in [false, true] {
            let frame = command_frame(id, int);
            // Ids common.xml knows parse normally; the test is about the others.
            if matches!(raw::parse_frames(&frame)[..], [Received::Message(..)]) {
                continue;
            }
            assert!(matches!(
                raw::parse_frames(&frame)[..],
                [Received::Unparsed(_, Unparsed::Command { .. })]
            ));
            let ack = ack_for(&frame, &mut c, &mut s);
            assert_eq!(
                ack,
                Some((id, MavResult::MAV_RESULT_UNSUPPORTED as u8, 255, 190)),
                "id {id} (COMMAND_{})",
                if int { "INT" } else { "LONG" }
            );
            sampled += 1;
        }
    }
    // Nearly all of 0..65535 is unassigned: the sample must be large.
    assert!(sampled > 2000, "only {sampled} unknown ids sampled");
}

#[test]
fn unknown_command_for_another_system_is_not_answered() {
    let mut c = core();
    let mut s = Services::new();
    let mut frame = command_frame(31999, false);
    // target_system = 7 at payload byte 30.
    frame[10 + 30] = 7;
    let n = frame.len();
    let crc = mavlink::calculate_crc(&frame[1..n - 2], COMMAND_LONG_DATA::EXTRA_CRC);
    frame[n - 2..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(ack_for(&frame, &mut c, &mut s), None);
}

#[test]
fn mission_item_with_unknown_frame_gets_unsupported_frame_and_cancels_the_upload() {
    let mut c = core();
    let mut s = Services::new();
    let mut out = vec![];
    let count = common::mission_count(2);
    s.handle(&mut c, &gcs(), &count, 0, 0, &mut out);
    assert!(matches!(out.last(), Some(MavMessage::MISSION_REQUEST_INT(r)) if r.seq == 0));
    for (problem, want) in [
        (
            raw::ItemProblem::Frame(99),
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (
            raw::ItemProblem::Command(42424),
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        ),
        (
            raw::ItemProblem::Other,
            MavMissionResult::MAV_MISSION_INVALID,
        ),
    ] {
        out.clear();
        s.handle(&mut c, &gcs(), &count, 0, 0, &mut out);
        out.clear();
        let u = Unparsed::MissionItem {
            seq: 0,
            target_system: 1,
            target_component: 1,
            problem,
        };
        assert_eq!(s.handle_unparsed(&gcs(), &u, 0, &mut out), None);
        let ack = out.iter().find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        });
        assert_eq!(ack, Some(want), "{problem:?}");
        // The upload is over: no more requests, even after the timeout.
        out.clear();
        s.poll(&mut c, 0, 10_000_000, &mut out);
        assert!(!out
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_REQUEST_INT(_))));
    }
    assert!(c.mission().is_none());
}
