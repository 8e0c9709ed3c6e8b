//! A one-slot mailbox from a polling thread to the control thread: the poller `put`s the
//! newest sample, the control thread `take`s it once. The control thread only ever
//! `try_lock`s, so a poller holding the lock never delays a tick (the sample then waits
//! one tick), and nothing allocates after start-up.

use std::sync::{Arc, Mutex};

pub struct Mailbox<T> {
    slot: Arc<Mutex<Option<T>>>,
}

impl<T> Clone for Mailbox<T> {
    fn clone(&self) -> Self {
        Mailbox {
            slot: self.slot.clone(),
        }
    }
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Mailbox {
            slot: Arc::new(Mutex::new(None)),
        }
    }
}

impl<T> Mailbox<T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Replaces any sample not yet taken (the newest wins).
    pub fn put(&self, value: T) {
        // A poisoned lock only means a panicking holder: the slot is still a plain Option.
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        *slot = Some(value);
    }

    /// The sample, once; `None` if there is none or the poller holds the lock right now.
    pub fn take(&self) -> Option<T> {
        match self.slot.try_lock() {
            Ok(mut slot) => slot.take(),
            Err(std::sync::TryLockError::Poisoned(e)) => e.into_inner().take(),
            Err(std::sync::TryLockError::WouldBlock) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_sample_is_taken_once_and_the_newest_wins() {
        let reader = Mailbox::new();
        let writer = reader.clone();
        assert_eq!(reader.take(), None::<u32>);
        writer.put(1);
        writer.put(2);
        assert_eq!(reader.take(), Some(2));
        assert_eq!(reader.take(), None);
        let held = writer.slot.lock().unwrap();
        assert_eq!(reader.take(), None, "a held lock never blocks the reader");
        drop(held);
    }
}
