//! Two threads for the two halves of an update: the calling thread and one
//! helper of the learner's own.
//!
//! An update forks into its two groups twice (their target actions, then
//! their steps), a few hundred microseconds of work on each side. A rayon
//! pool's `join` from a thread outside the pool parks the caller while one
//! worker wakes, runs one half and leaves the other for a second worker to
//! wake and steal: three hand-offs through the kernel for each fork. Here the
//! caller runs the first half itself and the helper, which spins a little
//! while after each job before it parks, runs the second: at most one wake,
//! and none between two forks that follow each other.
//!
//! [`Pair::join`] returns both results in order and re-raises a panic of
//! either half once both have ended (a half's borrows stay valid until
//! then). A join made while another runs (from the other thread, or from
//! inside a half) runs its halves in turn on its own thread (`b` not at
//! all when `a` panics there).

use std::any::Any;
use std::cell::UnsafeCell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

/// No job in the slot.
const IDLE: u8 = 0;
/// A job waits for the helper.
const POSTED: u8 = 1;
/// The helper has finished the job (and will not touch it again).
const DONE: u8 = 2;
/// The helper is to end.
const EXIT: u8 = 3;

/// How long a waiting side spins before it parks: longer than the gap
/// between the two forks of an update, shorter than the simulation between
/// two updates.
const SPIN: Duration = Duration::from_micros(40);

/// The helper's job: the caller's closure with its lifetime erased. The
/// caller keeps it alive until the helper reports [`DONE`].
struct Job(*mut (dyn FnMut() + Send + 'static));

// SAFETY: the closure behind the pointer is `Send` (see `Pair::join`), and
// only one thread runs it, while the thread that made it waits.
unsafe impl Send for Job {}

struct Slot {
    state: AtomicU8,
    /// Written by the caller before it posts; taken by the helper after it
    /// sees [`POSTED`].
    job: UnsafeCell<Option<Job>>,
    /// The thread to wake at [`DONE`]; written with the job.
    caller: UnsafeCell<Option<Thread>>,
    /// A panic of the job, read by the caller after [`DONE`].
    panic: UnsafeCell<Option<Box<dyn Any + Send>>>,
}

// SAFETY: the cells are handed over by `state` (Release on the writer's
// side, Acquire on the reader's): the caller writes `job` and `caller`
// before POSTED, the helper reads them after it; the helper writes `panic`
// before DONE, the caller reads it after. `Pair::busy` keeps a second
// caller out while a job is in flight.
unsafe impl Sync for Slot {}

/// A helper thread that runs one half of each [`join`](Pair::join).
pub(crate) struct Pair {
    slot: Arc<Slot>,
    busy: AtomicBool,
    helper: Option<JoinHandle<()>>,
}

impl Pair {
    /// A pair whose helper thread is called `name`; `None` when the thread
    /// cannot start.
    pub(crate) fn new(name: &str) -> Option<Pair> {
        let slot = Arc::new(Slot {
            state: AtomicU8::new(IDLE),
            job: UnsafeCell::new(None),
            caller: UnsafeCell::new(None),
            panic: UnsafeCell::new(None),
        });
        let theirs = slot.clone();
        let helper = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || serve(&theirs))
            .ok()?;
        Some(Pair {
            slot,
            busy: AtomicBool::new(false),
            helper: Some(helper),
        })
    }

    /// `a()` on the calling thread and `b()` on the helper, at once; both
    /// results, once both have ended. A panic of either is raised again
    /// here after both have ended (`a`'s first).
    pub(crate) fn join<A, B, RA, RB>(&self, a: A, b: B) -> (RA, RB)
    where
        A: FnOnce() -> RA,
        B: FnOnce() -> RB + Send,
        RB: Send,
    {
        if self
            .busy
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            return (a(), b());
        }
        let slot = &*self.slot;
        let mut b = Some(b);
        let mut rb: Option<RB> = None;
        let mut run_b = || rb = Some((b.take().expect("the job runs once"))());
        let job: *mut (dyn FnMut() + Send + '_) = &mut run_b;
        // SAFETY: only the lifetime is erased; this function does not return
        // (nor unwind) before the helper has reported DONE, after which it
        // never touches the job again.
        let job: *mut (dyn FnMut() + Send + 'static) = unsafe { std::mem::transmute(job) };
        // SAFETY: the slot is IDLE and `busy` is ours: the helper does not
        // read the cells now (see `Slot`).
        unsafe {
            *slot.job.get() = Some(Job(job));
            *slot.caller.get() = Some(std::thread::current());
        }
        slot.state.store(POSTED, Ordering::Release);
        if let Some(h) = &self.helper {
            h.thread().unpark();
        }
        let ra = catch_unwind(AssertUnwindSafe(a));
        wait_for(&slot.state, |s| s == DONE);
        // SAFETY: DONE was read with Acquire: the helper has written the
        // panic cell and will not touch the slot until the next POSTED.
        let panic_b = unsafe { (*slot.panic.get()).take() };
        slot.state.store(IDLE, Ordering::Relaxed);
        self.busy.store(false, Ordering::Release);
        let ra = match ra {
            Ok(ra) => ra,
            Err(p) => resume_unwind(p),
        };
        if let Some(p) = panic_b {
            resume_unwind(p);
        }
        (ra, rb.expect("the helper ran the job"))
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        self.slot.state.store(EXIT, Ordering::Release);
        if let Some(h) = self.helper.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

/// Spin for [`SPIN`], then park, until `state` passes `ready`; the state
/// read.
fn wait_for(state: &AtomicU8, ready: impl Fn(u8) -> bool) -> u8 {
    let started = Instant::now();
    let mut round = 0u32;
    loop {
        let s = state.load(Ordering::Acquire);
        if ready(s) {
            return s;
        }
        round = round.wrapping_add(1);
        // The clock is read now and then: a read costs tens of pauses.
        if !round.is_multiple_of(64) || started.elapsed() < SPIN {
            std::hint::spin_loop();
        } else {
            // Woken by the store's unpark, or at once when that came first.
            std::thread::park();
        }
    }
}

/// The helper's loop: run each posted job, report it done, until told to
/// end.
fn serve(slot: &Slot) {
    loop {
        if wait_for(&slot.state, |s| s == POSTED || s == EXIT) == EXIT {
            return;
        }
        // SAFETY: POSTED was read with Acquire: the caller has written the
        // job and its thread, and waits until DONE.
        let (job, caller) = unsafe {
            (
                (*slot.job.get()).take().expect("a posted job"),
                (*slot.caller.get()).take().expect("a posted job's caller"),
            )
        };
        // SAFETY: the caller keeps the closure alive and untouched until DONE.
        let r = catch_unwind(AssertUnwindSafe(|| unsafe { (*job.0)() }));
        // SAFETY: the caller reads the cell only after DONE.
        unsafe { *slot.panic.get() = r.err() };
        slot.state.store(DONE, Ordering::Release);
        caller.unpark();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[test]
    fn both_halves_run_and_their_results_come_back_in_order() {
        let pair = Pair::new("fmsched-test-pair").unwrap();
        let mut left = vec![0u64; 64];
        let right_thread = std::sync::Mutex::new(None);
        for round in 0..2_000u64 {
            // Borrowed data on both sides, as an update's groups are.
            let (a, b) = pair.join(
                || {
                    left.iter_mut().for_each(|x| *x += round);
                    left[0]
                },
                || {
                    *right_thread.lock().unwrap() = Some(std::thread::current().id());
                    round * 2
                },
            );
            assert_eq!((a, b), ((0..=round).sum::<u64>(), round * 2));
        }
        let helper = right_thread.lock().unwrap().unwrap();
        assert_ne!(helper, std::thread::current().id(), "b ran on the helper");
    }

    #[test]
    fn a_panic_of_either_half_is_raised_after_both_have_ended() {
        let pair = Pair::new("fmsched-test-pair").unwrap();
        let ended = AtomicUsize::new(0);
        for panicking in [0, 1] {
            let r = catch_unwind(AssertUnwindSafe(|| {
                pair.join(
                    || {
                        std::thread::sleep(Duration::from_millis(5));
                        ended.fetch_add(1, Ordering::SeqCst);
                        assert!(panicking != 0, "half a");
                    },
                    || {
                        std::thread::sleep(Duration::from_millis(20));
                        ended.fetch_add(1, Ordering::SeqCst);
                        assert!(panicking != 1, "half b");
                    },
                )
            }));
            let payload = r.unwrap_err();
            let msg = payload
                .downcast_ref::<&str>()
                .copied()
                .or(payload.downcast_ref::<String>().map(String::as_str))
                .unwrap();
            assert!(msg.contains(["half a", "half b"][panicking]), "{msg}");
            assert_eq!(ended.swap(0, Ordering::SeqCst), 2, "both halves ended");
        }
        // The pair still works after a panic.
        assert_eq!(pair.join(|| 1, || 2), (1, 2));
    }

    #[test]
    fn a_join_inside_a_half_runs_in_turn() {
        let pair = Pair::new("fmsched-test-pair").unwrap();
        let (a, b) = pair.join(|| pair.join(|| 1, || 2), || 3);
        assert_eq!((a, b), ((1, 2), 3));
        // And from two threads at once: whichever finds it busy runs both.
        std::thread::scope(|s| {
            for t in 0..2u64 {
                let pair = &pair;
                s.spawn(move || {
                    for i in 0..500 {
                        assert_eq!(pair.join(|| i + t, || i * t), (i + t, i * t));
                    }
                });
            }
        });
    }

    #[test]
    fn dropping_the_pair_ends_its_helper() {
        let pair = Pair::new("fmsched-test-pair").unwrap();
        assert_eq!(pair.join(|| 1, || 2), (1, 2));
        let helper = pair.helper.as_ref().unwrap().thread().clone();
        assert_eq!(helper.name(), Some("fmsched-test-pair"));
        // The helper holds the slot until its loop ends.
        let slot = Arc::downgrade(&pair.slot);
        drop(pair);
        assert!(slot.upgrade().is_none(), "the helper's loop has ended");
    }
}
