//! Fork-join over persistent helper threads, for the data-parallel kernels
//! of the core (the scale space of `detect`).
//!
//! A frame's detection takes about a millisecond, split over the cores. A
//! thread started for each call, or a pool whose threads sleep as soon as
//! they are idle, has to be woken for every frame; on a virtual machine
//! waking an idle virtual CPU takes 40–250 µs, which is most of the gain.
//! So each helper spins on its slot for a while after a job (under a
//! millisecond to a few, counted in spin iterations, not by a clock)
//! before it parks: back-to-back frames find it awake, an idle process costs nothing.
//!
//! The caller never waits for a helper that has not started: when its own
//! share is done it takes back every job still queued and runs it itself,
//! so a call is never slower than running everything on one thread. A job
//! that panics on a helper is reported as `None` (the caller redoes it);
//! jobs borrow the caller's data, which is sound because the caller does
//! not return, nor unwind, before every job it handed out has finished or
//! been taken back.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::Thread;

/// Spin iterations a helper waits for its next job before parking
/// (65,536 pause instructions: 0.65 ms on a current Xeon, a few ms where a
/// pause is slower).
const SPIN: u32 = 1 << 16;

const IDLE: u32 = 0;
const POSTED: u32 = 1;
const RUNNING: u32 = 2;
const DONE: u32 = 3;

/// A job as a helper sees it: the caller's closure, its lifetime erased.
type Job = &'static (dyn Fn() + Sync);

struct Helper {
    /// IDLE → POSTED (caller) → RUNNING (helper) → DONE (helper) → IDLE
    /// (caller); or POSTED → IDLE when the caller takes the job back.
    state: AtomicU32,
    job: Mutex<Option<Job>>,
    /// Claimed by one caller at a time (callers on other threads that find
    /// every helper claimed run their jobs themselves).
    claimed: AtomicBool,
    thread: OnceLock<Thread>,
}

fn helpers() -> &'static [Arc<Helper>] {
    static POOL: OnceLock<Vec<Arc<Helper>>> = OnceLock::new();
    POOL.get_or_init(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (1..cores)
            .filter_map(|k| {
                let h = Arc::new(Helper {
                    state: AtomicU32::new(IDLE),
                    job: Mutex::new(None),
                    claimed: AtomicBool::new(false),
                    thread: OnceLock::new(),
                });
                let hh = Arc::clone(&h);
                let t = std::thread::Builder::new()
                    .name(format!("smfcouple-helper-{k}"))
                    .spawn(move || serve(&hh))
                    .ok()?;
                let _ = h.thread.set(t.thread().clone());
                Some(h)
            })
            .collect()
    })
}

/// A helper's loop: spin, then park, until a job is posted; run it.
fn serve(h: &Helper) {
    loop {
        let mut spins = 0u32;
        while h.state.load(Ordering::Acquire) != POSTED {
            if spins < SPIN {
                spins += 1;
                std::hint::spin_loop();
            } else {
                // A post after the check above unparks: no lost wake-up.
                std::thread::park();
            }
        }
        if h.state
            .compare_exchange(POSTED, RUNNING, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
        {
            // DONE however the job ends, so its caller never waits forever.
            let _done = Done(&h.state);
            let job = h.job.lock().ok().and_then(|mut j| j.take());
            if let Some(job) = job
                && let Err(payload) = catch_unwind(AssertUnwindSafe(job))
            {
                // The caller sees the panic as a missing result. The payload
                // is not dropped here: a payload whose drop panics would
                // take this thread down.
                std::mem::forget(payload);
            }
        }
    }
}

/// Marks a helper's job finished when dropped.
struct Done<'a>(&'a AtomicU32);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        self.0.store(DONE, Ordering::Release);
    }
}

/// Helpers claimed by one call, released (after every job has finished or
/// been taken back) when dropped, also while unwinding.
struct Claim<'h> {
    used: Vec<&'h Helper>,
}

impl Claim<'_> {
    /// Take back helper `k`'s job if it has not begun; whether it was.
    fn take_back(&self, k: usize) -> bool {
        let h = self.used[k];
        let taken = h
            .state
            .compare_exchange(POSTED, IDLE, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if taken && let Ok(mut j) = h.job.lock() {
            j.take();
        }
        taken
    }

    /// Wait for helper `k`'s job, or take it back. Returns whether it was
    /// taken back (not run).
    fn settle(&self, k: usize) -> bool {
        if self.take_back(k) {
            return true;
        }
        let h = self.used[k];
        let mut spins = 0u32;
        while h.state.load(Ordering::Acquire) != DONE {
            spins = spins.saturating_add(1);
            if spins < SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        h.state.store(IDLE, Ordering::Release);
        false
    }
}

impl Drop for Claim<'_> {
    fn drop(&mut self) {
        for k in 0..self.used.len() {
            if self.used[k].state.load(Ordering::Acquire) != IDLE {
                self.settle(k);
            }
            self.used[k].claimed.store(false, Ordering::Release);
        }
    }
}

/// `f(0)`, …, `f(n − 1)`, in order: `f(0)` on this thread, the others on
/// helper threads where one is free (or here). `None` where `f` panicked
/// on a helper.
pub fn run<R: Send>(n: usize, f: impl Fn(usize) -> R + Sync) -> Vec<Option<R>> {
    if n == 0 {
        return Vec::new();
    }
    let slots: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let store = |i: usize, r: R| {
        if let Ok(mut s) = slots[i].lock() {
            *s = Some(r);
        }
    };
    let jobs: Vec<Box<dyn Fn() + Sync + '_>> = (1..n)
        .map(|i| {
            let (f, store) = (&f, &store);
            Box::new(move || store(i, f(i))) as Box<dyn Fn() + Sync + '_>
        })
        .collect();
    let mut claim = Claim { used: Vec::new() };
    for h in helpers() {
        if claim.used.len() == jobs.len() {
            break;
        }
        if h.claimed
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
        {
            claim.used.push(h);
        }
    }
    for (k, h) in claim.used.iter().enumerate() {
        let job: &(dyn Fn() + Sync + '_) = &*jobs[k];
        // SAFETY: the job borrows `f`, `slots` and `jobs`, all of which
        // outlive `claim`; `claim` (dropped before them, also on unwind)
        // does not let go of a helper until its job is finished or taken
        // back, so the helper never sees the job after they are gone.
        let job: Job = unsafe { std::mem::transmute::<&(dyn Fn() + Sync + '_), Job>(job) };
        if let Ok(mut j) = h.job.lock() {
            *j = Some(job);
        }
        h.state.store(POSTED, Ordering::Release);
        if let Some(t) = h.thread.get() {
            t.unpark();
        }
    }
    store(0, f(0));
    // Jobs without a helper, then the helpers' (taken back if not begun).
    for job in &jobs[claim.used.len()..] {
        job();
    }
    // Take back (and run) every job not yet begun before waiting for any.
    for (k, job) in jobs.iter().enumerate().take(claim.used.len()) {
        if claim.take_back(k) {
            job();
        }
    }
    for k in 0..claim.used.len() {
        if claim.used[k].state.load(Ordering::Acquire) != IDLE {
            claim.settle(k);
        }
    }
    drop(claim);
    drop(jobs);
    slots
        .into_iter()
        .map(|s| s.into_inner().ok().flatten())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order() {
        for n in [0, 1, 2, 3, 7] {
            let out = run(n, |i| i * i);
            assert_eq!(out, (0..n).map(|i| Some(i * i)).collect::<Vec<_>>());
        }
    }

    #[test]
    fn jobs_borrow_the_callers_data() {
        let data: Vec<u64> = (0..1000).collect();
        let sums = run(4, |i| data[i * 250..(i + 1) * 250].iter().sum::<u64>());
        let total: u64 = sums.into_iter().flatten().sum();
        assert_eq!(total, 999 * 1000 / 2);
    }

    #[test]
    fn concurrent_callers_each_get_their_results() {
        std::thread::scope(|s| {
            let hs: Vec<_> = (0..4)
                .map(|t| {
                    s.spawn(move || {
                        for k in 0..200 {
                            let out = run(3, |i| t * 1000 + k * 10 + i);
                            assert_eq!(
                                out,
                                vec![
                                    Some(t * 1000 + k * 10),
                                    Some(t * 1000 + k * 10 + 1),
                                    Some(t * 1000 + k * 10 + 2)
                                ]
                            );
                        }
                    })
                })
                .collect();
            for h in hs {
                assert!(h.join().is_ok());
            }
        });
    }

    #[test]
    fn a_panicking_job_leaves_none_or_runs_here() {
        // Job 1 panics: on a helper its result is None; taken back by the
        // caller, the panic surfaces here. Either way job 0's data is safe.
        let r = catch_unwind(|| run(2, |i| if i == 1 { panic!("job 1") } else { i }));
        if let Ok(out) = r {
            assert_eq!(out, vec![Some(0), None]);
        }
        // The pool still works afterwards.
        assert_eq!(run(2, |i| i + 1), vec![Some(1), Some(2)]);
    }

    /// A panic whose payload panics again when dropped: the helper must
    /// survive it and its caller must not wait forever.
    #[test]
    fn a_payload_that_panics_on_drop_neither_hangs_nor_kills_a_helper() {
        struct Bomb;
        impl Drop for Bomb {
            fn drop(&mut self) {
                panic!("payload dropped");
            }
        }
        for _ in 0..20 {
            // Job 0 waits (a bounded time) for job 1 to start on a helper.
            let started = AtomicBool::new(false);
            let r = catch_unwind(AssertUnwindSafe(|| {
                run(2, |i| {
                    if i == 1 {
                        started.store(true, Ordering::Release);
                        std::panic::panic_any(Bomb);
                    }
                    for _ in 0..5_000_000u32 {
                        if started.load(Ordering::Acquire) {
                            break;
                        }
                        std::hint::spin_loop();
                    }
                    i
                })
            }));
            match r {
                Ok(out) => assert_eq!(out, vec![Some(0), None]),
                // Taken back and run here: the payload is ours to keep.
                Err(payload) => std::mem::forget(payload),
            }
            assert_eq!(run(3, |i| 2 * i), vec![Some(0), Some(2), Some(4)]);
        }
    }
}
