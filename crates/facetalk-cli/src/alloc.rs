//! The allocator policy of the project's binaries. Burn's CPU backend allocates a fresh buffer
//! for most op outputs, and glibc returns large freed blocks to the system (a mapping of its own
//! above the mmap threshold, or a heap trim above the trim threshold), so the next op of the
//! same size takes page faults and has its pages zeroed again: a training step of the paper-size
//! diffusion model took ~125,000 minor faults, a tenth of its time in the kernel
//! (docs/benchmarks.md, "The allocator").

/// Serves allocations up to 32 MiB (glibc's largest mmap threshold) from the heap and keeps up
/// to 1 GiB of freed memory there for reuse instead of returning it (`mallopt`; elsewhere
/// nothing). Numerics are untouched. Call once, first thing in `main`.
pub fn reuse_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes glibc's tuning parameters; it is thread-safe and takes plain
    // integers.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
