//! The `talo` binary: parse, call the library, print, map errors to exit codes (DESIGN.md §2).

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}

/// Lets glibc's allocator reuse the memory talo frees instead of handing it back to the kernel,
/// for the commands that read the windows one after another (`reconstruct`, `export`). By default
/// glibc maps every block above a threshold (at most 32 MB) afresh and returns freed memory at
/// the top of its heap, so each window's pointmaps (tens of MB, one set per window) were faulted
/// in and zeroed page by page again: on this project's machines that was a third of a
/// re-alignment's time (BENCHMARKS.md), for about 30 MB more peak memory. `eval`, which grows
/// large buffers once, keeps the defaults: with the memory kept, its peak rose from 1.4 to 2.1 GB.
/// So does `reconstruct --drop-windows` ([`one_arena_per_core`]). Call it before any other thread
/// exists.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    const LIMIT: libc::c_int = 1 << 30;
    // SAFETY: mallopt only sets two thresholds of the allocator, called before any other thread
    // exists; a value it refuses leaves that threshold as it was.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, LIMIT);
        libc::mallopt(libc::M_TRIM_THRESHOLD, LIMIT);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

/// Limits glibc's allocator to one arena per core (its default allows eight), for `reconstruct
/// --drop-windows`, which makes each window on one thread while the alignment of the one before
/// runs on others: with an arena to each thread, the memory one freed did not serve the next, and
/// the peak grew with the drive's length, 363 → 410 MB from 20 to 160 frames, against 333–351 MB
/// with an arena per core (BENCHMARKS.md). With the freed memory also kept, as for the other
/// runs, it was 357–408 MB, no faster beyond noise. Call it before any other thread exists.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn one_arena_per_core() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    // SAFETY: mallopt only sets the allocator's arena limit, called before any other thread
    // exists; a value it refuses leaves the limit as it was.
    unsafe {
        libc::mallopt(
            libc::M_ARENA_MAX,
            cores.min(libc::c_int::MAX as usize) as libc::c_int,
        );
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn one_arena_per_core() {}
