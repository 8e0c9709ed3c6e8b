//! Telemetry logs in the .tlog format that QGroundControl, MAVProxy, MAVExplorer and
//! pymavlink's `mavutil` read: records of an 8-byte big-endian timestamp (µs since the Unix
//! epoch) followed by one raw MAVLink frame, back to back, with no file header.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;

pub struct TlogWriter<W: Write> {
    out: W,
}

impl<W: Write> TlogWriter<W> {
    pub fn new(out: W) -> Self {
        TlogWriter { out }
    }

    /// One record: the timestamp and the frame exactly as it went over the wire.
    pub fn write(&mut self, unix_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(frame)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct TlogRecord {
    pub unix_us: u64,
    pub frame: Vec<u8>,
}

#[derive(Debug, PartialEq, thiserror::Error)]
pub enum TlogError {
    #[error("record at byte {offset}: no MAVLink start byte after the timestamp")]
    NoFrame { offset: usize },
    #[error("record at byte {offset}: the file ends inside the frame")]
    Truncated { offset: usize },
}

/// Length of the frame at the start of `bytes`, from its header; `None` if it is not a
/// MAVLink frame.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    match *bytes.first()? {
        STX_V1 => Some(6 + *bytes.get(1)? as usize + 2),
        STX_V2 => {
            let len = *bytes.get(1)? as usize;
            let flags = *bytes.get(2)?;
            let header = if flags & 0x02 != 0 { 12 } else { 9 };
            let signature = if flags & 0x01 != 0 { 13 } else { 0 };
            Some(1 + header + len + 2 + signature)
        }
        _ => None,
    }
}

/// Every record of a tlog.
pub fn read_tlog(bytes: &[u8]) -> Result<Vec<TlogRecord>, TlogError> {
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let rest = &bytes[at..];
        if rest.len() < 9 {
            return Err(TlogError::Truncated { offset: at });
        }
        let unix_us = u64::from_be_bytes(rest[..8].try_into().expect("8 bytes"));
        let n = frame_len(&rest[8..]).ok_or(TlogError::NoFrame { offset: at })?;
        let frame = rest
            .get(8..8 + n)
            .ok_or(TlogError::Truncated { offset: at })?;
        records.push(TlogRecord {
            unix_us,
            frame: frame.to_vec(),
        });
        at += 8 + n;
    }
    Ok(records)
}

/// Decodes a frame of the common dialect after checking its CRC.
pub fn decode_frame(frame: &[u8]) -> Option<(MavHeader, MavMessage)> {
    let n = frame_len(frame)?;
    let frame = frame.get(..n)?;
    let (version, header_end, seq, sys, comp, msgid) = match frame[0] {
        STX_V1 => (
            MavlinkVersion::V1,
            6,
            frame[2],
            frame[3] as u32,
            frame[4],
            frame[5] as u32,
        ),
        _ if frame[2] & 0x02 != 0 => return None,
        _ => (
            MavlinkVersion::V2,
            10,
            frame[4],
            frame[5] as u32,
            frame[6],
            u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
        ),
    };
    let len = frame[1] as usize;
    let payload = &frame[header_end..header_end + len];
    let crc = u16::from_le_bytes([frame[header_end + len], frame[header_end + len + 1]]);
    if mavlink::calculate_crc(&frame[1..header_end + len], MavMessage::extra_crc(msgid)) != crc {
        return None;
    }
    let msg = MavMessage::parse(version, msgid, payload).ok()?;
    Some((
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: seq,
        },
        msg,
    ))
}

pub fn unix_now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// `YYYYmmdd-HHMMSS` in UTC (no time-zone database is needed for UTC).
pub fn utc_stamp(unix_s: u64) -> String {
    let (y, m, d, h, mi, s) = link_protocol::time::utc(unix_s);
    format!("{y:04}{m:02}{d:02}-{h:02}{mi:02}{s:02}")
}

/// `DIR/YYYYmmdd-HHMMSS.EXT` for a session starting now.
pub fn session_path(dir: &Path, ext: &str) -> PathBuf {
    dir.join(format!("{}.{ext}", utc_stamp(unix_now_us() / 1_000_000)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use mavlink::MAVLinkV2MessageRaw;

    fn frame(seq: u8, msg: &MavMessage) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: seq,
            },
            msg,
        );
        raw.raw_bytes().to_vec()
    }

    #[test]
    fn written_records_read_back_and_decode() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..HEARTBEAT_DATA::DEFAULT
        });
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: 0.25,
            ..ATTITUDE_DATA::DEFAULT
        });
        let mut w = TlogWriter::new(Vec::new());
        w.write(1_700_000_000_000_001, &frame(7, &hb)).unwrap();
        w.write(1_700_000_000_020_000, &frame(8, &att)).unwrap();
        let bytes = w.into_inner();
        assert_eq!(
            &bytes[..8],
            &1_700_000_000_000_001u64.to_be_bytes(),
            "timestamp is big-endian µs"
        );
        assert_eq!(bytes[8], 0xFD);
        let recs = read_tlog(&bytes).unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].unix_us, 1_700_000_000_020_000);
        let (h, m) = decode_frame(&recs[0].frame).unwrap();
        assert_eq!((h.system_id, h.component_id, h.sequence), (255, 190, 7));
        assert_eq!(m, hb);
        assert_eq!(decode_frame(&recs[1].frame).unwrap().1, att);
        let mut bad = recs[1].frame.clone();
        bad[12] ^= 0x55;
        assert!(
            decode_frame(&bad).is_none(),
            "a corrupted frame fails its CRC"
        );
        assert_eq!(
            read_tlog(&bytes[..bytes.len() - 1]),
            Err(TlogError::Truncated {
                offset: 8 + recs[0].frame.len()
            })
        );
    }

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(951_782_400 + 3661), "20000229-010101");
        assert_eq!(utc_stamp(1_735_689_599), "20241231-235959");
    }
}
