"""Board files users already have: caliscope's charuco.toml as it is, and the type inferred from the keys."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from sportspose.pipeline.calibration.board_detection import detect_board
from sportspose.protocols.board import ArucoBoard, CharucoBoard, ChessBoard, board_from_table, load_board
from sportspose.protocols.errors import InputError

DATA = Path(__file__).parent / "data" / "caliscope_charuco"


def test_caliscopes_own_board_file_is_read_as_it_is():
    """columns x rows squares, square_size_override_cm, aruco_scale of a square, inverted: our BOARD.toml's board."""
    theirs = load_board(DATA / "charuco.toml")
    ours = load_board(DATA / "BOARD.toml")
    assert isinstance(theirs, CharucoBoard)
    for key in ("dictionary", "squares_x", "squares_y", "square_length_mm", "marker_length_mm", "inverted",
                "legacy_pattern"):
        assert getattr(theirs, key) == pytest.approx(getattr(ours, key)), key
    # and it finds the same corners in a real frame
    img = cv2.imread(str(DATA / "frames" / "cam_0_028.png"), cv2.IMREAD_GRAYSCALE)
    a, b = detect_board(img, theirs), detect_board(img, ours)
    assert np.isfinite(a).all() and np.array_equal(a, b, equal_nan=True)


def test_caliscope_board_without_the_override_is_sized_from_the_sheet():
    # 8.5 x 11 inch, 4 x 5 squares: the square is min(8.5 / 4, 11 / 5) inch = 2.125 in = 53.975 mm.
    b = board_from_table({"columns": 4, "rows": 5, "board_width": 8.5, "board_height": 11.0, "units": "inch",
                          "aruco_scale": 0.5, "dictionary": "DICT_4X4_50"}, source="c.toml")
    assert isinstance(b, CharucoBoard) and b.square_length_mm == pytest.approx(53.975)
    assert b.marker_length_mm == pytest.approx(0.5 * 53.975) and not b.inverted
    with pytest.raises(InputError, match=r"c.toml: key 'units' is 'furlong' but expected one of inch"):
        board_from_table({"columns": 4, "rows": 5, "board_width": 8.5, "board_height": 11.0, "units": "furlong"},
                         source="c.toml")


def test_type_is_inferred_when_the_keys_fit_one_type():
    chess = board_from_table({"inner_corners_x": 9, "inner_corners_y": 6, "square_length_mm": 25.0}, source="a.toml")
    assert isinstance(chess, ChessBoard)
    charuco = board_from_table({"dictionary": "DICT_4X4_50", "squares_x": 5, "squares_y": 7, "square_length_mm": 40.0,
                                "marker_length_mm": 30.0}, source="a.toml")
    assert isinstance(charuco, CharucoBoard)
    aruco = board_from_table({"dictionary": "DICT_4X4_50", "marker_length_mm": 100.0,
                              "marker": [{"id": 0, "corner_mm": [10.0, 10.0]}]}, source="a.toml")
    assert isinstance(aruco, ArucoBoard)
    # keys of two types at once still say which key does not fit the default
    with pytest.raises(InputError, match=r"key 'inner_corners_x' does not fit a board of type 'aruco'"):
        board_from_table({"dictionary": "DICT_4X4_50", "inner_corners_x": 9}, source="a.toml")


@pytest.mark.parametrize(("table", "message"), [
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "squares_x": 12, "squares_y": 10, "square_length_mm": 50.0,
      "marker_length_mm": 40.0},
     r"12 x 10 squares hold 60 markers \(ids 0..59\) but DICT_4X4_50 cannot hold them: it has only 50 ids \(0..49\); "
     r"use DICT_4X4_100 \(the same 4X4 markers, 100 ids\)"),
    ({"columns": 12, "rows": 10, "square_size_override_cm": 5.0, "dictionary": "DICT_4X4_50"},
     r"DICT_4X4_50 cannot hold them: it has only 50 ids"),
    ({"dictionary": "DICT_5X5_50", "marker_length_mm": 40.0, "marker": [{"id": 70, "corner_mm": [0.0, 0.0]}]},
     r"marker\[0\].id is 70 but DICT_5X5_50 cannot hold it: it has ids 0..49; use DICT_5X5_100"),
])
def test_a_dictionary_that_cannot_hold_the_ids_is_named(table, message):
    with pytest.raises(InputError, match=message):
        board_from_table(table, source="b.toml")


def test_board_command_warns_of_a_symmetric_chessboard(tmp_path, capsys):
    from sportspose.qa.cli import main

    for nx, ny, warned in ((8, 6, True), (7, 7, True), (9, 6, False)):
        src = tmp_path / f"c{nx}{ny}.toml"
        src.write_text(f'type = "chessboard"\ninner_corners_x = {nx}\ninner_corners_y = {ny}\nsquare_length_mm = 20.0\n')
        assert main(["board", "--board", str(src), "--out", str(tmp_path / f"c{nx}{ny}.png"), "--dpi", "20"]) == 0
        err = capsys.readouterr().err
        assert ("looks the same turned by 180 deg" in err and "asymmetric board" in err) == warned
