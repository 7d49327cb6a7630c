"""Cameras of turned video views: pixel for pixel what turning the image does (np.rot90, OpenCV's pixel centres)."""
import numpy as np
import pytest

from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.view_rotation import quarter_turns, rotate_view
from sportspose.protocols.errors import InputError
from sportspose.qa.synth import make_rig

POINTS = np.random.default_rng(1).uniform([-800, -800, 0], [800, 800, 2000], (200, 3))


def _turn_pixels(uv, size, turns):
    """Pixels of a W x H image after ``turns`` clockwise quarter turns: (u, v) -> (H - 1 - v, u) each."""
    (w, h), uv = size, np.array(uv)
    for _ in range(turns % 4):
        uv = np.stack([h - 1 - uv[..., 1], uv[..., 0]], axis=-1)
        w, h = h, w
    return uv


@pytest.mark.parametrize("model", ["8 coefficients", "fisheye"])
@pytest.mark.parametrize("turns", [0, 1, 2, 3, 5])
def test_turned_camera_projects_to_the_turned_pixels(model, turns):
    cam = make_rig()[2]
    if model == "fisheye":
        cam = cam.replace(distortion=[0.05, -0.01, 0.003, -0.001], fisheye=True)
    else:   # large tangential and rational terms, so that a wrong sign or swap shows
        cam = cam.replace(distortion=[-0.1, 0.05, 0.004, -0.006, -0.01, 0.02, -0.01, 0.005])
    up = rotate_view(cam, turns)
    assert up.size == (cam.size[::-1] if turns % 2 else cam.size)
    np.testing.assert_allclose(up.project(POINTS), _turn_pixels(cam.project(POINTS), cam.size, turns), atol=1e-8)
    # The 3D geometry is the camera's: same centre, same optical axis.
    np.testing.assert_allclose(up.center, cam.center, atol=1e-8)
    np.testing.assert_allclose(up.R[2], cam.R[2], atol=1e-12)


def test_four_turns_are_the_identity():
    cam = make_rig()[0]
    back = rotate_view(rotate_view(cam, 3), 1)
    np.testing.assert_allclose(back.project(POINTS), cam.project(POINTS), atol=1e-8)
    assert isinstance(back, Camera)


def test_quarter_turns_checks_its_value():
    assert quarter_turns(5, what="x") == 1 and quarter_turns(np.int64(2), what="x") == 2
    for bad in (1.5, -1, "one", None, float("nan")):
        with pytest.raises(InputError, match="numtimesrot90clockwise.* expected a whole number"):
            quarter_turns(bad, what="numtimesrot90clockwise[3]")
