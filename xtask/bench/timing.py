"""The timing every peer script of `cargo xtask bench` uses (imported from the scripts' folder),
and `python -m oneocc_ref.bench_peer` too (the peer of `oneocc bench`)."""

import statistics
import time


def median_ms(fn, runs, warmup=1):
    """Median wall time of `fn()` over `runs` calls after `warmup` calls, in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)
