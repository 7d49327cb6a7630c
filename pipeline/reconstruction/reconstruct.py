"""Markerless reconstruction of a trial: 2D keypoints of every camera -> 3D joints (paper Sec. 3.1).

Steps of the full method (``method="subsets"``), per frame and joint:

1. undistort each camera's detections once (normalised coordinates);
2. drop up to ``max_dropped_cameras`` cameras whose confidence is lowest and
   below ``confidence_threshold`` (Fig. 2; 0 by default, so none: the robust
   path cost of step 4 leaves out cameras by their residuals instead), never
   below ``min_cameras``;
3. triangulate every subset of at least ``min_cameras`` kept cameras by
   confidence-weighted linear DLT (:mod:`.triangulation`): 120 candidates for
   7 cameras; beyond 8 cameras, every camera pair and its RANSAC consensus
   set instead (``N (N - 1)`` candidates, 240 for 16 cameras);
4. per joint, choose one candidate per frame by the shortest path over
   frames (:mod:`.temporal_path`): edge weight = 3D distance (Eq. 1), plus a
   node cost (default ``path_cost="robust"``: the truncated least-squares
   score of the candidate over every active camera, residuals in multiples of
   the trial's own detector noise, :mod:`.path_cost`);
5. re-solve the chosen point (for the robust cost over the cameras that agree
   with it) and refine it non-linearly over those cameras with the full
   distortion model (:mod:`.refine`);
6. fill gaps of at most ``max_gap_frames`` frames, and smooth with the
   zero-lag Butterworth filter (4th order overall, 6 Hz;
   :mod:`.filtering`). Longer gaps stay NaN.

Steps 1-4 stream through the trial a block of frames at a time
(:func:`block_frames`), and step 5 a second time, recomputing only the chosen
candidates; the path decides frames as soon as every survivor path agrees on
them. So one block's candidates are held at once and little else grows with
the trial (:func:`memory_estimate`; a trial the machine cannot hold is refused
up front, before any work).

Baselines in the same API, so that the gain of the full method can be measured:
``method="all"`` triangulates every camera that saw the joint (weighted DLT,
no dropping, no path); ``method="best-subset"`` takes, per point, the subset of
the seen cameras with the lowest reprojection error (as aniposelib's
``triangulate_ransac``). Both then share steps 5 and 6.
"""
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import check_pixels_in_images, load_keypoints2d, save_poses3d, validate_keypoints
from sportspose.pipeline.io.npz import NpzReader
from sportspose.pipeline.reconstruction.filtering import butterworth_filter, fill_short_gaps, lowest_cutoff, min_filter_length
from sportspose.pipeline.reconstruction.params import METHODS, PATH_COSTS, ReconstructionParams
from sportspose.pipeline.reconstruction.path_cost import (
    NoiseEstimate,
    consensus,
    estimate_noise,
    msac_node_cost,
    outlier_threshold,
)
from sportspose.pipeline.reconstruction.refine import refine_points, reprojection_error
from sportspose.pipeline.reconstruction.temporal_path import PathStream
from sportspose.pipeline.reconstruction.rig_check import check_rig
from sportspose.pipeline.reconstruction.triangulation import (
    MAX_CAMERAS,
    CandidateGenerator,
    Candidates,
    candidate_generator,
    normal_terms,
    select_cameras,
    subset_bitmasks,
    triangulate_masked,
)
from sportspose.pipeline.reconstruction.time_offsets import (
    SYNC_MODES,
    AppliedOffsets,
    apply_offsets,
    check_offsets_fit,
    session_offsets,
)
from sportspose.pipeline.threads import in_background, ordered_map, thread_budget
from sportspose.protocols.errors import InputError, check_choice
from sportspose.protocols.files import StrPath, check_output_dir, output_path
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

if TYPE_CHECKING:
    from sportspose.protocols.session import Session, Trial

__all__ = ["CONSENSUS_ROUNDS", "METHODS", "PATH_COSTS", "NoiseEstimate", "Reconstruction", "ReconstructionParams",
           "active_cameras", "focal_lengths", "memory_estimate", "observations", "path_noise", "path_vertices",
           "reconstruct_session", "reconstruct_trial", "resolve_chosen", "smooth_points"]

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
        The detector noise and mm per px the ``robust`` path cost (and the
        consensus sets' inlier threshold) used.
    """

    joints: np.ndarray
    subsets: np.ndarray
    reprojection_error: np.ndarray
    n_views: np.ndarray
    n_seen: np.ndarray
    unsmoothed: np.ndarray
    cameras: tuple[str, ...]
    fps: float
    params: ReconstructionParams
    log: list[str] = field(default_factory=list)
    noise: NoiseEstimate | None = None

    def npz_extras(self) -> dict[str, NDArray[Any]]:
        """Provenance arrays for :func:`save_poses3d` (FORMATS.md: optional extra keys)."""
        extras = {"subsets": self.subsets, "reprojection_error": self.reprojection_error,
                  "n_views": self.n_views, "n_seen": self.n_seen, "cameras": np.array(self.cameras),
                  "params": np.array(self.params.to_json()), "log": np.array(self.log, dtype=str)}
        if self.noise is not None:
            extras["path_noise_px"] = np.array(self.noise.sigma_px)
            extras["path_mm_per_px"] = np.array(self.noise.mm_per_px)
        return extras


def _check_inputs(keypoints: ArrayLike, cameras: CameraGroup, fps: float, params: ReconstructionParams,
                  source: StrPath | None) -> NDArray[np.float64]:
    if not isinstance(cameras, CameraGroup):
        raise InputError(f"cameras must be a CameraGroup, got {type(cameras).__name__}")
    keypoints = validate_keypoints(keypoints, source=source)
    where = f"{source}: " if source else ""
    if keypoints.shape[1] != len(cameras):
        raise InputError(f"{where}keypoints has shape {keypoints.shape} ({keypoints.shape[1]} cameras on axis 1) "
                         f"but the calibration gives {len(cameras)} cameras ({', '.join(cameras.names)})")
    if keypoints.shape[0] == 0:
        raise InputError(f"{where}keypoints has shape {keypoints.shape}: no frames to reconstruct")
    if not 2 <= len(cameras) <= MAX_CAMERAS:
        raise InputError(f"{where}keypoints has {len(cameras)} camera(s) ({', '.join(cameras.names)}) but a "
                         f"reconstruction needs 2 to {MAX_CAMERAS} cameras")
    if not (fps and np.isfinite(fps) and fps > 0):
        raise InputError(f"fps is {fps} but expected a finite positive rate in Hz")
    check_pixels_in_images(keypoints, cameras.cameras, source=source)
    _check_cutoff(keypoints.shape[0], fps, params, str(source) if source else "keypoints")
    if params.min_cameras > len(cameras):
        raise InputError(f"{where}min_cameras is {params.min_cameras} but the calibration gives only "
                         f"{len(cameras)} cameras ({', '.join(cameras.names)})")
    return keypoints


def focal_lengths(cameras: CameraGroup) -> NDArray[np.float64]:
    """Each camera's focal length, px, the mean of fx and fy: (n_cams,) (ideal-image px of the residuals)."""
    return np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in cameras])


# The working set of one block of frames (its candidates, their node costs and the path's distance
# rows) is kept under this; ``ReconstructionParams.chunk_frames`` caps the frames per block.
BLOCK_BYTES = 96 * 2**20
# The trial's noise is estimated from at most this many evenly spaced frames (all of a shorter
# trial): its median of >= 2048 x 17 x 2 x (cameras) residual components has a relative standard
# error below 0.5 %, and time and memory stop growing with the trial.
NOISE_FRAMES = 2048
# The chosen points' consensus (:func:`resolve_chosen`) is re-solved until its cameras stop changing,
# at most this many times.
CONSENSUS_ROUNDS = 5


def block_frames(n_joints: int, n_cams: int, n_candidates: int, kind: str, params: ReconstructionParams) -> int:
    """Frames per block of the streamed reconstruction: ``params.chunk_frames``, fewer where a
    block of them would not fit :data:`BLOCK_BYTES`."""
    return max(1, min(int(params.chunk_frames), BLOCK_BYTES // _block_bytes_per_frame(n_joints, n_cams,
                                                                                       n_candidates, kind)))


def _block_bytes_per_frame(n_joints: int, n_cams: int, n_candidates: int, kind: str) -> int:
    # Per candidate: its point (float64) and validity, node costs (float64 and float32), the path's
    # float32 distance rows and back-pointers, the node cost's float32 temporaries; per candidate
    # and camera: its membership and, for consensus sets, the float32 projections of the pairs.
    per_camera = 40 if kind == "consensus" else 2
    return int(n_joints * n_candidates * (140 + per_camera * n_cams))


def _frame_bytes(n_joints: int, n_cams: int) -> int:
    """Bytes held per frame of the trial: the outputs, their smoothing, the noise sample's share."""
    return int(n_joints * (30 * 8 + 4 * n_cams * 8))


def memory_estimate(n_frames: int, n_cams: int, params: ReconstructionParams | None = None, *,
                    n_joints: int = N_JOINTS, threads: int = 1) -> tuple[int, int]:
    """Bytes the reconstruction of a trial needs at most (beyond its input), and the candidate count.

    Parameters
    ----------
    n_frames, n_cams : int
    params : ReconstructionParams, optional
    threads : int
        Of the reconstruction: with two or more, ``threads`` blocks are computed while the path
        sweeps another (:func:`_choices`), so ``threads + 1`` blocks' working sets are held.

    Returns
    -------
    need : int
        Bytes: the working set of the blocks in flight (:func:`block_frames`) plus what is kept
        per frame.
    n_candidates : int
        Candidates per joint and frame (0 for ``method="all"``).
    """
    params = params or ReconstructionParams()
    per_frame = _frame_bytes(n_joints, n_cams)
    if params.method == "all":
        return int(min(n_frames, params.chunk_frames) * n_joints * n_cams * 200 + n_frames * per_frame), 0
    gen = candidate_generator(n_cams, min_size=params.min_cameras, kind=params.candidates,
                              max_candidates=params.max_candidates)
    block = min(n_frames, block_frames(n_joints, n_cams, gen.n_candidates, gen.kind, params))
    noise = min(n_frames, NOISE_FRAMES) * n_joints * n_cams * 200
    in_flight = 1 if threads < 2 else int(threads) + 1
    work = in_flight * block * _block_bytes_per_frame(n_joints, n_cams, gen.n_candidates, gen.kind)
    return int(max(work, noise) + n_frames * per_frame), gen.n_candidates


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable of /proc/meminfo, or the physical
    memory; None where neither can be read."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(n_frames: int, n_cams: int, params: ReconstructionParams, source: StrPath | None,
                  threads: int = 1) -> None:
    if not 2 <= n_cams <= MAX_CAMERAS:   # said here with the file: the estimate would refuse it without one
        raise InputError(f"{f'{source}: ' if source else ''}keypoints has {n_cams} camera(s) but a reconstruction "
                         f"needs 2 to {MAX_CAMERAS} cameras")
    need, n_cand = memory_estimate(n_frames, n_cams, params, threads=threads)
    have = available_memory()
    if have is not None and need > have:
        where = f"{source}: " if source else ""
        cands = f" x {n_cand} candidates per joint and frame" if n_cand else ""
        raise InputError(f"{where}reconstructing {n_frames} frames x {n_cams} cameras{cands} needs about "
                         f"{_size(need)} but this machine has {_size(have)} available; "
                         "lower --max-candidates or --chunk-frames"
                         + (f" or the threads (SPORTSPOSE_THREADS, {threads} now)" if threads > 1 else "")
                         + ", or split the trial")


def _size(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.2f} GiB" if n_bytes >= 2**30 else f"{n_bytes / 2**20:.1f} MiB"


def noise_frames(n_frames: int) -> NDArray[np.int64]:
    """Indices of the frames the noise is estimated from (:data:`NOISE_FRAMES`), ascending."""
    if n_frames <= NOISE_FRAMES:
        return np.arange(n_frames)
    return np.unique(np.linspace(0, n_frames - 1, NOISE_FRAMES).round().astype(np.int64))


def path_noise(xy: NDArray[np.float64], conf: NDArray[np.float64], active: NDArray[np.bool_], cameras: CameraGroup, params: ReconstructionParams, *,
               terms: NDArray[np.float64] | None = None) -> NoiseEstimate:
    """The :class:`NoiseEstimate` of the ``robust`` path cost and the consensus sets
    (``params.noise_px`` fixes sigma).

    ``xy`` (F, J, C, 2) normalised coordinates, ``conf`` and ``active`` (F, J, C); of a trial
    longer than :data:`NOISE_FRAMES`, those frames evenly spaced are used. ``terms``: their
    :func:`normal_terms` with the active cameras' confidences, if already computed.
    """
    idx = noise_frames(xy.shape[0])
    if idx.size < xy.shape[0]:
        xy, conf, active = xy[idx], conf[idx], active[idx]
        terms = None if terms is None else terms[idx]
    noise = estimate_noise(xy, conf, active, cameras.extrinsics, focal_lengths(cameras),
                           significance=params.outlier_significance, terms=terms)
    if params.noise_px is not None:
        noise = NoiseEstimate(float(params.noise_px), noise.mm_per_px, noise.n_residuals)
    return noise


def path_vertices(cand: Candidates, xy: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: NDArray[np.float64], focal: NDArray[np.float64], params: ReconstructionParams,
                  noise: NoiseEstimate | None) -> tuple[NDArray[np.bool_], NDArray[np.float64] | None]:
    """The path's vertices of a block of candidates: which may be chosen, and their node cost (mm).

    Parameters
    ----------
    cand : Candidates
        Of n frames.
    xy : ndarray, shape (n, n_joints, n_cams, 2)
        The observations of those frames, normalised coordinates.
    active : ndarray of bool, shape (n, n_joints, n_cams)
        Active cameras (seen and kept).
    extrinsics : ndarray, shape (n_cams, 3, 4)
    focal : ndarray, shape (n_cams,)
    params : ReconstructionParams
    noise : NoiseEstimate or None
        Needed for ``path_cost="robust"``.

    Returns
    -------
    valid : ndarray of bool, shape (n, n_joints, n_candidates)
    node : ndarray, shape (n, n_joints, n_candidates), or None for ``path_cost="distance"``
    """
    if params.path_cost == "robust":
        if noise is None:
            raise ValueError("path_cost='robust' needs the trial's NoiseEstimate (path_noise)")
        node = msac_node_cost(cand.points, cand.valid, xy, active, extrinsics, focal, noise,
                              outlier_threshold(params.outlier_significance))
        return cand.valid, node
    if params.path_cost == "distance+reprojection":
        if cand.error is None:
            raise ValueError("path_cost='distance+reprojection' needs the candidates' error (solve(error=True))")
        left_out = active.sum(axis=2)[..., None] - cand.size                    # (n, J, S)
        return cand.valid, params.reprojection_weight * np.where(cand.valid, cand.error, 0.0) \
            + params.missing_view_cost * left_out
    return cand.valid, None


class _Trial:
    """A trial's detections, turned into the reconstruction's observations a block of frames at a time."""

    def __init__(self, keypoints: NDArray[np.float64], cameras: CameraGroup, params: ReconstructionParams) -> None:
        self.keypoints, self.cameras, self.params = keypoints, cameras, params
        self.P, self.focal = cameras.extrinsics, focal_lengths(cameras)
        self.n_frames, self.n_cams = keypoints.shape[:2]
        # A trial no longer than the noise sample is observed once, for the noise and both passes:
        # that is the noise sample's memory (memory_estimate counts it), and two undistortions and
        # two sets of normal terms fewer.
        self._all = self._observe(slice(None)) if self.n_frames <= NOISE_FRAMES else None
        self._all_terms = None
        if self._all is not None and params.method != "all":     # "all" solves over the seen cameras
            conf, _, _, xy, active = self._all
            self._all_terms = normal_terms(xy, np.where(active, conf, 0.0), self.P)
            self._all_terms.flags.writeable = False

    def terms(self, frames: slice | NDArray[np.int64], conf: NDArray[np.float64], xy: NDArray[np.float64],
              active: NDArray[np.bool_]) -> NDArray[np.float64]:
        """:func:`normal_terms` (n, J, C, 10) of ``frames`` with the active cameras' confidences
        (``conf``, ``xy``, ``active``: :meth:`observe` of those frames)."""
        if self._all_terms is not None:
            return self._all_terms[frames]
        return normal_terms(xy, np.where(active, conf, 0.0), self.P)

    def observe(self, frames: slice | NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """conf, seen, pixels, xy (:func:`observations`) and the active cameras of ``frames``
        (read-only: they may be views of arrays kept for the whole trial)."""
        if self._all is not None:
            return tuple(a[frames] for a in self._all)  # type: ignore[return-value]
        return self._observe(frames)

    def _observe(self, frames: slice | NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        conf, seen, pixels, xy = observations(self.keypoints[frames], self.cameras)
        active = active_cameras(conf, seen, self.params)
        out = (conf, seen, pixels, xy, active)
        for a in out:
            a.flags.writeable = False
        return out

    def noise(self) -> NoiseEstimate:
        frames = noise_frames(self.n_frames)
        conf, _, _, xy, active = self.observe(frames)
        return path_noise(xy, conf, active, self.cameras, self.params, terms=self.terms(frames, conf, xy, active))


def _choices(trial: _Trial, gen: CandidateGenerator, params: ReconstructionParams,
             noise_of: Callable[[], NoiseEstimate | None], block: int, bar: Any = None,
             threads: int = 1) -> NDArray[np.int64]:
    """The chosen candidate (F, J) of the temporal path or of the best subset (-1 where none).

    ``noise_of()`` gives the noise estimate (it may still be being computed). With ``threads``
    >= 2 that many blocks' candidates are computed side by side while the path sweeps the one
    before them (:func:`~sportspose.pipeline.threads.ordered_map`)."""
    n_frames = trial.n_frames
    stream = PathStream(n_frames, N_JOINTS, gen.n_candidates, beam=params.path_beam) \
        if params.method == "subsets" else None
    best = None if stream else np.full((n_frames, N_JOINTS), -1, dtype=np.int64)
    need_error = params.method == "best-subset" or params.path_cost == "distance+reprojection"

    def vertices(sl: slice) -> tuple[slice, Candidates, NDArray[np.bool_], NDArray[np.float64] | None]:
        conf, _, _, xy, active = trial.observe(sl)
        terms = trial.terms(sl, conf, xy, active)
        cand = gen.solve(terms, xy, active, trial.P, trial.focal, error=need_error)
        if stream is None:
            return sl, cand, cand.valid, None
        valid, node = path_vertices(cand, xy, active, trial.P, trial.focal, params, noise_of())
        return sl, cand, valid, node

    blocks = (slice(b0, min(b0 + block, n_frames)) for b0 in range(0, n_frames, block))
    for sl, cand, valid, node in ordered_map(vertices, blocks, threads=threads):
        if stream is None:
            # best-subset: lowest error; among equal errors the larger subset (later index).
            assert best is not None and cand.error is not None
            err = np.where(cand.valid, cand.error, np.inf)
            pick = err.shape[2] - 1 - np.argmin(err[..., ::-1], axis=2)
            best[sl] = np.where(cand.valid.any(axis=2), pick, -1)
        else:
            stream.advance(cand.points, valid, node_cost=node)
        if bar is not None:
            bar.update(sl.stop - sl.start)
    if stream is not None:
        return stream.finish()
    assert best is not None
    return best


def _chosen(trial: _Trial, gen: CandidateGenerator | None, choice: NDArray[np.int64] | None, conf: NDArray[np.float64], seen: NDArray[np.bool_], xy: NDArray[np.float64],
            active: NDArray[np.bool_], params: ReconstructionParams, noise: NoiseEstimate | None, *,
            terms: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Points (n, J, 3) and camera masks (n, J, C) of a block: the chosen candidates re-solved, then for
    the robust path over the cameras that agree with them (``method="all"``: every seen camera).
    ``terms``: the block's :func:`normal_terms` with the active cameras' confidences, if known."""
    P = trial.P
    if params.method == "all":
        used = seen & (seen.sum(axis=2, keepdims=True) >= params.min_cameras)
        pts = _solve(normal_terms(xy, np.where(seen, conf, 0.0), P), used)
        return pts, used & np.isfinite(pts).all(axis=-1, keepdims=True)
    assert gen is not None and choice is not None          # methods with candidates
    if terms is None:
        terms = normal_terms(xy, np.where(active, conf, 0.0), P)
    used = gen.cameras_of(choice, terms, xy, active, P)
    seen_terms = terms if active is seen or not _agreeing_cameras(params) else \
        normal_terms(xy, np.where(seen, conf, 0.0), P)
    return resolve_chosen(terms, used, xy, seen, P, trial.focal, params, noise, seen_terms=seen_terms)


def active_cameras(conf: NDArray[np.float64], seen: NDArray[np.bool_],
                   params: ReconstructionParams) -> NDArray[np.bool_]:
    """Step 2: the cameras kept per point, (..., n_cams) bool.

    For ``method="subsets"``, the seen cameras less up to ``max_dropped_cameras`` whose confidence is
    lowest and below ``confidence_threshold`` (:func:`~.triangulation.select_cameras`; none with the
    default threshold 0); every seen camera for the baselines. ``conf`` and ``seen`` (..., n_cams)
    as :func:`observations` gives them.
    """
    if params.method != "subsets":
        return seen
    return select_cameras(conf, seen, threshold=params.confidence_threshold, max_dropped=params.max_dropped_cameras,
                          min_cameras=params.min_cameras)


def _agreeing_cameras(params: ReconstructionParams) -> bool:
    """Whether the chosen points are re-solved over the cameras that agree with them (step 5)."""
    return params.method == "subsets" and params.path_cost == "robust"


def resolve_chosen(terms: NDArray[np.float64], used: NDArray[np.bool_], xy: NDArray[np.float64],
                   seen: NDArray[np.bool_], extrinsics: NDArray[np.float64], focal: NDArray[np.float64],
                   params: ReconstructionParams, noise: NoiseEstimate | None, *,
                   seen_terms: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Step 5 before the refinement: the chosen candidates' points, re-solved.

    Each point is the weighted DLT over the cameras of its chosen candidate; for the ``robust``
    path cost it is then re-solved over the cameras that agree with it
    (:func:`~.path_cost.consensus`: seen and within tau sigma; dropped ones taken back) until those
    no longer change, at most :data:`CONSENSUS_ROUNDS` times. The reconstruction calls it on each
    block of frames, the camera ablation on a block's rigs x joints with ``seen`` limited to each
    rig's cameras: one choice step for both.

    Parameters
    ----------
    terms : ndarray, shape (..., n_cams, 10)
        :func:`~.triangulation.normal_terms` with the active cameras' confidences; the leading
        axes broadcast against those of ``used`` (``(n, 1, J, C, 10)`` for rigs ``(n, R, J, C)``).
    used : ndarray of bool, shape (..., n_cams)
        The chosen candidates' cameras (none where no candidate was chosen).
    xy : ndarray, shape (..., n_cams, 2)
        Normalised coordinates (broadcast as ``terms``).
    seen : ndarray of bool, shape (..., n_cams)
        The cameras that may agree: those with a detection (of a rig: its cameras only).
    extrinsics : ndarray, shape (n_cams, 3, 4)
    focal : ndarray, shape (n_cams,)
    params : ReconstructionParams
    noise : NoiseEstimate or None
        The trial's (:func:`path_noise`); needed for the ``robust`` path cost.
    seen_terms : ndarray, shape (..., n_cams, 10), optional
        ``normal_terms`` with every seen camera's confidence (default ``terms``: the same where no
        camera was dropped).

    Returns
    -------
    points : ndarray, shape (..., 3)
        mm; NaN where no candidate was chosen or its cameras give no point.
    used : ndarray of bool, shape (..., n_cams)
        The cameras each point was solved over (for the robust cost: none where it is NaN).
    """
    pts = _solve(terms, used)
    if not _agreeing_cameras(params):
        return pts, used
    if noise is None:
        raise ValueError("path_cost='robust' needs the trial's NoiseEstimate (path_noise)")
    tau = outlier_threshold(params.outlier_significance)
    seen_terms = terms if seen_terms is None else seen_terms
    lead = pts.shape[:-1]
    n_cams = used.shape[-1]
    pts, used = pts.reshape(-1, 3), np.broadcast_to(used, lead + (n_cams,)).reshape(-1, n_cams).copy()
    seen_terms = np.broadcast_to(seen_terms, lead + seen_terms.shape[-2:]).reshape(-1, n_cams, seen_terms.shape[-1])
    xy = np.broadcast_to(xy, lead + xy.shape[-2:]).reshape(-1, n_cams, 2)
    seen = np.broadcast_to(seen, lead + (n_cams,)).reshape(-1, n_cams)
    # Each round takes up only the points whose cameras changed in the one before: the others are at
    # their fixed point already (the same result as re-checking every point each round). Nor can the
    # consensus change a point without a position, or one only two cameras saw that uses both.
    n_seen = seen.sum(axis=-1)
    todo = np.flatnonzero(np.isfinite(pts).all(axis=-1) & ((n_seen > 2) | ((n_seen == 2) & (used != seen).any(axis=-1))))
    for _ in range(CONSENSUS_ROUNDS):
        # A single point of several is checked as two: numpy's matmul of one row takes BLAS's gemv, other bits.
        if todo.size == 0:
            break
        rows = np.repeat(todo, 2) if todo.size == 1 < pts.shape[0] else todo
        agree = consensus(pts[rows], xy[rows], seen[rows], extrinsics, focal, noise, tau,
                          fallback=used[rows])[:todo.size]
        moved = (agree != used[todo]).any(axis=-1)
        if not moved.any():
            break
        todo = todo[moved]
        used[todo] = agree[moved]
        pts[todo] = _solve(seen_terms[todo], used[todo])
    pts, used = pts.reshape(lead + (3,)), used.reshape(lead + (n_cams,))
    return pts, used & np.isfinite(pts).all(axis=-1, keepdims=True)


def _solve(terms: NDArray[np.float64], used: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The weighted DLT over the cameras of ``used`` (n, J, C); NaN where it has none."""
    return np.where(np.asarray(used.any(axis=-1))[..., None], triangulate_masked(terms, used), np.nan)


def smooth_points(points: NDArray[np.float64], fps: float, params: ReconstructionParams, log: list[str] | None = None) -> NDArray[np.float64]:
    """Gap filling and Butterworth smoothing of points (F, n, 3) as the reconstruction does it.

    Interior gaps of at most ``params.max_gap_frames`` are bridged; longer ones
    stay NaN. ``log`` (a list), when given, receives the findings on joints:
    then the second axis must be the 17 joints.
    """
    missing = ~np.asarray(np.isfinite(points).all(axis=-1))
    filled = fill_short_gaps(points, params.max_gap_frames)
    if log is not None:
        _log_long_gaps(~np.asarray(np.isfinite(filled).all(axis=-1)), ~missing, params.max_gap_frames, log)
    if not params.smooth:
        return filled
    need = min_filter_length(order=params.filter_order)
    if points.shape[0] < need:
        if log is not None:
            log.append(f"trial has {points.shape[0]} frames, fewer than the {need} the "
                       f"Butterworth filter needs: not smoothed")
        return filled
    return butterworth_filter(filled, params.cutoff_hz, fs=fps, order=params.filter_order, axis=0)


def _log_long_gaps(long_gap: NDArray[np.bool_], present: NDArray[np.bool_], max_gap: int, log: list[str]) -> None:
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


def reconstruct_trial(keypoints: ArrayLike, cameras: CameraGroup, *, fps: float,
                      params: ReconstructionParams | None = None, progress: bool = False,
                      source: StrPath | None = None, desc: str | None = None,
                      threads: int | None = None, rig_check: bool = True) -> Reconstruction:
    """Reconstruct the 3D joints of one trial from its 2D keypoints.

    The trial streams through the candidates and the temporal path a block of
    frames at a time (:func:`block_frames`), then a second time through the
    chosen points' re-solution and refinement, so that the memory held beyond
    one block is a few hundred bytes per frame (:func:`memory_estimate`; a
    trial that would not fit the machine is refused up front).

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
        Show a progress bar over the frames (stderr).
    source, desc : str, optional
        Named in error messages / the progress bar.
    threads : int, optional
        Threads to work on (default :func:`~sportspose.pipeline.threads.thread_budget`): with two,
        the next block's candidates are computed while the path sweeps the current one, and the
        refinement runs on blocks side by side. The result does not depend on it.
    rig_check : bool, keyword-only
        Name an impossible rig first (:func:`~.rig_check.check_rig`: an error, or
        findings in the log); False where the caller checked the full rig already
        and reconstructs subsets of it (the camera check's held-out rigs).

    Returns
    -------
    Reconstruction
    """
    params = params or ReconstructionParams()
    keypoints = _check_inputs(keypoints, cameras, fps, params, source)
    # An impossible rig is an error, a camera that cannot contribute a named finding, before any work.
    rig = check_rig(keypoints, cameras, source=source) if rig_check else None
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm
    n_frames = keypoints.shape[0]
    passes = 1 if params.method == "all" else 2
    bar = tqdm(total=passes * n_frames, desc=desc or "reconstruct", unit="frame", unit_scale=True,
               disable=not progress or None, leave=False)
    log: list[str] = rig.lines() if rig is not None else []
    # The products here are many small ones; BLAS threads only contend (3x slower on 2 cores).
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return _reconstruct(keypoints, cameras, fps, params, bar, log, source,
                                max(1, int(threads)) if threads is not None else thread_budget())
    finally:
        bar.close()


def observations(keypoints: ArrayLike, cameras: CameraGroup) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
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


def _reconstruct(keypoints: NDArray[np.float64], cameras: CameraGroup, fps: float, params: ReconstructionParams, bar: Any,
                 log: list[str], source: StrPath | None, threads: int) -> Reconstruction:
    n_frames, n_cams = keypoints.shape[:2]
    _check_memory(n_frames, n_cams, params, source, threads)
    trial = _Trial(keypoints, cameras, params)
    gen, noise, choice = None, None, None
    if params.method == "all":
        block = min(n_frames, params.chunk_frames)
    else:
        gen = candidate_generator(n_cams, min_size=params.min_cameras, kind=params.candidates,
                                  max_candidates=params.max_candidates)
        block = block_frames(N_JOINTS, n_cams, gen.n_candidates, gen.kind, params)
        noise_of: Callable[[], NoiseEstimate | None] = lambda: None
        if gen.kind == "consensus":         # its candidates need the noise
            noise = trial.noise()
            gen = gen.with_threshold(outlier_threshold(params.outlier_significance) * noise.sigma_px, trial.focal)
            noise_of = lambda: noise
        elif params.method == "subsets" and params.path_cost == "robust":
            # Only the node costs need it: the first blocks' candidates are solved meanwhile.
            noise_of = in_background(trial.noise, threads=threads)
        bar.set_postfix_str("candidates and path")
        choice = _choices(trial, gen, params, noise_of, block, bar, threads)
        noise = noise_of()

    bar.set_postfix_str("points and refinement")
    unsmoothed = np.full((n_frames, N_JOINTS, 3), np.nan)
    bits = np.zeros((n_frames, N_JOINTS), dtype=np.int64)
    n_views = np.zeros((n_frames, N_JOINTS), dtype=np.int64)
    n_seen = np.zeros((n_frames, N_JOINTS), dtype=np.int64)
    err = np.full((n_frames, N_JOINTS), np.nan)

    def points_of(sl: slice) -> tuple[slice, NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64],
                                      NDArray[np.bool_]]:
        """The block's refined points (n J, 3), their cameras (n, J, C), RMS error (n, J), seen (n, J, C)."""
        conf, seen, pixels, xy, active = trial.observe(sl)
        pts, used = _chosen(trial, gen, None if choice is None else choice[sl], conf, seen, xy, active, params, noise,
                            terms=None if gen is None else trial.terms(sl, conf, xy, active))
        flat_pts = pts.reshape(-1, 3)
        flat_pix = pixels.reshape(-1, n_cams, 2)
        flat_used = used.reshape(-1, n_cams)
        if params.refine:
            flat_w = np.where(flat_used, conf.reshape(-1, n_cams), 0.0)
            flat_pts = refine_points(cameras, flat_pts, flat_pix, flat_w, iterations=params.refine_iterations)
        e = reprojection_error(cameras, flat_pts, flat_pix, flat_used).reshape(-1, N_JOINTS)
        return sl, flat_pts, used, e, seen

    blocks = (slice(b0, min(b0 + block, n_frames)) for b0 in range(0, n_frames, block))
    # The blocks are independent here: side by side on the thread budget.
    for sl, flat_pts, used, e, seen in ordered_map(points_of, blocks, threads=threads):
        unsmoothed[sl] = flat_pts.reshape(-1, N_JOINTS, 3)
        has = np.isfinite(unsmoothed[sl]).all(axis=-1)
        bits[sl] = np.where(has, subset_bitmasks(used), 0)
        n_views[sl] = np.where(has, used.sum(axis=-1), 0)
        n_seen[sl] = seen.sum(axis=2)
        err[sl] = np.where(has, e, np.nan)
        bar.update(sl.stop - sl.start)

    bar.set_postfix_str("smoothing")
    # Frames no camera saw (out of view, occluded everywhere) are told apart from those too few saw.
    unseen = (n_seen == 0).sum(axis=0)
    too_few = ((n_seen > 0) & (n_seen < params.min_cameras)).sum(axis=0)
    some = "only 1 camera" if params.min_cameras == 2 else f"only 1 to {params.min_cameras - 1} cameras"
    for j in range(N_JOINTS):  # findings only, 17 short messages
        parts = ([f"{too_few[j]} frames seen by {some}"] if too_few[j] else []) + \
                ([f"{unseen[j]} frames by no camera" if too_few[j] else f"{unseen[j]} frames seen by no camera"]
                 if unseen[j] else [])
        if parts:
            log.append(f"{JOINT_NAMES[j]}: {', '.join(parts)}")
    joints = smooth_points(unsmoothed, fps, params, log)
    return Reconstruction(joints=joints, subsets=bits, reprojection_error=err, n_views=n_views, n_seen=n_seen,
                          unsmoothed=unsmoothed, cameras=tuple(cameras.names), fps=float(fps),
                          params=params, log=log, noise=noise)


def _check_cutoff(n_frames: int, fps: float, params: ReconstructionParams, where: str) -> None:
    """The smoothing cutoff against what ``n_frames`` at ``fps`` can realise (at least one cycle per trial)."""
    if not params.smooth or n_frames < min_filter_length(order=params.filter_order):
        return                     # not smoothed (said in the trial's log)
    lowest = lowest_cutoff(n_frames, fs=fps, order=params.filter_order)
    if params.cutoff_hz < lowest:
        raise InputError(f"{where}: --cutoff-hz {params.cutoff_hz:g} is below {lowest:.4g} Hz, the lowest frequency "
                         f"its {n_frames} frames at {fps:g} Hz hold (one cycle over them and the filter's padding); "
                         f"give at least {lowest:.4g} Hz")


def reconstruct_session(session: "Session | StrPath", out_dir: StrPath, *, trials: Sequence[str] | None = None,
                        params: ReconstructionParams | None = None, progress: bool = True,
                        log: Callable[[str], object] | None = None, sync: str = "session") -> dict[str, Path]:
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
    sync : str
        Camera time offsets (:mod:`.time_offsets`): ``session`` applies the
        trial's ``camera_frame_offsets``, else the calibration's
        ``frame_offsets``; ``auto`` starts from those and estimates each
        camera's offset in the trial from its 2D (:mod:`.sync_estimate`);
        ``off`` applies none. What was applied is in poses3d.npz:
        ``frame_offsets`` (n_cams,), ``frame_offsets_source``, and in ``params``.

    Returns
    -------
    dict of str to Path
        The poses3d.npz written, by trial name, in session order.
    """
    from sportspose.protocols.session import Session, load_session
    if not isinstance(session, Session):
        session = load_session(session)
    check_choice("sync", sync, SYNC_MODES)
    params = params or ReconstructionParams()
    out_dir = check_output_dir(out_dir, session.protected)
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
    calibration = CameraGroup.from_toml(session.require_calibration("reconstructing trials from keypoints2d"))
    # Every trial's size against the candidate cap and the memory at hand, before any work.
    for trial in chosen:
        assert trial.keypoints2d is not None                # chosen for having them
        with NpzReader(trial.keypoints2d, "keypoints file") as npz:
            shape, _ = npz.header("keypoints")
        if len(shape) == 4:             # other shapes are refused, with their message, when read
            _check_memory(int(shape[0]), int(shape[1]), params, trial.keypoints2d, thread_budget())
            _check_cutoff(int(shape[0]), session.fps, params, f"trial {trial.name} ({trial.keypoints2d})")
    written = {}
    for trial in chosen:
        assert trial.keypoints2d is not None
        kp = load_keypoints2d(trial.keypoints2d)
        cams = calibration.subset(kp.cameras, source=trial.keypoints2d)
        if kp.people is None:
            if params.person != "auto":
                raise InputError(f"{trial.keypoints2d}: --person {params.person} needs every person of each view, "
                                 "the key 'people' (keypoints import --people all), which the file lacks")
            written[trial.name] = _reconstruct_one(kp.keypoints, cams, trial, calibration, sync, session.fps, params,
                                                   progress, kp.fps, out_dir, [("poses3d.npz",)], {}, log, trial.name)
            continue
        from sportspose.pipeline.reconstruction.association import select_people
        found = select_people(kp.people, cams, fps=session.fps, person=params.person, min_track=params.min_track,
                              max_px=params.association_px, max_gap=params.max_gap_frames, trial=trial.name)
        if log is not None:
            log(f"{trial.name}: {len(found.keypoints)} people tracked for at least {params.min_track} frames "
                f"(frames inside the capture volume: {', '.join(map(str, found.in_volume))}); "
                f"person {found.chosen} is poses3d.npz")
        ks = range(len(found.keypoints)) if params.person == "all" else [found.chosen]
        for k in ks:
            extras = {"person": np.int64(k), "frames_tracked": found.frames_tracked[k]}
            parts: tuple[str, ...] = ("people", str(k), "poses3d.npz")
            if k == found.chosen:       # poses3d.npz as today, and with --person all its people/<k> too
                targets = [("poses3d.npz",)] + ([parts] if params.person == "all" else [])
                written[trial.name] = _reconstruct_one(found.keypoints[k], cams, trial, calibration, sync,
                                                       session.fps, params, progress, kp.fps, out_dir, targets,
                                                       extras, log, trial.name)
            else:
                _reconstruct_one(found.keypoints[k], cams, trial, calibration, sync, session.fps, params,
                                 progress, kp.fps, out_dir, [parts], extras, log, f"{trial.name} person {k}")
    return written


def _reconstruct_one(keypoints: NDArray[np.float64], cams: CameraGroup, trial: "Trial", calibration: CameraGroup,
                     sync: str, fps: float, params: ReconstructionParams, progress: bool, file_fps: float | None,
                     out_dir: Path, targets: list[tuple[str, ...]], more: dict[str, Any],
                     log: Callable[[str], object] | None, name: str) -> Path:
    """Reconstruct one person's keypoints of a trial; write ``out_dir/<trial>/<target>`` of each target.

    Returns the first path written.
    """
    assert trial.keypoints2d is not None
    keypoints, applied, estimated = _synced(keypoints, cams, trial, calibration, sync, fps=fps, params=params)
    rec = reconstruct_trial(keypoints, cams, fps=fps, params=params, progress=progress,
                            source=trial.keypoints2d, desc=name)
    findings = list(rec.log)
    if applied.describe():
        findings.insert(0, str(applied.describe()))
    findings[:0] = estimated
    if file_fps is not None and abs(file_fps - fps) > 1e-6:
        findings.insert(0, f"keypoints2d says fps {file_fps} but the session's {fps} Hz is used")
    extras = rec.npz_extras()
    extras["log"] = np.array(findings, dtype=str)
    extras["frame_offsets"] = applied.offsets
    extras["frame_offsets_source"] = np.array(applied.source)
    record = json.loads(str(extras["params"]))
    record["sync"] = sync
    record["frame_offsets"] = {n: float(k) for n, k in zip(applied.cameras, applied.offsets)}
    extras["params"] = np.array(json.dumps(record, sort_keys=True))
    extras.update(more)
    paths = [output_path(out_dir, trial.name, *parts) for parts in targets]
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_poses3d(path, rec.joints, fps=fps, within=out_dir, **extras)
    if log is not None:
        for line in findings:
            log(f"{name}: {line}")
    return paths[0]


def _synced(keypoints: NDArray[np.float64], cameras: CameraGroup, trial: "Trial", calibration: CameraGroup,
            sync: str, *, fps: float, params: ReconstructionParams,
            ) -> tuple[NDArray[np.float64], AppliedOffsets, list[str]]:
    """A trial's keypoints on the common clock by ``sync`` (:func:`reconstruct_session`), the record, findings."""
    names = cameras.names
    if sync == "off":
        return apply_offsets(keypoints, names, np.zeros(len(names)), "none") + ([],)
    offsets, origin = session_offsets(trial, calibration, names)
    if sync == "auto":
        from sportspose.pipeline.reconstruction.sync_estimate import estimate_trial_offsets
        if len(names) < 3:
            raise InputError(f"trial {trial.name}: --sync auto holds each camera out against the others and needs "
                             f"at least 3 cameras, but the trial has {len(names)} ({', '.join(names)})")
        check_offsets_fit(offsets, names, keypoints.shape[0], source=f"trial {trial.name}")
        start = offsets
        offsets, estimates = estimate_trial_offsets(keypoints, cameras, start, fps=fps, params=params)
        notes = [f"camera {n}: time offset estimated {k:+.2f} frames (started from {s0:+g}); remaining "
                 f"{e.offset:+.2f} +- {e.se:.2f}" if e.known else
                 f"camera {n}: time offset {k:+g} frames kept (the motion is too slow to estimate it)"
                 for n, k, s0, e in zip(names, offsets, start, estimates)]
        origin = "estimated" if not np.array_equal(offsets, start) else origin
        kp, applied = apply_offsets(keypoints, names, offsets, origin, source=f"trial {trial.name}")
        return kp, applied, notes
    kp, applied = apply_offsets(keypoints, names, offsets, origin, source=f"trial {trial.name}")
    return kp, applied, []
