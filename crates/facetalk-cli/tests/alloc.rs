//! `reuse_freed_memory`: a tensor-sized working set freed and allocated again costs no new page
//! faults (glibc); before it, every round faults its pages in again.

#![cfg(all(target_os = "linux", target_env = "gnu"))]

// The binary's module, compiled into this test (a binary has no library to import it from).
#[path = "../src/alloc.rs"]
mod alloc;

fn minor_faults() -> i64 {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage fills the struct it is given.
    unsafe {
        libc::getrusage(libc::RUSAGE_THREAD, usage.as_mut_ptr());
        usage.assume_init().ru_minflt
    }
}

/// Minor faults of three rounds of 12 buffers of 4 MiB, each written, then all freed (after a
/// first round that warms up whatever the allocator keeps).
fn faults_of_rounds() -> i64 {
    let round = || {
        let buffers: Vec<Vec<f32>> = (0..12).map(|k| vec![k as f32 + 1.0; 1 << 20]).collect();
        std::hint::black_box(&buffers);
    };
    round();
    let before = minor_faults();
    for _ in 0..3 {
        round();
    }
    minor_faults() - before
}

#[test]
fn freed_tensors_are_reused_without_page_faults() {
    let default = faults_of_rounds();
    alloc::reuse_freed_memory();
    let tuned = faults_of_rounds();
    eprintln!("minor faults over three rounds: default {default}, tuned {tuned}");
    // 3 x 48 MiB is 36,864 pages of 4 KiB.
    assert!(default > 18_000, "default {default}");
    assert!(tuned * 20 < default, "default {default}, tuned {tuned}");
}
