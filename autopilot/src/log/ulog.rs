//! PX4's ULog file format (docs.px4.io, "ULog File Format"), version 1: a 16-byte file
//! header, then messages of `u16 size (payload bytes), u8 type, payload`, little-endian.
//! The definitions section (flag bits, formats, info, parameters) comes first; the data
//! section (subscriptions, data, logged strings, dropouts, parameter changes) follows.
//! Every function here is pure and writes into a caller's buffer, so the control tick can
//! encode into a stack array without allocating.

/// "ULog" then 0x01 0x12 0x35.
pub const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
pub const VERSION: u8 = 1;
/// Bytes before the first message.
pub const HEADER_LEN: usize = 16;
/// Bytes of every message's own header (size, type).
pub const MSG_HEADER_LEN: usize = 3;

/// Message type bytes.
pub mod kind {
    pub const FLAG_BITS: u8 = b'B';
    pub const FORMAT: u8 = b'F';
    pub const INFO: u8 = b'I';
    pub const INFO_MULTI: u8 = b'M';
    pub const PARAMETER: u8 = b'P';
    pub const PARAMETER_DEFAULT: u8 = b'Q';
    pub const ADD_LOGGED: u8 = b'A';
    pub const REMOVE_LOGGED: u8 = b'R';
    pub const DATA: u8 = b'D';
    pub const LOGGING: u8 = b'L';
    pub const LOGGING_TAGGED: u8 = b'C';
    pub const SYNC: u8 = b'S';
    pub const DROPOUT: u8 = b'O';
}

/// The 16-byte file header; `timestamp_us` is when logging started (vehicle µs).
pub fn file_header(timestamp_us: u64) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..7].copy_from_slice(&MAGIC);
    h[7] = VERSION;
    h[8..].copy_from_slice(&timestamp_us.to_le_bytes());
    h
}

/// A message that does not fit the buffer it was encoded into.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TooLong;

/// Writes messages into a byte slice; each `msg_*` returns the bytes used.
pub struct Enc<'a> {
    buf: &'a mut [u8],
    len: usize,
    overflow: bool,
}

impl<'a> Enc<'a> {
    pub fn new(buf: &'a mut [u8]) -> Self {
        Enc {
            buf,
            len: 0,
            overflow: false,
        }
    }

    fn put(&mut self, bytes: &[u8]) {
        match self.buf.get_mut(self.len..self.len + bytes.len()) {
            Some(dst) if !self.overflow => {
                dst.copy_from_slice(bytes);
                self.len += bytes.len();
            }
            _ => self.overflow = true,
        }
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.put(&[v]);
        self
    }
    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.put(&v.to_le_bytes());
        self
    }
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes());
        self
    }
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.put(&v.to_le_bytes());
        self
    }
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.put(&v.to_le_bytes());
        self
    }
    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.put(&v.to_le_bytes());
        self
    }
    pub fn f32s(&mut self, v: &[f32]) -> &mut Self {
        for x in v {
            self.f32(*x);
        }
        self
    }
    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.u8(v as u8)
    }
    pub fn bytes(&mut self, v: &[u8]) -> &mut Self {
        self.put(v);
        self
    }

    /// Bytes written so far, or `TooLong` if any write did not fit.
    pub fn finish(&self) -> Result<usize, TooLong> {
        if self.overflow {
            Err(TooLong)
        } else {
            Ok(self.len)
        }
    }

    /// Starts a message of `msg_type`; `end_msg` fills in its size.
    pub fn begin(&mut self, msg_type: u8) -> usize {
        let at = self.len;
        self.u16(0).u8(msg_type);
        at
    }

    /// Patches the size of the message begun at `at`; a payload over 65535 bytes is an error.
    pub fn end_msg(&mut self, at: usize) {
        if self.overflow {
            return;
        }
        let payload = self.len - at - MSG_HEADER_LEN;
        match u16::try_from(payload) {
            Ok(n) => self.buf[at..at + 2].copy_from_slice(&n.to_le_bytes()),
            Err(_) => self.overflow = true,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// One message into `buf`: `fill` writes the payload. Returns the bytes used.
pub fn message(
    buf: &mut [u8],
    msg_type: u8,
    fill: impl FnOnce(&mut Enc),
) -> Result<usize, TooLong> {
    let mut e = Enc::new(buf);
    let at = e.begin(msg_type);
    fill(&mut e);
    e.end_msg(at);
    e.finish()
}

/// 'B' flag bits: no compat or incompat flags, no appended data. Must follow the header.
pub fn flag_bits(buf: &mut [u8]) -> Result<usize, TooLong> {
    message(buf, kind::FLAG_BITS, |e| {
        e.bytes(&[0u8; 8]).bytes(&[0u8; 8]).bytes(&[0u8; 24]);
    })
}

/// 'F' format: `name:type field;type field;...` (the first field must be `uint64_t timestamp`).
pub fn format(buf: &mut [u8], definition: &str) -> Result<usize, TooLong> {
    message(buf, kind::FORMAT, |e| {
        e.bytes(definition.as_bytes());
    })
}

fn key_value(e: &mut Enc, key: &str, value: &[u8]) {
    match u8::try_from(key.len()) {
        Ok(n) => {
            e.u8(n).bytes(key.as_bytes()).bytes(value);
        }
        // A key of over 255 bytes cannot be written; mark the message as not fitting.
        Err(_) => e.overflow = true,
    }
}

/// 'I' info with a string value: key `char[len] name`.
pub fn info_str(buf: &mut [u8], name: &str, value: &str) -> Result<usize, TooLong> {
    let mut key = [0u8; 96];
    let key = fmt_key(&mut key, "char[", value.len(), "] ", name).ok_or(TooLong)?;
    message(buf, kind::INFO, |e| key_value(e, key, value.as_bytes()))
}

/// 'I' info with a uint32_t value.
pub fn info_u32(buf: &mut [u8], name: &str, value: u32) -> Result<usize, TooLong> {
    let mut key = [0u8; 96];
    let key = fmt_key(&mut key, "uint32_t", usize::MAX, " ", name).ok_or(TooLong)?;
    message(buf, kind::INFO, |e| key_value(e, key, &value.to_le_bytes()))
}

/// A parameter's value as ULog stores it: `int32_t` or `float`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamValue {
    Int(i32),
    Float(f32),
}

/// 'P' parameter (in the definitions section: initial value; in the data section: a change).
pub fn parameter(buf: &mut [u8], name: &str, value: ParamValue) -> Result<usize, TooLong> {
    let mut key = [0u8; 96];
    let (ty, bytes) = match value {
        ParamValue::Int(v) => ("int32_t", v.to_le_bytes()),
        ParamValue::Float(v) => ("float", v.to_le_bytes()),
    };
    let key = fmt_key(&mut key, ty, usize::MAX, " ", name).ok_or(TooLong)?;
    message(buf, kind::PARAMETER, |e| key_value(e, key, &bytes))
}

/// 'Q' default parameter; `default_types` bit 0: system-wide default, bit 1: this airframe's.
pub fn parameter_default(
    buf: &mut [u8],
    name: &str,
    value: ParamValue,
    default_types: u8,
) -> Result<usize, TooLong> {
    let mut key = [0u8; 96];
    let (ty, bytes) = match value {
        ParamValue::Int(v) => ("int32_t", v.to_le_bytes()),
        ParamValue::Float(v) => ("float", v.to_le_bytes()),
    };
    let key = fmt_key(&mut key, ty, usize::MAX, " ", name).ok_or(TooLong)?;
    message(buf, kind::PARAMETER_DEFAULT, |e| {
        e.u8(default_types);
        key_value(e, key, &bytes)
    })
}

/// "type name", or "char[N] name" when `n` is given, without allocating.
fn fmt_key<'a>(
    buf: &'a mut [u8; 96],
    ty: &str,
    n: usize,
    sep: &str,
    name: &str,
) -> Option<&'a str> {
    let mut digits = [0u8; 20];
    let mut nd = 0;
    if n != usize::MAX {
        let mut v = n;
        loop {
            digits[nd] = b'0' + (v % 10) as u8;
            nd += 1;
            v /= 10;
            if v == 0 {
                break;
            }
        }
        digits[..nd].reverse();
    }
    let parts: [&[u8]; 4] = [
        ty.as_bytes(),
        &digits[..nd],
        sep.as_bytes(),
        name.as_bytes(),
    ];
    let total: usize = parts.iter().map(|p| p.len()).sum();
    if total > buf.len() {
        return None;
    }
    let mut at = 0;
    for p in parts {
        buf[at..at + p.len()].copy_from_slice(p);
        at += p.len();
    }
    std::str::from_utf8(&buf[..at]).ok()
}

/// 'A' subscription: `msg_id` names the data messages of `topic` instance `multi_id`.
pub fn add_logged(
    buf: &mut [u8],
    multi_id: u8,
    msg_id: u16,
    topic: &str,
) -> Result<usize, TooLong> {
    message(buf, kind::ADD_LOGGED, |e| {
        e.u8(multi_id).u16(msg_id).bytes(topic.as_bytes());
    })
}

/// 'D' data: `fill` writes the topic's fields in format order, timestamp first.
pub fn data(buf: &mut [u8], msg_id: u16, fill: impl FnOnce(&mut Enc)) -> Result<usize, TooLong> {
    message(buf, kind::DATA, |e| {
        e.u16(msg_id);
        fill(e);
    })
}

/// 'L' logged string; `level` is the syslog level 0 (emergency) … 7 (debug), as MAVLink's
/// MAV_SEVERITY, stored as the ASCII digit.
pub fn logging(buf: &mut [u8], level: u8, timestamp_us: u64, text: &str) -> Result<usize, TooLong> {
    message(buf, kind::LOGGING, |e| {
        e.u8(b'0' + level.min(7))
            .u64(timestamp_us)
            .bytes(text.as_bytes());
    })
}

/// 'O' dropout: `duration_ms` of data lost (saturates at 65535).
pub fn dropout(buf: &mut [u8], duration_ms: u64) -> Result<usize, TooLong> {
    message(buf, kind::DROPOUT, |e| {
        e.u16(duration_ms.min(u64::from(u16::MAX)) as u16);
    })
}

/// 'S' sync, so a reader can find message boundaries again after corruption.
pub const SYNC_MAGIC: [u8; 8] = [0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12];
pub fn sync(buf: &mut [u8]) -> Result<usize, TooLong> {
    message(buf, kind::SYNC, |e| {
        e.bytes(&SYNC_MAGIC);
    })
}

/// Walks the messages of `bytes` (after the header): `(type, payload)` per complete one.
pub fn messages(bytes: &[u8]) -> impl Iterator<Item = (u8, &[u8])> {
    let mut at = 0usize;
    std::iter::from_fn(move || {
        let head = bytes.get(at..at + MSG_HEADER_LEN)?;
        let size = u16::from_le_bytes([head[0], head[1]]) as usize;
        let payload = bytes.get(at + MSG_HEADER_LEN..at + MSG_HEADER_LEN + size)?;
        at += MSG_HEADER_LEN + size;
        Some((head[2], payload))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_magic_version_and_timestamp() {
        let h = file_header(0x0102030405060708);
        assert_eq!(&h[..8], b"ULog\x01\x12\x35\x01");
        assert_eq!(&h[8..], &[8, 7, 6, 5, 4, 3, 2, 1]);
    }

    #[test]
    fn flag_bits_is_40_bytes_of_zeros() {
        let mut b = [0xAAu8; 64];
        let n = flag_bits(&mut b).unwrap();
        assert_eq!(n, 43);
        assert_eq!(&b[..3], &[40, 0, b'B']);
        assert!(b[3..43].iter().all(|&x| x == 0));
    }

    #[test]
    fn format_and_subscription_layouts() {
        let mut b = [0u8; 128];
        let def = "vehicle_attitude:uint64_t timestamp;float[4] q;";
        let n = format(&mut b, def).unwrap();
        assert_eq!(n, 3 + def.len());
        assert_eq!(u16::from_le_bytes([b[0], b[1]]) as usize, def.len());
        assert_eq!(b[2], b'F');
        assert_eq!(&b[3..n], def.as_bytes());

        let n = add_logged(&mut b, 2, 0x0105, "vehicle_attitude").unwrap();
        assert_eq!(&b[..6], &[19, 0, b'A', 2, 0x05, 0x01]);
        assert_eq!(&b[6..n], b"vehicle_attitude");
    }

    #[test]
    fn info_and_parameter_keys_name_their_types() {
        let mut b = [0u8; 128];
        let n = info_str(&mut b, "sys_name", "quadpilot").unwrap();
        let key = b"char[9] sys_name";
        assert_eq!(b[2], b'I');
        assert_eq!(b[3] as usize, key.len());
        assert_eq!(&b[4..4 + key.len()], key);
        assert_eq!(&b[4 + key.len()..n], b"quadpilot");
        assert_eq!(u16::from_le_bytes([b[0], b[1]]) as usize, n - 3);

        let n = parameter(&mut b, "MIS_TAKEOFF_ALT", ParamValue::Float(2.5)).unwrap();
        let key = b"float MIS_TAKEOFF_ALT";
        assert_eq!(b[2], b'P');
        assert_eq!(b[3] as usize, key.len());
        assert_eq!(&b[4..4 + key.len()], key);
        assert_eq!(&b[4 + key.len()..n], &2.5f32.to_le_bytes());

        let n = parameter(&mut b, "SDLOG_MODE", ParamValue::Int(-1)).unwrap();
        assert_eq!(&b[4..4 + 18], b"int32_t SDLOG_MODE");
        assert_eq!(&b[n - 4..n], &(-1i32).to_le_bytes());

        let n = parameter_default(&mut b, "SDLOG_MODE", ParamValue::Int(0), 1).unwrap();
        assert_eq!((b[2], b[3], b[4]), (b'Q', 1, 18));
        assert_eq!(n, 3 + 1 + 1 + 18 + 4);

        let n = info_u32(&mut b, "ver_sw_release", 0x0001_0000).unwrap();
        assert_eq!(&b[4..4 + 23], b"uint32_t ver_sw_release");
        assert_eq!(&b[n - 4..n], &0x0001_0000u32.to_le_bytes());
    }

    #[test]
    fn data_logging_dropout_sync_layouts() {
        let mut b = [0u8; 64];
        let n = data(&mut b, 7, |e| {
            e.u64(1_000_000).f32(1.5).bool(true);
        })
        .unwrap();
        assert_eq!(&b[..5], &[15, 0, b'D', 7, 0]);
        assert_eq!(&b[5..13], &1_000_000u64.to_le_bytes());
        assert_eq!(&b[13..17], &1.5f32.to_le_bytes());
        assert_eq!((b[17], n), (1, 18));

        let n = logging(&mut b, 4, 42, "low battery").unwrap();
        assert_eq!(&b[..4], &[20, 0, b'L', b'4']);
        assert_eq!(&b[4..12], &42u64.to_le_bytes());
        assert_eq!(&b[12..n], b"low battery");

        assert_eq!(dropout(&mut b, 120).unwrap(), 5);
        assert_eq!(&b[..5], &[2, 0, b'O', 120, 0]);
        dropout(&mut b, 1_000_000).unwrap();
        assert_eq!(&b[3..5], &[0xFF, 0xFF], "saturates at 65535 ms");

        assert_eq!(sync(&mut b).unwrap(), 11);
        assert_eq!(&b[3..11], &SYNC_MAGIC);
    }

    #[test]
    fn a_message_that_does_not_fit_is_refused_not_truncated() {
        let mut b = [0u8; 10];
        assert_eq!(
            logging(&mut b, 6, 0, "far too long for ten bytes"),
            Err(TooLong)
        );
        let mut big = vec![0u8; 70_000];
        let long = "x".repeat(66_000);
        assert_eq!(
            format(&mut big, &long),
            Err(TooLong),
            "payload over 65535 bytes"
        );
    }

    #[test]
    fn messages_walks_complete_messages_only() {
        let mut b = [0u8; 64];
        let mut n = dropout(&mut b, 5).unwrap();
        n += sync(&mut b[n..]).unwrap();
        let got: Vec<_> = messages(&b[..n]).map(|(t, p)| (t, p.len())).collect();
        assert_eq!(got, vec![(b'O', 2), (b'S', 8)]);
        assert_eq!(
            messages(&b[..n - 1]).count(),
            1,
            "a truncated tail is not a message"
        );
    }
}
