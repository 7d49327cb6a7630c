"""The printable calibration board of each type: the sheet as an image at a given resolution.

The printable image has ``dpi / 25.4`` pixels per mm; pixel (i, j) covers the
sheet's mm [j, j + 1) / px_per_mm x [i, i + 1) / px_per_mm from its top-left
corner, which lies at ``board.sheet_origin_mm`` on the board plane. Markers are
drawn by ``cv2.aruco.generateImageMarker``; a ChArUco board's squares and markers
are placed where OpenCV's ``CharucoBoard`` puts them (its legacy layout too), and
its black squares are those without a marker. Views of the board through a
camera, for tests with known truth, are in :mod:`sportspose.qa.synth.board_views`.
"""

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.board import AnyBoard, ArucoBoard, CharucoBoard, ChessBoard
from sportspose.protocols.errors import InputError

MM_PER_INCH = 25.4
# Largest image rendered (one byte per pixel, plus the encoder's copy): an A0 sheet at 300 dpi is 139 Mpx.
MAX_PIXELS = 250_000_000


def opencv_charuco_board(board: CharucoBoard) -> cv2.aruco.CharucoBoard:
    """The ``cv2.aruco.CharucoBoard`` of a :class:`CharucoBoard` (lengths in mm)."""
    cv_board = cv2.aruco.CharucoBoard((board.squares_x, board.squares_y), board.square_length_mm,
                                      board.marker_length_mm, board.aruco_dictionary())
    cv_board.setLegacyPattern(bool(board.legacy_pattern))
    return cv_board


def board_image(board: AnyBoard, *, px_per_mm: float, white: int = 255,
                black: int = 0) -> NDArray[np.uint8]:
    """The board sheet as an image.

    Parameters
    ----------
    board : ArucoBoard, CharucoBoard or ChessBoard
    px_per_mm : float
        Resolution; pixel (i, j) covers sheet mm [j, j+1) / px_per_mm x [i, i+1) / px_per_mm.
    white, black : int
        Grey levels of paper and ink (swapped for a board printed ``inverted``).

    Returns
    -------
    ndarray, shape (height_px, width_px), uint8
    """
    if not 0 < px_per_mm < float("inf"):
        raise InputError(f"px_per_mm is {px_per_mm} but must be a positive number")
    if getattr(board, "inverted", False):
        white, black = black, white
    w = int(round(board.size_mm[0] * px_per_mm))
    h = int(round(board.size_mm[1] * px_per_mm))
    if w * h > MAX_PIXELS:
        dpi = px_per_mm * MM_PER_INCH
        most = int(dpi * np.sqrt(MAX_PIXELS / (w * h)))
        raise InputError(f"the {board.size_mm[0]:g} x {board.size_mm[1]:g} mm board at {dpi:g} dpi is {w} x {h} px "
                         f"({w * h / 1e6:.0f} Mpx); sportspose renders at most {MAX_PIXELS / 1e6:.0f} Mpx: "
                         f"use at most {most} dpi")
    img = np.full((h, w), white, np.uint8)
    x0, y0 = board.sheet_origin_mm

    def px(v: float, origin: float) -> int:
        return int(round((v - origin) * px_per_mm))

    def fill(x: float, y: float, side_mm: float, value: int) -> None:
        img[px(y, y0):px(y + side_mm, y0), px(x, x0):px(x + side_mm, x0)] = value

    if isinstance(board, ChessBoard):
        s = board.square_length_mm
        for j in range(board.inner_corners_y + 1):
            for i in range(board.inner_corners_x + 1):
                if (i + j) % 2 == 1:  # the top-left square is white
                    fill(i * s, j * s, s, black)
        return img
    if isinstance(board, CharucoBoard):
        s = board.square_length_mm
        cv_board = opencv_charuco_board(board)
        tops = np.array(cv_board.getObjPoints())[:, 0, :2]                   # top-left corner of each marker
        with_marker = {(int((x + 1e-6) // s), int((y + 1e-6) // s)) for x, y in tops}
        for j in range(board.squares_y):
            for i in range(board.squares_x):
                if (i, j) not in with_marker:
                    fill(i * s, j * s, s, black)
        markers = zip(np.asarray(cv_board.getIds()).ravel().tolist(), tops)
    elif isinstance(board, ArucoBoard):
        markers = zip(board.ids, board.corners_mm)
    else:
        raise InputError(f"cannot draw a board of type {getattr(board, 'type', type(board).__name__)!r}")
    dictionary = board.aruco_dictionary()
    side = int(round(board.marker_length_mm * px_per_mm))
    n_bits = dictionary.markerSize + 2
    if side < n_bits:
        raise InputError(f"{px_per_mm * MM_PER_INCH:.0f} dpi gives {side} px per marker, fewer than its {n_bits} cells")
    for mid, (x, y) in markers:
        marker = cv2.aruco.generateImageMarker(dictionary, int(mid), side, borderBits=1)
        c, r = px(x, x0), px(y, y0)
        img[r:r + side, c:c + side] = np.where(marker > 127, white, black).astype(np.uint8)
    return img


def _bottom_margin_mm(board: AnyBoard) -> float:
    if isinstance(board, ArucoBoard):
        return min(board.size_mm[1] - (board.corners_mm[:, 1].max() + board.marker_length_mm),
                   board.corners_mm[:, 1].min())
    return board.margin_mm


def _caption(board: AnyBoard, dpi: float) -> str:
    if isinstance(board, ArucoBoard):
        what = (f"{board.dictionary}  ids {', '.join(map(str, board.ids))}  marker {board.marker_length_mm:g} mm")
    elif isinstance(board, CharucoBoard):
        what = (f"ChArUco {board.squares_x} x {board.squares_y}  {board.dictionary}  square {board.square_length_mm:g} mm"
                f"  marker {board.marker_length_mm:g} mm" + ("  inverted" if board.inverted else ""))
    else:
        what = f"chessboard {board.inner_corners_x} x {board.inner_corners_y} inner corners  square {board.square_length_mm:g} mm"
    return f"{what}  sheet {board.size_mm[0]:g} x {board.size_mm[1]:g} mm  print at 100 % ({dpi:g} dpi)"


def board_print_image(board: AnyBoard, *, dpi: float = 300,
                      label: bool = True) -> NDArray[np.uint8]:
    """The sheet to print at 100 % scale, ``dpi`` pixels per inch, with an optional caption.

    Returns
    -------
    ndarray, shape (height_px, width_px), uint8
    """
    if not dpi > 0:
        raise InputError(f"dpi is {dpi} but must be positive")
    ppm = dpi / MM_PER_INCH
    img = board_image(board, px_per_mm=ppm)
    margin_mm = _bottom_margin_mm(board)
    if label and margin_mm >= 8:
        text = _caption(board, dpi)
        scale = 0.35 * margin_mm * ppm / 30.0
        thick = max(1, int(round(scale * 1.5)))
        width = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)[0][0]
        scale *= min(1.0, 0.9 * img.shape[1] / width)
        y = int(round((board.size_mm[1] - 0.3 * margin_mm) * ppm))
        ink = 160 if getattr(board, "inverted", False) else 96
        cv2.putText(img, text, (int(round(0.5 * margin_mm * ppm)), y), cv2.FONT_HERSHEY_SIMPLEX,
                    scale, ink, thick, cv2.LINE_AA)
    return img
