"""`sportspose calibration compare`: two calibrations of one rig, their differences and reference-free scores."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from sportspose.pipeline.calibration.board_detection import BoardObservations
from sportspose.pipeline.calibration.board_print import board_image
from sportspose.pipeline.calibration.compare import (
    align_similarity,
    board_score,
    compare_calibrations,
    distortion_field,
)
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.protocols.board import load_board
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig
from sportspose.qa.synth.board_views import lab_board, render_board_view, sample_board_poses

DATA = Path(__file__).parent / "data" / "caliscope_charuco"
COLUMNS = "camera,focal_diff_pct,principal_point_diff_px,distortion_diff_mean_px,distortion_diff_max_px,rotation_diff_deg,centre_diff_mm"


def _moved(group: CameraGroup, s: float, Q: np.ndarray, T: np.ndarray) -> CameraGroup:
    """The same rig in another world: x_new = s Q x + T (translations scaled, as a calibration in other units)."""
    cams = []
    for c in group:
        R = c.R @ Q.T
        centre = s * Q @ c.center + T
        cams.append(c.replace(rotation=matrix_to_rodrigues(R), translation=-R @ centre))
    return CameraGroup(tuple(cams), {})


def _rig_and_other_world():
    rig = make_rig(n_cams=4)
    Q = rodrigues_to_matrix(np.array([0.3, -0.2, 1.1]))
    return rig, Q


def test_the_same_rig_in_another_world_shows_no_difference():
    rig, Q = _rig_and_other_world()
    other = _moved(rig, 1.7, Q, np.array([300.0, -50.0, 2000.0]))
    s, Q_fit, _ = align_similarity(other, rig)
    assert s == pytest.approx(1.7, rel=1e-9)
    np.testing.assert_allclose(Q_fit, Q, atol=1e-12)
    cmp = compare_calibrations(rig, other)
    for c in cmp.cameras:
        assert abs(c.focal_diff_pct) < 1e-9 and c.principal_point_diff_px < 1e-9
        assert c.rotation_diff_deg < 1e-5 and c.centre_diff_mm < 1e-6 and c.distortion_diff_max_px < 1e-9
    assert all(d < 1e-5 for _, _, d in cmp.pairs)


def test_known_changes_are_found():
    """cam_01 focal +1 %, cam_02 its k1 changed, cam_03 turned 1 deg about its optical axis."""
    rig, Q = _rig_and_other_world()
    cams = list(rig)
    cams[0] = cams[0].replace(matrix=cams[0].matrix * np.array([[1.01, 1, 1], [1, 1.01, 1], [1, 1, 1]]))
    d = cams[1].distortion.copy()
    d[0] += 0.02
    cams[1] = cams[1].replace(distortion=d)
    turn = rodrigues_to_matrix(np.array([0.0, 0.0, np.radians(1.0)]))
    cams[2] = cams[2].replace(rotation=matrix_to_rodrigues(turn @ cams[2].R), translation=turn @ cams[2].translation)
    b = _moved(CameraGroup(tuple(cams), {}), 1.0, Q, np.array([10.0, 20.0, 30.0]))
    cmp = compare_calibrations(rig, b)
    by = {c.name: c for c in cmp.cameras}
    assert by["cam_01"].focal_diff_pct == pytest.approx(1.0, abs=1e-9)
    assert by["cam_04"].focal_diff_pct == pytest.approx(0.0, abs=1e-9)
    # Alignment-free: every pair with cam_03 is 1 deg off, every other pair 0.
    for i, j, deg in cmp.pairs:
        assert deg == pytest.approx(1.0 if "cam_03" in (i, j) else 0.0, abs=1e-6)
    # After the alignment most of the turn stays with cam_03 (the mean rotation takes a quarter of it).
    assert by["cam_03"].rotation_diff_deg == pytest.approx(0.75, abs=0.01)
    # The lens field, independently by OpenCV: each pixel's ray by A (undistortPoints), back by B (projectPoints).
    a_cam, b_cam = rig["cam_02"], b["cam_02"]
    xs, ys, field = distortion_field(a_cam, b_cam)
    u = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    x = cv2.undistortPoints(u.reshape(-1, 1, 2), a_cam.matrix, a_cam.distortion, None, None, None, crit).reshape(-1, 2)
    rays = np.column_stack([x, np.ones(len(u))])
    pb = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), a_cam.matrix, b_cam.distortion)[0].reshape(-1, 2)
    ref = np.linalg.norm(pb - u, axis=1).reshape(field.shape)
    ok = np.isfinite(field)
    assert ok.all()
    np.testing.assert_allclose(field[ok], ref[ok], atol=1e-4)
    assert by["cam_02"].distortion_diff_max_px == pytest.approx(ref[ok].max(), abs=1e-4)
    assert by["cam_02"].distortion_diff_mean_px > 1.0 and by["cam_01"].distortion_diff_max_px < 1e-9


def test_mismatched_rigs_are_named():
    rig = make_rig(n_cams=4)
    with pytest.raises(InputError, match=r"do not hold the same cameras: cam_04 in only one"):
        compare_calibrations(rig, rig.subset(["cam_01", "cam_02", "cam_03"]))


@pytest.fixture(scope="module")
def caliscope_scores():
    board = load_board(DATA / "BOARD.toml")
    with np.load(DATA / "corners_sportspose.npz", allow_pickle=False) as z:
        points, names = z["points"], tuple(str(n) for n in z["names"])
    obs = BoardObservations(names, ((1280.0, 720.0),) * len(names), points, np.arange(points.shape[1]))
    ours = calibrate_rig(obs, board)
    theirs = load_calibration(DATA / "camera_array.toml")
    return dict(ours=ours, theirs=theirs, board=board, points=points, names=names,
                ours_score=board_score(ours.cameras, points, names, board,
                                       offsets=dict(zip(names, ours.frame_offsets))),
                theirs_score=board_score(theirs, points, names, board))


def test_caliscope_recording_scores_each_calibration_without_a_reference(caliscope_scores):
    """On caliscope's own recording our calibration reprojects the board better than caliscope's does, by both
    reference-free scores; caliscope's is scored with the offsets that suit it best (none), ours with its own."""
    ours, theirs = caliscope_scores["ours_score"], caliscope_scores["theirs_score"]
    assert ours.frame_offsets == {"cam_0": 0, "cam_1": 1, "cam_2": 0, "cam_3": 0} and ours.offsets_from == "metadata"
    assert theirs.frame_offsets == {"cam_0": 0, "cam_1": 0, "cam_2": 0, "cam_3": 0} and theirs.offsets_from == "estimated"
    assert ours.board_geometry_median_mm < 0.4 < 0.5 < theirs.board_geometry_median_mm < 0.7
    assert ours.heldout_median_px < 1.3 < 1.4 < theirs.heldout_median_px < 2.0
    # The estimate finds our rig's own offset too.
    again = board_score(caliscope_scores["ours"].cameras, caliscope_scores["points"], caliscope_scores["names"],
                        caliscope_scores["board"])
    assert again.frame_offsets == ours.frame_offsets


def test_caliscope_recording_differences(caliscope_scores):
    cmp = compare_calibrations(caliscope_scores["ours"].cameras, caliscope_scores["theirs"])
    assert cmp.matched_by == "name" and cmp.scale == pytest.approx(1.0, abs=0.01)
    for c in cmp.cameras:
        assert abs(c.focal_diff_pct) < 1.1 and 15 < c.principal_point_diff_px < 50
        assert 1.0 < c.rotation_diff_deg < 3.5 and c.centre_diff_mm < 25
    assert max(d for _, _, d in cmp.pairs) > 4.0


def _render_folders(tmp_path, rig, board, n_frames=6):
    rng = np.random.default_rng(11)
    R, T = sample_board_poses(rig, board, n_frames, rng=rng, min_views=4, max_tilt_deg=30.0)
    texture = board_image(board, px_per_mm=1.5, white=235, black=25)
    folders = []
    for cam in rig:
        folder = tmp_path / cam.name
        folder.mkdir()
        for f in range(n_frames):
            img = render_board_view(cam, board, R[f], T[f], texture=texture, supersample=2, rng=rng)
            cv2.imwrite(str(folder / f"{f:03d}.png"), img)
        folders.append(folder)
    return folders


def test_cli_compare_with_board_footage(tmp_path, capsys):
    """Rendered footage of a 4-camera rig: the true calibration against one with cam_02 turned by 2 deg."""
    rig = make_rig(n_cams=4)
    board = lab_board("charuco")
    folders = _render_folders(tmp_path, rig, board)
    board_file = tmp_path / "board.toml"
    board_file.write_text(f'type = "charuco"\ndictionary = "{board.dictionary}"\nsquares_x = {board.squares_x}\n'
                          f'squares_y = {board.squares_y}\nsquare_length_mm = {board.square_length_mm}\n'
                          f'marker_length_mm = {board.marker_length_mm}\n')
    truth = tmp_path / "truth.toml"
    rig.to_toml(truth)
    cams = list(rig)
    turn = rodrigues_to_matrix(np.array([np.radians(2.0), 0.0, 0.0]))
    cams[1] = cams[1].replace(rotation=matrix_to_rodrigues(turn @ cams[1].R), translation=turn @ cams[1].translation)
    off = tmp_path / "off.toml"
    CameraGroup(tuple(cams), {"frame_offsets": {"cam_01": 0}}).to_toml(off)
    out = tmp_path / "cmp"
    code = main(["calibration", "compare", str(truth), str(off), "--board-footage", *map(str, folders),
                 "--board", str(board_file), "--out", str(out), "--no-progress"])
    text = capsys.readouterr().out
    assert code == 0, text
    lines = (out / "compare.csv").read_text().splitlines()
    assert lines[0] == COLUMNS and len(lines) == 5
    rows = {r.split(",")[0]: [float(v) for v in r.split(",")[1:]] for r in lines[1:]}
    assert rows["cam_02"][4] > 1.0 and max(rows[n][4] for n in ("cam_01", "cam_03", "cam_04")) < 1.0
    scores = (out / "board_scores.csv").read_text().splitlines()
    assert scores[0] == "calibration,board_geometry_median_mm,heldout_median_px"
    good = [float(v) for v in scores[1].split(",")[1:]]
    bad = [float(v) for v in scores[2].split(",")[1:]]
    assert scores[1].startswith("truth.toml,") and scores[2].startswith("off.toml,")
    assert good[0] < 0.5 and good[1] < 0.5 and bad[1] > 3 * good[1] and bad[0] > good[0]
    summary = (out / "compare.txt").read_text()
    assert summary == text.split("wrote ")[0] and "frame offsets metadata: none" in summary
    assert "frame offsets estimated: none" in summary and "the held-out error favours truth.toml" in summary
    import matplotlib.image as mpimg

    png = mpimg.imread(out / "distortion_diff.png")
    assert png.ndim == 3 and png.shape[1] > 600 and png[..., :3].std() > 0.05
    # rerun: the same bytes
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["calibration", "compare", str(truth), str(off), "--board-footage", *map(str, folders),
                 "--board", str(board_file), "--out", str(out), "--no-progress"]) == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_cli_compare_bad_input(tmp_path, capsys):
    rig = make_rig(n_cams=3)
    a = tmp_path / "a.toml"
    rig.to_toml(a)
    code = main(["calibration", "compare", str(a), str(a), "--board", str(a), "--out", str(tmp_path / "o")])
    assert code == 2 and "--board is given without --board-footage" in capsys.readouterr().err
    code = main(["calibration", "compare", str(a), str(DATA / "camera_array.toml"), "--out", str(tmp_path / "o")])
    assert code == 2
    assert "share no camera name and hold 3 and 4 cameras" in capsys.readouterr().err


def test_two_cameras_score_the_board_geometry_only(caliscope_scores):
    names = caliscope_scores["names"][:2]
    s = board_score(caliscope_scores["theirs"], caliscope_scores["points"][:2], names, caliscope_scores["board"])
    assert np.isnan(s.heldout_median_px) and s.n_heldout == 0 and s.offsets_from == "none (2 cameras)"
    assert 0.0 < s.board_geometry_median_mm < 2.0


def test_cli_compare_on_caliscopes_recording(caliscope_scores, tmp_path, capsys):
    """The real recording through the command: our calibration (its frame offsets in its metadata) against
    caliscope's camera_array.toml, scored on sportspose's detections of the four videos."""
    ours = tmp_path / "ours.toml"
    group = caliscope_scores["ours"].cameras
    offsets = dict(zip(group.names, caliscope_scores["ours"].frame_offsets))
    CameraGroup(group.cameras, {**group.metadata, "frame_offsets": offsets}).to_toml(ours)
    out = tmp_path / "cmp"
    code = main(["calibration", "compare", str(ours), str(DATA / "camera_array.toml"), "--board-corners",
                 str(DATA / "corners_sportspose.npz"), "--board", str(DATA / "charuco.toml"), "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    rows = [r.split(",") for r in (out / "board_scores.csv").read_text().splitlines()[1:]]
    assert [r[0] for r in rows] == ["ours.toml", "camera_array.toml"]
    (o_mm, o_px), (c_mm, c_px) = [(float(r[1]), float(r[2])) for r in rows]
    assert o_mm == pytest.approx(caliscope_scores["ours_score"].board_geometry_median_mm, abs=1e-3)
    assert c_px == pytest.approx(caliscope_scores["theirs_score"].heldout_median_px, abs=1e-3)
    assert o_mm < c_mm and o_px < c_px
    assert "frame offsets metadata: cam_1 +1" in text and "frame offsets estimated: none" in text
    lines = (out / "compare.csv").read_text().splitlines()
    assert lines[0] == COLUMNS and [r.split(",")[0] for r in lines[1:]] == ["cam_0", "cam_1", "cam_2", "cam_3"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, points=np.zeros((4, 3, 5, 2)), names=np.array(["a", "b", "c", "d"]))
    code = main(["calibration", "compare", str(ours), str(DATA / "camera_array.toml"), "--board-corners", str(bad),
                 "--board", str(DATA / "charuco.toml"), "--out", str(tmp_path / "cmp2")])
    assert code == 2
    assert "key 'points' has shape (4, 3, 5, 2) but the board has 12 corners" in capsys.readouterr().err
