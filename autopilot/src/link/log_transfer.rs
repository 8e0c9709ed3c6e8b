//! MAVLink's log protocol (LOG_REQUEST_LIST → LOG_ENTRY, LOG_REQUEST_DATA → LOG_DATA,
//! LOG_ERASE, LOG_REQUEST_END) over the ULog files in the log folder, as QGroundControl's
//! log download and MAVProxy's `log list` / `log download` speak it. [`LogServer`] is the
//! pure state machine; it runs on its own thread ([`attach`]) so file reads never touch
//! the control tick, which only forwards the requests. Log ids are 1…N, oldest first, as
//! ArduPilot numbers them. Transfers are stateless about delivery: a client that lost
//! LOG_DATA asks again for the missing range, which is how MAVProxy and `gcs log
//! download` resume over a lossy link.

use super::port::MavlinkPort;
use super::services::LogRequest;
use super::udp::Outgoing;
use crate::log::{text_channel, LogConfig, LogSetup, WriterShared};
use mavlink::dialects::common::*;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::Duration;

/// Bytes per LOG_DATA.
pub const CHUNK: usize = 90;
/// LOG_REQUEST_DATA count meaning "to the end".
pub const TO_END: u32 = u32::MAX;

/// One log as LOG_ENTRY describes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogInfo {
    pub size: u32,
    /// UTC seconds since 1970 when the log started (0: not known).
    pub time_utc: u32,
}

/// Where the logs are; ids are list positions + 1.
pub trait LogStore {
    /// The logs now, oldest first.
    fn list(&mut self) -> Vec<LogInfo>;
    /// Up to `buf.len()` bytes of log `index` (0-based) from `ofs`.
    fn read(&mut self, index: usize, ofs: u32, buf: &mut [u8]) -> std::io::Result<usize>;
    /// Deletes every log but the one being written; how many went.
    fn erase_all(&mut self) -> usize;
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Transfer {
    id: u16,
    ofs: u32,
    /// One past the last byte asked for; `None`: to the end of the file.
    end: Option<u32>,
}

/// Ranged requests queued at most (a client that lost many pieces asks for several at
/// once); beyond this a request is dropped and the client asks again.
pub const MAX_QUEUED: usize = 64;

#[derive(Debug, Default)]
pub struct LogServer {
    entries: Vec<LogInfo>,
    listed: bool,
    /// The request being served first, then the ranges asked for after it.
    transfers: std::collections::VecDeque<Transfer>,
}

fn ours(target_system: u8) -> bool {
    super::identity::for_us(target_system)
}

impl LogServer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether LOG_DATA is going out (the glue polls faster then).
    pub fn busy(&self) -> bool {
        !self.transfers.is_empty()
    }

    fn entry(&self, id: u16) -> LogInfo {
        self.entries[id as usize - 1]
    }

    /// One request; answers go to `out`.
    pub fn handle(
        &mut self,
        msg: &MavMessage,
        store: &mut impl LogStore,
        out: &mut Vec<MavMessage>,
    ) {
        match msg {
            MavMessage::LOG_REQUEST_LIST(r) if ours(r.target_system) => {
                self.entries = store.list();
                self.listed = true;
                self.transfers.clear();
                let n = self.entries.len().min(u16::MAX as usize) as u16;
                if n == 0 {
                    // PX4 and ArduPilot both answer an empty folder with one empty entry.
                    out.push(MavMessage::LOG_ENTRY(LOG_ENTRY_DATA {
                        id: 0,
                        num_logs: 0,
                        last_log_num: 0,
                        size: 0,
                        time_utc: 0,
                    }));
                    return;
                }
                let first = r.start.max(1);
                let last = r.end.min(n);
                for id in first..=last {
                    let e = self.entry(id);
                    out.push(MavMessage::LOG_ENTRY(LOG_ENTRY_DATA {
                        id,
                        num_logs: n,
                        last_log_num: n,
                        size: e.size,
                        time_utc: e.time_utc,
                    }));
                }
            }
            MavMessage::LOG_REQUEST_DATA(r) if ours(r.target_system) => {
                if !self.listed {
                    self.entries = store.list();
                    self.listed = true;
                }
                if r.id == 0 || r.id as usize > self.entries.len() {
                    // No such log: an empty LOG_DATA ends the client's wait at once.
                    out.push(log_data(r.id, r.ofs, &[]));
                    return;
                }
                let end = (r.count != TO_END).then(|| r.ofs.saturating_add(r.count));
                let t = Transfer {
                    id: r.id,
                    ofs: r.ofs,
                    end,
                };
                // "To the end" starts a download afresh; a range fills a gap after the rest.
                if end.is_none() {
                    self.transfers.clear();
                }
                if self.transfers.len() < MAX_QUEUED && !self.transfers.contains(&t) {
                    self.transfers.push_back(t);
                }
            }
            MavMessage::LOG_ERASE(r) if ours(r.target_system) => {
                store.erase_all();
                self.entries = store.list();
                self.transfers.clear();
            }
            MavMessage::LOG_REQUEST_END(r) if ours(r.target_system) => {
                self.transfers.clear();
            }
            _ => {}
        }
    }

    /// Up to `budget` LOG_DATA of the transfer in progress; returns how many went out.
    pub fn poll(
        &mut self,
        store: &mut impl LogStore,
        budget: usize,
        out: &mut Vec<MavMessage>,
    ) -> usize {
        let mut sent = 0;
        while sent < budget {
            let Some(t) = self.transfers.front_mut() else {
                break;
            };
            let want = match t.end {
                Some(end) => (end.saturating_sub(t.ofs) as usize).min(CHUNK),
                None => CHUNK,
            };
            if want == 0 {
                self.transfers.pop_front();
                continue;
            }
            let mut buf = [0u8; CHUNK];
            // A log deleted under the transfer ends it as if it ended here.
            let n: usize = store
                .read(t.id as usize - 1, t.ofs, &mut buf[..want])
                .unwrap_or_default();
            out.push(log_data(t.id, t.ofs, &buf[..n]));
            sent += 1;
            t.ofs += n as u32;
            // A short chunk, or the empty one after a file of whole chunks, is the end.
            if n < CHUNK {
                self.transfers.pop_front();
            }
        }
        sent
    }
}

pub fn log_data(id: u16, ofs: u32, bytes: &[u8]) -> MavMessage {
    let mut data = [0u8; CHUNK];
    data[..bytes.len()].copy_from_slice(bytes);
    MavMessage::LOG_DATA(LOG_DATA_DATA {
        ofs,
        id,
        count: bytes.len() as u8,
        data,
    })
}

/// Days since 1970-01-01 of a civil date (Howard Hinnant's days-from-civil).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The start time in a log's name (`2026-12-15_05-40-16.ulg`), UTC seconds.
pub fn time_from_name(path: &Path) -> Option<u32> {
    let stem = path.file_stem()?.to_str()?;
    let n: Vec<i64> = stem
        .get(..19)?
        .split(['-', '_'])
        .map(|p| p.parse().ok())
        .collect::<Option<_>>()?;
    let [y, mo, d, h, mi, s] = n[..] else {
        return None;
    };
    let secs = days_from_civil(y, mo, d) * 86_400 + h * 3600 + mi * 60 + s;
    u32::try_from(secs).ok()
}

/// The log folder as a [`LogStore`].
pub struct DirStore {
    dir: PathBuf,
    shared: Arc<WriterShared>,
    paths: Vec<PathBuf>,
    open: Option<(usize, File)>,
}

impl DirStore {
    pub fn new(dir: PathBuf, shared: Arc<WriterShared>) -> Self {
        DirStore {
            dir,
            shared,
            paths: Vec::new(),
            open: None,
        }
    }
}

impl LogStore for DirStore {
    fn list(&mut self) -> Vec<LogInfo> {
        let logs = crate::log::writer::list_logs(&self.dir);
        self.open = None;
        self.paths = logs.iter().map(|(p, _)| p.clone()).collect();
        logs.iter()
            .map(|(p, len)| LogInfo {
                size: (*len).min(u64::from(u32::MAX)) as u32,
                time_utc: time_from_name(p).unwrap_or(0),
            })
            .collect()
    }

    fn read(&mut self, index: usize, ofs: u32, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.open.as_ref().map(|(i, _)| *i) != Some(index) {
            let path = self.paths.get(index).ok_or(std::io::ErrorKind::NotFound)?;
            self.open = Some((index, File::open(path)?));
        }
        let (_, f) = self.open.as_mut().expect("opened above");
        f.seek(SeekFrom::Start(u64::from(ofs)))?;
        let mut got = 0;
        while got < buf.len() {
            match f.read(&mut buf[got..])? {
                0 => break,
                n => got += n,
            }
        }
        Ok(got)
    }

    fn erase_all(&mut self) -> usize {
        self.open = None;
        let current = self.shared.current.lock().expect("log state").clone();
        crate::log::writer::list_logs(&self.dir)
            .into_iter()
            .filter(|(p, _)| Some(p) != current.as_ref())
            .filter(|(p, _)| std::fs::remove_file(p).is_ok())
            .count()
    }
}

/// LOG_DATA per second at most: a Python client (MAVProxy) keeps up with this.
const LOG_DATA_PER_S: usize = 4000;
const POLL: Duration = Duration::from_millis(5);

/// The log server's thread: requests in, LOG_ENTRY/LOG_DATA straight to the link.
fn serve(mut store: DirStore, rx: Receiver<LogRequest>, link: tokio::sync::mpsc::Sender<Outgoing>) {
    let mut server = LogServer::new();
    let mut out = Vec::with_capacity(64);
    let budget = LOG_DATA_PER_S * POLL.as_millis() as usize / 1000;
    loop {
        let wait = if server.busy() {
            POLL
        } else {
            Duration::from_millis(200)
        };
        match rx.recv_timeout(wait) {
            Ok((_, msg)) => server.handle(&msg, &mut store, &mut out),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        while let Ok((_, msg)) = rx.try_recv() {
            server.handle(&msg, &mut store, &mut out);
        }
        // Only what the link's queue can take now, so no message is dropped here.
        let room = link.capacity().saturating_sub(64).min(budget);
        server.poll(&mut store, room, &mut out);
        for m in out.drain(..) {
            let _ = link.try_send(Outgoing::Message(m));
        }
    }
}

/// STATUSTEXT chunks of `text` (MAVLink 2 splits a long text into 50-byte chunks that
/// share an id).
pub fn statustext(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let bytes = text.as_bytes();
    let chunks = bytes.len().div_ceil(50).max(1);
    (0..chunks)
        .map(|i| {
            let part = &bytes[(i * 50).min(bytes.len())..((i + 1) * 50).min(bytes.len())];
            let mut buf = [0u8; 50];
            buf[..part.len()].copy_from_slice(part);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: buf.into(),
                id: if chunks > 1 { id } else { 0 },
                chunk_seq: i as u8,
            })
        })
        .collect()
}

/// Wires logging to the link: STATUSTEXT into the log, the log server thread for
/// download, and disk warnings out as STATUSTEXT. Returns what the flight loop's logger
/// is started with (`FlightLogger::start(setup, core)`).
pub fn attach(port: &mut MavlinkPort, dir: PathBuf, hardware: &'static str) -> LogSetup {
    let (tap, text) = text_channel();
    port.services.log_text = Some(tap);
    let shared = Arc::new(WriterShared::new(u64::MAX));
    let (tx, rx) = std::sync::mpsc::sync_channel::<LogRequest>(32);
    port.services.log_requests = Some(tx);
    let link = port.outbound();
    let store = DirStore::new(dir.clone(), shared.clone());
    let server_link = link.clone();
    std::thread::Builder::new()
        .name("log-server".into())
        .spawn(move || serve(store, rx, server_link))
        .expect("spawn the log server");
    let next_id = std::sync::atomic::AtomicU16::new(0x4000);
    let warn = Box::new(move |text: &str| {
        crate::say!("autopilot: warning: {text}");
        let id = next_id
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            .max(1);
        for m in statustext(MavSeverity::MAV_SEVERITY_WARNING, text, id) {
            let _ = link.try_send(Outgoing::Message(m));
        }
    });
    LogSetup {
        config: LogConfig {
            dir,
            hardware,
            ring_bytes: crate::log::logger::RING_BYTES,
        },
        text,
        shared,
        warn,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Logs in memory; `erase_all` keeps the last (the one "being written").
    struct Mem(Vec<Vec<u8>>);

    impl LogStore for Mem {
        fn list(&mut self) -> Vec<LogInfo> {
            self.0
                .iter()
                .enumerate()
                .map(|(i, l)| LogInfo {
                    size: l.len() as u32,
                    time_utc: 1000 + i as u32,
                })
                .collect()
        }
        fn read(&mut self, index: usize, ofs: u32, buf: &mut [u8]) -> std::io::Result<usize> {
            let l = self.0.get(index).ok_or(std::io::ErrorKind::NotFound)?;
            let from = (ofs as usize).min(l.len());
            let n = buf.len().min(l.len() - from);
            buf[..n].copy_from_slice(&l[from..from + n]);
            Ok(n)
        }
        fn erase_all(&mut self) -> usize {
            let n = self.0.len().saturating_sub(1);
            self.0.drain(..n);
            n
        }
    }

    fn bytes(n: usize) -> Vec<u8> {
        (0..n).map(|i| (i * 7 % 256) as u8).collect()
    }

    fn list(start: u16, end: u16) -> MavMessage {
        MavMessage::LOG_REQUEST_LIST(LOG_REQUEST_LIST_DATA {
            start,
            end,
            target_system: 1,
            target_component: 1,
        })
    }

    fn request(id: u16, ofs: u32, count: u32) -> MavMessage {
        MavMessage::LOG_REQUEST_DATA(LOG_REQUEST_DATA_DATA {
            ofs,
            count,
            id,
            target_system: 1,
            target_component: 1,
        })
    }

    fn chunks(out: &[MavMessage]) -> Vec<(u16, u32, Vec<u8>)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::LOG_DATA(d) => Some((d.id, d.ofs, d.data[..d.count as usize].to_vec())),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn list_answers_one_entry_per_log_or_one_empty_entry() {
        let mut s = LogServer::new();
        let mut out = Vec::new();
        s.handle(&list(0, 0xFFFF), &mut Mem(vec![]), &mut out);
        assert!(matches!(&out[..], [MavMessage::LOG_ENTRY(e)] if e.num_logs == 0 && e.id == 0));
        out.clear();
        let mut store = Mem(vec![bytes(10), bytes(200), bytes(5)]);
        s.handle(&list(0, 0xFFFF), &mut store, &mut out);
        let got: Vec<_> = out
            .iter()
            .map(|m| match m {
                MavMessage::LOG_ENTRY(e) => (e.id, e.num_logs, e.last_log_num, e.size, e.time_utc),
                _ => panic!("{m:?}"),
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (1, 3, 3, 10, 1000),
                (2, 3, 3, 200, 1001),
                (3, 3, 3, 5, 1002)
            ]
        );
        out.clear();
        s.handle(&list(2, 2), &mut store, &mut out);
        assert_eq!(out.len(), 1, "a range lists only its ids");
    }

    #[test]
    fn a_whole_log_comes_in_90_byte_chunks_then_an_empty_one() {
        let log = bytes(270);
        let mut store = Mem(vec![log.clone()]);
        let mut s = LogServer::new();
        let mut out = Vec::new();
        s.handle(&request(1, 0, TO_END), &mut store, &mut out);
        assert!(out.is_empty(), "data goes out in poll");
        assert_eq!(s.poll(&mut store, 2, &mut out), 2, "the budget holds");
        assert_eq!(s.poll(&mut store, 100, &mut out), 2);
        assert!(!s.busy());
        let c = chunks(&out);
        assert_eq!(
            c.iter().map(|(_, o, d)| (*o, d.len())).collect::<Vec<_>>(),
            vec![(0, 90), (90, 90), (180, 90), (270, 0)]
        );
        let joined: Vec<u8> = c.into_iter().flat_map(|(_, _, d)| d).collect();
        assert_eq!(joined, log);
    }

    #[test]
    fn a_resumed_range_is_exact_and_ends_short() {
        let log = bytes(1000);
        let mut store = Mem(vec![bytes(3), log.clone()]);
        let mut s = LogServer::new();
        let mut out = Vec::new();
        // The client lost 450..720 and asks for just that.
        s.handle(&request(2, 450, 270), &mut store, &mut out);
        s.poll(&mut store, 100, &mut out);
        let c = chunks(&out);
        assert_eq!(c.len(), 3, "exactly the range, no end marker");
        assert!(c.iter().all(|(id, _, _)| *id == 2));
        assert_eq!(c[0].2, log[450..540]);
        assert_eq!(c[2].2, log[630..720]);
        // The tail: 910..1000 is one short chunk... of 90, then the end.
        out.clear();
        s.handle(&request(2, 960, TO_END), &mut store, &mut out);
        s.poll(&mut store, 100, &mut out);
        assert_eq!(chunks(&out), vec![(2, 960, log[960..].to_vec())]);
    }

    #[test]
    fn gap_requests_queue_and_a_new_download_clears_them() {
        let log = bytes(2000);
        let mut store = Mem(vec![log.clone()]);
        let mut s = LogServer::new();
        let mut out = Vec::new();
        for ofs in [180, 900, 1800, 900] {
            s.handle(&request(1, ofs, 90), &mut store, &mut out);
        }
        s.poll(&mut store, 100, &mut out);
        let got: Vec<u32> = chunks(&out).iter().map(|c| c.1).collect();
        assert_eq!(got, vec![180, 900, 1800], "each gap once, in order");
        out.clear();
        s.handle(&request(1, 90, 90), &mut store, &mut out);
        s.handle(&request(1, 0, TO_END), &mut store, &mut out);
        s.poll(&mut store, 1, &mut out);
        assert_eq!(chunks(&out)[0].1, 0, "a whole download starts afresh");
    }

    #[test]
    fn bad_ids_and_offsets_past_the_end_answer_empty() {
        let mut store = Mem(vec![bytes(100)]);
        let mut s = LogServer::new();
        let mut out = Vec::new();
        s.handle(&request(7, 0, TO_END), &mut store, &mut out);
        assert_eq!(chunks(&out), vec![(7, 0, vec![])]);
        assert!(!s.busy());
        out.clear();
        s.handle(&request(1, 500, TO_END), &mut store, &mut out);
        s.poll(&mut store, 10, &mut out);
        assert_eq!(chunks(&out), vec![(1, 500, vec![])]);
    }

    #[test]
    fn end_stops_and_erase_keeps_the_current_log() {
        let mut store = Mem(vec![bytes(5000), bytes(10), bytes(20)]);
        let mut s = LogServer::new();
        let mut out = Vec::new();
        s.handle(&request(1, 0, TO_END), &mut store, &mut out);
        s.poll(&mut store, 3, &mut out);
        s.handle(
            &MavMessage::LOG_REQUEST_END(LOG_REQUEST_END_DATA {
                target_system: 1,
                target_component: 1,
            }),
            &mut store,
            &mut out,
        );
        assert_eq!(s.poll(&mut store, 100, &mut out), 0);
        s.handle(
            &MavMessage::LOG_ERASE(LOG_ERASE_DATA {
                target_system: 1,
                target_component: 1,
            }),
            &mut store,
            &mut out,
        );
        assert_eq!(store.0.len(), 1);
        assert_eq!(store.0[0].len(), 20);
        // Another vehicle's request is not ours.
        out.clear();
        let mut other = list(0, 0xFFFF);
        if let MavMessage::LOG_REQUEST_LIST(r) = &mut other {
            r.target_system = 9;
        }
        s.handle(&other, &mut store, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn names_give_the_start_time() {
        let t = time_from_name(Path::new("logs/2026-12-15_05-40-16.ulg"));
        assert_eq!(t, Some(1_797_313_216));
        assert_eq!(
            time_from_name(Path::new("logs/2026-12-15_05-40-16_2.ulg")),
            t
        );
        assert_eq!(time_from_name(Path::new("logs/flight.ulg")), None);
        let (y, m, d, h, mi, s) = crate::log::writer::utc(1_709_251_199);
        assert_eq!(
            days_from_civil(y, m as i64, d as i64) * 86400 + (h * 3600 + mi * 60 + s) as i64,
            1_709_251_199
        );
    }

    #[test]
    fn dir_store_reads_and_erases_files() {
        let d = std::env::temp_dir().join(format!("quadpilot-logstore-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let a = d.join("2026-01-01_00-00-00.ulg");
        let b = d.join("2026-01-02_00-00-00.ulg");
        std::fs::write(&a, bytes(300)).unwrap();
        std::fs::write(&b, bytes(50)).unwrap();
        let shared = Arc::new(WriterShared::new(1 << 30));
        *shared.current.lock().unwrap() = Some(b.clone());
        let mut store = DirStore::new(d.clone(), shared);
        let l = store.list();
        assert_eq!(l.iter().map(|e| e.size).collect::<Vec<_>>(), vec![300, 50]);
        let mut buf = [0u8; 90];
        assert_eq!(store.read(0, 250, &mut buf).unwrap(), 50);
        assert_eq!(&buf[..50], &bytes(300)[250..]);
        assert_eq!(store.erase_all(), 1, "the log being written stays");
        assert!(!a.exists() && b.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
