import cv2
import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.protocols.errors import InputError


def random_camera(rng, name="cam", n_dist=5, fisheye=False):
    K = np.array([[1500 + 100 * rng.random(), 0.0, 960 + 10 * rng.standard_normal()],
                  [0, 1490 + 100 * rng.random(), 600 + 10 * rng.standard_normal()],
                  [0, 0, 1]])
    if fisheye:
        dist = rng.normal(0, 0.02, 4)
    else:
        dist = np.array([-0.25, 0.08, 0.001, -0.0015, -0.01, 0.02, -0.01, 0.005])[:n_dist]
    return Camera(name=name, size=(1920, 1200), matrix=K, distortion=dist,
                  rotation=rng.normal(0, 0.5, 3), translation=np.array([100.0, -50.0, 4000.0]) + rng.normal(0, 50, 3),
                  fisheye=fisheye)


@pytest.mark.parametrize("n_dist", [4, 5, 8])
def test_project_agrees_with_opencv(n_dist):
    rng = np.random.default_rng(n_dist)
    cam = random_camera(rng, n_dist=n_dist)
    pts = rng.uniform(-1000, 1000, (500, 3))
    ours = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, cam.rotation, cam.translation, cam.matrix, cam.distortion)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)


def test_project_fisheye_agrees_with_opencv():
    rng = np.random.default_rng(3)
    cam = random_camera(rng, fisheye=True)
    pts = rng.uniform(-1000, 1000, (300, 3))
    ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), cam.rotation, cam.translation,
                                       cam.matrix, cam.distortion)
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-6)


def test_project_keeps_leading_shape_and_nan():
    rng = np.random.default_rng(0)
    cam = random_camera(rng)
    pts = rng.uniform(-500, 500, (4, 17, 3))
    pts[1, 3] = np.nan
    px = cam.project(pts)
    assert px.shape == (4, 17, 2)
    assert np.isnan(px[1, 3]).all() and np.isfinite(np.delete(px.reshape(-1, 2), 20, axis=0)).all()


@pytest.mark.parametrize("fisheye", [False, True])
def test_undistort_inverts_distortion(fisheye):
    rng = np.random.default_rng(7)
    cam = random_camera(rng, n_dist=8, fisheye=fisheye)
    xy = rng.uniform(-0.4, 0.4, (200, 2))
    back = cam.undistort(cam.distort(xy))
    np.testing.assert_allclose(back, xy, atol=1e-9)


def test_undistort_finishes_where_opencvs_iteration_stops_short():
    """A strong k3 (a webcam lens fitted from central views): OpenCV's fixed-point iteration misses some pixels near
    the edge by up to a pixel; Newton's method on the forward model finishes them, and converged pixels keep
    OpenCV's answer bit for bit."""
    K = np.array([[650.0, 0, 638.1], [0, 652.0, 373.0], [0, 0, 1]])
    D = np.array([0.342, -1.779, -0.004, -0.002, 4.045])
    cam = Camera(name="cam_2", size=(1280, 720), matrix=K, distortion=D, rotation=np.zeros(3), translation=np.zeros(3))
    gx, gy = np.meshgrid(np.arange(4.0, 1280, 8), np.arange(4.0, 720, 8))
    px = np.c_[gx.ravel(), gy.ravel()]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    theirs = cv2.undistortPoints(px.reshape(-1, 1, 2), K, D, None, None, None, crit).reshape(-1, 2)
    miss = np.linalg.norm(cam.distort(theirs) - px, axis=1)
    assert miss.max() > 0.5 and (miss > 1e-6).mean() < 0.1              # the case is real, and rare
    ours = cam.undistort(px)
    assert np.linalg.norm(cam.distort(ours) - px, axis=1).max() < 1e-6
    converged = miss <= 1e-6
    np.testing.assert_array_equal(ours[converged], theirs[converged])
    assert cam.undistortable(px).all()                                  # this lens does not fold


def test_center_and_projection_matrix():
    rng = np.random.default_rng(1)
    cam = random_camera(rng, n_dist=4).replace(distortion=np.zeros(4))
    np.testing.assert_allclose(cam.world_to_camera(cam.center), 0, atol=1e-9)
    X = rng.uniform(-500, 500, (10, 3))
    h = np.c_[X, np.ones(10)] @ cam.projection_matrix.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cam.project(X), atol=1e-9)


def test_toml_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    group = CameraGroup(tuple(random_camera(rng, f"cam_{i:02d}", n_dist=(4, 5, 8)[i % 3]) for i in range(3)),
                        {"adjusted": True, "error": 0.8})
    path = tmp_path / "calibration.toml"
    group.to_toml(path)
    text = path.read_text()
    assert "METRES" in text
    back = CameraGroup.from_toml(path)
    assert back.names == group.names and back.metadata["error"] == 0.8
    for a, b in zip(group, back):
        np.testing.assert_allclose(a.matrix, b.matrix)
        np.testing.assert_allclose(a.distortion, b.distortion)
        np.testing.assert_allclose(a.translation, b.translation, rtol=1e-12)
    # translations are metres on disk
    import tomllib
    raw = tomllib.loads(text)
    np.testing.assert_allclose(raw["cam_00"]["translation"], group[0].translation / 1000)


POSE2SIM = """
[cam_1]
name = "int_cam01_img"
size = [ 1088.0, 1920.0]
matrix = [ [ 1681.1, 0.0, 539.5], [ 0.0, 1677.2, 959.5], [ 0.0, 0.0, 1.0]]
distortions = [ -0.04, 0.02, 0.001, -0.0005]
rotation = [ 1.6, -0.9, 0.6]
translation = [ 0.42, 0.91, 4.3]
fisheye = false

[cam_2]
name = "int_cam02_img"
size = [ 1088.0, 1920.0]
matrix = [ [ 1700.0, 0.0, 540.0], [ 0.0, 1700.0, 960.0], [ 0.0, 0.0, 1.0]]
distortions = [ -0.03, 0.01, 0.0, 0.0]
rotation = [ 1.2, 1.1, -1.3]
translation = [ -0.3, 0.8, 4.6]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""


def test_reads_pose2sim_file_cameras_by_name(tmp_path):
    path = tmp_path / "Calib_board.toml"
    path.write_text(POSE2SIM)
    group = CameraGroup.from_toml(path)
    assert group.names == ("int_cam01_img", "int_cam02_img")
    np.testing.assert_allclose(group["int_cam02_img"].translation, [-300, 800, 4600])
    assert group["int_cam01_img"].size == (1088.0, 1920.0)
    sub = group.subset(["int_cam02_img", "int_cam01_img"])
    assert sub.names == ("int_cam02_img", "int_cam01_img")
    with pytest.raises(InputError, match="cam_99 are not in the calibration"):
        group.subset(["cam_99"])


def test_bad_calibration_messages(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(POSE2SIM.replace("distortions = [ -0.03, 0.01, 0.0, 0.0]", "distortions = [ -0.03, 0.01, 0.0]"))
    with pytest.raises(InputError, match=r"\[cam_2\].*distortions has 3 values but expected 4 or 5 or 8"):
        CameraGroup.from_toml(path)
    path.write_text(POSE2SIM.replace('matrix = [ [ 1700.0, 0.0, 540.0], [ 0.0, 1700.0, 960.0], [ 0.0, 0.0, 1.0]]\n', ""))
    with pytest.raises(InputError, match=r"\[cam_2\] lacks key 'matrix'"):
        CameraGroup.from_toml(path)
    with pytest.raises(InputError, match="calibration file not found"):
        CameraGroup.from_toml(tmp_path / "nope.toml")


def test_batched_rodrigues_agrees_with_opencv():
    from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix

    rng = np.random.default_rng(5)
    rvecs = rng.normal(0, 1.2, (4, 6, 3))
    rvecs[0, 0] = 0.0
    R = rodrigues_to_matrix(rvecs)
    assert R.shape == (4, 6, 3, 3)
    for idx in np.ndindex(4, 6):
        np.testing.assert_allclose(R[idx], cv2.Rodrigues(rvecs[idx])[0], atol=1e-12)
    np.testing.assert_allclose(rodrigues_to_matrix(matrix_to_rodrigues(R)), R, atol=1e-12)


def test_solve_symmetric3_matches_linalg_and_flags_degenerate():
    from sportspose.pipeline.linalg import solve_symmetric3

    rng = np.random.default_rng(8)
    A = rng.normal(size=(50, 3, 3))
    M = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    M[0] = np.outer([1.0, 2, 3], [1.0, 2, 3])            # rank 1: degenerate
    b = rng.normal(size=(50, 3))
    x = solve_symmetric3(M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 1, 1], M[:, 1, 2], M[:, 2, 2],
                         b[:, 0], b[:, 1], b[:, 2])
    assert np.isnan(x[0]).all()
    np.testing.assert_allclose(x[1:], np.linalg.solve(M[1:], b[1:, :, None])[..., 0], rtol=1e-8, atol=1e-10)
