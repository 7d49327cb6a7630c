"""The paper's rig: 7 hardware-synced 1920x1200 cameras around a 2 x 2 m volume,
some on the ceiling, some at chest height, with real lens distortion; and rigs of
other sizes on the same pattern (``sportspose synth --cameras N``)."""
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues

IMAGE_SIZE = (1920.0, 1200.0)

# (azimuth deg, radius mm, height mm): four at chest height, three on the ceiling,
# spread unevenly around the volume as a real install is.
_LAYOUT = (
    (0.0, 3600.0, 1400.0),
    (52.0, 3400.0, 2900.0),
    (103.0, 3700.0, 1350.0),
    (155.0, 3300.0, 2950.0),
    (207.0, 3600.0, 1450.0),
    (258.0, 3500.0, 2850.0),
    (310.0, 3650.0, 1400.0),
)


def look_at(center: ArrayLike, target: ArrayLike, *, up: ArrayLike = (0.0, 0.0, 1.0)) -> NDArray[np.float64]:
    """Rotation world -> camera for a camera at ``center`` looking at ``target``.

    Camera axes follow OpenCV: x right, y down, z forward.

    Parameters
    ----------
    center, target : ndarray, shape (3,)

    Returns
    -------
    R : ndarray, shape (3, 3)
    """
    center, target, up = (np.asarray(v, dtype=float) for v in (center, target, up))
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera looks along the up vector; choose another up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


MAX_CAMERAS = 32
LAYOUTS = ("paper", "ring")
Layout = Literal["paper", "ring"]


def ring_layout(n_cams: int) -> tuple[tuple[float, float, float], ...]:
    """(azimuth deg, radius mm, height mm) of ``n_cams`` cameras around the volume, as the paper's
    7 are: spread around it a little unevenly, alternately at chest height and on the ceiling."""
    out = []
    for i in range(n_cams):
        az = 360.0 * i / n_cams + 6.0 * np.sin(2.7 * i)                 # not quite even, as installed
        radius = 3500.0 + 200.0 * np.cos(1.9 * i)
        height = (2900.0 if i % 2 else 1400.0) + 50.0 * np.sin(3.1 * i)
        out.append((float(az), float(radius), float(height)))
    return tuple(out)


def make_rig(*, seed: int = 0, n_cams: int = 7, target: ArrayLike = (0.0, 0.0, 1000.0),
             layout: Layout | None = None) -> CameraGroup:
    """The synthetic rig as a :class:`CameraGroup` (mm), reproducible by ``seed``.

    Cameras are named ``cam_01``, ``cam_02``, ...; each has its own focal length
    (about 1200 px), principal point near the image centre and barrel
    distortion (k1, k2, p1, p2, k3).

    Parameters
    ----------
    seed : int
    n_cams : int
        2 to :data:`MAX_CAMERAS`.
    target : sequence of 3 floats
        The point the cameras aim at (with a few cm of scatter), mm.
    layout : {"paper", "ring"}, optional
        "paper": the 7 cameras of the paper's lab (fewer: the first ``n_cams``
        of them); "ring": ``n_cams`` spread around the volume on the same
        pattern (:func:`ring_layout`). Default: "paper" up to 7 cameras, "ring"
        beyond.
    """
    layout = layout or ("paper" if n_cams <= len(_LAYOUT) else "ring")
    if layout not in LAYOUTS:
        raise ValueError(f"layout is {layout!r} but expected one of {', '.join(LAYOUTS)}")
    top = len(_LAYOUT) if layout == "paper" else MAX_CAMERAS
    if not 2 <= n_cams <= top:
        raise ValueError(f"n_cams must be between 2 and {top} for the {layout} layout, got {n_cams}")
    places = _LAYOUT[:n_cams] if layout == "paper" else ring_layout(n_cams)
    rng = np.random.default_rng(seed)
    w, h = IMAGE_SIZE
    cams = []
    for i, (az, radius, height) in enumerate(places):
        a = np.deg2rad(az + rng.normal(0, 2))
        center = np.array([radius * np.cos(a), radius * np.sin(a), height + rng.normal(0, 30)])
        aim = np.asarray(target, dtype=float) + rng.normal(0, 80, 3)
        R = look_at(center, aim)
        f = 1200.0 * (1 + rng.normal(0, 0.03))
        K = np.array([[f, 0, w / 2 + rng.normal(0, 8)], [0, f * (1 + rng.normal(0, 0.002)), h / 2 + rng.normal(0, 8)], [0, 0, 1]])
        dist = np.array([-0.12 + rng.normal(0, 0.02), 0.08 + rng.normal(0, 0.01),
                         rng.normal(0, 5e-4), rng.normal(0, 5e-4), -0.02 + rng.normal(0, 0.005)])
        cams.append(Camera(name=f"cam_{i + 1:02d}", size=IMAGE_SIZE, matrix=K, distortion=dist,
                           rotation=matrix_to_rodrigues(R), translation=-R @ center))
    return CameraGroup(tuple(cams), {"adjusted": False, "error": 0.0, "source": f"sportspose synthetic rig, seed {seed}"})
