//! The writer thread: drains the ring to files in the log folder, one file per logging
//! session (per arming, or per boot with SDLOG_MODE 1), deleting the oldest logs to keep
//! the folder under SDLOG_MAX_MB. A write that fails (a full or broken disk) ends that
//! file with a warning; the thread goes on draining so the control loop never waits.

use super::ring::Consumer;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// What the logger asks of the writer, at an exact ring position.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriterCmd {
    /// Bytes from `at` go to a new file.
    Open { at: u64 },
    /// Bytes before `at` end the current file.
    Close { at: u64 },
}

impl WriterCmd {
    fn at(&self) -> u64 {
        match *self {
            WriterCmd::Open { at } | WriterCmd::Close { at } => at,
        }
    }
}

/// What the writer shares with the rest of the vehicle (log download, the logger).
#[derive(Debug, Default)]
pub struct WriterShared {
    /// The file being written, which log erase must leave alone.
    pub current: Mutex<Option<PathBuf>>,
    /// Bytes written to files since start.
    pub bytes_written: AtomicU64,
    /// Writes that failed since start.
    pub write_errors: AtomicU64,
    /// Old logs deleted to keep the folder under its size limit.
    pub files_deleted: AtomicU64,
    /// The folder's size limit, bytes (SDLOG_MAX_MB; the logger updates it).
    pub max_bytes: AtomicU64,
}

impl WriterShared {
    pub fn new(max_bytes: u64) -> Self {
        WriterShared {
            max_bytes: AtomicU64::new(max_bytes),
            ..Default::default()
        }
    }
}

/// How often the folder's size is checked while writing, bytes.
const SIZE_CHECK_BYTES: u64 = 1 << 20;
/// How long the thread sleeps when the ring is empty.
const IDLE: Duration = Duration::from_millis(2);

/// The ULog files in `dir`, oldest first (names sort by time), with sizes in bytes.
pub fn list_logs(dir: &Path) -> Vec<(PathBuf, u64)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<(PathBuf, u64)> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "ulg"))
        .filter_map(|e| Some((e.path(), e.metadata().ok()?.len())))
        .collect();
    v.sort();
    v
}

/// Deletes the oldest logs, never `keep`, until the folder holds at most `max_bytes`;
/// returns how many were deleted.
pub fn enforce_limit(dir: &Path, max_bytes: u64, keep: Option<&Path>) -> u64 {
    let logs = list_logs(dir);
    let mut total: u64 = logs.iter().map(|(_, n)| n).sum();
    let mut deleted = 0;
    for (path, len) in logs {
        if total <= max_bytes {
            break;
        }
        if Some(path.as_path()) == keep {
            continue;
        }
        if std::fs::remove_file(&path).is_ok() {
            total -= len;
            deleted += 1;
        }
    }
    deleted
}

pub use link_protocol::time::utc;

/// A new file name in `dir` from the wall clock, PX4 style but flat: `2026-12-15_05-40-16.ulg`
/// (`_1`, `_2` … when a name is taken).
pub fn new_log_path(dir: &Path, now: SystemTime) -> PathBuf {
    let secs = now.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (y, mo, d, h, mi, s) = utc(secs);
    let stem = format!("{y:04}-{mo:02}-{d:02}_{h:02}-{mi:02}-{s:02}");
    let mut path = dir.join(format!("{stem}.ulg"));
    let mut n = 1;
    while path.exists() {
        path = dir.join(format!("{stem}_{n}.ulg"));
        n += 1;
    }
    path
}

struct Open {
    path: PathBuf,
    out: BufWriter<File>,
    bytes: u64,
    next_check: u64,
}

pub struct Writer {
    dir: PathBuf,
    shared: Arc<WriterShared>,
    warn: Box<dyn Fn(&str) + Send>,
    file: Option<Open>,
    /// The current session's bytes are being dropped (write failed, size limit).
    discarding: bool,
}

impl Writer {
    pub fn new(dir: PathBuf, shared: Arc<WriterShared>, warn: Box<dyn Fn(&str) + Send>) -> Self {
        Writer {
            dir,
            shared,
            warn,
            file: None,
            discarding: false,
        }
    }

    fn max_bytes(&self) -> u64 {
        self.shared.max_bytes.load(Ordering::Relaxed)
    }

    fn open(&mut self) {
        self.close();
        self.discarding = false;
        if let Err(e) = std::fs::create_dir_all(&self.dir) {
            self.fail(&format!(
                "log: cannot create {}: {e}; not logging",
                self.dir.display()
            ));
            return;
        }
        let deleted = enforce_limit(&self.dir, self.max_bytes(), None);
        self.shared
            .files_deleted
            .fetch_add(deleted, Ordering::Relaxed);
        let path = new_log_path(&self.dir, SystemTime::now());
        match File::create(&path) {
            Ok(f) => {
                crate::say!("autopilot: logging to {}", path.display());
                *self.shared.current.lock().expect("log state") = Some(path.clone());
                self.file = Some(Open {
                    path,
                    out: BufWriter::with_capacity(1 << 16, f),
                    bytes: 0,
                    next_check: SIZE_CHECK_BYTES,
                });
            }
            Err(e) => self.fail(&format!(
                "log: cannot create {}: {e}; not logging",
                path.display()
            )),
        }
    }

    fn close(&mut self) {
        if let Some(mut f) = self.file.take() {
            let r = f.out.flush().and_then(|_| f.out.get_ref().sync_all());
            if let Err(e) = r {
                self.shared.write_errors.fetch_add(1, Ordering::Relaxed);
                (self.warn)(&format!("log: cannot finish {}: {e}", f.path.display()));
            }
        }
        *self.shared.current.lock().expect("log state") = None;
    }

    fn fail(&mut self, text: &str) {
        self.shared.write_errors.fetch_add(1, Ordering::Relaxed);
        self.discarding = true;
        (self.warn)(text);
    }

    fn write(&mut self, bytes: &[u8]) {
        if self.discarding {
            return;
        }
        let Some(f) = &mut self.file else { return };
        if let Err(e) = f.out.write_all(bytes) {
            let text = format!(
                "log: write to {} failed: {e}; log stopped",
                f.path.display()
            );
            // Keep what reached the disk; the rest of this session is dropped.
            let _ = f.out.flush();
            self.file = None;
            *self.shared.current.lock().expect("log state") = None;
            self.fail(&text);
            return;
        }
        f.bytes += bytes.len() as u64;
        self.shared
            .bytes_written
            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
        if f.bytes >= f.next_check {
            f.next_check = f.bytes + SIZE_CHECK_BYTES;
            let _ = f.out.flush();
            let path = f.path.clone();
            let max_bytes = self.max_bytes();
            let deleted = enforce_limit(&self.dir, max_bytes, Some(&path));
            self.shared
                .files_deleted
                .fetch_add(deleted, Ordering::Relaxed);
            let total: u64 = list_logs(&self.dir).iter().map(|(_, n)| n).sum();
            if total > max_bytes {
                let text = format!(
                    "log: {} reached the SDLOG_MAX_MB limit ({} MB); log stopped",
                    path.display(),
                    max_bytes >> 20
                );
                self.close();
                self.fail(&text);
            }
        }
    }

    /// Drains `ring` until the logger is gone and the ring is empty.
    pub fn run(mut self, mut ring: Consumer, cmds: Receiver<WriterCmd>) {
        let mut buf = vec![0u8; 1 << 16];
        let mut pending: Option<WriterCmd> = None;
        let mut logger_gone = false;
        loop {
            if pending.is_none() && !logger_gone {
                match cmds.try_recv() {
                    Ok(c) => pending = Some(c),
                    Err(TryRecvError::Empty) => {}
                    Err(TryRecvError::Disconnected) => logger_gone = true,
                }
            }
            let until = pending.map_or(u64::MAX, |c| c.at());
            let n = ring.pop(&mut buf, until);
            if n > 0 {
                self.write(&buf[..n]);
                continue;
            }
            if let Some(c) = pending.filter(|c| ring.position() >= c.at()) {
                match c {
                    WriterCmd::Open { .. } => self.open(),
                    WriterCmd::Close { .. } => self.close(),
                }
                pending = None;
                continue;
            }
            if logger_gone && pending.is_none() && ring.available() == 0 {
                break;
            }
            // Idle: what is written so far reaches the file (a download sees it).
            if let Some(f) = &mut self.file {
                let _ = f.out.flush();
            }
            std::thread::sleep(IDLE);
        }
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("quadpilot-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn utc_calendar() {
        assert_eq!(utc(0), (1970, 1, 1, 0, 0, 0));
        // 2026-12-15 05:40:16 UTC.
        assert_eq!(utc(1_797_313_216), (2026, 12, 15, 5, 40, 16));
        // 2024-02-29 23:59:59 UTC, a leap day.
        assert_eq!(utc(1_709_251_199), (2024, 2, 29, 23, 59, 59));
    }

    #[test]
    fn names_do_not_collide() {
        let d = tmp("names");
        let t = UNIX_EPOCH + Duration::from_secs(1_797_313_216);
        let a = new_log_path(&d, t);
        assert_eq!(a.file_name().unwrap(), "2026-12-15_05-40-16.ulg");
        std::fs::write(&a, b"x").unwrap();
        let b = new_log_path(&d, t);
        assert_eq!(b.file_name().unwrap(), "2026-12-15_05-40-16_1.ulg");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_oldest_logs_go_first_and_the_current_one_stays() {
        let d = tmp("limit");
        for (name, len) in [
            ("2026-01-01_00-00-00.ulg", 400),
            ("2026-01-02_00-00-00.ulg", 300),
            ("2026-01-03_00-00-00.ulg", 200),
        ] {
            std::fs::write(d.join(name), vec![0u8; len]).unwrap();
        }
        std::fs::write(d.join("notes.txt"), vec![0u8; 5000]).unwrap();
        let keep = d.join("2026-01-01_00-00-00.ulg");
        assert_eq!(enforce_limit(&d, 600, Some(&keep)), 1);
        let left: Vec<_> = list_logs(&d).into_iter().map(|(p, _)| p).collect();
        assert_eq!(left, vec![keep.clone(), d.join("2026-01-03_00-00-00.ulg")]);
        assert!(d.join("notes.txt").exists(), "only .ulg files are logs");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn sessions_become_files_split_at_the_exact_byte() {
        let d = tmp("sessions");
        let (mut p, c) = super::super::ring::ring(64);
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let shared = Arc::new(WriterShared::new(1 << 30));
        let w = Writer::new(d.clone(), shared.clone(), Box::new(|_| {}));
        let t = std::thread::spawn(move || w.run(c, rx));
        let mut push = |b: &[u8]| {
            while !p.push(b) {
                std::thread::yield_now()
            }
        };
        push(b"dropped: no file open ");
        tx.send(WriterCmd::Open { at: 22 }).unwrap();
        push(b"first session");
        tx.send(WriterCmd::Close { at: 35 }).unwrap();
        push(b" between ");
        // The second file must get a different name within the same second.
        tx.send(WriterCmd::Open { at: 44 }).unwrap();
        push(b"second");
        drop(tx);
        t.join().unwrap();
        let logs = list_logs(&d);
        assert_eq!(logs.len(), 2);
        assert_eq!(std::fs::read(&logs[0].0).unwrap(), b"first session");
        assert_eq!(std::fs::read(&logs[1].0).unwrap(), b"second");
        assert_eq!(shared.bytes_written.load(Ordering::Relaxed), 19);
        assert!(shared.current.lock().unwrap().is_none());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_failing_disk_warns_once_and_keeps_draining() {
        let d = tmp("fail");
        // A folder that cannot be created: its parent is a file.
        let blocked = d.join("file").join("logs");
        std::fs::write(d.join("file"), b"").unwrap();
        let (mut p, c) = super::super::ring::ring(32);
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let shared = Arc::new(WriterShared::new(1 << 30));
        let warnings = Arc::new(Mutex::new(Vec::<String>::new()));
        let sink = warnings.clone();
        let w = Writer::new(
            blocked,
            shared.clone(),
            Box::new(move |t| sink.lock().unwrap().push(t.into())),
        );
        let t = std::thread::spawn(move || w.run(c, rx));
        tx.send(WriterCmd::Open { at: 0 }).unwrap();
        // Far more than the ring holds: the writer must keep consuming.
        for _ in 0..1000 {
            while !p.push(b"0123456789") {
                std::thread::yield_now();
            }
        }
        drop(tx);
        t.join().unwrap();
        let w = warnings.lock().unwrap();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("cannot create"), "{}", w[0]);
        assert_eq!(shared.write_errors.load(Ordering::Relaxed), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
