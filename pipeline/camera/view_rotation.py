"""Cameras of rotated video views: a camera whose frames are turned by quarter turns before detection.

Labs mount cameras on their side (portrait views) and turn the frames upright
before running a detector: Qualisys QTM records it as a camera's
``viewrotation`` (degrees), the SportsPose release as ``numtimesrot90clockwise``.
The calibration describes the sensor's image; the detections are pixels of the
turned image. :func:`rotate_view` gives the camera of the turned image, so
that nothing downstream needs to know.

One clockwise quarter turn of a W x H image, as ``np.rot90(frame, -1)`` and
``cv2.rotate(frame, cv2.ROTATE_90_CLOCKWISE)`` do it (pixel centres at whole
numbers, OpenCV's convention), moves pixel (u, v) to (H - 1 - v, u) in an
H x W image. The same camera seen that way has camera axes x' = -y, y' = x,
z' = z (R' = Q R, t' = Q t), focal lengths swapped, principal point
(H - 1 - cy, cx), and tangential coefficients (p1', p2') = (p2, -p1); the
radial ones (k1..k6, and every fisheye coefficient) do not change.
"""
import numpy as np

from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues
from sportspose.protocols.errors import InputError

# Camera axes after one clockwise quarter turn of the image: x' = -y, y' = x, z' = z.
_QUARTER = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def quarter_turns(value: object, *, what: str) -> int:
    """Clockwise quarter turns (0..3) from an int-like count, InputError naming ``what`` otherwise."""
    try:
        number = float(value)  # type: ignore[arg-type]  # what float() refuses is the InputError below
    except (TypeError, ValueError):
        raise InputError(f"{what} is {value!r} but expected a whole number of clockwise quarter turns") from None
    if not np.isfinite(number) or number != int(number) or number < 0:
        raise InputError(f"{what} is {value!r} but expected a whole number of clockwise quarter turns >= 0")
    return int(number) % 4


def rotate_view(camera: Camera, turns: int) -> Camera:
    """The camera of its image turned ``turns`` quarter turns clockwise.

    Parameters
    ----------
    camera : Camera
        Calibrated in the sensor's image, size (W, H).
    turns : int
        Clockwise quarter turns of the image (any int; taken modulo 4).

    Returns
    -------
    Camera
        The same camera for pixels of the turned image: ``camera.project(X)``
        at (u, v) becomes (H - 1 - v, u) for one turn, and so on.
    """
    cam = camera
    for _ in range(int(turns) % 4):
        w, h = cam.size
        K = np.asarray(cam.matrix)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        dist = np.array(cam.distortion, dtype=float)
        if not cam.fisheye:
            dist[2], dist[3] = cam.distortion[3], -cam.distortion[2]
        R = _QUARTER @ cam.R
        cam = cam.replace(size=(h, w), matrix=[[fy, 0.0, h - 1.0 - cy], [0.0, fx, cx], [0.0, 0.0, 1.0]],
                          distortion=dist, rotation=matrix_to_rodrigues(R),
                          translation=_QUARTER @ np.asarray(cam.translation))
    return cam
