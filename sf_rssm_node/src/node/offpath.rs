//! The hand-off from the control thread to a worker thread (the recorder's writer, the Foxglove viewer), which
//! never makes the control loop wait. It holds the messages of a step until the step's command is out (at most
//! [`HOLD_AT_MOST`] while no step completes), so the worker's encoding never shares the cores with that step's
//! inference, then queues them with `try_send`; a full queue counts a drop. Finishing (or dropping) it hands over
//! what it still holds, closes the queue and joins the worker.
use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};

/// The longest messages are held while no step completes (a bridge that sends only parts, `sf-rssm record`).
pub const HOLD_AT_MOST: Duration = Duration::from_millis(50);

pub struct OffPath<E: Send + 'static, R: Send + 'static> {
    sender: Option<SyncSender<E>>,
    /// Messages held until their step is answered, with when the first of them came.
    held: RefCell<(Vec<E>, Option<Instant>)>,
    worker: Option<JoinHandle<R>>,
    dropped: Arc<AtomicU64>,
}

impl<E: Send + 'static, R: Send + 'static> OffPath<E, R> {
    /// Starts the thread `name` running `work` over a queue of `capacity`; drops count into `dropped`.
    pub fn spawn(
        name: &str,
        capacity: usize,
        dropped: Arc<AtomicU64>,
        work: impl FnOnce(Receiver<E>) -> R + Send + 'static,
    ) -> Result<Self> {
        let (sender, receiver) = mpsc::sync_channel(capacity);
        let worker = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || work(receiver))
            .with_context(|| format!("starting the {name} thread"))?;
        Ok(OffPath { sender: Some(sender), held: RefCell::new((Vec::new(), None)), worker: Some(worker), dropped })
    }

    /// Holds one message until `hand_over`; never blocks.
    pub fn push(&self, entry: E) {
        let mut held = self.held.borrow_mut();
        held.0.push(entry);
        held.1.get_or_insert_with(Instant::now);
    }

    /// Queues the held messages when a step was just answered or they have waited [`HOLD_AT_MOST`].
    pub fn hand_over(&self, step_answered: bool) {
        let mut held = self.held.borrow_mut();
        if !step_answered && held.1.is_none_or(|since| since.elapsed() < HOLD_AT_MOST) {
            return;
        }
        held.1 = None;
        let Some(sender) = &self.sender else { return };
        for entry in held.0.drain(..) {
            if sender.try_send(entry).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Hands over what is held (waiting for room: the loop is over), closes the queue and waits for the worker's
    /// result (None: it panicked).
    pub fn finish(mut self) -> Option<R> {
        self.close()
    }

    fn close(&mut self) -> Option<R> {
        if let Some(sender) = self.sender.take() {
            for entry in self.held.get_mut().0.drain(..) {
                if sender.send(entry).is_err() {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        self.worker.take().and_then(|worker| worker.join().ok())
    }
}

impl<E: Send + 'static, R: Send + 'static> Drop for OffPath<E, R> {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_wait_for_their_step_then_a_full_queue_drops_and_finish_drains() {
        let dropped = Arc::new(AtomicU64::new(0));
        let (release, gate) = mpsc::channel::<()>();
        let path = OffPath::spawn("test", 2, dropped.clone(), move |entries: Receiver<u32>| {
            gate.recv().unwrap();
            entries.iter().collect::<Vec<_>>()
        })
        .unwrap();
        for i in 0..3 {
            path.push(i);
        }
        path.hand_over(false);
        assert_eq!(path.held.borrow().0.len(), 3, "held while the step is open");
        path.hand_over(true);
        assert_eq!(dropped.load(Ordering::Relaxed), 1, "a queue of 2 took two of three");
        path.push(9);
        std::thread::sleep(HOLD_AT_MOST);
        path.hand_over(false);
        assert_eq!(dropped.load(Ordering::Relaxed), 2, "held no longer than HOLD_AT_MOST, the queue still full");
        path.push(10);
        release.send(()).unwrap();
        assert_eq!(path.finish(), Some(vec![0, 1, 10]), "finish hands over what it holds and drains");
    }
}
