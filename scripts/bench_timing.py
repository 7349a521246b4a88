"""Timing shared by the PyTorch benchmark scripts, as the Rust benches time
(`facetalk_bench_support::median_seconds`)."""
import statistics
import time


def median_seconds(repeats, run):
    """Median wall time of `repeats` calls after one warm-up, with the last output."""
    out = run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out
