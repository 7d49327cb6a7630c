"""Lens models (rational, fisheye), fixed intrinsics, view selection, coverage, frame offsets, CalibrationParams.

Synthetic corners with known truth: cameras of the synthetic rig project the
board's corners exactly, plus seeded noise; OpenCV is the reference for projection.
"""
from dataclasses import fields

import cv2
import numpy as np
import pytest

from sportspose.pipeline.calibration.board_detection import BoardObservations
from sportspose.pipeline.calibration.bundle_adjust import _residuals_and_jacobian, reprojection_residuals
from sportspose.pipeline.calibration.intrinsics import calibrate_intrinsics
from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.calibration.views import (
    fold_warning,
    image_coverage,
    k3_warning,
    lens_fold,
    select_views,
    view_features,
)
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix
from sportspose.protocols.board import ChessBoard
from sportspose.protocols.errors import InputError
from sportspose.qa.synth import make_rig
from sportspose.qa.synth.board_views import lab_board, sample_board_poses

RATIONAL = np.array([0.25, -0.1, 0.001, -0.0005, 0.02, 0.3, -0.05, 0.01])
FISHEYE = np.array([0.05, -0.01, 0.004, -0.001])


def _facing(cam, Rb, tb, board, max_deg=70.0):
    centre = Rb @ board.center_3d + tb
    to_cam = cam.center - centre
    return (-Rb[:, 2]) @ to_cam > np.cos(np.deg2rad(max_deg)) * np.linalg.norm(to_cam)


def _observe(rig, board, R, T, *, noise=0.15, seed=1):
    """Corners of every board pose in every camera that faces it whole, with noise; (n_cams, n_frames, n_points, 2)."""
    rng = np.random.default_rng(seed)
    W = np.einsum("fij,pj->fpi", rodrigues_to_matrix(R), board.points_3d) + T[:, None]
    px = np.full((len(rig), len(R), board.n_points, 2), np.nan)
    for c, cam in enumerate(rig):
        p = cam.project(W)
        for f in range(len(R)):
            if _facing(cam, rodrigues_to_matrix(R[f]), T[f], board) and cam.in_image(p[f], margin=2).all():
                px[c, f] = p[f] + rng.normal(0, noise, p[f].shape)
    return BoardObservations(rig.names, tuple(c.size for c in rig), px, np.arange(len(R)))


def _rig_with(model, n_cams=4):
    rig = make_rig(n_cams=n_cams)
    if model == "rational":
        return rig.replace_cameras([c.replace(distortion=RATIONAL) for c in rig])
    if model == "fisheye":
        return rig.replace_cameras([c.replace(distortion=FISHEYE, fisheye=True) for c in rig])
    return rig


def _bundle_params(cam):
    d = np.zeros(8)
    d[:cam.distortion.size] = cam.distortion
    return np.r_[cam.rotation, cam.translation, cam.matrix[0, 0], cam.matrix[1, 1], cam.matrix[0, 2], cam.matrix[1, 2], d]


# ---------------------------------------------------------------------------
# the bundle adjustment's lens models
@pytest.mark.parametrize("model", ["rational", "fisheye"])
def test_residuals_match_opencv_projection(model):
    rig, board = _rig_with(model), lab_board("chessboard")
    R, T = sample_board_poses(rig, board, 4, rng=np.random.default_rng(2))
    cams = np.stack([_bundle_params(c) for c in rig])
    fish = np.array([c.fisheye for c in rig])
    oc, ov, op = np.meshgrid(np.arange(len(rig)), np.arange(4), np.arange(board.n_points), indexing="ij")
    oc, ov, op = oc.ravel(), ov.ravel(), op.ravel()
    res = reprojection_residuals(cams, np.c_[R, T], board.points_3d, oc, ov, op, np.zeros((oc.size, 2)), fish)
    for c, cam in enumerate(rig):
        W = board.points_3d[None] @ rodrigues_to_matrix(R).transpose(0, 2, 1) + T[:, None]
        X = W.reshape(-1, 1, 3)
        if cam.fisheye:
            ref, _ = cv2.fisheye.projectPoints(X, cam.rotation, cam.translation, cam.matrix, cam.distortion)
        else:
            ref, _ = cv2.projectPoints(X, cam.rotation, cam.translation, cam.matrix, cam.distortion)
        np.testing.assert_allclose(res[oc == c], ref.reshape(-1, 2), atol=1e-6)


@pytest.mark.parametrize("model", ["rational", "fisheye"])
def test_jacobian_matches_finite_differences(model):
    rng = np.random.default_rng(0)
    rig = _rig_with(model, n_cams=2)
    cams = np.stack([_bundle_params(c) for c in rig])
    cams[:, 6:10] *= [1.0, 1.01, 1.0, 1.0]
    fish = np.array([c.fisheye for c in rig])
    boards = np.c_[rng.normal(0, 0.3, (3, 3)), rng.normal(0, 200, (3, 3)) + [0, 0, 1000]]
    pts = np.c_[rng.uniform(0, 500, (24, 2)), np.zeros(24)]
    oc, ov, op = rng.integers(0, 2, 80), rng.integers(0, 3, 80), rng.integers(0, 24, 80)
    obs = rng.normal(size=(80, 2))
    res, J = _residuals_and_jacobian(cams, boards, pts, oc, ov, op, obs, fish)
    np.testing.assert_allclose(res, reprojection_residuals(cams, boards, pts, oc, ov, op, obs, fish), atol=1e-9)
    for block, arr in (("cam", cams), ("view", boards)):
        for k in range(arr.shape[1]):
            # distortion terms move pixels little: a larger step keeps the difference above rounding
            h = 1e-3 if block == "cam" and k >= 10 else 1e-6 * max(1.0, np.abs(arr[:, k]).max())
            up, down = arr.copy(), arr.copy()
            up[:, k] += h
            down[:, k] -= h
            a_up = (up, boards) if block == "cam" else (cams, up)
            a_dn = (down, boards) if block == "cam" else (cams, down)
            num = (reprojection_residuals(*a_up, pts, oc, ov, op, obs, fish)
                   - reprojection_residuals(*a_dn, pts, oc, ov, op, obs, fish)) / (2 * h)
            col = k if block == "cam" else 18 + k
            np.testing.assert_allclose(J[:, :, col], num, rtol=1e-4, atol=1e-5 * np.abs(num).max() + 1e-9,
                                       err_msg=f"{block} parameter {k}")


# ---------------------------------------------------------------------------
# intrinsics and the rig with each model
@pytest.mark.parametrize("model", ["k1k2p1p2k3", "rational", "fisheye"])
def test_intrinsics_models_recover_truth(model):
    rig, board = _rig_with("rational" if model == "rational" else model, n_cams=3), lab_board("chessboard")
    R, T = sample_board_poses(rig, board, 40, rng=np.random.default_rng(5), min_views=1)
    obs = _observe(rig, board, R, T)
    cam = rig[0]
    intr = calibrate_intrinsics(obs.points[0], board, cam.size, name=cam.name, model=model)
    assert intr.model == model and intr.n_views >= 10
    assert 0.18 < intr.rms_px < 0.23                        # the 0.15 px noise per axis (x sqrt 2), no model error
    assert intr.distortion.size == {"k1k2p1p2k3": 5, "rational": 8, "fisheye": 4}[model]
    np.testing.assert_allclose(intr.matrix[[0, 1], [0, 1]], cam.matrix[[0, 1], [0, 1]], rtol=0.005)


@pytest.mark.parametrize("model", ["rational", "fisheye"])
def test_rig_with_rational_or_fisheye_lenses(model):
    rig, board = _rig_with(model), lab_board("chessboard")
    R, T = sample_board_poses(rig, board, 40, rng=np.random.default_rng(3))
    res = calibrate_rig(_observe(rig, board, R, T), board, params=CalibrationParams(distortion_model=model))
    assert res.success and res.mean_error_px < 0.3
    assert all(c.fisheye == (model == "fisheye") for c in res.cameras)
    assert {c.distortion.size for c in res.cameras} == {8 if model == "rational" else 4}
    for got, true in zip(res.cameras, rig):
        np.testing.assert_allclose(got.matrix[[0, 1], [0, 1]], true.matrix[[0, 1], [0, 1]], rtol=0.005)
    d_est = np.linalg.norm(res.cameras.centers[:, None] - res.cameras.centers[None], axis=-1)
    d_true = np.linalg.norm(rig.centers[:, None] - rig.centers[None], axis=-1)
    assert np.abs(d_est - d_true).max() < 5.0


@pytest.fixture(scope="module")
def chess_obs():
    rig, board = make_rig(n_cams=4), lab_board("chessboard")
    R, T = sample_board_poses(rig, board, 30, rng=np.random.default_rng(11))
    return rig, board, _observe(rig, board, R, T)


def test_fixed_intrinsics_stay_as_given(chess_obs):
    rig, board, obs = chess_obs
    res = calibrate_rig(obs, board, intrinsics=rig, intrinsics_source="truth.toml")
    for got, true in zip(res.cameras, rig):
        np.testing.assert_array_equal(got.matrix, true.matrix)
        np.testing.assert_array_equal(got.distortion, true.distortion)
    assert [s.intrinsics for s in res.stats] == ["file: truth.toml"] * 4 and res.warnings == ()
    np.testing.assert_allclose(np.linalg.norm(res.cameras.centers - res.cameras.centers[0], axis=1),
                               np.linalg.norm(rig.centers - rig.centers[0], axis=1), atol=2.0)
    with pytest.raises(InputError, match=r"truth.toml: no camera cam_04 \(it has cam_01, cam_02, cam_03\)"):
        calibrate_rig(obs, board, intrinsics=rig.subset(["cam_01", "cam_02", "cam_03"]), intrinsics_source="truth.toml")
    small = rig.replace_cameras([c.replace(size=(960.0, 600.0)) for c in rig])
    with pytest.raises(InputError, match=r"camera cam_01 has size 960 x 600 px but its images are 1920 x 1200 px"):
        calibrate_rig(obs, board, intrinsics=small, intrinsics_source="half.toml")


def test_one_camera_gives_its_intrinsics(chess_obs):
    rig, board, obs = chess_obs
    one = BoardObservations(obs.names[:1], obs.sizes[:1], obs.points[:1], obs.frame_numbers)
    res = calibrate_rig(one, board)
    assert res.spanning_tree == () and len(res.cameras) == 1 and res.success
    # within three of OpenCV's own standard deviations of Zhang's fit, and 1 %
    err = np.abs(res.cameras[0].matrix[[0, 1], [0, 1]] - rig[0].matrix[[0, 1], [0, 1]])
    assert (err < 3 * res.zhang[0].std[:2]).all() and (err < 0.01 * rig[0].matrix[0, 0]).all()
    assert np.allclose(res.cameras[0].translation, 0.0)


def test_half_turn_symmetric_chessboard_is_refused_for_a_rig(chess_obs):
    _, _, obs = chess_obs
    sym = ChessBoard(inner_corners_x=8, inner_corners_y=6, square_length_mm=80.0)
    pts = obs.points[:, :, :48]
    with pytest.raises(InputError, match=r"8 x 6 inner corners.* looks the same turned by 180 deg"):
        calibrate_rig(BoardObservations(obs.names, obs.sizes, pts, obs.frame_numbers), sym)


# ---------------------------------------------------------------------------
# views and coverage
def test_view_selection_keeps_the_cap_and_every_cell_and_pose(chess_obs):
    rig, board, obs = chess_obs
    many = np.concatenate([obs.points] * 5, axis=1)                 # 150 frames, each view five times
    sel = select_views(many, obs.sizes, board, method="cover", max_views=40)
    assert sel.frames.size == 40 and sel.n_candidates == 5 * int(np.isfinite(obs.points[..., 0, 0]).any(0).sum())
    for c in range(len(rig)):
        feats = view_features(many[c], obs.sizes[c], board)
        # every image cell and pose bin that any view shows is shown by a kept one
        np.testing.assert_array_equal(feats[sel.frames].any(axis=0), feats.any(axis=0))
    assert sel.summary(rig.names).startswith(f"kept 40 of {sel.n_candidates} frames with the board")
    everything = select_views(many, obs.sizes, board, method="all")
    assert everything.frames.size == everything.n_candidates


def test_coverage_and_k3_warning_on_known_layouts():
    w, h = 1280, 720
    gx, gy = np.meshgrid(np.linspace(5, w - 5, 40), np.linspace(5, h - 5, 30))
    whole = image_coverage(np.c_[gx.ravel(), gy.ravel()], (w, h), n_views=20)
    assert whole.fraction == 1.0 and whole.radial_reach > 0.85
    assert k3_warning("cam", whole, "k1k2p1p2k3") is None
    centre = image_coverage(np.c_[gx.ravel(), gy.ravel()] * 0.25 + [0.375 * w, 0.375 * h], (w, h), n_views=20)
    assert centre.fraction == pytest.approx(4 / 48) and centre.radial_reach < 0.3
    line = k3_warning("cam_3", centre, "k1k2p1p2k3")
    assert line.startswith("camera cam_3: k3 is not to be trusted: corners cover 8% of the image")
    assert k3_warning("cam_3", centre, "k1k2p1p2") is None      # no k3 to distrust


def _lens(distortion, *, fisheye=False, f=1000.0):
    return Camera(name="cam", size=(1280.0, 720.0), matrix=np.array([[f, 0, 639.5], [0, f, 359.5], [0, 0, 1.0]]),
                  distortion=np.asarray(distortion, float), rotation=np.zeros(3), translation=np.zeros(3),
                  fisheye=fisheye)


def test_a_lens_that_folds_is_found_where_it_folds():
    """r_d = r (1 + k1 r^2) with k1 < 0 turns back at r = 1 / sqrt(-3 k1), where r_d = 2/3 of that: pixels farther
    from the principal point than f r_d have no undistorted position, and only those."""
    k1 = -0.5
    reach_px = 1000.0 * (2 / 3) / np.sqrt(-3 * k1)                       # 544.3 px
    cam = _lens([k1, 0, 0, 0, 0])
    fold = lens_fold(cam)
    gx, gy = np.meshgrid(np.arange(4.0, 1280, 8), np.arange(4.0, 720, 8))
    radius = np.hypot(gx - 639.5, gy - 359.5)
    # At the circle the lens's slope falls to 0 and undistortion is ill-conditioned: a 3 px band is a tie.
    away = np.abs(radius - reach_px) > 3.0
    np.testing.assert_array_equal(fold.folded[away], radius[away] > reach_px)
    assert fold.fraction == pytest.approx((radius > reach_px).mean(), abs=0.002) and fold.fraction > 0.2
    line = fold_warning("cam_0", fold, "k1k2p1p2k3")
    assert line.startswith(f"camera cam_0: its lens model folds back inside the image: {fold.fraction:.1%} of "
                           "the image (its edges and corners) cannot be undistorted")
    assert "--distortion k1k2p1p2" in line
    assert "--distortion" not in fold_warning("cam_0", fold, "k1k2p1p2")          # no simpler model to offer
    assert fold_warning("cam_0", fold, None).endswith("Check the calibration the intrinsics came from")
    # Undistorting a pixel past the fold returns a point that does not distort back to it.
    px = np.array([[639.5 + reach_px + 40, 359.5], [639.5 + reach_px - 40, 359.5]])
    assert cam.undistortable(px).tolist() == [False, True]


def test_lens_fold_grid_is_bounded_for_any_image_size():
    """A calibration file may claim a 100000 x 60000 px image (the largest a Camera takes): the check stays a
    grid of at most 512 a side, as for a 4096 px one, instead of 10^8 pixels."""
    big = Camera(name="cam", size=(100_000.0, 60_000.0), matrix=np.array([[50_000.0, 0, 50_000], [0, 50_000, 30_000],
                                                                           [0, 0, 1.0]]),
                 distortion=np.array([-0.5, 0, 0, 0, 0.0]), rotation=np.zeros(3), translation=np.zeros(3))
    fold = lens_fold(big)
    assert max(fold.folded.shape) <= 512 and fold.step_px == pytest.approx(100_000 / 512)
    # k1 -0.5 folds beyond f (2/3) / sqrt(1.5) from the principal point, whatever the grid's spacing.
    gx, gy = np.meshgrid(np.arange(fold.step_px / 2, 100_000, fold.step_px), np.arange(fold.step_px / 2, 60_000,
                                                                                     fold.step_px))
    beyond = np.hypot(gx - 50_000, gy - 30_000) > 50_000 * (2 / 3) / np.sqrt(1.5)
    assert fold.fraction == pytest.approx(beyond.mean(), abs=0.005)
    assert lens_fold(_lens([-0.5, 0, 0, 0, 0])).folded.shape == (90, 160)  # an ordinary image: every 8 px


@pytest.mark.parametrize("distortion, fisheye", [([-0.2, 0.05, 0.001, -0.001, 0.0], False),
                                                  ([0.1, -0.05, 0.0, 0.0, 0.01], False),
                                                  (RATIONAL, False), (FISHEYE, True)])
def test_lenses_that_invert_everywhere_are_not_warned_about(distortion, fisheye):
    fold = lens_fold(_lens(distortion, fisheye=fisheye, f=700.0))
    assert fold.fraction == 0.0 and fold_warning("cam", fold, "k1k2p1p2k3") is None


# ---------------------------------------------------------------------------
# frame offsets
def test_a_camera_one_frame_late_is_found_and_shifted():
    from scipy.spatial.transform import Rotation, Slerp

    rig, board = make_rig(n_cams=4), lab_board("charuco")
    # A board carried smoothly through 10 random poses, 8 frames from one to the next.
    keys_R, keys_T = sample_board_poses(rig, board, 10, rng=np.random.default_rng(8))
    keys_c = keys_T + Rotation.from_rotvec(keys_R).apply(board.center_3d)
    t = np.linspace(0, 9, 73)
    Rb = Slerp(np.arange(10), Rotation.from_rotvec(keys_R))(t)
    centre = np.stack([np.interp(t, np.arange(10), keys_c[:, k]) for k in range(3)], axis=1)
    R, T = Rb.as_rotvec(), centre - Rb.apply(board.center_3d)
    obs = _observe(rig, board, R, T, noise=0.1)
    late = obs.points.copy()
    late[2, 1:] = obs.points[2, :-1]                        # cam_03's frame i+1 shows the moment of frame i
    late[2, 0] = np.nan
    shifted = BoardObservations(obs.names, obs.sizes, late, obs.frame_numbers)
    res = calibrate_rig(shifted, board)
    assert res.frame_offsets == (0, 0, 1, 0)
    assert res.mean_error_px < 0.2
    plain = calibrate_rig(shifted, board, params=CalibrationParams(sync="none"))
    assert plain.frame_offsets == (0, 0, 0, 0) and plain.mean_error_px > 3 * res.mean_error_px
    untouched = calibrate_rig(obs, board)
    assert untouched.frame_offsets == (0, 0, 0, 0)


# ---------------------------------------------------------------------------
# CalibrationParams and the CLI that derives from it
@pytest.mark.parametrize("kw, match", [
    (dict(distortion_model="k1k2"), r"distortion_model is 'k1k2' but expected one of 'k1k2p1p2k3', 'k1k2p1p2', 'rational', 'fisheye'"),
    (dict(views="some"), r"views is 'some'"),
    (dict(max_views=1), r"max_views is 1 but expected >= 2 and <= 100000"),
    (dict(every=0), r"every is 0 but expected >= 1 and <= 100000"),
    (dict(loss_scale_px=float("nan")), r"loss_scale_px is nan but expected a finite number"),
    (dict(outlier_px=-1.0), r"outlier_px is -1 px but expected > 0 and <= 10000 px"),
    (dict(reject_view_factor=0.5), r"reject_view_factor is 0.5 but expected > 1 and <= 1000"),
    (dict(sync="maybe"), r"sync is 'maybe'"),
    (dict(min_corners=3), r"min_corners is 3 but expected >= 4 and <= 100000"),
    (dict(corner_refinement="blur"), r"corner_refinement is 'blur'"),
])
def test_params_are_validated(kw, match):
    with pytest.raises(InputError, match=match):
        CalibrationParams(**kw)


def test_cli_options_are_the_params(tmp_path):
    from sportspose.qa.cli import build_parser
    from sportspose.protocols.settings import settings_of
    from sportspose.qa.cli.calibrate_cmd import params_from_args

    assert set(settings_of(CalibrationParams)) == {f.name for f in fields(CalibrationParams)}
    args = build_parser().parse_args(["calibrate", "cam_01", "--out", str(tmp_path / "c.toml")])
    assert params_from_args(args) == CalibrationParams()
    args = build_parser().parse_args(["calibrate", "cam_01", "--out", "c.toml", "--distortion", "fisheye",
                                      "--max-views", "50", "--sync", "check", "--no-view-rejection"])
    p = params_from_args(args)
    assert (p.distortion_model, p.max_views, p.sync, p.reject_view_factor) == ("fisheye", 50, "check", None)


def test_group_round_trip_keeps_fisheye(tmp_path):
    rig = _rig_with("fisheye", n_cams=2)
    rig.to_toml(tmp_path / "c.toml")
    back = CameraGroup.from_toml(tmp_path / "c.toml")
    assert all(c.fisheye for c in back) and np.allclose(back[0].distortion, FISHEYE)
