//! What the workspace's benchmarks share: their flags, median wall time, the CPU's name for
//! every table, and the `facetalk` binary's allocator policy, so a benchmark measures what the
//! binary runs.

// The binary's own source file, compiled here too: one copy of the policy, owned by the binary.
#[path = "../../facetalk-cli/src/alloc.rs"]
mod alloc;

use std::str::FromStr;
use std::time::Instant;

/// The value after `--name` on the benchmark's command line, or `default`. Benchmarks are run
/// by hand; a value that does not parse stops them with a message naming the flag.
pub fn bench_arg<T: FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    match args
        .iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
    {
        Some(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("{name}: cannot parse {v:?}")),
        None => default,
    }
}

/// The allocator policy of the `facetalk` binary (its `alloc::reuse_freed_memory`), unless
/// `--default-allocator` is on the command line (to measure what it changes). Prints which.
pub fn bench_allocator() {
    if std::env::args().any(|a| a == "--default-allocator") {
        println!("allocator: glibc defaults (--default-allocator)");
    } else {
        alloc::reuse_freed_memory();
        println!("allocator: freed memory kept for reuse (as the facetalk binary)");
    }
}

/// Median wall time in seconds of `repeats` runs of `f`, after one warm-up run.
pub fn median_seconds(repeats: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// The CPU model and its SIMD extensions of note (from /proc/cpuinfo), for benchmark tables:
/// machines differ from run to run, so every table names its CPU.
pub fn cpu_description() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split(':').nth(1))
            .map(|v| v.trim().to_string())
    };
    let model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let flags = field("flags").unwrap_or_default();
    let have: Vec<&str> = ["avx2", "avx512f", "avx512_bf16", "avx512_fp16", "amx_bf16"]
        .into_iter()
        .filter(|f| flags.split(' ').any(|x| x == *f))
        .collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{model}, {threads} threads, {}", have.join(" "))
}
