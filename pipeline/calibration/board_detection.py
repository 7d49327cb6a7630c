"""Board detection per camera with OpenCV's own detectors: images or video frames -> corners, sub-pixel.

- ArUco boards: ``cv2.aruco.ArucoDetector``, corners refined as chosen (``refine``).
- ChArUco boards: ``cv2.aruco.CharucoDetector``: markers, then the chessboard
  corners between them, refined by OpenCV (``cornerSubPix``). A partial view
  counts when it has ``board.min_view_points`` (6) corners.
- Chessboards: ``cv2.findChessboardCornersSB`` on an image of at most 1000
  px across (it orders the corners by the squares' colours), then
  ``cornerSubPix`` on the full image.

Boards printed white on black are found as well as black on white, and a
board seen mirrored (through its back, or in a mirrored image): when the direct
pass finds too little, the inverted image is searched, then the mirrored one
(its corners flipped back). The ids are the board's, so each corner keeps its
place in ``board.points_3d``.

Detections of one camera over frames are a dense array (n_frames, n_points, 2)
of distorted pixel coordinates in ``board.points_3d`` order, NaN where a corner
was not found, so that a whole rig is (n_cams, n_frames, n_points, 2) with
frames simultaneous by index (FORMATS.md, "Calibration inputs").
"""
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.calibration.board_print import opencv_charuco_board
from sportspose.pipeline.calibration.params import DEFAULT_REFINE, REFINEMENTS, CornerRefinement
from sportspose.pipeline.io.native_stderr import quiet_native_stderr
from sportspose.protocols.board import ArucoBoard, Board, CharucoBoard, ChessBoard
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")

# A grey image, shape (h, w), uint8.
GreyImage = NDArray[np.uint8]


def _aruco_parameters(refine: CornerRefinement, window_px: int) -> cv2.aruco.DetectorParameters:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, REFINEMENTS[refine])
    params.cornerRefinementWinSize = int(window_px)
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    # Not detectInvertedMarker: with it OpenCV can return a marker's inner contour (10 px off on
    # a clean print); white-on-black boards are searched on the inverted image instead.
    return params


def make_detector(board: Board, *, refine: CornerRefinement = DEFAULT_REFINE,
                  window_px: int = 5) -> "ArucoDetector | CharucoDetector | ChessboardDetector":
    """A detector for the board's type, with ``detect(grey) -> (points, mirrored)``.

    Parameters
    ----------
    board : ArucoBoard, CharucoBoard or ChessBoard
    refine : {"edges", "subpix", "contour", "apriltag", "none"}
        ArUco boards only: marker corner refinement. "edges" (default, see
        :func:`refine_corners_by_edges`) intersects lines fitted to sub-pixel
        edge points of each marker side; "subpix" runs ``cornerSubPix`` on each
        corner, which is pulled into a blurred convex corner and so shrinks the
        board. On rendered views (``benchmarks/bench_board_detection.py``)
        "edges" has a median corner error of 0.036 px against "subpix"'s 0.232
        px (markers shrink by 0.025 against 0.227 px; the rig's camera distances
        are off by -0.4 against +3.3 mm); "apriltag" is as unbiased but takes
        1.2 s per view. ChArUco and chessboard corners are saddle points,
        refined by OpenCV's ``cornerSubPix`` (no convex-corner bias).
    window_px : int
        Half-size of the refinement window, px.
    """
    if refine not in REFINEMENTS:
        raise InputError(f"refine is {refine!r} but expected one of {', '.join(REFINEMENTS)}")
    if isinstance(board, CharucoBoard):
        return CharucoDetector(board)
    if isinstance(board, ChessBoard):
        return ChessboardDetector(board)
    if isinstance(board, ArucoBoard):
        return ArucoDetector(board, refine=refine, window_px=window_px)
    raise InputError(f"no detector for a board of type {getattr(board, 'type', type(board).__name__)!r}")


def _search(detect: Callable[[GreyImage], NDArray[np.float64]], grey: GreyImage, need: int, *,
            inverted: bool = False) -> tuple[NDArray[np.float64], bool]:
    """Corners by ``detect`` on the image as it is, then inverted, mirrored, both; the first with ``need``.

    Each later pass runs only when the earlier ones found fewer than ``need``
    corners (a frame without the board costs four passes). Mirrored passes map
    x back to the unflipped image.

    Returns
    -------
    points : ndarray, shape (n_points, 2)
    mirrored : bool
    """
    best, best_n, best_mirrored = None, -1, False
    for mirror in (False, True):
        for invert in (inverted, not inverted):
            img = 255 - grey if invert else grey
            if mirror:
                pts = detect(np.ascontiguousarray(img[:, ::-1]))
                pts[:, 0] = grey.shape[1] - 1 - pts[:, 0]
            else:
                pts = detect(img)
            n = int(np.isfinite(pts[:, 0]).sum())
            if n >= need:
                return pts, mirror
            if n > best_n:
                best, best_n, best_mirrored = pts, n, mirror
    assert best is not None  # the first pass always sets it (n >= 0 > -1)
    return best, best_mirrored and best_n > 0


class ArucoDetector:
    """ArUco markers of an :class:`ArucoBoard`, corners in ``board.points_3d`` order."""

    def __init__(self, board: ArucoBoard, *, refine: CornerRefinement = DEFAULT_REFINE, window_px: int = 5) -> None:
        self.board = board
        self.refine = refine
        self._detector = cv2.aruco.ArucoDetector(board.aruco_dictionary(), _aruco_parameters(refine, window_px))
        self._index = {mid: i for i, mid in enumerate(board.ids)}

    def detect(self, grey: GreyImage) -> tuple[NDArray[np.float64], bool]:
        """Corners (n_points, 2) in pixels, NaN where unseen, and whether the board was seen mirrored."""
        return _search(self._detect, grey, self.board.min_view_points)

    def detect_view(self, grey: GreyImage) -> "ViewDetection":
        """The view's corners and whether they were found mirrored (detector "aruco")."""
        pts, mirrored = self.detect(grey)
        return ViewDetection(pts, mirrored=mirrored, detector="aruco" if np.isfinite(pts[:, 0]).any() else "")

    def _detect(self, grey: GreyImage) -> NDArray[np.float64]:
        corners, ids, _ = self._detector.detectMarkers(grey)
        out = np.full((self.board.n_points, 2), np.nan)
        if ids is None or len(ids) == 0:
            return out
        quads = np.asarray(corners, float).reshape(-1, 4, 2)
        if self.refine == "edges":
            quads = refine_corners_by_edges(grey, quads)
        ids = np.asarray(ids).ravel()
        unique, counts = np.unique(ids, return_counts=True)
        once = set(unique[counts == 1].tolist())  # an id found twice is not the board's
        for mid, c in zip(ids.tolist(), quads):
            if mid in self._index and mid in once:
                k = self._index[int(mid)]
                out[4 * k:4 * k + 4] = c
        return out


class CharucoDetector:
    """``cv2.aruco.CharucoDetector`` for a :class:`CharucoBoard`: inner corners by OpenCV's ids."""

    def __init__(self, board: CharucoBoard) -> None:
        self.board = board
        cv_board = opencv_charuco_board(board)
        charuco = cv2.aruco.CharucoParameters()
        charuco.tryRefineMarkers = True
        # Corner refinement of markers would not move the chessboard corners; those get cornerSubPix.
        self._detector = cv2.aruco.CharucoDetector(cv_board, charuco, _aruco_parameters("none", 5))

    def detect(self, grey: GreyImage) -> tuple[NDArray[np.float64], bool]:
        """Corners (n_points, 2) in pixels, NaN where unseen, and whether the board was seen mirrored."""
        # Inverted prints are searched on the inverted image first: OpenCV's corner
        # interpolation then sees the black-on-white board it was written for.
        return _search(self._detect, grey, self.board.min_view_points, inverted=self.board.inverted)

    def detect_view(self, grey: GreyImage) -> "ViewDetection":
        """The view's corners and whether they were found mirrored (detector "charuco")."""
        pts, mirrored = self.detect(grey)
        return ViewDetection(pts, mirrored=mirrored, detector="charuco" if np.isfinite(pts[:, 0]).any() else "")

    def _detect(self, grey: GreyImage) -> NDArray[np.float64]:
        corners, ids, _, _ = self._detector.detectBoard(grey)
        out = np.full((self.board.n_points, 2), np.nan)
        if ids is not None and len(ids):
            out[np.asarray(ids, dtype=np.intp).ravel()] = np.asarray(corners, float).reshape(-1, 2)
        return out


# Which detector found a view (BoardObservations.detectors); "" where none did.
CHESS_SB = "sb"                 # findChessboardCornersSB, CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY
CHESS_CLASSIC = "classic"       # findChessboardCorners + cornerSubPix
# A chessboard's squares must match the board's colours this well (correlation of the square
# centres' grey values with the pattern; real photos give 0.87-0.99) for its corner order to be trusted.
MIN_CHESS_CONTRAST = 0.5


class ChessboardDetector:
    """A :class:`ChessBoard`'s inner corners, all or none, in the board's own order.

    Two OpenCV detectors, the first that finds the board wins:

    1. ``cv2.findChessboardCornersSB`` on an image of at most ``search_px``
       pixels across, plain and then, where that fails, with
       ``CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY`` (on the Pose2Sim demo's
       1088 x 1920 photos the plain search finds 9 of 14 boards in 0.1 s
       each, the exhaustive one all 14 in 0.3 s each; at full size it takes
       up to 16 s a photo);
    2. the classic ``cv2.findChessboardCorners`` (adaptive threshold,
       normalised image, fast check) on the full image.

    A frame without the board costs about 0.2 s at 1920 x 1080 (the plain
    search, the quick look and the classic detector's fast check).

    Each corner is then refined on the full image by ``cornerSubPix`` in a
    window under a third of the smallest corner spacing (a saddle point is
    symmetric, so it has no pull to one side).

    The corner order is then checked against the board frame, as neither
    detector promises it (the classic one numbers these photos from the
    opposite corner, turned 180 deg): of the orderings of the grid (as
    found, turned 180 deg, mirrored in x, mirrored in y), the one kept must
    run board x -> y the way a board seen from its front does (positive
    handedness in the image) and put a white square at the top-left
    (FORMATS.md), judged by the grey values at the squares' centres. A view
    whose squares do not show the pattern (correlation under
    ``MIN_CHESS_CONTRAST``) is rejected. A half-turn symmetric board
    (inner corners even x even or odd x odd) cannot be told from its turned
    self: its order is kept as found (positive handedness only).
    """

    def __init__(self, board: ChessBoard, *, search_px: int = 1000) -> None:
        self.board = board
        self.pattern = (board.inner_corners_x, board.inner_corners_y)
        self.search_px = search_px

    def detect(self, grey: GreyImage) -> tuple[NDArray[np.float64], bool]:
        """Corners (n_points, 2) in pixels, NaN where unseen; a chessboard is never reported mirrored."""
        return self.detect_view(grey).points, False

    def detect_view(self, grey: GreyImage) -> "ViewDetection":
        """The view's corners, which detector found them and whether their order was corrected."""
        out = np.full((self.board.n_points, 2), np.nan)
        found = self._find(grey)
        if found is None:
            return ViewDetection(out)
        c, detector = found
        grid = c.reshape(self.pattern[1], self.pattern[0], 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                      np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
        half = int(np.clip(spacing / 3, 2, 11))
        refined = cv2.cornerSubPix(grey, c.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)).reshape(-1, 2)
        # A corner that wanders off (another edge in its window, the image border) spoils the view:
        # the detector reports every corner or none.
        if np.linalg.norm(refined - c, axis=1).max() > max(2.0, 0.5 * half):
            return ViewDetection(out, detector=detector, note="a corner moved too far in sub-pixel refinement")
        order, note = chessboard_order(grey, refined.astype(np.float64), self.board)
        if order is None:
            return ViewDetection(out, detector=detector, note=note)
        out[:] = refined[order]
        return ViewDetection(out, detector=detector, reordered=bool(np.any(order != np.arange(order.size))), note=note)

    def _find(self, grey: GreyImage) -> tuple[NDArray[np.float64], str] | None:
        """Corners (n_points, 2) in full-image pixels and the detector that found them, or None."""
        scale = min(1.0, self.search_px / max(grey.shape))
        small = grey if scale == 1.0 else cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        # The plain search first (a third of the time); the exhaustive one where it fails and OpenCV's
        # quick look (checkChessboard, 0.02 s) sees a chessboard: a video's frames without the board
        # would take seven times as long in it.
        for flags in (0, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY):
            if flags and not cv2.checkChessboard(small, self.pattern):
                break
            ok, corners = cv2.findChessboardCornersSB(small, self.pattern, flags=flags)
            if ok:
                return (np.asarray(corners, np.float64).reshape(-1, 2) + 0.5) / scale - 0.5, CHESS_SB  # pixel centres at integers
        ok, corners = cv2.findChessboardCorners(grey, self.pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                                | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
        if ok:
            return np.asarray(corners, np.float64).reshape(-1, 2), CHESS_CLASSIC
        return None


@dataclass(frozen=True, eq=False)
class ViewDetection:
    """One view's corners and how they were found.

    Attributes
    ----------
    points : ndarray, shape (n_points, 2)
        Pixels in ``board.points_3d`` order, NaN where unseen.
    mirrored : bool
    detector : str
        Which detector found the board ("" where none did).
    reordered : bool
        The detector's corner order was corrected to the board's.
    note : str
        Why a found board was rejected, or what was corrected ("" when nothing).
    """

    points: NDArray[np.float64]
    mirrored: bool = False
    detector: str = ""
    reordered: bool = False
    note: str = ""


def chessboard_order(grey: GreyImage, corners: NDArray[np.float64], board: ChessBoard,
                     ) -> tuple[NDArray[np.intp] | None, str]:
    """The order that puts detected chessboard corners in ``board.points_3d`` order, or None with the reason.

    Parameters
    ----------
    grey : ndarray, shape (h, w), uint8
    corners : ndarray, shape (n_points, 2)
        As a detector gave them, rows of ``inner_corners_x`` corners.

    Returns
    -------
    order : ndarray of int, shape (n_points,), or None
        ``corners[order]`` is in board order.
    note : str
        What was corrected, or why the view is rejected.
    """
    nx, ny = board.inner_corners_x, board.inner_corners_y
    j, i = np.mgrid[0:ny, 0:nx]
    grid = np.column_stack([i.ravel(), j.ravel()]).astype(np.float64)
    # The corners must sit on the board's grid as numbered (rows of nx); a detection read along
    # the other axis (rows of ny) is renumbered. The tolerance, a quarter of the corner spacing,
    # leaves room for lens distortion.
    base, read = np.arange(nx * ny).reshape(ny, nx), ""
    H = _grid_homography(grid, corners)
    if H is None and nx != ny:
        base, read = np.arange(nx * ny).reshape(nx, ny).T, "read along the board's other axis, "
        H = _grid_homography(grid, corners[base.ravel()])
        corners = corners[base.ravel()]
    if H is None:
        return None, "its corners do not lie on the board's grid in any order"
    idx = np.arange(nx * ny).reshape(ny, nx)
    candidates = {"as found": idx, "turned 180 deg": idx[::-1, ::-1], "mirrored in x": idx[:, ::-1],
                  "mirrored in y": idx[::-1, :]}
    b, a = np.mgrid[0:ny + 1, 0:nx + 1]
    centres = np.column_stack([a.ravel() - 0.5, b.ravel() - 0.5, np.ones(a.size)]) @ H.T
    xy = centres[:, :2] / centres[:, 2:]
    h, w = grey.shape
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= h - 1)
    xi = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
    v = cv2.GaussianBlur(grey, (5, 5), 0)[yi, xi].astype(np.float64)
    pattern = np.where((a.ravel() + b.ravel()) % 2 == 0, 1.0, -1.0)      # +1: white, as the top-left square
    v, pattern = v[inside], pattern[inside]
    z = (v - v.mean()) / max(float(v.std()), 1e-9)
    corr = float(np.mean(z * pattern))
    if abs(corr) < MIN_CHESS_CONTRAST:
        return None, f"its squares do not show a chessboard's colours (correlation {corr:.2f})"
    white_first = corr > 0
    for name, order in candidates.items():
        g = corners[order.ravel()].reshape(ny, nx, 2)
        dx, dy = g[0, -1] - g[0, 0], g[-1, 0] - g[0, 0]
        handed = dx[0] * dy[1] - dx[1] * dy[0] > 0
        # The candidate's top-left square is the found grid's square (a0, b0): turned by 180 deg the
        # bottom-right one (the other colour when nx + ny is odd), mirrored in x the top-right one
        # (the other colour when nx is odd), mirrored in y the bottom-left one (when ny is odd).
        a0, b0 = {"as found": (0, 0), "turned 180 deg": (nx, ny), "mirrored in x": (nx, 0),
                  "mirrored in y": (0, ny)}[name]
        top_left_white = white_first == ((a0 + b0) % 2 == 0)
        if handed and (top_left_white or board.half_turn_symmetric):
            full = base.ravel()[order.ravel()]
            fixed = read + ("" if name == "as found" else f"{name} ")
            return full, "" if not fixed else f"corner order {fixed.rstrip(', ')} to the board's"
    return None, "no order of its corners fits the board seen from its front"


def _grid_homography(grid: NDArray[np.float64], corners: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Homography grid -> corners when every corner lies within a quarter spacing of it, else None."""
    H, _ = cv2.findHomography(grid, corners, 0)
    if H is None or not np.isfinite(H).all():
        return None
    p = np.column_stack([grid, np.ones(len(grid))]) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = p[:, :2] / p[:, 2:]
    step = np.column_stack([grid[:, 0] + 1.0, grid[:, 1], np.ones(len(grid))]) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        spacing = np.linalg.norm(step[:, :2] / step[:, 2:] - fit, axis=1)
    err = np.linalg.norm(fit - corners, axis=1)
    if not (np.isfinite(err).all() and np.isfinite(spacing).all()) or err.max() > 0.25 * spacing.min():
        return None
    return np.asarray(H, np.float64)


def refine_corners_by_edges(image: GreyImage, corners: NDArray[np.float64], *, n_samples: int = 16,
                            max_shift_px: float = 3.0) -> NDArray[np.float64]:
    """Marker corners as intersections of lines fitted to sub-pixel edge points.

    Along each side of each marker (its middle 70 %), the grey profile across
    the side is sampled and the point where it crosses the mean of its dark and
    light ends is taken as the edge (unbiased for a symmetric blur); a line is
    fitted to those points by total least squares; adjacent lines meet in the
    refined corner. Corners that would move more than ``max_shift_px`` stay.

    Parameters
    ----------
    image : ndarray, shape (h, w), uint8
    corners : ndarray, shape (n_markers, 4, 2)

    Returns
    -------
    ndarray, shape (n_markers, 4, 2)
    """
    from scipy.ndimage import map_coordinates

    img = image.astype(np.float32)
    a = corners
    b = np.roll(corners, -1, axis=1)                                        # side k runs corner k -> k+1
    d = b - a
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / length
    nrm = np.stack([-u[..., 1], u[..., 0]], axis=-1)
    reach = np.clip(0.35 * length[..., 0] / 6.0, 1.5, 3.0)                         # under one marker cell
    t = np.linspace(0.15, 0.85, n_samples)
    s = np.linspace(-1.0, 1.0, 25)
    p = a[:, :, None, :] + t[None, None, :, None] * d[:, :, None, :]       # (m, 4, T, 2)
    off = (reach[..., None] * s)[:, :, None, :, None] * nrm[:, :, None, None, :]   # (m, 4, 1, S, 2)
    q = p[:, :, :, None, :] + off                                          # (m, 4, T, S, 2)
    prof = map_coordinates(img, [q[..., 1].ravel(), q[..., 0].ravel()], order=1, mode="nearest").reshape(q.shape[:-1])
    mid = 0.5 * (prof[..., :1] + prof[..., -1:])
    g = prof - mid
    cross = (g[..., :-1] * g[..., 1:]) <= 0
    centre = np.abs(np.arange(s.size - 1) - (s.size - 2) / 2.0)
    k = np.argmin(np.where(cross, centre, np.inf), axis=-1)                 # crossing nearest the side
    found = cross.any(axis=-1) & (np.abs(prof[..., 0] - prof[..., -1]) > 10)
    g0 = np.take_along_axis(g, k[..., None], -1)[..., 0]
    g1 = np.take_along_axis(g, k[..., None] + 1, -1)[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(g0 != g1, g0 / (g0 - g1), 0.5)
    step = s[1] - s[0]
    shift = (s[0] + (k + frac) * step) * reach[..., None]                              # px along the normal
    pts = p + shift[..., None] * nrm[:, :, None, :]
    w = found.astype(float)
    n_ok = w.sum(axis=-1, keepdims=True)
    c = (pts * w[..., None]).sum(axis=2) / np.maximum(n_ok, 1)             # (m, 4, 2) line points
    dev = (pts - c[:, :, None, :]) * w[..., None]
    cov = np.einsum("mkti,mktj->mkij", dev, dev)
    direction = np.linalg.eigh(cov)[1][..., :, -1]                          # (m, 4, 2) line directions
    # Corner k is where side k-1 (ending at it) meets side k (starting at it).
    c_prev, d_prev = np.roll(c, 1, axis=1), np.roll(direction, 1, axis=1)
    A = np.stack([d_prev, -direction], axis=-1)                             # (m, 4, 2, 2)
    rhs = c - c_prev
    ok = (n_ok[..., 0] >= 4) & (np.roll(n_ok[..., 0], 1, axis=1) >= 4) & (np.abs(np.linalg.det(A)) > 1e-6)
    out = corners.copy()
    if ok.any():
        lam = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
        new = c_prev[ok] + lam[:, :1] * d_prev[ok]
        move = np.linalg.norm(new - corners[ok], axis=-1) <= max_shift_px
        sub = out[ok]
        sub[move] = new[move]
        out[ok] = sub
    return out


def detect_board(image: NDArray[np.uint8], board: Board, *,
                 detector: "ArucoDetector | CharucoDetector | ChessboardDetector | None" = None,
                 ) -> NDArray[np.float64]:
    """Corners of the board in one image.

    Parameters
    ----------
    image : ndarray, shape (h, w) or (h, w, 3), uint8
    board : ArucoBoard, CharucoBoard or ChessBoard
    detector : optional
        From :func:`make_detector`; made when omitted.

    Returns
    -------
    ndarray, shape (n_points, 2)
        Pixels in ``board.points_3d`` order; NaN for corners not found (an
        ArUco marker found twice, which a board with unique ids cannot
        produce, counts as not found).
    """
    if detector is None:
        detector = make_detector(board)
    if image.ndim == 3:
        image = cast(GreyImage, cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    return detector.detect(image)[0]


@dataclass(frozen=True, eq=False)
class BoardObservations:
    """Board corners seen by every camera of a rig over simultaneous frames.

    Attributes
    ----------
    names : tuple of str, length n_cams
    sizes : tuple of (width, height), length n_cams
        Image size of each camera, px.
    points : ndarray, shape (n_cams, n_frames, n_points, 2)
        Distorted pixels, NaN where not seen.
    frame_numbers : ndarray, shape (n_frames,)
        Source frame index of each row (``every`` k-th frame of the inputs).
    mirrored : ndarray of bool, shape (n_cams, n_frames), optional
        Views in which the board was found mirrored.
    detectors : ndarray of str, shape (n_cams, n_frames), optional
        Which detector found each view ("sb", "classic", "aruco", "charuco";
        "" where none did).
    notes : ndarray of str, shape (n_cams, n_frames), optional
        Per view, a corner order corrected or why a found board was rejected.
    sources : tuple of tuple of str, optional
        Per camera, the image file of each row (image folders; empty for a video).
    """

    names: tuple[str, ...]
    sizes: tuple[tuple[float, float], ...]
    points: NDArray[np.float64]
    frame_numbers: NDArray[np.int64]
    mirrored: NDArray[np.bool_] | None = None
    detectors: NDArray[np.str_] | None = None
    notes: NDArray[np.str_] | None = None
    sources: tuple[tuple[str, ...], ...] = ()

    @property
    def n_cams(self) -> int:
        return self.points.shape[0]

    @property
    def n_frames(self) -> int:
        return self.points.shape[1]

    @property
    def seen(self) -> NDArray[np.bool_]:
        """True where a corner was detected, shape (n_cams, n_frames, n_points)."""
        return np.all(np.isfinite(self.points), axis=-1)


def camera_frames(path: StrPath, *, every: int = 1) -> Iterator[tuple[int, GreyImage]]:
    """Grey frames of one camera input: a video file or a folder of images.

    Parameters
    ----------
    path : path
        Video (anything OpenCV opens) or a folder whose images, in sorted
        file-name order, are the frames.
    every : int
        Keep frames 0, every, 2 * every, ...

    Yields
    ------
    (int, ndarray of shape (h, w), uint8)
        Source frame index and image.
    """
    path = Path(path)
    if every < 1:
        raise InputError(f"every is {every} but must be >= 1")
    if path.is_dir():
        files = _image_files(path)
        if not files:
            raise InputError(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        for i in range(0, len(files), every):
            with quiet_native_stderr():
                img = cv2.imread(str(files[i]), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f"{files[i]}: not a readable image")
            yield i, cast(GreyImage, img)
        return
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    with quiet_native_stderr():
        cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: unreadable video (OpenCV cannot open it)")
        i = 0
        got_any = False
        while True:
            with quiet_native_stderr():
                ok = cap.grab()
            if not ok:
                break
            if i % every == 0:
                with quiet_native_stderr():
                    ok, frame = cap.retrieve()
                if not ok or frame is None:
                    raise InputError(f"{path}: unreadable video (frame {i} cannot be decoded)")
                got_any = True
                yield i, cast(GreyImage, frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
            i += 1
        if not got_any:
            raise InputError(f"{path}: unreadable video (no frame could be decoded)")
    finally:
        cap.release()


def _n_images(folder: StrPath) -> int:
    return sum(1 for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _frame_count(path: StrPath) -> int | None:
    """Frames in a video or image folder, for the progress bar (None when unknown)."""
    path = Path(path)
    if path.is_dir():
        return _n_images(path)
    with quiet_native_stderr():
        cap = cv2.VideoCapture(str(path))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    finally:
        cap.release()
    return n if n > 0 else None


def detect_inputs(paths: Iterable[StrPath], board: Board, *, every: int = 1,
                  refine: CornerRefinement = DEFAULT_REFINE, progress: bool = True) -> BoardObservations:
    """Detect the board in every camera input (one video or image folder per camera).

    Cameras are named by the file or folder name without extension. Frames are
    simultaneous by index, so every camera must give the same number of them
    (a folder missing one image would shift every later view): InputError
    names the cameras and their counts otherwise. A camera in which no frame
    shows the board (``board.min_view_points`` corners) is an InputError that
    names it and says what was searched for.

    Returns
    -------
    BoardObservations
    """
    from tqdm import tqdm

    inputs = [Path(p) for p in paths]
    # The file's stem, as ``sportspose detect`` matches trial videos to calibrated cameras.
    names = [p.stem if p.is_file() else p.name for p in inputs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"camera inputs must have distinct names; {', '.join(dup)} appear more than once")
    folders = {n: _n_images(p) for n, p in zip(names, inputs) if p.is_dir()}
    if len(set(folders.values())) > 1:   # before any detection: a quick, certain refusal
        raise InputError("image folders hold different numbers of images, but frames are simultaneous by index: "
                         + ", ".join(f"{n} {k}" for n, k in folders.items()))
    detector = make_detector(board, refine=refine)
    per_cam, flips, sizes, numbers = [], [], [], {}
    found_by, notes, sources = [], [], []
    for name, path in zip(names, inputs):
        rows, mirrored, size, by, why = [], [], None, [], []
        sources.append(tuple(p.name for p in _image_files(path)[::every]) if path.is_dir() else ())
        total = _frame_count(path)
        frames = camera_frames(path, every=every)
        bar = tqdm(frames, desc=f"detect {name}", unit="frame", total=None if total is None else -(-total // every),
                   disable=None if progress else True)
        for i, img in bar:
            h, w = img.shape[:2]
            if size is None:
                size = (float(w), float(h))
            elif size != (float(w), float(h)):
                raise InputError(f"{path}: frame {i} is {w}x{h} px but earlier frames are {size[0]:g}x{size[1]:g}")
            view = detector.detect_view(img)
            rows.append(view.points)
            mirrored.append(view.mirrored)
            by.append(view.detector)
            why.append(view.note)
            numbers[len(rows) - 1] = i
        per_cam.append(np.array(rows).reshape(len(rows), board.n_points, 2))
        flips.append(np.array(mirrored, bool))
        found_by.append(by)
        notes.append(why)
        sizes.append(size)
    lengths = {n: len(p) for n, p in zip(names, per_cam)}
    if len(set(lengths.values())) > 1:
        raise InputError("camera inputs give different numbers of frames, but frames are simultaneous by index: "
                         + ", ".join(f"{n} {k}" for n, k in lengths.items()) + f" (with every={every})")
    empty = [(n, p, len(c)) for n, p, c in zip(names, inputs, per_cam)
             if not (np.isfinite(c[..., 0]).sum(axis=1) >= board.min_view_points).any()]
    if empty:
        also = "; also mirrored" if not isinstance(board, ChessBoard) else ""
        # Boards found but refused (their corner order, a corner lost in refinement) are said as such.
        refused = {n: [w for w in notes[names.index(n)] if w] for n, _, _ in empty}
        rejected = "; ".join(f"camera {n}: {len(w)} found but rejected ({', '.join(sorted(set(w)))})"
                             for n, w in refused.items() if w)
        raise InputError("; ".join(f"camera {n} ({p}): no board in any of its {k} frames" for n, p, k in empty)
                         + f" (searched for a {board.describe()}, >= {board.min_view_points} corners per view, "
                           f"black on white and white on black{also})" + (f"; {rejected}" if rejected else ""))
    points = np.stack(per_cam)
    n = points.shape[1]
    # every camera gave a frame (else the checks above refused it), so every size is known
    known_sizes = cast("tuple[tuple[float, float], ...]", tuple(sizes))
    return BoardObservations(names=tuple(names), sizes=known_sizes, points=points,
                             frame_numbers=np.array([numbers[k] for k in range(n)]), mirrored=np.stack(flips),
                             detectors=np.array(found_by, dtype=str).reshape(points.shape[:2]),
                             notes=np.array(notes, dtype=str).reshape(points.shape[:2]), sources=tuple(sources))


def _image_files(folder: Path) -> list[Path]:
    """A folder's images in sorted file-name order (the frames of an image-folder camera)."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)

