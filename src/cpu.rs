//! CPU time of the calling thread. The pipeline's worker threads log theirs at debug level
//! when they end (`RINSPIPE_LOG=debug`), which is how the benchmarks see where the time of a
//! multi-threaded stage goes without a profiler.

/// CPU seconds the calling thread has used (user + system; 0 where the clock is unavailable).
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0.0;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_busy_thread_uses_cpu_time_and_an_idle_one_hardly_any() {
        // Spin until 30 ms of this thread's CPU time have passed (a loaded machine gives it less
        // than its wall time): a clock that does not count a busy thread never gets there.
        let t0 = super::thread_cpu_s();
        let mut x = 0u64;
        let start = std::time::Instant::now();
        while super::thread_cpu_s() - t0 < 0.03 && start.elapsed().as_secs() < 20 {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let busy = super::thread_cpu_s() - t0;
        let idle = std::thread::spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(50));
            super::thread_cpu_s()
        })
        .join()
        .unwrap();
        assert!(busy > 0.02, "busy thread: {busy} s");
        assert!(idle < 0.02, "sleeping thread: {idle} s");
    }
}
