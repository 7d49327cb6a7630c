"""Rig calibration on rendered board images with known truth (paper Section 3)."""
import cv2
import numpy as np
import pytest

from sportspose.pipeline.calibration.board_detection import (
    BoardObservations,
    camera_frames,
    detect_board,
    detect_inputs,
    make_detector,
)
from sportspose.pipeline.calibration.board_print import board_image
from sportspose.pipeline.calibration.bundle_adjust import (
    LOSSES,
    _residuals_and_jacobian,
    robust_loss,
    bundle_adjust,
    reprojection_residuals,
)
from sportspose.pipeline.calibration.rig import CalibrationParams, calibrate_rig
from sportspose.pipeline.calibration.views import FOLD_MIN_FRACTION, lens_fold
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix, rodrigues_with_jacobian
from sportspose.protocols.board import default_board
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig
from sportspose.qa.synth.board_views import lab_board, render_board_view, sample_board_poses

N_POSES = 50
FLOOR = np.diag([1.0, -1.0, -1.0])  # board on the floor, printed face up: board -> world


def _faces(cam, board, rvec, tvec, *, max_deg=80.0):
    Rb = rodrigues_to_matrix(rvec)
    centre = Rb @ board.center_3d + tvec
    to_cam = cam.center - centre
    return (-Rb[:, 2]) @ to_cam > np.cos(np.deg2rad(max_deg)) * np.linalg.norm(to_cam)


_CAPTURES = {}


def _render_capture(kind):
    """7 cameras x 51 (31) board poses (frame 0: the board on the floor), rendered, blurred, noisy, detected."""
    if kind in _CAPTURES:
        return _CAPTURES[kind]
    rig, board = make_rig(), lab_board(kind)
    rng = np.random.default_rng(7)
    # Fewer poses for the corner boards: their views hold more corners (and take longer to render).
    R, T = sample_board_poses(rig, board, N_POSES if kind == "aruco" else 30, rng=rng)
    floor_r = cv2.Rodrigues(FLOOR)[0].ravel()
    R = np.vstack([floor_r, R])
    T = np.vstack([-FLOOR @ board.center_3d, T])          # board centre at the world origin
    texture = board_image(board, px_per_mm=1.5, white=235, black=25)
    detector = make_detector(board)
    pts = np.full((len(rig), len(R), board.n_points, 2), np.nan)
    truth = np.full_like(pts, np.nan)
    images = {}
    for f in range(len(R)):
        W = board.points_3d @ rodrigues_to_matrix(R[f]).T + T[f]
        for c, cam in enumerate(rig):
            if not _faces(cam, board, R[f], T[f]) or not cam.in_image(cam.project(W)).any():
                continue
            img = render_board_view(cam, board, R[f], T[f], texture=texture, supersample=2, rng=rng)
            pts[c, f] = detect_board(img, board, detector=detector)
            truth[c, f] = cam.project(W)
            if c < 3:
                images[c, f] = img
    obs = BoardObservations(rig.names, tuple(c.size for c in rig), pts, np.arange(len(R)))
    _CAPTURES[kind] = dict(rig=rig, board=board, obs=obs, truth=truth, R=R, T=T, images=images, kind=kind)
    return _CAPTURES[kind]


@pytest.fixture(scope="module", params=["aruco", "charuco", "chessboard"])
def typed_capture(request):
    """The rendered capture with each board type (BOARD.toml ``type``)."""
    return _render_capture(request.param)


@pytest.fixture(scope="module")
def capture():
    """The rendered capture with the paper's ArUco board."""
    return _render_capture("aruco")


@pytest.fixture(scope="module")
def calibrated(typed_capture):
    return calibrate_rig(typed_capture["obs"], typed_capture["board"])


def _rigid_align(A, B):
    """A moved by the best rotation + translation onto B (Kabsch), shape (n, 3)."""
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    d = np.sign(np.linalg.det(U @ Vt))
    return (A - ca) @ (U @ np.diag([1, 1, d]) @ Vt) + cb


def test_detection_is_subpixel(typed_capture):
    capture = typed_capture
    seen = np.isfinite(capture["obs"].points).all(-1)
    err = np.linalg.norm(capture["obs"].points - capture["truth"], axis=-1)[seen]
    assert seen.sum() > 1500
    assert np.median(err) < (0.35 if capture["kind"] == "aruco" else 0.15)
    # Corners found are the right ones: none is off by a marker's or a square's size (a chessboard's
    # corners are ordered by its squares' colours, the same in every camera).
    assert err.max() < 5.0


def test_rendered_rig_recovers_truth(typed_capture, calibrated):
    rig, res = typed_capture["rig"], calibrated
    assert res.success, res.message
    assert res.mean_error_px <= 0.5
    assert res.initial_error_px > res.mean_error_px
    for cam, true in zip(res.cameras, rig):
        np.testing.assert_allclose(cam.matrix[[0, 1], [0, 1]], true.matrix[[0, 1], [0, 1]], rtol=0.005)
    # The world is cam_01's frame: compare the rig's shape (gauge-free) after the best rigid alignment;
    # the scale comes from the board and is not aligned.
    est = _rigid_align(res.cameras.centers, rig.centers)
    assert np.linalg.norm(est - rig.centers, axis=1).max() < 5.0
    assert np.allclose(res.cameras[0].rotation, 0) and np.allclose(res.cameras[0].translation, 0)
    # Distances between cameras do not depend on the gauge at all.
    d_est = np.linalg.norm(res.cameras.centers[:, None] - res.cameras.centers[None], axis=-1)
    d_true = np.linalg.norm(rig.centers[:, None] - rig.centers[None], axis=-1)
    assert np.abs(d_est - d_true).max() < 8.0


def test_stats_agree_with_residuals(calibrated):
    res = calibrated
    for c, s in enumerate(res.stats):
        e = np.linalg.norm(res.residuals[res.obs_camera == c], axis=1)
        assert s.n_points == e.size > 0
        assert s.mean_px == pytest.approx(e.mean())
        assert s.p95_px == pytest.approx(np.percentile(e, 95))
        assert s.n_views == np.unique(res.obs_frame[res.obs_camera == c]).size >= 6
    assert len(res.spanning_tree) == len(res.cameras) - 1


def test_rig_figure_shows_the_calibrated_cameras(calibrated, typed_capture):
    # The report's picture, checked on its data: every camera at its centre in both views,
    # an arrow along its optical axis, its name and error, the volume of the board poses.
    from matplotlib.patches import Rectangle

    from sportspose.qa.validation.calibration_report import rig_figure
    res, capture = calibrated, typed_capture
    fig = rig_figure(res, board=capture["board"])
    C = res.cameras.centers
    assert len(fig.axes) == 2
    for ax, (i, j) in zip(fig.axes, ((0, 1), (0, 2))):
        np.testing.assert_allclose(ax.collections[1].get_offsets(), C[:, [i, j]])
        arrows = [a for a in ax.texts if a.arrow_patch is not None]
        labels = [a.get_text() for a in ax.texts if a.arrow_patch is None]
        assert labels == [f"{c.name}\n{s.mean_px:.2f} px" for c, s in zip(res.cameras, res.stats)]
        assert len(arrows) == len(res.cameras)
        for a, cam, c in zip(arrows, res.cameras, C):
            d = np.subtract(a.xy, a.xyann)
            np.testing.assert_allclose(a.xyann, c[[i, j]])
            axis = cam.R[2, [i, j]]
            assert abs(d[0] * axis[1] - d[1] * axis[0]) < 1e-6 * np.linalg.norm(d) * (np.linalg.norm(axis) + 1e-12) + 1e-9
            assert d @ axis >= 0
        box = next(p for p in ax.patches if isinstance(p, Rectangle))
        centres = res.board_translations + np.einsum("nij,j->ni", rodrigues_to_matrix(res.board_rotations),
                                                     capture["board"].center_3d)
        ok = np.isfinite(centres).all(axis=1)
        np.testing.assert_allclose(box.get_xy(), centres[ok].min(axis=0)[[i, j]])
    assert f"mean reprojection error {res.mean_error_px:.3f} px" in fig._suptitle.get_text()


def test_floor_world_frame(typed_capture):
    capture = typed_capture
    rig, board = capture["rig"], capture["board"]
    res = calibrate_rig(capture["obs"], board, params=CalibrationParams(world="floor", floor_frame=0))
    # The floor board defines the world exactly as make_rig's: centres agree without alignment.
    # World origin = the board origin (top-left of the sheet), which lies at T[0] in the truth.
    assert np.linalg.norm(res.cameras.centers - (rig.centers - capture["T"][0]), axis=1).max() < 15.0
    np.testing.assert_allclose(rodrigues_to_matrix(res.board_rotations[0]), FLOOR, atol=1e-9)
    assert res.cameras.centers[:, 2].min() > 1000  # Z up: every camera is above the floor
    assert res.cameras.metadata["world"].startswith("floor")


def test_calibration_toml_round_trip(calibrated, tmp_path):
    path = tmp_path / "calibration.toml"
    calibrated.cameras.to_toml(path)
    back = CameraGroup.from_toml(path)
    np.testing.assert_allclose(back.centers, calibrated.cameras.centers, atol=1e-6)
    assert back.metadata["error"] == pytest.approx(calibrated.mean_error_px)


def _corner_problem(n_views=25, noise=0.2, seed=3):
    rig, board = make_rig(), default_board()
    rng = np.random.default_rng(seed)
    R, T = sample_board_poses(rig, board, n_views, rng=rng)
    W = np.einsum("fij,pj->fpi", rodrigues_to_matrix(R), board.points_3d) + T[:, None]
    px = np.stack([cam.project(W) for cam in rig])         # (cams, views, points, 2): the observation order
    seen = np.stack([cam.in_image(px[c]) & _faces_all(cam, board, R, T)[:, None] for c, cam in enumerate(rig)])
    return rig, board, R, T, px, seen, rng.normal(0, noise, px.shape)


def _faces_all(cam, board, R, T):
    return np.array([_faces(cam, board, r, t, max_deg=75) for r, t in zip(R, T)])


def test_bundle_adjust_solvers_agree():
    rig, board, R, T, px, seen, noise = _corner_problem()
    ci, vi, pi = np.nonzero(seen)
    obs = px[ci, vi, pi] + noise[ci, vi, pi]
    cams = np.array([np.r_[c.rotation, c.translation, c.matrix[0, 0], c.matrix[1, 1], c.matrix[0, 2], c.matrix[1, 2],
                           c.distortion, np.zeros(8 - c.distortion.size)] for c in rig])
    boards = np.c_[R, T]
    start = cams.copy()
    start[1:, 3:6] += 15.0
    start[:, 6:8] *= 1.01
    out = {s: bundle_adjust(start, boards, board.points_3d, ci, vi, pi, obs, solver=s) for s in ("schur", "scipy")}
    for s, (c, b, info) in out.items():
        assert info.success, (s, info.message)
        err = np.linalg.norm(reprojection_residuals(c, b, board.points_3d, ci, vi, pi, obs), axis=1)
        assert err.mean() < 0.3, s
        np.testing.assert_array_equal(c[0, :6], start[0, :6])  # the gauge camera stays put
    np.testing.assert_allclose(out["schur"][0][:, 3:6], out["scipy"][0][:, 3:6], atol=0.05)
    np.testing.assert_allclose(out["schur"][0][:, 6:8], out["scipy"][0][:, 6:8], rtol=1e-4)


@pytest.mark.parametrize("solver", ["schur", "scipy"])
def test_weights_zero_drop_corners_and_equal_weights_change_nothing(solver):
    # Observations of one camera shifted 30 px (a wrong detection): with weight 0 they are as if dropped
    # (Observations.where), with every weight 1 the fit is the unweighted one bit for bit.
    from sportspose.pipeline.calibration.rig import Observations

    rig, board, R, T, px, seen, noise = _corner_problem(n_views=12)
    ci, vi, pi = np.nonzero(seen)
    pix = px[ci, vi, pi] + noise[ci, vi, pi]
    bad = np.zeros(ci.size, bool)
    bad[np.flatnonzero(ci == 2)[:40]] = True
    pix[bad] += 30.0
    cams = np.array([np.r_[c.rotation, c.translation, c.matrix[0, 0], c.matrix[1, 1], c.matrix[0, 2], c.matrix[1, 2],
                           c.distortion, np.zeros(8 - c.distortion.size)] for c in rig])
    boards = np.c_[R, T]
    obs = Observations(points=pix, frames=vi, cameras=ci, corners=pi)
    kw = dict(solver=solver, loss="linear", intrinsics="fixed", max_iterations=20)
    plain = obs.adjust(cams, boards, board.points_3d, **kw)
    ones = Observations(pix, vi, ci, pi, weights=np.ones(len(obs))).adjust(cams, boards, board.points_3d, **kw)
    np.testing.assert_array_equal(plain[0], ones[0])
    zeroed = Observations(pix, vi, ci, pi, weights=np.where(bad, 0.0, 1.0)).adjust(cams, boards, board.points_3d, **kw)
    kept = obs.where(~bad)
    assert len(kept) == len(obs) - bad.sum() and np.array_equal(kept.points, pix[~bad])
    dropped = kept.adjust(cams, boards, board.points_3d, **kw)
    np.testing.assert_allclose(zeroed[0], dropped[0], rtol=1e-6, atol=1e-6)
    # and the shifted corners pull the unweighted fit away from the truth
    assert np.abs(plain[0][2, 3:6] - cams[2, 3:6]).max() > 5 * np.abs(zeroed[0][2, 3:6] - cams[2, 3:6]).max()
    with pytest.raises(ValueError, match=r"weights has shape \(3,\)"):
        Observations(pix, vi, ci, pi, weights=np.ones(3)).adjust(cams, boards, board.points_3d, **kw)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    cams = np.array([[0.1, 0.2, -0.1, 10, 20, 3000, 1200, 1210, 960, 600, -0.1, 0.08, 0.001, -0.002, -0.02, 0, 0, 0],
                     [0.3, -0.2, 0.1, -10, 5, 3500, 1100, 1110, 950, 610, -0.12, 0.05, 0.0, 0.001, 0.01, 0, 0, 0]])
    boards = np.c_[rng.normal(0, 0.3, (3, 3)), rng.normal(0, 200, (3, 3))]
    pts = np.c_[rng.uniform(0, 500, (24, 2)), np.zeros(24)]
    oc, ov, op = rng.integers(0, 2, 60), rng.integers(0, 3, 60), rng.integers(0, 24, 60)
    obs = rng.normal(size=(60, 2))
    res, J = _residuals_and_jacobian(cams, boards, pts, oc, ov, op, obs)
    np.testing.assert_allclose(res, reprojection_residuals(cams, boards, pts, oc, ov, op, obs), atol=1e-9)
    for block, arr, _index in (("cam", cams, oc), ("view", boards, ov)):
        for k in range(arr.shape[1]):
            h = 1e-6 * max(1.0, np.abs(arr[:, k]).max())
            up, down = arr.copy(), arr.copy()
            up[:, k] += h
            down[:, k] -= h
            args = (up, boards) if block == "cam" else (cams, up)
            args_d = (down, boards) if block == "cam" else (cams, down)
            num = (reprojection_residuals(*args, pts, oc, ov, op, obs)
                   - reprojection_residuals(*args_d, pts, oc, ov, op, obs)) / (2 * h)
            col = k if block == "cam" else 18 + k
            np.testing.assert_allclose(J[:, :, col], num, rtol=1e-4, atol=1e-5 * np.abs(num).max() + 1e-9)


def test_rodrigues_derivatives_match_opencv():
    r = np.vstack([np.random.default_rng(1).normal(size=(5, 3)), np.zeros(3)])
    R, dR = rodrigues_with_jacobian(r)
    for i in range(len(r)):
        Rc, Jc = cv2.Rodrigues(r[i])
        np.testing.assert_allclose(R[i], Rc, atol=1e-12)
        np.testing.assert_allclose(dR[i], Jc.reshape(3, 3, 3), atol=1e-12)


def _scipy_rho(s, loss):
    """rho(s) as scipy.optimize.least_squares defines it, read from its public cost.

    With a zero Jacobian the solver stops at x0, where ``cost = 0.5 * sum(rho(f**2))``
    (f_scale 1): one residual of value sqrt(s) gives rho(s) = 2 * cost.
    """
    from scipy.optimize import least_squares
    return np.array([2 * least_squares(lambda x, r=np.sqrt(v): np.array([r]), [0.0], jac=lambda x: np.zeros((1, 1)),
                                       loss=loss).cost for v in np.ravel(s)])


@pytest.mark.parametrize("loss", LOSSES)
def test_robust_loss_is_scipys(loss):
    # The Schur solver applies rho itself (cost and IRLS weight rho'): both must be scipy's loss,
    # so that solver="schur" and solver="scipy" minimise the same thing.
    s = np.r_[0.0, 0.01, 0.3, 0.999, 1.001, 1.7, 4.0, 25.0, 400.0]
    rho, weight = robust_loss(s, loss)
    np.testing.assert_allclose(rho, _scipy_rho(s, loss), rtol=1e-12, atol=1e-15)
    h = 1e-6 * np.maximum(s, 1e-3)
    numeric = (_scipy_rho(s + h, loss) - _scipy_rho(np.maximum(s - h, 0.0), loss)) / (s + h - np.maximum(s - h, 0.0))
    np.testing.assert_allclose(weight, numeric, rtol=1e-5)


# ---------------------------------------------------------------------------
# bad input
def _obs_from(rig, px, seen):
    pts = np.where(seen[..., None], px, np.nan)
    return BoardObservations(rig.names, tuple(c.size for c in rig), pts, np.arange(px.shape[1]))


def test_camera_that_never_shares_a_view_is_named():
    rig, board, R, T, px, seen, noise = _corner_problem(n_views=40)
    seen = seen.copy()
    alone = seen[6] & ~seen[:6].any(axis=0).any(axis=-1)[:, None]
    # cam_07 keeps only frames in which no other camera sees the board; the others lose those frames.
    others = seen[:6].any(axis=-1).any(axis=0)
    seen[6] = seen[6] & ~others[:, None]
    seen[6, :12] = False
    seen[6, 12:] = seen[6, 12:] | False
    for f in range(12, 40):  # give cam_07 views of its own: hide the others in those frames
        if _faces(rig[6], board, R[f], T[f], max_deg=75) and rig[6].in_image(px[6, f]).all():
            seen[:6, f] = False
            seen[6, f] = True
    n_views = int(seen[6].any(axis=-1).sum())
    assert n_views >= 6 and not alone.all()
    with pytest.raises(InputError, match=rf"camera cam_07 never shares a board view with another camera "
                                         rf"\(it had {n_views} board views\)"):
        calibrate_rig(_obs_from(rig, px + noise, seen), board)


def test_too_few_detections_for_intrinsics():
    rig, board, R, T, px, seen, noise = _corner_problem(n_views=25)
    seen = seen.copy()
    keep = np.flatnonzero(seen[2].any(axis=-1))[:2]
    mask = np.zeros(seen.shape[1], bool)
    mask[keep] = True
    seen[2] &= mask[:, None]
    with pytest.raises(InputError, match=r"camera cam_03: too few detections for intrinsics: .* in \d+ frames but at least \d+"):
        calibrate_rig(_obs_from(rig, px + noise, seen), board)


def test_unknown_options_and_floor_without_frame(capture):
    with pytest.raises(InputError, match="world is 'ceiling'"):
        CalibrationParams(world="ceiling")
    with pytest.raises(InputError, match="world='floor' needs floor_frame"):
        CalibrationParams(world="floor")
    with pytest.raises(InputError, match="reference camera 'cam_99' is not among the inputs"):
        calibrate_rig(capture["obs"], capture["board"], params=CalibrationParams(reference_camera="cam_99"))


def test_unreadable_video(tmp_path):
    bad = tmp_path / "cam_01.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InputError, match=r"cam_01.mp4: unreadable video"):
        detect_inputs([bad], default_board(), progress=False)
    assert main(["calibrate", str(bad), str(bad.with_name("cam_02.mp4")), "--out", str(tmp_path / "c.toml")]) == 2


def test_video_frames_every_k(tmp_path, capture):
    path = tmp_path / "cam_01.avi"
    img = next(iter(capture["images"].values()))
    small = cv2.resize(img, (480, 300))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (480, 300), isColor=False)
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for _ in range(7):
        writer.write(small)
    writer.release()
    frames = list(camera_frames(path, every=3))
    assert [i for i, _ in frames] == [0, 3, 6]
    assert frames[0][1].shape == (300, 480)


def test_cameras_are_named_by_file_stem_as_detect_matches_them(tmp_path, capture):
    from sportspose.pipeline.detection.video import find_camera_videos
    img = cv2.resize(next(iter(capture["images"].values())), (480, 300))
    path = tmp_path / "lab.cam_01.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (480, 300), isColor=False)
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    writer.write(img)
    writer.release()
    obs = detect_inputs([path], capture["board"], progress=False)
    assert obs.names == ("lab.cam_01",)
    assert find_camera_videos(tmp_path, obs.names) == {"lab.cam_01": path}


def test_cli_calibrates_image_folders(capture, tmp_path, capsys):
    """Three neighbouring cameras written as JPEG folders, through ``sportspose calibrate``."""
    board = capture["board"]
    n_frames = capture["obs"].n_frames
    blank = np.full((1200, 1920), 110, np.uint8)
    dirs = []
    for c in range(3):
        d = tmp_path / capture["rig"].names[c]
        d.mkdir()
        for f in range(n_frames):
            cv2.imwrite(str(d / f"{f:04d}.jpg"), capture["images"].get((c, f), blank), [cv2.IMWRITE_JPEG_QUALITY, 95])
        dirs.append(str(d))
    out = tmp_path / "calibration.toml"
    assert main(["calibrate", *dirs, "--out", str(out)]) == 0
    group = CameraGroup.from_toml(out)
    assert group.names == ("cam_01", "cam_02", "cam_03")
    assert group.metadata["error"] < 0.6
    import csv
    with open(tmp_path / "calibration_report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["camera", "n_views", "n_rejected", "n_points", "mean_px", "median_px", "rms_px", "p95_px",
                             "coverage", "radial_reach", "intrinsics", "frame_offset", "folded"]
    assert [r["camera"] for r in rows] == ["cam_01", "cam_02", "cam_03", "all"]
    # The CSV convention: the "all" row has no coverage (NaN), written as empty fields.
    assert rows[3]["coverage"] == rows[3]["radial_reach"] == rows[3]["folded"] == ""
    # The "all" row is every corner: the cameras' counts add up, its mean is the file's error.
    assert int(rows[3]["n_points"]) == sum(int(r["n_points"]) for r in rows[:3])
    assert float(rows[3]["mean_px"]) == pytest.approx(group.metadata["error"], abs=1e-4)
    for r in rows:
        assert 0 < float(r["median_px"]) <= float(r["p95_px"]) < 3.0
        assert float(r["mean_px"]) <= float(r["rms_px"])                   # the RMS weighs the large ones more
    for r in rows[:3]:
        assert r["intrinsics"] == "views" and 0 < float(r["coverage"]) <= 1 and int(r["frame_offset"]) == 0
    # The rendered lenses invert over the whole image. With the board in the middle 36 % of the images, k3 free
    # folds two of the fitted ones back at the edges; their corners fit as well with k3 = 0, so it is held there
    # (and said), and the lens then inverts everywhere: every pixel has a ray again (how good a ray at the border
    # is, the corners there cannot tell: that is the k3 and coverage warning's point).
    printed = capsys.readouterr().out
    held = [line.removeprefix("warning: camera ").split(":")[0] for line in printed.splitlines()
            if "k3 is held at 0" in line]
    assert held and set(held) <= set(group.names), printed
    for r in rows[:3]:
        truth, cam = capture["rig"][r["camera"]], group[r["camera"]]
        assert not lens_fold(truth).folded.any()
        folds = f"camera {r['camera']}: its lens model folds back inside the image: {float(r['folded']):.1%}"
        assert (folds in printed) == (float(r["folded"]) > FOLD_MIN_FRACTION), (r["camera"], r["folded"])
        if r["camera"] in held:
            assert cam.distortion[4] == 0.0 and float(r["folded"]) == 0.0
            line = next(w for w in printed.splitlines() if w.startswith(f"warning: camera {r['camera']}: its fitted"))
            before, after = (float(v) for v in line.split("(RMS ")[1].split(" px)")[0].split(" -> "))
            assert after <= 1.02 * before
    # The coverage plot: one panel per camera holding that camera's corners.
    assert cv2.imread(str(tmp_path / "calibration_coverage.png")) is not None
    report = (tmp_path / "calibration_report.txt").read_text()
    assert all(name in report for name in group.names) and "converged" in report
    # The PNG decodes to the figure's size (12 x 5.5 in at 110 dpi) and shows the cameras
    # (matplotlib's tab:blue markers), not a blank page.
    img = cv2.imread(str(tmp_path / "calibration_cameras.png"))
    assert img is not None and img.shape == (605, 1320, 3)
    blue = np.abs(img.astype(int) - [180, 119, 31]).max(axis=-1) < 30          # BGR
    assert blue.sum() > 200 and (img < 128).any(axis=-1).mean() > 0.005
    assert board.n_markers == 6


def test_cli_calibrates_videos(capture, tmp_path):
    """The same capture as three cameras' MJPG videos, every frame, through ``sportspose calibrate``."""
    n_frames = capture["obs"].n_frames
    blank = np.full((1200, 1920), 110, np.uint8)
    paths = []
    for c in range(3):
        path = tmp_path / f"{capture['rig'].names[c]}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1920, 1200), isColor=False)
        if not writer.isOpened():
            pytest.skip("this OpenCV build cannot write MJPG video")
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
        for f in range(n_frames):
            writer.write(capture["images"].get((c, f), blank))
        writer.release()
        paths.append(str(path))
    out = tmp_path / "rig.toml"
    assert main(["calibrate", *paths, "--every", "1", "--out", str(out)]) == 0
    group = CameraGroup.from_toml(out)
    assert group.names == ("cam_01", "cam_02", "cam_03")
    assert group.metadata["error"] < 0.8
    truth = capture["rig"]
    for name in group.names:
        f_true = truth[name].matrix[0, 0]
        assert abs(group[name].matrix[0, 0] - f_true) / f_true < 0.01, name
    # camera-to-camera distances need no alignment of the world frames
    got, want = group.centers, truth.subset(group.names).centers
    np.testing.assert_allclose(np.linalg.norm(got[1:] - got[0], axis=1),
                               np.linalg.norm(want[1:] - want[0], axis=1), atol=15.0)


@pytest.mark.parametrize("kind", ["aruco", "charuco"])
def test_board_seen_through_its_back_is_found_mirrored(kind):
    """A board seen from behind (a print on film, a back-lit board) shows its markers mirrored: the corners
    are found, each in its place, and the view is flagged mirrored."""
    rig, board = make_rig(), lab_board(kind)
    cam = rig[0]
    R, T = sample_board_poses(rig.subset([cam.name]), board, 1, rng=np.random.default_rng(3), min_views=1)
    # turn the board half round about its vertical axis through its centre: the camera now sees its back
    Rb = rodrigues_to_matrix(R[0]) @ np.diag([-1.0, 1.0, -1.0])
    c = rodrigues_to_matrix(R[0]) @ board.center_3d + T[0]
    tb = c - Rb @ board.center_3d
    rb = cv2.Rodrigues(Rb)[0].ravel()
    img = render_board_view(cam, board, rb, tb, supersample=2, rng=np.random.default_rng(0))
    truth = cam.project(board.points_3d @ Rb.T + tb)
    pts, mirrored = make_detector(board).detect(img)
    assert mirrored
    err = np.linalg.norm(pts - truth, axis=1)
    assert np.isfinite(err).sum() >= board.min_view_points and np.nanmax(err) < 0.5
    # the view seen from the front is not flagged
    front = render_board_view(cam, board, R[0], T[0], supersample=2, rng=np.random.default_rng(0))
    assert not make_detector(board).detect(front)[1]


def test_cli_chessboard_intrinsics_per_camera_then_fixed_in_the_rig(tmp_path, capsys):
    """The README's workflow: one camera at a time gives intrinsics (a chessboard), ``--intrinsics`` fixes them."""
    capture = _render_capture("chessboard")
    board_file = tmp_path / "chess.toml"
    board_file.write_text('type = "chessboard"\ninner_corners_x = 9\ninner_corners_y = 6\nsquare_length_mm = 80.0\n')
    blank = np.full((1200, 1920), 110, np.uint8)
    dirs = []
    for c in range(2):
        d = tmp_path / capture["rig"].names[c]
        d.mkdir()
        for f in range(capture["obs"].n_frames):
            cv2.imwrite(str(d / f"{f:04d}.png"), capture["images"].get((c, f), blank))
        dirs.append(d)
    files = []
    for d in dirs:
        out = tmp_path / f"{d.name}_intrinsics.toml"
        assert main(["calibrate", str(d), "--board", str(board_file), "--out", str(out), "--no-progress"]) == 0
        files += ["--intrinsics", str(out)]
    single = {d.name: CameraGroup.from_toml(tmp_path / f"{d.name}_intrinsics.toml")[d.name] for d in dirs}
    for name, cam in single.items():
        truth = capture["rig"][name]
        np.testing.assert_allclose(cam.matrix[[0, 1], [0, 1]], truth.matrix[[0, 1], [0, 1]], rtol=0.01)
        assert np.allclose(cam.translation, 0.0)                   # one camera: its own frame is the world
    rig_out = tmp_path / "calibration.toml"
    capsys.readouterr()
    assert main(["calibrate", *map(str, dirs), "--board", str(board_file), *files, "--out", str(rig_out),
                 "--no-progress"]) == 0
    assert "file: " in capsys.readouterr().out
    rig = CameraGroup.from_toml(rig_out)
    for name, cam in single.items():
        np.testing.assert_array_equal(rig[name].matrix, cam.matrix)  # kept, not refined
    truth = capture["rig"].subset(rig.names)
    assert abs(np.linalg.norm(rig.centers[1] - rig.centers[0]) - np.linalg.norm(truth.centers[1] - truth.centers[0])) < 10
