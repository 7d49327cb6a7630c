"""The overlay of one camera's frame: detections, reprojected skeleton, residuals, marker-derived joints.

Everything here is pure: arrays in, pixels out. :func:`camera_tracks` projects
a whole trial at once (vectorised over frames and joints); :func:`draw_frame`
then draws one frame with a fixed number of OpenCV calls (one per colour
class, never one per joint), so that a long video costs decoding and encoding,
not drawing. Images are OpenCV's BGR uint8, shape (height, width, 3).

What is drawn, and in which colour (the legend on every frame says the same):

- the reconstruction projected through the camera's calibration, as the
  COCO-17 skeleton (light blue bones, white joints);
- the marker-derived joint centres (where the session has markers), magenta
  diamonds joined by thin magenta bones;
- the 2D detections, filled dots coloured by confidence in five steps from
  dark red (0) through yellow to green (1);
- each joint's residual, a line from the detection to the reprojection,
  green below :data:`RESIDUAL_STEPS_PX` [0] px, orange up to [1], red above
  (drawn last, over the dots);
- the trial, camera, frame number and time.
"""
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.model import Camera
from sportspose.protocols.skeleton import BONES, N_JOINTS

_F = NDArray[np.float64]
_U8 = NDArray[np.uint8]

# Residual colour steps, px: a detector's own scatter on a calibrated rig stays within a few pixels,
# a bumped camera or a joint on the wrong limb lands tens of pixels away.
RESIDUAL_STEPS_PX = (5.0, 15.0)
RESIDUAL_COLOURS = ((80, 200, 60), (0, 160, 255), (40, 40, 230))          # BGR: green, orange, red
CONFIDENCE_STEPS = (0.2, 0.4, 0.6, 0.8)                                    # 5 classes
# BGR, low to high confidence: dark red, red-orange, yellow, yellow-green, green (none equal to a residual colour)
CONFIDENCE_COLOURS = ((30, 0, 170), (20, 90, 250), (0, 220, 255), (0, 230, 160), (60, 200, 40))
BONE_COLOUR = (255, 200, 80)          # light blue
JOINT_COLOUR = (255, 255, 255)
MARKER_COLOUR = (230, 60, 230)        # magenta
TEXT_COLOUR = (255, 255, 255)
PANEL_COLOUR = (40, 40, 40)
CANVAS_GREY = 128
_BONES = np.array(BONES, dtype=np.intp)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True, eq=False)
class Tracks:
    """What one camera's overlay draws, for every frame of its video.

    Attributes
    ----------
    reprojection : ndarray, shape (n_frames, 17, 2)
        The reconstruction projected into the camera, px; NaN where missing or
        behind the camera.
    detections : ndarray, shape (n_frames, 17, 3) or None
        x, y, confidence; NaN (or confidence 0) where not detected.
    markers : ndarray, shape (n_frames, 17, 2) or None
        Marker-derived joint centres projected, px.
    residual_px : ndarray, shape (n_frames, 17)
        Length of reprojection minus detection, px; NaN where either is missing.
    """

    reprojection: _F
    detections: _F | None = None
    markers: _F | None = None

    @property
    def n_frames(self) -> int:
        return int(self.reprojection.shape[0])

    @property
    def residual_px(self) -> _F:
        if self.detections is None:
            return np.full(self.reprojection.shape[:2], np.nan)
        det = np.where((self.detections[..., 2:3] > 0), self.detections[..., :2], np.nan)
        return np.linalg.norm(self.reprojection - det, axis=-1)

    def frames(self, index: "slice | NDArray[np.intp]") -> "Tracks":
        """The tracks of some frames only (a crop in time)."""
        return Tracks(self.reprojection[index],
                      None if self.detections is None else self.detections[index],
                      None if self.markers is None else self.markers[index])


def shift_in_time(values: ArrayLike, offset: float) -> _F:
    """Values re-timed onto a camera whose frame ``i + offset`` shows the rig's frame ``i``.

    Parameters
    ----------
    values : ndarray, shape (n_frames, ...)
        On the rig's time line (time axis first).
    offset : float
        The camera's frame offset (FORMATS.md ``camera_frame_offsets``); may be
        fractional (linear interpolation in time).

    Returns
    -------
    ndarray, shape (n_frames, ...)
        ``out[v] = values[v - offset]``; NaN where ``v - offset`` falls outside
        the recording.
    """
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    if offset == 0 or n == 0:
        return values.copy()
    t = np.arange(n) - float(offset)
    i0 = np.floor(t).astype(np.intp)
    w = (t - i0).reshape((n,) + (1,) * (values.ndim - 1))
    lo, hi = np.clip(i0, 0, n - 1), np.clip(i0 + 1, 0, n - 1)
    out = np.where(w == 0, values[lo], (1 - w) * values[lo] + w * values[hi])
    inside = (i0 >= 0) & ((i0 <= n - 2) | ((i0 == n - 1) & (w.ravel() == 0)))
    out[~inside] = np.nan
    return out


def project_visible(camera: Camera, points: ArrayLike) -> _F:
    """Pixels of world points (..., 3) mm, NaN where missing or not in front of the camera."""
    points = np.asarray(points, dtype=float)
    with np.errstate(invalid="ignore"):
        front = camera.depth(points) > 0
    return np.where(front[..., None], camera.project(points), np.nan)


def camera_tracks(camera: Camera, joints: ArrayLike, *, detections: ArrayLike | None = None,
                  marker_joints: ArrayLike | None = None, frame_offset: float = 0.0) -> Tracks:
    """Project a trial's reconstruction (and marker-derived joints) into one camera.

    Parameters
    ----------
    camera : Camera
    joints : ndarray, shape (n_frames, 17, 3)
        The reconstruction, world mm, on the rig's time line.
    detections : ndarray, shape (n_frames, 17, 3), optional
        This camera's keypoints2d (its own frames, as detected in its video).
    marker_joints : ndarray, shape (n_frames, 17, 3), optional
        Marker-derived joint centres, world mm, on the rig's time line.
    frame_offset : float
        The camera's frame offset: the 3D is re-timed onto its frames
        (:func:`shift_in_time`) before projecting.

    Returns
    -------
    Tracks
    """
    joints = shift_in_time(joints, frame_offset)
    markers = None
    if marker_joints is not None:
        markers = project_visible(camera, shift_in_time(marker_joints, frame_offset))
    det = None if detections is None else np.asarray(detections, dtype=float)
    return Tracks(project_visible(camera, joints), det, markers)


def _classes(values: _F, steps: tuple[float, ...]) -> NDArray[np.intp]:
    return np.searchsorted(np.asarray(steps), values, side="right")


def _disc(radius: float, n: int = 12) -> _F:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


_DIAMOND = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
_FIXED = 4                      # sub-pixel bits for OpenCV's drawing: positions to 1/16 px
_SCALE = float(1 << _FIXED)


def _fixed(points: _F) -> NDArray[np.int32]:
    return np.round(points * _SCALE).astype(np.int32)


@dataclass(frozen=True, eq=False)
class Style:
    """Line widths, dot sizes and the legend, scaled to an image size (computed once per video)."""

    width: int
    height: int
    thickness: int
    radius: float
    font_scale: float
    legend: _U8            # (h, w, 3) BGR panel, top-left corner of the frame
    header_height: int     # rows of the panel's first line (trial, camera, frame, time)

    @property
    def legend_box(self) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) of the legend panel in the frame, px."""
        return 0, 0, self.legend.shape[1], self.legend.shape[0]


def make_style(width: int, height: int, *, markers: bool = False, legend: bool = True) -> Style:
    """The style for frames of ``width`` x ``height`` px; ``markers``: the legend names them."""
    scale = max(min(width, height) / 720.0, 0.35)
    thickness = max(1, int(round(2 * scale)))
    font = 0.5 * scale
    line_h = int(np.ceil(cv2.getTextSize("Ag", _FONT, font, thickness)[0][1] * 1.9)) + 2
    pad = int(round(6 * scale)) + 2
    items: list[tuple[str, tuple[int, int, int], str]] = [
        ("detection, by confidence 0 .. 1", CONFIDENCE_COLOURS[2], "scale"),
        ("reprojected reconstruction", BONE_COLOUR, "bone"),
        (f"residual < {RESIDUAL_STEPS_PX[0]:g} px", RESIDUAL_COLOURS[0], "line"),
        (f"residual {RESIDUAL_STEPS_PX[0]:g}-{RESIDUAL_STEPS_PX[1]:g} px", RESIDUAL_COLOURS[1], "line"),
        (f"residual > {RESIDUAL_STEPS_PX[1]:g} px", RESIDUAL_COLOURS[2], "line"),
    ]
    if markers:
        items.append(("marker-derived joint", MARKER_COLOUR, "diamond"))
    sample_w = int(round(34 * scale)) + 6
    header_w = cv2.getTextSize("frame 000000 / 000000  t 0000.000 s", _FONT, font, thickness)[0][0]
    widths = [cv2.getTextSize(text, _FONT, font, thickness)[0][0] for text, _, _ in items]
    panel_w = min(width, max(header_w, sample_w + max(widths)) + 2 * pad)
    rows = (1 + len(items)) if legend else 1
    panel_h = min(height, rows * line_h + 2 * pad)
    panel = np.full((panel_h, panel_w, 3), PANEL_COLOUR, np.uint8)
    if legend:
        for i, (text, colour, kind) in enumerate(items):
            y = pad + (i + 1) * line_h + line_h // 2
            x0, x1 = pad, pad + sample_w - 6
            if kind == "scale":
                step = (x1 - x0) / len(CONFIDENCE_COLOURS)
                for k, c in enumerate(CONFIDENCE_COLOURS):
                    cv2.circle(panel, (int(x0 + (k + 0.5) * step), y), max(2, int(step / 2) - 1), c, -1, cv2.LINE_AA)
            elif kind == "diamond":
                r = line_h / 3
                pts = _fixed(np.array([(x0 + x1) / 2, y]) + r * _DIAMOND)
                cv2.fillPoly(panel, [pts], colour, cv2.LINE_AA, _FIXED)
            else:
                cv2.line(panel, (x0, y), (x1, y), colour, thickness + (1 if kind == "bone" else 0), cv2.LINE_AA)
            cv2.putText(panel, text, (x0 + sample_w, y + line_h // 4), _FONT, font, TEXT_COLOUR, thickness,
                        cv2.LINE_AA)
    return Style(width, height, thickness, 2.2 * scale + 1.0, font, panel, pad + line_h)


def header_text(frame: int, n_frames: int, fps: float, label: str = "") -> str:
    """``label  frame i / n  t s`` with the time of frame ``i`` at ``fps``."""
    head = f"{label}  " if label else ""
    return f"{head}frame {frame} / {n_frames}  t {frame / fps:.3f} s"


def draw_frame(image: _U8, tracks: Tracks, frame: int, style: Style, *, header: str | None = None,
               legend: bool = True) -> _U8:
    """Draw frame ``frame`` of ``tracks`` onto ``image`` (in place) and return it.

    Parameters
    ----------
    image : ndarray, shape (height, width, 3), uint8
        BGR; drawn on in place.
    tracks : Tracks
    frame : int
        Index into ``tracks``.
    style : Style
        From :func:`make_style` for this image size.
    header : str, optional
        The panel's first line (:func:`header_text`); drawn with the legend.
    legend : bool
        Draw the panel (off for thumbnails).
    """
    t, r = style.thickness, style.radius
    rep = tracks.reprojection[frame]
    ok = np.isfinite(rep).all(axis=-1)
    _skeleton(image, rep, ok, BONE_COLOUR, t + 1)
    if ok.any():
        dots = _fixed(rep[ok][:, None, :] + _disc(max(1.5, r * 0.55), 8)[None])
        cv2.fillPoly(image, list(dots), JOINT_COLOUR, cv2.LINE_AA, _FIXED)
    if tracks.markers is not None:
        mk = tracks.markers[frame]
        mok = np.isfinite(mk).all(axis=-1)
        _skeleton(image, mk, mok, MARKER_COLOUR, max(1, t - 1))
        if mok.any():
            dia = _fixed(mk[mok][:, None, :] + 1.3 * r * _DIAMOND[None])
            cv2.fillPoly(image, list(dia), MARKER_COLOUR, cv2.LINE_AA, _FIXED)
    if tracks.detections is not None:
        det = tracks.detections[frame]
        seen = np.isfinite(det[:, :2]).all(axis=-1) & (np.nan_to_num(det[:, 2]) > 0)
        cls = _classes(det[:, 2], CONFIDENCE_STEPS)
        disc = _disc(r)
        for k, colour in enumerate(CONFIDENCE_COLOURS):
            sel = seen & (cls == k)
            if sel.any():
                pts = _fixed(det[sel, None, :2] + disc[None])
                cv2.fillPoly(image, list(pts), colour, cv2.LINE_AA, _FIXED)
                cv2.polylines(image, list(pts), True, (0, 0, 0), 1, cv2.LINE_AA, _FIXED)
        # residuals last, over the dots: a short one must still show
        both = seen & ok
        if both.any():
            res = np.linalg.norm(rep - det[:, :2], axis=-1)
            cls = _classes(res, RESIDUAL_STEPS_PX)
            for k, colour in enumerate(RESIDUAL_COLOURS):
                sel = both & (cls == k)
                if sel.any():
                    segs = _fixed(np.stack([det[sel, :2], rep[sel]], axis=1))
                    cv2.polylines(image, list(segs), False, colour, t, cv2.LINE_AA, _FIXED)
    if legend:
        x0, y0, x1, y1 = style.legend_box
        panel = image[y0:y1, x0:x1]
        panel[:] = style.legend[: panel.shape[0], : panel.shape[1]]
        if header:
            cv2.putText(image, header, (int(style.header_height * 0.25) + 2, int(style.header_height * 0.8)),
                        _FONT, style.font_scale, TEXT_COLOUR, style.thickness, cv2.LINE_AA)
    return image


def _skeleton(image: _U8, points: _F, ok: NDArray[np.bool_], colour: tuple[int, int, int], thickness: int) -> None:
    """COCO bones between the points present, one OpenCV call."""
    if points.shape[0] != N_JOINTS:
        raise ValueError(f"points has {points.shape[0]} joints but the COCO skeleton has {N_JOINTS}")
    both = ok[_BONES[:, 0]] & ok[_BONES[:, 1]]
    if both.any():
        segs = _fixed(points[_BONES[both]])
        cv2.polylines(image, list(segs), False, colour, thickness, cv2.LINE_AA, _FIXED)


def grey_canvas(width: int, height: int) -> _U8:
    """A mid-grey BGR frame, for a trial without video."""
    return np.full((height, width, 3), CANVAS_GREY, np.uint8)


def person_box(tracks: Tracks, frame: int, width: int, height: int, *, margin: float = 0.25,
               min_side: int = 96) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) around everything drawn of frame ``frame``, padded, inside the image; None if nothing.

    Parameters
    ----------
    margin : float
        Padding, a fraction of the box's larger side on each side.
    min_side : int
        Smallest side of the box, px (a distant person still gives a readable thumbnail).
    """
    pts = [tracks.reprojection[frame]]
    if tracks.detections is not None:
        d = tracks.detections[frame]
        pts.append(np.where((np.nan_to_num(d[:, 2:3]) > 0), d[:, :2], np.nan))
    if tracks.markers is not None:
        pts.append(tracks.markers[frame])
    p = np.concatenate(pts)
    p = p[np.isfinite(p).all(axis=-1)]
    p = p[(p[:, 0] > -width) & (p[:, 0] < 2 * width) & (p[:, 1] > -height) & (p[:, 1] < 2 * height)]
    if not len(p):
        return None
    lo, hi = p.min(axis=0), p.max(axis=0)
    side = max(float((hi - lo).max()) * (1 + 2 * margin), float(min_side))
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2 + margin * (hi - lo).max(), side / 2 * np.array([0.75, 1.0]))
    x0, y0 = np.floor(np.maximum(centre - half, 0)).astype(int)
    x1, y1 = np.ceil(np.minimum(centre + half, [width, height])).astype(int)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return int(x0), int(y0), int(x1), int(y1)
