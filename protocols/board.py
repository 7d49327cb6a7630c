"""Calibration boards (BOARD.toml, FORMATS.md) as frozen dataclasses: ArUco, ChArUco, chessboard.

Board plane coordinates, in mm: x to the right, y down, z into the board. Every
board has ``points_3d`` (n_points, 3), the corners a detector reports, in a fixed
order, with z = 0; a view of the board is those points' pixels, NaN where unseen.

- ``type = "aruco"`` (the default when ``type`` is absent): square markers at
  given places, the paper's six-marker board. Origin at the top-left corner of
  the printed sheet. A marker's four corners are listed in ArUco order
  (top-left, top-right, bottom-right, bottom-left as printed), so corner k of
  marker ``id`` is ``corners_3d[i, k]``.
- ``type = "charuco"``: OpenCV's ``CharucoBoard((squares_x, squares_y), ...)``,
  origin at the top-left corner of the square grid (OpenCV's); the points are the
  inner chessboard corners, row by row (x fastest), as OpenCV numbers them:
  corner ``j * (squares_x - 1) + i`` lies at ``((i + 1) s, (j + 1) s)``.
- ``type = "chessboard"``: ``inner_corners_x`` x ``inner_corners_y`` inner
  corners, origin at the top-left corner of the square grid, in the order of
  ``cv2.findChessboardCornersSB``; the top-left square is white (that order starts
  at the inner corner next to it).
"""
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import EllipsisType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeAlias

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.errors import InputError, check_number
from sportspose.protocols.files import StrPath
from sportspose.protocols.tomlfile import get_key, get_number, read_toml

if TYPE_CHECKING:  # cv2 is imported where a dictionary is needed, not with the vocabulary
    import cv2

# Largest board sheet side, mm: larger than any printed or milled calibration board,
# small enough that rendering it stays within memory (the render is also bounded in pixels).
MAX_BOARD_MM = 5000.0

BOARD_TYPES = ("aruco", "charuco", "chessboard")

# Unit square in ArUco corner order: TL, TR, BR, BL (x right, y down).
_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])

# Keys each board type reads ("type" is allowed everywhere).
_KEYS: dict[str, tuple[str, ...]] = {
    "aruco": ("dictionary", "marker_length_mm", "marker", "size_mm"),
    "charuco": ("dictionary", "squares_x", "squares_y", "square_length_mm", "marker_length_mm", "inverted",
                "legacy_pattern"),
    "chessboard": ("inner_corners_x", "inner_corners_y", "square_length_mm"),
}
# Fewest corners in a view for it to count, per type (ChArUco: partial views with >= 6 corners).
MIN_CHARUCO_CORNERS = 6


def aruco_dictionary_names() -> tuple[str, ...]:
    """Names of the predefined OpenCV ArUco dictionaries (``DICT_4X4_50``...)."""
    import cv2

    return tuple(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))


def aruco_dictionary(name: str) -> "cv2.aruco.Dictionary":
    """The ``cv2.aruco.Dictionary`` called ``name``; InputError lists the known names."""
    import cv2

    if name not in aruco_dictionary_names():
        raise InputError(f"unknown ArUco dictionary {name!r}; expected one of {', '.join(aruco_dictionary_names())}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


class Board(Protocol):
    """What every board type has: its corners on the board plane and its printed sheet.

    ``points_3d`` (n_points, 3) in detector order, ``size_mm`` (sheet width,
    height), ``sheet_origin_mm`` (board-plane position of the sheet's top-left
    corner), ``min_view_points`` (fewest corners a view needs to count),
    ``half_turn_symmetric`` (its corners cannot be told apart after a 180 deg
    turn) and ``describe()`` (what a detector searches for, in words).
    """

    type: ClassVar[str]

    @property
    def source(self) -> Path | None: ...

    @property
    def points_3d(self) -> NDArray[np.float64]: ...

    @property
    def n_points(self) -> int: ...

    @property
    def size_mm(self) -> tuple[float, float]: ...

    @property
    def sheet_origin_mm(self) -> tuple[float, float]: ...

    @property
    def center_3d(self) -> NDArray[np.float64]: ...

    @property
    def min_view_points(self) -> int: ...

    @property
    def half_turn_symmetric(self) -> bool: ...

    def describe(self) -> str: ...


def _sheet_center(origin: tuple[float, float], size: tuple[float, float]) -> NDArray[np.float64]:
    """Centre of the printed sheet on the board plane, mm, shape (3,)."""
    return np.array([origin[0] + size[0] / 2, origin[1] + size[1] / 2, 0.0])


def _grid(nx: int, ny: int, square: float) -> NDArray[np.float64]:
    """Inner corners ((i + 1) s, (j + 1) s, 0) of an nx x ny grid, row by row (x fastest), shape (nx ny, 3)."""
    j, i = np.mgrid[1:ny + 1, 1:nx + 1]
    return np.column_stack([i.ravel() * square, j.ravel() * square, np.zeros(i.size)])


class _WithMarkers:
    """Boards that carry ArUco markers of the OpenCV dictionary named ``dictionary``."""

    dictionary: str

    def aruco_dictionary(self) -> "cv2.aruco.Dictionary":
        return aruco_dictionary(self.dictionary)


@dataclass(frozen=True, eq=False)
class ArucoBoard(_WithMarkers):
    """A planar board of square ArUco markers (the paper's board).

    Attributes
    ----------
    dictionary : str
        OpenCV ArUco dictionary name.
    marker_length_mm : float
        Side of every marker, black border included.
    ids : tuple of int, length n_markers
    corners_mm : ndarray, shape (n_markers, 2)
        Top-left corner of each marker on the board plane, mm.
    size_mm : tuple of float
        (width, height) of the printed sheet, mm.
    source : Path or None
    """

    dictionary: str
    marker_length_mm: float
    ids: tuple[int, ...]
    corners_mm: NDArray[np.float64]
    size_mm: tuple[float, float]
    source: Path | None = None

    type: ClassVar[str] = "aruco"
    half_turn_symmetric: ClassVar[bool] = False

    @property
    def sheet_origin_mm(self) -> tuple[float, float]:
        return (0.0, 0.0)

    @property
    def n_markers(self) -> int:
        return len(self.ids)

    @property
    def n_points(self) -> int:
        """Number of marker corners, 4 per marker."""
        return 4 * len(self.ids)

    @property
    def center_3d(self) -> NDArray[np.float64]:
        """Centre of the printed sheet on the board plane, mm, shape (3,)."""
        return _sheet_center(self.sheet_origin_mm, self.size_mm)

    @property
    def corners_3d(self) -> NDArray[np.float64]:
        """Marker corners on the board plane, mm, shape (n_markers, 4, 3); z = 0."""
        xy = self.corners_mm[:, None, :] + self.marker_length_mm * _SQUARE[None]
        return np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=-1)

    @property
    def points_3d(self) -> NDArray[np.float64]:
        """All marker corners, shape (n_points, 3), marker-major in ``ids`` order."""
        return self.corners_3d.reshape(-1, 3)

    @property
    def min_view_points(self) -> int:
        """Two whole markers (8 corners), or all of a one-marker board."""
        return min(8, self.n_points)

    def point_index(self, marker_id: int, corner: int) -> int:
        """Row of ``points_3d`` for corner ``corner`` (0-3) of marker ``marker_id``."""
        return 4 * self.ids.index(int(marker_id)) + int(corner)

    def describe(self) -> str:
        return (f"ArUco board of {self.n_markers} {self.dictionary} markers (ids {', '.join(map(str, self.ids))}) "
                f"of {self.marker_length_mm:g} mm")


@dataclass(frozen=True, eq=False)
class CharucoBoard(_WithMarkers):
    """OpenCV's ChArUco board: a chessboard with ArUco markers in its white squares.

    Attributes
    ----------
    dictionary : str
    squares_x, squares_y : int
        Squares along x (columns) and y (rows).
    square_length_mm, marker_length_mm : float
    inverted : bool
        Printed white on black (detected on the inverted image).
    legacy_pattern : bool
        OpenCV's layout before 4.6 (differs only for an even number of rows).
    source : Path or None
    """

    dictionary: str
    squares_x: int
    squares_y: int
    square_length_mm: float
    marker_length_mm: float
    inverted: bool = False
    legacy_pattern: bool = False
    source: Path | None = None

    type: ClassVar[str] = "charuco"
    half_turn_symmetric: ClassVar[bool] = False

    @property
    def n_markers(self) -> int:
        """Markers on the board, ids 0 .. n_markers - 1 (one in every other square)."""
        return self.squares_x * self.squares_y // 2

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(range(self.n_markers))

    @property
    def points_3d(self) -> NDArray[np.float64]:
        """Inner chessboard corners, shape ((squares_x - 1) (squares_y - 1), 3), OpenCV's order."""
        return _grid(self.squares_x - 1, self.squares_y - 1, self.square_length_mm)

    @property
    def n_points(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def margin_mm(self) -> float:
        """White paper around the square grid on the printed sheet (half a square)."""
        return 0.5 * self.square_length_mm

    @property
    def sheet_origin_mm(self) -> tuple[float, float]:
        return (-self.margin_mm, -self.margin_mm)

    @property
    def size_mm(self) -> tuple[float, float]:
        m = 2 * self.margin_mm
        return (self.squares_x * self.square_length_mm + m, self.squares_y * self.square_length_mm + m)

    @property
    def center_3d(self) -> NDArray[np.float64]:
        return _sheet_center(self.sheet_origin_mm, self.size_mm)

    @property
    def min_view_points(self) -> int:
        return min(MIN_CHARUCO_CORNERS, self.n_points)

    def describe(self) -> str:
        extra = ", printed inverted" if self.inverted else ""
        extra += ", legacy pattern" if self.legacy_pattern else ""
        return (f"ChArUco board of {self.squares_x} x {self.squares_y} squares of {self.square_length_mm:g} mm with "
                f"{self.dictionary} markers of {self.marker_length_mm:g} mm{extra}")


@dataclass(frozen=True, eq=False)
class ChessBoard:
    """A plain chessboard, found by ``cv2.findChessboardCornersSB``.

    Attributes
    ----------
    inner_corners_x, inner_corners_y : int
        Inner corners along x and y (squares: one more each way).
    square_length_mm : float
    source : Path or None
    """

    inner_corners_x: int
    inner_corners_y: int
    square_length_mm: float
    source: Path | None = None

    type: ClassVar[str] = "chessboard"

    @property
    def points_3d(self) -> NDArray[np.float64]:
        """Inner corners, shape (inner_corners_x * inner_corners_y, 3), row by row (x fastest)."""
        return _grid(self.inner_corners_x, self.inner_corners_y, self.square_length_mm)

    @property
    def n_points(self) -> int:
        return self.inner_corners_x * self.inner_corners_y

    @property
    def margin_mm(self) -> float:
        """White paper around the squares: one square, the quiet zone the detector needs."""
        return self.square_length_mm

    @property
    def sheet_origin_mm(self) -> tuple[float, float]:
        return (-self.margin_mm, -self.margin_mm)

    @property
    def size_mm(self) -> tuple[float, float]:
        m = 2 * self.margin_mm
        return ((self.inner_corners_x + 1) * self.square_length_mm + m,
                (self.inner_corners_y + 1) * self.square_length_mm + m)

    @property
    def center_3d(self) -> NDArray[np.float64]:
        return _sheet_center(self.sheet_origin_mm, self.size_mm)

    @property
    def min_view_points(self) -> int:
        """The detector finds every corner or none."""
        return self.n_points

    @property
    def half_turn_symmetric(self) -> bool:
        """An even total of inner corners (8 x 6, 7 x 7): its two halves have the same colours."""
        return (self.inner_corners_x + self.inner_corners_y) % 2 == 0

    def describe(self) -> str:
        return (f"chessboard of {self.inner_corners_x} x {self.inner_corners_y} inner corners, "
                f"{self.square_length_mm:g} mm squares")


# The board types BOARD.toml can hold (what the loaders return; code that dispatches on the type takes it).
AnyBoard: TypeAlias = "ArucoBoard | CharucoBoard | ChessBoard"


def load_board(path: StrPath) -> AnyBoard:
    """Read a BOARD.toml; InputError names the file, the key or marker and the problem."""
    path = Path(path)
    return board_from_table(read_toml(path, "board file"), source=path)


def default_board() -> AnyBoard:
    """The paper's six-marker board shipped with sportspose (protocols/data/board_default.toml)."""
    ref = resources.files("sportspose.protocols") / "data" / "board_default.toml"
    with resources.as_file(ref) as path:
        return load_board(path)


def board_from_table(data: dict[str, Any], *, source: StrPath | None) -> AnyBoard:
    """A validated board of the table's ``type`` from a parsed BOARD.toml.

    Without ``type``, the type whose keys hold every key of the table (when
    exactly one does; "aruco" when several do, as before types were inferred).
    caliscope's own ``charuco.toml`` (``columns``, ``rows``,
    ``square_size_override_cm``, ``aruco_scale``...) is read as the ChArUco
    board it describes (:mod:`sportspose.protocols.board_caliscope`).
    """
    if "type" not in data:
        from sportspose.protocols.board_caliscope import is_caliscope_board, table_from_caliscope

        keys = set(data)
        fits = [t for t in BOARD_TYPES if keys <= set(_KEYS[t])]
        if is_caliscope_board(data):
            return _charuco_from_table(table_from_caliscope(data, source), source, Path(source) if source else None)
        if len(fits) == 1:
            data = {**data, "type": fits[0]}
    kind = get_key(data, "type", str, source=source, default="aruco")
    if kind not in BOARD_TYPES:
        raise InputError(f"{source}: key 'type' is {kind!r} but expected one of {', '.join(BOARD_TYPES)}")
    allowed = set(_KEYS[kind]) | {"type"}
    for key in data:
        if key not in allowed:
            owner = [t for t in BOARD_TYPES if key in _KEYS[t]]
            why = (f"it belongs to {' and '.join(owner)} boards" if owner else "it is not a board key")
            raise InputError(f"{source}: key '{key}' does not fit a board of type {kind!r} ({why}); "
                             f"a {kind} board has keys {', '.join(_KEYS[kind])}")
    source_path = Path(source) if source is not None else None
    if kind == "charuco":
        return _charuco_from_table(data, source, source_path)
    if kind == "chessboard":
        return _chessboard_from_table(data, source, source_path)
    return _aruco_from_table(data, source, source_path)


def _larger_dictionary(name: str, n_ids: int) -> str:
    """Advice naming the smallest predefined dictionary of the same marker size that holds ``n_ids`` ids."""
    import cv2

    prefix = name.rsplit("_", 1)[0]                               # DICT_4X4_50 -> DICT_4X4
    same = []
    for other in aruco_dictionary_names():
        if other.rsplit("_", 1)[0] == prefix and other.rsplit("_", 1)[1].isdigit():
            size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, other)).bytesList.shape[0]
            if size >= n_ids:
                same.append((size, other))
    if same:
        return f"use {min(same)[1]} (the same {prefix[5:]} markers, {min(same)[0]} ids), and print the board with it"
    return f"use a dictionary with at least {n_ids} ids (e.g. DICT_6X6_1000 or DICT_APRILTAG_36h11)"


def _dictionary(data: dict[str, Any], source: StrPath | None) -> tuple[str, "cv2.aruco.Dictionary"]:
    name = get_key(data, "dictionary", str, source=source)
    if name not in aruco_dictionary_names():
        raise InputError(f"{source}: key 'dictionary' is {name!r}, not an OpenCV ArUco dictionary; "
                         f"expected one of {', '.join(aruco_dictionary_names())}")
    return name, aruco_dictionary(name)


def _length(data: dict[str, Any], key: str, source: StrPath | None) -> float:
    return float(get_number(data, key, source=source, lo=0.0, lo_open=True, hi=MAX_BOARD_MM))


# More squares or corners than any printable board has (and a bound on the arrays they make).
MAX_SQUARES = 200


def _count(data: dict[str, Any], key: str, source: StrPath | None, *, least: int, most: int = MAX_SQUARES) -> int:
    return int(get_number(data, key, source=source, lo=least, hi=most, integer=True))


def _charuco_from_table(data: dict[str, Any], source: StrPath | None, source_path: Path | None) -> CharucoBoard:
    name, dictionary = _dictionary(data, source)
    sx = _count(data, "squares_x", source, least=2)
    sy = _count(data, "squares_y", source, least=2)
    square = _length(data, "square_length_mm", source)
    marker = _length(data, "marker_length_mm", source)
    if marker >= square:
        raise InputError(f"{source}: marker_length_mm = {marker:g} is not smaller than square_length_mm = {square:g}: "
                         "each marker must fit inside its white square")
    inverted = get_key(data, "inverted", bool, source=source, default=False)
    legacy = get_key(data, "legacy_pattern", bool, source=source, default=False)
    _check_sheet(max(sx, sy) * square + square, source)
    n_corners = (sx - 1) * (sy - 1)
    if n_corners < MIN_CHARUCO_CORNERS:
        raise InputError(f"{source}: {sx} x {sy} squares have {n_corners} inner corners, too few: a view needs "
                         f">= {MIN_CHARUCO_CORNERS} (use at least 3 x 4 squares)")
    n_markers = sx * sy // 2
    n_codes = dictionary.bytesList.shape[0]
    if n_markers > n_codes:
        raise InputError(f"{source}: {sx} x {sy} squares hold {n_markers} markers (ids 0..{n_markers - 1}) but "
                         f"{name} cannot hold them: it has only {n_codes} ids (0..{n_codes - 1}); "
                         f"{_larger_dictionary(name, n_markers)}")
    return CharucoBoard(dictionary=name, squares_x=sx, squares_y=sy, square_length_mm=square, marker_length_mm=marker,
                        inverted=inverted, legacy_pattern=legacy, source=source_path)


def _chessboard_from_table(data: dict[str, Any], source: StrPath | None, source_path: Path | None) -> ChessBoard:
    nx = _count(data, "inner_corners_x", source, least=3)
    ny = _count(data, "inner_corners_y", source, least=3)
    square = _length(data, "square_length_mm", source)
    _check_sheet((max(nx, ny) + 3) * square, source)
    return ChessBoard(inner_corners_x=nx, inner_corners_y=ny, square_length_mm=square, source=source_path)


def _aruco_from_table(data: dict[str, Any], source: StrPath | None, source_path: Path | None) -> ArucoBoard:
    name, dictionary = _dictionary(data, source)
    length = _length(data, "marker_length_mm", source)
    markers = get_key(data, "marker", list, source=source)
    if not markers:
        raise InputError(f"{source}: no [[marker]] entries")
    ids: list[int] = []
    rows: list[list[float]] = []
    n_codes = dictionary.bytesList.shape[0]
    for i, m in enumerate(markers):
        where = f"marker[{i}]"
        if not isinstance(m, dict):
            raise InputError(f"{source}: {where} is not a table")
        mid = get_key(m, "id", int, source=source, where=where)
        if not 0 <= mid < n_codes:
            raise InputError(f"{source}: {where}.id is {mid} but {name} cannot hold it: it has ids 0..{n_codes - 1}"
                             + (f"; {_larger_dictionary(name, mid + 1)}" if mid >= n_codes else ""))
        ids.append(mid)
        rows.append(_mm_pair(m, "corner_mm", source, where, "[x_mm, y_mm]"))
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise InputError(f"{source}: marker ids {', '.join(map(str, dup))} appear more than once")
    corners = np.array(rows, dtype=np.float64)
    _check_overlap(ids, corners, length, source)
    lo, hi = corners.min(axis=0), corners.max(axis=0) + length
    if (lo < 0).any():
        raise InputError(f"{source}: marker corners must be >= 0 mm (origin at the board's top-left), got min {lo.tolist()}")
    default_size = [float(hi[0] + lo[0]), float(hi[1] + lo[1])]  # same margin right/bottom as left/top
    w, h = _mm_pair(data, "size_mm", source, "", "[width_mm, height_mm]", default=default_size)
    size = (w, h)
    if min(size) <= 0 or max(size) > MAX_BOARD_MM:
        raise InputError(f"{source}: key 'size_mm' is [{size[0]:g}, {size[1]:g}] but a board sheet is more "
                         f"than 0 and at most {MAX_BOARD_MM:g} mm on each side")
    if hi[0] > size[0] or hi[1] > size[1]:
        raise InputError(f"{source}: markers reach ({hi[0]:g}, {hi[1]:g}) mm, outside size_mm = [{size[0]:g}, {size[1]:g}]")
    corners.setflags(write=False)
    return ArucoBoard(dictionary=name, marker_length_mm=length, ids=tuple(ids), corners_mm=corners,
                      size_mm=size, source=source_path)


def _check_sheet(side_mm: float, source: StrPath | None) -> None:
    """A ChArUco or chess board whose printed sheet would exceed MAX_BOARD_MM on a side is refused."""
    if side_mm > MAX_BOARD_MM:
        raise InputError(f"{source}: the board's sheet would be {side_mm:g} mm on its long side, but a board sheet is "
                         f"at most {MAX_BOARD_MM:g} mm on each side")


def _mm_pair(table: Mapping[str, Any], key: str, source: StrPath | None, where: str, form: str,
             default: list[float] | EllipsisType = ...) -> list[float]:
    """Two finite numbers in [0, MAX_BOARD_MM] (mm on the board plane)."""
    label = f"{where}.{key}" if where else f"key '{key}'"
    pair = get_key(table, key, list, source=source, where=where, default=default)
    if len(pair) != 2:
        raise InputError(f"{source}: {label} is {pair!r} but expected {form}")
    return [check_number(f"{label}[{i}]", v, lo=0.0, hi=MAX_BOARD_MM, source=source) for i, v in enumerate(pair)]


def _check_overlap(ids: list[int], corners: NDArray[np.float64], length: float, source: StrPath | None) -> None:
    """Squares [x, x+L) x [y, y+L) must not share any area (touching edges is allowed)."""
    d = np.abs(corners[:, None, :] - corners[None, :, :])
    overlap: NDArray[np.bool_] = np.all(d < length - 1e-9, axis=-1)
    np.fill_diagonal(overlap, False)
    i, j = np.nonzero(np.triu(overlap))
    if i.size:
        pairs = "; ".join(f"{ids[a]} at {corners[a].tolist()} and {ids[b]} at {corners[b].tolist()}" for a, b in zip(i, j))
        raise InputError(f"{source}: markers overlap ({length:g} mm squares): {pairs}")
