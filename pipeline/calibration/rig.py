"""Rig calibration from ArUco board views (paper Section 3).

1. Intrinsics per camera by Zhang's method (``cv2.calibrateCamera`` on the
   planar board), then the board's pose in every view by PnP.
2. Extrinsics: relative poses of camera pairs from frames where both see the
   board (robust average over those frames), chained along the maximum
   spanning tree of the "shared views" graph from the reference camera.
3. Bundle adjustment of every camera (pose, fx, fy, cx, cy, distortion) and
   every board pose together on the reprojection residuals of all corners,
   with their analytic Jacobian (:mod:`.bundle_adjust`, on the camera model of
   :mod:`sportspose.pipeline.camera.projection`). The default solver
   (``solver="schur"``) is Levenberg-Marquardt on the normal equations with
   the board poses eliminated by the Schur complement, the robust loss applied
   by iterative re-weighting; ``solver="scipy"`` runs
   ``scipy.optimize.least_squares`` (TRF, the same sparse Jacobian, LSMR
   steps) instead, slower, kept as a check.
4. World frame: the reference camera's frame (``world="camera"``), or the
   board lying on the floor in one frame (``world="floor"``): board x -> world
   X, board y -> world -Y, board z (into the board, i.e. into the floor) ->
   world -Z, so that world Z points up and the floor is z = 0.

Bad input (a camera that never shares a board view, too few views for
intrinsics) raises :class:`InputError`; an optimiser that does not converge is
a result with ``success=False`` and its reason.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sportspose.pipeline.calibration.bundle_adjust import (
    _N_CAM,
    INTRINSICS,
    LOSSES,
    bundle_adjust,
    reprojection_residuals,
)
from sportspose.pipeline.calibration.intrinsics import DISTORTION_MODELS, calibrate_intrinsics
from sportspose.pipeline.calibration.pose_graph import board_poses_in_camera, relative_poses, spanning_tree
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.protocols.errors import InputError, check_choice

WORLD_FRAMES = ("camera", "floor")




_FLOOR = np.diag([1.0, -1.0, -1.0])  # board axes (x right, y down, z into board) -> world (Z up)


@dataclass(frozen=True)
class CameraStats:
    """Reprojection error of one camera after bundle adjustment, px."""

    name: str
    n_views: int
    n_points: int
    mean_px: float
    median_px: float
    p95_px: float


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
    initial_error_px : float
        Mean reprojection error before bundle adjustment.
    spanning_tree : tuple of (str, str, int)
        (parent, child, shared views) edges used to chain the extrinsics.
    success : bool
    message : str
    """

    cameras: CameraGroup
    board_rotations: np.ndarray
    board_translations: np.ndarray
    stats: tuple
    residuals: np.ndarray
    obs_camera: np.ndarray
    obs_frame: np.ndarray
    obs_point: np.ndarray
    initial_error_px: float
    spanning_tree: tuple
    success: bool
    message: str

    @property
    def mean_error_px(self):
        """Mean reprojection error over all corners, px."""
        return float(np.linalg.norm(self.residuals, axis=1).mean())


# ---------------------------------------------------------------------------
# whole pipeline
def calibrate_rig(observations, board, *, world="camera", reference_camera=None, floor_frame=None,
                  intrinsics="refine", distortion_model="k1k2p1p2k3", loss="huber", f_scale_px=1.0,
                  solver="schur", min_views=6, min_markers=2, outlier_px=None, max_iterations=100):
    """Calibrate a rig from board detections (paper Section 3).

    Parameters
    ----------
    observations : BoardObservations
        Corners per camera and frame, frames simultaneous by index.
    board : Board
    world : {"camera", "floor"}
        "camera": world = ``reference_camera``'s frame (default the first).
        "floor": the board lies on the floor in ``floor_frame``; world Z up.
    reference_camera : str, optional
        Camera fixed in the bundle adjustment and world for ``world="camera"``.
    floor_frame : int, optional
        Row of ``observations`` (not the source frame number) where the board
        lies on the floor; required for ``world="floor"``.
    intrinsics : {"refine", "fixed"}
        Refine the intrinsics in the bundle adjustment or keep Zhang's.
    distortion_model : {"k1k2p1p2k3", "k1k2p1p2"}
    loss : {"huber", "soft_l1", "cauchy", "arctan", "linear"}
    f_scale_px : float
        Robust loss scale, px.
    min_views, min_markers : int
        Views with at least ``min_markers`` markers needed per camera for intrinsics.
    solver : {"schur", "scipy"}
        See :func:`bundle_adjust`.
    outlier_px : float, optional
        After a first adjustment, drop corners with residuals above this and
        adjust again; None keeps them all (the robust loss down-weights them).

    Returns
    -------
    CalibrationResult
    """
    check_choice("world", world, WORLD_FRAMES)
    check_choice("intrinsics", intrinsics, INTRINSICS)
    check_choice("loss", loss, LOSSES)
    n_dist = check_choice("distortion_model", distortion_model, DISTORTION_MODELS)
    pts = np.asarray(observations.points, float)
    names = list(observations.names)
    n_cams, n_frames = pts.shape[:2]
    if pts.ndim != 4 or pts.shape[2:] != (board.n_points, 2):
        raise InputError(f"observations have shape {pts.shape} but the board has {board.n_points} corners: "
                         f"expected (n_cams, n_frames, {board.n_points}, 2)")
    if n_cams < 2:
        raise InputError(f"calibration needs at least 2 cameras, got {n_cams}")
    ref = 0 if reference_camera is None else _camera_index(names, reference_camera)
    if world == "floor":
        if floor_frame is None:
            raise InputError("world='floor' needs floor_frame: the frame in which the board lies on the floor")
        if not 0 <= int(floor_frame) < n_frames:
            raise InputError(f"floor_frame is {floor_frame} but there are {n_frames} frames")

    # 1. intrinsics and per-view board poses
    Ks, Ds = [], []
    R = np.full((n_cams, n_frames, 3, 3), np.nan)
    t = np.full((n_cams, n_frames, 3), np.nan)
    for c in range(n_cams):
        K, D, _ = calibrate_intrinsics(pts[c], board, observations.sizes[c], name=names[c],
                                       distortion_model=distortion_model, min_views=min_views, min_markers=min_markers)
        Ks.append(K)
        Ds.append(D)
        R[c], t[c] = board_poses_in_camera(pts[c], board, K, D)
    views = np.isfinite(t).all(axis=-1).sum(axis=1)

    # 2. extrinsics along the best-connected spanning tree
    counts, R_rel, t_rel = relative_poses(R, t)
    order, parent = spanning_tree(counts, names, root=ref, views=views)
    E_R = np.tile(np.eye(3), (n_cams, 1, 1))  # world (= reference camera) -> camera
    E_t = np.zeros((n_cams, 3))
    for c in order[1:]:
        p = parent[c]
        E_R[c] = R_rel[c, p] @ E_R[p]
        E_t[c] = R_rel[c, p] @ E_t[p] + t_rel[c, p]
    tree = tuple((names[parent[c]], names[c], int(counts[c, parent[c]])) for c in order[1:])

    # Board -> world per frame, from the camera that sees most corners in it.
    have = np.isfinite(t).all(axis=-1)
    n_seen = np.where(have, np.isfinite(pts).all(axis=-1).sum(axis=-1), -1)
    used = np.flatnonzero(have.any(axis=0))
    best = n_seen[:, used].argmax(axis=0)
    Rw = np.swapaxes(E_R[best], -1, -2) @ R[best, used]
    tw = np.einsum("nji,nj->ni", E_R[best], t[best, used] - E_t[best])
    if world == "floor" and floor_frame not in set(used.tolist()):
        raise InputError(f"floor_frame {floor_frame}: no camera sees the board well enough in that frame")

    # Observations of used views by cameras with a pose there.
    ok = np.isfinite(pts).all(axis=-1) & have[..., None]
    cam_i, frame_i, point_i = np.nonzero(ok[:, used])
    view_of = np.arange(used.size)
    obs_view = view_of[frame_i]
    observed = pts[:, used][cam_i, frame_i, point_i]

    cam0 = np.zeros((n_cams, _N_CAM))
    cam0[:, :3] = matrix_to_rodrigues(E_R)
    cam0[:, 3:6] = E_t
    cam0[:, 6:10] = [[K[0, 0], K[1, 1], K[0, 2], K[1, 2]] for K in Ks]
    cam0[:, 10:15] = Ds
    board0 = np.concatenate([matrix_to_rodrigues(Rw), tw], axis=1)
    res0 = reprojection_residuals(cam0, board0, board.points_3d, cam_i, obs_view, point_i, observed)
    initial = float(np.linalg.norm(res0, axis=1).mean())

    # 3. bundle adjustment (optionally twice, without outliers)
    kw = dict(fixed_camera=ref, intrinsics=intrinsics, n_dist=n_dist, loss=loss, f_scale_px=f_scale_px,
              solver=solver, max_iterations=max_iterations)
    cams, boards, opt = bundle_adjust(cam0, board0, board.points_3d, cam_i, obs_view, point_i, observed, **kw)
    if outlier_px is not None:
        r = np.linalg.norm(reprojection_residuals(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed), axis=1)
        keep = r <= outlier_px
        cam_i, obs_view, point_i, observed, frame_i = cam_i[keep], obs_view[keep], point_i[keep], observed[keep], frame_i[keep]
        cams, boards, opt = bundle_adjust(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed, **kw)
    resid = reprojection_residuals(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed)

    # 4. world frame
    Rc, tc = rodrigues_to_matrix(cams[:, :3]), cams[:, 3:6]
    Rb, tb = rodrigues_to_matrix(boards[:, :3]), boards[:, 3:]
    if world == "floor":
        v = int(np.flatnonzero(used == floor_frame)[0])
        # New world: X_new = F Rb_v^T (X_old - tb_v). Then X_old = Rb_v F X_new + tb_v.
        A, a = Rb[v] @ _FLOOR, tb[v]
        tc = np.einsum("nij,j->ni", Rc, a) + tc
        Rc = Rc @ A
        tb = np.einsum("ij,nj->ni", A.T, tb - a)
        Rb = A.T @ Rb
        where = f"floor, board in frame {int(floor_frame)}"
    else:
        where = f"camera {names[ref]}"
    size = observations.sizes
    cameras = [Camera(name=names[c], size=size[c],
                      matrix=[[cams[c, 6], 0.0, cams[c, 8]], [0.0, cams[c, 7], cams[c, 9]], [0.0, 0.0, 1.0]],
                      distortion=cams[c, 10:10 + n_dist], rotation=matrix_to_rodrigues(Rc[c]), translation=tc[c])
               for c in range(n_cams)]
    norms = np.linalg.norm(resid, axis=1)
    stats = []
    for c in range(n_cams):
        e = norms[cam_i == c]
        stats.append(CameraStats(name=names[c], n_views=int(np.unique(obs_view[cam_i == c]).size), n_points=int(e.size),
                                 mean_px=float(e.mean()) if e.size else float("nan"),
                                 median_px=float(np.median(e)) if e.size else float("nan"),
                                 p95_px=float(np.percentile(e, 95)) if e.size else float("nan")))
    mean = float(norms.mean())
    group = CameraGroup(tuple(cameras), {"adjusted": True, "error": mean, "world": where,
                                         "source": "sportspose calibrate (ArUco board, Zhang + bundle adjustment)"})
    board_R = np.full((n_frames, 3), np.nan)
    board_t = np.full((n_frames, 3), np.nan)
    board_R[used] = matrix_to_rodrigues(Rb)
    board_t[used] = tb
    return CalibrationResult(cameras=group, board_rotations=board_R, board_translations=board_t, stats=tuple(stats),
                             residuals=resid, obs_camera=cam_i, obs_frame=used[obs_view], obs_point=point_i,
                             initial_error_px=initial, spanning_tree=tree, success=bool(opt.success),
                             message=str(opt.message))


def calibrate_files(paths, board, *, every=1, refine="edges", progress=True, **options):
    """Detect the board in each camera input and calibrate (the Python side of ``sportspose calibrate``).

    Parameters
    ----------
    paths : sequence of path
        One video file or image folder per camera (FORMATS.md, "Calibration inputs").
    board : Board
    every : int
        Use every k-th frame.
    **options
        Passed to :func:`calibrate_rig`.

    Returns
    -------
    observations : BoardObservations
    result : CalibrationResult
    """
    from sportspose.pipeline.calibration.board_detection import detect_inputs

    obs = detect_inputs([Path(p) for p in paths], board, every=every, refine=refine, progress=progress)
    return obs, calibrate_rig(obs, board, **options)


def _camera_index(names, name):
    if name not in names:
        raise InputError(f"reference camera {name!r} is not among the inputs ({', '.join(names)})")
    return names.index(name)
