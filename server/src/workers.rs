//! The render workers' thread pools. A frame holding a worker permit (`Limits::render_workers`)
//! runs its parallel loops on a pool no other frame is using, so that two frames in progress share
//! the cores through the operating system's scheduler, not by queueing their loops' chunks behind
//! each other's in one pool (where a frame's loop waited for another frame's chunks, which rayon
//! does not preempt).
//!
//! A frame that starts alone takes a *wide* pool, a thread per core, so that one client's frame
//! has every core. A frame that starts while another is in progress takes a *narrow* pool of one
//! thread: the cores are already shared between frames, and a frame on one thread pays no
//! fork-join and no switching between its threads and the other frame's (on the 2-core machine of
//! 2026-12-24, 8 steady sessions got 6-36% more frames a second at a lower p99, docs/BENCHMARKS.md
//! "Frames under load"). There are up to one pool of each kind per worker permit, made as frames
//! first need them.
//!
//! Frames of a session that floods (its updates arrive faster than its update limit for a tenth of
//! a second, see `session::run`) are *background* frames instead: they take no worker permit but
//! the one background permit (`AppState::background_frames`), and run on a pool of their own whose
//! threads are at the lowest priority (`SCHED_IDLE`), like [`crate::idle`]'s. So a flood gets the
//! cores only when the interactive sessions' frames leave them idle: its frames can neither hold a
//! worker another session waits for nor share the cores with another session's frame as an equal.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// Pools handed out one frame at a time: up to one wide and one narrow pool per worker permit.
#[derive(Debug)]
pub struct FramePools {
    wide: Kind,
    narrow: Kind,
    /// Frames in progress in [`Self::run`].
    running: AtomicUsize,
    workers: usize,
    /// The background frames' pool, made when the first background frame needs it.
    background: OnceLock<Option<rayon::ThreadPool>>,
}

/// The pools of one width.
#[derive(Debug)]
struct Kind {
    /// Threads a pool (0: one per core).
    threads: usize,
    name: &'static str,
    /// Pools not in use.
    free: Mutex<Vec<Arc<rayon::ThreadPool>>>,
    /// Pools made so far (at most `workers`).
    made: Mutex<usize>,
}

impl Kind {
    fn new(threads: usize, name: &'static str) -> Self {
        Self {
            threads,
            name,
            free: Mutex::new(Vec::new()),
            made: Mutex::new(0),
        }
    }

    /// A free pool, made when none is free and fewer than `workers` exist.
    fn take(&self, workers: usize) -> Option<Arc<rayon::ThreadPool>> {
        if let Some(pool) = self.lock_free().pop() {
            return Some(pool);
        }
        let mut made = self.made.lock().unwrap_or_else(|e| e.into_inner());
        if *made >= workers {
            return None;
        }
        let (index, name) = (*made, self.name);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .thread_name(move |i| format!("relight-{name}-frame-{index}-{i}"))
            .build()
            .ok()?;
        *made += 1;
        Some(Arc::new(pool))
    }

    fn lock_free(&self) -> std::sync::MutexGuard<'_, Vec<Arc<rayon::ThreadPool>>> {
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl FramePools {
    /// Up to `workers` pools of each kind, made as frames first need them.
    pub fn new(workers: usize) -> Self {
        Self {
            wide: Kind::new(0, "wide"),
            narrow: Kind::new(1, "narrow"),
            running: AtomicUsize::new(0),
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
    /// parallel iterators run on that pool: a wide one when no other frame is in progress, else a
    /// narrow one. With every pool of that kind in use (more callers than worker permits, which
    /// the server does not do), on rayon's global pool.
    pub fn run<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        // Counted out again, and the pool returned to its free list, even when `work` panics
        // (install passes the panic on).
        struct Held<'a>(&'a FramePools, &'a Kind, Option<Arc<rayon::ThreadPool>>);
        impl Drop for Held<'_> {
            fn drop(&mut self) {
                if let Some(pool) = self.2.take() {
                    self.1.lock_free().push(pool);
                }
                self.0.running.fetch_sub(1, Ordering::AcqRel);
            }
        }
        let beside = self.running.fetch_add(1, Ordering::AcqRel) > 0;
        let kind = if beside { &self.narrow } else { &self.wide };
        let held = Held(self, kind, kind.take(self.workers));
        match held.2.clone() {
            Some(pool) => pool.install(work),
            None => work(),
        }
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

    /// The pool a loop's threads belong to (their names less the thread index).
    fn pool_of(names: &std::collections::BTreeSet<String>) -> String {
        let pools: std::collections::BTreeSet<String> = names
            .iter()
            .map(|n| n.rsplit_once('-').expect("a pool thread").0.to_string())
            .collect();
        assert_eq!(pools.len(), 1, "{names:?}");
        pools.into_iter().next().unwrap()
    }

    /// Of two frames at once, one runs its loops on a wide pool and the other on a narrow pool's
    /// one thread; a frame alone after them takes the wide pool again, and a panicking frame gives
    /// its pool back and is counted out.
    #[test]
    fn a_frame_beside_another_loops_on_one_thread_of_its_own() {
        let pools = FramePools::new(2);
        let wait = Barrier::new(2);
        let (a, b) = std::thread::scope(|s| {
            let a = s.spawn(|| loop_threads(&pools, &wait));
            let b = s.spawn(|| loop_threads(&pools, &wait));
            (a.join().unwrap(), b.join().unwrap())
        });
        let mut seen = [pool_of(&a), pool_of(&b)];
        seen.sort();
        assert_eq!(seen, ["relight-narrow-frame-0", "relight-wide-frame-0"]);
        let narrow = if seen[0] == pool_of(&a) { &a } else { &b };
        assert_eq!(narrow.len(), 1, "a narrow pool has one thread: {narrow:?}");
        let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pools.run(|| panic!("a frame failed"))
        }));
        assert!(panicked.is_err());
        assert_eq!(pools.running.load(std::sync::atomic::Ordering::Acquire), 0);
        let alone = loop_threads(&pools, &Barrier::new(1));
        assert_eq!(pool_of(&alone), "relight-wide-frame-0");
        assert_eq!(*pools.wide.made.lock().unwrap(), 1);
        assert_eq!(*pools.narrow.made.lock().unwrap(), 1);
        assert_eq!(pools.wide.lock_free().len(), 1);
        assert_eq!(pools.narrow.lock_free().len(), 1);
    }

    /// Three frames at once with two worker permits: one wide pool and two narrow ones, never
    /// more of a kind than the permits, each frame's loop on a pool no other frame is using.
    #[test]
    fn frames_in_progress_never_share_a_pool() {
        let pools = FramePools::new(2);
        let wait = Barrier::new(3);
        let seen: Vec<String> = std::thread::scope(|s| {
            let frames: Vec<_> = (0..3)
                .map(|_| s.spawn(|| pool_of(&loop_threads(&pools, &wait))))
                .collect();
            frames.into_iter().map(|f| f.join().unwrap()).collect()
        });
        let distinct: std::collections::BTreeSet<&String> = seen.iter().collect();
        assert_eq!(distinct.len(), 3, "{seen:?}");
        assert_eq!(seen.iter().filter(|p| p.contains("wide")).count(), 1);
        assert_eq!(*pools.narrow.made.lock().unwrap(), 2);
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
        assert_eq!(*pools.wide.made.lock().unwrap(), 0);
        assert_eq!(*pools.narrow.made.lock().unwrap(), 0);
    }
}
