"""Impossible rigs, named before any reconstruction.

A calibration and a set of detections can be well-formed and still describe a
rig that cannot triangulate: cameras that face away from everything they
saw, cameras with no baseline between them, detections that lie outside the
camera's own image (another camera's keypoints, a wrong image size), a lens
model that folds over most of the image. The reconstruction would still run
and write poses metres off, or all NaN, with no word on why.

:func:`check_rig` looks at a sample of frames (a linear triangulation of each
joint from every camera that saw it; no temporal path, no refinement) and
names each camera that cannot contribute, and the rig when fewer than two
cameras remain or no pair has the baseline that the detector noise needs.
"""
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

SAMPLE_FRAMES = 256            # frames looked at, evenly spaced: the checks' cost does not grow with the trial
DETECTOR_NOISE_PX = 2.0        # a 2D pose detector's typical error on a sharp view (HRNet / RTMPose: 2-5 px)
MAX_DEPTH_ERROR = 0.1          # the best pair must triangulate the scene to 10 % of its distance
MIN_IN_FRONT = 0.5             # a camera with fewer of the points in front of it is named
MAX_OUTSIDE = 0.5              # ... or with more of its detections outside its image
MAX_FOLDED = 0.5               # ... or with a lens that folds over more of its image
_WARN_FRACTION = 0.05          # smaller shares than these are only warned about
_FOLD_GRID = (33, 21)          # pixel grid of the lens-fold test (x, y)


@dataclass(frozen=True)
class RigCheck:
    """The findings of :func:`check_rig`.

    unusable : dict camera name -> reason
        Cameras that cannot contribute (named as warnings; the rig goes on with the others).
    warnings : tuple of str
        Lesser findings, one line each.
    best_angle_deg : float
        The largest triangulation angle of a camera pair at the scene, degrees (NaN if unknown).
    """

    unusable: dict
    warnings: tuple
    best_angle_deg: float

    def lines(self) -> list[str]:
        """Every finding as a line naming its camera."""
        return [f"camera {name}: {why}" for name, why in self.unusable.items()] + list(self.warnings)


def _sample(n_frames: int) -> NDArray[np.intp]:
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, SAMPLE_FRAMES)).round().astype(np.intp))


def _folded_share(cam: Camera) -> float:
    """The share of ``cam``'s image (a :data:`_FOLD_GRID` of pixels) that its lens model cannot undistort."""
    return _folded_share_of(cam.size, cam.matrix.tobytes(), cam.distortion.tobytes(), cam.fisheye)


@lru_cache(maxsize=256)
def _folded_share_of(size: tuple[float, float], matrix: bytes, distortion: bytes, fisheye: bool) -> float:
    # A pure function of the lens: cached, so the trials of a session pay for each camera once.
    cam = Camera("lens", size, np.frombuffer(matrix).reshape(3, 3).copy(), np.frombuffer(distortion).copy(),
                 np.zeros(3), np.zeros(3), fisheye=fisheye)
    gx, gy = np.meshgrid(np.linspace(0, 1, _FOLD_GRID[0]), np.linspace(0, 1, _FOLD_GRID[1]))
    grid = np.stack([gx * (size[0] - 1), gy * (size[1] - 1)], axis=-1)
    return float((~cam.undistortable(grid)).mean())


def check_rig(keypoints: NDArray[np.float64], cameras: CameraGroup, *, source: StrPath | None = None,
              noise_px: float = DETECTOR_NOISE_PX) -> RigCheck:
    """Name the cameras (and the rig) that cannot triangulate these detections.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        Distorted pixels and confidence; NaN where unseen.
    cameras : CameraGroup
        In the order of axis 1.
    source : path, optional
        The keypoints file, named in the messages.
    noise_px : float
        The detector noise the baseline must overcome, px.

    Returns
    -------
    RigCheck

    Raises
    ------
    InputError
        Fewer than two cameras can contribute (each named with its reason), or
        no pair of the usable cameras has the baseline to triangulate the scene
        to :data:`MAX_DEPTH_ERROR` of its distance with ``noise_px`` of noise.
    """
    where = f"{source}: " if source is not None else ""
    names = cameras.names
    sample = keypoints[_sample(keypoints.shape[0])]                                # (S, C, 17, 3)
    xy = sample[..., :2]
    seen = np.asarray(np.isfinite(xy).all(axis=-1))                               # (S, C, 17)
    size = np.array([c.size for c in cameras], dtype=float)                        # (C, 2)
    unusable: dict[str, str] = {}
    warnings: list[str] = []

    # Detections outside their own image.
    with np.errstate(invalid="ignore"):
        outside = seen & ((xy < -0.5).any(axis=-1) | (xy > size[None, :, None] - 0.5).any(axis=-1))
    n_seen = seen.sum(axis=(0, 2))
    share_out = outside.sum(axis=(0, 2)) / np.maximum(n_seen, 1)
    for c, name in enumerate(names):
        what = (f"{share_out[c]:.0%} of its {int(n_seen[c]):,} detections (sampled) lie outside its "
                f"{size[c, 0]:g} x {size[c, 1]:g} px image (another camera's keypoints, or a wrong image size?)")
        if share_out[c] > MAX_OUTSIDE:
            unusable[name] = what
        elif share_out[c] > _WARN_FRACTION:
            warnings.append(f"camera {name}: {what}")

    # A lens model that folds: no ray for most of the image.
    for c, cam in enumerate(cameras):
        folded = _folded_share(cam)
        what = (f"its lens model folds back over {folded:.0%} of the image (distortion "
                f"{', '.join(f'{v:g}' for v in cam.distortion[:5])}): points there get no valid ray")
        if folded > MAX_FOLDED:
            unusable.setdefault(names[c], what)
        elif folded > _WARN_FRACTION:
            warnings.append(f"camera {names[c]}: {what}")

    usable = [c for c, n in enumerate(names) if n not in unusable]
    if len(usable) >= 2:      # no baseline at all (one camera copied): said before the points it garbles
        _check_baseline(cameras, usable, None, noise_px, where)

    # Cheirality: the points the detections triangulate to (every camera that saw them) lie in front of a camera.
    pts = np.full(seen.shape[::2] + (3,), np.nan)
    if len(usable) >= 2:
        sub = cameras.subset([names[c] for c in usable])
        pix = np.moveaxis(np.where(seen[..., None], xy, np.nan)[:, usable], 1, 2)  # (S, 17, U, 2)
        with np.errstate(all="ignore"):
            pts = sub.triangulate(pix)                                             # (S, 17, 3)
    good = np.isfinite(pts).all(axis=-1)
    flat = pts[good]                                                               # (N, 3)
    if flat.shape[0] >= 10:
        depth = np.stack([flat @ cam.R[2] + cam.translation[2] for cam in cameras], axis=1)   # (N, C)
        in_front = (depth > 0).mean(axis=0)
        for c in usable:
            what = (f"only {in_front[c]:.0%} of the {flat.shape[0]:,} points triangulated from the detections lie "
                    "in front of it (it faces away from the scene: rotation or translation wrong?)")
            if in_front[c] < MIN_IN_FRONT:
                unusable.setdefault(names[c], what)
        front_all = flat[(depth[:, usable] > 0).all(axis=1)] if usable else flat[:0]
        centre = np.median(front_all, axis=0) if front_all.shape[0] else None
    else:
        centre = None
    usable = [c for c, n in enumerate(names) if n not in unusable]
    if len(usable) < 2:
        listed = "; ".join(f"{n}: {why}" for n, why in unusable.items())
        raise InputError(f"{where}the rig cannot triangulate: fewer than 2 of its {len(names)} cameras can "
                         f"contribute ({listed})")

    best = _check_baseline(cameras, usable, centre, noise_px, where)
    return RigCheck(unusable, tuple(warnings), best)


def _check_baseline(cameras: CameraGroup, usable: list[int], centre: NDArray[np.float64] | None, noise_px: float,
                    where: str) -> float:
    """The widest pair's triangulation angle at the scene (deg); InputError if the detector noise swamps it."""
    names = cameras.names
    centers = np.array([cameras.cameras[c].center for c in usable])              # (U, 3)
    axes = np.array([cameras.cameras[c].R[2] for c in usable])                    # optical axes, (U, 3)
    if centre is None:        # the point nearest every optical axis; parallel axes: 3 m along their mean
        proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]               # (U, 3, 3)
        A, b = proj.sum(axis=0), np.einsum("uij,uj->i", proj, centers)
        if np.linalg.cond(A) < 1e8:
            centre = np.linalg.solve(A, b)
        else:
            mean_axis = axes.mean(axis=0)
            centre = centers.mean(axis=0) + 3000.0 * mean_axis / max(float(np.linalg.norm(mean_axis)), 1e-12)
    rays = centre - centers
    dist = np.linalg.norm(rays, axis=1)
    unit = rays / np.maximum(dist, 1e-9)[:, None]
    cos = np.clip(unit @ unit.T, -1.0, 1.0)
    np.fill_diagonal(cos, 2.0)                 # a camera with itself is no pair
    best = float(np.arccos(min(float(cos.min()), 1.0)))
    focal = float(np.median([0.5 * (cameras.cameras[c].matrix[0, 0] + cameras.cameras[c].matrix[1, 1])
                             for c in usable]))
    need = np.sqrt(2.0) * noise_px / focal / MAX_DEPTH_ERROR                      # rad
    if best < need:
        i, j = np.unravel_index(np.argmin(cos), cos.shape)
        raise InputError(
            f"{where}cameras {', '.join(names[c] for c in usable)} are too close together to triangulate: the "
            f"widest pair ({names[usable[i]]}, {names[usable[j]]}, {np.linalg.norm(centers[i] - centers[j]):.0f} mm "
            f"apart, {np.median(dist):.0f} mm from the scene) sees it under {np.degrees(best):.3f} deg, but "
            f"{noise_px:g} px of detector noise at f = {focal:.0f} px needs {np.degrees(need):.2f} deg for a "
            f"depth error within {MAX_DEPTH_ERROR:.0%} of the distance")
    return float(np.degrees(best))
