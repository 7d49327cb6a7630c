"""Crops and decoders of top-down 2D pose models: affine crops, heatmaps, SimCC.

Pixel coordinates are OpenCV's: integer coordinates at pixel centres. The
conventions of the crop and of the decoders follow the MMPose codecs that
HRNet and RTMPose models are trained with, so that an exported model decodes
as it was trained:

- a box (centre ``c``, size ``s``, rotation ``theta``) maps to a model input of
  ``W x H`` pixels with ``c`` at ``(W / 2, H / 2)`` and the box's width onto
  ``W`` (:func:`box_affine`); ``cv2.warpAffine`` samples the crop;
- a heatmap cell ``(j, i)`` of an ``h x w`` heatmap is the input pixel
  ``(i * W / w, j * H / h)`` (MSRA heatmap codec); the peak is refined to
  sub-cell precision (:func:`decode_heatmaps`);
- SimCC bin ``b`` of a vector of length ``W * k`` is the input coordinate
  ``b / k`` (:func:`decode_simcc`).

Confidence is the peak value clipped to [0, 1]; a map with no finite peak
gives NaN coordinates and confidence 0.
"""
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError

REFINE_METHODS = ("log_parabola", "quarter", "none")
RefineMethod = Literal["log_parabola", "quarter", "none"]


def box_affine(center: ArrayLike, size: ArrayLike, input_size: tuple[int, int], *,
               rotation: ArrayLike | None = None) -> NDArray[np.float64]:
    """Affine maps from image pixels to model-input pixels, one per box.

    Parameters
    ----------
    center : ndarray, shape (n, 2)
        Box centres, image pixels.
    size : ndarray, shape (n, 2)
        Box width and height, image pixels; the input's aspect ratio is not
        enforced here (see :func:`fit_aspect`).
    input_size : (int, int)
        Model input width and height ``(W, H)``.
    rotation : ndarray, shape (n,), optional
        Box rotation in radians (MediaPipe's rect rotation): the crop's x axis
        runs along ``(cos t, sin t)`` in image pixels (y down, so positive
        turns clockwise as displayed). Default 0.

    Returns
    -------
    ndarray, shape (n, 2, 3)
        ``crop = A[:, :2] @ image + A[:, 2]``.
    """
    center = np.asarray(center, dtype=float).reshape(-1, 2)
    size = np.asarray(size, dtype=float).reshape(-1, 2)
    n = len(center)
    theta = np.zeros(n) if rotation is None else np.asarray(rotation, dtype=float).reshape(n)
    width, height = input_size
    scale = np.stack([width / size[:, 0], height / size[:, 1]], axis=-1)      # (n, 2)
    cos, sin = np.cos(theta), np.sin(theta)
    # Rotate image offsets by -theta (y-down image: a body tilted by theta is straightened).
    rot = np.stack([np.stack([cos, sin], -1), np.stack([-sin, cos], -1)], axis=-2)  # (n, 2, 2)
    linear = scale[:, :, None] * rot
    offset = np.array([width / 2, height / 2]) - np.einsum("nij,nj->ni", linear, center)
    return np.concatenate([linear, offset[:, :, None]], axis=-1)


def invert_affine(matrices: ArrayLike) -> NDArray[np.float64]:
    """Inverse of affine maps ``(n, 2, 3)`` (crop -> image)."""
    matrices = np.asarray(matrices, dtype=float)
    inv = np.linalg.inv(matrices[..., :2])
    return np.concatenate([inv, -np.einsum("...ij,...j->...i", inv, matrices[..., 2])[..., None]], axis=-1)


def apply_affine(matrices: ArrayLike, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Apply ``(n, 2, 3)`` maps to points ``(n, k, 2)``; returns ``(n, k, 2)``."""
    matrices = np.asarray(matrices, dtype=float)
    return np.einsum("nij,nkj->nki", matrices[..., :2], points) + matrices[:, None, :, 2]


def fit_aspect(size: ArrayLike, aspect: float) -> NDArray[np.float64]:
    """Grow box sizes ``(n, 2)`` to the width/height ratio ``aspect`` (never shrink)."""
    size = np.asarray(size, dtype=float).reshape(-1, 2).copy()
    wide = size[:, 0] > aspect * size[:, 1]
    size[wide, 1] = size[wide, 0] / aspect
    size[~wide, 0] = size[~wide, 1] * aspect
    return size


def crop_images(images: Sequence[NDArray[np.uint8]], matrices: ArrayLike, input_size: tuple[int, int], *,
                border: int = 0) -> NDArray[np.uint8]:
    """Warp each image into a model input.

    Parameters
    ----------
    images : sequence of ndarray, each shape (H_i, W_i, 3)
        One image per crop (the same image may appear several times).
    matrices : ndarray, shape (n, 2, 3)
        From :func:`box_affine`.
    input_size : (int, int)
        ``(W, H)`` of the crops.

    Returns
    -------
    ndarray, shape (n, H, W, 3), the images' dtype
    """
    width, height = input_size
    out = [cv2.warpAffine(img, m, (width, height), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(border,) * 3)
           for img, m in zip(images, np.asarray(matrices, dtype=np.float64))]
    return np.stack(out) if out else np.zeros((0, height, width, 3), dtype=np.uint8)


def _check_refine(refine: str) -> None:
    if refine not in REFINE_METHODS:
        raise InputError(f"refine is {refine!r} but expected one of {', '.join(REFINE_METHODS)}")


def _subcell(left: NDArray[np.float64], centre: NDArray[np.float64], right: NDArray[np.float64],
             refine: RefineMethod) -> NDArray[np.float64]:
    """Sub-cell offset of a peak from its two neighbours, shape like ``centre``."""
    if refine == "none":
        return np.zeros_like(centre)
    if refine == "quarter":
        return 0.25 * np.sign(right - left)
    # Parabola through the log values: exact for a sampled Gaussian peak.
    tiny = 1e-10
    lm, lc, lr = (np.log(np.maximum(v, tiny)) for v in (left, centre, right))
    curv = lm - 2 * lc + lr
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(curv < 0, 0.5 * (lm - lr) / curv, 0.0)
    return np.clip(np.nan_to_num(off), -0.5, 0.5)


def decode_heatmaps(heatmaps: ArrayLike, input_size: tuple[int, int], *,
                    refine: RefineMethod = "log_parabola") -> NDArray[np.float64]:
    """Keypoints in model-input pixels from heatmaps.

    Parameters
    ----------
    heatmaps : ndarray, shape (n, k, h, w)
    input_size : (int, int)
        ``(W, H)`` of the model input.
    refine : {"log_parabola", "quarter", "none"}
        Sub-cell refinement of the arg-max: a parabola through the logarithm
        of the peak and its neighbours along each axis (exact for a Gaussian
        peak), HRNet's quarter-cell shift towards the higher neighbour, or none.

    Returns
    -------
    ndarray, shape (n, k, 3)
        x, y in model-input pixels and confidence in [0, 1].
    """
    _check_refine(refine)
    hm = np.asarray(heatmaps, dtype=np.float64)
    if hm.ndim != 4:
        raise InputError(f"heatmaps have shape {hm.shape} but expected (n, k, h, w)")
    n, k, h, w = hm.shape
    flat = np.where(np.isfinite(hm), hm, -np.inf).reshape(n, k, h * w)
    idx = flat.argmax(axis=-1)
    peak = np.take_along_axis(flat, idx[..., None], axis=-1)[..., 0]
    row, col = np.divmod(idx, w)
    hm_pad = np.pad(np.where(np.isfinite(hm), hm, 0.0), ((0, 0), (0, 0), (1, 1), (1, 1)), mode="edge")
    nn, kk = np.meshgrid(np.arange(n), np.arange(k), indexing="ij")
    at = lambda dr, dc: hm_pad[nn, kk, row + 1 + dr, col + 1 + dc]  # noqa: E731
    centre = at(0, 0)
    dx = np.where((col > 0) & (col < w - 1), _subcell(at(0, -1), centre, at(0, 1), refine), 0.0)
    dy = np.where((row > 0) & (row < h - 1), _subcell(at(-1, 0), centre, at(1, 0), refine), 0.0)
    width, height = input_size
    x = (col + dx) * (width / w)
    y = (row + dy) * (height / h)
    found = np.isfinite(peak)
    conf = np.where(found, np.clip(peak, 0.0, 1.0), 0.0)
    return np.stack([np.where(found, x, np.nan), np.where(found, y, np.nan), conf], axis=-1)


def decode_simcc(simcc_x: ArrayLike, simcc_y: ArrayLike, *,
                 split_ratio: float | tuple[float, float]) -> NDArray[np.float64]:
    """Keypoints in model-input pixels from SimCC vectors (RTMPose).

    Parameters
    ----------
    simcc_x : ndarray, shape (n, k, W * split_ratio)
    simcc_y : ndarray, shape (n, k, H * split_ratio)
    split_ratio : float or (float, float)
        Bins per input pixel (one for both axes, or x then y).

    Returns
    -------
    ndarray, shape (n, k, 3)
        x, y in model-input pixels (arg-max bin / split_ratio), confidence the
        smaller of the two peaks (MMPose), clipped to [0, 1].
    """
    sx = np.asarray(simcc_x, dtype=np.float64)
    sy = np.asarray(simcc_y, dtype=np.float64)
    if sx.ndim != 3 or sy.ndim != 3 or sx.shape[:2] != sy.shape[:2]:
        raise InputError(f"SimCC outputs have shapes {sx.shape} and {sy.shape} "
                         f"but expected (n, k, W*ratio) and (n, k, H*ratio)")
    sx = np.where(np.isfinite(sx), sx, -np.inf)
    sy = np.where(np.isfinite(sy), sy, -np.inf)
    ix, iy = sx.argmax(-1), sy.argmax(-1)
    vx = np.take_along_axis(sx, ix[..., None], -1)[..., 0]
    vy = np.take_along_axis(sy, iy[..., None], -1)[..., 0]
    rx, ry = np.broadcast_to(np.asarray(split_ratio, dtype=float), (2,))
    peak = np.minimum(vx, vy)
    found = np.isfinite(peak)
    conf = np.where(found, np.clip(peak, 0.0, 1.0), 0.0)
    return np.stack([np.where(found, ix / rx, np.nan), np.where(found, iy / ry, np.nan),
                     conf], axis=-1)
