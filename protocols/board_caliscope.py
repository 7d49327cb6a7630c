"""caliscope's own board file (``charuco.toml``) as sportspose's ChArUco BOARD.toml table.

caliscope (mprib/caliscope) writes its ChArUco board as ``columns``, ``rows``,
``board_width``, ``board_height``, ``units``, ``aruco_scale``,
``square_size_override_cm``, ``inverted`` and ``dictionary``; a file of those
keys alone, without ``type``, is read as the board it describes (docs/boards.md).
"""
from typing import Any

from sportspose.protocols.board import MAX_BOARD_MM, MAX_SQUARES
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.tomlfile import get_key, get_number

# Every key caliscope writes in charuco.toml (and legacy_pattern, ours, which it may carry).
CALISCOPE_BOARD_KEYS = ("columns", "rows", "board_height", "board_width", "dictionary", "units", "aruco_scale",
                        "square_size_override_cm", "inverted", "legacy_pattern")
_UNIT_MM = {"inch": 25.4, "inches": 25.4, "in": 25.4, "cm": 10.0, "mm": 1.0, "m": 1000.0}


def is_caliscope_board(data: dict[str, Any]) -> bool:
    """A table of caliscope's keys alone, with its square counts."""
    return set(data) <= set(CALISCOPE_BOARD_KEYS) and "columns" in data and "rows" in data


def table_from_caliscope(data: dict[str, Any], source: StrPath | None) -> dict[str, Any]:
    """caliscope's charuco.toml as our ChArUco keys (FORMATS.md).

    caliscope's ``columns`` and ``rows`` count squares (our ``squares_x``,
    ``squares_y``); the square side is ``square_size_override_cm`` when given,
    else the largest that fits ``board_width`` x ``board_height`` (in
    ``units``, inch by default, as caliscope sizes its printout); the marker is
    ``aruco_scale`` of the square; ``inverted`` means printed white on black.
    """
    cols = int(get_number(data, "columns", source=source, lo=2, hi=MAX_SQUARES, integer=True))
    rows = int(get_number(data, "rows", source=source, lo=2, hi=MAX_SQUARES, integer=True))
    if "square_size_override_cm" in data:
        square = 10.0 * float(get_number(data, "square_size_override_cm", source=source, lo=0.0, lo_open=True,
                                         hi=MAX_BOARD_MM / 10))
    else:
        units = get_key(data, "units", str, source=source, default="inch")
        if units not in _UNIT_MM:
            raise InputError(f"{source}: key 'units' is {units!r} but expected one of {', '.join(_UNIT_MM)}")
        w = float(get_number(data, "board_width", source=source, lo=0.0, lo_open=True, hi=MAX_BOARD_MM))
        h = float(get_number(data, "board_height", source=source, lo=0.0, lo_open=True, hi=MAX_BOARD_MM))
        square = _UNIT_MM[units] * min(w / cols, h / rows)
    scale = float(get_number(data, "aruco_scale", source=source, lo=0.0, lo_open=True, hi=1.0, default=0.75))
    return {"type": "charuco", "dictionary": get_key(data, "dictionary", str, source=source, default="DICT_4X4_50"),
            "squares_x": cols, "squares_y": rows, "square_length_mm": square, "marker_length_mm": scale * square,
            "inverted": get_key(data, "inverted", bool, source=source, default=False),
            "legacy_pattern": get_key(data, "legacy_pattern", bool, source=source, default=False)}
