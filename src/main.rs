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
/// So does `reconstruct --drop-windows`, which makes each window beside the alignment of the one
/// before (most likely, the memory one of them freed and kept did not serve the other): its peak was
/// 434–557 MB with it kept against 360–434 MB without, at the same speed. Call it before any other
/// thread exists.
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
