"""Top-down 2D pose models (HRNet heatmaps, RTMPose SimCC) on onnxruntime, and the tracker that feeds them boxes."""
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.detection.decoders import (
    REFINE_METHODS,
    RefineMethod,
    apply_affine,
    box_affine,
    crop_images,
    decode_heatmaps,
    decode_simcc,
    fit_aspect,
    invert_affine,
)
from sportspose.pipeline.detection.runtime import Device, onnx_session
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.skeleton import N_JOINTS

if TYPE_CHECKING:
    import onnxruntime

    from sportspose.pipeline.detection.blazepose import BlazePoseDetector

LAYOUTS = ("heatmap", "simcc")


#: ImageNet statistics (RGB, 0-255) that HRNet and RTMPose are trained with.
IMAGENET_MEAN = (123.675, 116.28, 103.53)


IMAGENET_STD = (58.395, 57.12, 57.375)


def _shape(value_info: "onnxruntime.NodeArg") -> tuple[int | str, ...]:
    return tuple(d if isinstance(d, int) else "?" if d is None else str(d) for d in value_info.shape)


class TopDownModel:
    """A COCO-17 top-down ONNX model: input (N, 3, H, W) RGB, heatmap or SimCC outputs.

    Parameters
    ----------
    path : path
    mean, std : 3 floats
        Per-channel normalisation of RGB values 0-255 (default ImageNet).
    refine : {"log_parabola", "quarter", "none"}
        Sub-cell refinement of heatmap peaks (see
        :func:`sportspose.pipeline.pose_decoders.decode_heatmaps`).
    threads : int, optional
    device : {"cpu", "auto", "cuda"}
        onnxruntime provider (:func:`~sportspose.pipeline.detection.runtime.providers_for`).

    Attributes
    ----------
    layout : {"heatmap", "simcc"}
    input_size : (int, int)
        Model input width and height.
    max_batch : int or None
        The model's fixed batch size, None if dynamic.
    """

    def __init__(self, path: StrPath, *, mean: Sequence[float] = IMAGENET_MEAN, std: Sequence[float] = IMAGENET_STD,
                 refine: RefineMethod = "log_parabola", threads: int | None = None,
                 device: Device = "cpu") -> None:
        if refine not in REFINE_METHODS:
            raise InputError(f"refine is {refine!r} but expected one of {', '.join(REFINE_METHODS)}")
        self.path = Path(path)
        self.session = onnx_session(path, threads=threads, device=device)
        self.provider = self.session.get_providers()[0]
        self.refine = refine
        self.mean = np.asarray(mean, dtype=np.float32).reshape(1, 3, 1, 1)
        self.std = np.asarray(std, dtype=np.float32).reshape(1, 3, 1, 1)
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        in_shapes = [_shape(i) for i in inputs]
        out_shapes = [_shape(o) for o in outputs]

        def bad(why: str) -> InputError:
            return InputError(f"{self.path}: {why}; model inputs {in_shapes}, outputs {out_shapes}; "
                              f"expected input (N, 3, H, W) and either one heatmap output (N, 17, h, w) "
                              f"or two SimCC outputs (N, 17, W*k), (N, 17, H*k)")

        if len(inputs) != 1 or len(in_shapes[0]) != 4 or in_shapes[0][1] != 3 \
                or not all(isinstance(d, int) for d in in_shapes[0][2:]):
            raise bad("input shape matches no supported layout")
        self.input_name = inputs[0].name
        batch, _, height, width = in_shapes[0]
        self.input_size = (int(width), int(height))  # ints: checked above
        self.max_batch = batch if isinstance(batch, int) and batch > 0 else None
        joints_ok = lambda s: s[1] in (N_JOINTS,) or isinstance(s[1], str)  # noqa: E731
        heat = [i for i, s in enumerate(out_shapes) if len(s) == 4 and joints_ok(s)]
        simcc = [i for i, s in enumerate(out_shapes) if len(s) == 3 and joints_ok(s)]
        if len(outputs) == 1 and heat:
            self.layout, self.output_names = "heatmap", [outputs[0].name]
        elif len(outputs) == 2 and len(simcc) == 2:
            self.layout, self.output_names = "simcc", [o.name for o in outputs]
            lx, ly = out_shapes[0][2], out_shapes[1][2]
            if isinstance(lx, int) and isinstance(ly, int) and lx * height != ly * width:
                raise bad(f"SimCC lengths {lx} and {ly} do not share one split ratio over input {width}x{height}")
        else:
            raise bad("outputs match neither the heatmap nor the SimCC layout")

    def _run(self, x: NDArray[np.float32]) -> list[NDArray[np.float32]]:
        step = self.max_batch or len(x)
        outs = []
        for i in range(0, len(x), step):
            chunk = x[i:i + step]
            n = len(chunk)
            if n < step:   # a fixed batch size: fill the last call with blank crops, keep the real rows
                chunk = np.concatenate([chunk, np.zeros((step - n,) + chunk.shape[1:], chunk.dtype)])
            outs.append([o[:n] for o in self.session.run(self.output_names, {self.input_name: chunk})])
        return [np.concatenate([o[k] for o in outs]) for k in range(len(self.output_names))]

    def predict(self, crops: ArrayLike) -> NDArray[np.float64]:
        """Keypoints of crops ``(n, H, W, 3)`` RGB uint8, in crop pixels: ``(n, 17, 3)``."""
        crops = np.asarray(crops)
        if len(crops) == 0:
            return np.zeros((0, N_JOINTS, 3))
        x = (crops.astype(np.float32).transpose(0, 3, 1, 2) - self.mean) / self.std
        outs = self._run(np.ascontiguousarray(x, dtype=np.float32))
        width, height = self.input_size
        if self.layout == "heatmap":
            kp = decode_heatmaps(outs[0], self.input_size, refine=self.refine)
        else:
            kp = decode_simcc(outs[0], outs[1], split_ratio=(outs[0].shape[-1] / width, outs[1].shape[-1] / height))
        if kp.shape[1] != N_JOINTS:
            raise InputError(f"{self.path}: model gives {kp.shape[1]} keypoints but COCO-17 needs {N_JOINTS}")
        return kp


def boxes_from_keypoints(keypoints: ArrayLike, *, min_confidence: float, margin: float, aspect: float,
                         min_points: int = 4,
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Person boxes from keypoints ``(n, 17, 3)``: centre (n, 2), size (n, 2), found (n,).

    The box spans the points with confidence >= ``min_confidence``, grown by
    ``margin`` and to the width/height ratio ``aspect``; fewer than
    ``min_points`` such points mean no box.
    """
    kp = np.asarray(keypoints, dtype=float)
    ok = np.isfinite(kp[..., 0]) & np.isfinite(kp[..., 1]) & (kp[..., 2] >= min_confidence)
    found = ok.sum(-1) >= min_points
    big = np.where(ok[..., None], kp[..., :2], np.inf)
    small = np.where(ok[..., None], kp[..., :2], -np.inf)
    lo = np.where(found[:, None], big.min(1), 0.0)
    hi = np.where(found[:, None], small.max(1), 1.0)
    size = fit_aspect(np.maximum(hi - lo, 1.0) * margin, aspect)
    return (lo + hi) / 2, size, found


class TopDownDetector:
    """One person per camera with a :class:`TopDownModel`, box from the previous frame.

    Parameters
    ----------
    model : TopDownModel or path
    box_margin : float
        Box grown by this factor around the previous keypoints. Default 1.25.
    min_box_confidence : float
        Keypoints below it do not shape the next box. Default 0.3.
    lost_threshold : float
        A camera whose mean confidence falls below it has lost the person:
        its keypoints are NaN and the next frame is searched whole. Default 0.2.
    """

    def __init__(self, model: TopDownModel | StrPath, *, box_margin: float = 1.25, min_box_confidence: float = 0.3,
                 lost_threshold: float = 0.2, **model_options: Any) -> None:
        self.model = model if isinstance(model, TopDownModel) else TopDownModel(model, **model_options)
        self.name = self.model.path.name
        self.provider = self.model.provider
        self.box_margin = float(box_margin)
        self.min_box_confidence = float(min_box_confidence)
        self.lost_threshold = float(lost_threshold)
        self._previous: dict[Hashable, NDArray[np.float64]] = {}

    def reset(self) -> None:
        self._previous = {}

    def boxes(self, frames: Sequence[NDArray[np.uint8]],
              cameras: Sequence[Hashable]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Crop boxes of one frame: centre (n, 2), size (n, 2) image pixels."""
        width, height = self.model.input_size
        aspect = width / height
        n = len(frames)
        prev = np.stack([self._previous.get(c, np.full((N_JOINTS, 3), np.nan)) for c in cameras])
        centre, size, found = boxes_from_keypoints(prev, min_confidence=self.min_box_confidence,
                                                   margin=self.box_margin, aspect=aspect)
        image_sizes = np.array([f.shape[1::-1] for f in frames], dtype=float).reshape(n, 2)
        # Full-frame search where lost.
        centre[~found] = image_sizes[~found] / 2 - 0.5
        size[~found] = fit_aspect(image_sizes[~found], aspect)
        return centre, size

    def detect(self, frames: Sequence[NDArray[np.uint8]],
               cameras: Sequence[Hashable] | None = None) -> NDArray[np.float64]:
        """COCO-17 keypoints ``(n_cams, 17, 3)`` in image pixels of one synchronised frame."""
        cameras = list(cameras) if cameras is not None else list(range(len(frames)))
        centre, size = self.boxes(frames, cameras)
        m = box_affine(centre, size, self.model.input_size)
        kp = self.model.predict(crop_images(frames, m, self.model.input_size))
        out = kp.copy()
        out[..., :2] = apply_affine(invert_affine(m), kp[..., :2])
        lost = ~(np.where(np.isfinite(out[..., 0]), out[..., 2], 0.0).mean(axis=-1) >= self.lost_threshold)
        out[lost, :, :2] = np.nan
        for i, c in enumerate(cameras):
            if lost[i]:
                self._previous.pop(c, None)
            else:
                self._previous[c] = out[i]
        return out


def load_detector(model: StrPath | None = None, **options: Any) -> "TopDownDetector | BlazePoseDetector":
    """The detector for ``--model``: a :class:`TopDownDetector` for an ONNX path, BlazePose for None."""
    if model is None:
        from sportspose.pipeline.detection.blazepose import BlazePoseDetector
        return BlazePoseDetector(**options)
    return TopDownDetector(model, **options)
