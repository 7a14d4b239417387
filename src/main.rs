//! The `rinspipe` binary: parses arguments, runs one verb, maps its outcome to an exit code.

mod cli;

fn main() {
    keep_freed_memory();
    rinspipe::dataset::atomic::remove_temporaries_on_interrupt();
    std::process::exit(cli::main());
}

/// Lets glibc's malloc reuse freed batches instead of returning them to the kernel. The
/// pipeline hands 0.5–4 MB column batches from thread to thread (decoders, writers, modes); by
/// default each is a fresh `mmap` (or a heap trimmed back after it), so every batch's pages
/// were faulted in and zeroed again: 9 % of a direct 72 h seed's CPU in `clear_page_erms` and
/// the page-fault path (BENCHMARKS.md). The price: each malloc arena may keep up to the trim
/// threshold of freed memory resident (measured: +50–120 MB of peak RSS a 72 h seed).
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        // 32 MiB: the most glibc before 2.35 accepts (HEAP_MAX_SIZE / 2); a refused value
        // leaves the defaults alone (setting only the trim threshold would freeze the mmap
        // threshold at its 128 KiB start).
        if libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1 {
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
        }
    }
}
