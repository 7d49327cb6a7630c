"""Camera ablation: how many cameras this rig needs, from the candidates already computed.

For k from 2 to N, k-camera rigs R of the session's N cameras are
reconstructed as the default method would reconstruct them with only those
cameras, and the best and the worst rig of each k are reported. Nothing is
triangulated again per rig: a trial streams once through its candidates
(:mod:`sportspose.pipeline.reconstruction.triangulation`, a block of frames at
a time), and rig R uses those of them whose cameras lie inside it. The rigs of
one size go through the temporal path together (rigs x joints as one batch),
with the node cost of the default taken over R's cameras
(:func:`~sportspose.pipeline.reconstruction.path_cost.node_cost_of_views`:
from each candidate's truncated residual in each camera, computed once, the
same bits as the pipeline's cost with only R's cameras active), and the
chosen points re-solved by the pipeline's own step
(:func:`~sportspose.pipeline.reconstruction.reconstruct.resolve_chosen`, with
only R's cameras allowed to agree), then gap-filled and smoothed as the
pipeline does. So each rig's points are those of the pipeline run on that
rig's cameras alone (exactly so for the paper's distance-only path, and for
the full rig bit for bit with the default cost: tests), but for two things:
the detector noise sigma and the mm per px of the node cost are the trial's,
estimated once from all cameras (not from the rig's), and the non-linear
refinement is not done per rig (its few tenths of a millimetre change neither
the ranking of rigs nor the shape of the curve; the N-camera value is the
pipeline's before refinement).

Which rigs:

- up to 8 cameras (the exhaustive candidates), every rig of every size: 119
  for 7 cameras, 247 for 8;
- beyond (2^N rigs: 65,519 for 16 cameras), a sequential backward search: from
  the full rig, each step removes one camera from the best rig of the size
  above (every choice tried, the least harmful kept) and one from the worst
  (the most harmful kept), so about N^2 rigs are judged, and the best and
  worst of each size are those of the search, not of every rig (said in the
  notes). A rig's candidates are then the whole rig's consensus candidates
  that lie inside it (its pairs, and the consensus sets of no camera beyond
  it); its chosen points are re-solved over its cameras that agree with them.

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
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.path_cost import node_cost_of_views, outlier_threshold, view_costs
from sportspose.pipeline.reconstruction.reconstruct import (
    ReconstructionParams,
    active_cameras,
    focal_lengths,
    observations,
    path_noise,
    resolve_chosen,
    smooth_points,
)
from sportspose.pipeline.reconstruction.temporal_path import PathStream
from sportspose.pipeline.reconstruction.triangulation import (
    EXHAUSTIVE_MAX_CAMERAS,
    candidate_generator,
    normal_terms,
)
from sportspose.protocols.errors import InputError
from sportspose.qa.validation.metrics import frame_means, nan_mean
from sportspose.qa.validation.tables import activity_order

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.qa.validation.camera_check import CheckedTrial

_F: TypeAlias = NDArray[np.float64]
_B: TypeAlias = NDArray[np.bool_]
Rig: TypeAlias = tuple[bool, ...]
"""A rig as one bool per camera of the session, in its order."""
References: TypeAlias = Mapping[str, tuple[_F, str]]
"""Trial -> (reference joints (n_frames, 17, 3) mm, activity)."""

ABLATION_COLUMNS = ("cameras", "rig", "which", "metric", "value")
HELDOUT, MARKERS = "heldout_px", "total_mean_error_mm"
# A rig's value beyond this (px or mm) is no measurement but a rig that cannot triangulate; it is left empty.
MAX_VALUE = 1e5
_BLOCK = 128              # frames per block through the batched paths (bounds memory)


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
    notes: tuple[str, ...] = field(default_factory=tuple)


def every_rig(n_cams: int, min_size: int = 2) -> _B:
    """Every rig of ``min_size`` to ``n_cams`` cameras, ordered by size then lexicographically: (n_rigs, n_cams) bool."""
    rows = [np.isin(np.arange(n_cams), c) for k in range(min_size, n_cams + 1) for c in combinations(range(n_cams), k)]
    return np.array(rows, dtype=bool).reshape(-1, n_cams)


def rig_reconstructions(keypoints: _F, cameras: "CameraGroup", *, fps: float,
                        params: ReconstructionParams | None = None,
                        rigs: ArrayLike | None = None) -> Iterator[tuple[int, _B, _F]]:
    """Rigs reconstructed from one trial's candidates (module docstring).

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : CameraGroup
    fps : float
    params : ReconstructionParams, optional
        Its ``path_cost`` must be ``robust`` or ``distance``.
    rigs : ndarray of bool, shape (n_rigs, n_cams), optional
        The rigs (default: :func:`every_rig`, up to 8 cameras).

    Yields
    ------
    k : int
        Cameras per rig, ascending.
    rigs : ndarray of bool, shape (n_rigs_k, n_cams)
    joints : ndarray, shape (n_frames, n_rigs_k, 17, 3)
        mm, smoothed; NaN where missing.
    """
    params = params or ReconstructionParams()
    if params.path_cost not in ("robust", "distance"):
        raise InputError(f"the camera ablation takes path_cost 'robust' or 'distance', not {params.path_cost!r}")
    n_frames, n_cams, n_joints, _ = keypoints.shape
    conf, seen, _, xy = observations(keypoints, cameras)
    P, focal = cameras.extrinsics, focal_lengths(cameras)
    active = active_cameras(conf, seen, params)                                       # (F, J, C)
    gen = candidate_generator(n_cams, min_size=params.min_cameras, kind=params.candidates,
                              max_candidates=params.max_candidates)
    tau = outlier_threshold(params.outlier_significance)
    noise = None
    if params.path_cost == "robust" or gen.kind == "consensus":
        noise = path_noise(xy, conf, active, cameras, params)
    if gen.kind == "consensus":
        assert noise is not None                            # estimated just above for consensus
        gen = gen.with_threshold(tau * noise.sigma_px, focal)
    if rigs is None:
        if n_cams > EXHAUSTIVE_MAX_CAMERAS:
            raise InputError(f"{n_cams} cameras: every rig is {2 ** n_cams - n_cams - 1} rigs; give the rigs "
                             "(ablation() searches them)")
        rigs = every_rig(n_cams, params.min_cameras)
    rigs = np.asarray(rigs, dtype=bool)
    sizes = sorted({int(k) for k in rigs.sum(axis=1)})
    groups = []
    for k in sizes:
        rk = rigs[rigs.sum(axis=1) == k]
        idx = None
        if gen.kind == "exhaustive":    # the subsets inside each rig: the same count for every rig of a size
            inside = ~(gen.subsets[None] & ~rk[:, None]).any(axis=-1)                  # (R, S)
            idx = np.array([np.flatnonzero(row) for row in inside])                    # (R, m)
        width = gen.n_candidates if idx is None else idx.shape[1]
        groups.append((k, rk, idx, PathStream(n_frames, len(rk) * n_joints, width, beam=params.path_beam)))
    terms = normal_terms(xy, np.where(active, conf, 0.0), P)                           # (F, J, C, 10)
    for b0 in range(0, n_frames, _BLOCK):
        sl = slice(b0, min(b0 + _BLOCK, n_frames))
        cand = gen.solve(terms[sl], xy[sl], active[sl], P, focal)
        costs = None
        if params.path_cost == "robust":
            assert noise is not None                        # estimated above for the robust cost
            costs = view_costs(cand.points, cand.valid, xy[sl], P, focal, noise, tau)   # (b, J, S, C)
        members = np.broadcast_to(cand.members, cand.valid.shape + (n_cams,))
        for _k, rk, idx, stream in groups:
            act = active[sl][:, :, None] & rk[None, None]                               # (b, J, R, C)
            if idx is not None:
                pts = cand.points[:, :, idx]                                            # (b, J, R, m, 3)
                ok = cand.valid[:, :, idx] & ~(gen.subsets[idx][None, None] & ~act[:, :, :, None]).any(axis=-1)
                cost = None if costs is None else costs[:, :, idx]
            else:                       # consensus: every candidate, valid where its cameras lie inside the rig
                shape = cand.valid.shape[:2] + (len(rk),) + cand.valid.shape[2:]         # (b, J, R, S)
                pts = np.broadcast_to(cand.points[:, :, None], shape + (3,))
                ok = cand.valid[:, :, None] & ~(members[:, :, None] & ~act[:, :, :, None]).any(axis=-1)
                cost = None if costs is None else np.broadcast_to(costs[:, :, None], shape + (n_cams,))
            node = None
            if cost is not None:        # the reconstruction's node cost over the rig's active cameras
                assert noise is not None                    # estimated above for the robust cost
                node = np.where(ok, node_cost_of_views(cost, act, noise), 0.0)
            stream.advance(_rig_major(pts), _rig_major(ok), node_cost=None if node is None else _rig_major(node))
    seen_terms = terms if active is seen else normal_terms(xy, np.where(seen, conf, 0.0), P)
    for k, rk, idx, stream in groups:
        choice = stream.finish().reshape(n_frames, len(rk), n_joints)
        has = choice >= 0
        if idx is not None:
            sub = np.take_along_axis(np.broadcast_to(idx[None, :, None, :], (n_frames, len(rk), n_joints,
                                                                               idx.shape[1])),
                                     np.where(has, choice, 0)[..., None], axis=-1)[..., 0]   # (F, R, J)
            used = gen.subsets[sub] & has[..., None]                                        # (F, R, J, C)
        else:
            used = np.stack([gen.cameras_of(choice[:, r], terms, xy, active, P) for r in range(len(rk))], axis=1)
        joints = np.full((n_frames, len(rk), n_joints, 3), np.nan)
        for b0 in range(0, n_frames, _BLOCK):   # the pipeline's step 5, each rig's cameras the ones that may agree
            sl = slice(b0, min(b0 + _BLOCK, n_frames))
            seen_r = seen[sl, None] & rk[None, :, None]                                 # (b, R, J, C)
            joints[sl] = resolve_chosen(terms[sl, None], used[sl], xy[sl, None], seen_r, P, focal, params, noise,
                                        seen_terms=seen_terms[sl, None])[0]
        joints = np.where(has[..., None], joints, np.nan)
        smoothed = smooth_points(joints.reshape(n_frames, -1, 3), fps, params)
        yield k, rk, smoothed.reshape(n_frames, len(rk), n_joints, 3)


def _rig_major(a: NDArray[Any]) -> NDArray[Any]:
    """(b, J, R, ...) -> (b, R * J, ...): rigs x joints as the path's joint axis."""
    a = np.swapaxes(a, 1, 2)
    return a.reshape(a.shape[0], a.shape[1] * a.shape[2], *a.shape[3:])


def ablation(trials: "Sequence[CheckedTrial]", *, fps: float, params: ReconstructionParams | None = None,
             references: References | None = None, min_confidence: float = 0.5,
             progress: bool = False) -> Ablation:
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
    if not trials:
        raise InputError("no trial with keypoints2d for the camera ablation")
    names = trials[0][2].names
    n_cams = len(names)
    for name, _, cams in trials:
        if cams.names != names:
            raise InputError(f"trial {name} has cameras {', '.join(cams.names)} but trial {trials[0][0]} has "
                             f"{', '.join(names)}: the ablation compares one rig's subsets")
    if references is not None and not any(name in references for name, _, _ in trials):
        raise InputError("none of the trials has reference joints to judge the rigs against")
    metric = MARKERS if references is not None else HELDOUT
    if references is not None:
        trials = [t for t in trials if t[0] in references]
    params = params or ReconstructionParams()
    judge = _Judge(trials, fps, params, references, min_confidence, progress)
    notes = []
    best_of: dict[int, Rig] | None
    worst_of: dict[int, Rig] | None
    if n_cams <= EXHAUSTIVE_MAX_CAMERAS:
        values = judge(every_rig(n_cams, params.min_cameras))
        best_of = worst_of = None
    else:
        values, best_of, worst_of = _backward_search(judge, n_cams, params.min_cameras)
        notes.append(f"{n_cams} cameras: {len(values)} of the {2 ** n_cams - n_cams - 1} rigs judged, by a sequential "
                     "backward search (each step removes the least harmful camera from the best rig, the most "
                     "harmful from the worst); best and worst are the search's")
    if metric == HELDOUT:
        notes.append(f"the full rig of {n_cams} cameras is not in the table: with every camera in the rig none is "
                     f"left to hold out, so rigs of 2 to {n_cams - 1} cameras are judged by their held-out error")
    labels = {rig: "+".join(np.asarray(names)[np.asarray(rig)]) for rig in values}
    values = drop_absurd(values, labels, metric, notes)
    rigs_df = pd.DataFrame([{"cameras": int(sum(rig)), "rig": labels[rig], "value": v} for rig, v in values.items()],
                           columns=["cameras", "rig", "value"])
    rows = []
    for k, group in rigs_df.groupby("cameras", sort=True):
        group = group[np.isfinite(group["value"])]
        if group.empty:
            continue
        if best_of is None or worst_of is None:
            best, worst = group.loc[group["value"].idxmin()], group.loc[group["value"].idxmax()]
        else:
            best = group[group["rig"] == labels[best_of[k]]].iloc[0] if k in best_of else None
            worst = group[group["rig"] == labels[worst_of[k]]].iloc[0] if k in worst_of else None
        for which, row in (("best", best), ("worst", worst)):
            if row is not None:
                rows.append({"cameras": int(k), "rig": row["rig"], "which": which, "metric": metric,
                             "value": row["value"]})
    return Ablation(pd.DataFrame(rows, columns=list(ABLATION_COLUMNS)), rigs_df, metric, tuple(notes))


def drop_absurd(values: dict[Rig, float], labels: Mapping[Rig, str], metric: str,
                notes: list[str]) -> dict[Rig, float]:
    """``values`` with every rig's value beyond :data:`MAX_VALUE` set to NaN, and a note (appended) saying so.

    A rig that cannot triangulate (no baseline, a camera facing away) scores
    kilometres or megapixels: not a figure to print in a table.

    Parameters
    ----------
    values : dict rig -> float
    labels : dict rig -> str
    metric : str
    notes : list of str
    """
    absurd = [rig for rig, v in values.items() if np.isfinite(v) and abs(v) > MAX_VALUE]
    if not absurd:
        return values
    unit = "px" if metric == HELDOUT else "mm"
    notes.append(f"{len(absurd)} rig(s) judged beyond {MAX_VALUE:g} {unit} (first {labels[absurd[0]]}: "
                 f"{values[absurd[0]]:.3g} {unit}): not a measurement, the rig cannot triangulate; left empty")
    return {rig: (np.nan if rig in absurd else v) for rig, v in values.items()}


def _backward_search(judge: "_Judge", n_cams: int,
                     min_size: int) -> tuple[dict[Rig, float], dict[int, Rig], dict[int, Rig]]:
    """Sequential backward search (module docstring): judged values of every rig tried, and the best
    and the worst rig found per size (dict size -> rig as a tuple of bools)."""
    full = (True,) * n_cams
    best, worst = {n_cams: full}, {n_cams: full}
    values: dict[Rig, float] = {}
    for k in range(n_cams - 1, min_size - 1, -1):
        from_best = [_without(best[k + 1], int(c)) for c in np.flatnonzero(best[k + 1])]
        from_worst = [_without(worst[k + 1], int(c)) for c in np.flatnonzero(worst[k + 1])]
        todo = [r for r in dict.fromkeys(from_best + from_worst) if r not in values]
        values.update(judge(np.array(todo, dtype=bool)) if todo else {})
        score = {r: values[r] for r in from_best + from_worst if r in values and np.isfinite(values[r])}
        if not score:
            break
        best[k] = min((r for r in from_best if r in score), key=score.__getitem__, default=from_best[0])
        worst[k] = max((r for r in from_worst if r in score), key=score.__getitem__, default=from_worst[0])
    del best[n_cams], worst[n_cams]
    return values, best, worst


def _without(rig: Rig, camera: int) -> Rig:
    out = list(rig)
    out[camera] = False
    return tuple(out)


class _Judge:
    """The value of rigs over the trials: ``judge(rigs)`` -> dict rig (tuple of bools) -> value."""

    def __init__(self, trials: "Sequence[CheckedTrial]", fps: float, params: ReconstructionParams,
                 references: References | None, min_confidence: float, progress: bool) -> None:
        self.trials, self.fps, self.params = trials, fps, params
        self.references, self.min_confidence, self.progress = references, min_confidence, progress

    def __call__(self, rigs: _B) -> dict[Rig, float]:
        from tqdm import tqdm

        sums: dict[Rig, float] = {}                   # rig -> held-out sums / per-trial errors
        counts: dict[Rig, int] = {}
        errors: dict[Rig, list[tuple[str, _F]]] = {}
        for name, kp, cams in tqdm(self.trials, desc=f"camera ablation ({len(rigs)} rigs)", unit="trial",
                                   disable=not self.progress or None, leave=False):
            for _, rk, joints in rig_reconstructions(kp, cams, fps=self.fps, params=self.params, rigs=rigs):
                keys = [tuple(bool(v) for v in r) for r in rk]
                if self.references is not None:
                    ref, activity = self.references[name]
                    d = np.linalg.norm(joints - ref[:, None], axis=-1)                   # (F, R, J)
                    for r, key in enumerate(keys):
                        errors.setdefault(key, []).append((activity, frame_means(d[:, r])))
                    continue
                det = kp[..., :2]
                with np.errstate(invalid="ignore"):
                    judged = np.isfinite(det).all(axis=-1) & (kp[..., 2] >= self.min_confidence)  # (F, C, J)
                for key in keys:
                    sums.setdefault(key, 0.0)
                    counts.setdefault(key, 0)
                for c, cam in enumerate(cams):          # each camera judges the rigs without it
                    out = ~rk[:, c]
                    if not out.any():
                        continue
                    pts = joints[:, out]                                                 # (F, n, J, 3)
                    with np.errstate(invalid="ignore"):
                        e = np.linalg.norm(cam.project(pts) - det[:, c][:, None], axis=-1)
                        ok = judged[:, c][:, None] & np.isfinite(e) & (cam.depth(pts) > 0)
                    total = np.where(ok, e, 0.0).sum(axis=(0, 2))
                    n = ok.sum(axis=(0, 2))
                    for i, key in enumerate(np.asarray(keys, dtype=object)[out] if len(keys) else []):
                        sums[tuple(key)] += float(total[i])
                        counts[tuple(key)] += int(n[i])
        if self.references is not None:
            return {key: _total(err) for key, err in errors.items()}
        # A rig with no camera left out (the full rig) has nothing to be judged by: absent.
        return {key: sums[key] / counts[key] for key in sums if counts[key]}


def _total(per_trial: Sequence[tuple[str, _F]]) -> float:
    """Table 2's Total mean error from (activity, per-frame means) of each trial."""
    activities = activity_order([a for a, _ in per_trial])
    rows = [nan_mean(np.concatenate([f for a, f in per_trial if a == act])) for act in activities]
    return nan_mean(np.array(rows))
