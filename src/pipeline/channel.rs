//! Channel policies between stages (docs/design.md §1): replay is lossless (a bounded channel blocks
//! the producer: back-pressure); a live source keeps only the newest frames (drop-oldest).

use crossbeam_channel::{Receiver, SendError, Sender, TrySendError};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A sender that, when the queue is full, discards the oldest queued item to make room, and
/// counts what it discarded. It keeps a receiver handle only to pop the oldest item.
#[derive(Clone)]
pub struct DropOldestSender<T> {
    tx: Sender<T>,
    rx: Receiver<T>,
    dropped: Arc<AtomicU64>,
}

impl<T> DropOldestSender<T> {
    /// Wraps a bounded channel's two ends.
    pub fn new(tx: Sender<T>, rx: Receiver<T>) -> Self {
        Self {
            tx,
            rx,
            dropped: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Sends without blocking; returns `Err` only when every receiver is gone.
    pub fn send(&self, mut item: T) -> Result<(), SendError<T>> {
        loop {
            match self.tx.try_send(item) {
                Ok(()) => return Ok(()),
                Err(TrySendError::Disconnected(v)) => return Err(SendError(v)),
                Err(TrySendError::Full(v)) => {
                    item = v;
                    if self.rx.try_recv().is_ok() {
                        self.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }

    /// Items discarded so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// A shared handle to the drop counter (readable after the sender is gone).
    pub fn drop_counter(&self) -> Arc<AtomicU64> {
        self.dropped.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_newest_and_counts_drops() {
        let (tx, rx) = crossbeam_channel::bounded(3);
        let s = DropOldestSender::new(tx, rx.clone());
        for i in 0..10 {
            s.send(i).unwrap();
        }
        assert_eq!(s.dropped(), 7);
        let got: Vec<i32> = rx.try_iter().collect();
        assert_eq!(got, vec![7, 8, 9]);
    }
}
