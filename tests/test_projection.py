"""The one camera model (pipeline.camera.projection): OpenCV agrees on the pixels and on the Jacobians."""
import cv2
import numpy as np
import pytest

from sportspose.pipeline.camera import projection
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix, skew

STANDARD = np.array([-0.25, 0.08, 0.001, -0.0015, -0.01, 0.02, -0.01, 0.005])
FISHEYE = np.array([0.03, -0.01, 0.004, -0.002])
FOCAL, CENTRE = np.array([1510.0, 1495.0]), np.array([962.0, 598.0])


def _points(rng, n):
    """Camera-frame points in front of the camera, within a 90 degree cone."""
    return np.c_[rng.uniform(-0.6, 0.6, (n, 2)) * 2000, rng.uniform(1500, 2500, n)]


def _K():
    return np.array([[FOCAL[0], 0, CENTRE[0]], [0, FOCAL[1], CENTRE[1]], [0, 0, 1]])


def _opencv(points, coefficients, *, fisheye):
    """cv2's pixels and Jacobian (columns: d/d tvec (= d/d point), d/d (fx, fy), d/d coefficients)."""
    zero = np.zeros(3)
    if fisheye:
        px, J = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, _K(), coefficients)
        # fisheye Jacobian columns: f (2), c (2), k (4), om (3), T (3), alpha (1)
        return px.reshape(-1, 2), J[:, 11:14].reshape(-1, 2, 3), J[:, 0:2].reshape(-1, 2, 2), J[:, 4:8].reshape(-1, 2, 4)
    px, J = cv2.projectPoints(points, zero, zero, _K(), coefficients)
    # columns: rvec (3), tvec (3), f (2), c (2), distortion (n)
    return px.reshape(-1, 2), J[:, 3:6].reshape(-1, 2, 3), J[:, 6:8].reshape(-1, 2, 2), J[:, 10:].reshape(-1, 2, coefficients.size)


@pytest.mark.parametrize("n", [4, 5, 8])
def test_standard_model_pixels_and_jacobian_match_opencv(n):
    rng = np.random.default_rng(n)
    pts, dist = _points(rng, 300), STANDARD[:n]
    px, d_pt, d_f, d_c = _opencv(pts, dist, fisheye=False)
    np.testing.assert_allclose(projection.project(pts, FOCAL, CENTRE, dist), px, atol=1e-8)
    jac = projection.project_jacobian(pts, FOCAL, CENTRE, dist)
    np.testing.assert_allclose(jac.pixels, px, atol=1e-8)
    np.testing.assert_allclose(jac.d_points, d_pt, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.stack([jac.d_focal[:, 0], jac.d_focal[:, 1]], -1), d_f[:, [0, 1], [0, 1]], atol=1e-12)
    assert np.abs(d_f[:, [0, 1], [1, 0]]).max() == 0                      # u does not depend on fy, nor v on fx
    np.testing.assert_allclose(jac.d_coefficients, d_c, rtol=1e-7, atol=1e-7)


def test_fisheye_pixels_and_jacobian_match_opencv():
    rng = np.random.default_rng(11)
    pts = _points(rng, 300)
    px, d_pt, d_f, d_c = _opencv(pts, FISHEYE, fisheye=True)
    np.testing.assert_allclose(projection.project(pts, FOCAL, CENTRE, FISHEYE, fisheye=True), px, atol=1e-8)
    jac = projection.project_jacobian(pts, FOCAL, CENTRE, FISHEYE, fisheye=True)
    np.testing.assert_allclose(jac.pixels, px, atol=1e-8)
    np.testing.assert_allclose(jac.d_points, d_pt, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jac.d_focal, d_f[:, [0, 1], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(jac.d_coefficients, d_c, rtol=1e-6, atol=1e-7)


def _numeric(f, x, h):
    """Central differences of f: (..., m) -> (..., 2), by each of the m entries of x's last axis."""
    cols = []
    for k in range(x.shape[-1]):
        up, down = x.copy(), x.copy()
        up[..., k] += h
        down[..., k] -= h
        cols.append((f(up) - f(down)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("model", ["k1k2p1p2", "k1k2p1p2k3", "rational", "fisheye"])
def test_distortion_jacobian_matches_finite_differences(model):
    rng = np.random.default_rng(5)
    fisheye = model == "fisheye"
    c = FISHEYE if fisheye else STANDARD[:{"k1k2p1p2": 4, "k1k2p1p2k3": 5, "rational": 8}[model]]
    xy = rng.uniform(-0.6, 0.6, (200, 2))
    xy[0] = 0.0                                                             # the fisheye limit r -> 0
    xy[1] = [3e-9, -2e-9]
    xd, d_xy, d_c = projection.distort_jacobian(xy, c, fisheye=fisheye)
    np.testing.assert_allclose(xd, projection.distort(xy, c, fisheye=fisheye), rtol=0, atol=0)
    num_xy = _numeric(lambda v: projection.distort(v, c, fisheye=fisheye), xy, 1e-6)
    np.testing.assert_allclose(d_xy, num_xy, rtol=1e-6, atol=1e-8)
    num_c = _numeric(lambda v: projection.distort(xy, v, fisheye=fisheye), np.broadcast_to(c, (200, c.size)).copy(), 1e-6)
    np.testing.assert_allclose(d_c, num_c, rtol=1e-6, atol=1e-9)
    if fisheye:   # at the centre the lens is the identity
        np.testing.assert_allclose(d_xy[0], np.eye(2), atol=1e-15)


def test_coefficients_broadcast_per_row():
    # The bundle adjustment gives one camera's coefficients per row: the same as one call per camera.
    rng = np.random.default_rng(2)
    pts = _points(rng, 40)
    per_row = np.where(np.arange(40)[:, None] < 20, STANDARD[:5], STANDARD[:5] * 0.5)
    focal = np.where(np.arange(40)[:, None] < 20, FOCAL, FOCAL * 1.1)
    batched = projection.project_jacobian(pts, focal, CENTRE, per_row)
    for rows, scale in ((slice(0, 20), 1.0), (slice(20, 40), 0.5)):
        one = projection.project_jacobian(pts[rows], focal[rows][0], CENTRE, STANDARD[:5] * scale)
        for a, b in zip(batched, one):
            np.testing.assert_allclose(a[rows], b, rtol=1e-14, atol=1e-12)


def test_wrong_number_of_coefficients_is_named():
    with pytest.raises(ValueError, match=r"standard distortion takes 4 or 5 or 8 coefficients, got shape \(6,\)"):
        projection.distort(np.zeros((3, 2)), np.zeros(6))
    with pytest.raises(ValueError, match=r"fisheye distortion takes 4 coefficients, got shape \(5,\)"):
        projection.distort(np.zeros((3, 2)), np.zeros(5), fisheye=True)


@pytest.mark.parametrize("fisheye", [False, True])
def test_camera_world_jacobian_matches_finite_differences_and_opencv(fisheye):
    rng = np.random.default_rng(9)
    cam = Camera(name="c", size=(1920, 1200), matrix=_K(), distortion=FISHEYE if fisheye else STANDARD[:5],
                 rotation=[0.2, -0.3, 0.1], translation=[100.0, -50.0, 2000.0], fisheye=fisheye)
    X = rng.uniform(-600, 600, (100, 3))
    px, J = cam.project_jacobian(X)
    np.testing.assert_allclose(px, cam.project(X), atol=0)
    np.testing.assert_allclose(J, _numeric(cam.project, X, 1e-3), rtol=1e-6, atol=1e-7)
    # OpenCV's derivative by the translation is the derivative by the camera-frame point.
    if fisheye:
        _, Jcv = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), cam.rotation, cam.translation, cam.matrix, cam.distortion)
        d_t = Jcv[:, 11:14].reshape(-1, 2, 3)
    else:
        _, Jcv = cv2.projectPoints(X, cam.rotation, cam.translation, cam.matrix, cam.distortion)
        d_t = Jcv[:, 3:6].reshape(-1, 2, 3)
    np.testing.assert_allclose(J, d_t @ cam.R, rtol=1e-6, atol=1e-9)


def test_skew_is_the_cross_product_and_builds_rotations():
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=(2, 10, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(v), w), np.cross(v, w), atol=1e-14)
    np.testing.assert_allclose(skew(v) + np.swapaxes(skew(v), -1, -2), 0, atol=0)
    for r in v:
        np.testing.assert_allclose(rodrigues_to_matrix(r), cv2.Rodrigues(r)[0], atol=1e-12)


def _mixed_rig():
    """Seven cameras of four lens models, interleaved, around the origin (a CameraGroup groups them)."""
    from sportspose.pipeline.camera.group import CameraGroup
    rng = np.random.default_rng(21)
    models = [(STANDARD[:5], False), (FISHEYE, True), (STANDARD[:4], False), (STANDARD, False),
              (STANDARD[:5] * 0.5, False), (FISHEYE * 2, True), (STANDARD[:4] * -1, False)]
    cams = []
    for i, (d, fisheye) in enumerate(models):
        K = _K() * [[1 + 0.05 * i], [1 - 0.03 * i], [1]]
        K[2] = [0, 0, 1]
        cams.append(Camera(name=f"c{i}", size=(1920, 1200), matrix=K, distortion=d,
                           rotation=rng.uniform(-0.3, 0.3, 3), translation=rng.uniform(-200, 200, 3) + [0, 0, 2500],
                           fisheye=fisheye))
    return CameraGroup(tuple(cams))


def test_rig_projection_is_each_cameras_and_opencvs():
    # CameraGroup.project / project_jacobian: all cameras of one lens model at once
    # (projection.project_cameras), bit-identical to each Camera's own path, which OpenCV checks.
    rig = _mixed_rig()
    assert [m.positions for m in rig._lenses] == [(0, 4), (1, 5), (2, 6), (3,)]
    rng = np.random.default_rng(22)
    X = rng.uniform(-600, 600, (4, 25, 3))
    X[1, 3] = np.nan
    px = rig.project(X)
    pj, J = rig.project_jacobian(X)
    assert px.shape == pj.shape == (4, 25, 7, 2) and J.shape == (4, 25, 7, 2, 3)
    assert np.isnan(px[1, 3]).all() and np.isfinite(np.delete(px.reshape(100, 7, 2), 28, axis=0)).all()
    flat = X.reshape(-1, 3)
    for c, cam in enumerate(rig):
        np.testing.assert_array_equal(px[..., c, :], cam.project(X))
        one_px, one_J = cam.project_jacobian(X)
        np.testing.assert_array_equal(pj[..., c, :], one_px)
        np.testing.assert_array_equal(J[..., c, :, :], one_J)
        ok = np.isfinite(flat).all(axis=1)
        if cam.fisheye:
            ref, Jcv = cv2.fisheye.projectPoints(flat[ok].reshape(-1, 1, 3), cam.rotation, cam.translation,
                                                 cam.matrix, cam.distortion)
            d_t = Jcv[:, 11:14].reshape(-1, 2, 3)
        else:
            ref, Jcv = cv2.projectPoints(flat[ok], cam.rotation, cam.translation, cam.matrix, cam.distortion)
            d_t = Jcv[:, 3:6].reshape(-1, 2, 3)
        np.testing.assert_allclose(px.reshape(-1, 7, 2)[ok, c], ref.reshape(-1, 2), rtol=0, atol=1e-6)
        # OpenCV's derivative by the translation is the derivative by the camera-frame point
        np.testing.assert_allclose(J.reshape(-1, 7, 2, 3)[ok, c], d_t @ cam.R, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(J[0], _numeric(rig.project, X[0], 1e-3), rtol=1e-6, atol=1e-7)
    assert rig.project(np.zeros(3)).shape == (7, 2) and rig.project(np.zeros((0, 3))).shape == (0, 7, 2)


def test_project_cameras_is_project_per_camera():
    # The batched function itself, one standard and one fisheye model: the same bits as
    # project / project_jacobian of the camera-frame points, and OpenCV's pixels.
    rng = np.random.default_rng(23)
    for coefficients, fisheye in ((STANDARD, False), (FISHEYE, True)):
        R = np.stack([rodrigues_to_matrix(r) for r in rng.uniform(-0.2, 0.2, (3, 3))])
        t = rng.uniform(-100, 100, (3, 3)) + [0, 0, 2000]
        f, c = FOCAL * rng.uniform(0.9, 1.1, (3, 1)), CENTRE + rng.uniform(-20, 20, (3, 2))
        k = coefficients * rng.uniform(0.5, 1.5, (3, 1))
        X = rng.uniform(-500, 500, (50, 3))
        px, none = projection.project_cameras(X, R, t, f, c, k, fisheye=fisheye)
        pj, J = projection.project_cameras(X, R, t, f, c, k, fisheye=fisheye, jacobian=True)
        assert none is None and J is not None and px.shape == (3, 50, 2) and J.shape == (3, 50, 2, 3)
        for i in range(3):
            Xc = X @ R[i].T + t[i]
            np.testing.assert_array_equal(px[i], projection.project(Xc, f[i], c[i], k[i], fisheye=fisheye))
            one = projection.project_jacobian(Xc, f[i], c[i], k[i], fisheye=fisheye)
            np.testing.assert_array_equal(pj[i], one.pixels)
            np.testing.assert_array_equal(J[i], one.d_points @ R[i])
            K = np.array([[f[i, 0], 0, c[i, 0]], [0, f[i, 1], c[i, 1]], [0, 0, 1]])
            cv = (cv2.fisheye.projectPoints(Xc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, k[i])[0] if fisheye
                  else cv2.projectPoints(Xc, np.zeros(3), np.zeros(3), K, k[i])[0])
            np.testing.assert_allclose(px[i], cv.reshape(-1, 2), rtol=0, atol=1e-8)
