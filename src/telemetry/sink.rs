//! A log sink that never blocks the simulation: a bounded queue in front of a sink that may.
//!
//! rerun's `GrpcSink` applies backpressure: when the viewer is slow, or not there at all, its
//! `send` blocks once 100 messages are queued, and rerun's batcher thread (and then every `log`
//! call) would wait with it; its `Drop` waits until everything was delivered. A simulation must
//! not stall on a viewer, so [`NonBlockingSink`] puts a queue bounded in bytes in front of it:
//! `send` only enqueues, a forwarding thread feeds the inner sink, and when the queue is full
//! the message is dropped and counted. At shutdown the forwarding thread gets a bounded time to
//! drain; a sink still stuck after that is abandoned with its thread (it ends with the process).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use rerun::SizeBytes as _;
use rerun::log::LogMsg;
use rerun::sink::{LogSink, SinkFlushError};

/// What a [`NonBlockingSink`] did, readable while it runs.
#[derive(Debug, Default)]
pub struct SinkCounters {
    /// Messages handed to the inner sink.
    pub delivered: AtomicU64,
    /// Messages dropped because the queue was full.
    pub dropped: AtomicU64,
    /// Bytes in those dropped messages.
    pub dropped_bytes: AtomicU64,
    /// Set once the first message is dropped (for a single warning).
    pub overflowed: AtomicBool,
}

impl SinkCounters {
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

enum Item {
    Message(LogMsg, u64),
    /// Flush the inner sink within the timeout and say whether it succeeded.
    Flush(Duration, std::sync::mpsc::SyncSender<bool>),
}

struct Queue {
    messages: VecDeque<Item>,
    bytes: u64,
    /// The inner sink is busy with a message taken off the queue.
    in_flight: bool,
    closed: bool,
}

struct Shared {
    queue: Mutex<Queue>,
    /// Signalled when a message arrives or the sink closes (to the forwarder), and when the
    /// forwarder finishes a message (to flushes).
    changed: Condvar,
    counters: Arc<SinkCounters>,
    limit_bytes: u64,
}

/// A queue of at most `limit_bytes` of messages in front of `inner`; see the module docs.
pub struct NonBlockingSink {
    shared: Arc<Shared>,
    /// How long `drop` waits for the queue to drain into the inner sink.
    shutdown_grace: Duration,
    forwarder: Option<std::thread::JoinHandle<()>>,
}

impl NonBlockingSink {
    pub fn new(
        inner: Box<dyn LogSink>,
        limit_bytes: u64,
        shutdown_grace: Duration,
        counters: Arc<SinkCounters>,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue {
                messages: VecDeque::new(),
                bytes: 0,
                in_flight: false,
                closed: false,
            }),
            changed: Condvar::new(),
            counters,
            limit_bytes,
        });
        let for_thread = Arc::clone(&shared);
        let forwarder = std::thread::Builder::new()
            .name("huauv-rerun-forward".into())
            .spawn(move || forward(&for_thread, inner))?;
        Ok(NonBlockingSink {
            shared,
            shutdown_grace,
            forwarder: Some(forwarder),
        })
    }

    /// Waits until the queue is empty and the inner sink idle, at most `timeout`.
    fn wait_drained(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout.min(Duration::from_secs(3600));
        let mut q = lock(&self.shared.queue);
        while !q.messages.is_empty() || q.in_flight {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            q = match self.shared.changed.wait_timeout(q, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
        true
    }
}

fn lock(m: &Mutex<Queue>) -> std::sync::MutexGuard<'_, Queue> {
    // The queue holds plain data; a panic elsewhere cannot leave it inconsistent.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The forwarding thread: hands queued messages to `inner` one by one (it may block there).
fn forward(shared: &Shared, inner: Box<dyn LogSink>) {
    loop {
        let item = {
            let mut q = lock(&shared.queue);
            loop {
                if let Some(item) = q.messages.pop_front() {
                    if let Item::Message(_, bytes) = &item {
                        q.bytes -= bytes;
                    }
                    q.in_flight = true;
                    break Some(item);
                }
                if q.closed {
                    break None;
                }
                q = match shared.changed.wait(q) {
                    Ok(guard) => guard,
                    Err(poisoned) => poisoned.into_inner(),
                };
            }
        };
        match item {
            None => break,
            Some(Item::Message(msg, _)) => {
                inner.send(msg);
                shared.counters.delivered.fetch_add(1, Ordering::Relaxed);
            }
            Some(Item::Flush(timeout, done)) => {
                let ok = inner.flush_blocking(timeout).is_ok();
                done.try_send(ok).ok();
            }
        }
        lock(&shared.queue).in_flight = false;
        shared.changed.notify_all();
    }
    // Closing: give the inner sink its own short flush, then drop it here (its drop may
    // block on an unreachable server; then this detached thread just ends with the process).
    inner.flush_blocking(Duration::from_secs(2)).ok();
    drop(inner);
}

impl LogSink for NonBlockingSink {
    fn send(&self, msg: LogMsg) {
        let bytes = msg.total_size_bytes();
        let mut q = lock(&self.shared.queue);
        // A message larger than the whole queue still goes through when the queue is empty,
        // so one big image does not silence the stream for good.
        if q.bytes + bytes > self.shared.limit_bytes && !q.messages.is_empty() {
            let c = &self.shared.counters;
            c.dropped.fetch_add(1, Ordering::Relaxed);
            c.dropped_bytes.fetch_add(bytes, Ordering::Relaxed);
            c.overflowed.store(true, Ordering::Relaxed);
            return;
        }
        q.bytes += bytes;
        q.messages.push_back(Item::Message(msg, bytes));
        drop(q);
        self.shared.changed.notify_all();
    }

    /// Waits, at most `timeout` in all, for the queue to reach the inner sink and for the
    /// inner sink to flush (for a live viewer: until the server has everything).
    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        // rerun asks for `Duration::MAX` when it shuts down; a live viewer gets the grace
        // period at most, so that nothing waits on it for good.
        let timeout = timeout.min(self.shutdown_grace);
        let deadline = Instant::now() + timeout;
        let (done_tx, done_rx) = std::sync::mpsc::sync_channel(1);
        {
            let mut q = lock(&self.shared.queue);
            if q.closed {
                return Err(SinkFlushError::failed("the sink is closed"));
            }
            q.messages.push_back(Item::Flush(timeout, done_tx));
        }
        self.shared.changed.notify_all();
        match done_rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(true) => Ok(()),
            Ok(false) | Err(_) => Err(SinkFlushError::Timeout),
        }
    }
}

impl Drop for NonBlockingSink {
    fn drop(&mut self) {
        let drained = self.wait_drained(self.shutdown_grace);
        lock(&self.shared.queue).closed = true;
        self.shared.changed.notify_all();
        if let Some(handle) = self.forwarder.take() {
            if drained {
                // The inner sink's flush and drop are bounded by its own timeouts when it is
                // connected; wait for them so that everything queued reaches the server.
                let deadline = Instant::now() + self.shutdown_grace;
                while !handle.is_finished() && Instant::now() < deadline {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            // Not joined when still running: a stuck sink must not stall the caller.
            if handle.is_finished() {
                handle.join().ok();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sink whose `send` blocks until the gate opens: a server that never reads.
    struct Stuck {
        gate: Arc<(Mutex<bool>, Condvar)>,
        received: Arc<AtomicU64>,
    }

    impl LogSink for Stuck {
        fn send(&self, _msg: LogMsg) {
            let (open, cv) = &*self.gate;
            let mut open = open.lock().unwrap();
            while !*open {
                open = cv.wait(open).unwrap();
            }
            self.received.fetch_add(1, Ordering::Relaxed);
        }
        fn flush_blocking(&self, _timeout: Duration) -> Result<(), SinkFlushError> {
            Ok(())
        }
    }

    /// Real log messages: one per logged scalar, from a memory recording.
    fn messages(n: usize) -> Vec<LogMsg> {
        let (rec, storage) = rerun::RecordingStreamBuilder::new("sink-test")
            .batcher_config(rerun::log::ChunkBatcherConfig::NEVER)
            .memory()
            .unwrap();
        for i in 0..n {
            rec.set_time_sequence("step", i as i64);
            rec.log("x", &rerun::Points3D::new(vec![[i as f32, 0.0, 0.0]; 256]))
                .unwrap();
            rec.flush_blocking().unwrap();
        }
        storage.take()
    }

    #[test]
    fn a_stuck_sink_costs_bounded_memory_and_never_blocks_send() {
        let msgs = messages(200);
        let sizes: Vec<u64> = msgs.iter().map(|m| m.total_size_bytes()).collect();
        let limit = 20 * sizes.iter().max().copied().unwrap();
        let gate = Arc::new((Mutex::new(false), Condvar::new()));
        let received = Arc::new(AtomicU64::new(0));
        let counters = Arc::new(SinkCounters::default());
        let sink = NonBlockingSink::new(
            Box::new(Stuck {
                gate: Arc::clone(&gate),
                received: Arc::clone(&received),
            }),
            limit,
            Duration::from_millis(200),
            Arc::clone(&counters),
        )
        .unwrap();
        let n = msgs.len() as u64;
        for m in msgs {
            sink.send(m); // returns although the inner sink never takes anything
        }
        {
            let q = lock(&sink.shared.queue);
            assert!(q.bytes <= limit, "{} > {limit}", q.bytes);
        }
        let dropped = counters.dropped();
        assert!(dropped > 0 && dropped < n, "dropped {dropped} of {n}");
        assert!(counters.overflowed.load(Ordering::Relaxed));
        assert!(sink.flush_blocking(Duration::from_millis(100)).is_err());
        // Open the gate: what was queued (and not dropped) arrives.
        {
            let (open, cv) = &*gate;
            *open.lock().unwrap() = true;
            cv.notify_all();
        }
        assert!(sink.flush_blocking(Duration::from_secs(10)).is_ok());
        assert_eq!(received.load(Ordering::Relaxed), n - dropped);
        drop(sink);
    }

    #[test]
    fn dropping_a_stuck_sink_returns() {
        let gate = Arc::new((Mutex::new(false), Condvar::new()));
        let counters = Arc::new(SinkCounters::default());
        let sink = NonBlockingSink::new(
            Box::new(Stuck {
                gate,
                received: Arc::new(AtomicU64::new(0)),
            }),
            1 << 20,
            Duration::from_millis(100),
            counters,
        )
        .unwrap();
        for m in messages(5) {
            sink.send(m);
        }
        drop(sink); // abandons the stuck forwarding thread after the grace period
    }
}
