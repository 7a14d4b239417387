//! Batches handed from one thread to another over a bounded channel, their buffers handed back
//! for reuse. A fresh batch of a few thousand items is a fresh allocation — at simulator sizes
//! fresh pages, whose faults cost a tenth of a generator thread — and a reused batch must come
//! back empty: both ends of that live here (the simulator's truth feeds and message batches, the
//! joint replay's mechanization feed).

use std::sync::mpsc;

/// The producing end.
pub struct BatchSender<T> {
    tx: mpsc::SyncSender<Vec<T>>,
    free: mpsc::Receiver<Vec<T>>,
    capacity: usize,
}

/// The consuming end.
pub struct BatchReceiver<T> {
    rx: mpsc::Receiver<Vec<T>>,
    free: mpsc::Sender<Vec<T>>,
}

/// A channel where `in_flight` batches may wait; new batches are allocated for `capacity` items.
pub fn batch_channel<T>(in_flight: usize, capacity: usize) -> (BatchSender<T>, BatchReceiver<T>) {
    let (tx, rx) = mpsc::sync_channel(in_flight);
    let (free_tx, free) = mpsc::channel();
    (BatchSender { tx, free, capacity }, BatchReceiver { rx, free: free_tx })
}

impl<T> BatchSender<T> {
    /// An empty batch: one handed back, or a new one.
    pub fn empty(&self) -> Vec<T> {
        self.free.try_recv().unwrap_or_else(|_| Vec::with_capacity(self.capacity))
    }

    /// Sends `batch`; false when the receiving end has gone.
    pub fn send(&self, batch: Vec<T>) -> bool {
        self.tx.send(batch).is_ok()
    }
}

impl<T> BatchReceiver<T> {
    /// The next batch; None when the sending end has gone and every batch was received.
    pub fn recv(&self) -> Option<Vec<T>> {
        self.rx.recv().ok()
    }

    /// Hands a batch back for reuse, emptied.
    pub fn recycle(&self, mut batch: Vec<T>) {
        batch.clear();
        // A sender that has finished takes no more.
        let _ = self.free.send(batch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_arrive_in_order_across_threads() {
        let (tx, rx) = batch_channel::<u32>(2, 8);
        let producer = std::thread::spawn(move || {
            for k in 0..50u32 {
                let mut b = tx.empty();
                assert!(b.is_empty(), "a reused batch must come back empty");
                b.extend(k * 10..k * 10 + 5);
                assert!(tx.send(b));
            }
        });
        let mut got = Vec::new();
        while let Some(b) = rx.recv() {
            got.extend_from_slice(&b);
            rx.recycle(b);
        }
        producer.join().unwrap();
        assert_eq!(got, (0..50u32).flat_map(|k| k * 10..k * 10 + 5).collect::<Vec<_>>());
    }

    #[test]
    fn a_recycled_batch_is_the_next_empty_one_and_is_empty() {
        let (tx, rx) = batch_channel::<u32>(1, 8);
        let mut b = tx.empty();
        b.extend([1, 2, 3]);
        let at = b.as_ptr();
        assert!(tx.send(b));
        let b = rx.recv().unwrap();
        rx.recycle(b);
        let again = tx.empty();
        assert_eq!(again.as_ptr(), at, "the buffer handed back is reused");
        assert!(again.is_empty() && again.capacity() >= 8);
    }

    #[test]
    fn a_sender_sees_a_receiver_that_has_gone() {
        let (tx, rx) = batch_channel::<u8>(1, 4);
        drop(rx);
        assert!(!tx.send(vec![1]));
    }
}
