"""BlazePose (MediaPipe Pose, "full" model) on onnxruntime, mapped to COCO-17.

The default 2D detector, usable without network: the two TFLite models of the
PyPI wheel of mediapipe 0.10.21 (Apache-2.0) ship in this package's ``models/``
folder with their LICENSE and NOTICE (mediapipe itself is never needed; an
installed wheel is the fallback). They are converted to ONNX by :mod:`sportspose.pipeline.tflite_to_onnx`
at first use and cached.

Two stages, as in MediaPipe's pose graph:

1. ``pose_detection`` (224 x 224, values in [-1, 1]) on the letterboxed full
   frame and, for a frame that is not square, on squares of its short side
   along the long side (:func:`detector_windows`; MediaPipe only letterboxes):
   SSD boxes on 2254 anchors, each with 4 key points; the best one, averaged
   with the boxes that overlap it (weighted non-maximum suppression), gives a
   rotated square region from its hip centre (point 0) and body-scale point
   (point 1). The best-scoring window wins.
2. ``pose_landmark_full`` (256 x 256 crop of that region, values in [0, 1]):
   39 landmarks (33 body + 6 auxiliary) with visibility, a pose-presence
   score and 64 x 64 heatmaps that refine the landmark positions.

While the person is tracked, the next frame's region comes from auxiliary
landmarks 33 and 34 of the current one (no detector run); when the presence
score drops below ``presence_threshold`` the camera falls back to the detector
on the full frame.
"""
import importlib.util
from collections.abc import Hashable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.detection.decoders import apply_affine, box_affine, crop_images, invert_affine
from sportspose.pipeline.detection.runtime import Device
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.skeleton import N_JOINTS

_F = NDArray[np.float64]  # the shapes are in each docstring

#: BlazePose landmark index of each COCO-17 joint, in COCO order.
BLAZEPOSE_TO_COCO = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)

MEDIAPIPE_VERSION = "0.10.21"
DETECTOR_FILE = "modules/pose_detection/pose_detection.tflite"
LANDMARK_FILE = "modules/pose_landmark/pose_landmark_full.tflite"
#: The .tflite files shipped in the package (Apache-2.0: LICENSE and NOTICE beside them).
PACKAGED_MODELS = Path(__file__).resolve().parent / "models"
INSTALL_HINT = (f"the default BlazePose model files are missing from {PACKAGED_MODELS} (reinstall sportspose), "
                f"or install them from mediapipe {MEDIAPIPE_VERSION}: "
                f"pip install --no-deps mediapipe=={MEDIAPIPE_VERSION}; or pass --model PATH to an ONNX COCO-17 model")

# Detector settings of MediaPipe's pose_detection graph.
DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
_N_LANDMARKS = 39
_STRIDES = (8, 16, 32, 32, 32)
_ANCHOR_MIN_SCALE, _ANCHOR_MAX_SCALE = 0.1484375, 0.75
_ROI_SCALE = 1.25           # margin the landmark model was trained with
_NMS_IOU = 0.3
_HEATMAP_KERNEL = 7
_HEATMAP_MIN_CONF = 0.5
#: The landmark model's outputs that detection reads (landmarks, presence, heatmaps); the
#: segmentation mask and world landmarks are pruned from the graph (half its time).
LANDMARK_OUTPUTS = ("Identity", "Identity_1", "Identity_3")


def packaged_model_files() -> tuple[Path, Path] | None:
    """Paths of the two BlazePose .tflite files shipped in this package (``models/``), or None."""
    files = PACKAGED_MODELS / Path(DETECTOR_FILE).name, PACKAGED_MODELS / Path(LANDMARK_FILE).name
    return files if all(f.is_file() for f in files) else None


def mediapipe_model_files() -> tuple[Path, Path]:
    """Paths of the two BlazePose .tflite files inside the installed mediapipe wheel."""
    spec = importlib.util.find_spec("mediapipe")
    if spec is None or not spec.submodule_search_locations:
        raise InputError(INSTALL_HINT)
    root = Path(list(spec.submodule_search_locations)[0])
    files = root / DETECTOR_FILE, root / LANDMARK_FILE
    for f in files:
        if not f.is_file():
            raise InputError(f"{f} not found: {INSTALL_HINT}")
    return files


def model_files() -> tuple[Path, Path]:
    """The BlazePose .tflite files: those shipped in the package, else the mediapipe wheel's."""
    return packaged_model_files() or mediapipe_model_files()


def ssd_anchors() -> _F:
    """Anchor centres of the pose detector, shape (2254, 2), normalised [0, 1].

    Layers of equal stride share one feature map; each layer gives two anchors
    per cell (aspect 1 and the interpolated scale), all of fixed unit size, so
    only the centres matter.
    """
    out, layer = [], 0
    while layer < len(_STRIDES):
        stride, per_cell = _STRIDES[layer], 0
        while layer < len(_STRIDES) and _STRIDES[layer] == stride:
            per_cell += 2
            layer += 1
        cells = -(-DETECTOR_SIZE // stride)
        y, x = np.meshgrid((np.arange(cells) + 0.5) / cells, (np.arange(cells) + 0.5) / cells, indexing="ij")
        centres = np.stack([x.ravel(), y.ravel()], -1)
        out.append(np.repeat(centres, per_cell, axis=0))
    return np.concatenate(out)


def detector_windows(sizes: ArrayLike) -> tuple[NDArray[np.int64], _F, _F]:
    """Square windows of the pose detector over each image.

    The letterboxed full frame first, then, for an image that is not square,
    squares of its short side spread evenly (overlapping) along its long side.
    Letterboxed, a 16:9 frame leaves 44 % of the 224 px input as padding and
    the detector misses a standing person shorter than about the frame height
    (the Sports2D demo video); the squares see the same person 1.8 times larger.

    Parameters
    ----------
    sizes : ndarray, shape (n, 2)
        Image width and height, px.

    Returns
    -------
    owner : ndarray of int, shape (m,)
        Image of each window.
    centre : ndarray, shape (m, 2)
        Window centres, image pixels (OpenCV convention).
    side : ndarray, shape (m,)
        Window sides, px.
    """
    owner, centre, side = [], [], []
    for i, (w, h) in enumerate(np.asarray(sizes, dtype=float).reshape(-1, 2)):
        short, long_ = min(w, h), max(w, h)
        n_tiles = int(np.ceil(long_ / short - 1e-9))
        starts = np.linspace(0.0, long_ - short, n_tiles) if n_tiles > 1 else np.zeros(0)
        along = starts + short / 2 - 0.5
        across = np.full_like(along, short / 2 - 0.5)
        tiles = np.stack([along, across] if w >= h else [across, along], axis=-1)
        owner += [i] * (1 + len(tiles))
        centre += [[w / 2 - 0.5, h / 2 - 0.5], *tiles]
        side += [long_] + [short] * len(tiles)
    return np.array(owner, dtype=int), np.array(centre, dtype=float).reshape(-1, 2), np.array(side, dtype=float)


def decode_detections(raw_boxes: ArrayLike, raw_scores: ArrayLike, anchors: _F, *,
                      min_score: float = 0.5) -> tuple[_F, _F]:
    """Best person per image from the detector's raw outputs.

    Parameters
    ----------
    raw_boxes : ndarray, shape (n, 2254, 12)
        Per anchor: box centre offset, size, then 4 key points (x, y), in
        detector-input pixels relative to the anchor.
    raw_scores : ndarray, shape (n, 2254, 1)
    anchors : ndarray, shape (2254, 2)

    Returns
    -------
    keypoints : ndarray, shape (n, 4, 2)
        Detector-input pixels; NaN where no box scored ``min_score``.
    score : ndarray, shape (n,)
    """
    raw_boxes = np.asarray(raw_boxes, dtype=np.float64)
    scores = 1.0 / (1.0 + np.exp(-np.clip(np.asarray(raw_scores, dtype=np.float64)[..., 0], -100, 100)))
    a = anchors * DETECTOR_SIZE
    centre = raw_boxes[..., 0:2] + a
    half = raw_boxes[..., 2:4] / 2
    boxes = np.concatenate([centre - half, centre + half], -1)                     # (n, A, 4)
    kps = raw_boxes[..., 4:12].reshape(*raw_boxes.shape[:2], 4, 2) + a[:, None, :]
    best = scores.argmax(-1)
    rows = np.arange(len(scores))
    top = boxes[rows, best]                                                        # (n, 4)
    lo, hi = np.maximum(boxes[..., :2], top[:, None, :2]), np.minimum(boxes[..., 2:], top[:, None, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), -1)
    area = lambda b: np.prod(np.clip(b[..., 2:] - b[..., :2], 0, None), -1)  # noqa: E731
    iou = inter / np.maximum(area(boxes) + area(top)[:, None] - inter, 1e-12)
    weight = np.where((iou > _NMS_IOU) & (scores >= min_score), scores, 0.0)      # weighted NMS
    total = weight.sum(-1)
    found = scores[rows, best] >= min_score
    with np.errstate(invalid="ignore", divide="ignore"):
        merged = np.einsum("na,nakd->nkd", weight, kps) / total[:, None, None]
    merged[~found] = np.nan
    return merged, np.where(found, scores[rows, best], 0.0)


def alignment_rect(start: _F, end: _F) -> tuple[_F, _F, _F]:
    """Rotated square region from two alignment points (MediaPipe's pose ROI).

    Parameters
    ----------
    start, end : ndarray, shape (n, 2)
        Image pixels: the hip centre and the body-scale point.

    Returns
    -------
    centre : ndarray, shape (n, 2)
    size : ndarray, shape (n,)
        Side of the square, image pixels, margin included.
    rotation : ndarray, shape (n,)
        Radians, such that the body's up direction becomes the crop's up.
    """
    d = end - start
    size = 2.0 * np.hypot(d[:, 0], d[:, 1]) * _ROI_SCALE
    rotation = np.pi / 2 - np.arctan2(-d[:, 1], d[:, 0])
    rotation = (rotation + np.pi) % (2 * np.pi) - np.pi
    return start, size, rotation


def _crop_affine(centre: _F, size: _F, rotation: _F, input_size: int) -> _F:
    """Image -> crop map whose crop pixel ``u`` is MediaPipe's normalised ``(u + 0.5) / input_size``."""
    m = box_affine(centre, np.stack([size, size], -1), (input_size, input_size), rotation=rotation)
    m[:, :, 2] -= 0.5
    return m


def refine_from_heatmaps(xy: _F, heatmaps: NDArray[np.floating]) -> _F:
    """MediaPipe's landmark refinement: sigmoid-weighted mean over a 7 x 7 window.

    Parameters
    ----------
    xy : ndarray, shape (n, k, 2)
        Landmarks in normalised crop coordinates [0, 1].
    heatmaps : ndarray, shape (n, h, w, k)

    Returns
    -------
    ndarray, shape (n, k, 2)
        Refined where the window's peak confidence reaches 0.5, else unchanged.
    """
    n, h, w, k = heatmaps.shape
    r = _HEATMAP_KERNEL // 2
    col = np.floor(xy[..., 0] * w).astype(int)
    row = np.floor(xy[..., 1] * h).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    # Only the 7 x 7 windows go through the sigmoid (not the whole map); -inf padding = zero weight outside.
    padded = np.pad(np.asarray(heatmaps), ((0, 0), (r, r), (r, r), (0, 0)), constant_values=-np.inf)
    off = np.arange(-r, r + 1)
    rr = np.clip(row, 0, h - 1)[..., None, None] + off[:, None] + r      # (n, k, K, 1)
    cc = np.clip(col, 0, w - 1)[..., None, None] + off[None, :] + r      # (n, k, 1, K)
    nn = np.arange(n)[:, None, None, None]
    kk = np.arange(k)[None, :, None, None]
    logits = padded[nn, rr, cc, kk].astype(np.float64)                   # (n, k, K, K)
    win = np.where(np.isfinite(logits), 1.0 / (1.0 + np.exp(-np.clip(logits, -100, 100))), 0.0)
    total = win.sum((-1, -2))
    rows_abs = rr - r
    cols_abs = cc - r
    valid = inside & (win.max((-1, -2)) >= _HEATMAP_MIN_CONF) & (total > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_x = (win * cols_abs).sum((-1, -2)) / total / w
        ref_y = (win * rows_abs).sum((-1, -2)) / total / h
    return np.where(valid[..., None], np.stack([ref_x, ref_y], -1), xy)


def _sigmoid(x: _F) -> _F:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80, 80)))


class BlazePoseDetector:
    """Two-stage BlazePose on onnxruntime, tracking one person per camera.

    Parameters
    ----------
    detector_path, landmark_path : path, optional
        The .tflite files; default: those shipped in the package (:func:`model_files`).
    cache : path, optional
        Folder for the converted ONNX files (default
        :func:`sportspose.pipeline.tflite_to_onnx.cache_dir`).
    min_detection_score : float
        Detector score (0-1) needed to start tracking. Default 0.5.
    presence_threshold : float
        Pose-presence score (0-1) below which the person is lost. Default 0.5.
    threads : int, optional
        onnxruntime intra-op threads (default: onnxruntime's choice).
    device : {"cpu", "auto", "cuda"}
        onnxruntime provider (:func:`sportspose.pipeline.detection.runtime.providers_for`);
        ``provider`` names the one that runs.

    ``detect(frames)`` takes one RGB image per camera and returns COCO-17
    keypoints ``(n_cams, 17, 3)``: image pixels and BlazePose visibility as
    confidence, NaN where no person is found.
    """

    name = "blazepose-full"

    def __init__(self, *, detector_path: StrPath | None = None, landmark_path: StrPath | None = None,
                 cache: StrPath | None = None, min_detection_score: float = 0.5, presence_threshold: float = 0.5,
                 threads: int | None = None, device: Device = "cpu") -> None:
        from sportspose.pipeline.detection.runtime import onnx_session
        from sportspose.pipeline.detection.tflite_to_onnx import converted_onnx
        if detector_path is None or landmark_path is None:
            default_det, default_lm = model_files()
            detector_path = detector_path or default_det
            landmark_path = landmark_path or default_lm
        try:
            det_onnx = converted_onnx(detector_path, dynamic_batch=True, cache=cache)
            lm_onnx = converted_onnx(landmark_path, dynamic_batch=True, cache=cache, outputs=LANDMARK_OUTPUTS)
        except ImportError as exc:
            raise InputError(f"{INSTALL_HINT} ({exc})") from None
        self.detector = onnx_session(det_onnx, threads=threads, device=device)
        self.landmarks = onnx_session(lm_onnx, threads=threads, device=device)
        self.provider = self.landmarks.get_providers()[0]
        self._det_out = [o.name for o in self.detector.get_outputs()]
        self._lm_out = [o.name for o in self.landmarks.get_outputs()]
        self.anchors = ssd_anchors()
        self.min_detection_score = float(min_detection_score)
        self.presence_threshold = float(presence_threshold)
        self._rois: dict[Hashable, tuple[_F, float, float]] = {}

    def reset(self) -> None:
        """Forget the tracked regions (start of a new trial)."""
        self._rois = {}

    # --- stage 1 ---
    def find_people(self, images: Sequence[NDArray[np.uint8]]) -> tuple[tuple[_F, _F, _F], _F]:
        """Detector on whole images: regions ``(centre (n,2), size (n,), rotation (n,))`` and score ``(n,)``.

        Each image goes through the detector as the letterboxed full frame and
        as the squares of :func:`detector_windows`, all in one call; the window
        with the best score gives the region. NaN regions where nobody scored
        ``min_detection_score``.
        """
        sizes = np.array([img.shape[1::-1] for img in images], dtype=float).reshape(-1, 2)
        owner, centres, sides = detector_windows(sizes)
        m = _crop_affine(centres, sides, np.zeros(len(sides)), DETECTOR_SIZE)
        crops = crop_images([images[i] for i in owner], m, (DETECTOR_SIZE, DETECTOR_SIZE))
        x = crops.astype(np.float32) / 127.5 - 1.0
        raw_boxes, raw_scores = self.detector.run(self._det_out, {self.detector.get_inputs()[0].name: x})
        kps, score = decode_detections(raw_boxes, raw_scores, self.anchors, min_score=self.min_detection_score)
        kps_img = apply_affine(invert_affine(m), kps - 0.5)   # detector pixels -> OpenCV centres
        order = np.lexsort((-score, owner))                    # per image, best score first
        best = order[np.unique(owner[order], return_index=True)[1]]
        return alignment_rect(kps_img[best, 0], kps_img[best, 1]), score[best]

    # --- stage 2 ---
    def landmarks_in_rois(self, images: Sequence[NDArray[np.uint8]], centre: _F, size: _F,
                          rotation: _F) -> tuple[_F, _F]:
        """Landmark model on rotated square regions.

        Returns
        -------
        landmarks : ndarray, shape (n, 39, 4)
            x, y image pixels, visibility and presence (0-1).
        presence : ndarray, shape (n,)
        """
        m = _crop_affine(centre, size, rotation, LANDMARK_SIZE)
        crops = crop_images(images, m, (LANDMARK_SIZE, LANDMARK_SIZE))
        x = crops.astype(np.float32) / 255.0
        outs = dict(zip(self._lm_out, self.landmarks.run(self._lm_out, {self.landmarks.get_inputs()[0].name: x})))
        raw = np.asarray(outs["Identity"], dtype=np.float64).reshape(len(images), _N_LANDMARKS, 5)
        presence = np.asarray(outs["Identity_1"], dtype=np.float64).reshape(-1)
        xy = refine_from_heatmaps(raw[..., :2] / LANDMARK_SIZE, outs["Identity_3"]) * LANDMARK_SIZE - 0.5
        xy_img = apply_affine(invert_affine(m), xy)
        return np.concatenate([xy_img, _sigmoid(raw[..., 3:5])], -1), presence

    def detect(self, frames: Sequence[NDArray[np.uint8]], cameras: Sequence[Hashable] | None = None) -> _F:
        """COCO-17 keypoints of one synchronised frame.

        Parameters
        ----------
        frames : sequence of ndarray, each shape (H, W, 3), RGB uint8
        cameras : sequence of str, optional
            Keys of the tracking state (default: positions).

        Returns
        -------
        ndarray, shape (n_cams, 17, 3)
        """
        cameras = list(cameras) if cameras is not None else list(range(len(frames)))
        n = len(frames)
        centre, size, rot = np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n)
        lost = [i for i, c in enumerate(cameras) if c not in self._rois]
        for i, c in enumerate(cameras):
            if c in self._rois:
                centre[i], size[i], rot[i] = self._rois[c]
        if lost:   # all lost cameras in one detector call
            (c_l, s_l, r_l), _ = self.find_people([frames[i] for i in lost])
            centre[lost], size[lost], rot[lost] = c_l, s_l, r_l
        have = np.flatnonzero(np.isfinite(size) & (size > 1))
        out = np.full((n, N_JOINTS, 3), np.nan)
        out[..., 2] = 0.0
        if have.size:
            lms, presence = self.landmarks_in_rois([frames[i] for i in have.tolist()], centre[have], size[have],
                                                   rot[have])
            ok = presence >= self.presence_threshold
            coco = lms[:, BLAZEPOSE_TO_COCO]
            out[have[ok], :, :2] = coco[ok, :, :2]
            out[have[ok], :, 2] = np.clip(coco[ok, :, 2], 0.0, 1.0)
            nxt = alignment_rect(lms[:, 33, :2], lms[:, 34, :2])
            for j, i in enumerate(have.tolist()):
                if ok[j]:
                    self._rois[cameras[i]] = (nxt[0][j], nxt[1][j], nxt[2][j])
                else:
                    self._rois.pop(cameras[i], None)
        return out
