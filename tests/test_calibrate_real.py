"""Calibration on real footage: caliscope's 4-webcam ChArUco recording against caliscope's own calibration.

The data (tests/data/caliscope_charuco/, BSD-2) holds sportspose's detections of
every frame, one real frame per camera, caliscope's corners and its
camera_array.toml. caliscope's intrinsics came from separate recordings, so
agreement within a few per cent and centimetres is what to expect.

Rotations within 1 deg of caliscope's are checked with caliscope's intrinsics
only. With intrinsics from these videos they differ by 1.5-2.7 deg, and no
principled choice brings all four within 1 deg (issue 11 follow-up, measured
on this data): the board covers 12-29 % of each image, so a camera's
principal point and its rotation trade off (rotation difference ~ principal
point difference / focal length). The rig adjustment's own 1-sigma with the
principal point free is 4-19 px in cx, cy and 1.4-2.4 deg in rotation.
Holding the principal point at the image centre (OpenCV's
CALIB_FIX_PRINCIPAL_POINT, COLMAP's default) gives 2.5, 0.8, 2.5, 3.3 deg:
caliscope's principal points lie 16-41 px from the centre. Also tried: k3 = 0
(1.6-2.8), k1 k2 only (up to 2.4), a prior towards the centre of 5-40 px (up to
2.2-3.3), the rational and fisheye models (up to 8 and 12). Only holding
caliscope's own principal points, the rest from these videos, gives 0.5-1.1
deg (median reprojection 0.491 px against 0.488 at the centre and 0.555
free): these videos cannot tell those principal points apart. Nor is it the
optimiser or the board: started from caliscope's intrinsics, the adjustment
comes back to ours (the test below), and releasing each corner's position out
of the board's plane (Strobl and Hirzinger's "release object") moves none by
more than 0.1 mm, lowers the cost by 0.1 % and changes no rotation by more
than 0.35 deg. The static background's straight edges (plumb-line residuals
added to the adjustment; branch exp/scene-lines) straighten the periphery,
where caliscope's lens is the better one, but move no principal point by more
than 8 px and leave the rotations 1.0-3.5 deg from caliscope's.
"""
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from sportspose.pipeline.calibration.board_detection import BoardObservations, detect_board, detect_inputs, make_detector
from sportspose.pipeline.calibration.bundle_adjust import bundle_adjust
from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.calibration.rig import calibrate_rig, load_intrinsics
from sportspose.pipeline.calibration.views import lens_fold
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.protocols.board import board_from_table, load_board
from sportspose.protocols.errors import InputError
from sportspose.protocols.tomlfile import read_toml
from sportspose.qa.cli import main

DATA = Path(__file__).parent / "data" / "caliscope_charuco"
FIRST_SYNC_INDEX = 35                      # caliscope's sync_index of video frame 0


@pytest.fixture(scope="module")
def board():
    return load_board(DATA / "BOARD.toml")


@pytest.fixture(scope="module")
def observations():
    with np.load(DATA / "corners_sportspose.npz", allow_pickle=False) as z:
        points, names = z["points"], tuple(str(n) for n in z["names"])
    return BoardObservations(names, ((1280.0, 720.0),) * len(names), points, np.arange(points.shape[1]))


@pytest.fixture(scope="module")
def caliscope():
    return load_calibration(DATA / "camera_array.toml")


@pytest.fixture(scope="module")
def from_views(observations, board):
    return calibrate_rig(observations, board)


@pytest.fixture(scope="module")
def with_caliscope_intrinsics(observations, board):
    group, source = load_intrinsics(DATA / "camera_array.toml")
    return calibrate_rig(observations, board, intrinsics=group, intrinsics_source=source)


def _similarity(A, B):
    """Scale s, rotation R, translation t minimising |s R A + t - B| (Umeyama, explicit SVD)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    A0, B0 = A - ca, B - cb
    U, S, Vt = np.linalg.svd(B0.T @ A0)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (A0 ** 2).sum())
    return s, R, cb - s * R @ ca


def _angle_deg(R):
    return float(np.rad2deg(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _agreement(result, caliscope):
    ours, theirs = result.cameras, caliscope.subset(result.cameras.names)
    s, R, t = _similarity(ours.centers, theirs.centers)
    centre_mm = np.linalg.norm(s * ours.centers @ R.T + t - theirs.centers, axis=1)
    # world_ours -> camera = R_i; world_theirs -> camera = R'_i; aligned: R_i R^T should equal R'_i
    rot_deg = np.array([_angle_deg(a.R @ R.T @ b.R.T) for a, b in zip(ours, theirs)])
    focal = np.array([a.matrix[[0, 1], [0, 1]] / b.matrix[[0, 1], [0, 1]] - 1 for a, b in zip(ours, theirs)])
    return dict(scale=s, centre_mm=centre_mm, rot_deg=rot_deg, focal=focal,
                median_px=float(np.median(np.linalg.norm(result.residuals, axis=1))))


def test_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 3)) * 500
    R = cv2.Rodrigues(np.array([0.3, -1.1, 0.7]))[0]
    s, R_est, t_est = _similarity(A, 1.7 * A @ R.T + [10.0, -20.0, 5.0])
    assert s == pytest.approx(1.7) and np.allclose(R_est, R) and np.allclose(t_est, [10.0, -20.0, 5.0])


def test_caliscope_import_reprojects_caliscopes_corners(caliscope):
    """Its rotation is world -> camera and its translation metres: corners both cameras saw triangulate and
    reproject to about a pixel (caliscope's own calibration of its own detections)."""
    cams = {c.name: c for c in caliscope}
    assert tuple(cams) == ("cam_0", "cam_1", "cam_2", "cam_3")
    raw = read_toml(DATA / "camera_array.toml", "calibration")["cameras"]
    R0 = np.array(raw["0"]["rotation"])
    np.testing.assert_allclose(cams["cam_0"].R, R0, atol=1e-12)
    np.testing.assert_allclose(cams["cam_0"].translation, np.array(raw["0"]["translation"]) * 1000, atol=1e-9)
    # Two cameras see the same corner: triangulating it with the imported rig reprojects to ~1 px.
    xy = pd.read_csv(DATA / "xy_CHARUCO.csv")
    both = xy.pivot_table(index=["sync_index", "keypoint_id"], columns="cam_id", values=["img_loc_x", "img_loc_y"])
    both = both.dropna(subset=[("img_loc_x", 0), ("img_loc_x", 2)])
    px = np.stack([np.stack([both[("img_loc_x", c)], both[("img_loc_y", c)]], axis=-1) for c in (0, 2)], axis=1)
    pair = caliscope.subset(["cam_0", "cam_2"])
    X = pair.triangulate(px)                                  # (n, 2 cameras, 2) px -> (n, 3) mm
    err = np.linalg.norm(pair.project(X) - px, axis=-1)
    assert X.shape[0] > 400 and np.median(err) < 1.5


def test_detection_on_real_frames(board, observations):
    """OpenCV's ChArUco detector on real, strongly distorted, inverted frames: the stored corners, and caliscope's."""
    xy = pd.read_csv(DATA / "xy_CHARUCO.csv")
    detector = make_detector(board)
    frames = sorted((DATA / "frames").glob("cam_*_[0-9][0-9][0-9].png"))
    assert len(frames) == 4
    for path in frames:
        cam, frame = int(path.stem.split("_")[1]), int(path.stem.split("_")[2])
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        pts = detect_board(img, board, detector=detector)
        assert np.isfinite(pts).all(), path.name
        np.testing.assert_allclose(pts, observations.points[cam, frame], atol=1e-3)
        theirs = xy[(xy.cam_id == cam) & (xy.sync_index == frame + FIRST_SYNC_INDEX)]
        err = np.linalg.norm(pts[theirs.keypoint_id.to_numpy()] - theirs[["img_loc_x", "img_loc_y"]].to_numpy(), axis=1)
        assert len(theirs) >= 10 and np.median(err) < 1.0, (path.name, err)


def test_inverted_and_mirrored_real_board_are_found(board):
    img = cv2.imread(str(DATA / "frames" / "cam_0_028.png"), cv2.IMREAD_GRAYSCALE)
    direct, mirrored_flag = make_detector(board).detect(img)
    # A board file that forgets `inverted = true`: found on the inverted image all the same.
    plain = board_from_table({**read_toml(DATA / "BOARD.toml", "board"), "inverted": False}, source="plain")
    np.testing.assert_allclose(detect_board(img, plain), direct, atol=0.05)
    # The mirrored image (a board seen through its back): the same physical corners, x mirrored.
    pts, was_mirrored = make_detector(board).detect(np.ascontiguousarray(img[:, ::-1]))
    assert was_mirrored and not mirrored_flag
    np.testing.assert_allclose(pts[:, 0], img.shape[1] - 1 - direct[:, 0], atol=0.05)
    np.testing.assert_allclose(pts[:, 1], direct[:, 1], atol=0.05)


def test_frame_offset_of_the_real_rig_is_found(from_views, observations, board):
    """cam_1's video runs one frame ahead of the others: sync='auto' finds and applies it, 'check' warns."""
    assert from_views.frame_offsets == (0, 1, 0, 0)
    assert all(s.offset == 0 for s in from_views.sync)     # after the shift nothing is left to find
    checked = calibrate_rig(observations, board, params=CalibrationParams(sync="check", intrinsics="fixed"))
    assert checked.frame_offsets == (0, 0, 0, 0)
    assert [s.offset for s in checked.sync] == [0, 1, 0, 0]
    assert checked.sync[1].error_at_offset < 0.8 * checked.sync[1].error_at_zero
    assert any(w.startswith("camera cam_1: frames shifted by +1") for w in checked.warnings)


def test_intrinsics_from_the_same_videos_agree_with_caliscope(from_views, caliscope):
    a = _agreement(from_views, caliscope)
    assert from_views.success
    assert a["median_px"] < 1.0
    assert np.abs(a["focal"]).max() < 0.03, a["focal"]
    assert a["centre_mm"].max() < 20.0, a["centre_mm"]
    assert abs(a["scale"] - 1) < 0.02                      # the board sets the scale of both
    # Issue 11 asks for 1 deg; these videos do not pin the principal points (see the module docstring),
    # measured 1.5-2.7 deg: a bound that catches a regression, not the target.
    assert a["rot_deg"].max() < 3.0, a["rot_deg"]
    # The board covers 12-29 % of each image, and with k3 free the lenses of cam_0 and cam_1 fold back on 37 % and
    # 21 % of their images (k3 -3.2 and -0.7: no ray there). Their corners fit as well with k3 = 0, so it is held
    # there and said; cam_1 still folds on 1.5 % (warned). cam_2 and cam_3 keep k3, flagged as not to be trusted.
    # caliscope's lenses, from recordings that reached the corners, fold nowhere.
    said = {w.split(":")[0].removeprefix("camera ") + ": " + kind for w in from_views.warnings
            for kind in ("held", "k3", "folds") if {"held": "k3 is held at 0", "k3": "k3 is not to be trusted",
                                                      "folds": "lens model folds back"}[kind] in w}
    assert said == {"cam_0: held", "cam_1: held", "cam_1: folds", "cam_2: k3", "cam_3: k3"}, said
    assert "camera cam_0: its fitted lens folded back on 37." in " ".join(from_views.warnings)
    folded = [f.fraction for f in from_views.folds]
    assert folded[0] == folded[2] == folded[3] == 0 and 0.005 < folded[1] < 0.03, folded
    assert [c.distortion[4] for c in from_views.cameras][:2] == [0.0, 0.0]
    assert all(lens_fold(cam).fraction == 0 for cam in caliscope)
    assert all(s.intrinsics == "views" for s in from_views.stats)


def _camera_params(group):
    """bundle_adjust's camera parameters of a rig, shape (n_cams, 18)."""
    cams = np.zeros((len(group.names), 18))
    for c, cam in enumerate(group):
        cams[c, :6] = np.r_[cam.rotation, cam.translation]
        cams[c, 6:10] = cam.matrix[0, 0], cam.matrix[1, 1], cam.matrix[0, 2], cam.matrix[1, 2]
        cams[c, 10:10 + cam.distortion.size] = cam.distortion
    return cams


def _final_adjustment(result, board):
    """The board parameters and observations of ``result``'s final adjustment, as bundle_adjust takes them."""
    frames = np.unique(result.obs_frame)
    boards = np.c_[result.board_rotations[frames], result.board_translations[frames]]
    view = np.searchsorted(frames, result.obs_frame)
    return boards, (board.points_3d, result.obs_camera, view, result.obs_point, result.observed)


def test_the_principal_points_from_these_videos_are_their_one_minimum(from_views, caliscope, board):
    """Why the rotations miss 1 deg is not the optimiser: started from caliscope's intrinsics (those held, the
    poses adjusted first), the adjustment of the same corners comes back to our principal points, 15-44 px from
    caliscope's, and caliscope's held intrinsics cost these corners 7-8 % more."""
    cams, theirs = _camera_params(from_views.cameras), _camera_params(caliscope.subset(from_views.cameras.names))
    boards, args = _final_adjustment(from_views, board)
    # The model as calibrated: k3 held at 0 where it folded the lens (cam_0, cam_1), free elsewhere.
    n_dist = np.where(cams[:, 14] == 0, 4, 5)
    kw = dict(fixed_camera=0, max_iterations=200, ftol=1e-12, n_dist=n_dist)
    start = np.c_[cams[:, :6], theirs[:, 6:]]
    held_c, held_b, held = bundle_adjust(start, boards, *args, intrinsics="fixed", **kw)
    held_c[n_dist == 4, 14] = 0.0
    back_c, _, back = bundle_adjust(held_c, held_b, *args, intrinsics="refine", **kw)
    _, _, ours = bundle_adjust(cams, boards, *args, intrinsics="refine", **kw)
    assert back.success and ours.success
    np.testing.assert_allclose(back_c[:, 8:10], cams[:, 8:10], atol=0.5)
    assert back.cost == pytest.approx(ours.cost, rel=1e-6)
    assert 1.05 * ours.cost < held.cost < 1.12 * ours.cost, (held.cost, ours.cost)
    gap = np.linalg.norm(cams[:, 8:10] - theirs[:, 8:10], axis=1)
    assert 12 < gap.min() and gap.max() < 50, gap


def test_extrinsics_with_caliscopes_intrinsics_agree_with_caliscope(with_caliscope_intrinsics, caliscope):
    res = with_caliscope_intrinsics
    a = _agreement(res, caliscope)
    assert a["median_px"] < 1.0
    assert a["centre_mm"].max() < 20.0, a["centre_mm"]
    assert a["rot_deg"].max() < 1.0, a["rot_deg"]
    np.testing.assert_array_equal(a["focal"], 0.0)          # fixed, as given
    for ours, theirs in zip(res.cameras, caliscope):
        np.testing.assert_array_equal(ours.distortion, theirs.distortion)
    assert all(s.intrinsics.startswith("file: ") for s in res.stats)
    assert res.warnings == ()                               # no k3 warning for intrinsics not estimated here


def test_video_without_a_board_is_named(tmp_path, board):
    folder = tmp_path / "cam_1"
    folder.mkdir()
    for i in range(3):
        (folder / f"{i:03d}.jpg").write_bytes((DATA / "frames" / "cam_1_000_no_board.jpg").read_bytes())
    good = tmp_path / "cam_0"
    good.mkdir()
    img = cv2.imread(str(DATA / "frames" / "cam_0_028.png"))
    for i in range(3):
        cv2.imwrite(str(good / f"{i:03d}.png"), img)
    with pytest.raises(InputError, match=r"camera cam_1 \(.*cam_1\): no board in any of its 3 frames \(searched for a "
                                         r"ChArUco board of 4 x 5 squares of 54 mm with DICT_4X4_1000 markers of "
                                         r"40.5 mm, printed inverted, >= 6 corners per view"):
        detect_inputs([good, folder], board, progress=False)


def test_cli_intrinsics_option_fixes_them(tmp_path, caliscope, capsys):
    """``calibrate --intrinsics camera_array.toml``: caliscope's K and distortion kept, one real shared view."""
    folders = []
    for c in (0, 2):
        d = tmp_path / f"cam_{c}"
        d.mkdir()
        img = cv2.imread(str(DATA / "frames" / f"cam_{c}_028.png"))
        for i in range(2):
            cv2.imwrite(str(d / f"{i}.png"), img)
        folders.append(str(d))
    wrong = tmp_path / "only_cam_0.toml"
    caliscope.subset(["cam_0"]).to_toml(wrong)
    out = tmp_path / "calibration.toml"
    common = ["calibrate", *folders, "--board", str(DATA / "BOARD.toml"), "--out", str(out), "--no-progress"]
    assert main(common + ["--intrinsics", str(wrong)]) == 2 and not out.exists()
    assert "no camera cam_2 (it has cam_0); cameras are matched by name" in capsys.readouterr().err
    assert main(common + ["--intrinsics", str(DATA / "camera_array.toml"), "--sync", "none"]) == 0
    got = load_calibration(out)
    for name in ("cam_0", "cam_2"):
        np.testing.assert_allclose(got[name].matrix, caliscope[name].matrix, rtol=1e-12)
        np.testing.assert_allclose(got[name].distortion, caliscope[name].distortion, rtol=1e-12)
    d_ours = np.linalg.norm(got["cam_0"].center - got["cam_2"].center)
    d_theirs = np.linalg.norm(caliscope["cam_0"].center - caliscope["cam_2"].center)
    assert abs(d_ours - d_theirs) < 0.03 * d_theirs, (d_ours, d_theirs)
    table = pd.read_csv(tmp_path / "calibration_report.csv")
    assert table.intrinsics.iloc[:2].str.startswith("file: ").all()


def test_view_rejection_is_its_own_switch(observations, board, from_views):
    """Views that do not fit the rig are dropped with or without the frame-offset check, and kept on request."""
    shifted = BoardObservations(observations.names, observations.sizes,
                                np.concatenate([observations.points[[0]], np.roll(observations.points[[1]], -1, axis=1),
                                                observations.points[[2, 3]]]), observations.frame_numbers)
    shifted.points[1, -1] = np.nan
    plain = calibrate_rig(shifted, board, params=CalibrationParams(sync="none"))
    assert [s.n_rejected for s in plain.stats] == [s.n_rejected for s in from_views.stats]
    assert sum(s.n_rejected for s in plain.stats) > 0
    kept = calibrate_rig(shifted, board, params=CalibrationParams(sync="none", reject_view_factor=None))
    assert [s.n_rejected for s in kept.stats] == [0, 0, 0, 0]
    assert kept.residuals.shape[0] > plain.residuals.shape[0]
