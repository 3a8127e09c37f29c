//! The render workers' thread pools: one rayon pool for each worker permit
//! (`Limits::render_workers`), each with a thread per core. A frame holding a permit runs its
//! parallel loops on a pool no other frame is using, so that two frames in progress share the cores
//! through the operating system's scheduler, not by queueing their loops' chunks behind each
//! other's in one pool (where a frame's loop waited for another frame's chunks, which rayon does
//! not preempt). Alone, a frame still has every core.
//!
//! Frames of a session that floods (its updates arrive faster than its update limit for a tenth of
//! a second, see `session::run`) are *background* frames instead: they take no worker permit but
//! the one background permit (`AppState::background_frames`), and run on a pool of their own whose
//! threads are at the lowest priority (`SCHED_IDLE`), like [`crate::idle`]'s. So a flood gets the
//! cores only when the interactive sessions' frames leave them idle: its frames can neither hold a
//! worker another session waits for nor share the cores with another session's frame as an equal.

use std::sync::{Arc, Mutex, OnceLock};

/// Pools handed out one frame at a time, up to one per worker permit.
#[derive(Debug)]
pub struct FramePools {
    /// Pools not in use.
    free: Mutex<Vec<Arc<rayon::ThreadPool>>>,
    /// Pools made so far (at most `workers`).
    made: Mutex<usize>,
    workers: usize,
    /// The background frames' pool, made when the first background frame needs it.
    background: OnceLock<Option<rayon::ThreadPool>>,
}

impl FramePools {
    /// Up to `workers` pools, made as frames first need them.
    pub fn new(workers: usize) -> Self {
        Self {
            free: Mutex::new(Vec::new()),
            made: Mutex::new(0),
            workers: workers.max(1),
            background: OnceLock::new(),
        }
    }

    /// Runs a background frame's `work` on the background pool (a thread per core, each under
    /// `SCHED_IDLE`), blocking the calling thread until it is done. The caller holds the
    /// background permit, so one background frame runs at a time. Where that pool's threads cannot start, on rayon's
    /// global pool.
    pub fn run_background<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        let pool = self.background.get_or_init(|| {
            rayon::ThreadPoolBuilder::new()
                .thread_name(|i| format!("relight-background-frame-{i}"))
                .start_handler(|_| crate::idle::lower_this_threads_priority())
                .build()
                .ok()
        });
        match pool {
            Some(pool) => pool.install(work),
            None => work(),
        }
    }

    /// Runs `work` on a pool of its own, blocking the calling thread until it is done; its
    /// parallel iterators run on that pool. With every pool in use (more callers than worker
    /// permits, which the server does not do), on rayon's global pool.
    pub fn run<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        let Some(pool) = self.take() else {
            return work();
        };
        // Returned to the free list even when `work` panics (install passes the panic on).
        struct Return<'a>(&'a FramePools, Option<Arc<rayon::ThreadPool>>);
        impl Drop for Return<'_> {
            fn drop(&mut self) {
                if let Some(pool) = self.1.take() {
                    self.0.lock_free().push(pool);
                }
            }
        }
        let held = Return(self, Some(pool));
        let pool = held.1.as_ref().expect("just set").clone();
        pool.install(work)
    }

    /// A free pool, made when none is free and fewer than `workers` exist.
    fn take(&self) -> Option<Arc<rayon::ThreadPool>> {
        if let Some(pool) = self.lock_free().pop() {
            return Some(pool);
        }
        let mut made = self.made.lock().unwrap_or_else(|e| e.into_inner());
        if *made >= self.workers {
            return None;
        }
        let index = *made;
        let pool = rayon::ThreadPoolBuilder::new()
            .thread_name(move |i| format!("relight-frame-{index}-{i}"))
            .build()
            .ok()?;
        *made += 1;
        Some(Arc::new(pool))
    }

    fn lock_free(&self) -> std::sync::MutexGuard<'_, Vec<Arc<rayon::ThreadPool>>> {
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::FramePools;
    use rayon::prelude::*;
    use std::sync::Barrier;

    /// Names of the threads a parallel loop inside `pools.run` ran on.
    fn loop_threads(pools: &FramePools, wait: &Barrier) -> std::collections::BTreeSet<String> {
        pools.run(|| {
            wait.wait();
            (0..256)
                .into_par_iter()
                .map(|_| std::thread::current().name().unwrap_or("").to_string())
                .collect()
        })
    }

    /// Two frames at once run their loops on two pools of their own; a frame after them reuses
    /// one, and no more pools are made than workers; a panicking frame gives its pool back.
    #[test]
    fn frames_in_progress_loop_on_pools_of_their_own() {
        let pools = FramePools::new(2);
        let wait = Barrier::new(2);
        let (a, b) = std::thread::scope(|s| {
            let a = s.spawn(|| loop_threads(&pools, &wait));
            let b = s.spawn(|| loop_threads(&pools, &wait));
            (a.join().unwrap(), b.join().unwrap())
        });
        let pool_of = |names: &std::collections::BTreeSet<String>| {
            let pools: std::collections::BTreeSet<String> = names
                .iter()
                .map(|n| n.rsplit_once('-').expect("a pool thread").0.to_string())
                .collect();
            assert_eq!(pools.len(), 1, "{names:?}");
            pools.into_iter().next().unwrap()
        };
        let (pa, pb) = (pool_of(&a), pool_of(&b));
        assert!(pa.starts_with("relight-frame-") && pb.starts_with("relight-frame-"));
        assert_ne!(pa, pb, "two frames at once shared a pool");
        let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pools.run(|| panic!("a frame failed"))
        }));
        assert!(panicked.is_err());
        let again = loop_threads(&pools, &Barrier::new(1));
        assert!([pa, pb].contains(&pool_of(&again)));
        assert_eq!(*pools.made.lock().unwrap(), 2);
        assert_eq!(pools.lock_free().len(), 2);
    }

    /// A background frame's loops run on the background pool's threads, every one under
    /// `SCHED_IDLE`, and leave the worker permits' pools alone.
    #[test]
    #[cfg(target_os = "linux")]
    fn background_frames_loop_at_the_idle_policy_on_their_own_pool() {
        let pools = FramePools::new(2);
        let seen: Vec<(String, libc::c_int)> = pools.run_background(|| {
            (0..256)
                .into_par_iter()
                .map(|_| {
                    // SAFETY: `sched_getscheduler` takes a plain integer and touches no memory.
                    let policy = unsafe { libc::sched_getscheduler(0) };
                    let name = std::thread::current().name().unwrap_or("").to_string();
                    (name, policy)
                })
                .collect()
        });
        assert!(seen.iter().all(
            |(name, policy)| name.starts_with("relight-background-frame-")
                && *policy == libc::SCHED_IDLE
        ));
        assert_eq!(*pools.made.lock().unwrap(), 0);
    }
}
