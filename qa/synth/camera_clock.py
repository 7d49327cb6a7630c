"""Cameras out of time in the synthetic lab: a camera's 2D as if its clock ran ``k`` frames ahead.

A camera off by k frames shows in its frame ``u`` the instant ``u - k`` of the
others (FORMATS.md's ``camera_frame_offsets``). The detections keep their
errors (jitter, offsets, misses, strays) and move with the true motion: the
true keypoints at the sub-frame instant (a cubic spline through the 3D truth
in time) are projected into the camera, and the difference to the projection
at ``u`` is added. Frames whose instant lies outside the trial are missing.
"""
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.errors import InputError
from sportspose.qa.synth.trial import SynthTrial


def camera_clock_keypoints(trial: SynthTrial, offsets: Mapping[str, float]) -> NDArray[np.float64]:
    """The trial's keypoints2d with the named cameras' clocks offset.

    Parameters
    ----------
    trial : SynthTrial
    offsets : mapping of str to float
        Camera name -> k frames (camera frame ``i + k`` shows the others' frame ``i``).

    Returns
    -------
    ndarray, shape (n_frames, n_cams, 17, 3)
    """
    from scipy.interpolate import CubicSpline

    unknown = [n for n in offsets if n not in trial.cameras]
    if unknown:
        raise InputError(f"cameras {', '.join(unknown)} are not in the synthetic rig ({', '.join(trial.cameras)})")
    kp = np.array(trial.keypoints2d, dtype=float)
    X = np.asarray(trial.keypoints3d, dtype=float)
    n = X.shape[0]
    spline = CubicSpline(np.arange(n), X, axis=0)
    for name, k in offsets.items():
        c = trial.cameras.index(name)
        t = np.arange(n) - float(k)
        inside = (t >= 0) & (t <= n - 1)
        cam = trial.rig[c]
        moved = cam.project(spline(np.clip(t, 0, n - 1))) - cam.project(X)
        kp[:, c, :, :2] += moved
        kp[~inside, c, :, :2] = np.nan
        kp[~inside, c, :, 2] = 0.0
    return kp
