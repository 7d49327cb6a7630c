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
from dataclasses import dataclass, field, replace
from math import ceil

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
    views : ndarray of int, shape (n_views,)
        Rows of the given points used.
    view_rms_px : ndarray, shape (n_views,)
        RMS reprojection error of each used view, px.
    rejected : tuple of (int, float)
        Rows dropped as not fitting the others (:func:`reject_views`), with
        their RMS error after the first solve, px.
    notes : tuple of str
        What the fit chose and why (a model reduced for too few views).
    """

    matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]
    model: DistortionModel
    rms_px: float
    n_views: int
    std: NDArray[np.float64]
    views: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    view_rms_px: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    rejected: tuple[tuple[int, float], ...] = ()
    notes: tuple[str, ...] = ()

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


# A view is dropped when its RMS error after a solve exceeds the median view's by this many robust
# standard deviations (1.4826 MAD), and twice the median, and REJECT_MIN_PX.
REJECT_SIGMAS = 5.0
REJECT_MIN_PX = 1.0


def minimum_views(n_corners: float, n_distortion: int, *, fix_aspect: bool = False,
                  fix_principal_point: bool = False) -> int:
    """Fewest board views from which Zhang's method and its refinement can fit a camera, with one to spare.

    The pinhole has fx, fy, cx, cy (zero skew is built into the model;
    ``fix_aspect`` ties fy to fx, ``fix_principal_point`` holds cx, cy): ``d``
    unknowns. Each view's homography gives two constraints on them (Zhang),
    so ``ceil(d / 2)`` views are needed for the closed form. In the
    refinement each view adds 6 pose unknowns and ``2 n`` equations; its
    ``2 n - 6`` spare equations must cover the ``d + n_distortion`` shared
    unknowns twice over (as many redundant equations as unknowns). One view
    more than the larger of the two lets a wrong view stand out against the
    others rather than be fitted.

    Parameters
    ----------
    n_corners : float
        Corners per view (a median over views).
    n_distortion : int
        Distortion coefficients fitted (5: k1 k2 p1 p2 k3, 4 without k3, 8 rational).

    Returns
    -------
    int
        3 for a 4 x 7 chessboard with either lens model; 4 for 6-corner ChArUco views.
    """
    d = 4 - int(fix_aspect) - 2 * int(fix_principal_point)
    spare = 2.0 * float(n_corners) - 6.0
    if spare <= 0:
        return 1_000_000                                   # three corners fix a pose and nothing else
    return max(max(1, ceil(d / 2)), ceil(2.0 * (d + n_distortion) / spare)) + 1


def calibrate_intrinsics(points: NDArray[np.float64], board: Board,
                         size: tuple[float, float], *, name: str = "camera",
                         model: DistortionModel = "k1k2p1p2k3", min_views: int | None = None,
                         min_points: int | None = None, fix_aspect: bool = False,
                         reject: bool = True) -> Intrinsics:
    """Zhang's method for one camera from its board views.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
        Detected corners, NaN where not seen; views with too few corners are left out.
    board : ArucoBoard, CharucoBoard or ChessBoard
    size : (width, height)
    model : {"k1k2p1p2k3", "k1k2p1p2", "rational", "fisheye"}
        With fewer views than the model needs (:func:`minimum_views`) but
        enough for a smaller one, the smaller one is fitted (rational -> 5
        coefficients -> k1 k2 p1 p2) and ``notes`` says so.
    min_views : int, optional
        Usable views needed; default :func:`minimum_views` of the model (or
        of k1 k2 p1 p2, the least it falls back to).
    min_points : int, optional
        Corners a view needs (default ``board.min_view_points``).
    fix_aspect : bool
        Hold fy / fx (``CALIB_FIX_ASPECT_RATIO``), one unknown fewer.
    reject : bool
        Drop, one at a time, the view whose RMS error after a solve is far
        above the others' (:data:`REJECT_SIGMAS` robust sigmas above the
        median, twice it and :data:`REJECT_MIN_PX`), and solve again, while
        enough views are left. Pinhole models only.

    Returns
    -------
    Intrinsics
    """
    check_choice("distortion_model", model, DISTORTION_MODELS)
    ok = usable_views(points, board, min_points=min_points)
    frames = np.flatnonzero(ok)
    seen = np.all(np.isfinite(points), axis=-1)
    per_view = float(np.median(seen[frames].sum(axis=1))) if frames.size else float(board.n_points)
    notes: list[str] = []
    smaller: dict[DistortionModel, list[DistortionModel]] = {"rational": ["rational", "k1k2p1p2k3", "k1k2p1p2"],
                                                             "k1k2p1p2k3": ["k1k2p1p2k3", "k1k2p1p2"]}
    fallback = smaller.get(model, [model])
    least = minimum_views(per_view, DISTORTION_MODELS[fallback[-1]], fix_aspect=fix_aspect)
    need = least if min_views is None else int(min_views)
    if frames.size < need:
        any_seen = int(np.any(seen, axis=1).sum())
        why = (f"{need} (--min-views)" if min_views is not None else
               f"{need} for {DISTORTION_MODELS[fallback[-1]]} distortion coefficients with {per_view:g} corners a view")
        raise InputError(f"camera {name}: too few detections for intrinsics: the board was seen with >= "
                         f"{board.min_view_points if min_points is None else min_points} corners in {frames.size} "
                         f"frames but at least {why} are needed ({any_seen} frames show any corner)")
    chosen = fallback[-1]
    for m in fallback:
        if frames.size >= minimum_views(per_view, DISTORTION_MODELS[m], fix_aspect=fix_aspect):
            chosen = m
            break
    if chosen != model:
        notes.append(f"camera {name}: {frames.size} views with {per_view:g} corners each are too few for the "
                     f"{model} lens model (it needs {minimum_views(per_view, DISTORTION_MODELS[model], fix_aspect=fix_aspect)}"
                     f"); fitted {chosen} instead")
    obj = [board.points_3d[seen[f]].astype(np.float32) for f in frames]
    img = [points[f][seen[f]].astype(np.float32) for f in frames]
    wh = (int(size[0]), int(size[1]))
    keep = list(range(frames.size))
    rejected: list[tuple[int, float]] = []
    while True:
        try:
            out = _solve([obj[i] for i in keep], [img[i] for i in keep], wh, chosen, fix_aspect, name)
        except cv2.error as exc:
            raise InputError(f"camera {name}: intrinsics failed on {len(keep)} views ({exc.err})") from None
        if isinstance(out, Intrinsics):                                        # fisheye
            return replace(out, views=frames[keep], notes=tuple(notes))
        rms, K, D, std, errors = out
        if not reject or len(keep) <= need:
            break
        bad = _far_above(errors)
        if float(np.median(errors)) > REJECT_MIN_PX:
            # The solve is wrecked as a whole (a view whose corners are out of order pulls every view
            # off), so the worst view need not be the wrong one: the view whose absence fits best
            # goes, when without it the others fit at least twice as well.
            bad, without = _worst_by_leaving_out([obj[i] for i in keep], [img[i] for i in keep], wh, chosen,
                                                 fix_aspect)
            if not without < 0.5 * rms:
                break
        if bad is None:
            break
        rejected.append((int(frames[keep[bad]]), float(errors[bad])))
        keep.pop(bad)
    dist = np.zeros(8 if chosen == "rational" else 5)
    dist[:min(dist.size, D.size)] = D[:dist.size]
    if not (np.isfinite(K).all() and np.isfinite(dist).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"camera {name}: intrinsics failed on {len(keep)} views (non-finite or negative focal length)")
    return Intrinsics(matrix=np.asarray(K, dtype=np.float64), distortion=dist, model=chosen, rms_px=float(rms),
                      n_views=len(keep), std=std[:4].astype(float), views=frames[keep],
                      view_rms_px=np.asarray(errors, float), rejected=tuple(rejected), notes=tuple(notes))


def _far_above(errors: NDArray[np.float64]) -> int | None:
    """Index of the view whose error is far above the others' (the worst one), or None."""
    if errors.size < 3:
        return None
    med = float(np.median(errors))
    sigma = 1.4826 * float(np.median(np.abs(errors - med)))
    worst = int(np.argmax(errors))
    limit = max(med + REJECT_SIGMAS * sigma, 2.0 * med, REJECT_MIN_PX)
    return worst if errors[worst] > limit else None


def _worst_by_leaving_out(obj: Sequence[NDArray[np.float32]], img: Sequence[NDArray[np.float32]],
                          size: tuple[int, int], model: DistortionModel, fix_aspect: bool) -> tuple[int, float]:
    """The view without which the others fit best, and the RMS of the fit without it."""
    rms = np.full(len(obj), np.inf)
    for v in range(len(obj)):
        others = [i for i in range(len(obj)) if i != v]
        try:
            out = _solve([obj[i] for i in others], [img[i] for i in others], size, model, fix_aspect, "")
        except cv2.error:
            continue
        if not isinstance(out, Intrinsics):
            rms[v] = out[0]
    best = int(np.argmin(rms))
    return best, float(rms[best])


def _solve(obj: Sequence[NDArray[np.float32]], img: Sequence[NDArray[np.float32]], size: tuple[int, int],
           model: DistortionModel, fix_aspect: bool, name: str,
           ) -> "tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | Intrinsics":
    """One Zhang fit: (rms, K, distortion, std, per-view RMS), or the fisheye Intrinsics."""
    aspect = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
    # Zhang's closed form with k1 only first.
    first = cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST | aspect
    K0 = np.eye(3) if fix_aspect else None
    _, K, D, _, _ = cv2.calibrateCamera(list(obj), list(img), size, K0, None, flags=first, criteria=_CRITERIA)
    if model == "fisheye":
        return _fisheye([o.astype(np.float64) for o in obj], [i.astype(np.float64) for i in img], size,
                        np.asarray(K, np.float64), name, len(obj))
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | aspect
    if model == "k1k2p1p2":
        flags |= cv2.CALIB_FIX_K3
    elif model == "rational":
        flags |= cv2.CALIB_RATIONAL_MODEL
    D0 = np.zeros(8 if model == "rational" else 5)
    D0[0] = np.ravel(D)[0]
    if model == "rational":
        # The standard five first, then the rational eight. Either way a board that covers a
        # third of the image lets the numerator and denominator grow together (k1 ~ k4 ~ 18 on
        # a synthetic lens of k1 = 0.25; the k3 warning says so), but from here the bundle
        # adjustment then converges where from k1 alone it crawled to its iteration cap.
        _, K, D5, _, _ = cv2.calibrateCamera(list(obj), list(img), size, K, D0[:5].copy(),
                                             flags=cv2.CALIB_USE_INTRINSIC_GUESS | aspect, criteria=_CRITERIA)
        D0[:5] = np.ravel(D5)[:5]
    out = cv2.calibrateCameraExtended(list(obj), list(img), size, K, D0, flags=flags, criteria=_CRITERIA)
    return float(out[0]), np.asarray(out[1], float), np.ravel(out[2]), np.ravel(out[5]), np.ravel(out[7]).astype(float)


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
