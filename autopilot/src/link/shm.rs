//! The SITL lockstep stream through shared memory: two single-producer, single-consumer
//! byte rings in one mapped file, one each way. Over loopback TCP each lockstep step cost
//! four to six syscalls, and two thirds to three quarters of both processes' CPU time was
//! the kernel's;
//! here a step is a few cache-line transfers. The bytes are the same MAVLink frames as over
//! TCP, so the readers and writers above do not change.
//!
//! A reader spins for a while, then sleeps on a shared futex that its writer wakes: a
//! timed nap lasts a whole timer tick (1 ms) on a kernel without high-resolution timers,
//! and a woken core can take as long, so the side that waits for an answer it knows is
//! due (sim-bridge) spins past that.
//!
//! The side that creates the file ([`ShmLink::create`], sim-bridge) reads ring 1 and writes
//! ring 0; the side that opens it ([`ShmLink::open`], the autopilot) reads ring 0 and writes
//! ring 1. Either side marks its ring closed when its link drops, and a reader also sees the
//! peer's process gone, so a crash on one side is an end of stream on the other.

use memmap2::MmapRaw;
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rustix::thread::futex;

/// Bytes per ring: a step's frames are under 300 bytes, so this is room for a burst.
const RING: usize = 1 << 16;
/// One ring's counters, each on a cache line of its own (the two sides write them).
const HEADER: usize = 192;
const FILE_LEN: usize = 64 + 2 * (HEADER + RING);
const MAGIC: u64 = 0x5150_4c4f_434b_0002; // "QPLOCK" v2: the reader's futex word
/// How often a waiting side checks that its peer still runs.
const PEER_CHECK: Duration = Duration::from_millis(20);
/// The least a reader's spin shrinks to while its waits keep ending asleep.
pub const MIN_SPIN: Duration = Duration::from_micros(20);
/// A writer's pause while its ring is full (the reader is a whole ring behind: rare).
const NAP: Duration = Duration::from_micros(20);

struct Region {
    map: MmapRaw,
}

// SAFETY: the mapping is only touched through atomics and through byte copies that the
// ring protocol keeps to the region the calling side owns.
unsafe impl Send for Region {}
unsafe impl Sync for Region {}

impl Region {
    fn u64_at(&self, off: usize) -> &AtomicU64 {
        debug_assert!(off.is_multiple_of(8) && off + 8 <= FILE_LEN);
        // SAFETY: in bounds and aligned (the mapping is page-aligned); AtomicU64 has the
        // layout of u64, and every access to these words is atomic.
        unsafe { &*(self.map.as_mut_ptr().add(off) as *const AtomicU64) }
    }

    fn u32_at(&self, off: usize) -> &AtomicU32 {
        debug_assert!(off.is_multiple_of(4) && off + 4 <= FILE_LEN);
        // SAFETY: as for u64_at.
        unsafe { &*(self.map.as_mut_ptr().add(off) as *const AtomicU32) }
    }

    fn ring_base(ring: usize) -> usize {
        64 + ring * (HEADER + RING)
    }
    fn head(&self, ring: usize) -> &AtomicU64 {
        self.u64_at(Self::ring_base(ring))
    }
    fn tail(&self, ring: usize) -> &AtomicU64 {
        self.u64_at(Self::ring_base(ring) + 64)
    }
    fn closed(&self, ring: usize) -> &AtomicU32 {
        self.u32_at(Self::ring_base(ring) + 128)
    }
    /// 1 while the ring's reader sleeps on it (a futex word): the writer then wakes it.
    fn sleeping(&self, ring: usize) -> &AtomicU32 {
        self.u32_at(Self::ring_base(ring) + 132)
    }
    fn data(&self, ring: usize) -> *mut u8 {
        // SAFETY: in bounds of the mapping.
        unsafe { self.map.as_mut_ptr().add(Self::ring_base(ring) + HEADER) }
    }
    /// The pid of side `ring`'s writer (0: the creator, 1: the opener).
    fn pid(&self, side: usize) -> &AtomicU32 {
        self.u32_at(16 + 4 * side)
    }
}

/// Whether process `pid` still runs (a zombie does not).
fn process_alive(pid: u32) -> bool {
    if pid == 0 {
        return true;
    }
    // SAFETY: signal 0 only checks that the process exists.
    if unsafe { libc::kill(pid as libc::pid_t, 0) } != 0 {
        return io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .is_none_or(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => false,
    }
}

/// One side of the link: clone it into a reader and writers.
#[derive(Clone)]
pub struct ShmLink {
    region: Arc<Region>,
    /// 0 for the creator, 1 for the opener.
    side: usize,
}

impl ShmLink {
    /// Creates (or replaces) the file at `path` and maps it: sim-bridge's side.
    pub fn create(path: &Path) -> io::Result<ShmLink> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)?;
        file.set_len(FILE_LEN as u64)?;
        let link = Self::map(&file, 0)?;
        link.region
            .pid(0)
            .store(std::process::id(), Ordering::Release);
        link.region.u64_at(0).store(MAGIC, Ordering::Release);
        Ok(link)
    }

    /// Maps the file another process created: the autopilot's side.
    pub fn open(path: &Path) -> io::Result<ShmLink> {
        let file = OpenOptions::new().read(true).write(true).open(path)?;
        let len = file.metadata()?.len();
        if len != FILE_LEN as u64 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{} is {len} bytes, not a lockstep file ({FILE_LEN})",
                    path.display()
                ),
            ));
        }
        let link = Self::map(&file, 1)?;
        if link.region.u64_at(0).load(Ordering::Acquire) != MAGIC {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{} is not a lockstep file (no magic)", path.display()),
            ));
        }
        link.region
            .pid(1)
            .store(std::process::id(), Ordering::Release);
        Ok(link)
    }

    fn map(file: &File, side: usize) -> io::Result<ShmLink> {
        Ok(ShmLink {
            region: Arc::new(Region {
                map: MmapRaw::map_raw(file)?,
            }),
            side,
        })
    }

    /// Whether the other side has opened the file.
    pub fn peer_attached(&self) -> bool {
        self.region.pid(1 - self.side).load(Ordering::Acquire) != 0
    }

    /// Waits up to `timeout` for the other side to open the file.
    pub fn wait_for_peer(&self, timeout: Duration) -> bool {
        let start = Instant::now();
        while !self.peer_attached() {
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }

    /// This side's reader: polls for `spin`, then sleeps until the writer wakes it;
    /// `timeout` (none: for ever) ends a read with `TimedOut`, as a socket read timeout
    /// does.
    pub fn reader(&self, spin: Duration, timeout: Option<Duration>) -> ShmReader {
        ShmReader {
            link: self.clone(),
            spin,
            spin_now: spin,
            adaptive: false,
            timeout,
            peer_check: PEER_CHECK,
        }
    }

    /// This side's writer. Writers of one side must not write at once (wrap it in a lock).
    pub fn writer(&self) -> ShmWriter {
        ShmWriter { link: self.clone() }
    }

    fn rx_ring(&self) -> usize {
        1 - self.side
    }
    fn tx_ring(&self) -> usize {
        self.side
    }

    fn peer_gone(&self) -> bool {
        let peer = self.region.pid(1 - self.side).load(Ordering::Acquire);
        peer != 0 && !process_alive(peer)
    }

    /// Marks this side's ring closed: the peer's reads then end once it is drained.
    pub fn close(&self) {
        self.region
            .closed(self.tx_ring())
            .store(1, Ordering::Release);
        wake_reader(&self.region, self.tx_ring());
    }
}

/// Wakes `ring`'s reader if it sleeps. The fence pairs with the reader's: either it sees
/// what was published before it sleeps, or we see it sleeping.
fn wake_reader(r: &Region, ring: usize) {
    std::sync::atomic::fence(Ordering::SeqCst);
    // A load first: the usual case (the reader spinning) then writes nothing it shares.
    let word = r.sleeping(ring);
    if word.load(Ordering::SeqCst) != 0 && word.swap(0, Ordering::SeqCst) != 0 {
        // The word lives in a mapping both processes share: not a private futex.
        let _ = futex::wake(word, futex::Flags::empty(), 1);
    }
}

/// Sleeps on `ring` until its writer wakes it or `limit` passes, unless data or the end
/// came in meanwhile.
fn sleep_on(r: &Region, ring: usize, tail: u64, limit: Duration) {
    let word = r.sleeping(ring);
    word.store(1, Ordering::SeqCst);
    std::sync::atomic::fence(Ordering::SeqCst);
    if r.head(ring).load(Ordering::Acquire) == tail && r.closed(ring).load(Ordering::Acquire) == 0 {
        let ts = futex::Timespec {
            tv_sec: limit.as_secs() as _,
            tv_nsec: limit.subsec_nanos() as _,
        };
        // Returns at once if the writer cleared the word first; EINTR and timeouts just
        // send the caller round its loop again.
        let _ = futex::wait(word, futex::Flags::empty(), 1, Some(&ts));
    }
    word.store(0, Ordering::Relaxed);
}

pub struct ShmReader {
    link: ShmLink,
    spin: Duration,
    /// The spin of the next wait: halved after each wait that ended asleep, if adaptive.
    spin_now: Duration,
    adaptive: bool,
    timeout: Option<Duration>,
    /// How often a sleeping read wakes on its own to check the peer.
    peer_check: Duration,
}

impl ShmReader {
    /// While its waits keep ending asleep (a simulator pacing itself at real time, where
    /// spinning only burns a core) the spin shrinks, down to [`MIN_SPIN`]; the first wait
    /// that ends within the spin restores it. For the side whose peer may pace itself
    /// (the autopilot): a side waiting for an answer that is due must keep its spin, or
    /// both sides could end up asleep step after step.
    pub fn adaptive(mut self) -> Self {
        self.adaptive = true;
        self
    }

    /// A read that slept halves the next spin; one that waited and got its data within
    /// the spin restores it; one that found data at once changes nothing.
    fn after_wait(&mut self, waited_at_all: bool, slept: bool) {
        if !self.adaptive {
            return;
        }
        if slept {
            self.spin_now = (self.spin_now / 2).max(MIN_SPIN.min(self.spin));
        } else if waited_at_all {
            self.spin_now = self.spin;
        }
    }
}

impl Read for ShmReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        let r = &self.link.region;
        let ring = self.link.rx_ring();
        let start = Instant::now();
        let mut next_check = self.peer_check;
        let (mut waited_at_all, mut slept) = (false, false);
        loop {
            let head = r.head(ring).load(Ordering::Acquire);
            let tail = r.tail(ring).load(Ordering::Relaxed);
            if head != tail {
                let avail = (head - tail) as usize;
                let at = (tail % RING as u64) as usize;
                let n = avail.min(buf.len()).min(RING - at);
                // SAFETY: bytes [at, at + n) of the ring were published by the writer's
                // Release store of head, and it does not reuse them before our tail moves.
                unsafe { std::ptr::copy_nonoverlapping(r.data(ring).add(at), buf.as_mut_ptr(), n) };
                r.tail(ring).store(tail + n as u64, Ordering::Release);
                self.after_wait(waited_at_all, slept);
                return Ok(n);
            }
            // The writer publishes its last bytes before it closes (or dies): a close seen
            // after an empty look must look once more, or those bytes are lost.
            let drained = || r.head(ring).load(Ordering::Acquire) == tail;
            if r.closed(ring).load(Ordering::Acquire) != 0 {
                if drained() {
                    return Ok(0);
                }
                continue;
            }
            waited_at_all = true;
            let waited = start.elapsed();
            if self.timeout.is_some_and(|t| waited >= t) {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "lockstep read timed out",
                ));
            }
            if waited >= next_check {
                next_check = waited + self.peer_check;
                if self.link.peer_gone() && drained() {
                    return Ok(0);
                }
            }
            if waited < self.spin_now {
                std::hint::spin_loop();
            } else {
                slept = true;
                let until_check = next_check.saturating_sub(waited);
                let limit = self
                    .timeout
                    .map_or(until_check, |t| until_check.min(t.saturating_sub(waited)));
                sleep_on(r, ring, tail, limit.max(Duration::from_micros(1)));
            }
        }
    }
}

pub struct ShmWriter {
    link: ShmLink,
}

impl Write for ShmWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        let r = &self.link.region;
        let ring = self.link.tx_ring();
        let start = Instant::now();
        let mut next_check = PEER_CHECK;
        loop {
            let head = r.head(ring).load(Ordering::Relaxed);
            let tail = r.tail(ring).load(Ordering::Acquire);
            let free = RING - (head - tail) as usize;
            if free > 0 {
                let at = (head % RING as u64) as usize;
                let n = free.min(buf.len()).min(RING - at);
                // SAFETY: bytes [at, at + n) are free: the reader's tail has passed them.
                unsafe { std::ptr::copy_nonoverlapping(buf.as_ptr(), r.data(ring).add(at), n) };
                r.head(ring).store(head + n as u64, Ordering::Release);
                wake_reader(r, ring);
                return Ok(n);
            }
            // Full: the reader is behind. Wait for it, unless it has gone.
            let waited = start.elapsed();
            if waited >= next_check {
                next_check = waited + PEER_CHECK;
                if self.link.peer_gone() || r.closed(1 - ring).load(Ordering::Acquire) != 0 {
                    return Err(io::Error::new(
                        io::ErrorKind::BrokenPipe,
                        "lockstep peer gone",
                    ));
                }
            }
            std::thread::sleep(NAP);
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(name: &str) -> (ShmLink, ShmLink, std::path::PathBuf) {
        let path = std::env::temp_dir().join(format!("shm-test-{}-{name}", std::process::id()));
        let a = ShmLink::create(&path).unwrap();
        let b = ShmLink::open(&path).unwrap();
        (a, b, path)
    }

    #[test]
    fn bytes_cross_both_ways_in_order_through_many_wraps() {
        let (a, b, path) = pair("wraps");
        assert!(a.peer_attached() && b.peer_attached());
        let echo = std::thread::spawn(move || {
            let mut r = b.reader(Duration::from_micros(100), None);
            let mut w = b.writer();
            let mut buf = [0u8; 1000];
            loop {
                let n = r.read(&mut buf).unwrap();
                if n == 0 {
                    b.close();
                    return;
                }
                w.write_all(&buf[..n]).unwrap();
            }
        });
        let mut w = a.writer();
        let mut r = a.reader(Duration::from_micros(100), Some(Duration::from_secs(5)));
        // 3 MB in 1237-byte frames: the 64 kB ring wraps about fifty times each way.
        let mut sent = Vec::new();
        let mut got = Vec::new();
        for i in 0..2500u32 {
            let frame: Vec<u8> = (0..1237u32).map(|k| (i * 31 + k) as u8).collect();
            w.write_all(&frame).unwrap();
            sent.extend_from_slice(&frame);
            let mut back = vec![0u8; frame.len()];
            r.read_exact(&mut back).unwrap();
            got.extend_from_slice(&back);
        }
        assert_eq!(got, sent);
        a.close();
        echo.join().unwrap();
        assert_eq!(
            r.read(&mut [0u8; 8]).unwrap(),
            0,
            "the peer closed: end of stream"
        );
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn a_read_times_out_like_a_socket_and_a_full_ring_waits_for_the_reader() {
        let (a, b, path) = pair("timeout");
        let mut r = a.reader(Duration::from_micros(50), Some(Duration::from_millis(30)));
        let t0 = Instant::now();
        let e = r.read(&mut [0u8; 4]).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
        assert!(t0.elapsed() >= Duration::from_millis(30));
        // More than a ring's worth, with the reader starting late: the writer waits.
        let big = vec![7u8; RING * 2 + 5];
        let writer = std::thread::spawn(move || {
            b.writer().write_all(&big).unwrap();
            b.close();
        });
        std::thread::sleep(Duration::from_millis(50));
        let mut all = Vec::new();
        let mut r = a.reader(Duration::from_micros(50), Some(Duration::from_secs(5)));
        r.read_to_end(&mut all).unwrap();
        writer.join().unwrap();
        assert_eq!(all.len(), RING * 2 + 5);
        assert!(all.iter().all(|&x| x == 7));
        std::fs::remove_file(path).unwrap();
    }

    /// Starts a read that sleeps at once and checks its peer only every minute, and
    /// waits until it sleeps: only the writer's wake can end it soon.
    fn sleeping_read(link: &ShmLink) -> std::thread::JoinHandle<usize> {
        let mut r = link.reader(Duration::ZERO, None);
        r.peer_check = Duration::from_secs(60);
        let word = link.region.sleeping(link.rx_ring()) as *const AtomicU32 as usize;
        let read = std::thread::spawn(move || {
            let mut buf = [0u8; 8];
            r.read(&mut buf).unwrap()
        });
        let t0 = Instant::now();
        // SAFETY: the word lives in the mapping, which `link` keeps alive.
        let word = unsafe { &*(word as *const AtomicU32) };
        while word.load(Ordering::SeqCst) == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the read never slept"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        read
    }

    #[test]
    fn a_sleeping_reader_is_woken_by_the_write_and_by_the_close() {
        let (a, b, path) = pair("wake");
        let read = sleeping_read(&a);
        let t0 = Instant::now();
        b.writer().write_all(b"hi").unwrap();
        assert_eq!(read.join().unwrap(), 2);
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "woken by the write, not by the minute's peer check: {:?}",
            t0.elapsed()
        );
        let read = sleeping_read(&a);
        let t0 = Instant::now();
        b.close();
        assert_eq!(read.join().unwrap(), 0, "closed: end of stream");
        assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn the_spin_shrinks_while_waits_end_asleep_and_comes_back_when_one_does_not() {
        let (a, b, path) = pair("adaptive");
        let spin = Duration::from_micros(400);
        let mut r = a.reader(spin, Some(Duration::from_secs(5))).adaptive();
        // A peer that writes 3 ms apart, as a simulator pacing itself does: every wait
        // outlasts the spin and ends asleep.
        const WRITES: usize = 30;
        let paced = std::thread::spawn(move || {
            let mut w = b.writer();
            for _ in 0..WRITES {
                std::thread::sleep(Duration::from_millis(3));
                w.write_all(b"x").unwrap();
            }
        });
        // Five halvings take 400 µs to the floor. A loaded machine can preempt the reader
        // (two writes in one read) or the writer, so only the end is asserted; the rule
        // itself is checked step by step below.
        let (mut spins, mut got) = (vec![r.spin_now], 0);
        while got < WRITES {
            got += r.read(&mut [0u8; 4]).unwrap();
            spins.push(r.spin_now);
        }
        paced.join().unwrap();
        assert_eq!(*spins.last().unwrap(), MIN_SPIN, "{spins:?}");
        // Data already there changes nothing; a wait that ends within the spin restores it.
        r.after_wait(false, false);
        assert_eq!(r.spin_now, MIN_SPIN);
        r.after_wait(true, false);
        assert_eq!(r.spin_now, spin);
        r.after_wait(true, true);
        assert_eq!(r.spin_now, spin / 2);
        // Not adaptive (sim-bridge's side): the spin stays.
        let mut fixed = a.reader(spin, None);
        fixed.after_wait(true, true);
        assert_eq!(fixed.spin_now, spin);
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn a_file_that_is_not_a_lockstep_file_is_refused_by_name() {
        let path = std::env::temp_dir().join(format!("shm-test-{}-bad", std::process::id()));
        std::fs::write(&path, b"not a ring").unwrap();
        let e = ShmLink::open(&path).err().unwrap();
        assert!(e.to_string().contains("not a lockstep file"), "{e}");
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn a_dead_peer_is_an_end_of_stream() {
        assert!(process_alive(std::process::id()));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        assert!(!process_alive(pid), "a reaped child is gone");
        let (a, b, path) = pair("dead");
        // The opener's pid replaced by one that has exited: the creator's read ends.
        b.region.pid(1).store(pid, Ordering::Release);
        let mut r = a.reader(Duration::from_micros(50), Some(Duration::from_secs(5)));
        assert_eq!(r.read(&mut [0u8; 4]).unwrap(), 0);
        std::fs::remove_file(path).unwrap();
    }
}
