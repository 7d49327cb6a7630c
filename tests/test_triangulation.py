"""Weighted DLT of every camera subset, camera dropping (paper Fig. 2)."""
from math import comb

import cv2
import numpy as np
import pytest

from sportspose.pipeline.reconstruction.triangulation import (
    bitmask_cameras,
    camera_subsets,
    candidate_generator,
    iter_candidates,
    normal_terms,
    select_cameras,
    subset_bitmasks,
    triangulate_masked,
    triangulate_weighted,
)
from sportspose.protocols.errors import InputError
from sportspose.qa.synth import make_rig


@pytest.fixture(scope="module")
def rig():
    return make_rig(seed=3)


def triangulate_candidates(xy, conf, active, extrinsics, focal, *, block_frames=None, kind="auto",
                           inlier_px=None, error=True):
    """Every frame's candidates, from one pass of the generator over the trial."""
    gen = candidate_generator(xy.shape[2], kind=kind, max_candidates=10**6)
    if gen.kind == "consensus":
        gen = gen.with_threshold(inlier_px, focal)
    blocks = list(iter_candidates(xy, conf, active, extrinsics, focal, generator=gen,
                                  block_frames=block_frames or xy.shape[0], error=error))
    assert len(blocks) == 1
    return blocks[0][1]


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
    cand = triangulate_candidates(xy_f, conf, active, rig.extrinsics, focal)
    assert cand.points.shape == (1, 6, 120, 3)
    uses2 = cand.members[:, 2]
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
    without0 = ~cand.members[:, 0]
    assert cand.error[0, 0, without0].max() < 1e-3
    assert (cand.error[0, 0, ~without0] > 0.1).all() and (cand.error[0, 0, ~without0] < 5.0).all()


def _noisy_trial(rig, n_frames=23, seed=8):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-800, -800, 100], [800, 800, 1900], (n_frames * 5, 3))
    xy = rig.undistort(rig.project(X)).reshape(n_frames, 5, len(rig), 2)
    xy = xy + rng.normal(0, 1e-3, xy.shape)
    conf = rng.uniform(0.2, 1.0, (n_frames, 5, len(rig)))
    active = rng.random(conf.shape) > 0.3
    xy[~active & (rng.random(conf.shape) > 0.5)] = np.nan
    return xy, conf, active, np.array([c.matrix[0, 0] for c in rig])


@pytest.mark.parametrize("kind", ["exhaustive", "consensus"])
def test_candidate_blocks_are_the_whole_trials_candidates(rig, kind):
    # 23 frames of 5 joints, some cameras unseen or dropped: blocks of 6 frames (the last
    # short) hold exactly the values of one whole-trial call.
    xy, conf, active, focal = _noisy_trial(rig)
    whole = triangulate_candidates(xy, conf, active, rig.extrinsics, focal, kind=kind, inlier_px=4.0)
    gen = candidate_generator(len(rig), kind=kind, max_candidates=1000)
    if kind == "consensus":
        gen = gen.with_threshold(4.0, focal)
    seen = []
    for start, cand in iter_candidates(xy, conf, active, rig.extrinsics, focal, generator=gen, block_frames=6,
                                       error=True):
        seen.append(start)
        n = cand.points.shape[0]
        np.testing.assert_array_equal(cand.valid, whole.valid[start:start + n])
        np.testing.assert_array_equal(cand.points, whole.points[start:start + n])
        np.testing.assert_array_equal(cand.error, whole.error[start:start + n])
        if kind == "consensus":
            np.testing.assert_array_equal(cand.members, whole.members[start:start + n])
    assert seen == list(range(0, 23, 6))
    assert whole.valid.any() and not whole.valid.all()
    # Candidates never use an inactive camera.
    members = np.broadcast_to(whole.members, whole.valid.shape + (len(rig),))
    assert not (members & ~active[:, :, None])[whole.valid].any()


def test_masked_dlt_is_the_weighted_dlt_of_those_cameras(rig):
    xy, conf, active, _ = _noisy_trial(rig, n_frames=4)
    terms = normal_terms(xy, np.where(active, conf, 0.0), rig.extrinsics)
    mask = active & (np.random.default_rng(1).random(active.shape) > 0.3)
    ours = triangulate_masked(terms, mask)
    ref = triangulate_weighted(xy, np.where(mask, conf, 0.0), rig.extrinsics)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9, equal_nan=True)
    assert np.isnan(ours[mask.sum(axis=-1) < 2]).all()


def _big_rig(n_cams):
    return make_rig(seed=2, n_cams=n_cams)


def test_consensus_candidates_of_an_exact_scene():
    # Exact detections in 12 cameras: every pair's point is the truth and every camera agrees
    # with it, so each pair grows into the set of all 12, which is kept once.
    rig = _big_rig(12)
    X, _, xy = _scene(rig, n=3, seed=11)
    focal = np.array([c.matrix[0, 0] for c in rig])
    ones = np.ones((1, 3, 12))
    cand = triangulate_candidates(xy[None], ones, ones > 0, rig.extrinsics, focal, inlier_px=2.0)
    assert cand.points.shape == (1, 3, 2 * 66, 3) and cand.members.shape == (1, 3, 132, 12)
    grown = cand.valid[0, :, 66:]
    assert (grown.sum(axis=1) == 1).all()                       # one distinct consensus set per point
    assert cand.members[0, :, 66:][grown].all()                 # of every camera
    assert cand.valid[0, :, :66].all()                          # and every pair
    assert np.abs(cand.points[0][cand.valid[0]] - np.repeat(X[:, None], 132, 1)[cand.valid[0]]).max() < 1e-6


def test_consensus_sets_leave_out_a_wrong_camera():
    # Camera 4 sees the point 60 px away: the pairs without it grow into the 9 others (which
    # agree within 2 px), the pairs with it disagree with everyone and stay pairs.
    rig = _big_rig(10)
    X, _, xy = _scene(rig, n=1, seed=12)
    focal = np.array([c.matrix[0, 0] for c in rig])
    xy = xy.copy()
    xy[0, 4, 0] += 60.0 / focal[4]
    ones = np.ones((1, 1, 10))
    cand = triangulate_candidates(xy[None], ones, ones > 0, rig.extrinsics, focal, inlier_px=2.0)
    pairs = camera_subsets(10, min_size=2, max_size=2)
    grown_ok = cand.valid[0, 0, 45:]
    sets = cand.members[0, 0, 45:][grown_ok]
    expect = np.ones(10, bool)
    expect[4] = False
    assert any((row == expect).all() for row in sets)
    best = [i for i in range(45) if grown_ok[i] and (cand.members[0, 0, 45 + i] == expect).all()]
    np.testing.assert_allclose(cand.points[0, 0, 45 + best[0]], X[0], atol=1e-6)
    # No consensus set holds camera 4 with another camera beyond its pair, and there are no repeats.
    assert not (sets[:, 4] & (sets.sum(axis=1) > 2)).any()
    assert len({tuple(r) for r in sets}) == len(sets)
    # The camera masks recomputed for chosen candidates are the candidates' own.
    terms = normal_terms(xy[None], ones, rig.extrinsics)
    gen = candidate_generator(10).with_threshold(2.0, focal)
    for idx in [0, 44, 45 + best[0]] + [45 + i for i in range(45) if not grown_ok[i]][:3]:
        got = gen.cameras_of(np.array([[idx]]), terms, xy[None], ones > 0, rig.extrinsics)
        want = cand.members[0, 0, idx] if idx >= 45 else pairs[idx]
        if idx < 45 or grown_ok[idx - 45]:
            np.testing.assert_array_equal(got[0, 0], want)


def test_candidate_counts_and_the_cap():
    assert candidate_generator(7).n_candidates == 120 and candidate_generator(7).kind == "exhaustive"
    assert candidate_generator(8).n_candidates == 247
    nine = candidate_generator(9)
    assert nine.kind == "consensus" and nine.n_candidates == 72
    assert candidate_generator(16).n_candidates == 240                   # N (N - 1), not 2^N - N - 1
    assert candidate_generator(10, kind="exhaustive", max_candidates=1013).n_candidates == 1013
    with pytest.raises(InputError, match=r"every subset of >= 2 of 10 cameras gives 1013 candidates per joint "
                                         r"and frame, more than max_candidates 256 \(--max-candidates\); the "
                                         r"consensus generator gives 90"):
        candidate_generator(10, kind="exhaustive")
    with pytest.raises(InputError, match=r"every camera pair of 17 cameras and its consensus set gives 272 "
                                         "candidates per joint and frame, more than max_candidates 256"):
        candidate_generator(17)
    with pytest.raises(InputError, match="max_candidates is 0 but must be at least 1"):
        candidate_generator(7, max_candidates=0)
    with pytest.raises(InputError, match="candidates is 'all' but expected one of auto, exhaustive, consensus"):
        candidate_generator(7, kind="all")


def test_subset_bitmasks_are_the_sum_of_camera_bits():
    from sportspose.pipeline.reconstruction.triangulation import subset_bitmasks
    rng = np.random.default_rng(11)
    for n_cams in (1, 2, 7, 8, 9, 16, 17, 40, 62, 63):
        masks = rng.random((5, 3, n_cams)) > 0.5
        expected = (masks.astype(np.int64) << np.arange(n_cams, dtype=np.int64)).sum(axis=-1)
        got = subset_bitmasks(masks)
        assert got.dtype == np.int64 and got.shape == (5, 3)
        np.testing.assert_array_equal(got, expected)
    assert subset_bitmasks(np.ones(7, bool)) == 127 and subset_bitmasks(np.zeros((0, 7), bool)).shape == (0,)
    with pytest.raises(InputError, match="64 cameras but a bitmask holds at most 63"):
        subset_bitmasks(np.ones((2, 64), bool))


def test_consensus_inliers_against_a_plain_projection():
    # Candidates near and far from 16 cameras' rays, some behind a camera, some NaN, some cameras
    # inactive: the chunked float32 test against each camera projected on its own in float64.
    from sportspose.pipeline.reconstruction.triangulation import _inliers
    from sportspose.qa.synth import make_rig
    rng = np.random.default_rng(5)
    rig = make_rig(seed=0, n_cams=16)
    P = rig.extrinsics
    truth = rng.normal(0, 400, (40, 3, 1, 3)) + [0.0, 0.0, 1000.0]
    X = truth + rng.normal(0, 30, (40, 3, 9, 3))
    X[0, 0, 0] = np.nan
    X[1, 0, :2] = rig.cameras[0].center + 50 * (rig.cameras[0].center - truth[1, 0, 0])   # behind camera 0
    cam = np.einsum("cij,...j->...ci", P[:, :, :3], truth[..., 0, :]) + P[:, :, 3]      # (40, 3, C, 3)
    xy = (cam[..., :2] / cam[..., 2:3])[:, :, None] + rng.normal(0, 2e-3, (40, 3, 1, 16, 2))
    inactive = rng.random((40, 3, 1, 16)) < 0.2
    limit2 = np.full(16, 0.01 ** 2)
    got = _inliers(X, xy, inactive, P, limit2)
    c = np.einsum("cij,...j->...ci", P[:, :, :3], X) + P[:, :, 3]                        # (40, 3, 9, C, 3)
    r2 = ((c[..., :2] / c[..., 2:3] - xy) ** 2).sum(-1)
    expected = (r2 <= limit2) & (c[..., 2] > 0) & ~inactive & np.isfinite(X).all(-1)[..., None]
    near = np.abs(r2 - limit2) < 1e-6 * limit2                                          # float32 may differ there
    assert got.shape == expected.shape and 0.05 < expected.mean() < 0.95
    np.testing.assert_array_equal(got[~near], expected[~near])
    assert not got[0, 0, 0].any() and not got[1, 0, :2, 0].any()
