"""Weighted DLT of every camera subset, camera dropping (paper Fig. 2)."""
from math import comb

import cv2
import numpy as np
import pytest

from sportspose.pipeline.reconstruction.triangulation import (
    bitmask_cameras,
    camera_subsets,
    iter_candidates,
    select_cameras,
    subset_bitmasks,
    triangulate_candidates,
    triangulate_weighted,
)
from sportspose.qa.synth import make_rig


@pytest.fixture(scope="module")
def rig():
    return make_rig(seed=3)


def _scene(rig, n=50, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-800, -800, 100], [800, 800, 1900], (n, 3))
    pix = rig.project(X)                                   # (n, C, 2)
    xy = rig.undistort(pix)                                # (n, C, 2)
    return X, pix, xy


def test_subset_count_is_120_for_7_cameras():
    s = camera_subsets(7)
    assert s.shape == (120, 7) == (sum(comb(7, k) for k in range(2, 8)), 7)
    assert len({tuple(r) for r in s}) == 120 and s.sum(axis=1).min() == 2 and s[-1].all()
    assert camera_subsets(4, min_size=3).shape == (5, 4)


def test_bitmasks_round_trip():
    s = camera_subsets(5)
    bits = subset_bitmasks(s)
    assert len(set(bits.tolist())) == len(s)
    np.testing.assert_array_equal(bitmask_cameras(bits, 5), s)
    assert subset_bitmasks(np.array([[True, False, True]]))[0] == 0b101


def test_dlt_recovers_exact_points(rig):
    X, _, xy = _scene(rig)
    rec = triangulate_weighted(xy, np.ones((X.shape[0], len(rig))), rig.extrinsics)
    assert np.abs(rec - X).max() < 1e-6


def test_two_camera_dlt_matches_opencv(rig):
    X, _, xy = _scene(rig, n=30, seed=1)
    P = rig.extrinsics[[1, 4]]
    ours = triangulate_weighted(xy[:, [1, 4]], np.ones((30, 2)), P)
    hom = cv2.triangulatePoints(P[0], P[1], xy[:, 1].T.copy(), xy[:, 4].T.copy())
    theirs = (hom[:3] / hom[3]).T
    assert np.abs(ours - theirs).max() < 1e-6 and np.abs(ours - X).max() < 1e-6


def test_weighted_dlt_matches_explicit_least_squares(rig):
    # Noisy observations: compare with lstsq of the confidence-scaled rows, built independently.
    X, _, xy = _scene(rig, n=5, seed=2)
    rng = np.random.default_rng(5)
    xy = xy + rng.normal(0, 2e-3, xy.shape)
    w = rng.uniform(0.2, 1.0, (5, len(rig)))
    ours = triangulate_weighted(xy, w, rig.extrinsics)
    for i in range(5):
        rows = []
        for c, P in enumerate(rig.extrinsics):
            x, y = xy[i, c]
            rows += [w[i, c] * (x * P[2] - P[0]), w[i, c] * (y * P[2] - P[1])]
        A = np.array(rows)
        sol = np.linalg.lstsq(A[:, :3], -A[:, 3], rcond=None)[0]
        np.testing.assert_allclose(ours[i], sol, atol=1e-6)
    assert np.abs(ours - X).max() < 50


def test_zero_weight_and_nan_leave_a_camera_out(rig):
    X, _, xy = _scene(rig, n=4, seed=3)
    obs = xy.copy()
    obs[:, 0] += 0.3                       # camera 0 is garbage ...
    w = np.ones((4, len(rig)))
    w[:, 0] = 0.0                          # ... but weighted out
    obs[:, 1] = np.nan                     # camera 1 unseen
    rec = triangulate_weighted(obs, w, rig.extrinsics)
    assert np.abs(rec - X).max() < 1e-6
    only_one = np.zeros((4, len(rig)))
    only_one[:, 2] = 1
    assert np.isnan(triangulate_weighted(obs, only_one, rig.extrinsics)).all()


def test_camera_dropping_per_fig2():
    conf = np.array([[0.9, 0.2, 0.95, 0.1, 0.3, 0.8, 0.7],   # 3 below 0.5: drop the 2 lowest (3, 1)
                     [0.9, 0.4, 0.95, 0.9, 0.9, 0.8, 0.7],   # 1 below: drop it
                     [0.9, 0.9, 0.95, 0.9, 0.9, 0.8, 0.7],   # none below: keep all
                     [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0]])   # seen by 3 only: keep min_cameras=2
    seen = np.ones_like(conf, dtype=bool)
    seen[3, 3:] = False
    kept = select_cameras(conf, seen, threshold=0.5, max_dropped=2, min_cameras=2)
    np.testing.assert_array_equal(kept[0], [1, 0, 1, 0, 1, 1, 1])
    np.testing.assert_array_equal(kept[1], [1, 0, 1, 1, 1, 1, 1])
    assert kept[2].all()
    np.testing.assert_array_equal(kept[3], [0, 1, 1, 0, 0, 0, 0])
    none = select_cameras(conf, seen, threshold=0.5, max_dropped=0)
    np.testing.assert_array_equal(none, seen)


def test_candidates_exact_and_invalid_where_camera_dropped(rig):
    X, _, xy = _scene(rig, n=6, seed=4)
    n_c = len(rig)
    xy_f = xy[None]                                            # (1, J=6, C, 2)
    conf = np.ones((1, 6, n_c))
    active = np.ones((1, 6, n_c), dtype=bool)
    active[0, 0, 2] = False
    focal = np.array([c.matrix[0, 0] for c in rig])
    cand = triangulate_candidates(xy_f, conf, active, rig.extrinsics, focal, chunk_frames=1)
    assert cand.points.shape == (1, 6, 120, 3)
    uses2 = cand.subsets[:, 2]
    assert not cand.valid[0, 0, uses2].any() and cand.valid[0, 0, ~uses2].all() and cand.valid[0, 1:].all()
    ok = cand.valid[0]
    assert np.abs(cand.points[0][ok] - np.repeat(X[:, None], 120, 1)[ok]).max() < 1e-6
    assert cand.error[0][ok].max() < 1e-3  # px, float32 scoring
    assert np.isinf(cand.error[0][~ok]).all() and np.isnan(cand.points[0][~ok]).all()


def test_candidate_error_is_mean_pixel_distance(rig):
    # One camera's observation displaced by 5 px in the ideal image: 2-camera subsets
    # containing it reproject with mean error of 2.5 px... up to the triangulation's share.
    X, _, xy = _scene(rig, n=1, seed=6)
    f0 = rig[0].matrix[0, 0]
    xy = xy.copy()
    xy[0, 0, 0] += 5.0 / f0
    xy_f = xy[None]                                             # (1, J=1, C, 2)
    focal = np.full(len(rig), f0)
    cand = triangulate_candidates(xy_f, np.ones((1, 1, len(rig))), np.ones((1, 1, len(rig)), bool),
                                  rig.extrinsics, focal)
    without0 = ~cand.subsets[:, 0]
    assert cand.error[0, 0, without0].max() < 1e-3
    assert (cand.error[0, 0, ~without0] > 0.1).all() and (cand.error[0, 0, ~without0] < 5.0).all()


def test_candidate_blocks_are_the_whole_trials_candidates(rig):
    # 23 frames of 5 joints, some cameras unseen or dropped: blocks of 2 chunks of
    # 3 frames (the last block short) hold exactly the values of one whole-trial call.
    rng = np.random.default_rng(8)
    X = rng.uniform([-800, -800, 100], [800, 800, 1900], (23 * 5, 3))
    xy = rig.undistort(rig.project(X)).reshape(23, 5, len(rig), 2)
    xy = xy + rng.normal(0, 1e-3, xy.shape)
    conf = rng.uniform(0.2, 1.0, (23, 5, len(rig)))
    active = rng.random(conf.shape) > 0.3
    xy[~active & (rng.random(conf.shape) > 0.5)] = np.nan
    focal = np.array([c.matrix[0, 0] for c in rig])
    whole = triangulate_candidates(xy, conf, active, rig.extrinsics, focal, chunk_frames=3)
    seen = []
    for start, cand in iter_candidates(xy, conf, active, rig.extrinsics, focal, chunk_frames=3,
                                       block_chunks=2):
        seen.append(start)
        n = cand.points.shape[0]
        np.testing.assert_array_equal(cand.valid, whole.valid[start:start + n])
        np.testing.assert_array_equal(cand.points, whole.points[start:start + n])
        np.testing.assert_array_equal(cand.error, whole.error[start:start + n])
    assert seen == list(range(0, 23, 6))
    assert whole.valid.any() and not whole.valid.all()
