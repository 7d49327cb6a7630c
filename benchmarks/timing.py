"""Timing helpers shared by the benchmark scripts (run them from benchmarks/ or with it on sys.path)."""
import time
from collections.abc import Callable

import numpy as np


def median_time(fn: Callable[[], object], runs: int) -> float:
    """The median wall time, s, of ``runs`` calls of ``fn``."""
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))
