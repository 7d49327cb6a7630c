"""A 2D keypoint detector that errs as real ones do, fitted to real OpenPose detections.

Per frame, camera and joint the true COCO keypoint is projected with the rig
(lens distortion included), then one of these happens, recorded as a code:

- ``OK`` (0): pixel noise (a constant offset per camera and joint for the
  trial, plus Gaussian jitter per frame), confidence as measured.
- ``SWAPPED`` (1): the detector reports the left/right twin (whole body, one
  limb or one pair, for runs of frames, more often in side views): an error
  the temporal path must reject.
- ``OUTLIER`` (2): a point displaced by ``outlier_error_px`` (or, in the
  harsh profile, anywhere in the image).
- ``OCCLUDED`` (3): the joint is hidden behind a body segment (capsule model)
  or a facial point faces away: LOW confidence and a larger error.
- ``MISSED`` (4): nothing detected: NaN x/y, confidence 0.
- ``OUTSIDE`` (5): the point projects outside the image or lies behind the
  camera: NaN x/y, confidence 0.

Missing detections carry confidence 0 (not NaN) so that confidence-weighted
sums stay finite; their NaN x/y say they are missing (FORMATS.md).

The defaults: fitted to real detections
---------------------------------------
On Pose2Sim's real 4-camera demo (``tests/data/pose2sim_demo``: OpenPose
BODY_25B at 60 Hz, 1088 x 1920 px, subjects 3-4 m away, about 2 mm per px),
:func:`sportspose.qa.synth.detector_fit.measure_detections` compares each
detection with a robust consensus (the default reconstruction of the four
cameras, projected into the camera): further than tau sigma (3.72 x the
trial's robust noise) is gross, and a gross one at the twin joint's
projection is a swap; the rest split into a constant offset per camera and
joint (the median over the frames) and jitter.

Of the three trials only P2 (100 frames, 6,353 joint-views) shows a
detector's errors: the static trial (12 identical frames) and P1 (0.1 px of
frame-to-frame jitter, every confidence 1.0, eyes and ears never reported)
carry none. Measured on P2 (``benchmarks/real_footage.py`` prints these):
jitter 4.4 px per axis, offsets 4.8 px per axis around each camera's own
(whose 9 px spread, the same on every trial, is the calibration's error and
is not simulated), gross errors 2.2 % of joint-views (53-238 px away, 10th to
90th percentile, median 70 px, in runs of 3 frames), swaps 0.11 % of them,
misses 0.9 % of the body joints' views and 20 % of the face points', and
confidence 0.59 +- 0.14 where right, 0.16 (median; 0.07-0.49) where gross.

That measurement is biased (with four cameras the consensus absorbs half of
each camera's offset and a sixth of its jitter; occluded points add to the
gross count), so the settings are not those figures but the ones whose
simulated detections, on the same four cameras and measured the same way,
give them (:func:`~sportspose.qa.synth.detector_fit.fit_detector`, a
fixed-point iteration; measured back: jitter 4.37 px, offsets 4.82 px, gross
2.22 %, misses 0.9 % and 20 %):

- ``pixel_sigma`` 4.8 px jitter per axis and frame, ``bias_sigma`` 9.2 px of
  constant offset per axis, camera and joint;
- ``outlier_rate`` 1.6 %, displaced 53-238 px in any direction, and
  ``swap_rate`` 0.11 %, both at confidence 0.07-0.49 (simulated frame by
  frame, not in runs);
- ``miss_rate`` 0.4 % for the body joints, ``face_miss_rate`` 20 %;
- ``visible_confidence`` Beta(4, 2) on 0.07..0.85 (mean 0.59, SD 0.14).

Those are :class:`DetectorErrors`' defaults. :meth:`DetectorErrors.harsh`
keeps the former, harsher profile (2 px noise, 2 % swaps at high confidence,
1 % strays anywhere in the image, occlusions 10-40 px off at low confidence),
in which subset selection matters most; :meth:`DetectorErrors.off` keeps only
Gaussian noise (the noise floor).
"""
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import FLIP_PERMUTATION, JOINT_INDEX, N_JOINTS

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup

_F = NDArray[np.float64]  # shapes are in the docstrings

OK, SWAPPED, OUTLIER, OCCLUDED, MISSED, OUTSIDE = range(6)
ERROR_KINDS = ("ok", "swapped", "outlier", "occluded", "missed", "outside")

# Left/right swap patterns and how often each is the one that happens.
_SWAP_GROUPS = {
    "body": [j for j in range(N_JOINTS) if FLIP_PERMUTATION[j] != j],
    "arms": [JOINT_INDEX[f"{s}_{n}"] for s in ("left", "right") for n in ("shoulder", "elbow", "wrist")],
    "legs": [JOINT_INDEX[f"{s}_{n}"] for s in ("left", "right") for n in ("hip", "knee", "ankle")],
    "wrists": [JOINT_INDEX["left_wrist"], JOINT_INDEX["right_wrist"]],
    "elbows": [JOINT_INDEX["left_elbow"], JOINT_INDEX["right_elbow"]],
    "knees": [JOINT_INDEX["left_knee"], JOINT_INDEX["right_knee"]],
    "ankles": [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]],
}
_SWAP_WEIGHTS = np.array([0.3, 0.2, 0.3, 0.05, 0.05, 0.05, 0.05])
_SWAP_MASKS = np.zeros((len(_SWAP_GROUPS), N_JOINTS), dtype=bool)
for _g, _joints in enumerate(_SWAP_GROUPS.values()):
    _SWAP_MASKS[_g, _joints] = True
_JOINTS_PER_SWAP = float(_SWAP_WEIGHTS @ _SWAP_MASKS.sum(axis=1))
_FACE = [JOINT_INDEX[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]


@dataclass(frozen=True)
class DetectorErrors:
    """How the synthetic 2D detector errs; every rate is a fraction of the
    joint-views (frame x camera x joint) whose keypoint lies in the image.
    The defaults are fitted to real OpenPose detections (module docstring).

    Attributes
    ----------
    pixel_sigma : float
        SD of the Gaussian pixel jitter on every reported point, px per axis, per frame.
    bias_sigma : float
        SD of a constant offset per camera and joint for the whole trial, px per axis.
    visible_confidence : (float, float)
        Range of confidence of a visible joint (Beta(4, 2) within it).
    occlusion : bool
        Whether hidden joints get ``occluded_confidence`` and ``occluded_error_px``.
    occluded_confidence : (float, float)
        Uniform range of confidence of an occluded joint.
    occluded_error_px : (float, float)
        Uniform range of the extra displacement of an occluded joint, px.
    swap_rate : float
        Fraction of joint-views reported at the left/right twin.
    swap_run_frames : int
        Longest run of consecutive frames a swap lasts (uniform 1..this).
    swap_side_view_bias : float
        How much more often a camera seeing the subject from the side swaps
        than one seeing it from the front (ratio of rates).
    swap_confidence : (float, float)
        Range of confidence of a swapped joint.
    outlier_rate : float
        Fraction of joint-views reported far from the joint.
    outlier_error_px : (float, float) or None
        Uniform range of the displacement of an outlier, px, in a random
        direction; None: anywhere in the image.
    outlier_confidence : (float, float)
    miss_rate : float
        Fraction of joint-views with no detection (NaN x/y, confidence 0).
    face_miss_rate : float or None
        The same for the face points (nose, eyes, ears); None: ``miss_rate``.
    """

    pixel_sigma: float = 4.8
    bias_sigma: float = 9.2
    visible_confidence: tuple[float, float] = (0.07, 0.85)
    occlusion: bool = True
    occluded_confidence: tuple[float, float] = (0.05, 0.4)
    occluded_error_px: tuple[float, float] = (0.0, 10.0)
    swap_rate: float = 0.0011
    swap_run_frames: int = 8
    swap_side_view_bias: float = 3.0
    swap_confidence: tuple[float, float] = (0.07, 0.49)
    outlier_rate: float = 0.016
    outlier_error_px: tuple[float, float] | None = (53.0, 238.0)
    outlier_confidence: tuple[float, float] = (0.07, 0.49)
    miss_rate: float = 0.004
    face_miss_rate: float | None = 0.20

    def __post_init__(self) -> None:
        for name in ("swap_rate", "outlier_rate", "miss_rate", "face_miss_rate"):
            v = getattr(self, name)
            if v is not None and not 0.0 <= v < 1.0:
                raise InputError(f"DetectorErrors.{name} is {v} but expected a fraction in [0, 1)")
        worst_miss = max(self.miss_rate, self.face_miss_rate or 0.0)
        if worst_miss + self.outlier_rate >= 0.5:
            raise InputError(f"DetectorErrors: miss_rate + outlier_rate is {worst_miss + self.outlier_rate} "
                             "but expected less than 0.5")
        for name in ("pixel_sigma", "bias_sigma"):
            if getattr(self, name) < 0:
                raise InputError(f"DetectorErrors.{name} is {getattr(self, name)} px but expected >= 0")
        if int(self.swap_run_frames) < 1:
            raise InputError(f"DetectorErrors.swap_run_frames is {self.swap_run_frames} but expected >= 1")
        for name in ("visible_confidence", "occluded_confidence", "swap_confidence", "outlier_confidence"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi <= 1.0:
                raise InputError(f"DetectorErrors.{name} is {(lo, hi)} but expected 0 <= low <= high <= 1")
        for name in ("occluded_error_px", "outlier_error_px"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value[0] <= value[1]:
                raise InputError(f"DetectorErrors.{name} is {value} but expected 0 <= low <= high px")

    @classmethod
    def harsh(cls, *, pixel_sigma: float = 2.0) -> Self:
        """The former, harsher profile: small noise, frequent confident swaps and strays.

        2 px jitter and no offsets; 2 % swaps at confidence 0.75-0.95; 1 % strays
        anywhere in the image at 0.4-0.9; occluded joints 10-40 px off at 0.05-0.4;
        2 % misses; visible joints at 0.8-0.98.
        """
        return cls(pixel_sigma=pixel_sigma, bias_sigma=0.0, visible_confidence=(0.8, 0.98),
                   occluded_error_px=(10.0, 40.0), swap_rate=0.02, swap_confidence=(0.75, 0.95),
                   outlier_rate=0.01, outlier_error_px=None, outlier_confidence=(0.4, 0.9),
                   miss_rate=0.02, face_miss_rate=None)

    @classmethod
    def off(cls, *, pixel_sigma: float = 2.0) -> Self:
        """Only Gaussian pixel noise and confidences: the noise floor.

        No offsets, swaps, outliers, occlusion effects or misses; points outside
        the image are still NaN (code ``OUTSIDE``), as no detector can report them.
        """
        return cls.harsh(pixel_sigma=pixel_sigma).replace(occlusion=False, swap_rate=0.0, outlier_rate=0.0,
                                                          miss_rate=0.0)

    def replace(self, **changes: Any) -> Self:
        return replace(self, **changes)


def _segment_distance(p1: _F, q1: _F, p2: _F, q2: _F) -> _F:
    """Closest distance between segments [p1, q1] and [p2, q2] (broadcast over (..., 3))."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    b = np.sum(d1 * d2, -1)
    c = np.sum(d1 * r, -1)
    f = np.sum(d2 * r, -1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-9 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0.0, 1.0)
    diff = (p1 + s[..., None] * d1) - (p2 + t[..., None] * d2)
    return np.sqrt(np.sum(diff * diff, -1))


def occlusion_mask(centers: _F, points: _F, capsules: _F, radii: _F, face_normals: _F,
                   own: NDArray[np.bool_], *, clearance_mm: float = 40.0) -> NDArray[np.bool_]:
    """Which keypoints each camera cannot see.

    A keypoint is hidden from a camera when the line of sight, stopped
    ``clearance_mm`` short of the point, passes through the capsule of
    another segment; or when it passes through the core (half the radius) of
    one of the keypoint's own segments, stopped one radius short (the far hip
    behind the pelvis, a face seen from behind); or when it is a facial point
    whose outward normal faces away from the camera.

    Parameters
    ----------
    centers : ndarray, shape (n_cams, 3)
    points : ndarray, shape (n_frames, 17, 3)
    capsules : ndarray, shape (n_frames, n_segments, 2, 3)
    radii : ndarray, shape (n_segments,)
    face_normals : ndarray, shape (n_frames, 17, 3)
        Zero for body joints.
    own : ndarray of bool, shape (17, n_segments)
        The keypoint's own segments.

    Returns
    -------
    ndarray of bool, shape (n_frames, n_cams, 17)
    """
    P = points[:, None, :, None, :]                              # (F, 1, J, 1, 3)
    C = centers[None, :, None, None, :]                          # (1, C, 1, 1, 3)
    ray = P - C
    length = np.linalg.norm(ray, axis=-1, keepdims=True)
    unit = ray / np.maximum(length, 1e-9)
    stop = np.where(own, radii, clearance_mm)[None, None, :, :, None]   # (1, 1, J, S, 1)
    a0 = capsules[:, None, None, :, 0, :]                        # (F, 1, 1, S, 3)
    a1 = capsules[:, None, None, :, 1, :]
    dist = _segment_distance(C, P - stop * unit, a0, a1)         # (F, C, J, S)
    hidden = (dist < np.where(own, 0.5 * radii, radii)[None, None]).any(axis=-1)
    facing_away = np.einsum("fjd,fcjd->fcj", face_normals, unit[:, :, :, 0, :]) > 0.2
    return hidden | facing_away


def _swap_start_rate(coverage: float, max_len: int) -> float:
    """Per-frame start probability whose runs (length uniform 1..max_len, a new
    run replacing the current one) cover ``coverage`` of the frames."""
    k = np.arange(max_len)
    p_longer = (max_len - k) / max_len          # P(L > k) for L uniform on 1..max_len
    lo, hi = 0.0, 1.0
    for _ in range(60):
        r = 0.5 * (lo + hi)
        cov = np.sum(r * (1 - r) ** k * p_longer)
        lo, hi = (r, hi) if cov < coverage else (lo, r)
    return 0.5 * (lo + hi)


def simulate_detections(rig: "CameraGroup", keypoints: _F, *, capsules: _F, radii: _F, face_normals: _F,
                        own_segments: NDArray[np.bool_], lateral_axes: _F, errors: DetectorErrors,
                        rng: np.random.Generator) -> tuple[_F, NDArray[np.int8]]:
    """2D detections of true keypoints with realistic errors.

    Parameters
    ----------
    rig : CameraGroup
    keypoints : ndarray, shape (n_frames, 17, 3)
        True COCO keypoints, mm.
    capsules : ndarray, shape (n_frames, n_segments, 2, 3)
        Body capsules in the world, mm.
    radii : ndarray, shape (n_segments,)
    face_normals : ndarray, shape (n_frames, 17, 3)
    own_segments : ndarray of bool, shape (17, n_segments)
    lateral_axes : ndarray, shape (n_frames, 3)
        Pelvis left-right axis in the world (for the side-view swap bias).
    errors : DetectorErrors
    rng : numpy.random.Generator

    Returns
    -------
    keypoints2d : ndarray, shape (n_frames, n_cams, 17, 3)
        x, y distorted px (NaN where missed or outside), confidence in [0, 1].
    codes : ndarray of int8, shape (n_frames, n_cams, 17)
        ``OK`` ... ``OUTSIDE``.
    """
    n_frames = keypoints.shape[0]
    n_cams = len(rig)
    shape = (n_frames, n_cams, N_JOINTS)
    uv = rig.project(keypoints).swapaxes(1, 2)                # (F, J, C, 2) -> keypoints2d layout (F, C, J, 2)
    depth = np.stack([c.depth(keypoints) for c in rig], axis=1)
    inside = np.stack([c.in_image(uv[:, i]) for i, c in enumerate(rig)], axis=1) & (depth > 0)
    sizes = np.array([c.size for c in rig])                                       # (C, 2)

    # Draws in a fixed order so that a seed fixes everything.
    noise = rng.normal(0.0, errors.pixel_sigma, shape + (2,))
    u_kind = rng.random(shape)
    u_conf = rng.beta(4.0, 2.0, shape)
    u_occ = rng.random(shape)
    occ_dir = rng.uniform(0.0, 2 * np.pi, shape)
    occ_mag = rng.uniform(*errors.occluded_error_px, shape)
    u_out_conf = rng.random(shape)
    out_xy = rng.random(shape + (2,))
    u_swap_conf = rng.random(shape)
    u_start = rng.random((n_frames, n_cams))
    run_len = rng.integers(1, int(errors.swap_run_frames) + 1, (n_frames, n_cams))
    group = rng.choice(len(_SWAP_WEIGHTS), size=(n_frames, n_cams), p=_SWAP_WEIGHTS)
    # Drawn after the others, so that a profile without offsets gives the same draws as before.
    bias = rng.normal(0.0, errors.bias_sigma, (n_cams, N_JOINTS, 2)) if errors.bias_sigma > 0 else 0.0

    codes = np.full(shape, OK, dtype=np.int8)
    if errors.occlusion:
        hidden = occlusion_mask(rig.centers, keypoints, capsules, radii, face_normals, own_segments)
        codes[hidden] = OCCLUDED

    if errors.swap_rate > 0:
        miss_mean = errors.miss_rate if errors.face_miss_rate is None else \
            (errors.miss_rate * (N_JOINTS - len(_FACE)) + errors.face_miss_rate * len(_FACE)) / N_JOINTS
        others = miss_mean + errors.outlier_rate
        coverage = min(errors.swap_rate * N_JOINTS / _JOINTS_PER_SWAP / (1.0 - others), 0.9)
        pelvis_view = keypoints[:, [11, 12]].mean(axis=1)[:, None, :] - rig.centers[None]     # (F, C, 3)
        pelvis_view /= np.maximum(np.linalg.norm(pelvis_view, axis=-1, keepdims=True), 1e-9)
        side = np.abs(np.einsum("fcd,fd->fc", pelvis_view, lateral_axes)) ** 2
        factor = 1.0 + (errors.swap_side_view_bias - 1.0) * side
        factor /= factor.mean()
        r = _swap_start_rate(coverage, int(errors.swap_run_frames)) * factor
        starts = u_start < r
        frame = np.arange(n_frames)[:, None]
        last = np.maximum.accumulate(np.where(starts, frame, -1), axis=0)
        safe = np.maximum(last, 0)
        active = (last >= 0) & (frame < safe + np.take_along_axis(run_len, safe, axis=0))
        grp = np.take_along_axis(group, safe, axis=0)
        swapped = active[..., None] & _SWAP_MASKS[grp]
        twin = np.array(FLIP_PERMUTATION)
        swapped &= inside[:, :, twin]
        codes[swapped] = SWAPPED
        uv = np.where(swapped[..., None], uv[:, :, twin], uv)
    miss = np.full(N_JOINTS, errors.miss_rate)
    if errors.face_miss_rate is not None:
        miss[_FACE] = errors.face_miss_rate
    codes[u_kind < miss + errors.outlier_rate] = OUTLIER
    codes[u_kind < miss] = MISSED
    codes[~inside] = OUTSIDE

    xy = uv + noise + bias
    conf = errors.visible_confidence[0] + np.diff(errors.visible_confidence)[0] * u_conf
    occ = codes == OCCLUDED
    xy[occ] += (occ_mag[..., None] * np.stack([np.cos(occ_dir), np.sin(occ_dir)], axis=-1))[occ]
    lo, hi = errors.occluded_confidence
    conf = np.where(occ, lo + (hi - lo) * u_occ, conf)
    lo, hi = errors.swap_confidence
    conf = np.where(codes == SWAPPED, lo + (hi - lo) * u_swap_conf, conf)
    out = codes == OUTLIER
    if errors.outlier_error_px is None:          # anywhere in the image
        xy[out] = (1.0 + out_xy * (sizes[None, :, None, :] - 3.0))[out]
    else:                                        # displaced by a measured distance, in any direction
        lo, hi = errors.outlier_error_px
        dist = lo + (hi - lo) * out_xy[..., 0]
        angle = 2 * np.pi * out_xy[..., 1]
        xy[out] += (dist[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1))[out]
    lo, hi = errors.outlier_confidence
    conf = np.where(out, lo + (hi - lo) * u_out_conf, conf)
    # A reported point stays in the image (never exactly at the (0, 0) corner).
    xy = np.clip(xy, 0.5, sizes[None, :, None, :] - 1.5)
    gone = (codes == MISSED) | (codes == OUTSIDE)
    xy[gone] = np.nan
    conf = np.where(gone, 0.0, conf)
    return np.concatenate([xy, conf[..., None]], axis=-1), codes
