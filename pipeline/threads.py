"""How many threads the pipeline's own work may use, and the two ways it uses more than one.

When a scheduler already runs one task per core (``sportspose batch`` on
Dask), a task's own threads only contend, so the budget can be set for a
process: ``SPORTSPOSE_THREADS=1``. The detectors' onnxruntime sessions read
it, and so does the reconstruction: with two or more threads it estimates the
trial's noise (:func:`in_background`) and computes the next blocks'
candidates (:func:`ordered_map`) while the temporal path sweeps, and refines
independent blocks side by side. numpy releases the GIL inside its array
operations, which is where the time goes; the results do not depend on the
thread count.
"""
import os
import queue
import threading
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar, cast

THREADS_ENV = "SPORTSPOSE_THREADS"

T = TypeVar("T")
R = TypeVar("R")


def thread_budget() -> int:
    """``$SPORTSPOSE_THREADS`` if it is a positive integer, else the CPUs this process may run on."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if value.isdigit() and int(value) >= 1:
        return int(value)
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def ordered_map(func: Callable[[T], R], items: Iterable[T], *, threads: int) -> Iterator[R]:
    """``map(func, items)`` on up to ``threads`` threads, results in order, at most ``threads``
    items in flight (``threads`` < 2: plain ``map``)."""
    if threads < 2:
        yield from map(func, items)
        return
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="sportspose") as pool:
        pending = []
        for item in items:
            pending.append(pool.submit(func, item))
            if len(pending) >= threads:
                yield pending.pop(0).result()
        for fut in pending:
            yield fut.result()


def in_background(func: Callable[[], R], *, threads: int) -> Callable[[], R]:
    """Start ``func()`` in a thread of its own (``threads`` >= 2) and return a getter of its result,
    which waits for it and raises what it raised; with ``threads`` < 2 the getter calls ``func``
    once, at the first get."""
    if threads < 2:
        done: list[R] = []

        def get_now() -> R:
            if not done:
                done.append(func())
            return done[0]
        return get_now
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sportspose-bg")
    future = pool.submit(func)
    pool.shutdown(wait=False)            # the thread ends with func
    return future.result


def prefetch(items: Iterable[T], *, depth: int = 2) -> Generator[T, None, None]:
    """``items`` produced in a thread of their own, up to ``depth`` ahead of the consumer.

    Detection decodes the next frame of every camera while the model runs on this one
    (OpenCV and onnxruntime both release the GIL). What the producer raises is raised
    here, in order; when the consumer stops early the producer stops and its iterator is
    closed (so a reader's ``finally`` runs). ``depth`` < 1: plain iteration.
    """
    if depth < 1:
        yield from items
        return
    slots: queue.Queue[tuple[int, object]] = queue.Queue(maxsize=depth)
    stop = threading.Event()
    item, error, end = 0, 1, 2

    def put(kind: int, value: object) -> bool:
        while not stop.is_set():
            try:
                slots.put((kind, value), timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        it = iter(items)
        try:
            for value in it:
                if not put(item, value):
                    return
            put(end, None)
        except BaseException as exc:  # handed to the consumer, raised there
            put(error, exc)
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=produce, name="sportspose-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            kind, value = slots.get()
            if kind == end:
                return
            if kind == error:
                assert isinstance(value, BaseException)
                raise value
            yield cast(T, value)
    finally:
        stop.set()
        worker.join()
