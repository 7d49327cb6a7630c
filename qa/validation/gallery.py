"""The worst-frame gallery of a report: the N camera-frames where the error is largest, as drawn thumbnails.

``check-cameras``: the camera-frames of largest held-out residual (the mean
over the joints scored, px; at least :data:`MIN_JOINTS` of them), each drawn
with the camera's detections and the other cameras' reconstruction projected
into it (detection + held-out residual). ``qa``: the trial-frames of largest
mean error against the marker-derived joints (mm), each in the camera where
the markerless and the marker-derived joints lie farthest apart in pixels,
drawn with its detections, the reconstruction and the marker-derived joints
reprojected.

Each thumbnail is cropped around the person from the camera's video (the
trial's ``videos``) where the session has one, else from a grey canvas of the
calibration's size, drawn by :func:`sportspose.pipeline.overlay.draw.draw_frame`
as the overlay videos are; it is embedded as JPEG (the report stays one file)
and links to the overlay video ``overlays/<trial>/<camera>.mp4`` beside the
report when ``sportspose overlay ... --out <report folder>/overlays`` wrote one.
"""
import base64
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.errors import InputError
from sportspose.qa.validation.report_html import Html, escape

_F = NDArray[np.float64]
N_WORST = 8
MIN_JOINTS = 3                 # a camera-frame is ranked on at least this many joints scored
THUMB_HEIGHT = 220             # px
OVERLAYS = "overlays"          # the folder beside report.html the gallery links into


@dataclass(frozen=True)
class Pick:
    """One camera-frame of the gallery: where, and how large its error."""

    trial: str
    frame: int
    camera: str
    error: float
    unit: str


def worst_heldout(heldout: Any, n: int = N_WORST) -> list[Pick]:
    """The ``n`` camera-frames of largest mean held-out residual over a check's trials (largest first).

    Parameters
    ----------
    heldout : sequence of HeldOut
        :attr:`CameraCheck.heldout`: per trial, residuals (n_cams, n_frames, 17, 2) px, NaN where not scored.
    n : int

    Returns
    -------
    list of Pick
    """
    scores, where = [], []
    for k, h in enumerate(heldout):
        length = np.linalg.norm(h.residuals, axis=-1)                             # (C, F, 17)
        ok = np.isfinite(length)
        count = ok.sum(axis=-1)
        mean = np.where(count >= MIN_JOINTS, np.where(ok, length, 0).sum(axis=-1) / np.maximum(count, 1), -np.inf)
        c, f = np.indices(mean.shape)
        scores.append(mean.ravel())
        where.append(np.stack([np.full(mean.size, k), c.ravel(), f.ravel()], axis=-1))
    if not scores:
        return []
    score = np.concatenate(scores)
    index = np.concatenate(where)
    order = np.argsort(-score, kind="stable")[:n]
    return [Pick(heldout[index[i, 0]].trial, int(index[i, 2]), heldout[index[i, 0]].cameras[index[i, 1]],
                 float(score[i]), "px") for i in order if np.isfinite(score[i])]


def worst_marker_frames(trials: Any, n: int = N_WORST) -> list[tuple[str, int, float]]:
    """The ``n`` (trial, frame, mean error mm) of largest mean error against the markers (no alignment).

    Parameters
    ----------
    trials : sequence of TrialQA
        Evaluation trials: ``errors["none"]`` (n_frames, 17) mm, NaN where not scored.
    """
    scores, where = [], []
    for k, t in enumerate(trials):
        err = np.asarray(t.errors["none"], dtype=float)
        ok = np.isfinite(err)
        count = ok.sum(axis=-1)
        mean = np.where(count >= MIN_JOINTS, np.where(ok, err, 0).sum(axis=-1) / np.maximum(count, 1), -np.inf)
        scores.append(mean)
        where.append(np.stack([np.full(mean.size, k), np.arange(mean.size)], axis=-1))
    if not scores:
        return []
    score = np.concatenate(scores)
    index = np.concatenate(where)
    order = np.argsort(-score, kind="stable")[:n]
    return [(trials[index[i, 0]].name, int(index[i, 1]), float(score[i])) for i in order if np.isfinite(score[i])]


def _source_frame(trial: Any, camera: Any, frame: int) -> tuple[NDArray[np.uint8], bool]:
    """The camera's video frame (BGR) where the trial has one, else a grey canvas; and whether it is video."""
    from sportspose.pipeline.overlay.draw import grey_canvas
    from sportspose.pipeline.overlay.render import read_frame
    from sportspose.qa.validation.overlays import find_video

    if trial is not None and trial.videos is not None and Path(trial.videos).is_dir():
        try:
            path = find_video(Path(trial.videos), camera.name)
            if path is not None:
                return read_frame(path, frame), True
        except InputError:
            pass            # an undecodable video: the thumbnail is drawn on the canvas instead
    return grey_canvas(int(round(camera.size[0])), int(round(camera.size[1]))), False


def thumbnail(image: NDArray[np.uint8], tracks: Any, *, height: int = THUMB_HEIGHT) -> bytes:
    """JPEG of ``image`` cropped around the person of frame 0 of ``tracks``, ``height`` px high, drawn on.

    The crop is scaled first and drawn on after, so that lines and dots keep a
    readable size whatever the camera's resolution.
    """
    import cv2

    from sportspose.pipeline.overlay.draw import Tracks, draw_frame, make_style, person_box

    h, w = image.shape[:2]
    box = person_box(tracks, 0, w, h)
    x0, y0, x1, y1 = box if box is not None else (0, 0, w, h)
    scale = height / (y1 - y0)
    crop = np.ascontiguousarray(cv2.resize(image[y0:y1, x0:x1], (max(1, int(round((x1 - x0) * scale))), height),
                                           interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR),
                                dtype=np.uint8)
    shift = np.array([x0, y0], dtype=float)

    def moved(points: _F) -> _F:   # into the crop's pixels
        out = np.array(points, dtype=float)
        out[..., :2] = (out[..., :2] - shift) * scale
        return out

    drawn = Tracks(moved(tracks.reprojection[:1]), None if tracks.detections is None else moved(tracks.detections[:1]),
                   None if tracks.markers is None else moved(tracks.markers[:1]))
    draw_frame(crop, drawn, 0, make_style(720, 720, legend=False), legend=False)
    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError("a thumbnail could not be encoded as JPEG")
    return buf.tobytes()


@dataclass(frozen=True)
class Thumb:
    pick: Pick
    jpeg: bytes
    from_video: bool
    link: str | None


def _link(report_dir: Path | None, pick: Pick, fps: float) -> str | None:
    if report_dir is None:
        return None
    video = Path(report_dir) / OVERLAYS / pick.trial / f"{pick.camera}.mp4"
    if not video.is_file():
        return None
    rel = os.path.relpath(video, report_dir).replace(os.sep, "/")
    return f"{rel}#t={pick.frame / fps:.3f}"


def heldout_gallery(session: Any, check: Any, *, report_dir: Path | None = None, n: int = N_WORST) -> list[Thumb]:
    """Thumbnails of the worst held-out camera-frames of a rig check (:func:`worst_heldout`)."""
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.pipeline.overlay.draw import Tracks
    from sportspose.pipeline.reconstruction.time_offsets import apply_offsets, session_offsets

    picks = worst_heldout(check.heldout, n)
    if not picks:
        return []
    group = CameraGroup.from_toml(session.require_calibration("the worst-frame gallery"))
    by_trial = {h.trial: h for h in check.heldout}
    keypoints: dict[str, Any] = {}
    out = []
    for p in picks:
        trial = session.trial(p.trial)
        if p.trial not in keypoints:       # on the common clock, as the check scored them
            kp = load_keypoints2d(trial.keypoints2d)
            offsets, origin = session_offsets(trial, group, kp.cameras)
            shifted, _ = apply_offsets(kp.keypoints, kp.cameras, offsets, origin, source=f"trial {trial.name}")
            keypoints[p.trial] = (kp.cameras, shifted, dict(zip(kp.cameras, (float(k) for k in offsets))))
        names, shifted, offs = keypoints[p.trial]
        h = by_trial[p.trial]
        c = h.cameras.index(p.camera)
        det = shifted[p.frame, names.index(p.camera)]
        rep = det[:, :2] + h.residuals[c, p.frame]            # the others' reconstruction, projected
        shown = p.frame + int(round(offs[p.camera]))          # the camera's own frame of that instant
        shown = shown if 0 <= shown < shifted.shape[0] else p.frame
        image, video = _source_frame(trial, group[p.camera], shown)
        tracks = Tracks(rep[None], det[None], None)
        out.append(Thumb(p, thumbnail(image, tracks), video, _link(report_dir, p, session.fps)))
    return out


def marker_gallery(session: Any, evaluation: Any, *, report_dir: Path | None = None,
                   n: int = N_WORST) -> list[Thumb]:
    """Thumbnails of the worst trial-frames against the markers (:func:`worst_marker_frames`), each in the
    camera where the markerless and marker-derived joints lie farthest apart."""
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.pipeline.overlay.draw import Tracks, project_visible

    worst = worst_marker_frames(evaluation, n)
    if not worst or session.calibration is None:
        return []
    from sportspose.qa.validation.overlays import camera_frame_offsets

    group = CameraGroup.from_toml(session.calibration)
    by_name = {t.name: t for t in evaluation}
    keypoints: dict[str, Any] = {}
    out = []
    for name, frame, error in worst:
        t = by_name[name]
        pred = np.stack([project_visible(cam, t.prediction[frame]) for cam in group])      # (C, 17, 2)
        ref = np.stack([project_visible(cam, t.reference[frame]) for cam in group])
        gap = np.linalg.norm(pred - ref, axis=-1)
        ok = np.isfinite(gap)
        mean = np.where(ok.sum(-1) > 0, np.where(ok, gap, 0).sum(-1) / np.maximum(ok.sum(-1), 1), -1.0)
        c = int(np.argmax(mean))
        cam = group[c]
        trial = session.trial(name)
        # the camera's own frame of that instant (its frame offset, where known, to the nearest frame)
        shown = frame + int(round(camera_frame_offsets(trial, group).get(cam.name, 0.0)))
        shown = shown if 0 <= shown < len(t.prediction) else frame
        det = None
        if trial.keypoints2d is not None:
            if name not in keypoints:
                keypoints[name] = load_keypoints2d(trial.keypoints2d)
            kp = keypoints[name]
            if cam.name in kp.cameras and shown < kp.keypoints.shape[0]:
                det = kp.keypoints[shown, kp.cameras.index(cam.name)][None]
        pick = Pick(name, frame, cam.name, error, "mm")
        image, video = _source_frame(trial, cam, shown)
        tracks = Tracks(pred[c][None], det, ref[c][None])
        out.append(Thumb(pick, thumbnail(image, tracks), video, _link(report_dir, pick, session.fps)))
    return out


def gallery_html(thumbs: list[Thumb], *, heading: str, note: str) -> Html:
    """The gallery section: a heading, a note, and the labelled thumbnails (JPEG embedded)."""
    parts = [f"<h3>{escape(heading)}</h3>", f'<p class="note">{escape(note)}</p>']
    if not thumbs:
        parts.append('<p class="note">No frame to show (nothing scored).</p>')
        return Html("\n".join(parts))
    cells = []
    for th in thumbs:
        p = th.pick
        data = base64.b64encode(th.jpeg).decode("ascii")
        label = f"{p.trial}, frame {p.frame}, {p.camera}: {p.error:.1f} {p.unit}"
        img = f'<img alt="{escape(label)}" src="data:image/jpeg;base64,{data}">'
        if th.link:
            img = f'<a href="{escape(th.link)}" title="overlay video at this frame">{img}</a>'
        where = "" if th.from_video else " (no video: canvas)"
        cells.append(f'<figure class="thumb">{img}<figcaption>{escape(label + where)}</figcaption></figure>')
    parts.append('<div class="gallery">' + "".join(cells) + "</div>")
    return Html("\n".join(parts))


def heldout_section(session: Any, check: Any, *, report_dir: Path | None = None, n: int = N_WORST) -> Html:
    """The check-cameras gallery as HTML (classes ``gallery`` and ``thumb`` of the report's style sheet)."""
    try:
        thumbs = heldout_gallery(session, check, report_dir=report_dir, n=n)
    except InputError as exc:
        return Html(f'<h3>Worst camera-frames</h3><p class="note">Not drawn: {escape(exc)}</p>')
    return gallery_html(
        thumbs, heading="Worst camera-frames (held-out residual)",
        note=f"The {len(thumbs)} camera-frames of largest mean held-out residual over the joints scored (px): the "
             "camera's detections (dots, by confidence) against the other cameras' reconstruction projected into "
             "it (blue skeleton), residual lines green < 5 px, orange 5-15 px, red > 15 px. A click opens the "
             f"overlay video where one was written into {OVERLAYS}/ beside this report.")


def marker_section(session: Any, evaluation: Any, *, report_dir: Path | None = None, n: int = N_WORST) -> Html:
    """The qa gallery as HTML (classes ``gallery`` and ``thumb`` of the report's style sheet)."""
    try:
        thumbs = marker_gallery(session, evaluation, report_dir=report_dir, n=n)
    except InputError as exc:
        return Html(f'<h2>Worst frames</h2><p class="note">Not drawn: {escape(exc)}</p>')
    if session.calibration is None:
        return Html('<h2>Worst frames</h2><p class="note">Not drawn: session.toml gives no calibration to '
                    "project the joints into a camera.</p>")
    return Html("<h2>Worst frames</h2>" + gallery_html(
        thumbs, heading="Largest error against the markers",
        note=f"The {len(thumbs)} frames of largest mean error (no alignment, mm) of the evaluation trials, each in "
             "the camera where the markerless joints (blue skeleton) and the marker-derived joints (magenta) lie "
             "farthest apart; the camera's detections as dots. A click opens the overlay video where one was "
             f"written into {OVERLAYS}/ beside this report."))
