//! Worker threads for one synchronous batched step: the caller hands every worker the same job
//! (take blocks of work until none is left), works on it itself, and returns once the job is
//! done, with no wake-up of its own on the way out.
//!
//! Why not rayon's scope (which this replaced): at the end of a scope the calling thread, not
//! being one of the pool's, sleeps on a condition variable until the last block is done, and on
//! a VM waking a thread whose vCPU has halted takes tens to hundreds of microseconds, paid once
//! per call on the critical path. Here the caller never sleeps on the way out:
//! - A worker *joins* the call only while it is open. When the caller has taken the last block
//!   it closes the call and waits only for the workers that joined, each at most one block
//!   from done, spinning; a worker that wakes after that finds the call closed and goes back to
//!   waiting. So a late or descheduled worker costs the caller nothing but the share it did
//!   not take.
//! - Between calls a worker spins for [`SPIN_BEFORE_SLEEP`] before it sleeps, long enough to
//!   cover the caller's own work between steps (a Python wrapper's, tens of microseconds) and
//!   short enough that a caller doing something else (training a network) loses almost no CPU
//!   to it.
//!
//! A job may run on a worker more than once, or not at all: it must be a work queue (taking
//! what is left), which is what the vector env gives it.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle worker spins on the next call before it sleeps.
pub const SPIN_BEFORE_SLEEP: Duration = Duration::from_micros(200);

/// `state`'s bit: the call is open to joining. The other bits count the workers in it (in
/// steps of `JOINED`).
const OPEN: usize = 1;
const JOINED: usize = 2;

/// The job of the current call, with its lifetime erased: valid while the call is open or a
/// worker that joined it has not left (see [`StepPool::run`]).
type JobPtr = *const (dyn Fn(usize) + Sync + 'static);

struct Shared {
    /// Bumped at each call (and at shutdown): what idle workers watch.
    calls: AtomicU64,
    state: AtomicUsize,
    /// Written by the caller only while the call is closed and no worker is in it.
    job: UnsafeCell<Option<JobPtr>>,
    shutdown: AtomicBool,
    sleepers: AtomicUsize,
    sleep_lock: Mutex<()>,
    wake: Condvar,
}

// SAFETY: `job` is written only while `state` is 0 (closed, nobody joined), and read only by a
// worker that joined the open call (an Acquire that pairs with the caller's Release when it
// opened the call); the pointee is `Sync`.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

/// `workers` threads that help the calling thread with [`StepPool::run`].
pub struct StepPool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl StepPool {
    pub fn new(workers: usize, name: &str) -> std::io::Result<StepPool> {
        let shared = Arc::new(Shared {
            calls: AtomicU64::new(0),
            state: AtomicUsize::new(0),
            job: UnsafeCell::new(None),
            shutdown: AtomicBool::new(false),
            sleepers: AtomicUsize::new(0),
            sleep_lock: Mutex::new(()),
            wake: Condvar::new(),
        });
        let mut pool = StepPool {
            shared: shared.clone(),
            workers: Vec::with_capacity(workers),
        };
        for i in 0..workers {
            let shared = shared.clone();
            let handle = std::thread::Builder::new()
                .name(format!("{name}-{i}"))
                .spawn(move || worker(&shared, i + 1))?;
            pool.workers.push(handle);
        }
        Ok(pool)
    }

    /// The calling thread and the workers: `job`'s argument is below this.
    pub fn participants(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `job(0)` on the calling thread and `job(i + 1)` on every worker i that wakes in
    /// time, and returns when the calling thread's run has returned and every worker that
    /// joined has left. `job` must not panic (catch inside it): a panic on a worker is caught
    /// and dropped. `&mut self`: one call at a time, so the call state is the one call's.
    pub fn run(&mut self, job: &(dyn Fn(usize) + Sync)) {
        let s = &*self.shared;
        // SAFETY: the erased lifetime is not outlived: `Close` below closes the call and waits
        // for every worker that joined before `run` returns, even while unwinding.
        let ptr: JobPtr = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), JobPtr>(job) };
        // SAFETY: state is 0, so no worker reads `job` now.
        unsafe { *s.job.get() = Some(ptr) };
        s.state.store(OPEN, Ordering::Release);
        s.calls.fetch_add(1, Ordering::SeqCst);
        if s.sleepers.load(Ordering::SeqCst) > 0 {
            let _held = s.sleep_lock.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        let close = Close(s);
        job(0);
        drop(close);
    }
}

/// Closes the call and waits for the workers in it: on drop, so also if the caller's job
/// unwinds.
struct Close<'a>(&'a Shared);

impl Drop for Close<'_> {
    fn drop(&mut self) {
        let s = self.0;
        s.state.fetch_and(!OPEN, Ordering::AcqRel);
        // Each worker still in is within one block of done: spin, then yield if its vCPU was
        // taken away from it.
        let mut spins = 0u32;
        while s.state.load(Ordering::Acquire) != 0 {
            if spins < 10_000 {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        // SAFETY: closed and nobody in it.
        unsafe { *s.job.get() = None };
    }
}

impl Drop for StepPool {
    fn drop(&mut self) {
        let s = &*self.shared;
        s.shutdown.store(true, Ordering::SeqCst);
        s.calls.fetch_add(1, Ordering::SeqCst);
        {
            let _held = s.sleep_lock.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        for handle in self.workers.drain(..) {
            let _ = handle.join();
        }
    }
}

fn worker(s: &Shared, participant: usize) {
    // Not the count when this thread starts: a call or the shutdown may already have come.
    let mut seen = 0;
    loop {
        seen = wait_for_call(s, seen);
        if s.shutdown.load(Ordering::SeqCst) {
            return;
        }
        // Join the call if it is still open.
        let mut state = s.state.load(Ordering::Relaxed);
        while state & OPEN != 0 {
            match s.state.compare_exchange_weak(
                state,
                state + JOINED,
                Ordering::Acquire,
                Ordering::Relaxed,
            ) {
                Ok(_) => {
                    // SAFETY: joined an open call, so `job` is that call's and stays valid
                    // until this worker leaves.
                    if let Some(job) = unsafe { *s.job.get() } {
                        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe {
                            (*job)(participant)
                        }));
                    }
                    s.state.fetch_sub(JOINED, Ordering::Release);
                    break;
                }
                Err(now) => state = now,
            }
        }
    }
}

/// Returns the call count once it differs from `seen`: spins a while, then sleeps.
fn wait_for_call(s: &Shared, seen: u64) -> u64 {
    let start = Instant::now();
    let mut spins = 0u32;
    loop {
        let now = s.calls.load(Ordering::Acquire);
        if now != seen {
            return now;
        }
        std::hint::spin_loop();
        spins += 1;
        if spins % 64 == 0 && start.elapsed() > SPIN_BEFORE_SLEEP {
            break;
        }
    }
    let mut held = s.sleep_lock.lock().unwrap_or_else(|e| e.into_inner());
    s.sleepers.fetch_add(1, Ordering::SeqCst);
    loop {
        let now = s.calls.load(Ordering::SeqCst);
        if now != seen || s.shutdown.load(Ordering::SeqCst) {
            s.sleepers.fetch_sub(1, Ordering::SeqCst);
            return now;
        }
        held = s.wake.wait(held).unwrap_or_else(|e| e.into_inner());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pool_dropped_at_once_stops_its_workers() {
        // The workers may not have started when the pool is dropped.
        for workers in [1, 2, 5] {
            for _ in 0..200 {
                drop(StepPool::new(workers, "test").unwrap());
            }
        }
    }

    #[test]
    fn every_block_is_taken_once_whoever_joins() {
        for workers in [0, 1, 3] {
            let joins: Vec<AtomicUsize> = (0..=workers).map(|_| AtomicUsize::new(0)).collect();
            let mut pool = StepPool::new(workers, "test").unwrap();
            for call in 0..2000usize {
                let blocks = 1 + call % 17;
                let done: Vec<AtomicUsize> = (0..blocks).map(|_| AtomicUsize::new(0)).collect();
                let next = AtomicUsize::new(0);
                let job = |participant: usize| {
                    joins[participant].fetch_add(1, Ordering::Relaxed);
                    while let Some(d) = done.get(next.fetch_add(1, Ordering::Relaxed)) {
                        d.fetch_add(1, Ordering::Relaxed);
                    }
                };
                pool.run(&job);
                assert!(done.iter().all(|d| d.load(Ordering::Relaxed) == 1));
                assert_eq!(
                    joins[0].load(Ordering::Relaxed),
                    call + 1,
                    "the caller runs each job"
                );
                if call % 500 == 0 {
                    // Let the workers fall asleep, so the next call wakes them.
                    std::thread::sleep(SPIN_BEFORE_SLEEP * 3);
                }
            }
        }
    }
}
