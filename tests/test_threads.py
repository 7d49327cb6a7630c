"""The pipeline's threads (pipeline/threads.py) and the reconstruction on them: same results, bounded work in flight."""
import threading
import time

import numpy as np
import pytest

from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, memory_estimate, reconstruct_trial
from sportspose.pipeline.threads import in_background, ordered_map
from sportspose.qa.synth import synth_trial
from sportspose.qa.synth.detector import DetectorErrors


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_ordered_map_keeps_order_and_bounds_the_work_in_flight(threads):
    running, most = [0], [0]
    lock = threading.Lock()

    def work(i):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.01 * (i % 3))            # later items may finish first
        with lock:
            running[0] -= 1
        return i * i

    assert list(ordered_map(work, range(12), threads=threads)) == [i * i for i in range(12)]
    assert most[0] <= threads


def test_ordered_map_raises_the_items_error_in_order():
    def work(i):
        if i == 3:
            raise ValueError("item 3")
        return i

    got = []
    with pytest.raises(ValueError, match="item 3"):
        for x in ordered_map(work, range(6), threads=2):
            got.append(x)
    assert got == [0, 1, 2]


@pytest.mark.parametrize("threads", [1, 2])
def test_in_background_gives_the_result_or_the_error(threads):
    calls = []
    get = in_background(lambda: calls.append(1) or 42, threads=threads)
    assert get() == 42 and get() == 42 and calls == [1]
    bad = in_background(lambda: 1 / 0, threads=threads)
    with pytest.raises(ZeroDivisionError):
        bad()


@pytest.mark.parametrize("kw", [{}, {"path_beam": 0}, {"method": "best-subset"}, {"chunk_frames": 37}])
def test_reconstruction_does_not_depend_on_the_threads(kw):
    tr = synth_trial("jump", seed=5, n_frames=200, errors=DetectorErrors.harsh())
    params = ReconstructionParams(**kw)
    one = reconstruct_trial(tr.keypoints2d, tr.rig, fps=tr.fps, params=params, threads=1)
    two = reconstruct_trial(tr.keypoints2d, tr.rig, fps=tr.fps, params=params, threads=2)
    for name in ("joints", "subsets", "reprojection_error", "n_views", "unsmoothed"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    assert one.noise == two.noise and one.log == two.log


def test_memory_estimate_counts_the_blocks_in_flight():
    one, n = memory_estimate(9000, 7, threads=1)
    two, _ = memory_estimate(9000, 7, threads=2)
    assert n == 120 and one < two < 3.2 * one
