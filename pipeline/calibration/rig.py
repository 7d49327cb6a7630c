"""Rig calibration from board views (paper Section 3): ArUco, ChArUco or chessboard.

1. Views: every frame with a usable view, or (default) those that cover each
   camera's image and board poses, up to ``max_views``
   (:func:`~sportspose.pipeline.calibration.views.select_views`).
2. Intrinsics per camera by Zhang's method (``cv2.calibrateCamera``, or
   ``cv2.fisheye.calibrate``), or fixed from an existing calibration; then the
   board's pose in every view by PnP on the undistorted corners.
3. Extrinsics: relative poses of camera pairs from frames where both see the
   board (robust average over those frames), chained along the maximum
   spanning tree of the "shared views" graph from the reference camera.
4. Bundle adjustment of every camera (pose, fx, fy, cx, cy, distortion) and
   every board pose together on the reprojection residuals of all corners,
   with their analytic Jacobian (:mod:`.bundle_adjust`, on the camera model of
   :mod:`sportspose.pipeline.camera.projection`). The default solver
   (``solver="schur"``) is Levenberg-Marquardt on the normal equations with
   the board poses eliminated by the Schur complement, the robust loss applied
   by iterative re-weighting; ``solver="scipy"`` runs
   ``scipy.optimize.least_squares`` (TRF, the same sparse Jacobian, LSMR
   steps) instead, slower, kept as a check. First with the intrinsics held,
   then, after dropping camera views that do not fit the rig
   (``reject_view_factor``: a board that moved between the cameras'
   exposures, a wrong detection), with everything free. A camera whose
   fitted lens then folds back inside its image (k3 extrapolated past the
   corners its views reached: no ray there) is adjusted again with k3 = 0
   when its corners fit as well without it.
5. World frame: the reference camera's frame (``world="camera"``), or the
   board lying on the floor in one frame (``world="floor"``): board x -> world
   X, board y -> world -Y, board z (into the board, i.e. into the floor) ->
   world -Z, so that world Z points up and the floor is z = 0.

Each stage is one function (``_select_views``, ``_intrinsics_and_board_poses``,
``_initial_rig``, ``_adjust_held`` / ``_frame_offsets`` / ``_adjust``,
``_world_frame``), and the corners every adjustment fits are one
:class:`Observations` (``.where(mask)`` keeps some). Under ``sync="auto"`` a
camera found out of step after the held adjustment is shifted and the stages
run again (:func:`_calibrate`).

One camera is calibrated too (intrinsics only; the world is its frame), so a
chessboard recording per camera can give the intrinsics that ``--intrinsics``
then fixes in a rig calibration.

Bad input (a camera that never shares a board view, too few views for
intrinsics, a half-turn symmetric chessboard for a rig) raises
:class:`InputError`; an optimiser that does not converge is a result with
``success=False`` and its reason.
"""
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.calibration.bundle_adjust import (
    N_CAM_PARAMS,
    N_DIST_PARAMS,
    AdjustmentInfo,
    bundle_adjust,
    reprojection_residuals,
)
from sportspose.pipeline.calibration.intrinsics import Intrinsics, calibrate_intrinsics
from sportspose.pipeline.calibration.params import DISTORTION_MODELS, CalibrationParams
from sportspose.pipeline.calibration.pose_graph import board_poses_in_camera, relative_poses, spanning_tree
from sportspose.pipeline.calibration.sync import FrameOffset, estimate_frame_offsets
from sportspose.pipeline.calibration.views import (
    FOLD_MIN_FRACTION,
    Coverage,
    LensFold,
    ViewSelection,
    fold_warning,
    image_coverage,
    k3_warning,
    lens_fold,
    select_views,
)
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import MAX_ABS_DISTORTION, Camera
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.protocols.board import Board
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

if TYPE_CHECKING:  # board detection is imported where it runs (calibrate_files)
    from sportspose.pipeline.calibration.board_detection import BoardObservations

_FLOOR = np.diag([1.0, -1.0, -1.0])  # board axes (x right, y down, z into board) -> world (Z up)


@dataclass(frozen=True)
class CameraStats:
    """Reprojection error of one camera after bundle adjustment, px, and what it rests on.

    ``n_views`` are the views used in the final adjustment, ``n_rejected``
    those dropped as not fitting the rig, ``intrinsics`` says where K and the
    distortion came from ("views": Zhang on the views then adjusted; "zhang":
    Zhang's kept; "file: <path>": fixed from an existing calibration).
    """

    name: str
    n_views: int
    n_points: int
    mean_px: float
    median_px: float
    rms_px: float
    p95_px: float
    n_rejected: int = 0
    intrinsics: str = "views"


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibrated rig with its residuals.

    Attributes
    ----------
    cameras : CameraGroup
        Translations in mm; metadata holds the mean error and the world frame.
    board_rotations, board_translations : ndarray, shape (n_frames, 3)
        Board -> world pose per frame (Rodrigues vector, mm); NaN for frames not used.
    stats : tuple of CameraStats
        One per camera, in camera order.
    residuals : ndarray, shape (n_obs, 2)
        Reprojection residual of every observed corner, px.
    obs_camera, obs_frame, obs_point : ndarray of int, shape (n_obs,)
        Camera, frame and board corner of each residual.
    observed : ndarray, shape (n_obs, 2)
        The detected corner of each residual, px.
    initial_error_px : float
        Mean reprojection error before bundle adjustment.
    spanning_tree : tuple of (str, str, int)
        (parent, child, shared views) edges used to chain the extrinsics.
    success : bool
    message : str
    selection : ViewSelection or None
        The frames chosen for calibration.
    zhang : tuple of (Intrinsics or None)
        Zhang's intrinsics per camera (None for intrinsics from a file).
    coverage : tuple of Coverage
        Image coverage of each camera's used corners.
    frame_offsets : tuple of int
        Per camera, the frames it was shifted by (``sync="auto"``): its row
        ``f + offset`` was used as frame ``f``.
    sync : tuple of FrameOffset
        The last frame-offset check (empty with ``sync="none"`` or one camera).
    mirrored_views : tuple of int
        Per camera, the kept views in which the board was found mirrored.
    folds : tuple of LensFold
        Per camera, where its lens model cannot be undistorted.
    warnings : tuple of str
    """

    cameras: CameraGroup
    board_rotations: NDArray[np.float64]
    board_translations: NDArray[np.float64]
    stats: tuple[CameraStats, ...]
    residuals: NDArray[np.float64]
    obs_camera: NDArray[np.intp]
    obs_frame: NDArray[np.intp]
    obs_point: NDArray[np.intp]
    initial_error_px: float
    spanning_tree: tuple[tuple[str, str, int], ...]
    success: bool
    message: str
    observed: NDArray[np.float64] | None = None
    selection: ViewSelection | None = None
    zhang: tuple[Intrinsics | None, ...] = ()
    coverage: tuple[Coverage, ...] = ()
    frame_offsets: tuple[int, ...] = ()
    sync: tuple[FrameOffset, ...] = ()
    mirrored_views: tuple[int, ...] = ()
    folds: tuple[LensFold, ...] = ()
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def mean_error_px(self) -> float:
        """Mean reprojection error over all corners, px."""
        return float(np.linalg.norm(self.residuals, axis=1).mean())


# ---------------------------------------------------------------------------
# whole pipeline
def calibrate_rig(observations: "BoardObservations", board: Board, *,
                  params: CalibrationParams | None = None, intrinsics: CameraGroup | None = None,
                  intrinsics_source: str | None = None) -> "CalibrationResult":
    """Calibrate a rig from board detections (paper Section 3).

    Parameters
    ----------
    observations : BoardObservations
        Corners per camera and frame, frames simultaneous by index.
    board : ArucoBoard, CharucoBoard or ChessBoard
    params : CalibrationParams, optional
    intrinsics : CameraGroup, optional
        K, distortion and fisheye flag per camera, matched by name (every
        camera must be there, at the same image size); they stay fixed.
    intrinsics_source : str, optional
        Where ``intrinsics`` came from, for the report.

    Returns
    -------
    CalibrationResult
    """
    from threadpoolctl import threadpool_limits

    params = CalibrationParams() if params is None else params
    # The products here are many small ones; BLAS threads only contend (19 s instead of 5 s for the
    # real 4-camera footage on 2 busy cores).
    with threadpool_limits(limits=1, user_api="blas"):
        return _calibrate(observations, board, params, intrinsics, intrinsics_source)


# A bundle adjustment's outcome: camera parameters, board poses, how it ended.
_Fit = tuple[NDArray[np.float64], NDArray[np.float64], AdjustmentInfo]


@dataclass(frozen=True, eq=False)
class Observations:
    """The board corners a bundle adjustment fits: one row per corner detected in a kept view.

    Attributes
    ----------
    points : ndarray, shape (n_obs, 2)
        The detected corner, px.
    frames : ndarray of int, shape (n_obs,)
        Its view: the row of the board poses being adjusted (not the video frame).
    cameras : ndarray of int, shape (n_obs,)
        The camera that saw it.
    corners : ndarray of int, shape (n_obs,)
        Which corner of the board (row of ``board.points_3d``).
    weights : ndarray, shape (n_obs,), or None
        Relative weight of each corner in the fit (inverse variance; None: all alike).
    """

    points: NDArray[np.float64]
    frames: NDArray[np.intp]
    cameras: NDArray[np.intp]
    corners: NDArray[np.intp]
    weights: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.cameras.size)

    def where(self, mask: NDArray[np.bool_]) -> "Observations":
        """The observations where ``mask`` (n_obs,) is True, in their order."""
        return Observations(self.points[mask], self.frames[mask], self.cameras[mask], self.corners[mask],
                            None if self.weights is None else self.weights[mask])

    def adjust(self, cam_params: NDArray[np.float64], board_params: NDArray[np.float64],
               board_points: NDArray[np.float64], **options: Any,
               ) -> _Fit:
        """:func:`~.bundle_adjust.bundle_adjust` of these observations (``options`` are its keywords)."""
        return bundle_adjust(cam_params, board_params, board_points, self.cameras, self.frames, self.corners,
                             self.points, weights=self.weights, **options)

    def residuals(self, cam_params: NDArray[np.float64], board_params: NDArray[np.float64],
                  board_points: NDArray[np.float64], fisheye: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Projected minus observed, px, (n_obs, 2) (:func:`~.bundle_adjust.reprojection_residuals`)."""
        return reprojection_residuals(cam_params, board_params, board_points, self.cameras, self.frames,
                                      self.corners, self.points, fisheye)


@dataclass(frozen=True, eq=False)
class _Setup:
    """What the stages of one calibration share: the checked inputs and settings."""

    pts: NDArray[np.float64]                  # (n_cams, n_frames, n_points, 2) px
    names: list[str]
    sizes: Sequence[tuple[float, float]]
    board: Board
    params: CalibrationParams
    ref: int                                  # reference camera (the gauge)
    floor_frame: int
    fixed: list[Camera | None]                # per camera, the intrinsics given, or None
    intrinsics_source: str | None
    mirrored: NDArray[np.bool_] | None        # (n_cams, n_frames): the board found mirrored

    @property
    def n_cams(self) -> int:
        return self.pts.shape[0]


@dataclass(frozen=True, eq=False)
class _Views:
    """Stage 1: the frames calibrated from and their corners."""

    selection: ViewSelection
    frames: NDArray[np.int64]                 # (n_kept,) video frames
    usable: NDArray[np.bool_]                 # (n_cams, n_kept)
    P: NDArray[np.float64]                    # (n_cams, n_kept, n_points, 2), NaN where not usable


@dataclass(frozen=True, eq=False)
class _Lenses:
    """Stage 2: each camera's intrinsics, and the board's pose in each of its views."""

    cameras: list[Camera]                     # K and distortion; posed at the origin
    zhang: list[Intrinsics | None]
    R: NDArray[np.float64]                    # (n_cams, n_kept, 3, 3) board -> camera, NaN where none
    t: NDArray[np.float64]                    # (n_cams, n_kept, 3) mm


@dataclass(frozen=True, eq=False)
class _Start:
    """Stage 3: the rig's initial values for the bundle adjustment, and what it fits."""

    cam0: NDArray[np.float64]                 # (n_cams, N_CAM_PARAMS)
    board0: NDArray[np.float64]               # (n_used, 6) board -> world
    used: NDArray[np.intp]                    # (n_used,) kept views (rows of _Views.frames) with a pose
    obs: Observations
    tree: tuple[tuple[str, str, int], ...]
    fisheye: NDArray[np.bool_]
    keep_intrinsics: NDArray[np.bool_]
    n_dist: NDArray[np.int64]                 # coefficients written per camera
    initial_px: float


@dataclass(frozen=True, eq=False)
class _Adjusted:
    """Stage 4: the adjusted rig and board poses, and the observations they rest on."""

    cams: NDArray[np.float64]
    boards: NDArray[np.float64]
    opt: AdjustmentInfo
    obs: Observations
    used: NDArray[np.intp]
    refined: NDArray[np.int64]                # coefficients refined per camera
    keep_intrinsics: NDArray[np.bool_]
    rejected: NDArray[np.int64]               # views dropped per camera as not fitting the rig
    warnings: tuple[str, ...]


def _calibrate(observations: "BoardObservations", board: Board,
               params: CalibrationParams, intrinsics: CameraGroup | None,
               intrinsics_source: str | None) -> CalibrationResult:
    """:func:`calibrate_rig`: the stages of one calibration; under ``sync="auto"``, a camera found out of
    step by the held adjustment is shifted and the calibration starts again (at most once per camera,
    then the offsets are only checked)."""
    n_cams = len(observations.names)
    offsets = np.zeros(n_cams, int)
    for attempt in range(n_cams + 1):
        mode = params if attempt < n_cams else replace(params, sync="check")
        setup = _setup(_shifted(observations, offsets), board, mode, intrinsics, intrinsics_source)
        views = _select_views(setup)
        lenses = _intrinsics_and_board_poses(setup, views)
        start = _initial_rig(setup, views, lenses)
        held = _adjust_held(setup, start)
        sync = _frame_offsets(setup, views, lenses, held)
        shift = _shift_to_try(sync) if mode.sync == "auto" else None
        if shift is None:
            adjusted = _adjust(setup, start, held, sync)
            return _result(setup, views, lenses, start, adjusted, sync, offsets)
        offsets[shift[0]] += shift[1]
    raise AssertionError("unreachable: sync='check' never asks for a shift")


def _setup(observations: "BoardObservations", board: Board, params: CalibrationParams,
           intrinsics: CameraGroup | None, intrinsics_source: str | None) -> _Setup:
    """The inputs checked (shapes, board, reference camera, floor frame, intrinsics given)."""
    pts = np.asarray(observations.points, float)
    names = list(observations.names)
    if pts.ndim != 4 or pts.shape[2:] != (board.n_points, 2):
        raise InputError(f"observations have shape {pts.shape} but the board has {board.n_points} corners: "
                         f"expected (n_cams, n_frames, {board.n_points}, 2)")
    n_cams, n_frames = pts.shape[:2]
    if n_cams < 1:
        raise InputError("calibration needs at least 1 camera")
    if n_cams > 1 and board.half_turn_symmetric:
        raise InputError(f"{board.describe()} looks the same turned by 180 deg, so cameras cannot agree which corner is "
                         "which: use it for one camera at a time (intrinsics), or a chessboard with one odd and one "
                         "even count of inner corners (9 x 6), or a ChArUco board, for the rig")
    ref = 0 if params.reference_camera is None else _camera_index(names, params.reference_camera)
    floor_frame = cast(int, params.floor_frame)  # read only for world="floor", which CalibrationParams gives one
    if params.world == "floor" and not 0 <= int(floor_frame) < n_frames:
        raise InputError(f"floor_frame is {floor_frame} but there are {n_frames} frames")
    fixed = _fixed_intrinsics(intrinsics, names, observations.sizes, intrinsics_source)
    mirrored = None if observations.mirrored is None else np.asarray(observations.mirrored)
    return _Setup(pts, names, observations.sizes, board, params, ref, floor_frame, fixed, intrinsics_source, mirrored)


def _select_views(s: _Setup) -> _Views:
    """Stage 1: the views (:func:`~.views.select_views`), with the floor frame for ``world="floor"``."""
    params = s.params
    selection = select_views(s.pts, s.sizes, s.board, method=params.views, max_views=params.max_views,
                             min_points=params.min_corners)
    frames = selection.frames
    if params.world == "floor" and s.floor_frame not in set(frames.tolist()):
        frames = np.sort(np.append(frames, s.floor_frame))
    usable = selection.usable[:, frames]
    P = np.where(usable[:, :, None, None], s.pts[:, frames], np.nan)        # (n_cams, n_kept, n_points, 2)
    return _Views(selection, frames, usable, P)


def _intrinsics_and_board_poses(s: _Setup, v: _Views) -> _Lenses:
    """Stage 2: each camera's intrinsics (Zhang, or as given), then the board's pose in its views (PnP)."""
    params = s.params
    cams_k: list[Camera] = []
    zhang: list[Intrinsics | None] = []
    for c in range(s.n_cams):
        given = s.fixed[c]
        if given is not None:
            cams_k.append(given)
            zhang.append(None)
            continue
        intr = calibrate_intrinsics(v.P[c], s.board, s.sizes[c], name=s.names[c], model=params.distortion_model,
                                    min_views=params.min_views, min_points=params.min_corners)
        # Views Zhang's fit found wrong are left out of the later stages too (in place, in stage 1's
        # arrays, which are this calibration's own copies); rows are named as the observations'.
        drop = [f for f, _ in intr.rejected]
        v.usable[c, drop] = False
        v.P[c, drop] = np.nan
        intr = replace(intr, views=v.frames[intr.views],
                       rejected=tuple((int(v.frames[f]), e) for f, e in intr.rejected))
        zhang.append(intr)
        cams_k.append(Camera(name=s.names[c], size=s.sizes[c], matrix=intr.matrix,
                             distortion=intr.distortion[:4] if intr.fisheye else intr.distortion,
                             rotation=np.zeros(3), translation=np.zeros(3), fisheye=intr.fisheye))
    R = np.full((s.n_cams, v.frames.size, 3, 3), np.nan)
    t = np.full((s.n_cams, v.frames.size, 3), np.nan)
    for c in range(s.n_cams):
        R[c], t[c] = board_poses_in_camera(v.P[c], s.board, cams_k[c], usable=v.usable[c])
    return _Lenses(cams_k, zhang, R, t)


def _initial_rig(s: _Setup, v: _Views, lenses: _Lenses) -> _Start:
    """Stage 3: extrinsics chained along the best-connected spanning tree of shared views, the board's
    pose per view from the camera that sees most of it, and the observations to adjust."""
    names, n_cams, params = s.names, s.n_cams, s.params
    R, t, cams_k = lenses.R, lenses.t, lenses.cameras
    views = np.isfinite(t).all(axis=-1).sum(axis=1)
    E_R = np.tile(np.eye(3), (n_cams, 1, 1))  # world (= reference camera) -> camera
    E_t = np.zeros((n_cams, 3))
    tree: tuple[tuple[str, str, int], ...] = ()
    if n_cams > 1:
        counts, R_rel, t_rel = relative_poses(R, t)
        order, parent = spanning_tree(counts, names, root=s.ref, views=views)
        for c in order[1:]:
            p = parent[c]
            E_R[c] = R_rel[c, p] @ E_R[p]
            E_t[c] = R_rel[c, p] @ E_t[p] + t_rel[c, p]
        tree = tuple((names[parent[c]], names[c], int(counts[c, parent[c]])) for c in order[1:])

    # Board -> world per frame, from the camera that sees most corners in it.
    have = np.asarray(np.isfinite(t).all(axis=-1))                          # (n_cams, n_kept)
    n_seen = np.where(have, np.isfinite(v.P).all(axis=-1).sum(axis=-1), -1)
    used = np.flatnonzero(have.any(axis=0))
    best = n_seen[:, used].argmax(axis=0)
    Rw = np.swapaxes(E_R[best], -1, -2) @ R[best, used]
    tw = np.einsum("nji,nj->ni", E_R[best], t[best, used] - E_t[best])
    if params.world == "floor" and s.floor_frame not in set(v.frames[used].tolist()):
        raise InputError(f"floor_frame {s.floor_frame}: no camera sees the board well enough in that frame")

    # Observations of used views by cameras with a pose there.
    ok = np.isfinite(v.P).all(axis=-1) & have[..., None]
    cam_i, frame_i, point_i = np.nonzero(ok[:, used])
    obs = Observations(points=v.P[:, used][cam_i, frame_i, point_i], frames=frame_i, cameras=cam_i, corners=point_i)

    cam0 = np.zeros((n_cams, N_CAM_PARAMS))
    cam0[:, :3] = matrix_to_rodrigues(E_R)
    cam0[:, 3:6] = E_t
    cam0[:, 6:10] = [[k.matrix[0, 0], k.matrix[1, 1], k.matrix[0, 2], k.matrix[1, 2]] for k in cams_k]
    for c, k in enumerate(cams_k):
        cam0[c, 10:10 + k.distortion.size] = k.distortion
    fisheye = np.array([k.fisheye for k in cams_k])
    keep_intrinsics = np.array([f is not None for f in s.fixed])
    # Coefficients refined and written per camera: the model's, or as many as the file gave.
    n_dist = np.array([k.distortion.size if f is not None else DISTORTION_MODELS[z.model if z else params.distortion_model]
                       for k, f, z in zip(cams_k, s.fixed, lenses.zhang)])
    board0 = np.concatenate([matrix_to_rodrigues(Rw), tw], axis=1)
    res0 = obs.residuals(cam0, board0, s.board.points_3d, fisheye)
    return _Start(cam0, board0, used, obs, tree, fisheye, keep_intrinsics, n_dist,
                  float(np.linalg.norm(res0, axis=1).mean()))


def _adjust_options(s: _Setup, start: _Start) -> dict[str, Any]:
    """The keywords of every bundle adjustment of this calibration."""
    p = s.params
    return dict(fixed_camera=s.ref, fisheye=start.fisheye, loss=p.loss, f_scale_px=p.loss_scale_px, solver=p.solver,
                max_iterations=p.max_iterations)


def _first_refined(start: _Start) -> NDArray[np.int64]:
    # A rational lens keeps Zhang's denominator k4..k6: with them free the numerator and the
    # denominator scale together along a nearly flat direction and the coefficients wander off.
    return np.where(start.keep_intrinsics, 4, np.minimum(start.n_dist, 5))


def _adjust_held(s: _Setup, start: _Start) -> _Fit:
    """Stage 4a: the bundle adjustment with every camera's intrinsics held."""
    return start.obs.adjust(start.cam0, start.board0, s.board.points_3d, intrinsics="fixed",
                            n_dist=_first_refined(start), fixed_intrinsics=start.keep_intrinsics,
                            **_adjust_options(s, start))


def _frame_offsets(s: _Setup, v: _Views, lenses: _Lenses,
                   held: _Fit) -> tuple[FrameOffset, ...]:
    """Stage 4b: each camera's frame offset against the held rig (empty for ``sync="none"`` or one camera)."""
    if s.params.sync == "none" or s.n_cams < 2:
        return ()
    cams = held[0]
    return tuple(estimate_frame_offsets(s.pts, v.frames, s.board.points_3d, lenses.cameras, lenses.R, lenses.t,
                                        rodrigues_to_matrix(cams[:, :3]), cams[:, 3:6],
                                        max_offset=s.params.max_frame_offset))


def _shift_to_try(sync: tuple[FrameOffset, ...]) -> tuple[int, int] | None:
    """The (camera, offset) that ``sync="auto"`` shifts next: of the cameras out of step, the one whose
    error falls most at its offset; None when all are in step."""
    if not any(s.offset for s in sync):
        return None
    c = int(np.argmax([s.error_at_zero - s.error_at_offset if s.offset else -np.inf for s in sync]))
    return c, sync[c].offset


def _adjust(s: _Setup, start: _Start, held: _Fit,
            sync: tuple[FrameOffset, ...]) -> _Adjusted:
    """Stage 4: from the held adjustment, views that do not fit the rig dropped, everything free, lenses bent
    out of range or folding held, corners beyond ``outlier_px`` dropped."""
    params, names, n_cams, pts3 = s.params, s.names, s.n_cams, s.board.points_3d
    kw = _adjust_options(s, start)
    fisheye, keep_intrinsics, refined = start.fisheye, start.keep_intrinsics, _first_refined(start)
    cams, boards, opt = held
    obs, used = start.obs, start.used
    warnings = [f.describe() + ": frames are not simultaneous by index (pass --sync auto to shift it)"
                for f in sync if f.offset]
    rejected = np.zeros(n_cams, int)
    if params.reject_view_factor is not None:
        r = np.linalg.norm(obs.residuals(cams, boards, pts3, fisheye), axis=1)
        keep = _consistent_views(r, obs.cameras, obs.frames, n_cams, boards.shape[0], params.reject_view_factor)
        rejected = np.array([np.unique(obs.frames[(obs.cameras == c) & ~keep]).size for c in range(n_cams)])
        boards, obs, used = _drop_empty_views(boards, obs.where(keep), used)
    held_cams = cams.copy()
    if params.intrinsics == "refine" and not keep_intrinsics.all():
        cams, boards, opt = obs.adjust(cams, boards, pts3, intrinsics="refine", n_dist=refined,
                                       fixed_intrinsics=keep_intrinsics, **kw)
        # A lens bent out of any camera's range (views too few or too central, frames out of step)
        # is put back to Zhang's and held; the others are adjusted again around it.
        bent = ~np.isfinite(cams[:, 6:]).all(axis=1) | (np.abs(cams[:, 10:]).max(axis=1) > MAX_ABS_DISTORTION)
        if bent.any():
            for c in np.flatnonzero(bent).tolist():
                warnings.append(f"camera {names[c]}: the bundle adjustment bent its lens out of range (distortion "
                                f"up to {np.abs(cams[c, 10:]).max():.3g}); Zhang's intrinsics are kept for it. "
                                "Its views may be too few or too central, or its frames out of step (see --sync)")
            keep_intrinsics = keep_intrinsics | bent
            refined = np.where(keep_intrinsics, 4, refined)
            cams, boards, opt = obs.adjust(held_cams, boards, pts3, intrinsics="refine", n_dist=refined,
                                           fixed_intrinsics=keep_intrinsics, **kw)
        if params.distortion_model == "k1k2p1p2k3":
            cams, boards, opt, refined = _hold_folding_k3(
                cams, boards, opt, refined, keep_intrinsics, names, s.sizes, fisheye, warnings, pts3, obs, kw)
    if params.outlier_px is not None:
        r = np.linalg.norm(obs.residuals(cams, boards, pts3, fisheye), axis=1)
        boards, obs, used = _drop_empty_views(boards, obs.where(r <= params.outlier_px), used)
        cams, boards, opt = obs.adjust(cams, boards, pts3, intrinsics=params.intrinsics, n_dist=refined,
                                       fixed_intrinsics=keep_intrinsics, **kw)
    return _Adjusted(cams, boards, opt, obs, used, refined, keep_intrinsics, rejected, tuple(warnings))


def _world_frame(s: _Setup, v: _Views, a: _Adjusted) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                 NDArray[np.float64], NDArray[np.float64], str]:
    """Stage 5: cameras (world -> camera R, t) and board poses (board -> world R, t) in the world frame
    asked for, and its description."""
    Rc, tc = rodrigues_to_matrix(a.cams[:, :3]), a.cams[:, 3:6]
    Rb, tb = rodrigues_to_matrix(a.boards[:, :3]), a.boards[:, 3:]
    if s.params.world != "floor":
        return Rc, tc, Rb, tb, f"camera {s.names[s.ref]}"
    floor_frame = s.floor_frame
    if floor_frame not in set(v.frames[a.used].tolist()):
        raise InputError(f"floor_frame {floor_frame}: the board's views in that frame do not fit the rig and were "
                         "dropped; choose another floor frame")
    i = int(np.flatnonzero(v.frames[a.used] == floor_frame)[0])
    # New world: X_new = F Rb_i^T (X_old - tb_i). Then X_old = Rb_i F X_new + tb_i.
    A, o = Rb[i] @ _FLOOR, tb[i]
    tc = np.einsum("nij,j->ni", Rc, o) + tc
    Rc = Rc @ A
    tb = np.einsum("ij,nj->ni", A.T, tb - o)
    Rb = A.T @ Rb
    return Rc, tc, Rb, tb, f"floor, board in frame {int(floor_frame)}"


def _result(s: _Setup, v: _Views, lenses: _Lenses, start: _Start, a: _Adjusted, sync: tuple[FrameOffset, ...],
            offsets: NDArray[np.int64]) -> CalibrationResult:
    """The calibration as a result: the world frame (stage 5), the cameras, per-camera statistics,
    coverage and lens folds, and the warnings."""
    params, names, n_cams, fixed = s.params, s.names, s.n_cams, s.fixed
    resid = a.obs.residuals(a.cams, a.boards, s.board.points_3d, start.fisheye)
    Rc, tc, Rb, tb, where = _world_frame(s, v, a)
    size = s.sizes
    cameras = [_camera(names[c], size[c], a.cams[c], start.n_dist[c], bool(start.fisheye[c])).replace(
                   rotation=matrix_to_rodrigues(Rc[c]), translation=tc[c]) for c in range(n_cams)]
    norms = np.linalg.norm(resid, axis=1)
    # Zhang's notes (a lens model reduced for too few views) first, then the adjustment's.
    warnings = [note for z in lenses.zhang if z is not None for note in z.notes] + list(a.warnings)
    if s.board.half_turn_symmetric:   # one camera (a rig with it is refused in _setup)
        warnings.append(f"{s.board.describe()} looks the same turned by 180 deg (inner corners even x even or odd x "
                        "odd): fine for one camera's intrinsics, but no rig can agree which corner is which; an "
                        "asymmetric board (one odd and one even count, e.g. 9 x 6) or a ChArUco board avoids it")
    cam_i = a.obs.cameras
    # Cameras whose k3 was held at 0 because it folded the lens: fitted with k1 k2 p1 p2 alone.
    k3_held = (a.refined == 4) & ~a.keep_intrinsics & (params.distortion_model == "k1k2p1p2k3")
    stats, coverage = [], []
    for c in range(n_cams):
        m = cam_i == c
        e = norms[m]
        n_used = int(np.unique(a.obs.frames[m]).size)
        if fixed[c] is not None:
            source = f"file: {s.intrinsics_source or 'given'}"
        else:
            source = "views" if params.intrinsics == "refine" and not a.keep_intrinsics[c] else "zhang"
        stats.append(CameraStats(name=names[c], n_views=n_used, n_points=int(e.size),
                                 mean_px=float(e.mean()) if e.size else float("nan"),
                                 median_px=float(np.median(e)) if e.size else float("nan"),
                                 rms_px=float(np.sqrt(np.mean(e * e))) if e.size else float("nan"),
                                 p95_px=float(np.percentile(e, 95)) if e.size else float("nan"),
                                 n_rejected=int(a.rejected[c]), intrinsics=source))
        cov = image_coverage(a.obs.points[m], size[c], n_views=n_used)
        coverage.append(cov)
        if fixed[c] is None:
            line = k3_warning(names[c], cov, "k1k2p1p2" if k3_held[c] else params.distortion_model)
            if line:
                warnings.append(line)
        if e.size == 0:
            warnings.append(f"camera {names[c]}: no corner left after rejecting views that do not fit the rig")
    folds = tuple(lens_fold(cam) for cam in cameras)
    for c, fold in enumerate(folds):
        model = None if fixed[c] is not None else "k1k2p1p2" if k3_held[c] else params.distortion_model
        line = fold_warning(names[c], fold, model)
        if line:
            warnings.append(line)
    mirrored = (0,) * n_cams
    if s.mirrored is not None:
        mirrored = tuple(int(x) for x in (s.mirrored[:, v.frames] & v.usable).sum(axis=1))
    mean = float(norms.mean())
    meta: dict[str, Any] = {"adjusted": True, "error": mean, "world": where,
                             "source": f"sportspose calibrate ({s.board.type} board, "
                                       f"{'Zhang' if fixed.count(None) else 'fixed intrinsics'} + bundle adjustment)"}
    if any(offsets):
        # The offsets the views were matched with (FORMATS.md): readers of 2D apply them.
        meta["frame_offsets"] = {names[c]: int(o) for c, o in enumerate(offsets) if o}
    group = CameraGroup(tuple(cameras), meta)
    n_frames = s.pts.shape[1]
    board_R = np.full((n_frames, 3), np.nan)
    board_t = np.full((n_frames, 3), np.nan)
    board_R[v.frames[a.used]] = matrix_to_rodrigues(Rb)
    board_t[v.frames[a.used]] = tb
    return CalibrationResult(cameras=group, board_rotations=board_R, board_translations=board_t, stats=tuple(stats),
                             residuals=resid, obs_camera=cam_i, obs_frame=v.frames[a.used][a.obs.frames],
                             obs_point=a.obs.corners, observed=a.obs.points, initial_error_px=start.initial_px,
                             spanning_tree=start.tree, success=bool(a.opt.success), message=str(a.opt.message),
                             selection=v.selection, zhang=tuple(lenses.zhang), coverage=tuple(coverage),
                             frame_offsets=tuple(int(o) for o in offsets), sync=sync,
                             mirrored_views=mirrored, folds=folds, warnings=tuple(warnings))


def _shifted(observations: "BoardObservations", offsets: NDArray[np.int64]) -> "BoardObservations":
    """Observations with camera c's row f + offsets[c] as its row f (NaN past the end)."""
    if not np.any(offsets):
        return observations
    pts = np.full_like(observations.points, np.nan)
    mirrored = None if observations.mirrored is None else np.zeros_like(observations.mirrored)
    n = pts.shape[1]
    for c, o in enumerate(offsets):
        src = np.arange(n) + o
        ok = (src >= 0) & (src < n)
        pts[c, ok] = observations.points[c, src[ok]]
        if mirrored is not None and observations.mirrored is not None:
            mirrored[c, ok] = observations.mirrored[c, src[ok]]
    return replace(observations, points=pts, mirrored=mirrored)


def _camera(name: str, size: tuple[float, float], params: NDArray[np.float64], n_dist: int, fisheye: bool) -> Camera:
    """The Camera of one row of the bundle adjustment's camera parameters (its first ``n_dist`` coefficients)."""
    p = params
    return Camera(name=name, size=size, matrix=np.array([[p[6], 0.0, p[8]], [0.0, p[7], p[9]], [0.0, 0.0, 1.0]]),
                  distortion=p[10:10 + n_dist], rotation=p[:3], translation=p[3:6], fisheye=fisheye)


def _hold_folding_k3(cams: NDArray[np.float64], boards: NDArray[np.float64], opt: AdjustmentInfo,
                     refined: NDArray[np.int64], keep: NDArray[np.bool_], names: Sequence[str],
                     sizes: Sequence[tuple[float, float]], fisheye: NDArray[np.bool_], warnings: list[str],
                     board_points: NDArray[np.float64], obs: Observations, kw: dict[str, Any],
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], AdjustmentInfo, NDArray[np.int64]]:
    """Adjust again with k3 = 0 for the cameras whose fitted lens folds back inside the image.

    Views that stay near the image centre leave k3 (the r^6 term) to
    extrapolation, and it can turn the periphery back on itself: there the
    lens has no inverse, and a point detected there no ray. When the corners
    fit as well without it (RMS within 2 %), k3 is held at 0 for those
    cameras and the warning says so; otherwise the first result stands (and
    the fold is warned about later, as for any lens).

    ``board_points`` and ``obs`` are what is fitted, ``kw`` the other
    settings of :func:`bundle_adjust`; a line per camera held is appended to
    ``warnings``.

    Returns
    -------
    cams, boards, opt, refined
        As given, or from the adjustment with k3 held.
    """
    cam_i = obs.cameras
    was = {c: lens_fold(_camera(names[c], sizes[c], cams[c], 5, bool(fisheye[c]))).fraction
           for c in range(cams.shape[0]) if not keep[c] and refined[c] == 5 and np.any(cam_i == c)}
    folding = [c for c, share in was.items() if share > FOLD_MIN_FRACTION]
    if not folding:
        return cams, boards, opt, refined
    trial, n_dist = cams.copy(), refined.copy()
    trial[folding, 14], n_dist[folding] = 0.0, 4
    new_c, new_b, new_opt = obs.adjust(trial, boards, board_points, intrinsics="refine", n_dist=n_dist,
                                       fixed_intrinsics=keep, **kw)
    before = np.linalg.norm(obs.residuals(cams, boards, board_points, fisheye), axis=1)
    after = np.linalg.norm(obs.residuals(new_c, new_b, board_points, fisheye), axis=1)
    rms = [(float(np.sqrt(np.mean(before[cam_i == c] ** 2))), float(np.sqrt(np.mean(after[cam_i == c] ** 2))))
           for c in folding]
    if not new_opt.success or any(b > 1.02 * a for a, b in rms):
        return cams, boards, opt, refined
    for c, (a, b) in zip(folding, rms):
        now = lens_fold(_camera(names[c], sizes[c], new_c[c], 5, bool(fisheye[c]))).fraction
        warnings.append(f"camera {names[c]}: its fitted lens folded back on {was[c]:.1%} of the image (k3 {cams[c, 14]:.3g}, "
                        f"extrapolated past the corners the views reached); k3 is held at 0 for it, which fits the "
                        f"corners as well (RMS {a:.3f} -> {b:.3f} px) and folds on {now:.1%}")
    return new_c, new_b, new_opt, n_dist


def _drop_empty_views(boards: NDArray[np.float64], obs: Observations, used: NDArray[np.intp],
                      ) -> tuple[NDArray[np.float64], Observations, NDArray[np.intp]]:
    """Board poses (and their frames) left without an observation removed, the observations' views renumbered."""
    present = np.unique(obs.frames)
    if present.size == boards.shape[0]:
        return boards, obs, used
    renumber = np.full(boards.shape[0], -1)
    renumber[present] = np.arange(present.size)
    return boards[present], replace(obs, frames=renumber[obs.frames]), used[present]


def _consistent_views(err: NDArray[np.float64], obs_cam: NDArray[np.intp], obs_view: NDArray[np.intp], n_cams: int,
                      n_views: int, factor: float) -> NDArray[np.bool_]:
    """Observations to keep: those of (camera, view) pairs whose RMS error is <= max(factor x median, 1 px).

    Returns
    -------
    ndarray of bool, shape (n_obs,)
    """
    pair = obs_cam * n_views + obs_view
    sq = np.bincount(pair, weights=err * err, minlength=n_cams * n_views)
    n = np.bincount(pair, minlength=n_cams * n_views)
    have = n > 0
    rms = np.sqrt(sq[have] / n[have])
    limit = max(factor * float(np.median(rms)), 1.0)
    bad = np.zeros(n_cams * n_views, bool)
    bad[np.flatnonzero(have)[rms > limit]] = True
    return ~bad[pair]


def _fixed_intrinsics(group: CameraGroup | None, names: Sequence[str], sizes: Sequence[tuple[float, float]],
                      source: str | None) -> list[Camera | None]:
    """Per camera the Camera whose K and distortion are fixed, or None (estimated from the views)."""
    if group is None:
        return [None] * len(names)
    missing = [n for n in names if n not in group.names]
    if missing:
        raise InputError(f"{source or 'intrinsics'}: no camera {', '.join(missing)} (it has {', '.join(group.names)}); "
                         "cameras are matched by name")
    out: list[Camera | None] = []
    for n, s in zip(names, sizes):
        cam = group[n]
        if tuple(float(v) for v in cam.size) != tuple(float(v) for v in s):
            raise InputError(f"{source or 'intrinsics'}: camera {n} has size {cam.size[0]:g} x {cam.size[1]:g} px but "
                             f"its images are {s[0]:g} x {s[1]:g} px")
        if not cam.fisheye and cam.distortion.size > N_DIST_PARAMS:
            raise InputError(f"{source or 'intrinsics'}: camera {n} has {cam.distortion.size} distortion coefficients; "
                             f"at most {N_DIST_PARAMS} are supported")
        out.append(cam)
    return out


def calibrate_files(paths: Iterable[StrPath], board: Board, *,
                    params: CalibrationParams | None = None, intrinsics: StrPath | Iterable[StrPath] | None = None,
                    progress: bool = True) -> tuple["BoardObservations", CalibrationResult]:
    """Detect the board in each camera input and calibrate (the Python side of ``sportspose calibrate``).

    Parameters
    ----------
    paths : sequence of path
        One video file or image folder per camera (FORMATS.md, "Calibration inputs").
    board : ArucoBoard, CharucoBoard or ChessBoard
    params : CalibrationParams, optional
        ``every`` and ``corner_refinement`` govern the detection, the rest :func:`calibrate_rig`.
    intrinsics : path or sequence of path, optional
        Calibration files (any format ``load_calibration`` reads) whose K and
        distortion are fixed, cameras matched by name across them.

    Returns
    -------
    observations : BoardObservations
    result : CalibrationResult
    """
    from sportspose.pipeline.calibration.board_detection import detect_inputs

    params = CalibrationParams() if params is None else params
    fixed, source = (None, None) if intrinsics is None else load_intrinsics(intrinsics)
    obs = detect_inputs([Path(p) for p in paths], board, every=params.every, refine=params.corner_refinement,
                        progress=progress)
    return obs, calibrate_rig(obs, board, params=params, intrinsics=fixed, intrinsics_source=source)


def load_intrinsics(paths: StrPath | Iterable[StrPath]) -> tuple[CameraGroup, str]:
    """Cameras of one or more calibration files, by name (a name in two files is an InputError).

    Returns
    -------
    group : CameraGroup
    source : str
        The file names, for messages and the report.
    """
    from sportspose.pipeline.camera.importers import load_calibration

    paths = [Path(paths)] if isinstance(paths, (str, os.PathLike)) else [Path(p) for p in paths]
    cams: list[Camera] = []
    where: dict[str, StrPath] = {}
    for path in paths:
        for cam in load_calibration(path):
            if cam.name in where:
                raise InputError(f"camera {cam.name} is in both {where[cam.name]} and {path}")
            where[cam.name] = path
            cams.append(cam)
    return CameraGroup(tuple(cams), {}), ", ".join(str(p) for p in paths)


def _camera_index(names: Sequence[str], name: str) -> int:
    if name not in names:
        raise InputError(f"reference camera {name!r} is not among the inputs ({', '.join(names)})")
    return names.index(name)
