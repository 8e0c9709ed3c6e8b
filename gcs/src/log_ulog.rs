//! A small ULog reader (PX4's "ULog File Format"): enough for `gcs plot` — the formats,
//! subscriptions, data, logged strings, dropouts and parameters. Bad input is an error
//! naming the byte offset; a log cut short (a crash, a download in progress) reads up to
//! its last whole message.

use std::collections::BTreeMap;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ty {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
    Bool,
    Char,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "uint8_t" => Ty::U8,
            "int8_t" => Ty::I8,
            "uint16_t" => Ty::U16,
            "int16_t" => Ty::I16,
            "uint32_t" => Ty::U32,
            "int32_t" => Ty::I32,
            "uint64_t" => Ty::U64,
            "int64_t" => Ty::I64,
            "float" => Ty::F32,
            "double" => Ty::F64,
            "bool" => Ty::Bool,
            "char" => Ty::Char,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Ty::U8 | Ty::I8 | Ty::Bool | Ty::Char => 1,
            Ty::U16 | Ty::I16 => 2,
            Ty::U32 | Ty::I32 | Ty::F32 => 4,
            Ty::U64 | Ty::I64 | Ty::F64 => 8,
        }
    }
    fn read(self, b: &[u8]) -> f64 {
        let a = |n: usize| -> [u8; 8] {
            let mut x = [0u8; 8];
            x[..n].copy_from_slice(&b[..n]);
            x
        };
        match self {
            Ty::U8 | Ty::Bool | Ty::Char => f64::from(b[0]),
            Ty::I8 => f64::from(b[0] as i8),
            Ty::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Ty::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Ty::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Ty::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Ty::U64 => u64::from_le_bytes(a(8)) as f64,
            Ty::I64 => i64::from_le_bytes(a(8)) as f64,
            Ty::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Ty::F64 => f64::from_le_bytes(a(8)),
        }
    }
}

/// One topic's records.
#[derive(Clone, Debug, Default)]
pub struct Topic {
    /// Field name (arrays as `name[i]`) → (type, offset).
    fields: BTreeMap<String, (Ty, usize)>,
    size: usize,
    rows: Vec<Vec<u8>>,
}

impl Topic {
    pub fn len(&self) -> usize {
        self.rows.len()
    }
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
    /// `(timestamp s, value)` of one field; empty if the field does not exist.
    pub fn series(&self, field: &str) -> Vec<(f64, f64)> {
        let (Some(&(tt, to)), Some(&(ty, off))) =
            (self.fields.get("timestamp"), self.fields.get(field))
        else {
            return Vec::new();
        };
        self.rows
            .iter()
            .map(|r| (tt.read(&r[to..]) * 1e-6, ty.read(&r[off..])))
            .collect()
    }
    pub fn has(&self, field: &str) -> bool {
        self.fields.contains_key(field)
    }
}

#[derive(Clone, Debug, Default)]
pub struct Ulog {
    pub start_us: u64,
    /// By topic name (instance 0 only: that is all this vehicle logs).
    pub topics: BTreeMap<String, Topic>,
    /// (timestamp µs, level 0–7, text).
    pub messages: Vec<(u64, u8, String)>,
    /// Dropout durations, ms.
    pub dropouts: Vec<u16>,
    /// Parameters as last set (initial values, then changes in flight).
    pub params: BTreeMap<String, f64>,
    pub info: BTreeMap<String, String>,
}

impl Ulog {
    pub fn topic(&self, name: &str) -> Option<&Topic> {
        self.topics.get(name).filter(|t| !t.is_empty())
    }
}

fn key_value(p: &[u8]) -> Option<(String, String, &[u8])> {
    let n = *p.first()? as usize;
    let key = std::str::from_utf8(p.get(1..1 + n)?).ok()?;
    let (ty, name) = key.split_once(' ')?;
    Some((ty.to_string(), name.to_string(), &p[1 + n..]))
}

/// Field name → (type, byte offset), and the record's size.
type Layout = (BTreeMap<String, (Ty, usize)>, usize);

fn layout(fields: &str) -> Result<Layout, String> {
    let mut map = BTreeMap::new();
    let mut off = 0;
    for f in fields.split(';').filter(|f| !f.is_empty()) {
        let (ty, name) = f
            .split_once(' ')
            .ok_or_else(|| format!("field {f:?} has no name"))?;
        let (base, n) = match ty.split_once('[') {
            Some((b, rest)) => (
                b,
                rest.trim_end_matches(']')
                    .parse::<usize>()
                    .map_err(|_| format!("bad array {ty:?}"))?,
            ),
            None => (ty, 1),
        };
        // Nested types are not used by this vehicle; a log that has them is refused.
        let t = Ty::parse(base).ok_or_else(|| format!("type {base:?} is not supported"))?;
        for i in 0..n {
            let key = if ty.contains('[') {
                format!("{name}[{i}]")
            } else {
                name.to_string()
            };
            map.insert(key, (t, off + i * t.size()));
        }
        off += n * t.size();
    }
    Ok((map, off))
}

/// Parses a whole ULog file.
pub fn parse(bytes: &[u8]) -> Result<Ulog, String> {
    if bytes.len() < 16 || &bytes[..7] != b"ULog\x01\x12\x35" {
        return Err("not a ULog file (no ULog header)".into());
    }
    let mut log = Ulog {
        start_us: u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes")),
        ..Ulog::default()
    };
    let mut formats: BTreeMap<String, String> = BTreeMap::new();
    let mut subs: BTreeMap<u16, String> = BTreeMap::new();
    let mut at = 16;
    while at + 3 <= bytes.len() {
        let size = u16::from_le_bytes([bytes[at], bytes[at + 1]]) as usize;
        let kind = bytes[at + 2];
        let Some(p) = bytes.get(at + 3..at + 3 + size) else {
            break;
        };
        let bad = |what: &str| format!("byte {at}: bad {what} message");
        match kind {
            b'F' => {
                let text = std::str::from_utf8(p).map_err(|_| bad("format"))?;
                let (name, fields) = text.split_once(':').ok_or_else(|| bad("format"))?;
                formats.insert(name.to_string(), fields.to_string());
            }
            b'A' => {
                if p.len() < 3 {
                    return Err(bad("subscription"));
                }
                let id = u16::from_le_bytes([p[1], p[2]]);
                let name = std::str::from_utf8(&p[3..]).map_err(|_| bad("subscription"))?;
                let fields = formats
                    .get(name)
                    .ok_or_else(|| format!("byte {at}: subscription to {name} has no format"))?;
                let (map, size) = layout(fields).map_err(|e| format!("byte {at}: {name}: {e}"))?;
                log.topics.entry(name.to_string()).or_insert(Topic {
                    fields: map,
                    size,
                    rows: Vec::new(),
                });
                if p[0] == 0 {
                    subs.insert(id, name.to_string());
                }
            }
            b'D' => {
                if p.len() < 2 {
                    return Err(bad("data"));
                }
                let id = u16::from_le_bytes([p[0], p[1]]);
                if let Some(t) = subs.get(&id).and_then(|n| log.topics.get_mut(n)) {
                    if p.len() - 2 < t.size {
                        return Err(format!("byte {at}: data shorter than its format"));
                    }
                    t.rows.push(p[2..].to_vec());
                }
            }
            b'L' if p.len() >= 9 => {
                let level = p[0].saturating_sub(b'0');
                let ts = u64::from_le_bytes(p[1..9].try_into().expect("8 bytes"));
                log.messages
                    .push((ts, level, String::from_utf8_lossy(&p[9..]).into_owned()));
            }
            b'O' if p.len() >= 2 => log.dropouts.push(u16::from_le_bytes([p[0], p[1]])),
            b'P' => {
                if let Some((ty, name, v)) = key_value(p) {
                    let value = match (ty.as_str(), v.len()) {
                        ("float", 4) => f64::from(f32::from_le_bytes(v.try_into().expect("4"))),
                        ("int32_t", 4) => f64::from(i32::from_le_bytes(v.try_into().expect("4"))),
                        _ => f64::NAN,
                    };
                    if value.is_finite() {
                        log.params.insert(name, value);
                    }
                }
            }
            b'I' => {
                if let Some((ty, name, v)) = key_value(p) {
                    if ty.starts_with("char[") {
                        log.info
                            .insert(name, String::from_utf8_lossy(v).into_owned());
                    }
                }
            }
            _ => {}
        }
        at += 3 + size;
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;
    use autopilot::log::ulog;

    fn sample() -> Vec<u8> {
        let mut v = ulog::file_header(5).to_vec();
        let mut b = [0u8; 256];
        let mut put = |n: usize, b: &[u8]| v.extend_from_slice(&b[..n]);
        let n = ulog::flag_bits(&mut b).unwrap();
        put(n, &b);
        let n = ulog::format(
            &mut b,
            "t:uint64_t timestamp;float[2] xy;bool ok;int16_t k;",
        )
        .unwrap();
        put(n, &b);
        let n = ulog::info_str(&mut b, "sys_name", "quadpilot").unwrap();
        put(n, &b);
        let n = ulog::parameter(&mut b, "A", ulog::ParamValue::Float(1.5)).unwrap();
        put(n, &b);
        let n = ulog::add_logged(&mut b, 0, 3, "t").unwrap();
        put(n, &b);
        for i in 0..3u64 {
            let n = ulog::data(&mut b, 3, |e| {
                e.u64(1_000_000 * i)
                    .f32(i as f32)
                    .f32(-2.0)
                    .bool(true)
                    .bytes(&(-7i16).to_le_bytes());
            })
            .unwrap();
            put(n, &b);
        }
        let n = ulog::logging(&mut b, 3, 42, "boom").unwrap();
        put(n, &b);
        let n = ulog::dropout(&mut b, 17).unwrap();
        put(n, &b);
        let n = ulog::parameter(&mut b, "A", ulog::ParamValue::Float(2.5)).unwrap();
        put(n, &b);
        v
    }

    #[test]
    fn reads_what_the_vehicle_writes() {
        let log = parse(&sample()).unwrap();
        assert_eq!(log.start_us, 5);
        let t = log.topic("t").unwrap();
        assert_eq!(t.series("xy[0]"), vec![(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]);
        assert_eq!(t.series("xy[1]")[2], (2.0, -2.0));
        assert_eq!(t.series("k")[0].1, -7.0);
        assert_eq!(t.series("ok")[0].1, 1.0);
        assert!(t.series("nope").is_empty());
        assert_eq!(log.messages, vec![(42, 3, "boom".to_string())]);
        assert_eq!(log.dropouts, vec![17]);
        assert_eq!(log.params["A"], 2.5, "the change in flight wins");
        assert_eq!(log.info["sys_name"], "quadpilot");
    }

    #[test]
    fn cut_short_reads_to_the_last_whole_message_and_garbage_is_refused() {
        let full = sample();
        let log = parse(&full[..full.len() - 4]).unwrap();
        assert_eq!(log.topic("t").unwrap().len(), 3);
        assert!(parse(b"not a log at all")
            .unwrap_err()
            .contains("not a ULog"));
    }
}
