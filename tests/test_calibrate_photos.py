"""Intrinsics from the chessboard photos labs take: Pose2Sim's demo, cameras 01 and 03 (issue 24).

The photos (tests/data/pose2sim_demo/calibration/intrinsics/, BSD-3, unchanged
JPEGs, 1088 x 1920 portrait, 7 per camera) show a chessboard of 4 x 7 inner
corners with 60 mm squares. The reference is the rig's Qualisys QTM
calibration of the same cameras (Calib.qca.txt through ``calibration
convert``): a peer, not the truth, but a marker-based system's focal lengths
agree with a good chessboard fit to a fraction of a per cent.
"""
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from sportspose.pipeline.calibration.board_detection import (
    CHESS_CLASSIC,
    CHESS_SB,
    ChessboardDetector,
    chessboard_order,
    detect_inputs,
)
from sportspose.pipeline.calibration.intrinsics import calibrate_intrinsics, minimum_views
from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.protocols.board import ChessBoard
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main

DEMO = Path(__file__).parent / "data" / "pose2sim_demo" / "calibration"
PHOTOS = DEMO / "intrinsics"
BOARD = ChessBoard(4, 7, 60.0)
SIZE = (1088.0, 1920.0)


def _board_file(tmp_path: Path, nx: int = 4, ny: int = 7) -> Path:
    path = tmp_path / f"chessboard_{nx}x{ny}.toml"
    path.write_text(f'type = "chessboard"\ninner_corners_x = {nx}\ninner_corners_y = {ny}\nsquare_length_mm = 60.0\n')
    return path


@pytest.fixture(scope="module")
def qtm(tmp_path_factory):
    out = tmp_path_factory.mktemp("qtm") / "qtm.toml"
    assert main(["calibration", "convert", str(DEMO / "Calib.qca.txt"), str(out)]) == 0
    return load_calibration(out)


@pytest.fixture(scope="module", params=["01", "03"])
def photos(request):
    cam = request.param
    obs = detect_inputs([PHOTOS / f"int_cam{cam}_img"], BOARD, progress=False)
    return cam, obs


@pytest.mark.parametrize("cam", ["01", "03"])
def test_cli_calibrates_the_real_photos_as_qtm(cam, qtm, tmp_path, capsys):
    """`sportspose calibrate camNN/ --board chessboard.toml`: focal lengths within 1 % of QTM's, RMS <= 0.5 px."""
    out = tmp_path / f"cam{cam}.toml"
    code = main(["calibrate", str(PHOTOS / f"int_cam{cam}_img"), "--board", str(_board_file(tmp_path)),
                 "--out", str(out), "--no-progress"])
    text = capsys.readouterr().out
    assert code == 0, text
    ours = load_calibration(out)[f"int_cam{cam}_img"]
    ref = qtm[f"cam_{cam}"]
    assert tuple(ours.size) == tuple(ref.size) == SIZE
    for k in (0, 1):
        assert abs(ours.matrix[k, k] / ref.matrix[k, k] - 1) < 0.01, (ours.matrix, ref.matrix)
    table = pd.read_csv(tmp_path / f"cam{cam}_report.csv")
    row = table[table.camera == f"int_cam{cam}_img"].iloc[0]
    assert row.rms_px <= 0.5 and row.n_views == 7
    # The report says which detector found each view.
    report = (tmp_path / f"cam{cam}_report.txt").read_text()
    for i in range(1, 8):
        assert f"(cam{cam}_0{i}_int.jpg): sb, used" in report


def test_both_detectors_find_the_board_and_agree(photos):
    """SB (exhaustive, accuracy) finds all 7; the classic detector, where it finds the board, numbers the corners
    from the opposite corner (turned 180 deg): the order check puts them back, and refined they lie within
    0.5 px of SB's corners."""
    cam, obs = photos
    assert obs.detectors is not None and list(obs.detectors[0]) == [CHESS_SB] * 7
    classic = 0
    for f, name in enumerate(obs.sources[0]):
        grey = cv2.imread(str(PHOTOS / f"int_cam{cam}_img" / name), cv2.IMREAD_GRAYSCALE)
        ok, raw = cv2.findChessboardCorners(grey, (4, 7), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            continue
        classic += 1
        raw = raw.reshape(-1, 2).astype(float)
        order, note = chessboard_order(grey, raw, BOARD)
        assert order is not None and note == "corner order turned 180 deg to the board's"
        assert np.abs(raw[order] - obs.points[0, f]).max() < 5.0           # before sub-pixel refinement
        # Without SB, the classic detector's view comes back in the board's order and says it was found so.
        det = ChessboardDetector(BOARD)
        det._find = lambda g, raw=raw: (raw, CHESS_CLASSIC)      # noqa: B023 - the classic path alone
        view = det.detect_view(grey)
        assert view.detector == CHESS_CLASSIC and view.reordered
        assert np.abs(view.points - obs.points[0, f]).max() < 0.5
    assert classic >= 5


@pytest.mark.parametrize("view", [0, 4])
def test_a_view_with_corners_out_of_order_wrecks_opencv_but_not_us(photos, qtm, view):
    """A detection read along the wrong axis (rows of 7 taken as rows of 4) wrecks plain calibrateCamera
    (focal off by far more than 10 %, tens of px RMS); the order check refuses it, and without it the
    robust view rejection drops it and names it."""
    cam, obs = photos
    P = obs.points[0].copy()
    # A detector's k-th corner, read in columns of 7: board corner (k // 7) + 4 (k % 7).
    P[view] = P[view][np.arange(28).reshape(7, 4).T.ravel()]
    obj = [BOARD.points_3d.astype(np.float32)] * 7
    rms, K, _, _, _ = cv2.calibrateCamera(obj, [p.astype(np.float32) for p in P], (1088, 1920), None, None)
    f_ref = qtm[f"cam_{cam}"].matrix[0, 0]
    assert abs(K[0, 0] / f_ref - 1) > 0.1 and rms > 10
    intr = calibrate_intrinsics(P, BOARD, SIZE)
    assert [f for f, _ in intr.rejected] == [view] and intr.rejected[0][1] > 10
    assert abs(intr.matrix[0, 0] / f_ref - 1) < 0.01 and intr.rms_px < 0.5 and intr.n_views == 6
    # The order check itself: such corners lie on no grid of 4 x 7 in rows of 4, but on one read the other way.
    name = obs.sources[0][view]
    grey = cv2.imread(str(PHOTOS / f"int_cam{cam}_img" / name), cv2.IMREAD_GRAYSCALE)
    order, note = chessboard_order(grey, P[view], BOARD)
    assert order is not None and "other axis" in note
    np.testing.assert_allclose(P[view][order], obs.points[0, view])
    # A grid of the wrong shape altogether is refused with the reason.
    shuffled = P[view][np.random.default_rng(0).permutation(28)]
    assert chessboard_order(grey, shuffled, BOARD) == (None, "its corners do not lie on the board's grid in any order")


def test_counts_swapped_in_the_board_file_give_the_same_lens(photos, tmp_path):
    """A 7 x 4 file for the 4 x 7 photos: OpenCV finds the board turned by 90 deg, every corner in a
    consistent order, and the intrinsics are the same (one board, two frames)."""
    cam, obs = photos
    swapped = detect_inputs([PHOTOS / f"int_cam{cam}_img"], ChessBoard(7, 4, 60.0), progress=False)
    a = calibrate_intrinsics(obs.points[0], BOARD, SIZE)
    b = calibrate_intrinsics(swapped.points[0], ChessBoard(7, 4, 60.0), SIZE)
    assert b.n_views == 7 and abs(b.matrix[0, 0] / a.matrix[0, 0] - 1) < 1e-3 and b.rms_px < 0.5


def test_fewer_views_where_the_model_allows(photos, qtm):
    """3 of the 7 photos suffice for a 4 x 7 board (the minimum follows from the unknowns); the old fixed 6 refused 3-5."""
    cam, obs = photos
    assert minimum_views(28, 5) == 3 and minimum_views(28, 4) == 3
    intr = calibrate_intrinsics(obs.points[0, [0, 3, 6]], BOARD, SIZE)
    assert intr.n_views == 3 and intr.model == "k1k2p1p2k3"
    assert abs(intr.matrix[0, 0] / qtm[f"cam_{cam}"].matrix[0, 0] - 1) < 0.03
    with pytest.raises(InputError, match=r"camera c: too few detections for intrinsics: .* in 2 frames but at "
                                         r"least 3 for 4 distortion coefficients with 28 corners a view"):
        calibrate_intrinsics(obs.points[0, [0, 3]], BOARD, SIZE, name="c")


def test_minimum_views_counts_the_unknowns():
    """By hand: d = 4 pinhole unknowns (3 with a fixed aspect), each view 2 n - 6 spare equations."""
    # 6 corners: spare 6 a view; k1..k3 + 4 = 9 unknowns -> ceil(18 / 6) = 3, + 1.
    assert minimum_views(6, 5) == 4
    # 5 corners: spare 4; 9 unknowns -> ceil(18 / 4) = 5 (+1 = 6); without k3 8 -> 4 (+1 = 5).
    assert minimum_views(5, 5) == 6 and minimum_views(5, 4) == 5
    assert minimum_views(5, 4, fix_aspect=True) == 5 and minimum_views(4.5, 4, fix_aspect=True) == 6
    assert minimum_views(3, 4) > 1000


def test_below_what_k3_needs_k1_k2_p1_p2_are_fitted_and_said(qtm):
    """5 views of 5 corners each: enough for k1 k2 p1 p2 (5 views) but not k3 (6): the smaller model, and a note."""
    cam = qtm["cam_01"]
    rng = np.random.default_rng(1)
    board = ChessBoard(4, 7, 60.0)
    pts = np.full((5, 28, 2), np.nan)
    for v in range(5):
        rvec = np.array([0.3 * rng.standard_normal(), 0.3 * rng.standard_normal(), 0.1 * v])
        tvec = np.array([-90.0 + 20 * v, -200.0 + 30 * v, 1500.0 + 100 * v])
        px, _ = cv2.projectPoints(board.points_3d, rvec, tvec, cam.matrix, cam.distortion)
        keep = rng.choice(28, 5, replace=False)
        pts[v, keep] = px.reshape(-1, 2)[keep] + rng.normal(0, 0.1, (5, 2))
    intr = calibrate_intrinsics(pts, board, SIZE, name="c", min_points=5)
    assert intr.model == "k1k2p1p2" and intr.distortion[4] == 0.0
    assert intr.notes == ("camera c: 5 views with 5 corners each are too few for the k1k2p1p2k3 lens model "
                          "(it needs 6); fitted k1k2p1p2 instead",)


def test_symmetric_board_is_warned_about_for_one_camera(photos):
    """One camera may use a half-turn symmetric board (4 x 6 here, its corners relabelled): said, with the fix."""
    cam, obs = photos
    sym = ChessBoard(4, 6, 60.0)
    P = obs.points[:, :, :24]
    from sportspose.pipeline.calibration.board_detection import BoardObservations
    o = BoardObservations(obs.names, obs.sizes, P, obs.frame_numbers)
    result = calibrate_rig(o, sym, params=CalibrationParams(sync="none"))
    assert any("looks the same turned by 180 deg (inner corners even x even or odd x odd)" in w
               and "asymmetric board" in w for w in result.warnings)


def test_photo_folder_without_a_board_names_the_camera_and_board(tmp_path, capsys):
    folder = tmp_path / "cam09"
    folder.mkdir()
    src = Path(__file__).parent / "data" / "caliscope_charuco" / "frames" / "cam_1_000_no_board.jpg"
    for k in range(3):
        shutil.copy(src, folder / f"img_{k}.jpg")
    code = main(["calibrate", str(folder), "--board", str(_board_file(tmp_path)), "--out", str(tmp_path / "o.toml"),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert (f"camera cam09 ({folder}): no board in any of its 3 frames (searched for a chessboard of 4 x 7 inner "
            "corners, 60 mm squares") in err


def test_report_names_each_views_detector_and_the_view_rejected(photos):
    """A view whose corners came out in the wrong order is rejected after the first solve, and the report says
    which, with its file and error; the others are listed as used, with the detector that found them."""
    from dataclasses import replace

    from sportspose.qa.validation.calibration_report import report_text

    cam, obs = photos
    P = obs.points.copy()
    P[0, 2] = P[0, 2][np.arange(28).reshape(7, 4).T.ravel()]
    bad = replace(obs, points=P)
    result = calibrate_rig(bad, BOARD)
    text = report_text(result, bad)
    assert f"frame 2 (cam{cam}_03_int.jpg): sb, rejected: RMS " in text
    assert "px after the first solve, far above the others'" in text
    for i in (1, 2, 4, 5, 6, 7):
        assert f"(cam{cam}_0{i}_int.jpg): sb, used" in text
    assert result.stats[0].n_views == 6 and result.stats[0].rms_px < 0.5
