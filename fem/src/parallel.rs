//! Per-element work on several threads without changing a single bit of the result.
//!
//! Each element's terms (its SVD, stress and 12x12 Hessian) are a pure function of the
//! element, so threads compute them into a vector in element order, and one thread sums
//! them in that order: the floating-point sums are the same whatever the thread count, and
//! a seeded run stays bit-identical across machines. The sparse factorisation stays on one
//! thread: at the scenes' size (a factor of about a million entries) faer's parallel
//! factorisation was slower (the insertion's moving phase took 21.7-25.2 s on two threads
//! against 14.2 s on one).

use std::sync::atomic::{AtomicUsize, Ordering};

static THREADS: AtomicUsize = AtomicUsize::new(1);

/// The most threads any command takes (`--threads`, for a simulation or for a benchmark's
/// seeds). More than four gain a simulation nothing (`available`), but a Slurm task's CPUs
/// may be passed on as they are.
pub const MAX_THREADS: u64 = 256;

/// Below this many items a second thread costs more than it saves.
const MIN_PER_THREAD: usize = 256;

/// Sets the threads per-element work may use, process-wide (every solver entry point calls
/// this with its options' count).
pub fn set_threads(threads: usize) {
    THREADS.store(threads.max(1), Ordering::Relaxed);
}

/// The machine's cores, up to four (the element terms are summed on one thread, which bounds
/// what more threads would gain): for callers that want speed and may take the cores.
pub fn available() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
}

pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// `(0..n).map(f).collect()`, on up to `threads()` threads, in order.
pub fn map<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = threads().min(n / MIN_PER_THREAD).max(1);
    if threads == 1 {
        return (0..n).map(f).collect();
    }
    let chunk = n.div_ceil(threads);
    std::thread::scope(|s| {
        let f = &f;
        let rest: Vec<_> = (1..threads)
            .map(|k| s.spawn(move || (k * chunk..((k + 1) * chunk).min(n)).map(f).collect::<Vec<T>>()))
            .collect();
        let mut out: Vec<T> = Vec::with_capacity(n);
        out.extend((0..chunk).map(f));
        for h in rest {
            match h.join() {
                Ok(part) => out.extend(part),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_keeps_the_order_on_any_thread_count() {
        let f = |k: usize| (k as f64).sqrt().sin();
        let one: Vec<f64> = (0..10_007).map(f).collect();
        for threads in [1, 2, 3, 8] {
            set_threads(threads);
            assert_eq!(map(10_007, f), one, "{threads} threads");
        }
        set_threads(1);
    }
}
