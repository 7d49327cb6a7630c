"""The temporal shortest path (paper Eq. 1) against brute force and a plain float64 Viterbi, segments,
node costs, blocks, and the frames it lets go of."""
import itertools

import numpy as np
import pytest
from path_reference import reference_path

from sportspose.pipeline.reconstruction.temporal_path import PathStream, path_cost
from sportspose.protocols.errors import InputError


def shortest_path(points, valid, *, node_cost=None, block=None):
    """The streamed path fed ``block`` frames at a time (default: all at once)."""
    stream = PathStream(*np.shape(valid))
    block = block or max(len(points), 1)
    for b in range(0, len(points), block):
        stream.advance(points[b:b + block], valid[b:b + block],
                       node_cost=None if node_cost is None else node_cost[b:b + block])
    return stream.finish()


def _brute(points, valid, node_cost=None):
    """Least total cost per joint by enumerating every path (one segment)."""
    n_frames, n_joints, n_cand, _ = points.shape
    best = np.full(n_joints, np.inf)
    for j in range(n_joints):
        options = [np.flatnonzero(valid[t, j]) for t in range(n_frames)]
        for combo in itertools.product(*options):
            p = points[np.arange(n_frames), j, combo]
            cost = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
            if node_cost is not None:
                cost += node_cost[np.arange(n_frames), j, combo].sum()
            best[j] = min(best[j], cost)
    return best


def test_hand_made_graph():
    # Joint 0: the still candidate 0 is best; a jump to candidate 1 costs more.
    pts = np.zeros((3, 1, 2, 3))
    pts[:, 0, 0] = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    pts[:, 0, 1] = [[0, 50, 0], [100, 0, 0], [2, 40, 0]]
    valid = np.ones((3, 1, 2), bool)
    np.testing.assert_array_equal(shortest_path(pts, valid)[:, 0], [0, 0, 0])
    # Make candidate 0 of frame 1 invalid: the path must go through candidate 1 and
    # then return to the nearer candidate of frame 2.
    valid[1, 0, 0] = False
    np.testing.assert_array_equal(shortest_path(pts, valid)[:, 0], [0, 1, 0])


@pytest.mark.parametrize("seed", range(6))
def test_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n_frames, n_joints, n_cand = 5, 3, 4
    pts = rng.normal(0, 100, (n_frames, n_joints, n_cand, 3)) + rng.normal(0, 1000, (1, n_joints, 1, 3))
    valid = rng.random((n_frames, n_joints, n_cand)) > 0.3
    valid[:, :, 0] = True
    node = rng.uniform(0, 50, valid.shape) if seed % 2 else None
    choice = shortest_path(pts, valid, node_cost=node)
    assert (choice >= 0).all()
    assert valid[np.arange(n_frames)[:, None], np.arange(n_joints), choice].all()
    np.testing.assert_allclose(path_cost(pts, choice, node_cost=node), _brute(pts, valid, node), rtol=1e-5)


def test_far_from_origin_keeps_precision():
    # float32 distances are taken about each frame's centre: 1 mm steps at 5 m still resolve.
    pts = np.zeros((4, 1, 2, 3)) + 5000.0
    pts[:, 0, 0, 0] += [0, 1.0, 2.0, 3.0]          # steady 1 mm steps
    pts[:, 0, 1, 0] += [0, 1.5, 1.4, 3.0]          # 1.5 + 0.1 + 1.6 = 3.2 > 3.0
    choice = shortest_path(pts, np.ones((4, 1, 2), bool))
    np.testing.assert_array_equal(choice[:, 0], [0, 0, 0, 0])


def test_frames_without_candidates_split_the_path():
    rng = np.random.default_rng(9)
    pts = rng.normal(0, 100, (7, 2, 3, 3))
    valid = np.ones((7, 2, 3), bool)
    valid[3, 0] = False                    # joint 0: segments 0-2 and 4-6
    choice = shortest_path(pts, valid)
    assert choice[3, 0] == -1 and (choice[:, 1] >= 0).all() and (np.delete(choice[:, 0], 3) >= 0).all()
    # Each segment is the optimum of that segment alone.
    for seg in (slice(0, 3), slice(4, 7)):
        alone = shortest_path(pts[seg, :1], valid[seg, :1])
        np.testing.assert_allclose(path_cost(pts[seg, :1], choice[seg, :1]), path_cost(pts[seg, :1], alone))
    assert (shortest_path(pts, np.zeros_like(valid)) == -1).all()


def test_node_cost_pulls_the_path():
    pts = np.zeros((3, 1, 2, 3))
    pts[:, 0, 1] = [[0, 0, 10], [0, 0, 10], [0, 0, 10]]    # equally still, 10 mm away
    valid = np.ones((3, 1, 2), bool)
    node = np.zeros((3, 1, 2))
    node[:, 0, 0] = 20.0                                   # but candidate 0 costs 20 mm per frame
    np.testing.assert_array_equal(shortest_path(pts, valid, node_cost=node)[:, 0], [1, 1, 1])
    np.testing.assert_array_equal(shortest_path(pts, valid)[:, 0] >= 0, [True, True, True])


def test_shape_errors_are_named():
    with pytest.raises(InputError, match=r"points has shape \(3, 2, 3\)"):
        PathStream(3, 2, 3).advance(np.zeros((3, 2, 3)), np.zeros((3, 2), bool))
    with pytest.raises(InputError, match="node_cost has shape"):
        shortest_path(np.zeros((3, 1, 2, 3)), np.ones((3, 1, 2), bool), node_cost=np.zeros((3, 2)))


def test_long_sequence_with_gaps_matches_plain_dp():
    # Longer than the forward pass's frame chunks and big enough to split joints
    # over threads; gaps of one and several frames; sparse validity.
    rng = np.random.default_rng(11)
    n_frames, n_joints, n_cand = 200, 5, 60
    walk = np.cumsum(rng.normal(0, 5, (n_frames, n_joints, 1, 3)), axis=0) + [2000.0, -1500.0, 900.0]
    pts = walk + rng.normal(0, 30, (n_frames, n_joints, n_cand, 3))
    valid = rng.random((n_frames, n_joints, n_cand)) > 0.6
    valid[63:66, 0] = False              # a gap across the first chunk boundary
    valid[128, 1] = False                # a one-frame gap at the second
    valid[0, 2] = False                  # a joint that starts late
    valid[-1, 3] = False                 # and one that ends early
    node = rng.uniform(0, 40, valid.shape)
    for cost in (None, node):
        choice = shortest_path(pts, valid, node_cost=cost)
        has = valid.any(axis=2)
        np.testing.assert_array_equal(choice >= 0, has)
        assert valid[np.nonzero(has) + (choice[has],)].all()
        _, ref = reference_path(pts, valid, cost)
        np.testing.assert_allclose(path_cost(pts, choice, node_cost=cost), ref, rtol=1e-6)


def test_reference_is_the_optimum():
    # The float64 reference the other tests compare against, itself against brute force.
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        pts = rng.normal(0, 50, (5, 2, 4, 3))
        valid = rng.random((5, 2, 4)) > 0.3
        valid[:, :, 0] = True
        node = rng.uniform(0, 30, valid.shape)
        choice, cost = reference_path(pts, valid, node)
        np.testing.assert_allclose(cost, _brute(pts, valid, node), rtol=1e-12)
        np.testing.assert_allclose(path_cost(pts, choice, node_cost=node), cost, rtol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_streamed_path_matches_the_reference(seed):
    # Segments (frames without candidates), varying counts of valid candidates (so the
    # compaction width grows between blocks), node costs or none, blocks of 1 frame to all.
    rng = np.random.default_rng(seed)
    n_frames = int(rng.integers(2, 400))
    n_joints, n_cand = int(rng.integers(1, 7)), int(rng.integers(1, 60))
    pts = rng.normal(0, 30, (n_frames, n_joints, n_cand, 3)) \
        + np.cumsum(rng.normal(0, 5, (n_frames, n_joints, 1, 3)), axis=0) + 3000.0
    valid = rng.random(pts.shape[:-1]) > rng.uniform(0.0, 0.9)
    valid[rng.random((n_frames, n_joints)) < 0.05] = False
    valid[: n_frames // 2, :, n_cand // 2:] = False       # fewer candidates in the first half
    pts[~valid] = np.nan                                   # invalid candidates may be NaN
    node = rng.uniform(0, 20, valid.shape) if seed % 2 else None
    ref, ref_cost = reference_path(pts, valid, node)
    for block in (1, 13, 128, n_frames):
        choice = shortest_path(pts, valid, node_cost=node, block=block)
        np.testing.assert_array_equal(choice >= 0, ref >= 0)
        assert valid[np.nonzero(choice >= 0) + (choice[choice >= 0],)].all()
        # The same optimum (float32 distances: 1e-5); the same choices but where two paths tie.
        np.testing.assert_allclose(path_cost(pts, choice, node_cost=node), ref_cost, rtol=1e-5)
        assert (choice != ref).mean() < 0.01


def test_decided_frames_are_let_go():
    # A long trial whose candidates follow one motion: the survivors meet within a few frames,
    # so the stream holds the back-pointers of about one block, not of the trial.
    rng = np.random.default_rng(3)
    n_frames, n_joints, n_cand = 3000, 3, 20
    walk = np.cumsum(rng.normal(0, 5, (n_frames, n_joints, 1, 3)), axis=0)
    pts = walk + rng.normal(0, 20, (n_frames, n_joints, n_cand, 3))
    valid = rng.random(pts.shape[:-1]) > 0.2
    node = rng.uniform(0, 30, valid.shape)
    stream = PathStream(n_frames, n_joints, n_cand)
    for b in range(0, n_frames, 100):
        stream.advance(pts[b:b + 100], valid[b:b + 100], node_cost=node[b:b + 100])
        assert len(stream._blocks) <= 2
    choice = stream.finish()
    assert stream.peak_frames <= 200
    _, ref_cost = reference_path(pts, valid, node)
    np.testing.assert_allclose(path_cost(pts, choice, node_cost=node), ref_cost, rtol=1e-5)


def test_survivors_that_never_meet_keep_every_frame():
    # Two equally good tracks 1 m apart: each candidate's best predecessor is on its own track,
    # so nothing can be decided before the end; the stream keeps everything and still finds the
    # best path (the track whose node costs sum lower, decided only by the last frames).
    n_frames = 600
    pts = np.zeros((n_frames, 1, 2, 3))
    pts[:, 0, 1, 0] = 1000.0
    node = np.zeros((n_frames, 1, 2))
    node[-5:, 0, 0] = 1.0                                  # track 1 wins, but only at the end
    choice = shortest_path(pts, np.ones((n_frames, 1, 2), bool), node_cost=node, block=50)
    np.testing.assert_array_equal(choice[:, 0], 1)
    stream = PathStream(n_frames, 1, 2)
    for b in range(0, n_frames, 50):
        stream.advance(pts[b:b + 50], np.ones((50, 1, 2), bool), node_cost=node[b:b + 50])
    assert stream.peak_frames == n_frames
    np.testing.assert_array_equal(stream.finish()[:, 0], 1)


def test_streamed_path_stores_small_predecessors():
    rng = np.random.default_rng(0)
    for n_cand, dtype in ((120, np.uint8), (300, np.int16)):
        stream = PathStream(10, 2, n_cand)
        stream.advance(rng.normal(size=(4, 2, n_cand, 3)), np.ones((4, 2, n_cand), bool))
        pred = stream._blocks[0][1]
        assert pred.dtype == dtype and pred.shape == (4, 2, n_cand)


def test_streamed_path_bad_input():
    stream = PathStream(4, 1, 2)
    with pytest.raises(InputError, match=r"points has shape \(3, 2, 2, 3\).*expected \(n, 1, 2, 3\)"):
        stream.advance(np.zeros((3, 2, 2, 3)), np.ones((3, 2, 2), bool))
    with pytest.raises(InputError, match="at most 4 frames left"):
        stream.advance(np.zeros((5, 1, 2, 3)), np.ones((5, 1, 2), bool))
    with pytest.raises(InputError, match=r"node_cost has shape \(2, 1\)"):
        stream.advance(np.zeros((2, 1, 2, 3)), np.ones((2, 1, 2), bool), node_cost=np.zeros((2, 1)))
    stream.advance(np.zeros((2, 1, 2, 3)), np.ones((2, 1, 2), bool))
    with pytest.raises(InputError, match="2 frames were given but the path was set up for 4"):
        stream.finish()


@pytest.mark.parametrize("seed", range(6))
def test_beam_path_is_the_shortest_through_the_beam(seed):
    # A beam of K: the exact shortest path over each frame's K candidates of least node cost
    # (the reference Viterbi given only those as valid), whatever the blocks; no candidate
    # outside the beam is ever chosen; a beam no narrower than the candidates changes nothing.
    rng = np.random.default_rng(100 + seed)
    n_frames, n_joints, n_cand = int(rng.integers(20, 300)), int(rng.integers(1, 5)), int(rng.integers(8, 60))
    pts = rng.normal(0, 30, (n_frames, n_joints, n_cand, 3)) \
        + np.cumsum(rng.normal(0, 5, (n_frames, n_joints, 1, 3)), axis=0) + 3000.0
    valid = rng.random(pts.shape[:-1]) > rng.uniform(0.0, 0.6)
    valid[rng.random((n_frames, n_joints)) < 0.05] = False
    pts[~valid] = np.nan
    node = rng.uniform(0, 40, valid.shape)
    beam = int(rng.integers(2, n_cand))
    rank = np.argsort(np.argsort(np.where(valid, node, np.inf), axis=2, kind="stable"), axis=2)
    in_beam = valid & (rank < beam)
    ref, ref_cost = reference_path(pts, in_beam, node)
    for block in (1, 17, n_frames):
        stream = PathStream(n_frames, n_joints, n_cand, beam=beam)
        for b in range(0, n_frames, block):
            stream.advance(pts[b:b + block], valid[b:b + block], node_cost=node[b:b + block])
        choice = stream.finish()
        np.testing.assert_array_equal(choice >= 0, ref >= 0)
        assert in_beam[np.nonzero(choice >= 0) + (choice[choice >= 0],)].all()
        np.testing.assert_allclose(path_cost(pts, choice, node_cost=node), ref_cost, rtol=1e-5)
        assert stream.width == min(beam, int(valid.sum(axis=2).max()))   # the layers: the beam
    wide = PathStream(n_frames, n_joints, n_cand, beam=n_cand)
    wide.advance(pts, valid, node_cost=node)
    np.testing.assert_array_equal(wide.finish(), shortest_path(pts, valid, node_cost=node))
    with pytest.raises(InputError, match="beam is -1"):
        PathStream(3, 1, 2, beam=-1)
