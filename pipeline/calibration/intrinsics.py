"""Intrinsics of one camera from its board views: Zhang's method through OpenCV.

Models (``DISTORTION_MODELS``, the number of coefficients each refines):

- ``k1k2p1p2k3`` (default): ``cv2.calibrateCamera``, OpenCV's 5 coefficients.
- ``k1k2p1p2``: the same with k3 = 0.
- ``rational``: ``CALIB_RATIONAL_MODEL``, 8 coefficients (k1, k2, p1, p2, k3, k4, k5, k6).
- ``fisheye``: ``cv2.fisheye.calibrate``, the equidistant model's k1..k4.

Each pinhole fit starts with k1 alone and then frees the model's coefficients
(a board that covers part of the image cannot pin all of them from the start).
The result carries OpenCV's standard deviations of fx, fy, cx, cy.
"""
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.calibration.params import DISTORTION_MODELS, DistortionModel
from sportspose.protocols.board import Board
from sportspose.protocols.errors import InputError, check_choice

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """One camera's intrinsics from Zhang's method.

    Attributes
    ----------
    matrix : ndarray, shape (3, 3)
    distortion : ndarray, shape (n,)
        OpenCV order, n = 5 (``k1k2p1p2k3``, ``k1k2p1p2`` with k3 = 0), 8
        (``rational``) or 4 (``fisheye``: k1..k4).
    model : str
    rms_px : float
        OpenCV's RMS reprojection error over the views used.
    n_views : int
    std : ndarray, shape (4,)
        Standard deviations of fx, fy, cx, cy, px (OpenCV's estimate; NaN for fisheye).
    """

    matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]
    model: DistortionModel
    rms_px: float
    n_views: int
    std: NDArray[np.float64]

    @property
    def fisheye(self) -> bool:
        return self.model == "fisheye"


def usable_views(points: NDArray[np.float64], board: Board, *,
                 min_points: int | None = None) -> NDArray[np.bool_]:
    """Views with enough corners, not all on one line, for PnP and Zhang.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
    board : ArucoBoard, CharucoBoard or ChessBoard
    min_points : int, optional
        Default ``board.min_view_points``.

    Returns
    -------
    ndarray of bool, shape (n_frames,)
    """
    need = board.min_view_points if min_points is None else int(min_points)
    seen = np.all(np.isfinite(points), axis=-1)                                  # (n_frames, n_points)
    enough = seen.sum(axis=1) >= max(need, 4)
    # Spread of the seen board points: the smaller eigenvalue of their plane coordinates' scatter.
    w = seen[..., None].astype(float)
    xy = board.points_3d[None, :, :2] * w
    mean = xy.sum(axis=1, keepdims=True) / np.maximum(w.sum(axis=1, keepdims=True), 1.0)
    centred = (board.points_3d[None, :, :2] - mean) * w
    cov = np.einsum("fpi,fpj->fij", centred, centred)
    eig = np.linalg.eigvalsh(cov)                                            # ascending
    flat = eig[:, 0] <= 1e-3 * np.maximum(eig[:, 1], 1e-12)
    return enough & ~flat


def calibrate_intrinsics(points: NDArray[np.float64], board: Board,
                         size: tuple[float, float], *, name: str = "camera",
                         model: DistortionModel = "k1k2p1p2k3", min_views: int = 6,
                         min_points: int | None = None) -> Intrinsics:
    """Zhang's method for one camera from its board views.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
        Detected corners, NaN where not seen; views with too few corners are left out.
    board : ArucoBoard, CharucoBoard or ChessBoard
    size : (width, height)
    model : {"k1k2p1p2k3", "k1k2p1p2", "rational", "fisheye"}
    min_views : int
        Usable views needed.
    min_points : int, optional
        Corners a view needs (default ``board.min_view_points``).

    Returns
    -------
    Intrinsics
    """
    check_choice("distortion_model", model, DISTORTION_MODELS)
    ok = usable_views(points, board, min_points=min_points)
    frames = np.flatnonzero(ok)
    if frames.size < min_views:
        any_seen = int(np.any(np.all(np.isfinite(points), axis=-1), axis=1).sum())
        raise InputError(f"camera {name}: too few detections for intrinsics: the board was seen with >= "
                         f"{board.min_view_points if min_points is None else min_points} corners in {frames.size} "
                         f"frames but at least {min_views} are needed ({any_seen} frames show any corner)")
    seen = np.all(np.isfinite(points), axis=-1)
    obj = [board.points_3d[seen[f]].astype(np.float64) for f in frames]
    img = [points[f][seen[f]].astype(np.float64) for f in frames]
    w, h = (int(v) for v in size)
    try:
        # Zhang's closed form with k1 only first.
        first = cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
        rms, K, D, _, _ = cv2.calibrateCamera([o.astype(np.float32) for o in obj], [i.astype(np.float32) for i in img],
                                              (w, h), None, None, flags=first, criteria=_CRITERIA)
        if model == "fisheye":
            return _fisheye(obj, img, (w, h), K, name, frames.size)
        flags = cv2.CALIB_USE_INTRINSIC_GUESS
        if model == "k1k2p1p2":
            flags |= cv2.CALIB_FIX_K3
        elif model == "rational":
            flags |= cv2.CALIB_RATIONAL_MODEL
        D0 = np.zeros(8 if model == "rational" else 5)
        D0[0] = np.ravel(D)[0]
        obj32, img32 = [o.astype(np.float32) for o in obj], [i.astype(np.float32) for i in img]
        if model == "rational":
            # The standard five first, then the rational eight. Either way a board that covers a
            # third of the image lets the numerator and denominator grow together (k1 ~ k4 ~ 18 on
            # a synthetic lens of k1 = 0.25; the k3 warning says so), but from here the bundle
            # adjustment then converges where from k1 alone it crawled to its iteration cap.
            _, K, D5, _, _ = cv2.calibrateCamera(obj32, img32, (w, h), K, D0[:5].copy(),
                                                 flags=cv2.CALIB_USE_INTRINSIC_GUESS, criteria=_CRITERIA)
            D0[:5] = np.ravel(D5)[:5]
        out = cv2.calibrateCameraExtended(obj32, img32, (w, h), K, D0, flags=flags, criteria=_CRITERIA)
    except cv2.error as exc:
        raise InputError(f"camera {name}: intrinsics failed on {frames.size} views ({exc.err})") from None
    rms, K, D, std = out[0], out[1], np.ravel(out[2]), np.ravel(out[5])
    dist = np.zeros(8 if model == "rational" else 5)
    dist[:min(dist.size, D.size)] = D[:dist.size]
    if not (np.isfinite(K).all() and np.isfinite(dist).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"camera {name}: intrinsics failed on {frames.size} views (non-finite or negative focal length)")
    return Intrinsics(matrix=np.asarray(K, dtype=np.float64), distortion=dist, model=model, rms_px=float(rms),
                      n_views=int(frames.size), std=std[:4].astype(float))


def _fisheye(obj: Sequence[NDArray[np.float64]], img: Sequence[NDArray[np.float64]], size: tuple[int, int],
             K0: NDArray[np.float64], name: str, n_views: int) -> Intrinsics:
    """``cv2.fisheye.calibrate`` from a pinhole start; views that make it ill-conditioned are dropped."""
    objs = [o.reshape(-1, 1, 3) for o in obj]
    imgs = [i.reshape(-1, 1, 2) for i in img]
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    keep = list(range(len(objs)))
    for _ in range(len(objs)):
        try:
            rms, K, D, _, _ = cv2.fisheye.calibrate([objs[i] for i in keep], [imgs[i] for i in keep], size,
                                                    K0.copy(), np.zeros(4), flags=flags | cv2.fisheye.CALIB_CHECK_COND,
                                                    criteria=_CRITERIA)
            break
        except cv2.error as exc:
            # OpenCV names the ill-conditioned view ("CALIB_CHECK_COND - Ill-conditioned matrix for input array N").
            bad = [int(t) for t in str(exc.err).split() if t.isdigit()]
            if not bad or bad[-1] >= len(keep) or len(keep) <= 3:
                raise InputError(f"camera {name}: fisheye intrinsics failed on {len(keep)} views ({exc.err})") from None
            keep.pop(bad[-1])
    return Intrinsics(matrix=np.asarray(K, dtype=np.float64), distortion=np.ravel(D)[:4].astype(float),
                      model="fisheye", rms_px=float(rms), n_views=len(keep), std=np.full(4, np.nan))
