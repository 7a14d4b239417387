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
/// the page-fault path (BENCHMARKS.md). Peak RSS is what is live at once either way.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}
