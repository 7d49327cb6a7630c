"""Markerless reconstruction of a trial: 2D keypoints of every camera -> 3D joints (paper Sec. 3.1).

Steps of the full method (``method="subsets"``), per frame and joint:

1. undistort each camera's detections once (normalised coordinates);
2. drop up to ``max_dropped_cameras`` cameras whose confidence is lowest and
   below ``confidence_threshold`` (Fig. 2; 0 by default, so none: the robust
   path cost of step 4 leaves out cameras by their residuals instead), never
   below ``min_cameras``;
3. triangulate every subset of at least ``min_cameras`` kept cameras by
   confidence-weighted linear DLT (:mod:`.triangulation`): 120 candidates for
   7 cameras;
4. per joint, choose one candidate per frame by the shortest path over
   frames (:mod:`.temporal_path`): edge weight = 3D distance (Eq. 1), plus a
   node cost (default ``path_cost="robust"``: the truncated least-squares
   score of the candidate over every active camera, residuals in multiples of
   the trial's own detector noise, :mod:`.path_cost`), and the chosen point
   re-solved over the cameras that agree with it; the candidates are
   streamed through the path ``4 * chunk_frames`` frames at a time and only
   the chosen ones are recomputed, so memory does not grow with all of them;
5. refine the chosen points non-linearly over the cameras of their subset
   with the full distortion model (:mod:`.refine`);
6. fill gaps of at most ``max_gap_frames`` frames, and smooth with the
   zero-lag Butterworth filter (4th order overall, 6 Hz;
   :mod:`.filtering`). Longer gaps stay NaN.

Baselines in the same API, so that the gain of the full method can be measured:
``method="all"`` triangulates every camera that saw the joint (weighted DLT,
no dropping, no path); ``method="best-subset"`` takes, per point, the subset of
the seen cameras with the lowest reprojection error (as aniposelib's
``triangulate_ransac``). Both then share steps 5 and 6.
"""
import json
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import check_pixels_in_images, load_keypoints2d, save_poses3d, validate_keypoints
from sportspose.pipeline.reconstruction.filtering import butterworth_filter, fill_short_gaps, min_filter_length
from sportspose.pipeline.reconstruction.path_cost import (
    NoiseEstimate,
    consensus,
    estimate_noise,
    msac_node_cost,
    outlier_threshold,
)
from sportspose.pipeline.reconstruction.refine import refine_points, reprojection_error
from sportspose.pipeline.reconstruction.temporal_path import PathStream
from sportspose.pipeline.reconstruction.triangulation import (
    camera_subsets,
    iter_candidates,
    normal_terms,
    select_cameras,
    solve_normal,
    subset_bitmasks,
    triangulate_candidates,
    triangulate_weighted,
)
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir, output_path
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

METHODS = ("subsets", "all", "best-subset")
PATH_COSTS = ("robust", "distance", "distance+reprojection")


@dataclass(frozen=True)
class ReconstructionParams:
    """Every setting of the reconstruction, with its default (the one place defaults live).

    Attributes
    ----------
    method : {"subsets", "all", "best-subset"}
        "subsets": the paper's method (all camera subsets + temporal path).
        "all": weighted DLT on every camera that saw the joint. "best-subset":
        per point the subset with the lowest reprojection error.
    path_cost : {"robust", "distance", "distance+reprojection"}
        "robust" (default): Eq. 1 plus a node cost in the units of the data
        (:mod:`.path_cost`): each active camera costs its squared residual at
        the candidate point in units of sigma (the trial's detector noise,
        estimated robustly), capped at tau^2 (tau: the outlier threshold at
        ``outlier_significance``), scaled to mm by the trial's mm per px; the
        chosen point is then re-solved over the cameras within tau sigma of
        it, so a camera is left out only when its residual is an outlier.
        "distance": the paper's Eq. 1 alone (minimise 3D movement between
        frames; a path that only minimises movement lags fast joints).
        "distance+reprojection": the former hand-set constants, each candidate
        costing ``reprojection_weight`` mm per px of its mean reprojection
        error and ``missing_view_cost`` mm per kept camera it leaves out.
    confidence_threshold : float
        Detector confidence below which a camera may be dropped before the
        subsets are formed (the paper's Fig. 2 rule uses 0.5), in [0, 1].
        Default 0: no camera is dropped for its confidence, the ``robust``
        path cost leaves out the ones whose residual is an outlier.
    max_dropped_cameras : int
        At most this many cameras dropped per frame and joint (paper: 2).
    min_cameras : int
        Fewest cameras in a subset (and fewest kept after dropping).
    cutoff_hz : float
        Butterworth cutoff, Hz (paper: 6 Hz at 90 Hz).
    filter_order : int
        Overall order of the zero-lag filter (a 2nd-order design run forward and backward = 4).
    smooth : bool
        Apply the Butterworth filter.
    refine : bool
        Refine each chosen point non-linearly over its subset's cameras.
    refine_iterations : int
        Levenberg-Marquardt iterations of the refinement.
    max_gap_frames : int
        Interior gaps (frames without a point) of at most this many frames are
        interpolated and smoothed over; longer gaps stay NaN.
    outlier_significance : float
        ``robust``: the probability, under 2D Gaussian detector noise, that an
        inlier's residual exceeds the threshold beyond which leaving its
        camera out pays (0.001: 3.72 sigma).
    noise_px : float or None
        ``robust``: the detector noise, px per axis; None estimates it from
        the trial (the median absolute residual of its all-camera DLT).
    reprojection_weight : float
        mm of path cost per px of mean reprojection error (``distance+reprojection`` only).
    missing_view_cost : float
        mm of path cost per kept camera left out of a subset (``distance+reprojection`` only).
    chunk_frames : int
        Frames triangulated together (memory bound, not a result setting); the
        full method holds the candidates of 4 chunks at a time.
    """

    method: str = "subsets"
    path_cost: str = "robust"
    confidence_threshold: float = 0.0
    max_dropped_cameras: int = 2
    min_cameras: int = 2
    cutoff_hz: float = 6.0
    filter_order: int = 4
    smooth: bool = True
    refine: bool = True
    refine_iterations: int = 3
    max_gap_frames: int = 10
    outlier_significance: float = 0.001
    noise_px: float | None = None
    reprojection_weight: float = 2.0
    missing_view_cost: float = 5.0
    chunk_frames: int = 32

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method is {self.method!r} but expected one of {', '.join(METHODS)}")
        if self.path_cost not in PATH_COSTS:
            raise InputError(f"path_cost is {self.path_cost!r} but expected one of {', '.join(PATH_COSTS)}")
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise InputError(f"confidence_threshold is {self.confidence_threshold} but must lie in [0, 1]")
        for name in ("max_dropped_cameras", "max_gap_frames", "refine_iterations"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"{name} is {getattr(self, name)} but must be >= 0")
        if self.min_cameras < 2:
            raise InputError(f"min_cameras is {self.min_cameras} but triangulation needs at least 2")
        if not 0 < self.cutoff_hz < float("inf"):
            raise InputError(f"cutoff_hz is {self.cutoff_hz} but must be a positive number of Hz")
        if self.filter_order < 2 or self.filter_order % 2:
            raise InputError(f"filter_order is {self.filter_order} but must be even and >= 2 "
                             "(the overall order of the forward-backward filter)")
        if not 0.0 < self.outlier_significance < 1.0:
            raise InputError(f"outlier_significance is {self.outlier_significance} but must lie in (0, 1)")
        if self.noise_px is not None and not (np.isfinite(self.noise_px) and self.noise_px > 0):
            raise InputError(f"noise_px is {self.noise_px} but must be a positive number of px (or None: estimated)")
        if not (0 <= self.reprojection_weight < float("inf") and 0 <= self.missing_view_cost < float("inf")):
            raise InputError("reprojection_weight and missing_view_cost must be finite and >= 0")
        if self.chunk_frames < 1:
            raise InputError(f"chunk_frames is {self.chunk_frames} but must be >= 1")

    def to_json(self):
        """The parameters as a JSON object string (stored in poses3d.npz as ``params``)."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """3D joints of one trial with their provenance.

    Attributes
    ----------
    joints : ndarray, shape (n_frames, 17, 3)
        World coordinates, mm; NaN where missing (long gaps, never seen).
    subsets : ndarray of int64, shape (n_frames, 17)
        Bitmask of the cameras used (bit c = camera c in ``cameras`` order); 0 = none.
    reprojection_error : ndarray, shape (n_frames, 17)
        RMS reprojection error, px, full lens model, of the chosen (refined,
        not yet smoothed) point over the cameras of its subset; NaN where none.
    n_views : ndarray of int, shape (n_frames, 17)
        Cameras in the chosen subset (the views used).
    n_seen : ndarray of int, shape (n_frames, 17)
        Cameras that detected the joint (finite x, y and confidence > 0).
    unsmoothed : ndarray, shape (n_frames, 17, 3)
        The chosen, refined points before gap filling and smoothing.
    cameras : tuple of str
    fps : float
    params : ReconstructionParams
    log : list of str
        Findings worth a user's attention.
    noise : NoiseEstimate or None
        The detector noise and mm per px the ``robust`` path cost used.
    """

    joints: np.ndarray
    subsets: np.ndarray
    reprojection_error: np.ndarray
    n_views: np.ndarray
    n_seen: np.ndarray
    unsmoothed: np.ndarray
    cameras: tuple
    fps: float
    params: ReconstructionParams
    log: list = field(default_factory=list)
    noise: NoiseEstimate | None = None

    def npz_extras(self):
        """Provenance arrays for :func:`save_poses3d` (FORMATS.md: optional extra keys)."""
        extras = {"subsets": self.subsets, "reprojection_error": self.reprojection_error,
                  "n_views": self.n_views, "n_seen": self.n_seen, "cameras": np.array(self.cameras),
                  "params": np.array(self.params.to_json()), "log": np.array(self.log, dtype=str)}
        if self.noise is not None:
            extras["path_noise_px"] = np.array(self.noise.sigma_px)
            extras["path_mm_per_px"] = np.array(self.noise.mm_per_px)
        return extras


def _check_inputs(keypoints, cameras, fps, params, source):
    if not isinstance(cameras, CameraGroup):
        raise InputError(f"cameras must be a CameraGroup, got {type(cameras).__name__}")
    keypoints = validate_keypoints(keypoints, source=source)
    where = f"{source}: " if source else ""
    if keypoints.shape[1] != len(cameras):
        raise InputError(f"{where}keypoints has shape {keypoints.shape} ({keypoints.shape[1]} cameras on axis 1) "
                         f"but the calibration gives {len(cameras)} cameras ({', '.join(cameras.names)})")
    if keypoints.shape[0] == 0:
        raise InputError(f"{where}keypoints has shape {keypoints.shape}: no frames to reconstruct")
    if not (fps and np.isfinite(fps) and fps > 0):
        raise InputError(f"fps is {fps} but expected a finite positive rate in Hz")
    check_pixels_in_images(keypoints, cameras, source=source)
    if params.min_cameras > len(cameras):
        raise InputError(f"{where}min_cameras is {params.min_cameras} but the calibration gives only "
                         f"{len(cameras)} cameras ({', '.join(cameras.names)})")
    return keypoints


def _focal(cameras):
    return np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in cameras])


def _choose(method, xy, conf, seen, cameras, params):
    """Chosen points (F, J, 3), camera masks (F, J, C) and the path's noise estimate (or None) of a
    method, before refinement.

    ``xy`` (F, J, C, 2) are normalised coordinates, ``conf`` and ``seen`` (F, J, C).
    """
    n_cams = xy.shape[2]
    P = cameras.extrinsics
    if method == "all":
        pts = triangulate_weighted(xy, np.where(seen, conf, 0.0), P)
        used = seen & (seen.sum(axis=2, keepdims=True) >= params.min_cameras)
        pts = np.where(used.any(axis=2)[..., None], pts, np.nan)
        return pts, used & np.isfinite(pts).all(axis=-1, keepdims=True), None
    subsets = camera_subsets(n_cams, min_size=params.min_cameras)
    if method == "best-subset":
        active = seen
    else:
        active = select_cameras(conf, seen, threshold=params.confidence_threshold,
                                max_dropped=params.max_dropped_cameras, min_cameras=params.min_cameras)
    if method == "subsets":
        choice, noise = _path_choice(xy, conf, active, cameras, subsets, params)
        block = params.chunk_frames * _BLOCK_CHUNKS
        pts, used = _chosen_points(xy, conf, active, P, subsets, choice, block)
        if params.path_cost == "robust":
            pts, used = _consensus_points(xy, conf, seen, P, _focal(cameras), noise, params, pts, used, block)
        return pts, used, noise
    cand = triangulate_candidates(xy, conf, active, P, _focal(cameras), subsets=subsets,
                                  chunk_frames=params.chunk_frames)
    # best-subset: lowest error; among equal errors the larger subset (later index).
    err = np.where(cand.valid, cand.error, np.inf)
    choice = err.shape[2] - 1 - np.argmin(err[..., ::-1], axis=2)
    choice = np.where(cand.valid.any(axis=2), choice, -1)
    has = choice >= 0
    idx = np.where(has, choice, 0)
    pts = np.take_along_axis(cand.points, idx[..., None, None], axis=2)[:, :, 0]
    pts = np.where(has[..., None], pts, np.nan)
    used = subsets[idx] & has[..., None]
    return pts, used, None


# Triangulation chunks per block of the streamed path: 16 x 32 = 512 frames of candidates
# (~70 MiB) at a time. Smaller blocks save little memory and interleave the threaded
# candidate and path stages less well (4 blocks: 0.93 s vs 0.82 s for 900 frames).
_BLOCK_CHUNKS = 16


def path_noise(xy, conf, active, cameras, params):
    """The :class:`NoiseEstimate` of the ``robust`` path cost (``params.noise_px`` fixes sigma).

    ``xy`` (F, J, C, 2) normalised coordinates, ``conf`` and ``active`` (F, J, C).
    """
    noise = estimate_noise(xy, conf, active, cameras.extrinsics, _focal(cameras),
                           significance=params.outlier_significance)
    if params.noise_px is not None:
        noise = NoiseEstimate(float(params.noise_px), noise.mm_per_px, noise.n_residuals)
    return noise


def path_vertices(cand, xy, active, size, extrinsics, focal, params, noise):
    """The path's vertices of a block of candidates: which may be chosen, and their node cost (mm).

    Parameters
    ----------
    cand : Candidates
        Of n frames.
    xy : ndarray, shape (n, n_joints, n_cams, 2)
        The observations of those frames, normalised coordinates.
    active : ndarray of bool, shape (n, n_joints, n_cams)
        Active cameras (seen and kept).
    size : ndarray of int, shape (n_subsets,)
        Cameras per subset.
    extrinsics : ndarray, shape (n_cams, 3, 4)
    focal : ndarray, shape (n_cams,)
    params : ReconstructionParams
    noise : NoiseEstimate or None
        Needed for ``path_cost="robust"``.

    Returns
    -------
    valid : ndarray of bool, shape (n, n_joints, n_subsets)
    node : ndarray, shape (n, n_joints, n_subsets), or None for ``path_cost="distance"``
    """
    if params.path_cost == "robust":
        node = msac_node_cost(cand.points, cand.valid, xy, active, extrinsics, focal, noise,
                              outlier_threshold(params.outlier_significance))
        return cand.valid, node
    if params.path_cost == "distance+reprojection":
        left_out = active.sum(axis=2)[..., None] - size                         # (n, J, S)
        return cand.valid, params.reprojection_weight * np.where(cand.valid, cand.error, 0.0) \
            + params.missing_view_cost * left_out
    return cand.valid, None


def _path_choice(xy, conf, active, cameras, subsets, params):
    """Chosen subset index (F, J) of the temporal path (-1 where none) and the noise estimate used.

    The candidates are streamed a block of frames at a time through the path's
    forward sweep, so that those of the whole trial are never held at once.
    """
    n_frames, n_joints = xy.shape[:2]
    stream = PathStream(n_frames, n_joints, subsets.shape[0])
    size = subsets.sum(axis=1)
    noise = path_noise(xy, conf, active, cameras, params) if params.path_cost == "robust" else None
    P, focal = cameras.extrinsics, _focal(cameras)
    blocks = iter_candidates(xy, conf, active, P, focal,
                             subsets=subsets, chunk_frames=params.chunk_frames, block_chunks=_BLOCK_CHUNKS)
    for start, cand in blocks:
        sl = slice(start, start + cand.points.shape[0])
        valid, node = path_vertices(cand, xy[sl], active[sl], size, P, focal, params, noise)
        stream.advance(cand.points, valid, node_cost=node)
    return stream.finish(), noise


def _chosen_points(xy, conf, active, P, subsets, choice, block):
    """The weighted DLT of each chosen subset (the candidate chosen, recomputed):
    points (F, J, 3), NaN where none, and camera masks (F, J, C)."""
    has = choice >= 0
    used = subsets[np.where(has, choice, 0)] & has[..., None]                  # (F, J, C)
    return _solve_masked(xy, conf, active, P, used, block), used


_CONSENSUS_ROUNDS = 5


def _consensus_points(xy, conf, seen, P, focal, noise, params, pts, used, block):
    """The chosen points re-solved over the cameras that agree with them (within tau sigma),
    repeated until those cameras no longer change (at most ``_CONSENSUS_ROUNDS`` times)."""
    tau = outlier_threshold(params.outlier_significance)
    for _ in range(_CONSENSUS_ROUNDS):
        agree = consensus(pts, xy, seen, P, focal, noise, tau, fallback=used)
        if np.array_equal(agree, used):
            break
        used = agree
        pts = _solve_masked(xy, conf, seen, P, used, block)
    return pts, used & np.isfinite(pts).all(axis=-1, keepdims=True)


def _solve_masked(xy, conf, active, P, used, block):
    """Weighted DLT (F, J, 3) over the cameras of ``used`` (F, J, C); NaN where it has none."""
    n_frames, n_joints = xy.shape[:2]
    w = np.where(active, conf, 0.0)
    pts = np.empty((n_frames, n_joints, 3))
    for b0 in range(0, n_frames, block):
        sl = slice(b0, min(b0 + block, n_frames))
        terms = np.moveaxis(normal_terms(xy[sl], w[sl], P), -1, 0)           # (10, f, J, C)
        pts[sl] = solve_normal((terms * used[sl]).sum(axis=-1))
    return np.where(used.any(axis=-1)[..., None], pts, np.nan)


def smooth_points(points, fps, params, log=None):
    """Gap filling and Butterworth smoothing of points (F, n, 3) as the reconstruction does it.

    Interior gaps of at most ``params.max_gap_frames`` are bridged; longer ones
    stay NaN. ``log`` (a list), when given, receives the findings on joints:
    then the second axis must be the 17 joints.
    """
    missing = ~np.isfinite(points).all(axis=-1)
    filled = fill_short_gaps(points, params.max_gap_frames)
    if log is not None:
        _log_long_gaps(~np.isfinite(filled).all(axis=-1), ~missing, params.max_gap_frames, log)
    if not params.smooth:
        return filled
    need = min_filter_length(order=params.filter_order)
    if points.shape[0] < need:
        if log is not None:
            log.append(f"trial has {points.shape[0]} frames, fewer than the {need} the "
                       f"Butterworth filter needs: not smoothed")
        return filled
    return butterworth_filter(filled, params.cutoff_hz, fs=fps, order=params.filter_order, axis=0)


def _log_long_gaps(long_gap, present, max_gap, log):
    """Findings on (F, J) NaN runs not filled: interior gaps longer than ``max_gap``,
    and frames without a point before a joint's first or after its last point."""
    n = long_gap.shape[0]
    lead = np.argmax(present, axis=0)                     # frames before the first point
    trail = np.argmax(present[::-1], axis=0)              # frames after the last point
    t = np.arange(n)[:, None]
    interior = long_gap & (t >= lead) & (t < n - trail)
    # A gap starts where ``interior`` turns on.
    starts = interior & ~np.vstack([np.zeros((1, interior.shape[1]), bool), interior[:-1]])
    for j in np.flatnonzero(present.any(axis=0)):         # never reconstructed: reported separately
        if starts[:, j].any():
            log.append(f"{JOINT_NAMES[j]}: {int(starts[:, j].sum())} gaps ({int(interior[:, j].sum())} frames) "
                       f"longer than max_gap_frames={max_gap} left as NaN")
        if lead[j] or trail[j]:
            log.append(f"{JOINT_NAMES[j]}: no point in the first {int(lead[j])} and the last {int(trail[j])} "
                       "frames, left as NaN")


def reconstruct_trial(keypoints, cameras, *, fps, params=None, progress=False, source=None, desc=None):
    """Reconstruct the 3D joints of one trial from its 2D keypoints.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        x, y in distorted pixels and confidence in [0, 1]; NaN x/y where missed.
    cameras : CameraGroup
        The calibration of those cameras, in the keypoints' camera order
        (``CameraGroup.subset(names)``).
    fps : float
        Frame rate, Hz (sets the filter).
    params : ReconstructionParams, optional
    progress : bool
        Show a progress bar over the stages (stderr).
    source, desc : str, optional
        Named in error messages / the progress bar.

    Returns
    -------
    Reconstruction
    """
    params = params or ReconstructionParams()
    keypoints = _check_inputs(keypoints, cameras, fps, params, source)
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm
    bar = tqdm(total=4, desc=desc or "reconstruct", unit="stage", disable=not progress or None, leave=False)
    log = []
    # The products here are many small ones; BLAS threads only contend (3x slower on 2 cores).
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return _reconstruct(keypoints, cameras, fps, params, bar, log)
    finally:
        bar.close()


def observations(keypoints, cameras):
    """The detections as the reconstruction uses them, per point with the cameras last.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        As keypoints2d.npz stores them.
    cameras : CameraGroup

    Returns
    -------
    conf : ndarray, shape (n_frames, 17, n_cams)
        Confidence, 0 where not seen.
    seen : ndarray of bool, shape (n_frames, 17, n_cams)
        Finite x, y and confidence > 0.
    pixels : ndarray, shape (n_frames, 17, n_cams, 2)
        NaN where not seen.
    xy : ndarray, shape (n_frames, 17, n_cams, 2)
        Undistorted normalised coordinates.
    """
    # keypoints2d stores (F, C, J, 3); this is the one place that layout is turned.
    per_point = np.ascontiguousarray(np.asarray(keypoints, dtype=float).transpose(0, 2, 1, 3))
    conf = per_point[..., 2]
    pixels = per_point[..., :2]
    seen = np.isfinite(pixels).all(axis=-1) & np.isfinite(conf) & (conf > 0)
    conf = np.where(seen, conf, 0.0)
    pixels = np.where(seen[..., None], pixels, np.nan)
    return conf, seen, pixels, cameras.undistort(pixels)


def _reconstruct(keypoints, cameras, fps, params, bar, log):
    n_frames, n_cams = keypoints.shape[:2]
    bar.set_postfix_str("candidates")
    # Per point, cameras last, as the camera group's methods take them: (F, J, C, ...).
    conf, seen, pixels, xy = observations(keypoints, cameras)
    n_seen = seen.sum(axis=2)                                               # (F, J)
    pts, used, noise = _choose(params.method, xy, conf, seen, cameras, params)
    bar.update(1)

    bar.set_postfix_str("refinement")
    flat_pts = pts.reshape(-1, 3)
    flat_pix = pixels.reshape(-1, n_cams, 2)
    flat_used = used.reshape(-1, n_cams)
    flat_w = np.where(flat_used, conf.reshape(-1, n_cams), 0.0)
    if params.refine:
        flat_pts = refine_points(cameras, flat_pts, flat_pix, flat_w, iterations=params.refine_iterations)
    err = reprojection_error(cameras, flat_pts, flat_pix, flat_used).reshape(n_frames, N_JOINTS)
    unsmoothed = flat_pts.reshape(n_frames, N_JOINTS, 3)
    bar.update(1)

    bar.set_postfix_str("smoothing")
    for j in range(N_JOINTS):  # findings only, 17 short messages
        few = int((n_seen[:, j] < params.min_cameras).sum())
        if few:
            log.append(f"{JOINT_NAMES[j]}: {few} frames seen by fewer than {params.min_cameras} cameras")
    joints = smooth_points(unsmoothed, fps, params, log)
    bar.update(1)
    has = np.isfinite(unsmoothed).all(axis=-1)
    mask_bits = subset_bitmasks(used.reshape(-1, n_cams)).reshape(n_frames, N_JOINTS)
    rec = Reconstruction(joints=joints, subsets=np.where(has, mask_bits, 0),
                         reprojection_error=np.where(has, err, np.nan),
                         n_views=np.where(has, used.sum(axis=-1), 0), n_seen=n_seen,
                         unsmoothed=unsmoothed, cameras=tuple(cameras.names), fps=float(fps),
                         params=params, log=log, noise=noise)
    bar.update(1)
    return rec


def reconstruct_session(session, out_dir, *, trials=None, params=None, progress=True, log=None):
    """Reconstruct every trial of a session that has keypoints2d.

    Parameters
    ----------
    session : Session or path
        A loaded session, or its folder / session.toml.
    out_dir : path
        ``out_dir/<trial>/poses3d.npz`` is written per trial (atomically), with
        the provenance of :meth:`Reconstruction.npz_extras`.
    trials : sequence of str, optional
        Only these trials (each must exist and have keypoints2d).
    params : ReconstructionParams, optional
    progress : bool
        A progress bar per trial (stderr).
    log : callable, optional
        Called with each finding as ``log("trial: message")``.

    Returns
    -------
    dict of str to Path
        The poses3d.npz written, by trial name, in session order.
    """
    from sportspose.protocols.session import Session, load_session
    if not isinstance(session, Session):
        session = load_session(session)
    params = params or ReconstructionParams()
    out_dir = check_output_dir(out_dir, session.inputs)
    if trials:
        chosen = [session.trial(name) for name in trials]
        lacking = [t.name for t in chosen if t.keypoints2d is None]
        if lacking:
            raise InputError(f"{session.source}: trials {', '.join(lacking)} have no keypoints2d to reconstruct")
    else:
        chosen = [t for t in session.trials if t.keypoints2d is not None]
        if log is not None:
            for t in session.trials:
                if t.keypoints2d is None and t.poses3d is None:
                    log(f"{t.name}: no keypoints2d (run 'sportspose detect' on its videos first); not reconstructed")
    if not chosen:
        raise InputError(f"{session.source}: no trial has keypoints2d to reconstruct")
    calibration = CameraGroup.from_toml(session.calibration)
    written = {}
    for trial in chosen:
        kp = load_keypoints2d(trial.keypoints2d)
        cams = calibration.subset(kp.cameras, source=trial.keypoints2d)
        rec = reconstruct_trial(kp.keypoints, cams, fps=session.fps, params=params, progress=progress,
                                source=trial.keypoints2d, desc=trial.name)
        findings = list(rec.log)
        if kp.fps is not None and abs(kp.fps - session.fps) > 1e-6:
            findings.insert(0, f"keypoints2d says fps {kp.fps} but the session's {session.fps} Hz is used")
        path = output_path(out_dir, trial.name, "poses3d.npz")
        extras = rec.npz_extras()
        extras["log"] = np.array(findings, dtype=str)
        save_poses3d(path, rec.joints, fps=session.fps, within=out_dir, **extras)
        if log is not None:
            for line in findings:
                log(f"{trial.name}: {line}")
        written[trial.name] = path
    return written
