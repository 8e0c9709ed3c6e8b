//! A preallocated single-producer single-consumer byte ring. The control thread pushes
//! whole messages (all or nothing, never blocking, never allocating); the writer thread
//! drains bytes to the file. Positions are total bytes since the start (`u64`), so the
//! writer can act at an exact byte (open a file here, close it there).

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

struct Shared {
    buf: Box<[UnsafeCell<u8>]>,
    /// Bytes ever pushed (written by the producer only).
    head: AtomicU64,
    /// Bytes ever consumed (written by the consumer only).
    tail: AtomicU64,
}

// SAFETY: the producer only writes bytes in [head, tail + capacity) and the consumer only
// reads bytes in [tail, head); each publishes its index with Release after touching the
// bytes and reads the other's with Acquire, so no byte is accessed by both at once.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

impl Shared {
    fn cap(&self) -> usize {
        self.buf.len()
    }
    fn ptr(&self, pos: u64) -> *mut u8 {
        let i = (pos % self.cap() as u64) as usize;
        UnsafeCell::raw_get(&self.buf[i] as *const UnsafeCell<u8>)
    }
}

pub struct Producer {
    shared: Arc<Shared>,
}

pub struct Consumer {
    shared: Arc<Shared>,
}

/// A ring of `capacity` bytes (allocated here, once).
pub fn ring(capacity: usize) -> (Producer, Consumer) {
    assert!(capacity > 0, "a ring needs room");
    let buf: Box<[UnsafeCell<u8>]> = (0..capacity).map(|_| UnsafeCell::new(0)).collect();
    let shared = Arc::new(Shared {
        buf,
        head: AtomicU64::new(0),
        tail: AtomicU64::new(0),
    });
    (
        Producer {
            shared: shared.clone(),
        },
        Consumer { shared },
    )
}

impl Producer {
    pub fn capacity(&self) -> usize {
        self.shared.cap()
    }

    /// Bytes that can be pushed now.
    pub fn free(&self) -> usize {
        let head = self.shared.head.load(Ordering::Relaxed);
        let tail = self.shared.tail.load(Ordering::Acquire);
        self.shared.cap() - (head - tail) as usize
    }

    /// Bytes pushed so far: the position the next push starts at.
    pub fn position(&self) -> u64 {
        self.shared.head.load(Ordering::Relaxed)
    }

    /// Copies `bytes` in whole, or nothing if they do not fit; never waits.
    pub fn push(&mut self, bytes: &[u8]) -> bool {
        if bytes.len() > self.free() {
            return false;
        }
        let head = self.shared.head.load(Ordering::Relaxed);
        let cap = self.shared.cap() as u64;
        let start = (head % cap) as usize;
        let first = bytes.len().min(self.shared.cap() - start);
        // SAFETY: [head, head + len) is free space (checked above), which only the
        // producer touches until `head` is published; the two spans lie inside `buf`.
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), self.shared.ptr(head), first);
            if first < bytes.len() {
                std::ptr::copy_nonoverlapping(
                    bytes.as_ptr().add(first),
                    self.shared.ptr(head + first as u64),
                    bytes.len() - first,
                );
            }
        }
        self.shared
            .head
            .store(head + bytes.len() as u64, Ordering::Release);
        true
    }
}

impl Consumer {
    /// Bytes consumed so far.
    pub fn position(&self) -> u64 {
        self.shared.tail.load(Ordering::Relaxed)
    }

    /// Bytes waiting.
    pub fn available(&self) -> usize {
        (self.shared.head.load(Ordering::Acquire) - self.position()) as usize
    }

    /// Moves up to `out.len()` waiting bytes into `out`, stopping at position `until`;
    /// returns how many.
    pub fn pop(&mut self, out: &mut [u8], until: u64) -> usize {
        let tail = self.position();
        let head = self
            .shared
            .head
            .load(Ordering::Acquire)
            .min(until.max(tail));
        let n = ((head - tail) as usize).min(out.len());
        let cap = self.shared.cap() as u64;
        let start = (tail % cap) as usize;
        let first = n.min(self.shared.cap() - start);
        // SAFETY: [tail, tail + n) was published by the producer (n ≤ head − tail), and the
        // producer does not write there until `tail` moves past it below.
        unsafe {
            std::ptr::copy_nonoverlapping(self.shared.ptr(tail), out.as_mut_ptr(), first);
            if first < n {
                std::ptr::copy_nonoverlapping(
                    self.shared.ptr(tail + first as u64),
                    out.as_mut_ptr().add(first),
                    n - first,
                );
            }
        }
        self.shared.tail.store(tail + n as u64, Ordering::Release);
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_is_all_or_nothing_and_wraps() {
        let (mut p, mut c) = ring(8);
        assert!(p.push(b"abcde"));
        assert!(!p.push(b"wxyz"), "4 bytes do not fit in the 3 left");
        assert_eq!(p.free(), 3);
        let mut out = [0u8; 8];
        assert_eq!(c.pop(&mut out[..3], u64::MAX), 3);
        assert_eq!(&out[..3], b"abc");
        assert!(p.push(b"fghij"), "wraps around the end");
        assert_eq!(c.available(), 7);
        assert_eq!(c.pop(&mut out, u64::MAX), 7);
        assert_eq!(&out[..7], b"defghij");
        assert_eq!((p.position(), c.position()), (10, 10));
    }

    #[test]
    fn pop_stops_at_a_position() {
        let (mut p, mut c) = ring(16);
        p.push(b"0123456789");
        let mut out = [0u8; 16];
        assert_eq!(c.pop(&mut out, 4), 4);
        assert_eq!(c.pop(&mut out, 4), 0, "nothing before position 4 is left");
        assert_eq!(c.pop(&mut out, 100), 6);
    }

    #[test]
    fn threads_see_every_byte_in_order() {
        let (mut p, mut c) = ring(1000);
        let total: u64 = 2_000_000;
        let reader = std::thread::spawn(move || {
            let mut next = 0u64;
            let mut buf = [0u8; 333];
            while next < total {
                let n = c.pop(&mut buf, u64::MAX);
                for &b in &buf[..n] {
                    assert_eq!(b, (next % 251) as u8);
                    next += 1;
                }
                if n == 0 {
                    std::thread::yield_now();
                }
            }
            next
        });
        let mut sent = 0u64;
        let mut chunk = [0u8; 97];
        while sent < total {
            let n = (total - sent).min(chunk.len() as u64) as usize;
            for (i, b) in chunk[..n].iter_mut().enumerate() {
                *b = ((sent + i as u64) % 251) as u8;
            }
            if p.push(&chunk[..n]) {
                sent += n as u64;
            } else {
                std::thread::yield_now();
            }
        }
        assert_eq!(reader.join().unwrap(), total);
    }
}
