//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>), as PX4
//! does it: once a key is set, every frame we send is signed, and a frame we receive is
//! accepted only if it is signed with the key, with a timestamp newer than the last one of
//! its stream, or is one of the few messages the spec and PX4 let through unsigned.
//!
//! Pure: time comes in as an argument (signing timestamps, 10 µs units since
//! 2015-01-01 00:00 UTC); the hash is the mavlink crate's (`mav2-message-signing`). The
//! key file and the clock are read by the transport glue ([`super::transport`]).

use mavlink::dialects::common::{MavMessage, HEARTBEAT_DATA, RADIO_STATUS_DATA};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, Message, MessageData};
use std::collections::HashMap;
use std::path::Path;

/// Signing timestamps count 10 µs units from 2015-01-01 00:00:00 UTC (Unix 1420070400 s).
pub const EPOCH_UNIX_US: u64 = 1_420_070_400_000_000;
/// A stream we have not heard yet may start up to one minute behind our timestamp (spec).
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// Messages accepted unsigned while signing is on: RADIO_STATUS (the spec: radios do not
/// sign) and HEARTBEAT (PX4's `unsigned_messages`, so links are still discovered).
pub const UNSIGNED_ALLOWED: [u32; 2] = [HEARTBEAT_DATA::ID, RADIO_STATUS_DATA::ID];
/// Streams remembered for replay checks; beyond this the oldest is forgotten.
const MAX_STREAMS: usize = 256;

/// Incompatibility flag of a signed MAVLink 2 frame.
const IFLAG_SIGNED: u8 = 0x01;
/// STX, len, incompat, compat, seq, sysid, compid, msgid[3].
const V2_HEADER_LEN: usize = 10;

/// The signing timestamp of a Unix time, µs.
pub fn timestamp_from_unix_us(unix_us: u64) -> u64 {
    unix_us.saturating_sub(EPOCH_UNIX_US) / 10
}

/// The signing timestamp of the system clock now.
pub fn timestamp_now() -> u64 {
    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    timestamp_from_unix_us(unix_us)
}

/// A 32-byte secret key.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Key(pub [u8; 32]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print a secret into a log.
        f.write_str("Key(..)")
    }
}

impl Key {
    /// SHA-256 of the passphrase: what MAVProxy's `signing setup`/`signing key` and
    /// QGroundControl use, so the same passphrase gives the same key everywhere.
    pub fn from_passphrase(passphrase: &str) -> Key {
        use sha2::{Digest, Sha256};
        Key(Sha256::digest(passphrase.as_bytes()).into())
    }

    /// All zeros: the spec's "signing off" in SETUP_SIGNING.
    pub fn is_zero(&self) -> bool {
        self.0 == [0; 32]
    }

    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    pub fn from_hex(text: &str) -> Result<Key, String> {
        let text = text.trim();
        if text.len() != 64 || !text.bytes().all(|c| c.is_ascii_hexdigit()) {
            return Err(format!(
                "a signing key is 64 hex digits (32 bytes), not {} characters",
                text.len()
            ));
        }
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).expect("checked hex");
        }
        Ok(Key(k))
    }
}

/// Why a received frame was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// A MAVLink 2 frame without a signature.
    Unsigned,
    /// MAVLink 1 cannot carry a signature.
    Mavlink1,
    /// Signed, but not with our key (or altered on the way).
    BadSignature,
    /// Signed correctly, with a timestamp not newer than the last of its stream.
    Replayed,
    /// A new stream whose timestamp is more than a minute behind ours.
    StaleStream,
    /// SETUP_SIGNING on a link not marked secure (`--secure-link`), or from a remote peer.
    InsecureSetup,
}

impl Refusal {
    /// A word or two: it goes in a 50-character STATUSTEXT with the message name.
    pub fn text(&self) -> &'static str {
        match self {
            Refusal::Unsigned => "unsigned",
            Refusal::Mavlink1 => "MAVLink1",
            Refusal::BadSignature => "bad sig",
            Refusal::Replayed => "replayed",
            Refusal::StaleStream => "stale",
            Refusal::InsecureSetup => "insecure setup",
        }
    }
}

/// Whether a message may arrive unsigned while signing is on.
pub fn unsigned_allowed(message_id: u32) -> bool {
    UNSIGNED_ALLOWED.contains(&message_id)
}

/// Signing state of one vehicle (or ground station): the key, our timestamp, and the
/// newest timestamp of every stream (link id, system, component) heard.
#[derive(Clone, Debug)]
pub struct Signing {
    key: Key,
    /// The last timestamp used or accepted, 10 µs units; never goes backwards.
    timestamp: u64,
    streams: HashMap<(u8, u32, u8), u64>,
}

impl Signing {
    /// `timestamp`: where our clock starts (the key file's, or SETUP_SIGNING's).
    pub fn new(key: Key, timestamp: u64) -> Signing {
        Signing {
            key,
            timestamp,
            streams: HashMap::new(),
        }
    }

    pub fn key(&self) -> Key {
        self.key
    }

    /// Our timestamp: the last one used or accepted.
    pub fn timestamp(&self) -> u64 {
        self.timestamp
    }

    /// Checks a received frame; `now` is the clock's signing timestamp.
    pub fn verify(&mut self, raw: &MAVLinkMessageRaw, now: u64) -> Result<(), Refusal> {
        let MAVLinkMessageRaw::V2(m) = raw else {
            return Err(Refusal::Mavlink1);
        };
        if m.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Err(Refusal::Unsigned);
        }
        self.timestamp = self.timestamp.max(now);
        let mut expected = [0u8; 6];
        m.calculate_signature(&self.key.0, &mut expected);
        if expected != m.signature_value() {
            return Err(Refusal::BadSignature);
        }
        let stamp = m.signature_timestamp();
        let stream = (m.signature_link_id(), m.system_id(), m.component_id());
        match self.streams.get(&stream) {
            Some(&last) if stamp <= last => return Err(Refusal::Replayed),
            None if stamp + NEW_STREAM_WINDOW < self.timestamp => return Err(Refusal::StaleStream),
            _ => {}
        }
        if self.streams.len() >= MAX_STREAMS && !self.streams.contains_key(&stream) {
            // A flood of invented streams must not grow memory; the oldest goes.
            if let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, t)| **t)
                .map(|(k, _)| *k)
            {
                self.streams.remove(&oldest);
            }
        }
        self.streams.insert(stream, stamp);
        self.timestamp = self.timestamp.max(stamp);
        Ok(())
    }

    /// Signs an unsigned MAVLink 2 frame (`frame` as written by the crate, or by hand) for
    /// `link_id`; `now` is the clock's signing timestamp. Returns `None` for anything that
    /// is not a complete MAVLink 2 frame.
    pub fn sign(&mut self, frame: &[u8], link_id: u8, now: u64) -> Option<MAVLinkV2MessageRaw> {
        if frame.len() < V2_HEADER_LEN + 2 || frame[0] != mavlink::MAV_STX_V2 {
            return None;
        }
        let payload_len = frame[1] as usize;
        let crc_end = V2_HEADER_LEN + payload_len;
        if frame.len() < crc_end + 2 {
            return None;
        }
        let message_id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        let mut raw = MAVLinkV2MessageRaw::new();
        let buf = raw.as_mut_slice();
        buf[..crc_end].copy_from_slice(&frame[..crc_end]);
        buf[2] |= IFLAG_SIGNED;
        // The flags are under the CRC, so it changes with them.
        let crc = mavlink::calculate_crc(&buf[1..crc_end], MavMessage::extra_crc(message_id));
        buf[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
        self.timestamp = self.timestamp.max(now);
        *raw.signature_link_id_mut() = link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&self.timestamp.to_le_bytes()[..6]);
        let mut signature = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut signature);
        raw.signature_value_mut().copy_from_slice(&signature);
        // Every frame of a stream needs a newer timestamp than the one before.
        self.timestamp += 1;
        Some(raw)
    }
}

/// What the key file holds.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyFile {
    pub key: Key,
    /// The last signing timestamp used, 10 µs units since 2015-01-01 UTC.
    pub timestamp: u64,
}

impl KeyFile {
    pub fn to_text(&self) -> String {
        format!(
            "# MAVLink 2 signing key (quadpilot). Secret: keep this file mode 0600.\n\
             key = \"{}\"\n\
             # Last signing timestamp used (10 us units since 2015-01-01 UTC); it never goes back.\n\
             timestamp = {}\n",
            self.key.to_hex(),
            self.timestamp
        )
    }

    pub fn from_text(text: &str) -> Result<KeyFile, String> {
        let table: toml::Table = text.parse().map_err(|e| format!("not TOML: {e}"))?;
        let key = match table.get("key") {
            Some(toml::Value::String(s)) => Key::from_hex(s)?,
            Some(_) => return Err("`key` must be a string of 64 hex digits".into()),
            None => return Err("no `key = \"<64 hex digits>\"` line".into()),
        };
        let timestamp = match table.get("timestamp") {
            Some(toml::Value::Integer(t)) if *t >= 0 => *t as u64,
            Some(_) => return Err("`timestamp` must be a non-negative integer".into()),
            None => 0,
        };
        Ok(KeyFile { key, timestamp })
    }

    /// Reads a key file; `Ok(None)` if there is none. The error names the file.
    pub fn load(path: &Path) -> Result<Option<KeyFile>, String> {
        match std::fs::read_to_string(path) {
            Ok(text) => KeyFile::from_text(&text)
                .map(Some)
                .map_err(|e| format!("signing key file {}: {e}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!(
                "cannot read signing key file {}: {e}",
                path.display()
            )),
        }
    }

    /// Writes the file atomically (temporary file, fsync, rename, fsync the folder) with
    /// mode 0600 from the first byte, so the key is never readable by others.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        write_private_atomic(path, self.to_text().as_bytes())
    }
}

/// An atomic write whose file is created mode 0600.
pub use params::write_atomic_private as write_private_atomic;

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use mavlink::MavHeader;

    fn unsigned(msg: &MavMessage, sys: u8) -> Vec<u8> {
        let mut v = Vec::new();
        let h = MavHeader {
            system_id: sys as u32,
            component_id: 190,
            sequence: 0,
        };
        mavlink::write_v2_msg(&mut v, h, msg).unwrap();
        v
    }

    fn arm() -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            target_system: 1,
            target_component: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        })
    }

    fn raw_of(bytes: &[u8]) -> MAVLinkMessageRaw {
        let mut r = mavlink::MavlinkReader::new(bytes);
        r.read_any_raw_message::<MavMessage>().expect("one frame")
    }

    const T0: u64 = 370_000_000_000_000 / 10;

    #[test]
    fn passphrase_key_is_sha256_as_mavproxy_makes_it() {
        // sha256("quadpilot"), from Python's hashlib.
        assert_eq!(
            Key::from_passphrase("quadpilot").to_hex(),
            "b2dfb18b2f4976477de5577be67a3413ad48ba00fd6c3fb2eaff25f076f40370"
        );
        let k = Key::from_passphrase("x");
        assert_eq!(Key::from_hex(&k.to_hex()).unwrap(), k);
        assert!(Key::from_hex("abc").is_err());
        assert_eq!(format!("{k:?}"), "Key(..)", "a key is never printed");
    }

    #[test]
    fn a_signed_frame_verifies_parses_and_cannot_be_replayed() {
        let key = Key::from_passphrase("secret");
        let mut gcs = Signing::new(key, T0);
        let mut vehicle = Signing::new(key, T0);
        let signed = gcs.sign(&unsigned(&arm(), 255), 0, T0).unwrap();
        let bytes = signed.raw_bytes().to_vec();
        assert_eq!(bytes.len(), unsigned(&arm(), 255).len() + 13);
        let raw = raw_of(&bytes);
        assert_eq!(vehicle.verify(&raw, T0), Ok(()));
        // The frame still parses as the message it was.
        let MAVLinkMessageRaw::V2(m) = &raw else {
            panic!()
        };
        assert_eq!(
            MavMessage::parse(mavlink::MavlinkVersion::V2, m.message_id(), m.payload()).unwrap(),
            arm()
        );
        assert_eq!(vehicle.verify(&raw, T0), Err(Refusal::Replayed));
        // A newer frame of the same stream is fine; the older one still is not.
        let newer = raw_of(gcs.sign(&unsigned(&arm(), 255), 0, T0).unwrap().raw_bytes());
        assert_eq!(vehicle.verify(&newer, T0), Ok(()));
        assert_eq!(vehicle.verify(&raw, T0), Err(Refusal::Replayed));
    }

    #[test]
    fn wrong_key_unsigned_mavlink1_and_stale_streams_are_refused() {
        let mut vehicle = Signing::new(Key::from_passphrase("right"), T0);
        let mut intruder = Signing::new(Key::from_passphrase("wrong"), T0);
        let forged = raw_of(
            intruder
                .sign(&unsigned(&arm(), 255), 0, T0)
                .unwrap()
                .raw_bytes(),
        );
        assert_eq!(vehicle.verify(&forged, T0), Err(Refusal::BadSignature));
        assert_eq!(
            vehicle.verify(&raw_of(&unsigned(&arm(), 255)), T0),
            Err(Refusal::Unsigned)
        );
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, MavHeader::default(), &arm()).unwrap();
        assert_eq!(vehicle.verify(&raw_of(&v1), T0), Err(Refusal::Mavlink1));
        // A new stream (other system id) more than a minute behind our clock is refused;
        // one 59 s behind is accepted.
        let mut old_gcs = Signing::new(Key::from_passphrase("right"), 0);
        let stale = old_gcs
            .sign(&unsigned(&arm(), 254), 0, T0 - 61 * 100_000)
            .unwrap();
        assert_eq!(
            vehicle.verify(&raw_of(stale.raw_bytes()), T0),
            Err(Refusal::StaleStream)
        );
        let mut late_gcs = Signing::new(Key::from_passphrase("right"), 0);
        let late = late_gcs
            .sign(&unsigned(&arm(), 253), 0, T0 - 59 * 100_000)
            .unwrap();
        assert_eq!(vehicle.verify(&raw_of(late.raw_bytes()), T0), Ok(()));
        // A flipped payload bit breaks the signature (the CRC is fixed up to match).
        let mut good = Signing::new(Key::from_passphrase("right"), T0)
            .sign(&unsigned(&arm(), 252), 0, T0 + 5)
            .unwrap();
        let len = good.payload_length() as usize;
        let buf = good.as_mut_slice();
        buf[10] ^= 0x40;
        let crc = mavlink::calculate_crc(&buf[1..10 + len], COMMAND_LONG_DATA::EXTRA_CRC);
        buf[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(
            vehicle.verify(&raw_of(good.raw_bytes()), T0),
            Err(Refusal::BadSignature)
        );
    }

    #[test]
    fn timestamps_only_go_forward() {
        let mut s = Signing::new(Key::from_passphrase("k"), T0 + 1000);
        // A clock behind the stored timestamp does not pull it back.
        let a = s.sign(&unsigned(&arm(), 1), 0, T0).unwrap();
        let b = s.sign(&unsigned(&arm(), 1), 0, T0).unwrap();
        assert_eq!(a.signature_timestamp(), T0 + 1000);
        assert_eq!(b.signature_timestamp(), T0 + 1001);
        // A clock ahead moves it on.
        let c = s.sign(&unsigned(&arm(), 1), 0, T0 + 5000).unwrap();
        assert_eq!(c.signature_timestamp(), T0 + 5000);
        assert_eq!(s.timestamp(), T0 + 5001);
        assert_eq!(
            timestamp_from_unix_us(EPOCH_UNIX_US + 1_000_000),
            100_000,
            "10 µs units"
        );
    }

    #[test]
    fn only_heartbeat_and_radio_status_pass_unsigned() {
        assert!(unsigned_allowed(HEARTBEAT_DATA::ID));
        assert!(unsigned_allowed(RADIO_STATUS_DATA::ID));
        for id in [
            COMMAND_LONG_DATA::ID,
            COMMAND_INT_DATA::ID,
            PARAM_SET_DATA::ID,
            SETUP_SIGNING_DATA::ID,
            MISSION_ITEM_INT_DATA::ID,
        ] {
            assert!(!unsigned_allowed(id), "{id}");
        }
    }

    #[test]
    fn key_file_round_trips_atomically_with_mode_0600() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("qp-sign-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("key.toml");
        assert_eq!(KeyFile::load(&path), Ok(None));
        let f = KeyFile {
            key: Key::from_passphrase("p"),
            timestamp: 123_456_789,
        };
        f.save(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(KeyFile::load(&path).unwrap(), Some(f));
        std::fs::write(&path, "key = \"12\"\n").unwrap();
        let err = KeyFile::load(&path).unwrap_err();
        assert!(err.contains("key.toml") && err.contains("64 hex"), "{err}");
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
