//! STATUSTEXT both ways: the vehicle splits a long text into 50-byte chunks sharing an `id`
//! (MAVLink 2), the ground station joins them again. A text that fits in one message goes
//! with `id` 0, as PX4 sends it.

use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};

/// Bytes of text one STATUSTEXT carries.
pub const CHUNK_LEN: usize = 50;

/// The sending side: numbers multi-chunk texts.
#[derive(Clone, Debug, Default)]
pub struct StatusTextWriter {
    last_id: u16,
}

impl StatusTextWriter {
    /// `text` as STATUSTEXT messages appended to `out`: one when it fits, else 50-byte chunks
    /// with a shared non-zero id and `chunk_seq` counting from 0. A text of an exact multiple
    /// of 50 bytes ends at a full chunk; the receiver then waits for the next text's id.
    pub fn write(&mut self, severity: MavSeverity, text: &str, out: &mut Vec<MavMessage>) {
        let bytes = text.as_bytes();
        let chunks = bytes.len().div_ceil(CHUNK_LEN).max(1);
        let id = if chunks > 1 {
            self.last_id = self.last_id.wrapping_add(1).max(1);
            self.last_id
        } else {
            0
        };
        for (i, chunk) in bytes.chunks(CHUNK_LEN).enumerate().take(chunks) {
            let mut buf = [0u8; CHUNK_LEN];
            buf[..chunk.len()].copy_from_slice(chunk);
            out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: buf.into(),
                id,
                chunk_seq: i as u8,
            }));
        }
        if bytes.is_empty() {
            out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: [0u8; CHUNK_LEN].into(),
                id: 0,
                chunk_seq: 0,
            }));
        }
    }
}

/// The text of one STATUSTEXT (up to the first NUL).
pub fn chunk_text(st: &STATUSTEXT_DATA) -> String {
    let bytes: &[u8; CHUNK_LEN] = &st.text;
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(CHUNK_LEN);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The receiving side: joins chunks (same `id`; a chunk shorter than 50 bytes ends the
/// text). A new id or `chunk_seq` 0 drops a text whose end was lost.
#[derive(Clone, Debug, Default)]
pub struct StatusTextJoiner {
    id: u16,
    parts: String,
}

impl StatusTextJoiner {
    /// One STATUSTEXT; the whole text once it is complete.
    pub fn push(&mut self, st: &STATUSTEXT_DATA) -> Option<String> {
        let chunk = chunk_text(st);
        let ended = st.text.contains(&0);
        if st.id == 0 {
            return Some(chunk);
        }
        if st.id != self.id || st.chunk_seq == 0 {
            self.id = st.id;
            self.parts.clear();
        }
        self.parts.push_str(&chunk);
        ended.then(|| {
            self.id = 0;
            std::mem::take(&mut self.parts)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(out: &[MavMessage]) -> Vec<&STATUSTEXT_DATA> {
        out.iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(t) => t,
                _ => panic!(),
            })
            .collect()
    }

    #[test]
    fn a_short_text_is_one_message_with_id_0() {
        let mut w = StatusTextWriter::default();
        let mut out = Vec::new();
        w.write(MavSeverity::MAV_SEVERITY_INFO, "Armed", &mut out);
        let t = texts(&out);
        assert_eq!((t.len(), t[0].id, t[0].chunk_seq), (1, 0, 0));
        assert_eq!(
            StatusTextJoiner::default().push(t[0]).as_deref(),
            Some("Armed")
        );
    }

    #[test]
    fn a_long_text_is_chunked_and_joined_back() {
        let long = "Arming denied: estimator not converged, not level (tilt over 10 deg), RC lost";
        assert_eq!(long.len(), 77);
        let mut w = StatusTextWriter::default();
        let mut out = Vec::new();
        w.write(MavSeverity::MAV_SEVERITY_CRITICAL, long, &mut out);
        w.write(MavSeverity::MAV_SEVERITY_CRITICAL, long, &mut out);
        let t = texts(&out);
        assert_eq!(t.len(), 4);
        assert_eq!(
            (t[0].id, t[0].chunk_seq, t[1].id, t[1].chunk_seq),
            (1, 0, 1, 1)
        );
        assert_eq!(t[2].id, 2, "each long text gets its own id");
        let mut j = StatusTextJoiner::default();
        assert_eq!(j.push(t[0]), None);
        assert_eq!(j.push(t[1]).as_deref(), Some(long));
        // A lost first chunk: the tail still arrives, as a text of its own.
        let mut j = StatusTextJoiner::default();
        assert_eq!(j.push(t[3]).as_deref(), Some(&long[50..]));
    }

    #[test]
    fn an_empty_text_still_goes_out() {
        let mut out = Vec::new();
        StatusTextWriter::default().write(MavSeverity::MAV_SEVERITY_INFO, "", &mut out);
        assert_eq!(texts(&out).len(), 1);
    }
}
