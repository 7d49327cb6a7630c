"""The one reprojection residual (pipeline.reconstruction.residuals) against OpenCV's projection, its
behind-camera rule, and every site of the reconstruction that takes a residual agreeing with it on the same
synthetic points: in front of every camera, on one camera's image plane, and behind it."""
import cv2
import numpy as np
import pytest

from sportspose.pipeline.reconstruction import triangulation as tri
from sportspose.pipeline.reconstruction.path_cost import NoiseEstimate, consensus, msac_node_cost, view_costs
from sportspose.pipeline.reconstruction.residuals import reprojection_residuals, residual_in_place

FOCAL = np.array([1000.0, 1200.0, 900.0])
NOISE = NoiseEstimate(sigma_px=2.0, mm_per_px=3.0, n_residuals=100)
TAU = 3.0


def _rig():
    """Camera 0 at the origin looking along +z (R = I, t = 0: a point's depth in it is exactly its z);
    cameras 1 and 2 turned towards the scene from the side, with the z = 0 plane and below in front of them."""
    rvecs = [np.zeros(3), np.array([0.0, -0.5, 0.0]), np.array([0.4, 0.3, 0.0])]
    tvecs = [np.zeros(3), np.array([200.0, 0.0, 2500.0]), np.array([-100.0, 150.0, 2200.0])]
    P = np.stack([np.hstack([cv2.Rodrigues(r)[0], t[:, None]]) for r, t in zip(rvecs, tvecs, strict=True)])
    return P, rvecs, tvecs


@pytest.fixture(scope="module")
def scene():
    P, rvecs, tvecs = _rig()
    rng = np.random.default_rng(3)
    front = rng.uniform([-400, -400, 1500], [400, 400, 2500], size=(6, 3))
    on = np.array([[300.0, 200.0, 0.0]])            # depth exactly 0 in camera 0
    behind = np.array([[250.0, -150.0, -800.0]])    # behind camera 0, in front of 1 and 2
    X = np.vstack([front, on, behind])                                                   # (8, 3)
    # Observations near each point's projection (a few px off), as undistorted normalised coordinates.
    ref = np.stack([cv2.projectPoints(X, rvecs[c], tvecs[c], np.eye(3), None)[0][:, 0] for c in range(3)], axis=1)
    xy = ref + rng.normal(scale=1.0, size=ref.shape) / FOCAL[None, :, None]
    xy[2, 1] += 40.0 / FOCAL[1]                     # an outlier in camera 1: beyond tau sigma
    depth = np.einsum("ck,nk->nc", P[:, 2, :3], X) + P[:, 2, 3]
    return {"P": P, "X": X, "xy": xy, "ref": ref, "depth": depth, "front": depth > 0}


def test_residual_is_opencvs_projection_minus_the_observation_and_not_finite_on_or_behind(scene):
    res, depth = reprojection_residuals(scene["X"], scene["xy"], scene["P"])
    front = scene["front"]
    assert front.sum() == 8 * 3 - 2 and not front[6, 0] and not front[7, 0]
    np.testing.assert_allclose(res[front], (scene["ref"] - scene["xy"])[front], rtol=0, atol=1e-12)
    assert not np.isfinite(res[~front]).any()                   # both components, on and behind
    np.testing.assert_allclose(depth, np.maximum(scene["depth"], 0.0), rtol=1e-14)
    assert depth[6, 0] == 0.0 and depth[7, 0] == 0.0
    # a missing detection: NaN, whatever the depth
    xy = scene["xy"].copy()
    xy[0, 1] = np.nan
    assert np.isnan(reprojection_residuals(scene["X"], xy, scene["P"])[0][0, 1]).all()


def test_in_place_kernel_float32_is_the_float64_residual_rounded(scene):
    X, P, xy = scene["X"], scene["P"], scene["xy"]
    cam = (X @ P[1, :, :3].T + P[1, :, 3]).astype(np.float32)
    x, y, z = (np.ascontiguousarray(cam[:, k]) for k in range(3))
    residual_in_place(x, y, z, xy[:, 1, 0].astype(np.float32), xy[:, 1, 1].astype(np.float32))
    ref = reprojection_residuals(X, xy, P)[0][:, 1]
    np.testing.assert_allclose(np.stack([x, y], axis=-1), ref, rtol=0, atol=1e-6)


def _expected_r2(scene):
    """min(|r|^2 f^2 / sigma^2, tau^2) per point and camera from the one residual: tau^2 where not finite."""
    res = reprojection_residuals(scene["X"], scene["xy"], scene["P"])[0] * FOCAL[None, :, None]
    with np.errstate(invalid="ignore"):
        r2 = (res ** 2).sum(axis=-1) / NOISE.sigma_px ** 2
    return np.where(np.isfinite(r2), np.minimum(r2, TAU ** 2), TAU ** 2), res


def test_view_costs_and_the_node_cost_agree(scene):
    # path_cost's node cost: the scene's 8 points as one frame's 8 candidates of one joint, judged by the
    # observations of the first point in each camera.
    points = scene["X"][None, None]                                                     # (1, 1, 8, 3)
    valid = np.ones((1, 1, 8), bool)
    xy = np.broadcast_to(scene["xy"][None, None, 0], (1, 1, 3, 2))
    r2 = _expected_r2({**scene, "xy": np.broadcast_to(scene["xy"][0], (8, 3, 2))})[0]    # (8, 3)
    views = view_costs(points, valid, xy, scene["P"], FOCAL, NOISE, TAU)[0, 0]          # (8, 3)
    np.testing.assert_allclose(views, r2, rtol=1e-4)
    assert views[6, 0] == views[7, 0] == np.float32(TAU ** 2)                           # on and behind: the cap
    assert (views[0] < TAU ** 2).all()
    node = msac_node_cost(points, valid, xy, np.ones((1, 1, 3), bool), scene["P"], FOCAL, NOISE, TAU)[0, 0]
    np.testing.assert_allclose(node, 0.5 * NOISE.mm_per_px * NOISE.sigma_px * r2.sum(axis=-1), rtol=1e-4)


def test_consensus_agrees(scene):
    # Which cameras are within tau sigma of each point: from the one residual, non-finite never.
    _, res = _expected_r2(scene)
    with np.errstate(invalid="ignore"):
        within = np.linalg.norm(res, axis=-1) <= TAU * NOISE.sigma_px
    seen = np.ones((8, 3), bool)
    fallback = np.zeros((8, 3), bool)
    got = consensus(scene["X"][None], scene["xy"][None], seen[None], scene["P"], FOCAL, NOISE, TAU,
                    fallback=fallback[None])[0]
    expected = np.where((within.sum(axis=-1) >= 2)[:, None], within, fallback)
    np.testing.assert_array_equal(got, expected)
    assert not got[6, 0] and not got[7, 0] and within[7, 1:].all()       # behind camera 0: not in its consensus
    assert within[:6].sum() == 6 * 3 - 1 and not within[2, 1]


def test_inlier_sets_of_the_consensus_candidates_agree(scene):
    res = reprojection_residuals(scene["X"], scene["xy"], scene["P"])[0]              # normalised, as the limit
    limit2 = (TAU * NOISE.sigma_px / FOCAL) ** 2
    with np.errstate(invalid="ignore"):
        expected = (res ** 2).sum(axis=-1) <= limit2                                   # (8, 3)
    X = scene["X"][None, :, None]                                                      # (1, 8, 1, 3): rows x 1 subset
    got = tri._inliers(X, scene["xy"][None, :, None], np.zeros((1, 8, 1, 3), bool), scene["P"], limit2)[:, :, 0]
    np.testing.assert_array_equal(got[0], expected)
    assert not got[0, 6, 0] and not got[0, 7, 0] and got[0, 7, 1:].all()


def test_candidates_mean_error_agrees(scene):
    # The candidates' mean reprojection error (best-subset, distance+reprojection): over the member cameras
    # with a residual; a member the point is on or behind is left out of the mean.
    _, res = _expected_r2(scene)
    err = np.linalg.norm(res, axis=-1)                                                 # (8, 3) px
    members = np.array([[True, True, True], [False, True, True]])                      # (2 subsets, 3 cameras)
    X = np.broadcast_to(scene["X"][:, None], (8, 2, 3))[None]                          # (1, 8, 2, 3)
    got = tri._mean_reprojection(X, scene["xy"][None], members, scene["P"], FOCAL)[0]  # (8, 2)
    with np.errstate(invalid="ignore"):
        expected = np.stack([np.nanmean(np.where(np.isfinite(err), err, np.nan)[:, m], axis=-1) for m in members],
                            axis=-1)
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    np.testing.assert_allclose(got[7, 0], err[7, 1:].mean(), rtol=1e-5)                # behind camera 0: 2 of 3
