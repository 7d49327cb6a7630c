"""The path's node cost, noise estimate and consensus (pipeline/reconstruction/path_cost.py) against the
straightforward implementations they replaced (kept here) and a float64 reference of the node cost.

The fast ones reorder the work (camera coordinates as one matmul per chunk with the candidates last,
inactive cameras capped at 0, only the changed points re-solved between the noise rounds, medians among a
sample's middle quantiles), not the arithmetic: the same float32 / float64 operations in the same order, so
the results are bit-identical (the whole reconstruction with them: tests/test_reconstruct.py)."""
import dataclasses

import numpy as np
import pytest

from sportspose.pipeline.reconstruction import path_cost as pc
from sportspose.pipeline.reconstruction import reconstruct as rc
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.pipeline.reconstruction.triangulation import (
    candidate_generator,
    iter_candidates,
    normal_terms,
    solve_normal,
)
from sportspose.qa.synth import synth_trial
from sportspose.qa.synth.detector import DetectorErrors


# ----------------------------------------------------------------------------- the former implementations
def _old_residuals(points, xy_j, extrinsics, focal):
    P = np.asarray(extrinsics, dtype=float)
    cam = (points.reshape(-1, 3) @ P[:, :, :3].reshape(-1, 3).T + P[:, :, 3].reshape(-1)).reshape(
        points.shape[:-1] + P.shape[:1] + (3,))
    with np.errstate(divide="ignore", invalid="ignore"):
        res = (cam[..., :2] / cam[..., 2:3] - xy_j) * np.asarray(focal, dtype=float)[:, None]
    return res, cam[..., 2]


def _old_estimate_noise(xy, confidence, active, extrinsics, focal, *, significance=0.001, iterations=3,
                        fallback_px=2.0, fallback_mm_per_px=3.0):
    xy_j = np.asarray(xy, dtype=float)
    act = np.asarray(active, dtype=bool) & np.isfinite(xy_j).all(axis=-1)
    terms = normal_terms(xy_j, np.where(act, np.asarray(confidence, dtype=float), 0.0), extrinsics)
    tau = pc.outlier_threshold(significance)
    use, sigma = act, None
    for _ in range(int(iterations) + 1):
        X = solve_normal(np.moveaxis((terms * use[..., None]).sum(axis=-2), -1, 0))
        res, depth = _old_residuals(X, xy_j, extrinsics, focal)
        n = np.asarray(use.sum(axis=-1))
        with np.errstate(divide="ignore", invalid="ignore"):
            dof = np.sqrt(2.0 * n / (2.0 * n - 3.0))
        ok = use & (n >= 2)[..., None] & np.asarray(np.isfinite(X).all(axis=-1))[..., None] & (depth > 0)
        comps = np.abs(res * dof[..., None, None])[ok]
        if comps.size == 0:
            break
        sigma, counted = max(pc._MAD_TO_SD * float(np.median(comps)), 1e-3), ok
        with np.errstate(invalid="ignore"):
            agree = act & (np.linalg.norm(res, axis=-1) <= tau * sigma)
        use = np.where((agree.sum(axis=-1) >= 2)[..., None], agree, act)
    if sigma is None:
        return pc.NoiseEstimate(float(fallback_px), float(fallback_mm_per_px), 0)
    mm_per_px = float(np.median((depth / np.asarray(focal, dtype=float))[counted]))
    return pc.NoiseEstimate(sigma, mm_per_px, int(counted.sum()))


def _old_camera_scores(X, obs, extrinsics, scale, cap, n_sub):
    P = np.asarray(extrinsics, dtype=np.float32)
    for c in range(len(P)):
        cam = (X @ P[c, :, :3].T + P[c, :, 3]).reshape(-1, n_sub, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / cam[..., 2]
            dx = cam[..., 0] * inv_z - obs[:, :, c, 0]
            dy = cam[..., 1] * inv_z - obs[:, :, c, 1]
        r2 = np.fmin((dx * dx + dy * dy) * scale[c], cap)
        r2[cam[..., 2] <= 0] = cap
        yield c, r2


def _old_chunks(score, points, valid, xy, focal, noise, tau, chunk=64):
    n = points.shape[0]
    scale = np.asarray(focal, dtype=np.float32) ** 2 / np.float32(noise.sigma_px ** 2)
    cap = np.float32(tau * tau)
    for c0 in range(0, n, chunk):
        sl = slice(c0, min(c0 + chunk, n))
        X = np.where(valid[sl][..., None], points[sl], 0.0).astype(np.float32).reshape(-1, 3)
        obs = xy[sl].astype(np.float32).reshape(-1, 1, len(focal), 2)
        score(sl, X, obs, scale, cap)


def _old_msac_node_cost(points, valid, xy, active, extrinsics, focal, noise, tau):
    _, n_joints, n_sub, _ = points.shape
    out = np.zeros(valid.shape)

    def score(sl, X, obs, scale, cap):
        act = active[sl].reshape(-1, len(focal))
        total = np.zeros((obs.shape[0], n_sub), dtype=np.float32)
        for c, r2 in _old_camera_scores(X, obs, extrinsics, scale, cap, n_sub):
            total += np.where(act[:, c:c + 1], r2, np.float32(0.0))
        out[sl] = total.reshape(sl.stop - sl.start, n_joints, n_sub)

    _old_chunks(score, points, valid, xy, focal, noise, tau)
    out[~valid] = 0.0
    return (0.5 * noise.mm_per_px * noise.sigma_px) * out


def _old_view_costs(points, valid, xy, extrinsics, focal, noise, tau):
    _, n_joints, n_sub, _ = points.shape
    out = np.zeros(valid.shape + (len(focal),), dtype=np.float32)

    def score(sl, X, obs, scale, cap):
        for c, r2 in _old_camera_scores(X, obs, extrinsics, scale, cap, n_sub):
            out[sl, ..., c] = r2.reshape(sl.stop - sl.start, n_joints, n_sub)

    _old_chunks(score, points, valid, xy, focal, noise, tau)
    out[~valid] = 0.0
    return out


def _old_consensus(points, xy, seen, extrinsics, focal, noise, tau, *, fallback):
    res, depth = _old_residuals(np.where(np.isfinite(points), points, 0.0), np.asarray(xy, dtype=float), extrinsics, focal)
    with np.errstate(invalid="ignore"):
        agree = seen & (np.linalg.norm(res, axis=-1) <= tau * noise.sigma_px) & (depth > 0)
    ok = np.isfinite(points).all(axis=-1) & (agree.sum(axis=-1) >= 2)
    return np.where(ok[..., None], agree, fallback)


# ------------------------------------------------------------------------------------------- the inputs
@pytest.fixture(scope="module")
def block():
    """A harsh synthetic trial's observations, noise and every subset's candidates (100 frames: not a
    multiple of the node cost's chunk), with a few candidates moved behind a camera and onto its plane."""
    tr = synth_trial("tennis", seed=5, n_frames=100, errors=DetectorErrors.harsh())
    params = ReconstructionParams()
    trial = rc._Trial(tr.keypoints2d, tr.rig, params)
    conf, seen, _, xy, active = trial.observe(slice(None))
    (_, cand), = iter_candidates(xy, conf, active, trial.P, trial.focal, generator=candidate_generator(7),
                                 block_frames=100)
    points = cand.points.copy()
    R, t = trial.P[0, :, :3], trial.P[0, :, 3]
    centre = -R.T @ t                                          # camera 0's centre; its optical axis R[2]
    points[3, 4, 7] = centre - 500.0 * R[2]                    # behind camera 0 (z < 0)
    points[3, 4, 8] = centre + 300.0 * R[0]                    # on its plane (z = 0, to rounding)
    valid = cand.valid.copy()
    valid[3, 4, 7:9] = True
    noise = trial.noise()
    return {"points": points, "valid": valid, "xy": xy, "active": active, "seen": seen, "conf": conf, "P": trial.P,
            "focal": trial.focal, "noise": noise, "tau": pc.outlier_threshold(params.outlier_significance)}


def test_node_cost_bit_identical_to_the_former_one(block):
    b = block
    args = (b["points"], b["valid"], b["xy"], b["active"], b["P"], b["focal"], b["noise"], b["tau"])
    new, old = pc.msac_node_cost(*args), _old_msac_node_cost(*args)
    assert new.dtype == old.dtype == np.float64 and new.shape == old.shape
    np.testing.assert_array_equal(new, old)
    assert (new[3, 4, 7:9] > 0).all() and (new[~b["valid"]] == 0).all()
    for n in (1, 40):                                          # one frame; a chunk (624 rows) and a part
        sub = tuple(a[:n] for a in args[:4]) + args[4:]
        np.testing.assert_array_equal(pc.msac_node_cost(*sub), _old_msac_node_cost(*sub))


def test_view_costs_bit_identical_to_the_former_ones(block):
    b = block
    args = (b["points"], b["valid"], b["xy"], b["P"], b["focal"], b["noise"], b["tau"])
    new, old = pc.view_costs(*args), _old_view_costs(*args)
    assert new.dtype == np.float32
    np.testing.assert_array_equal(new, old)
    cap = np.float32(b["tau"] ** 2)
    assert new[3, 4, 7, 0] == cap                               # behind camera 0: the cap
    # Their sum over the active cameras is the node cost (in float32, before the scale).
    summed = np.where(b["active"][:, :, None, :], new, np.float32(0)).sum(axis=-1, dtype=np.float32)
    k = 0.5 * b["noise"].mm_per_px * b["noise"].sigma_px
    node = pc.msac_node_cost(b["points"], b["valid"], b["xy"], b["active"], b["P"], b["focal"], b["noise"], b["tau"])
    np.testing.assert_allclose(node, k * summed.astype(float), rtol=1e-6, atol=0)


def test_node_cost_against_a_float64_reference(block):
    # From the definition, in float64, one camera at a time: (g sigma / 2) sum over the active cameras of
    # min(r^2 / sigma^2, tau^2), tau^2 behind a camera, 0 for an invalid candidate.
    b = block
    noise, tau2 = b["noise"], b["tau"] ** 2
    P, f = b["P"], b["focal"]
    ref = np.zeros(b["valid"].shape)
    for c in range(len(f)):
        cam = b["points"] @ P[c, :, :3].T + P[c, :, 3]                                # (n, J, S, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (cam[..., :2] / cam[..., 2:3] - b["xy"][:, :, None, c]) * f[c] / noise.sigma_px
            r2 = np.where(cam[..., 2] > 0, np.fmin((r * r).sum(axis=-1), tau2), tau2)
        ref += np.where(b["active"][:, :, None, c], r2, 0.0)
    ref = np.where(b["valid"], 0.5 * noise.mm_per_px * noise.sigma_px * ref, 0.0)
    node = pc.msac_node_cost(b["points"], b["valid"], b["xy"], b["active"], P, f, noise, b["tau"])
    k = 0.5 * noise.mm_per_px * noise.sigma_px
    np.testing.assert_allclose(node, ref, rtol=1e-4, atol=1e-3 * k)


@pytest.mark.parametrize("iterations", [0, 1, 3, 6])
def test_noise_estimate_bit_identical_to_the_former_one(block, iterations):
    b = block
    args = (b["xy"], b["conf"], b["active"], b["P"], b["focal"])
    new, old = pc.estimate_noise(*args, iterations=iterations), _old_estimate_noise(*args, iterations=iterations)
    assert dataclasses.astuple(new) == dataclasses.astuple(old)
    # One point alone (a single re-solved point takes another BLAS path unless padded) and no points.
    one = tuple(a[:1, :1] for a in args[:3]) + args[3:]
    assert dataclasses.astuple(pc.estimate_noise(*one)) == dataclasses.astuple(_old_estimate_noise(*one))
    none = (b["xy"][:3], b["conf"][:3], np.zeros_like(b["active"][:3])) + args[3:]
    assert pc.estimate_noise(*none) == pc.NoiseEstimate(2.0, 3.0, 0)


def test_noise_estimate_with_outliers_bit_identical(block):
    # Gross errors in a fifth of the detections: many points change cameras between the rounds.
    b = block
    rng = np.random.default_rng(0)
    xy = b["xy"] + np.where(rng.random(b["xy"].shape[:-1] + (1,)) < 0.2, rng.normal(0, 0.05, b["xy"].shape), 0.0)
    args = (xy, b["conf"], b["active"], b["P"], b["focal"])
    assert dataclasses.astuple(pc.estimate_noise(*args)) == dataclasses.astuple(_old_estimate_noise(*args))


def test_consensus_bit_identical_to_the_former_one(block):
    b = block
    pts = b["points"][:, :, -1]                                 # the all-camera candidates; NaN where none
    pts = np.where(np.arange(pts.shape[0])[:, None, None] % 7 == 0, np.nan, pts)
    fallback = b["active"]
    args = (pts, b["xy"], b["seen"], b["P"], b["focal"], b["noise"], b["tau"])
    np.testing.assert_array_equal(pc.consensus(*args, fallback=fallback), _old_consensus(*args, fallback=fallback))


@pytest.mark.parametrize("n", [8191, 8192, 8193, 200_001])
def test_median_is_numpys(n):
    rng = np.random.default_rng(n)
    for v in (np.abs(rng.normal(size=n)), rng.integers(0, 5, n).astype(float),          # ties
              np.concatenate([rng.normal(0, 1, n // 2), rng.normal(100, 1, n - n // 2)])):  # the middle empty
        assert pc._median(v.copy()) == float(np.median(v))
    v = np.abs(rng.normal(size=n))
    v[n // 3] = np.nan
    assert np.isnan(pc._median(v.copy()))


def test_noise_estimate_re_solving_one_point_bit_identical(monkeypatch):
    # Noise only: the round after the first re-solves one point alone, as two (numpy's matmul of a
    # single row would take BLAS's gemv, whose last bits may differ from the batch's gemm).
    tr = synth_trial("jump", seed=3, n_frames=40, errors=DetectorErrors.off())
    trial = rc._Trial(tr.keypoints2d[:20], tr.rig, ReconstructionParams())
    conf, _, _, xy, active = trial.observe(slice(None))
    args = (xy, conf, active, trial.P, trial.focal)
    calls = []
    residuals = pc._residuals
    monkeypatch.setattr(pc, "_residuals", lambda X, *a: calls.append((len(X), bool((X == X[0]).all()))) or residuals(X, *a))
    assert dataclasses.astuple(pc.estimate_noise(*args)) == dataclasses.astuple(_old_estimate_noise(*args))
    assert calls == [(20 * 17, False), (2, True)], calls
