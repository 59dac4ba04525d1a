"""The timing every peer script of `cargo xtask bench` uses (imported from the scripts' folder)."""

import statistics
import time


def median_ms(fn, runs):
    """Median wall time of `fn()` over `runs` calls after one warm-up call, in milliseconds."""
    fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)
