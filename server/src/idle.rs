//! Work no request waits for, at the lowest CPU priority: the demo's bakes of its other modes while
//! it serves, and the BRDF families built after a triple-product scene loads. Their threads are
//! their own rayon pool (so their parallel loops never queue in front of a frame's in the global
//! pool), one per core, each under Linux's `SCHED_IDLE` policy (and at nice 19), so that a frame's
//! threads, at the server's own priority, take the cores whenever they are ready and the
//! background work has what is left.

use std::sync::OnceLock;

/// Runs `work` on the idle pool and returns its result; the parallel iterators inside it run on
/// that pool's threads. The calling thread blocks until `work` is done.
pub fn run<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    pool().install(work)
}

/// The idle pool, built on first use.
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("relight-idle-{i}"))
            .start_handler(|_| lower_this_threads_priority())
            .build()
            .expect("the idle pool's threads start")
    })
}

/// Puts the calling thread under `SCHED_IDLE` and sets its nice value to 19, the lowest priority
/// (Linux keeps both per thread). Under `SCHED_IDLE` a thread runs only on a core no ordinary thread
/// wants, and an ordinary thread that wakes takes the core from it at once; nice 19 alone still
/// gave the background thread a share (a frame's rasterization beside two busy loops at nice 19
/// took 1.2× its time, beside two `SCHED_IDLE` loops its time, `relight bench latency`,
/// 2026-12-24). Elsewhere, and where the system refuses, the thread keeps its priority.
pub(crate) fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: `gettid`, `setpriority` and `sched_setscheduler` take plain integers and a pointer
    // to a `sched_param` that lives across the call; they touch no other memory of ours.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
        let param = libc::sched_param { sched_priority: 0 };
        if libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param) != 0 {
            tracing::debug!("a background thread keeps its scheduling policy");
        }
        if libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19) != 0 {
            tracing::debug!("a background thread keeps its priority");
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(target_os = "linux")]
    fn idle_work_runs_at_the_idle_policy_on_its_own_threads() {
        let (nice, policy, name) = super::run(|| {
            // SAFETY: as above.
            let nice = unsafe {
                let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
                libc::getpriority(libc::PRIO_PROCESS, tid)
            };
            // SAFETY: as above.
            let policy = unsafe { libc::sched_getscheduler(0) };
            (
                nice,
                policy,
                std::thread::current().name().map(str::to_string),
            )
        });
        assert_eq!((nice, policy), (19, libc::SCHED_IDLE));
        assert!(name.is_some_and(|n| n.starts_with("relight-idle-")));
        // Parallel loops inside run on the idle threads too.
        use rayon::prelude::*;
        let names: Vec<Option<String>> = super::run(|| {
            (0..64)
                .into_par_iter()
                .map(|_| std::thread::current().name().map(str::to_string))
                .collect()
        });
        assert!(names
            .iter()
            .all(|n| n.as_deref().is_some_and(|n| n.starts_with("relight-idle-"))));
    }
}
