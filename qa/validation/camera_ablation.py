"""Camera ablation: how many cameras this rig needs, from the candidates already computed.

For k from 2 to N, every k-camera rig R of the session's N cameras is
reconstructed as the default method would reconstruct it with only those
cameras, and the best and the worst rig of each k are reported. Nothing is
triangulated again: a trial's candidates of every camera subset are computed
once, and rig R uses those of the subsets inside it. The rigs of one size
have the same number of candidates, so they go through the temporal path
together (rigs x joints as one batch), with the node cost of the default
(:mod:`sportspose.pipeline.reconstruction.path_cost`) taken over R's cameras
(from each candidate's truncated residual in each camera, computed once), and
the chosen points re-solved over the cameras of R that agree with them, then
gap-filled and smoothed as the pipeline does. So each rig's points are those
of the pipeline run on that rig's cameras alone (exactly so for the paper's
distance-only path: a test), but for two things: the detector noise sigma
and the mm per px of the node cost are the trial's, estimated once from all
cameras (not from the rig's), and the non-linear refinement is not done per
rig (its few tenths of a millimetre change neither the ranking of
rigs nor the shape of the curve; the N-camera value is the pipeline's before
refinement).

Rigs are judged

- ``heldout_px``: by the mean held-out error, the reconstruction of R
  projected into every camera not in R and compared with its detections
  (confidence >= 0.5), pooled over the trials; with k = N no camera is left to
  judge by, so that row is absent (said in the notes);
- ``total_mean_error_mm``: where the session has markers, by Table 2's Total
  mean error against the marker-derived reference joints (the joint protocol
  fitted once, on the full rig's reconstructions): per activity the mean over
  its trials' frames of the per-frame mean joint error, Total the unweighted
  mean of the activities.
"""
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import pandas as pd

from sportspose.pipeline.reconstruction.path_cost import outlier_threshold, view_costs
from sportspose.pipeline.reconstruction.reconstruct import (
    ReconstructionParams,
    _focal,
    observations,
    path_noise,
    smooth_points,
)
from sportspose.pipeline.reconstruction.temporal_path import PathStream
from sportspose.pipeline.reconstruction.triangulation import (
    camera_subsets,
    select_cameras,
    subset_bitmasks,
    triangulate_candidates,
)
from sportspose.protocols.errors import InputError
from sportspose.qa.validation.metrics import frame_means, nan_mean
from sportspose.qa.validation.tables import activity_order

ABLATION_COLUMNS = ("cameras", "rig", "which", "metric", "value")
HELDOUT, MARKERS = "heldout_px", "total_mean_error_mm"
_BLOCK = 128              # frames per block through the batched paths (bounds memory)
_CONSENSUS_ROUNDS = 2


@dataclass(frozen=True, eq=False)
class Ablation:
    """The best and worst rig per number of cameras, and every rig's value.

    Attributes
    ----------
    table : pandas.DataFrame
        FORMATS.md ``camera_ablation.csv``: columns :data:`ABLATION_COLUMNS`.
    rigs : pandas.DataFrame
        Every rig: columns ``cameras, rig, value``.
    metric : str
        ``heldout_px`` or ``total_mean_error_mm``.
    notes : tuple of str
    """

    table: pd.DataFrame
    rigs: pd.DataFrame
    metric: str
    notes: tuple = field(default_factory=tuple)


def rig_reconstructions(keypoints, cameras, *, fps, params=None):
    """Every rig of 2..N cameras reconstructed from one trial's candidates (module docstring).

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : CameraGroup
    fps : float
    params : ReconstructionParams, optional
        Its ``path_cost`` must be ``robust`` or ``distance``.

    Yields
    ------
    k : int
        Cameras per rig.
    rigs : ndarray of bool, shape (n_rigs, n_cams)
    joints : ndarray, shape (n_frames, n_rigs, 17, 3)
        mm, smoothed; NaN where missing.
    """
    params = params or ReconstructionParams()
    if params.path_cost not in ("robust", "distance"):
        raise InputError(f"the camera ablation takes path_cost 'robust' or 'distance', not {params.path_cost!r}")
    n_frames, n_cams, n_joints, _ = keypoints.shape
    conf, seen, _, xy = observations(keypoints, cameras)
    P, focal = cameras.extrinsics, _focal(cameras)
    subsets = camera_subsets(n_cams, min_size=params.min_cameras)
    cand = triangulate_candidates(xy, conf, seen, P, focal, subsets=subsets, chunk_frames=params.chunk_frames)
    seen_j, conf_j = seen, conf                                                        # (F, J, C)
    tau = outlier_threshold(params.outlier_significance)
    noise = costs = None
    if params.path_cost == "robust":
        noise = path_noise(xy, conf, _active(conf_j, seen_j, params), cameras, params)
        costs = view_costs(cand.points, cand.valid, xy, P, focal, noise, tau)            # (F, J, S, C)
    # The weighted DLT over any set of cameras is the candidate of that subset: index subsets by bitmask.
    lookup = np.full(2 ** n_cams, -1)
    lookup[subset_bitmasks(subsets)] = np.arange(len(subsets))
    for k in range(params.min_cameras, n_cams + 1):
        rigs = np.array([np.isin(np.arange(n_cams), c) for c in combinations(range(n_cams), k)])
        inside = ~(subsets[None, :, :] & ~rigs[:, None, :]).any(axis=-1)              # (n_rigs, S)
        idx = np.array([np.flatnonzero(row) for row in inside])                        # (n_rigs, m)
        n_rigs, m = idx.shape
        active = _active(conf_j[:, :, None], seen_j[:, :, None] & rigs[None, None], params)    # (F, J, R, C)
        stream = PathStream(n_frames, n_rigs * n_joints, m)
        step = _BLOCK if m > 1 else n_frames           # one candidate: no path to speak of, one block
        for b0 in range(0, n_frames, step):
            sl = slice(b0, min(b0 + step, n_frames))
            pts = cand.points[sl][:, :, idx]                                           # (b, J, R, m, 3)
            ok = cand.valid[sl][:, :, idx]
            ok &= ~(subsets[idx][None, None] & ~active[sl][:, :, :, None]).any(axis=-1)   # only active cameras
            node = None
            if costs is not None:       # the sum over the rig's active cameras, as a (m, C) @ (C, 1) product
                node = (costs[sl][:, :, idx] @ active[sl][..., None].astype(np.float32))[..., 0]
                node = np.where(ok, (0.5 * noise.mm_per_px * noise.sigma_px) * node, 0.0)
            stream.advance(_rig_major(pts), _rig_major(ok), node_cost=None if node is None else _rig_major(node))
        choice = stream.finish().reshape(n_frames, n_rigs, n_joints)
        has = choice >= 0
        sub = np.take_along_axis(np.broadcast_to(idx[None, :, None, :], (n_frames, n_rigs, n_joints, m)),
                                 np.where(has, choice, 0)[..., None], axis=-1)[..., 0]  # (F, R, J) subset index
        used = subsets[sub] & has[..., None]                                            # (F, R, J, C)
        joints = _solve(cand.points, lookup, used)
        if noise is not None:
            seen_r = seen_j[:, None] & rigs[None, :, None]                              # (F, R, J, C)
            limit2 = ((tau * noise.sigma_px) / focal) ** 2                              # (C,) normalised units
            for _ in range(_CONSENSUS_ROUNDS):
                agree = _agreeing(joints, xy, seen_r, P, limit2, fallback=used)
                if np.array_equal(agree, used):
                    break
                used = agree
                joints = _solve(cand.points, lookup, used)
        joints = np.where(has[..., None], joints, np.nan)
        smoothed = smooth_points(joints.reshape(n_frames, -1, 3), fps, params)
        yield k, rigs, smoothed.reshape(n_frames, n_rigs, n_joints, 3)


def _active(conf_j, seen_j, params):
    """Cameras kept per point (the paper's Fig. 2 dropping when ``confidence_threshold`` > 0), (..., C)."""
    if params.confidence_threshold <= 0:
        return seen_j
    return select_cameras(np.broadcast_to(conf_j, seen_j.shape), seen_j, threshold=params.confidence_threshold,
                          max_dropped=params.max_dropped_cameras, min_cameras=params.min_cameras)


def _rig_major(a):
    """(b, J, R, ...) -> (b, R * J, ...): rigs x joints as the path's joint axis."""
    a = np.swapaxes(a, 1, 2)
    return a.reshape(a.shape[0], a.shape[1] * a.shape[2], *a.shape[3:])


def _solve(points, lookup, used):
    """The weighted DLT over the cameras of ``used`` (F, R, J, C): the candidate of that subset.

    points (F, J, S, 3) are the candidates, ``lookup`` the subset index of each camera bitmask (-1: none
    of 2 or more cameras). Returns (F, R, J, 3), NaN where the subset has no valid candidate.
    """
    sub = lookup[subset_bitmasks(used.reshape(-1, used.shape[-1])).reshape(used.shape[:-1])]     # (F, R, J)
    got = np.take_along_axis(points[:, None], np.maximum(sub, 0)[..., None, None], axis=3)[..., 0, :]
    return np.where((sub >= 0)[..., None], got, np.nan)


def _agreeing(points, xy, seen, extrinsics, limit2, *, fallback):
    """The cameras within tau sigma of each point, as :func:`path_cost.consensus` (float32, per camera).

    points (F, R, J, 3), xy (F, J, C, 2), seen (F, R, J, C), limit2 (C,): the squared threshold in
    normalised coordinates; fallback (F, R, J, C) where fewer than two agree.
    """
    P = np.asarray(extrinsics, dtype=np.float32)
    X = np.where(np.isfinite(points), points, 0.0).astype(np.float32)
    agree = np.zeros(seen.shape, dtype=bool)
    for c in range(P.shape[0]):             # cameras, few: contiguous (F, R, J) arrays
        cam = X @ P[c, :, :3].T + P[c, :, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = cam[..., 0] / cam[..., 2] - xy[:, None, :, c, 0]
            dy = cam[..., 1] / cam[..., 2] - xy[:, None, :, c, 1]
            agree[..., c] = seen[..., c] & (dx * dx + dy * dy <= limit2[c]) & (cam[..., 2] > 0)
    ok = np.isfinite(points).all(axis=-1) & (agree.sum(axis=-1) >= 2)
    return np.where(ok[..., None], agree, fallback)


def ablation(trials, *, fps, params=None, references=None, min_confidence=0.5, progress=False):
    """Best and worst rigs of every size over a session's trials (module docstring).

    Parameters
    ----------
    trials : sequence of (str, ndarray, CameraGroup)
        Name, keypoints (n_frames, n_cams, 17, 3) and calibration of each
        trial, all with the same cameras in the same order.
    fps : float
    params : ReconstructionParams, optional
    references : dict of str to (ndarray, str), optional
        Trial name -> (reference joints (n_frames, 17, 3) mm, activity): judge
        by Table 2's Total mean error on those trials; default: held-out error.
    min_confidence : float
        Detections a held-out camera is judged by.
    progress : bool

    Returns
    -------
    Ablation
    """
    from tqdm import tqdm

    if not trials:
        raise InputError("no trial with keypoints2d for the camera ablation")
    names = trials[0][2].names
    n_cams = len(names)
    if references is not None and not any(name in references for name, _, _ in trials):
        raise InputError("none of the trials has reference joints to judge the rigs against")
    metric = MARKERS if references is not None else HELDOUT
    sums, counts, errors = {}, {}, {}                     # rig label -> held-out sums / per-trial errors
    rig_size = {}
    for name, kp, cams in tqdm(trials, desc="camera ablation", unit="trial", disable=not progress or None,
                               leave=False):
        if cams.names != names:
            raise InputError(f"trial {name} has cameras {', '.join(cams.names)} but trial {trials[0][0]} has "
                             f"{', '.join(names)}: the ablation compares one rig's subsets")
        if metric == MARKERS and name not in references:
            continue
        for k, rigs, joints in rig_reconstructions(kp, cams, fps=fps, params=params):
            labels = ["+".join(np.asarray(names)[r]) for r in rigs]
            rig_size.update((lab, k) for lab in labels)
            if metric == MARKERS:
                ref, activity = references[name]
                d = np.linalg.norm(joints - ref[:, None], axis=-1)                       # (F, R, J)
                for r, lab in enumerate(labels):
                    errors.setdefault(lab, []).append((activity, frame_means(d[:, r])))
                continue
            det = kp[..., :2]
            with np.errstate(invalid="ignore"):
                judged = np.isfinite(det).all(axis=-1) & (kp[..., 2] >= min_confidence)     # (F, C, J)
            for c, cam in enumerate(cams):          # each camera judges the rigs without it
                out = ~rigs[:, c]
                if not out.any():
                    continue
                pts = joints[:, out]                                                     # (F, n, J, 3)
                with np.errstate(invalid="ignore"):
                    e = np.linalg.norm(cam.project(pts) - det[:, c][:, None], axis=-1)
                    ok = judged[:, c][:, None] & np.isfinite(e) & (cam.depth(pts) > 0)
                total = np.where(ok, e, 0.0).sum(axis=(0, 2))
                n = ok.sum(axis=(0, 2))
                for i, lab in enumerate(np.asarray(labels)[out]):
                    sums[lab] = sums.get(lab, 0.0) + float(total[i])
                    counts[lab] = counts.get(lab, 0) + int(n[i])
    values = {}
    for lab, k in rig_size.items():
        if metric == MARKERS:
            values[lab] = _total(errors[lab])
        elif counts.get(lab):
            values[lab] = sums[lab] / counts[lab]
    notes = []
    if metric == HELDOUT:
        notes.append(f"{n_cams} cameras: no camera left to judge the full rig by; held-out error for 2-{n_cams - 1}")
    rigs_df = pd.DataFrame([{"cameras": rig_size[lab], "rig": lab, "value": v} for lab, v in values.items()],
                           columns=["cameras", "rig", "value"])
    rows = []
    for k, group in rigs_df.groupby("cameras", sort=True):
        group = group[np.isfinite(group["value"])]
        if group.empty:
            continue
        best, worst = group.loc[group["value"].idxmin()], group.loc[group["value"].idxmax()]
        rows.append({"cameras": int(k), "rig": best["rig"], "which": "best", "metric": metric, "value": best["value"]})
        rows.append({"cameras": int(k), "rig": worst["rig"], "which": "worst", "metric": metric,
                     "value": worst["value"]})
    return Ablation(pd.DataFrame(rows, columns=list(ABLATION_COLUMNS)), rigs_df, metric, tuple(notes))


def _total(per_trial):
    """Table 2's Total mean error from (activity, per-frame means) of each trial."""
    activities = activity_order([a for a, _ in per_trial])
    rows = [nan_mean(np.concatenate([f for a, f in per_trial if a == act])) for act in activities]
    return nan_mean(np.array(rows))
