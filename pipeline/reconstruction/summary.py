"""One line per reconstructed trial, as ``sportspose reconstruct`` prints it."""
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sportspose.protocols.skeleton import JOINT_NAMES


def trial_summary(name: str, joints: ArrayLike, reprojection_error: ArrayLike, subsets: ArrayLike,
                  cameras: Sequence[str]) -> str:
    """Frames, joints missing, median residual and the cameras used most and least, on one line.

    Parameters
    ----------
    name : str
        The trial.
    joints : ndarray, shape (n_frames, 17, 3)
        The reconstruction, mm, NaN where missing.
    reprojection_error : ndarray, shape (n_frames, 17)
        RMS reprojection error of each point over the cameras that made it, px (NaN where missing).
    subsets : ndarray of int, shape (n_frames, 17)
        Bitmask of those cameras (bit c = ``cameras[c]``), 0 where missing.
    cameras : sequence of str
        The cameras, in bit order.

    Returns
    -------
    str
        E.g. ``tennis_01: 150 frames, 0.4 % of joint-frames missing (most: left_ear 2.7 %), median
        residual 2.31 px, cameras used most cam_03 (99.9 %), least cam_07 (70.1 %)``; shares of
        cameras are of the joint-frames reconstructed (``every camera used in 100.0 %`` where
        they do not differ).
    """
    joints = np.asarray(joints, dtype=float)
    missing = ~np.isfinite(joints).all(axis=-1)                      # (n_frames, 17)
    n_frames = joints.shape[0]
    parts = [f"{name}: {n_frames} frames"]
    share = missing.mean(axis=0) * 100.0 if n_frames else np.zeros(len(JOINT_NAMES))
    text = f"{missing.mean() * 100.0 if n_frames else 0.0:.1f} % of joint-frames missing"
    if missing.any():
        never = [JOINT_NAMES[j] for j in np.flatnonzero(missing.all(axis=0))] if n_frames else []
        worst = int(np.argmax(share))
        text += f" (never: {', '.join(never)})" if never else f" (most: {JOINT_NAMES[worst]} {share[worst]:.1f} %)"
    parts.append(text)
    err = np.asarray(reprojection_error, dtype=float)[~missing]
    err = err[np.isfinite(err)]
    parts.append(f"median residual {np.median(err):.2f} px" if err.size else "median residual - (no point)")
    bits = np.asarray(subsets).astype(np.int64)[~missing]
    if bits.size and len(cameras):
        used = (bits[:, None] >> np.arange(len(cameras))) & 1                  # (points, cameras)
        pct = used.mean(axis=0) * 100.0
        most, least = int(np.argmax(pct)), int(np.argmin(pct))
        if f"{pct[most]:.1f}" == f"{pct[least]:.1f}":           # no camera to single out
            parts.append(f"every camera used in {pct[most]:.1f} %")
        else:
            parts.append(f"cameras used most {cameras[most]} ({pct[most]:.1f} %), "
                         f"least {cameras[least]} ({pct[least]:.1f} %)")
    return ", ".join(parts)
