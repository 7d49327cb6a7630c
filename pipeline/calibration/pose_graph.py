"""Board poses per view, relative camera poses, and the spanning tree that chains them into a first rig."""
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial.transform import Rotation

from sportspose.pipeline.camera.model import Camera
from sportspose.protocols.board import Board
from sportspose.protocols.errors import InputError


def board_poses_in_camera(points: NDArray[np.float64], board: Board, camera: Camera, *,
                          usable: NDArray[np.bool_] | None = None,
                          max_rms_px: float = 3.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Board -> camera pose in every frame by PnP (IPPE, refined by Levenberg-Marquardt).

    The corners are undistorted with the camera's own model first (any OpenCV
    pinhole model or fisheye), so PnP runs on normalised coordinates.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
    board : ArucoBoard, CharucoBoard or ChessBoard
    camera : Camera
        Its intrinsics (matrix, distortion, fisheye); its pose is not used.
    usable : ndarray of bool, shape (n_frames,), optional
        Views to solve (default: every view with ``board.min_view_points`` corners).
    max_rms_px : float
        Views whose pose reprojects worse than this are left NaN.

    Returns
    -------
    R : ndarray, shape (n_frames, 3, 3)
    t : ndarray, shape (n_frames, 3)
        NaN where the board was not seen or the pose fits worse than ``max_rms_px``.
    """
    n = points.shape[0]
    R = np.full((n, 3, 3), np.nan)
    t = np.full((n, 3), np.nan)
    seen = np.all(np.isfinite(points), axis=-1)
    if usable is None:
        usable = seen.sum(axis=1) >= max(board.min_view_points, 4)
    normalised = camera.undistort(points)                                    # (n_frames, n_points, 2)
    eye = np.eye(3)
    for f in np.flatnonzero(usable):  # one OpenCV call per view
        obj = board.points_3d[seen[f]]
        img = normalised[f][seen[f]]
        if not np.isfinite(img).all():
            continue
        ok, rvec, tvec = cv2.solvePnP(obj, img, eye, None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, eye, None, rvec, tvec)
        Rf = cv2.Rodrigues(rvec)[0]
        cam = obj @ Rf.T + tvec.ravel()
        if (cam[:, 2] <= 0).any():
            continue
        proj = camera.distort(cam[:, :2] / cam[:, 2:3])
        if np.sqrt(np.mean(np.sum((proj - points[f][seen[f]]) ** 2, axis=1))) <= max_rms_px:
            R[f] = Rf
            t[f] = tvec.ravel()
    return R, t


# ---------------------------------------------------------------------------
# 2. pose graph
def relative_poses(R: NDArray[np.float64], t: NDArray[np.float64], *, inlier_deg: float = 5.0,
                   ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Robust relative pose of every camera pair from their shared board views.

    Parameters
    ----------
    R : ndarray, shape (n_cams, n_frames, 3, 3)
    t : ndarray, shape (n_cams, n_frames, 3)
        Board -> camera poses, NaN where unseen.

    Returns
    -------
    counts : ndarray of int, shape (n_cams, n_cams)
        Shared views per pair (inliers of the average).
    R_rel : ndarray, shape (n_cams, n_cams, 3, 3)
    t_rel : ndarray, shape (n_cams, n_cams, 3)
        Maps camera b's coordinates to camera a's: x_a = R_rel[a, b] x_b + t_rel[a, b].
    """
    n_cams = R.shape[0]
    have = np.all(np.isfinite(t), axis=-1)
    counts = np.zeros((n_cams, n_cams), int)
    R_rel = np.tile(np.eye(3), (n_cams, n_cams, 1, 1))
    t_rel = np.zeros((n_cams, n_cams, 3))
    for a in range(n_cams):
        for b in range(a + 1, n_cams):
            both = np.flatnonzero(have[a] & have[b])
            if both.size == 0:
                continue
            Rab = R[a, both] @ np.swapaxes(R[b, both], -1, -2)          # P_a P_b^-1, all shared views
            tab = t[a, both] - np.einsum("nij,nj->ni", Rab, t[b, both])
            rots = Rotation.from_matrix(Rab)
            # Medoid by geodesic angle (trace(A B^T) = 1 + 2 cos angle), then its inliers.
            cos = np.clip((np.einsum("aij,bij->ab", Rab, Rab) - 1.0) / 2.0, -1.0, 1.0)
            ang = np.arccos(cos)
            ang_med = ang[np.argmin(ang.sum(axis=1))]
            inl = np.rad2deg(ang_med) <= inlier_deg
            inl_t = inl & (np.linalg.norm(tab - np.median(tab[inl], axis=0), axis=1)
                           <= max(50.0, 3 * np.median(np.linalg.norm(tab[inl] - np.median(tab[inl], axis=0), axis=1))))
            if inl_t.sum() == 0:
                continue
            Rm = rots[inl_t].mean().as_matrix()
            tm = np.median(tab[inl_t], axis=0)
            counts[a, b] = counts[b, a] = int(inl_t.sum())
            R_rel[a, b], t_rel[a, b] = Rm, tm
            R_rel[b, a], t_rel[b, a] = Rm.T, -Rm.T @ tm
    return counts, R_rel, t_rel


def spanning_tree(counts: NDArray[np.int64], names: Sequence[str], *, root: int,
                  views: Sequence[int]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Maximum spanning tree of the shared-view graph, as BFS order from ``root``.

    Returns
    -------
    order : ndarray of int
        Cameras in breadth-first order from ``root``.
    parent : ndarray of int, shape (n_cams,)
        Parent of each camera in the tree (-9999 for the root).
    """
    n = counts.shape[0]
    lonely = [i for i in range(n) if counts[i].sum() == 0]
    if lonely:
        raise InputError("; ".join(f"camera {names[i]} never shares a board view with another camera "
                                   f"(it had {views[i]} board views)" for i in lonely)
                         + ": record frames where it sees the board together with a calibrated neighbour")
    n_comp, labels = connected_components(counts > 0, directed=False)
    if n_comp > 1:
        groups = " and ".join("{" + ", ".join(names[int(i)] for i in np.flatnonzero(labels == g)) + "}"
                              for g in range(n_comp))
        raise InputError(f"cameras form {n_comp} groups that never share a board view: {groups}")
    cost = np.where(counts > 0, 1.0 / np.maximum(counts, 1), 0.0)  # most shared views = cheapest
    tree = minimum_spanning_tree(cost)
    order, parent = breadth_first_order(tree, root, directed=False)
    return order, parent
