"""How many threads the pipeline's own thread pools (today: onnxruntime's, in detection) may use.

When a scheduler already runs one task per core (``sportspose batch`` on
Dask), a task's own threads only contend, so the budget can be set for a
process: ``SPORTSPOSE_THREADS=1``. The reconstruction no longer has a pool
(issue 15: 1 and 2 cores timed the same; it runs on one thread, BLAS
included), so only the detectors' onnxruntime sessions read the budget.
"""
import os

THREADS_ENV = "SPORTSPOSE_THREADS"


def thread_budget() -> int:
    """``$SPORTSPOSE_THREADS`` if it is a positive integer, else the CPUs this process may run on."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if value.isdigit() and int(value) >= 1:
        return int(value)
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
