//! The log protocol's client side (LOG_REQUEST_LIST/LOG_ENTRY, LOG_REQUEST_DATA/LOG_DATA,
//! LOG_ERASE, LOG_REQUEST_END) as pure state machines in the shape of [`Service`], shared
//! by `gcs log …` and the TUI. A download keeps a map of the 90-byte chunks it has; when
//! the data stops it asks for the first missing run again, so it finishes over a link that
//! drops datagrams and never asks twice for what arrived.

use crate::services::{Incoming, Service, ServiceError, Target};
use mavlink::dialects::common::*;

/// Bytes per LOG_DATA.
pub const CHUNK: usize = 90;
/// Silence after which a list or download asks again, µs.
pub const LOG_GAP_WAIT_US: u64 = 300_000;
/// Requests in a row that bring nothing before a service gives up.
pub const LOG_RETRIES: u32 = 10;
/// Chunks asked for per gap request: a big gap is filled a piece at a time.
pub const LOG_GAP_BATCH: u32 = 512;
/// Gap requests sent per round (the vehicle queues up to 64).
pub const LOG_GAP_RUNS: usize = 32;

/// One log on the vehicle, as LOG_ENTRY gives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogEntry {
    pub id: u16,
    pub size: u32,
    /// UTC seconds since 1970 (0: the vehicle does not know).
    pub time_utc: u32,
}

fn list_request(target: Target, start: u16, end: u16) -> MavMessage {
    MavMessage::LOG_REQUEST_LIST(LOG_REQUEST_LIST_DATA {
        start,
        end,
        target_system: target.system,
        target_component: target.component,
    })
}

/// The vehicle's logs, by id.
pub struct LogList {
    target: Target,
    entries: Vec<LogEntry>,
    count: Option<u16>,
    last_rx_us: u64,
    requests: u32,
}

impl LogList {
    pub fn new(target: Target) -> Self {
        LogList {
            target,
            entries: Vec::new(),
            count: None,
            last_rx_us: 0,
            requests: 0,
        }
    }

    fn missing(&self) -> Option<(u16, u16)> {
        let n = self.count?;
        let have = |id: u16| self.entries.iter().any(|e| e.id == id);
        let first = (1..=n).find(|&id| !have(id))?;
        let last = (1..=n).rev().find(|&id| !have(id))?;
        Some((first, last))
    }

    fn done(&mut self) -> Vec<LogEntry> {
        let mut v = std::mem::take(&mut self.entries);
        v.sort_by_key(|e| e.id);
        v
    }
}

impl Service for LogList {
    type Output = Result<Vec<LogEntry>, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.requests = 1;
        self.last_rx_us = now_us;
        out.push(list_request(self.target, 0, u16::MAX));
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        let MavMessage::LOG_ENTRY(e) = msg else {
            return None;
        };
        if !self.target.sent(header) {
            return None;
        }
        self.last_rx_us = now_us;
        self.requests = 0;
        self.count = Some(e.num_logs);
        if e.num_logs == 0 {
            return Some(Ok(Vec::new()));
        }
        if e.id >= 1 && !self.entries.iter().any(|x| x.id == e.id) {
            self.entries.push(LogEntry {
                id: e.id,
                size: e.size,
                time_utc: e.time_utc,
            });
        }
        self.missing().is_none().then(|| Ok(self.done()))
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us.saturating_sub(self.last_rx_us) < LOG_GAP_WAIT_US {
            return None;
        }
        if self.requests >= LOG_RETRIES {
            return ServiceError::timed_out("log list", self.requests, &mut None);
        }
        self.requests += 1;
        self.last_rx_us = now_us;
        let (start, end) = self.missing().unwrap_or((0, u16::MAX));
        out.push(list_request(self.target, start, end));
        None
    }
}

/// A finished download.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Downloaded {
    pub id: u16,
    pub bytes: Vec<u8>,
    /// Gap requests sent after the first request.
    pub gap_requests: u32,
}

/// One log's bytes.
pub struct LogDownload {
    target: Target,
    entry: LogEntry,
    bytes: Vec<u8>,
    have: Vec<bool>,
    received: usize,
    last_rx_us: u64,
    idle_requests: u32,
    pub gap_requests: u32,
}

impl LogDownload {
    pub fn new(target: Target, entry: LogEntry) -> Self {
        let chunks = (entry.size as usize).div_ceil(CHUNK);
        LogDownload {
            target,
            entry,
            bytes: vec![0; entry.size as usize],
            have: vec![false; chunks],
            received: 0,
            last_rx_us: 0,
            idle_requests: 0,
            gap_requests: 0,
        }
    }

    /// Bytes received so far, and of how many.
    pub fn progress(&self) -> (usize, usize) {
        let full = self.have.iter().filter(|h| **h).count() * CHUNK;
        (full.min(self.bytes.len()), self.bytes.len())
    }

    fn request(&self, ofs: u32, count: u32) -> MavMessage {
        MavMessage::LOG_REQUEST_DATA(LOG_REQUEST_DATA_DATA {
            ofs,
            count,
            id: self.entry.id,
            target_system: self.target.system,
            target_component: self.target.component,
        })
    }

    fn end(&self) -> MavMessage {
        MavMessage::LOG_REQUEST_END(LOG_REQUEST_END_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
        })
    }

    fn finish(&mut self, out: &mut Vec<MavMessage>) -> Option<<Self as Service>::Output> {
        out.push(self.end());
        Some(Ok(Downloaded {
            id: self.entry.id,
            bytes: std::mem::take(&mut self.bytes),
            gap_requests: self.gap_requests,
        }))
    }

    /// The first runs of missing chunks, each at most LOG_GAP_BATCH long: (offset, bytes).
    fn gaps(&self, max_runs: usize) -> Vec<(u32, u32)> {
        let mut runs = Vec::new();
        let mut i = 0;
        while i < self.have.len() && runs.len() < max_runs {
            if self.have[i] {
                i += 1;
                continue;
            }
            let run = self.have[i..]
                .iter()
                .take(LOG_GAP_BATCH as usize)
                .take_while(|h| !**h)
                .count();
            let ofs = i * CHUNK;
            let len = (run * CHUNK).min(self.bytes.len() - ofs);
            runs.push((ofs as u32, len as u32));
            i += run;
        }
        runs
    }
}

impl Service for LogDownload {
    type Output = Result<Downloaded, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.last_rx_us = now_us;
        self.idle_requests = 1;
        out.push(self.request(0, self.entry.size));
    }

    fn handle(&mut self, rx: Incoming<'_>, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        let MavMessage::LOG_DATA(d) = msg else {
            return None;
        };
        if !self.target.sent(header) || d.id != self.entry.id {
            return None;
        }
        self.last_rx_us = now_us;
        if self.have.is_empty() {
            return self.finish(out);
        }
        let ofs = d.ofs as usize;
        let n = d.count as usize;
        // Only whole chunks at chunk boundaries count: the map is per chunk.
        if ofs.is_multiple_of(CHUNK) && n > 0 && ofs + n <= self.bytes.len() {
            let i = ofs / CHUNK;
            let expect = CHUNK.min(self.bytes.len() - ofs);
            if n == expect && !self.have[i] {
                self.bytes[ofs..ofs + n].copy_from_slice(&d.data[..n]);
                self.have[i] = true;
                self.received += 1;
                self.idle_requests = 0;
            }
        }
        if self.received == self.have.len() {
            return self.finish(out);
        }
        None
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us.saturating_sub(self.last_rx_us) < LOG_GAP_WAIT_US {
            return None;
        }
        if self.idle_requests >= LOG_RETRIES {
            out.push(self.end());
            return ServiceError::timed_out(
                format!("log {} download", self.entry.id),
                self.idle_requests,
                &mut None,
            );
        }
        let gaps = self.gaps(LOG_GAP_RUNS);
        if gaps.is_empty() {
            return self.finish(out);
        }
        self.idle_requests += 1;
        self.gap_requests += gaps.len() as u32;
        self.last_rx_us = now_us;
        for (ofs, len) in gaps {
            out.push(self.request(ofs, len));
        }
        None
    }
}

/// LOG_ERASE, which the protocol does not acknowledge: `gcs log erase` lists afterwards.
pub fn erase(target: Target) -> MavMessage {
    MavMessage::LOG_ERASE(LOG_ERASE_DATA {
        target_system: target.system,
        target_component: target.component,
    })
}

/// `log_ID_YYYY-MM-DD-HH-MM-SS.ulg`: where `gcs log download` and the TUI save a log.
pub fn default_file_name(entry: &LogEntry) -> String {
    let start = utc_text(entry.time_utc).replace([' ', ':'], "-");
    format!("log_{}_{start}.ulg", entry.id)
}

/// `2026-12-15 05:40:16` for a LOG_ENTRY time (UTC), `-` when unknown.
pub fn utc_text(secs: u32) -> String {
    if secs == 0 {
        return "-".into();
    }
    let (y, mo, d, h, mi, s) = link_protocol::time::utc(u64::from(secs));
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:02}")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use autopilot::link::log_transfer::{log_data, LogInfo, LogServer, LogStore};
    use link_protocol::client::testing::*;

    /// The vehicle's server over logs in memory.
    pub(crate) struct Mem(pub(crate) Vec<Vec<u8>>);
    impl LogStore for Mem {
        fn list(&mut self) -> Vec<LogInfo> {
            self.0
                .iter()
                .map(|l| LogInfo {
                    size: l.len() as u32,
                    time_utc: 1_797_313_216,
                })
                .collect()
        }
        fn read(&mut self, index: usize, ofs: u32, buf: &mut [u8]) -> std::io::Result<usize> {
            let l = &self.0[index];
            let from = (ofs as usize).min(l.len());
            let n = buf.len().min(l.len() - from);
            buf[..n].copy_from_slice(&l[from..from + n]);
            Ok(n)
        }
        fn erase_all(&mut self) -> usize {
            let n = self.0.len();
            self.0.clear();
            n
        }
    }

    /// Runs `svc` against a LogServer over a link that drops every message `drop(i)` says.
    fn run<S: Service>(
        svc: &mut S,
        store: &mut Mem,
        drop: impl Fn(usize) -> bool,
    ) -> (S::Output, usize) {
        let mut server = LogServer::new();
        let mut to_vehicle = Vec::new();
        let mut from_vehicle = Vec::new();
        let mut t = 0u64;
        let mut n = 0usize;
        svc.start(t, &mut to_vehicle);
        for _ in 0..100_000 {
            for m in to_vehicle.drain(..) {
                n += 1;
                if !drop(n) {
                    server.handle(&m, store, &mut from_vehicle);
                }
            }
            server.poll(store, 20, &mut from_vehicle);
            for m in std::mem::take(&mut from_vehicle) {
                n += 1;
                if drop(n) {
                    continue;
                }
                if let (_, Some(r)) = feed_out(svc, m, t, &mut to_vehicle) {
                    return (r, n);
                }
            }
            t += 5_000;
            if let Some(r) = svc.poll(t, &mut to_vehicle) {
                return (r, n);
            }
        }
        panic!("never finished");
    }

    fn feed_out<S: Service>(
        s: &mut S,
        msg: MavMessage,
        t: u64,
        out: &mut Vec<MavMessage>,
    ) -> ((), Option<S::Output>) {
        (
            (),
            s.handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &msg,
                    now_us: t,
                },
                out,
            ),
        )
    }

    fn log(n: usize) -> Vec<u8> {
        (0..n).map(|i| (i * 31 % 251) as u8).collect()
    }

    #[test]
    fn list_then_download_byte_identical() {
        let mut store = Mem(vec![log(10), log(12_345)]);
        let (list, _) = run(&mut LogList::new(VEHICLE), &mut store, |_| false);
        let list = list.unwrap();
        assert_eq!(
            list.iter().map(|e| (e.id, e.size)).collect::<Vec<_>>(),
            vec![(1, 10), (2, 12_345)]
        );
        let mut dl = LogDownload::new(VEHICLE, list[1]);
        let (r, _) = run(&mut dl, &mut store, |_| false);
        let r = r.unwrap();
        assert_eq!(r.bytes, log(12_345));
        assert_eq!(r.gap_requests, 0, "nothing lost, nothing asked again");
    }

    #[test]
    fn a_download_finishes_through_20_percent_loss() {
        let mut store = Mem(vec![log(50_000)]);
        // Every fifth message either way is lost.
        let lossy = |i: usize| i.is_multiple_of(5);
        let (list, _) = run(&mut LogList::new(VEHICLE), &mut store, lossy);
        let entry = list.unwrap()[0];
        let mut dl = LogDownload::new(VEHICLE, entry);
        let (r, _) = run(&mut dl, &mut store, lossy);
        let r = r.unwrap();
        assert_eq!(r.bytes, log(50_000));
        assert!(r.gap_requests > 0);
    }

    #[test]
    fn an_empty_log_list_and_a_silent_vehicle() {
        let (r, _) = run(&mut LogList::new(VEHICLE), &mut Mem(vec![]), |_| false);
        assert_eq!(r.unwrap(), vec![]);
        let entry = LogEntry {
            id: 1,
            size: 1000,
            time_utc: 0,
        };
        let (r, _) = run(
            &mut LogDownload::new(VEHICLE, entry),
            &mut Mem(vec![log(1000)]),
            |_| true,
        );
        match r {
            Err(ServiceError::Timeout { attempts, .. }) => assert_eq!(attempts, LOG_RETRIES),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn chunks_not_on_the_grid_or_from_another_log_are_ignored() {
        let entry = LogEntry {
            id: 3,
            size: 100,
            time_utc: 0,
        };
        let mut dl = LogDownload::new(VEHICLE, entry);
        let mut out = Vec::new();
        dl.start(0, &mut out);
        assert!(dl
            .handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &log_data(4, 0, &[1; 90]),
                    now_us: 1
                },
                &mut out
            )
            .is_none());
        assert!(dl
            .handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &log_data(3, 45, &[1; 55]),
                    now_us: 1
                },
                &mut out
            )
            .is_none());
        assert_eq!(dl.progress(), (0, 100));
        assert!(dl
            .handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &log_data(3, 90, &[2; 10]),
                    now_us: 1
                },
                &mut out
            )
            .is_none());
        let done = dl.handle(
            Incoming {
                header: &from_vehicle(),
                msg: &log_data(3, 0, &[3; 90]),
                now_us: 1,
            },
            &mut out,
        );
        let bytes = done.unwrap().unwrap().bytes;
        assert_eq!(&bytes[..90], &[3; 90]);
        assert_eq!(&bytes[90..], &[2; 10]);
        assert!(matches!(out.last(), Some(MavMessage::LOG_REQUEST_END(_))));
    }

    #[test]
    fn utc_text_formats_or_dashes() {
        assert_eq!(utc_text(1_797_313_216), "2026-12-15 05:40:16");
        assert_eq!(utc_text(0), "-");
    }
}
