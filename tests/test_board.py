"""BOARD.toml loading, validation and rendering for print."""
import numpy as np
import pytest

from sportspose.pipeline.calibration.board_detection import detect_board, make_detector
from sportspose.pipeline.calibration.board_print import board_image, board_print_image
from sportspose.protocols.board import default_board, load_board
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main

GOOD = """dictionary = "DICT_4X4_50"
marker_length_mm = 100.0
[[marker]]
id = 3
corner_mm = [10.0, 10.0]
[[marker]]
id = 7
corner_mm = [130.0, 10.0]
"""


def _write(tmp_path, text):
    p = tmp_path / "board.toml"
    p.write_text(text)
    return p


def test_default_board_is_the_papers_six_markers():
    b = default_board()
    assert b.n_markers == 6 and len(set(b.ids)) == 6
    assert b.points_3d.shape == (24, 3) and np.all(b.points_3d[:, 2] == 0)
    # ArUco corner order: top-left, top-right, bottom-right, bottom-left (x right, y down).
    L = b.marker_length_mm
    np.testing.assert_allclose(b.corners_3d[0, :, :2] - b.corners_mm[0], [[0, 0], [L, 0], [L, L], [0, L]])
    assert b.points_3d[:, 0].max() < b.size_mm[0] and b.points_3d[:, 1].max() < b.size_mm[1]


def test_load_board_with_default_size(tmp_path):
    b = load_board(_write(tmp_path, GOOD))
    assert b.ids == (3, 7)
    assert b.size_mm == (240.0, 120.0)  # right/bottom margins equal the left/top ones
    assert b.point_index(7, 2) == 6


@pytest.mark.parametrize("change, match", [
    (("DICT_4X4_50", "DICT_9X9_1"), r"key 'dictionary' is 'DICT_9X9_1', not an OpenCV ArUco dictionary"),
    (("[130.0, 10.0]", "[60.0, 50.0]"), r"markers overlap \(100 mm squares\): 3 at \[10.0, 10.0\] and 7 at \[60.0, 50.0\]"),
    (("id = 7", "id = 3"), r"marker ids 3 appear more than once"),
    (("id = 7", "id = 50"), r"marker\[1\].id is 50 but DICT_4X4_50 cannot hold it: it has ids 0..49; use DICT_4X4_100"),
    (("[130.0, 10.0]", "[130.0]"), r"marker\[1\].corner_mm is \[130.0\] but expected \[x_mm, y_mm\]"),
    (("marker_length_mm = 100.0", "marker_length_mm = -1.0"), r"'marker_length_mm' is -1 but expected > 0 and <= 5000"),
])
def test_bad_boards_are_named(tmp_path, change, match):
    path = _write(tmp_path, GOOD.replace(*change))
    with pytest.raises(InputError, match=match):
        load_board(path)


def test_touching_markers_are_allowed_but_size_must_hold_them(tmp_path):
    load_board(_write(tmp_path, GOOD.replace("[130.0, 10.0]", "[110.0, 10.0]")))
    with pytest.raises(InputError, match=r"outside size_mm"):
        load_board(_write(tmp_path, "size_mm = [200.0, 120.0]\n" + GOOD))


@pytest.mark.parametrize("dpi", [60.0, 150.0])
def test_print_image_scale_and_detection(dpi):
    b = default_board()
    img = board_print_image(b, dpi=dpi)
    ppm = dpi / 25.4
    assert img.shape == (round(b.size_mm[1] * ppm), round(b.size_mm[0] * ppm))
    found = detect_board(img, b, detector=make_detector(b))
    assert np.isfinite(found).all()
    # Pixel centres: board mm x maps to pixel x * ppm - 0.5; allow the rounding of marker placement.
    np.testing.assert_allclose(found, b.points_3d[:, :2] * ppm - 0.5, atol=1.0)


def test_board_image_has_markers_at_their_place():
    b = default_board()
    img = board_image(b, px_per_mm=1.0)
    x, y = (int(v) for v in b.corners_mm[0])
    assert img[y + 2, x + 2] == 0          # black border just inside the marker corner
    assert img[y - 2, x - 2] == 255        # white margin outside it


def test_board_cli(tmp_path):
    from PIL import Image

    out = tmp_path / "board.png"
    assert main(["board", "--out", str(out), "--dpi", "72"]) == 0
    with Image.open(out) as im:
        assert im.size == (round(800 / 25.4 * 72), round(550 / 25.4 * 72))
        assert im.info["dpi"][0] == pytest.approx(72, abs=0.01)
    bad = _write(tmp_path, GOOD.replace("id = 7", "id = 3"))
    assert main(["board", "--board", str(bad), "--out", str(tmp_path / "b2.png")]) == 2
    assert not (tmp_path / "b2.png").exists()


# ---------------------------------------------------------------------------
# ChArUco and chessboard boards (BOARD.toml type)
CHARUCO = """type = "charuco"
dictionary = "DICT_4X4_50"
squares_x = 5
squares_y = 4
square_length_mm = 40.0
marker_length_mm = 30.0
"""

CHESS = """type = "chessboard"
inner_corners_x = 9
inner_corners_y = 6
square_length_mm = 25.0
"""


def test_charuco_board_follows_opencv():
    import cv2

    b = load_board_text(CHARUCO)
    assert (b.type, b.n_points, b.n_markers, b.min_view_points) == ("charuco", 12, 10, 6)
    cv_board = cv2.aruco.CharucoBoard((5, 4), 40.0, 30.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    np.testing.assert_allclose(b.points_3d, cv_board.getChessboardCorners())
    assert b.size_mm == (240.0, 200.0) and b.sheet_origin_mm == (-20.0, -20.0)   # half a square of paper around
    assert np.allclose(b.center_3d, [100.0, 80.0, 0.0])
    assert not b.inverted and not b.legacy_pattern


def test_chessboard_board():
    b = load_board_text(CHESS)
    assert (b.type, b.n_points, b.min_view_points) == ("chessboard", 54, 54)
    np.testing.assert_allclose(b.points_3d[[0, 1, 9]], [[25, 25, 0], [50, 25, 0], [25, 50, 0]])
    assert not b.half_turn_symmetric
    assert load_board_text(CHESS.replace("= 9", "= 8")).half_turn_symmetric   # 8 x 6: both halves alike


def load_board_text(text):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "board.toml"
        p.write_text(text)
        return load_board(p)


@pytest.mark.parametrize("text, change, match", [
    (CHARUCO, ("marker_length_mm = 30.0", "marker_length_mm = 40.0"),
     r"marker_length_mm = 40 is not smaller than square_length_mm = 40"),
    (CHARUCO, ("DICT_4X4_50", "DICT_4X4_51"), r"key 'dictionary' is 'DICT_4X4_51', not an OpenCV ArUco dictionary"),
    (CHARUCO, ("squares_x = 5\nsquares_y = 4", "squares_x = 3\nsquares_y = 3"),
     r"3 x 3 squares have 4 inner corners, too few: a view needs >= 6"),
    (CHARUCO, ("squares_x = 5\nsquares_y = 4", "squares_x = 11\nsquares_y = 10"),
     r"11 x 10 squares hold 55 markers \(ids 0..54\) but DICT_4X4_50 cannot hold them: it has only 50 ids"),
    (CHARUCO, ("type = \"charuco\"", "type = \"charuco\"\ninverted = \"yes\""), r"key 'inverted' is 'yes' \(str\) but expected true or false"),
    (CHARUCO, ("type = \"charuco\"", "type = \"charuco\"\ninner_corners_x = 4"),
     r"key 'inner_corners_x' does not fit a board of type 'charuco' \(it belongs to chessboard boards\)"),
    (CHARUCO, ("square_length_mm = 40.0", "square_length_mm = -40.0"), r"key 'square_length_mm' is -40 but expected > 0 and <= 5000"),
    (CHESS, ("inner_corners_y = 6", "inner_corners_y = 2"), r"key 'inner_corners_y' is 2 but expected >= 3 and <= 200"),
    (CHESS, ("inner_corners_y = 6", "inner_corners_y = 100000"), r"key 'inner_corners_y' is 100000 but expected >= 3 and <= 200"),
    (CHESS, ("type = \"chessboard\"", "type = \"chessboard\"\nmarker_length_mm = 10.0"),
     r"key 'marker_length_mm' does not fit a board of type 'chessboard' \(it belongs to aruco and charuco boards\)"),
    (CHESS, ("type = \"chessboard\"", "type = \"checkerboard\""), r"key 'type' is 'checkerboard' but expected one of aruco, charuco, chessboard"),
    (GOOD, ("dictionary", "type = \"aruco\"\nsquares_x = 4\ndictionary"), r"key 'squares_x' does not fit a board of type 'aruco'"),
    (GOOD, ("dictionary", "inverterd = true\ndictionary"), r"key 'inverterd' does not fit a board of type 'aruco' \(it is not a board key\)"),
])
def test_bad_typed_boards_are_named(tmp_path, text, change, match):
    with pytest.raises(InputError, match=match):
        load_board(_write(tmp_path, text.replace(*change)))


@pytest.mark.parametrize("text", [CHARUCO, CHARUCO + "inverted = true\n", CHARUCO.replace("squares_y = 4", "squares_y = 6")
                                  + "legacy_pattern = true\n", CHESS])
def test_typed_boards_print_and_are_found_where_they_are(tmp_path, text):
    b = load_board(_write(tmp_path, text))
    ppm = 150 / 25.4
    img = board_print_image(b, dpi=150)
    assert img.shape == (round(b.size_mm[1] * ppm), round(b.size_mm[0] * ppm))
    if getattr(b, "inverted", False):
        assert img[2, 2] < 50                                # white on black: the paper is black
    found = detect_board(img, b, detector=make_detector(b))
    assert np.isfinite(found).all()
    x0, y0 = b.sheet_origin_mm
    np.testing.assert_allclose(found, (b.points_3d[:, :2] - [x0, y0]) * ppm - 0.5, atol=0.6)


@pytest.mark.parametrize("legacy", [False, True])
def test_charuco_print_matches_opencvs_own_image(tmp_path, legacy):
    """The squares and markers drawn are OpenCV's CharucoBoard.generateImage (its pre-4.6 layout too)."""

    from sportspose.pipeline.calibration.board_print import opencv_charuco_board

    b = load_board(_write(tmp_path, CHARUCO.replace("squares_y = 4", "squares_y = 6")
                          + f"legacy_pattern = {'true' if legacy else 'false'}\n"))
    ppm = 2.0                                               # 80 px squares, 60 px markers
    ours = board_image(b, px_per_mm=ppm)
    m = int(b.margin_mm * ppm)
    grid = ours[m:m + int(6 * 40 * ppm), m:m + int(5 * 40 * ppm)]
    theirs = opencv_charuco_board(b).generateImage((grid.shape[1], grid.shape[0]), marginSize=0, borderBits=1)
    assert (grid != theirs).mean() < 0.002
    if legacy:                                              # the layouts differ for an even number of rows
        other = board_image(load_board(_write(tmp_path, CHARUCO.replace("squares_y = 4", "squares_y = 6"))),
                            px_per_mm=ppm)
        assert (other != ours).mean() > 0.1


def test_board_cli_prints_each_type(tmp_path, capsys):
    from PIL import Image

    for name, text in (("charuco", CHARUCO + "inverted = true\n"), ("chess", CHESS)):
        src = tmp_path / f"{name}.toml"
        src.write_text(text)
        out = tmp_path / f"{name}.png"
        assert main(["board", "--board", str(src), "--out", str(out), "--dpi", "100"]) == 0
        b = load_board(src)
        with Image.open(out) as im:
            assert im.size == (round(b.size_mm[0] / 25.4 * 100), round(b.size_mm[1] / 25.4 * 100))
        assert b.describe() in capsys.readouterr().out
