"""Several people per view: association across views by triangulation consistency, identity over time.

Per frame, every camera pair and every pair of their candidates is a hypothesis
of one person: its two-view DLT, reprojected into every camera, is matched to
the nearest candidate of each view (median joint distance). The hypothesis with
the most views within ``max_px`` (ties: the least error) is taken as a person,
its candidates are removed, and the next is chosen, until no hypothesis has two
views left. Everything is vectorised over frames and hypotheses; only the
people found in a frame are a loop (a handful).

Over time each person found is linked to the tracks by the Hungarian
assignment of the median joint distance to each track's constant-velocity
prediction, gated by a speed no person reaches: at a crossing, where the views
cannot tell two people apart, their motion does.
"""
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.reconstruction.triangulation import normal_terms, solve_normal
from sportspose.protocols.errors import InputError

# Joints a candidate pair must share for its triangulation to count as a person.
MIN_JOINTS = 5
# Working set of one block of frames (the reprojection errors of every hypothesis).
BLOCK_BYTES = 256 * 2**20
# One frame's working set beyond this (about 20 candidates per view in 7 cameras) is refused.
MAX_FRAME_BYTES = 4 * BLOCK_BYTES
# mm/s no person moves at, and a margin for the detector's noise (mm): the gate of the tracker.
MAX_SPEED_MM_S = 12_000.0
GATE_MARGIN_MM = 300.0
_NEVER = 1e18           # an assignment the Hungarian solver must not take


@dataclass(frozen=True, eq=False)
class Association:
    """People found in each frame and their identities over time.

    Attributes
    ----------
    candidate : ndarray of int, shape (n_frames, n_tracks, n_cams)
        Index into ``people``'s candidate axis of each track's detection in
        each view; -1 where the track is not seen there.
    tracked : ndarray of bool, shape (n_frames, n_tracks)
        The track is associated in at least two views in that frame.
    points : ndarray, shape (n_frames, n_tracks, 17, 3)
        Each track's all-view DLT (mm; NaN where not tracked): the rough 3D
        the association used, not the reconstruction.
    """

    candidate: NDArray[np.int64]
    tracked: NDArray[np.bool_]
    points: NDArray[np.float64]

    @property
    def n_tracks(self) -> int:
        return int(self.tracked.shape[1])

    def keypoints(self, people: NDArray[np.float64], track: int) -> NDArray[np.float64]:
        """One track's detections as keypoints2d holds them, shape (n_frames, n_cams, 17, 3)."""
        n_frames, n_cams = people.shape[:2]
        idx = self.candidate[:, track]                                     # (F, C)
        out = np.take_along_axis(people, np.maximum(idx, 0)[:, :, None, None, None], axis=2)[:, :, 0].copy()
        out[idx < 0] = np.nan
        out[..., 2][idx < 0] = 0.0
        return out


def _frame_bytes(n_cams: int, n_cand: int, n_joints: int) -> int:
    """Bytes of the reprojection errors of one frame's hypotheses (a few float arrays of them)."""
    return max(1, n_cams * (n_cams - 1) // 2 * n_cand ** 3 * n_cams * n_joints * 8 * 6)


def _lower_median(values: NDArray[np.floating[Any]], axis: int, min_count: int) -> NDArray[np.floating[Any]]:
    """Lower median of the finite values along ``axis``; inf where fewer than ``min_count`` (no warnings)."""
    n = np.isfinite(values).sum(axis=axis)
    ordered = np.sort(values, axis=axis)                 # NaN sorts last (and inf before it)
    med = np.take_along_axis(ordered, np.expand_dims(np.maximum(n - 1, 0) // 2, axis), axis=axis).squeeze(axis)
    return np.where(n >= min_count, med, np.inf)


def _views(people: NDArray[np.float64], cameras: CameraGroup) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Undistorted normalised coordinates (F, C, P, J, 2), NaN where unseen, and the DLT terms (F, C, P, J, 10)."""
    pix = people[..., :2]
    conf = np.nan_to_num(people[..., 2], nan=0.0)
    seen = np.isfinite(pix).all(axis=-1) & (conf > 0)
    pix = np.where(seen[..., None], pix, np.nan)
    xy = cameras.undistort(np.moveaxis(pix, 1, 3))                        # (F, P, J, C, 2)
    terms = normal_terms(xy, np.moveaxis(np.where(seen, conf, 0.0), 1, 3), cameras.extrinsics)
    return np.moveaxis(xy, 3, 1), np.moveaxis(terms, 3, 1)


def _frame_people(xy: NDArray[np.float64], terms: NDArray[np.float64], cameras: CameraGroup,
                  max_px: float) -> NDArray[np.int64]:
    """Greedy association of one block of frames: candidate (F, M, C) per person found, -1 where none.

    Distances are in ideal-image px (normalised coordinates times the focal length), as the
    reconstruction's residuals: no lens model to evaluate for every hypothesis.
    """
    n_frames, n_cams, n_cand = xy.shape[:3]
    a, b = np.triu_indices(n_cams, k=1)                                   # camera pairs (Q,)
    # Two-view terms of every (pair, candidate in a, candidate in b): (F, Q, P, P, J, 10).
    pair_terms = terms[:, a][:, :, :, None] + terms[:, b][:, :, None, :]
    X = solve_normal(np.moveaxis(pair_terms, -1, 0))                      # (F, Q, P, P, J, 3)
    n_hyp = a.size * n_cand * n_cand
    X = X.reshape(n_frames, n_hyp, -1, 3)
    # float32 from here on: its 1e-7 relative precision is far below a px, and memory bandwidth is the cost
    X32 = X.astype(np.float32)
    ext = cameras.extrinsics.astype(np.float32)
    focal = np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in cameras], dtype=np.float32)
    obs = (xy * focal[None, :, None, None, None]).astype(np.float32)     # (F, C, P, J, 2), ideal px
    qa, ia, ib = (g.ravel() for g in np.meshgrid(np.arange(a.size), np.arange(n_cand), np.arange(n_cand),
                                                  indexing="ij"))
    cam_a, cam_b = a[qa], b[qa]                                          # (H,) generating cameras
    h_all = np.arange(n_hyp)

    def project(points: NDArray[np.float32], P: NDArray[np.float32],
                f: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Ideal px (u, v) of points (..., J, 3) by [R | t] P (..., 3, 4) and focal f (...), broadcast.

        Component by component: broadcasting beats batched 3x3 matmuls and einsum here.
        """
        x, y, z = (points[..., 0] * P[..., k, 0, None] + points[..., 1] * P[..., k, 1, None]
                   + points[..., 2] * P[..., k, 2, None] + P[..., k, 3, None] for k in range(3))
        with np.errstate(divide="ignore", invalid="ignore"):
            front = z > 0                                                 # NaN X: False, and stays NaN
            return np.where(front, x / z, np.nan) * f[..., None], np.where(front, y / z, np.nan) * f[..., None]

    def own_error(cams: NDArray[np.intp], cands: NDArray[np.intp]) -> NDArray[np.floating[Any]]:
        """Median joint distance, px, of each hypothesis in one of its own views: (F, H)."""
        u, v = project(X32, ext[cams], focal[cams])                       # (F, H, J)
        du = u - obs[..., 0][:, cams, cands]
        dv = v - obs[..., 1][:, cams, cands]
        return _lower_median(np.sqrt(du * du + dv * dv), axis=-1, min_count=MIN_JOINTS)

    # A hypothesis whose own two views do not reproject within max_px is never a person: it is
    # projected into every view only otherwise (most mismatched pairs end here).
    fk, hk = np.nonzero((own_error(cam_a, ia) < max_px) & (own_error(cam_b, ib) < max_px))
    u, v = project(X32[fk, hk][:, None], ext, focal)                      # (N, C, J)
    du = u[:, :, None] - obs[fk][..., 0]                                  # (N, C, P, J)
    dv = v[:, :, None] - obs[fk][..., 1]
    du *= du
    dv *= dv
    du += dv
    err = np.full((n_frames, n_hyp, n_cams, n_cand), np.inf)
    err[fk, hk] = _lower_median(np.sqrt(du, out=du), axis=-1, min_count=MIN_JOINTS)
    used = np.zeros((n_frames, n_cams, n_cand), dtype=bool)
    found = []
    for _ in range(n_cams * n_cand // 2):
        e = np.where(used[:, None], np.inf, err)                          # (F, H, C, P)
        best = e.argmin(axis=-1)                                          # (F, H, C)
        e_best = np.take_along_axis(e, best[..., None], axis=-1)[..., 0]
        # the generating views must be the hypothesis' own candidates, within max_px
        best[:, h_all, cam_a] = ia
        best[:, h_all, cam_b] = ib
        e_best[:, h_all, cam_a] = e[:, h_all, cam_a, ia]
        e_best[:, h_all, cam_b] = e[:, h_all, cam_b, ib]
        inlier = e_best < max_px
        own = inlier[:, h_all, cam_a] & inlier[:, h_all, cam_b]           # (F, H)
        n_in = inlier.sum(axis=-1)
        mean_e = np.where(inlier, e_best, 0.0).sum(axis=-1) / np.maximum(n_in, 1)
        score = np.where(own, n_in - mean_e / max_px, -np.inf)
        pick = score.argmax(axis=1)                                       # (F,)
        ok = np.isfinite(score[np.arange(n_frames), pick])
        if not ok.any():
            break
        chosen = np.where(inlier[np.arange(n_frames), pick], best[np.arange(n_frames), pick], -1)   # (F, C)
        chosen[~ok] = -1
        found.append(chosen)
        f, c = np.nonzero(chosen >= 0)
        used[f, c, chosen[f, c]] = True
    if not found:
        return np.full((n_frames, 0, n_cams), -1, dtype=np.int64)
    return np.stack(found, axis=1).astype(np.int64)


def _triangulate(terms: NDArray[np.float64], candidate: NDArray[np.int64]) -> NDArray[np.float64]:
    """All-view DLT of each person: terms (F, C, P, J, 10), candidate (F, M, C) -> (F, M, J, 3)."""
    idx = np.maximum(candidate, 0)                                         # (F, M, C)
    f = np.arange(terms.shape[0])[:, None, None]
    c = np.arange(terms.shape[1])[None, None, :]
    picked = terms[f, c, idx]                                              # (F, M, C, J, 10)
    picked = np.where((candidate >= 0)[..., None, None], picked, 0.0)
    return solve_normal(np.moveaxis(picked.sum(axis=2), -1, 0))


def _centre(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean of the finite joints, (..., J, 3) -> (..., 3); NaN where none (no warnings)."""
    ok = np.asarray(np.isfinite(points).all(axis=-1))
    n = ok.sum(axis=-1)
    total = np.where(ok[..., None], points, 0.0).sum(axis=-2)
    return np.where((n > 0)[..., None], total / np.maximum(n, 1)[..., None], np.nan)


def _track(points: NDArray[np.float64], present: NDArray[np.bool_], fps: float,
           max_gap: int) -> NDArray[np.int64]:
    """Track id (F, M) of each person found, -1 where none: Hungarian on the distance to the prediction."""
    from scipy.optimize import linear_sum_assignment
    n_frames, n_found = present.shape
    ids = np.full((n_frames, n_found), -1, dtype=np.int64)
    last_pose: list[NDArray[np.float64]] = []
    last_frame: list[int] = []
    velocity: list[NDArray[np.float64]] = []          # mm per frame of each track's centre
    for f in range(n_frames):   # sequential by nature: each frame links to the tracks so far
        dets = np.flatnonzero(present[f])
        if dets.size == 0:
            continue
        alive = [t for t in range(len(last_frame)) if f - last_frame[t] <= max_gap + 1]
        cost = np.full((dets.size, len(alive)), np.inf)
        for k, t in enumerate(alive):
            dt = f - last_frame[t]
            predicted = last_pose[t] + velocity[t] * dt
            d = np.sqrt(((points[f, dets] - predicted) ** 2).sum(axis=-1))          # (n_dets, J)
            cost[:, k] = _lower_median(d, axis=-1, min_count=1)
            cost[cost[:, k] > MAX_SPEED_MM_S * dt / fps + GATE_MARGIN_MM, k] = np.inf
        # Each detection may also start a track, at the cost of the gate's margin: a detection is
        # never forced onto a track (a false one onto a real person's, the person onto another's).
        new = np.full((dets.size, dets.size), _NEVER)
        np.fill_diagonal(new, GATE_MARGIN_MM)
        rows, cols = linear_sum_assignment(np.concatenate([np.where(np.isfinite(cost), cost, _NEVER), new], axis=1))
        matched = {int(r): alive[c] for r, c in zip(rows, cols) if c < len(alive) and np.isfinite(cost[r, c])}
        for r, m in enumerate(dets):
            pose = points[f, m]
            if r in matched:
                t = matched[r]
                step = (_centre(pose) - _centre(last_pose[t])) / (f - last_frame[t])
                velocity[t] = np.where(np.isfinite(step), step, 0.0)
                # joints unseen now keep their last position (the prediction of the next frame)
                last_pose[t] = np.where(np.isfinite(pose), pose, last_pose[t] + velocity[t])
            else:
                t = len(last_frame)
                last_pose.append(pose.copy())
                velocity.append(np.zeros(3))
                last_frame.append(f)
            last_frame[t] = f
            ids[f, m] = t
    return ids


def associate_people(people: NDArray[np.float64], cameras: CameraGroup, *, fps: float, max_px: float = 30.0,
                     max_gap: int = 10) -> Association:
    """Match the people of the views in each frame and carry their identities through time.

    Parameters
    ----------
    people : ndarray, shape (n_frames, n_cams, max_people, 17, 3)
        Every candidate of each view (keypoints2d.npz's ``people``): distorted
        pixels and confidence, NaN-padded, in no particular order.
    cameras : CameraGroup
        In ``people``'s camera order.
    fps : float
        Frame rate, Hz (the tracker's speed gate).
    max_px : float
        A view belongs to a person where the median distance of its joints to
        the person's reprojection is below this, px.
    max_gap : int
        Frames a track may go unseen and still be continued.

    Returns
    -------
    Association
        Tracks in the order they first appear.
    """
    people = np.asarray(people, dtype=float)
    n_frames, n_cams, n_cand = people.shape[:3]
    if n_cams != len(cameras):
        raise InputError(f"people has {n_cams} cameras but the calibration given has {len(cameras)}")
    xy, terms = _views(people, cameras)
    per_frame = _frame_bytes(n_cams, n_cand, people.shape[3])
    if per_frame > MAX_FRAME_BYTES:
        raise InputError(f"people: {n_cand} candidates per view in {n_cams} cameras make "
                         f"{n_cams * (n_cams - 1) // 2 * n_cand ** 2} hypotheses per frame, "
                         f"{per_frame / 2**20:.0f} MiB of work per frame against at most "
                         f"{MAX_FRAME_BYTES // 2**20} MiB; keep fewer people per view")
    block = max(1, min(n_frames, BLOCK_BYTES // per_frame))
    parts = [_frame_people(xy[s:s + block], terms[s:s + block], cameras, max_px) for s in range(0, n_frames, block)]
    width = max(p.shape[1] for p in parts)
    candidate = np.full((n_frames, width, n_cams), -1, dtype=np.int64)
    s = 0
    for p in parts:
        candidate[s:s + p.shape[0], :p.shape[1]] = p
        s += p.shape[0]
    points = _triangulate(terms, candidate)                                # (F, M, J, 3)
    present = (candidate >= 0).sum(axis=-1) >= 2
    ids = _track(points, present, fps, max_gap)
    n_tracks = int(ids.max()) + 1 if ids.size else 0
    track_cand = np.full((n_frames, n_tracks, n_cams), -1, dtype=np.int64)
    track_pts = np.full((n_frames, n_tracks) + points.shape[2:], np.nan)
    f, m = np.nonzero(ids >= 0)
    track_cand[f, ids[f, m]] = candidate[f, m]
    track_pts[f, ids[f, m]] = points[f, m]
    return Association(track_cand, (track_cand >= 0).sum(axis=-1) >= 2, track_pts)


def frames_in_volume(points: NDArray[np.float64], cameras: CameraGroup, *, min_views: int | None = None
                     ) -> NDArray[np.bool_]:
    """Frames where each track's centre lies where the views overlap.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_tracks, 17, 3)
    min_views : int, optional
        Cameras whose image must hold the centre (in front of them); default
        two thirds of the cameras, at least 2.

    Returns
    -------
    ndarray of bool, shape (n_frames, n_tracks)
    """
    n_cams = len(cameras)
    need = max(2, -(-2 * n_cams // 3)) if min_views is None else min_views
    centre = _centre(points)                                               # (F, T, 3)
    ok = np.asarray(np.isfinite(centre).all(axis=-1))
    ext = cameras.extrinsics
    safe = np.where(ok[..., None], centre, 0.0)
    depth = np.einsum("ck,ftk->ftc", ext[:, 2, :3], safe) + ext[:, 2, 3]
    px = cameras.project(safe)                                             # (F, T, C, 2)
    size = np.array([c.size for c in cameras], dtype=float)
    inside = (depth > 0) & (px >= 0).all(axis=-1) & (px <= size).all(axis=-1)
    return ok & (inside.sum(axis=-1) >= need)


@dataclass(frozen=True, eq=False)
class People:
    """The people of a trial that count, and the one chosen.

    Attributes
    ----------
    keypoints : list of ndarray, each shape (n_frames, n_cams, 17, 3)
        Each person's detections, in the order they first appear.
    frames_tracked : list of ndarray of int, each shape (n_frames,)
        1 where that person is matched in at least two views.
    in_volume : list of int
        Frames each person is tracked inside the capture volume.
    chosen : int
        Index of the person ``poses3d.npz`` holds.
    """

    keypoints: list[NDArray[np.float64]]
    frames_tracked: list[NDArray[np.int64]]
    in_volume: list[int]
    chosen: int


def select_people(people: NDArray[np.float64], cameras: CameraGroup, *, fps: float, person: str, min_track: int,
                  max_px: float, max_gap: int, trial: str) -> People:
    """Associate a trial's people and pick the one of ``person`` ("auto", "all" or an index K).

    Tracks shorter than ``min_track`` frames are left out (false detections);
    "auto" and "all" choose the person tracked longest inside the capture
    volume (:func:`frames_in_volume`; ties: the first to appear).

    Raises
    ------
    InputError
        Nobody is seen by two cameras in any frame (naming ``trial``), or K is
        beyond the people tracked (saying how many).
    """
    assoc = associate_people(people, cameras, fps=fps, max_px=max_px, max_gap=max_gap)
    counts = assoc.tracked.sum(axis=0)
    kept = [t for t in range(assoc.n_tracks) if counts[t] >= min_track]
    if not kept:
        longest = int(counts.max()) if counts.size else 0
        if longest == 0:
            raise InputError(f"trial {trial}: nobody is seen by two cameras in any frame "
                             f"({people.shape[0]} frames, up to {people.shape[2]} people per view)")
        raise InputError(f"trial {trial}: no person is tracked for --min-track {min_track} frames "
                         f"(the longest: {longest} frames)")
    volume = (frames_in_volume(assoc.points, cameras) & assoc.tracked).sum(axis=0)
    in_volume = [int(volume[t]) for t in kept]
    if person in ("auto", "all"):
        chosen = int(np.argmax(in_volume))
    else:
        chosen = int(person)
        if chosen >= len(kept):
            raise InputError(f"trial {trial}: --person {chosen} but {len(kept)} people were tracked for at least "
                             f"--min-track {min_track} frames (K is 0 to {len(kept) - 1})")
    return People([assoc.keypoints(people, t) for t in kept],
                  [assoc.tracked[:, t].astype(np.int64) for t in kept], in_volume, chosen)
