//! A plain (not real-time) thread that runs one polling step over and over until it is
//! dropped: for sources whose reads block or take long (a GPS on a serial port, the flow
//! sensor's SPI bursts with their waits), so they stay off the control thread and hand
//! samples over through a [`Mailbox`](super::mailbox::Mailbox).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

pub struct Poller {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Poller {
    /// Runs `step` until the poller is dropped; `step` should return within ~100 ms
    /// (a read timeout or a sleep), which bounds how long dropping waits.
    pub fn spawn(name: &str, mut step: impl FnMut() + Send + 'static) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                while !flag.load(Ordering::Acquire) {
                    step();
                }
            })?;
        Ok(Poller {
            stop,
            handle: Some(handle),
        })
    }
}

impl Drop for Poller {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::mailbox::Mailbox;

    #[test]
    fn polls_until_dropped_and_hands_samples_over() {
        let out: Mailbox<u32> = Mailbox::new();
        let tx = out.clone();
        let mut n = 0;
        let p = Poller::spawn("test poller", move || {
            n += 1;
            tx.put(n);
            std::thread::sleep(std::time::Duration::from_millis(1));
        })
        .unwrap();
        let mut got = None;
        for _ in 0..2000 {
            got = got.or(out.take());
            if got.is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert!(got.unwrap() >= 1);
        drop(p);
        // Stopped: nothing new arrives after the join.
        let _ = out.take();
        std::thread::sleep(std::time::Duration::from_millis(5));
        assert_eq!(out.take(), None);
    }
}
