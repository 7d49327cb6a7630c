"""Frame offsets between cameras, from the board itself.

Calibration inputs are simultaneous by index (FORMATS.md). Webcams and
software-synchronised recordings can be off by a frame, and a moving board
then fits the rig badly: the bundle adjustment bends the intrinsics to absorb
it. :func:`estimate_frame_offsets` tests, for each camera, small offsets o:
the board's pose in frame f as the *other* cameras see it (their PnP pose
carried into the world by their extrinsics) against this camera's corners in
frame f + o, with this camera's pose fitted anew for each o (one PnP over all
those world points). The offset with the least median reprojection error wins
when it beats offset 0 clearly.
"""
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.camera.model import Camera


@dataclass(frozen=True)
class FrameOffset:
    """The offset found for one camera: its frame ``f + offset`` shows the moment of the others' frame ``f``.

    ``median_px`` holds the median reprojection error at each tried offset
    (``offsets``), NaN where too few frames overlap.
    """

    name: str
    offset: int
    offsets: tuple[int, ...]
    median_px: tuple[float, ...]

    @property
    def error_at_zero(self) -> float:
        return self.median_px[self.offsets.index(0)]

    @property
    def error_at_offset(self) -> float:
        return self.median_px[self.offsets.index(self.offset)]

    def describe(self) -> str:
        return (f"camera {self.name}: frames shifted by {self.offset:+d} (its frame i{self.offset:+d} fits the others' "
                f"frame i: median {self.error_at_offset:.2f} px against {self.error_at_zero:.2f} px unshifted)")


def estimate_frame_offsets(points: NDArray[np.float64], frames: NDArray[np.intp], board_points: NDArray[np.float64],
                           cameras: Sequence[Camera], board_R: NDArray[np.float64], board_t: NDArray[np.float64],
                           extr_R: NDArray[np.float64], extr_t: NDArray[np.float64], *, max_offset: int = 2,
                           min_frames: int = 5, gain: float = 0.8, min_gain_px: float = 0.1) -> list[FrameOffset]:
    """The frame offset of every camera that fits the other cameras' board poses best.

    Parameters
    ----------
    points : ndarray, shape (n_cams, n_frames, n_points, 2)
        All detections (every frame, not only the calibration's).
    frames : ndarray of int, shape (n_views,)
        Rows of ``points`` with board poses below.
    board_points : ndarray, shape (n_points, 3)
    cameras : sequence of Camera, length n_cams
        Intrinsics used to undistort and project; ``name`` names the result.
    board_R, board_t : ndarray, shapes (n_cams, n_views, 3, 3) and (n_cams, n_views, 3)
        Board -> camera pose per camera and view (PnP), NaN where unseen.
    extr_R, extr_t : ndarray, shapes (n_cams, 3, 3) and (n_cams, 3)
        World -> camera, mm.
    max_offset : int
        Offsets -max_offset .. max_offset are tried.
    gain, min_gain_px : float
        A non-zero offset is taken when its median error is below ``gain`` times
        offset 0's and at least ``min_gain_px`` lower.

    Returns
    -------
    list of FrameOffset, one per camera (offset 0 where nothing is clearly better).
    """
    n_cams, n_frames = points.shape[:2]
    n_views = frames.size
    have = np.isfinite(board_t).all(axis=-1)                                  # (n_cams, n_views)
    n_corners = np.isfinite(points[:, frames]).all(axis=-1).sum(axis=-1)
    # Board corners in the world as each camera sees them: X = E_R^T (R_b P + t_b - E_t).
    cam_pts = np.einsum("avij,pj->avpi", board_R, board_points) + board_t[:, :, None, :]
    world = np.einsum("aji,avpj->avpi", extr_R, cam_pts - extr_t[:, None, None, :])
    offsets = tuple(range(-int(max_offset), int(max_offset) + 1))
    out = []
    for c in range(n_cams):
        others = np.where(have & (np.arange(n_cams)[:, None] != c), n_corners, -1)
        a = others.argmax(axis=0)
        seen_by_other = others.max(axis=0) >= 0
        X = world[a, np.arange(n_views)]                                      # (n_views, n_points, 3)
        medians = tuple(_median_error(cameras[c], X, points[c], frames + o, seen_by_other, n_frames, min_frames)
                        for o in offsets)
        best = 0
        m = np.asarray(medians)
        if np.isfinite(m).any() and np.isfinite(m[offsets.index(0)]):
            k = int(np.nanargmin(m))
            zero = m[offsets.index(0)]
            if offsets[k] != 0 and m[k] < gain * zero and zero - m[k] >= min_gain_px:
                best = offsets[k]
        out.append(FrameOffset(name=cameras[c].name, offset=best, offsets=offsets, median_px=medians))
    return out


def _median_error(camera: Camera, X: NDArray[np.float64], pixels: NDArray[np.float64], source_rows: NDArray[np.intp],
                  valid_views: NDArray[np.bool_], n_frames: int, min_frames: int) -> float:
    """Median reprojection error (px) of ``pixels[source_rows]`` against world points X, camera pose fitted."""
    inside = valid_views & (source_rows >= 0) & (source_rows < n_frames)
    px = np.where(inside[:, None, None], pixels[np.clip(source_rows, 0, n_frames - 1)], np.nan)
    m = np.all(np.isfinite(px), axis=-1) & np.all(np.isfinite(X), axis=-1)
    if int(np.any(m, axis=1).sum()) < min_frames:
        return float("nan")
    obj, img = X[m], px[m]
    norm = camera.undistort(img)
    good = np.isfinite(norm).all(axis=1)
    obj, img, norm = obj[good], img[good], norm[good]
    eye = np.eye(3)
    ok, rvec, tvec = cv2.solvePnP(obj, norm, eye, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return float("nan")
    rvec, tvec = cv2.solvePnPRefineLM(obj, norm, eye, None, rvec, tvec)
    cam = obj @ cv2.Rodrigues(rvec)[0].T + tvec.ravel()
    if (cam[:, 2] <= 0).any():
        return float("nan")
    proj = camera.distort(cam[:, :2] / cam[:, 2:3])
    return float(np.median(np.linalg.norm(proj - img, axis=1)))
