"""How many threads the pipeline's own thread pools may use.

The reconstruction splits joints and frame chunks over a few threads (numpy
releases the GIL in the array work). When a scheduler already runs one task
per core (``sportspose batch`` on Dask), those threads only contend, so the
budget can be set for a process: ``SPORTSPOSE_THREADS=1``.
"""
import os

THREADS_ENV = "SPORTSPOSE_THREADS"


def thread_budget():
    """``$SPORTSPOSE_THREADS`` if it is a positive integer, else the CPUs this process may run on."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if value.isdigit() and int(value) >= 1:
        return int(value)
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
