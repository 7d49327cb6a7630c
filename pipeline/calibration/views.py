"""Which board views a calibration uses, and how well they cover each camera's image.

:func:`select_views` keeps, up to a cap, the frames that together cover each
camera's image area and the range of board poses it saw, greedily: a frame's
gain is the number of (camera, image cell) and (camera, pose bin) features it
would see that the kept frames have seen fewer than ``level`` times, plus the
camera pairs it shows together that share fewer than ``4 * level`` kept
frames; when no frame gains, ``level`` rises. Ties go to the frame whose board
moves least in the image (less motion blur, and less error from cameras that
are not exactly in sync), then to the earlier one.

Features of a view, all from its pixels (no intrinsics needed yet): the cells
of a ``grid`` over the image that hold a corner, and a pose bin from the affine
map board plane -> image fitted to the corners (its singular values give the
tilt, ``arccos(s_min / s_max)``, and the apparent size; the direction of the
short axis gives the tilt's direction).

:func:`image_coverage` measures, for the views used, the share of image cells
that hold a corner and how far out from the image centre the corners reach
(where distortion, and k3 above all, is fitted rather than extrapolated).
"""
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.calibration.intrinsics import usable_views
from sportspose.pipeline.calibration.params import DistortionModel, ViewMethod
from sportspose.pipeline.camera.model import Camera
from sportspose.protocols.board import Board

GRID = (8, 6)                                     # image cells along x and y for coverage
TILT_BINS_DEG = (20.0, 40.0)                      # fronto-parallel | moderate | strong tilt
SIZE_BINS = (0.15, 0.35)                          # board extent / image diagonal: far | middle | near
N_DIRECTIONS = 4                                  # directions of tilt, over 180 deg


@dataclass(frozen=True, eq=False)
class ViewSelection:
    """Frames kept for calibration and what they were chosen from.

    Attributes
    ----------
    frames : ndarray of int, shape (n_kept,)
        Rows of the observations kept, ascending.
    usable : ndarray of bool, shape (n_cams, n_frames)
        Views with enough corners (not all on a line) before selection.
    method : str
        "cover" or "all".
    max_views : int
    """

    frames: NDArray[np.intp]
    usable: NDArray[np.bool_]
    method: ViewMethod
    max_views: int

    @property
    def n_candidates(self) -> int:
        """Frames in which at least one camera has a usable view."""
        return int(self.usable.any(axis=0).sum())

    @property
    def kept_per_camera(self) -> NDArray[np.intp]:
        """Usable views per camera among the kept frames, shape (n_cams,)."""
        return self.usable[:, self.frames].sum(axis=1)

    @property
    def candidates_per_camera(self) -> NDArray[np.intp]:
        """Usable views per camera before selection, shape (n_cams,)."""
        return self.usable.sum(axis=1)

    def summary(self, names: Sequence[str]) -> str:
        """One line: how many of how many were kept, and per camera."""
        per = ", ".join(f"{n} {k}/{c}" for n, k, c in zip(names, self.kept_per_camera, self.candidates_per_camera))
        how = (f"views chosen to cover each camera's image and board poses, at most {self.max_views}"
               if self.method == "cover" else "every view")
        return f"kept {self.frames.size} of {self.n_candidates} frames with the board ({how}); per camera: {per}"


def view_features(points: NDArray[np.float64], size: tuple[float, float],
                  board: Board, *, usable: NDArray[np.bool_] | None = None,
                  grid: tuple[int, int] = GRID) -> NDArray[np.bool_]:
    """Image cells and pose bin of every view of one camera.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
    size : (width, height)
    board : ArucoBoard, CharucoBoard or ChessBoard
    usable : ndarray of bool, shape (n_frames,), optional
        Views to describe (default :func:`usable_views`); the others get no feature.

    Returns
    -------
    ndarray of bool, shape (n_frames, gx * gy + n_pose_bins)
    """
    n_frames = points.shape[0]
    usable = usable_views(points, board) if usable is None else usable
    gx, gy = grid
    w, h = (float(v) for v in size)
    seen = np.isfinite(points).all(axis=-1) & usable[:, None]
    f_idx, p_idx = np.nonzero(seen)
    px = points[f_idx, p_idx]
    cx = np.clip((px[:, 0] / w * gx).astype(int), 0, gx - 1)
    cy = np.clip((px[:, 1] / h * gy).astype(int), 0, gy - 1)
    cells = np.zeros((n_frames, gx * gy), bool)
    cells[f_idx, cy * gx + cx] = True
    n_pose = (len(TILT_BINS_DEG) * N_DIRECTIONS + 1) * (len(SIZE_BINS) + 1)
    pose = np.zeros((n_frames, n_pose), bool)
    A = _affine_parts(points, board, seen)                                  # (n_frames, 2, 2)
    ok = usable & np.isfinite(A).all(axis=(1, 2))
    if ok.any():
        U, S, _ = np.linalg.svd(A[ok])
        tilt = np.rad2deg(np.arccos(np.clip(S[:, 1] / S[:, 0], 0.0, 1.0)))
        tilt_bin = np.searchsorted(TILT_BINS_DEG, tilt)                      # 0 = fronto-parallel
        direction = np.mod(np.arctan2(U[:, 1, 1], U[:, 0, 1]), np.pi)        # short axis in the image
        dir_bin = np.minimum((direction / np.pi * N_DIRECTIONS).astype(int), N_DIRECTIONS - 1)
        orient = np.where(tilt_bin == 0, 0, 1 + (tilt_bin - 1) * N_DIRECTIONS + dir_bin)
        extent = np.sqrt(S[:, 0] * S[:, 1]) * np.ptp(board.points_3d[:, :2], axis=0).max() / np.hypot(w, h)
        size_bin = np.searchsorted(SIZE_BINS, extent)
        pose[np.flatnonzero(ok), orient * (len(SIZE_BINS) + 1) + size_bin] = True
    return np.concatenate([cells, pose], axis=1)


def _affine_parts(points: NDArray[np.float64], board: Board,
                  seen: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Linear part of the least-squares affine map board (x, y) -> pixels per view, shape (n_frames, 2, 2)."""
    X = board.points_3d[:, :2]
    w = seen.astype(float)                                                   # (n_frames, n_points)
    n = np.maximum(w.sum(axis=1), 1.0)[:, None]
    mx = (w @ X) / n                                                         # (n_frames, 2)
    p = np.where(seen[..., None], points, 0.0)
    mp = p.sum(axis=1) / n
    dx = (X[None] - mx[:, None]) * w[..., None]
    dp = (p - mp[:, None]) * w[..., None]
    Sxx = np.einsum("fpi,fpj->fij", dx, dx)
    Spx = np.einsum("fpi,fpj->fij", dp, dx)
    det = np.linalg.det(Sxx)
    good = det > 1e-9 * np.maximum(np.einsum("fii->f", Sxx), 1e-12) ** 2
    A = np.full(Sxx.shape, np.nan)
    A[good] = Spx[good] @ np.linalg.inv(Sxx[good])
    return A


def board_speed(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Median image motion of the board's corners per frame, px, shape (n_cams, n_frames).

    Central difference over the neighbouring frames where both see a corner
    (one-sided at the ends and next to gaps); NaN where neither neighbour saw it.
    """
    prev = np.concatenate([np.full_like(points[:, :1], np.nan), points[:, :-1]], axis=1)
    nxt = np.concatenate([points[:, 1:], np.full_like(points[:, :1], np.nan)], axis=1)
    central = np.linalg.norm(nxt - prev, axis=-1) / 2
    back = np.linalg.norm(points - prev, axis=-1)
    fwd = np.linalg.norm(nxt - points, axis=-1)
    step = np.where(np.isfinite(central), central, np.where(np.isfinite(back), back, fwd))
    out = np.full(step.shape[:2], np.nan)
    have = np.isfinite(step).any(axis=-1)
    out[have] = np.nanmedian(step[have], axis=-1)
    return out


def select_views(points: NDArray[np.float64], sizes: Sequence[tuple[float, float]],
                 board: Board, *, method: ViewMethod = "cover", max_views: int = 200,
                 min_points: int | None = None, grid: tuple[int, int] = GRID) -> ViewSelection:
    """Frames to calibrate from: all usable ones, or those that cover the images and poses, up to a cap.

    Parameters
    ----------
    points : ndarray, shape (n_cams, n_frames, n_points, 2)
    sizes : sequence of (width, height), length n_cams
    board : ArucoBoard, CharucoBoard or ChessBoard
    method : {"cover", "all"}
    max_views : int
        Most frames kept by "cover".
    min_points : int, optional
        Corners a view needs (default ``board.min_view_points``).

    Returns
    -------
    ViewSelection
    """
    n_cams, n_frames = points.shape[:2]
    usable = np.stack([usable_views(points[c], board, min_points=min_points) for c in range(n_cams)])
    candidates = np.flatnonzero(usable.any(axis=0))
    if method == "all" or candidates.size <= max_views:
        return ViewSelection(frames=candidates, usable=usable, method=method, max_views=int(max_views))
    feats = np.stack([view_features(points[c], sizes[c], board, usable=usable[c], grid=grid)
                      for c in range(n_cams)])[:, candidates].astype(np.float32)      # (C, F, K)
    pairs = [(a, b) for a in range(n_cams) for b in range(a + 1, n_cams)]
    together = np.stack([usable[a, candidates] & usable[b, candidates] for a, b in pairs]).astype(np.float32) \
        if pairs else np.zeros((0, candidates.size), np.float32)
    speed = board_speed(points)[:, candidates]
    speed = np.where(usable[:, candidates], speed, np.nan)
    fastest = np.where(np.isfinite(speed), speed, -1.0).max(axis=0)          # px per frame, -1: unknown
    tie = np.where(fastest < 0, 1e3, fastest)
    counts = np.zeros(feats.shape[::2], np.float32)                          # (C, K)
    shared = np.zeros(len(pairs), np.float32)
    taken = np.zeros(candidates.size, bool)
    level = 1
    while taken.sum() < max_views:
        need = (counts < level).astype(np.float32)
        gain = np.einsum("cfk,ck->f", feats, need) + together.T @ (shared < 4 * level).astype(np.float32)
        gain[taken] = -1.0
        if gain.max() <= 0:
            level += 1
            if level > max_views:
                break
            continue
        best = np.flatnonzero(gain == gain.max())
        pick = best[np.argmin(tie[best])]                                   # slowest board, then earliest
        taken[pick] = True
        counts += feats[:, pick]
        shared += together[:, pick]
    return ViewSelection(frames=candidates[taken], usable=usable, method=method, max_views=int(max_views))


@dataclass(frozen=True)
class Coverage:
    """How much of one camera's image the used board corners cover.

    Attributes
    ----------
    cells : ndarray of int, shape (gy, gx)
        Corners per image cell.
    fraction : float
        Share of cells with at least one corner.
    radial_reach : float
        95th percentile of the corners' distance from the image centre over
        the half-diagonal (1 = the image corners).
    n_views, n_points : int
    """

    cells: NDArray[np.intp]
    fraction: float
    radial_reach: float
    n_views: int
    n_points: int


def image_coverage(pixels: ArrayLike, size: tuple[float, float], *, n_views: int,
                   grid: tuple[int, int] = GRID) -> Coverage:
    """Coverage of one camera's image by corners.

    Parameters
    ----------
    pixels : ndarray, shape (n, 2)
        Corners used, px.
    size : (width, height)

    Returns
    -------
    Coverage
    """
    gx, gy = grid
    w, h = (float(v) for v in size)
    pixels = np.asarray(pixels, float).reshape(-1, 2)
    cx = np.clip((pixels[:, 0] / w * gx).astype(int), 0, gx - 1)
    cy = np.clip((pixels[:, 1] / h * gy).astype(int), 0, gy - 1)
    cells = np.bincount(cy * gx + cx, minlength=gx * gy).reshape(gy, gx)
    r = np.hypot(pixels[:, 0] - (w - 1) / 2, pixels[:, 1] - (h - 1) / 2) / (0.5 * np.hypot(w, h))
    reach = float(np.percentile(r, 95)) if r.size else 0.0
    return Coverage(cells=cells, fraction=float((cells > 0).mean()), radial_reach=reach, n_views=int(n_views),
                    n_points=int(pixels.shape[0]))


# Below these, k3 (the r^6 term) is fitted to too little of the image to be trusted.
K3_MIN_FRACTION = 0.5
K3_MIN_REACH = 0.7
K3_MIN_VIEWS = 10


def k3_warning(name: str, coverage: Coverage, model: DistortionModel) -> str | None:
    """A warning line when ``coverage`` is too little to trust the model's high-order terms, else None."""
    if model == "k1k2p1p2":
        return None
    term = {"k1k2p1p2k3": "k3", "rational": "k3..k6", "fisheye": "k3, k4"}.get(model, "k3")
    why = []
    if coverage.fraction < K3_MIN_FRACTION:
        why.append(f"corners cover {coverage.fraction:.0%} of the image (< {K3_MIN_FRACTION:.0%})")
    if coverage.radial_reach < K3_MIN_REACH:
        why.append(f"they reach {coverage.radial_reach:.0%} of the way to the image corners (< {K3_MIN_REACH:.0%})")
    if coverage.n_views < K3_MIN_VIEWS:
        why.append(f"{coverage.n_views} views (< {K3_MIN_VIEWS})")
    if not why:
        return None
    fix = "--distortion k1k2p1p2" if model == "k1k2p1p2k3" else "a simpler --distortion model"
    return (f"camera {name}: {term} is not to be trusted: " + "; ".join(why)
            + f". Record the board near the image corners and edges, or use {fix}, or fixed --intrinsics")


#: Spacing of the pixel grid on which a lens is checked for folds, px.
FOLD_STEP_PX = 8.0
#: Most grid points along either side (an image over 4096 px gets a coarser grid, not an unbounded one).
FOLD_MAX_SAMPLES = 512
#: Share of the image past a fold above which a camera is warned about.
FOLD_MIN_FRACTION = 0.001


@dataclass(frozen=True)
class LensFold:
    """Where one camera's lens model cannot be undistorted (:meth:`Camera.undistortable`).

    Attributes
    ----------
    folded : ndarray of bool, shape (gy, gx)
        True at grid pixels (every ``step_px`` from ``step_px / 2``) that do not undistort.
    fraction : float
        Share of the grid that does not undistort.
    step_px : float
    """

    folded: NDArray[np.bool_]
    fraction: float
    step_px: float = FOLD_STEP_PX


def lens_fold(camera: Camera, *, step_px: float = FOLD_STEP_PX) -> LensFold:
    """Check a camera's lens on a pixel grid over its whole image (at most :data:`FOLD_MAX_SAMPLES` a side)."""
    w, h = (float(v) for v in camera.size)
    step_px = max(step_px, max(w, h) / FOLD_MAX_SAMPLES)
    gx, gy = np.meshgrid(np.arange(step_px / 2, w, step_px), np.arange(step_px / 2, h, step_px))
    folded = ~camera.undistortable(np.stack([gx, gy], axis=-1))
    return LensFold(folded=folded, fraction=float(folded.mean()), step_px=float(step_px))


def fold_warning(name: str, fold: LensFold, model: DistortionModel | None) -> str | None:
    """A warning line when a camera's lens folds on more than :data:`FOLD_MIN_FRACTION` of its image, else None.

    ``model`` is the lens model fitted from the views, None for intrinsics taken from a file.
    """
    if fold.fraction <= FOLD_MIN_FRACTION:
        return None
    where = "its edges and corners" if fold.folded[[0, -1]].any() or fold.folded[:, [0, -1]].any() else "part of it"
    if model is None:
        fix = "Check the calibration the intrinsics came from"
    else:
        simpler = "--distortion k1k2p1p2 or " if model != "k1k2p1p2" else ""
        fix = f"Record the board out to the image corners, or use {simpler}fixed --intrinsics"
    return (f"camera {name}: its lens model folds back inside the image: {fold.fraction:.1%} of the image "
            f"({where}) cannot be undistorted, so points detected there get no valid ray. {fix}")
