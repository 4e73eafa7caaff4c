//! The stream of a mission's states to every watching page: one [`Hub`] per station, to which
//! the mission thread publishes and from which each Server-Sent Events connection
//! subscribes. The mission never waits on a watcher: every subscriber has a bounded queue,
//! and one that falls that far behind (or has gone) is dropped, so a slow or vanished client
//! costs the mission nothing. A watcher that joins late is first sent what the current
//! mission has published so far (up to [`HISTORY`] events), so its trail starts at the start.

use std::collections::VecDeque;
use std::io::Write;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Events of the current mission kept for watchers that join late (about 28 minutes of a
/// 10 Hz camera; a longer mission's late joiner sees its last part).
pub const HISTORY: usize = 16_384;

/// Events a subscriber may have queued before it counts as gone.
const QUEUE: usize = 4_096;

/// How often an idle stream sends a comment line, so that a vanished client is noticed and
/// proxies keep the connection open.
const KEEPALIVE: Duration = Duration::from_secs(10);

/// One event: a JSON object with a `type` field, as sent in an SSE `data:` line.
pub type Event = Arc<str>;

#[derive(Default)]
struct Inner {
    closed: bool,
    history: VecDeque<Event>,
    subscribers: Vec<SyncSender<Event>>,
}

/// Where a mission's events go to every subscriber (see the module docs).
#[derive(Clone, Default)]
pub struct Hub {
    inner: Arc<Mutex<Inner>>,
}

impl Hub {
    /// A hub with no subscriber and no history.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A poisoned lock only means a thread panicked while holding it; the queue itself
        // is still consistent (each operation is a push or a retain).
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends `event` to every subscriber and keeps it for late joiners. Subscribers whose
    /// queue is full or whose connection is gone are dropped.
    pub fn publish(&self, event: Event) {
        let mut inner = self.lock();
        if inner.history.len() == HISTORY {
            inner.history.pop_front();
        }
        inner.history.push_back(event.clone());
        inner
            .subscribers
            .retain(|s| match s.try_send(event.clone()) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            });
    }

    /// Forgets the history: a new mission starts its own.
    pub fn clear_history(&self) {
        self.lock().history.clear();
    }

    /// A new subscriber: the history so far, then every event published after it.
    pub fn subscribe(&self) -> Receiver<Event> {
        let (tx, rx) = sync_channel(QUEUE + HISTORY);
        let mut inner = self.lock();
        for e in &inner.history {
            // The queue holds the whole history, so this cannot be full.
            let _ = tx.try_send(e.clone());
        }
        if !inner.closed {
            inner.subscribers.push(tx);
        }
        rx
    }

    /// Ends every stream (the server is shutting down): subscribers see the end of their
    /// events, and later ones get the history only.
    pub fn close(&self) {
        let mut inner = self.lock();
        inner.closed = true;
        inner.subscribers.clear();
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.lock().subscribers.len()
    }
}

/// Writes the SSE stream of `events` to `out` (the raw connection, status line already sent)
/// until the client goes away, `first` (the station's status) before everything else.
/// Returns when a write fails: the client disconnected.
pub fn stream(out: &mut dyn Write, first: &str, events: Receiver<Event>) {
    // SSE: one `data:` line per event (our JSON has no newline), a blank line after it.
    fn send(out: &mut dyn Write, data: &str) -> std::io::Result<()> {
        out.write_all(b"data: ")?;
        out.write_all(data.as_bytes())?;
        out.write_all(b"\n\n")?;
        out.flush()
    }
    if send(out, first).is_err() {
        return;
    }
    loop {
        let r = match events.recv_timeout(KEEPALIVE) {
            Ok(e) => send(out, &e),
            Err(RecvTimeoutError::Timeout) => {
                out.write_all(b": keepalive\n\n").and_then(|()| out.flush())
            }
            // The hub dropped this subscriber (it fell behind, or the server is closing):
            // end the stream; a page's EventSource reconnects and gets the history again.
            Err(RecvTimeoutError::Disconnected) => return,
        };
        if r.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_subscriber_gets_the_history_then_the_rest_and_a_gone_one_is_dropped() {
        let hub = Hub::new();
        hub.publish("a".into());
        let gone = hub.subscribe();
        drop(gone);
        let rx = hub.subscribe();
        hub.publish("b".into());
        assert_eq!(
            hub.subscribers(),
            1,
            "the dropped receiver is removed at the next publish"
        );
        let got: Vec<String> = rx.try_iter().map(|e| e.to_string()).collect();
        assert_eq!(got, ["a", "b"]);
        hub.clear_history();
        let fresh = hub.subscribe();
        assert!(fresh.try_recv().is_err(), "no history after a clear");
    }
}
