"""The ArUco calibration board (BOARD.toml, FORMATS.md) as a frozen dataclass.

Board plane coordinates, in mm: x to the right, y down, z into the board, the
origin at the top-left corner of the printed sheet. A marker's four corners are
listed in ArUco order (top-left, top-right, bottom-right, bottom-left as printed),
so the detector's corner k of marker ``id`` is ``Board.corners_3d[i, k]``.
"""
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import EllipsisType
from typing import TYPE_CHECKING, Any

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

# Unit square in ArUco corner order: TL, TR, BR, BL (x right, y down).
_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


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


@dataclass(frozen=True, eq=False)
class Board:
    """A planar board of square ArUco markers.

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

    @property
    def n_markers(self) -> int:
        return len(self.ids)

    @property
    def n_points(self) -> int:
        """Number of marker corners, 4 per marker."""
        return 4 * len(self.ids)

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
    def center_3d(self) -> NDArray[np.float64]:
        """Centre of the printed sheet on the board plane, mm, shape (3,)."""
        return np.array([self.size_mm[0] / 2, self.size_mm[1] / 2, 0.0])

    def point_index(self, marker_id: int, corner: int) -> int:
        """Row of ``points_3d`` for corner ``corner`` (0-3) of marker ``marker_id``."""
        return 4 * self.ids.index(int(marker_id)) + int(corner)

    def aruco_dictionary(self) -> "cv2.aruco.Dictionary":
        return aruco_dictionary(self.dictionary)


def load_board(path: StrPath) -> Board:
    """Read a BOARD.toml; InputError names the file, the marker and the problem."""
    path = Path(path)
    return board_from_table(read_toml(path, "board file"), source=path)


def default_board() -> Board:
    """The paper's six-marker board shipped with sportspose (protocols/data/board_default.toml)."""
    ref = resources.files("sportspose.protocols") / "data" / "board_default.toml"
    with resources.as_file(ref) as path:
        return load_board(path)


def board_from_table(data: dict[str, Any], *, source: StrPath | None) -> Board:
    """A validated :class:`Board` from a parsed BOARD.toml table."""
    name = get_key(data, "dictionary", str, source=source)
    dictionary = aruco_dictionary(name) if name in aruco_dictionary_names() else None
    if dictionary is None:
        raise InputError(f"{source}: key 'dictionary' is {name!r}, not an OpenCV ArUco dictionary; "
                         f"expected one of {', '.join(aruco_dictionary_names())}")
    length = get_number(data, "marker_length_mm", source=source, lo=0.0, lo_open=True, hi=MAX_BOARD_MM)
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
            raise InputError(f"{source}: {where}.id is {mid} but {name} has ids 0..{n_codes - 1}")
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
    width, height = _mm_pair(data, "size_mm", source, "", "[width_mm, height_mm]", default=default_size)
    size = (width, height)
    if min(size) <= 0 or max(size) > MAX_BOARD_MM:
        raise InputError(f"{source}: key 'size_mm' is [{size[0]:g}, {size[1]:g}] but a board sheet is more "
                         f"than 0 and at most {MAX_BOARD_MM:g} mm on each side")
    if hi[0] > size[0] or hi[1] > size[1]:
        raise InputError(f"{source}: markers reach ({hi[0]:g}, {hi[1]:g}) mm, outside size_mm = [{size[0]:g}, {size[1]:g}]")
    corners.setflags(write=False)
    return Board(dictionary=name, marker_length_mm=length, ids=tuple(ids), corners_mm=corners,
                 size_mm=size, source=Path(source) if source is not None else None)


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
