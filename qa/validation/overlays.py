"""The overlay videos of a session (``sportspose overlay``): what to draw per trial and camera, then the files.

For each trial and camera: the camera's detections (keypoints2d), the trial's
reconstruction (``--poses DIR/<trial>/poses3d.npz``) projected through the
calibration, and, where the session has markers and calibration trials, the
marker-derived joint centres of the fitted protocol (the QA's fit, Eq. 5-6),
drawn by :mod:`sportspose.pipeline.overlay` onto the camera's video (the
trial's ``videos`` folder) or, without one, onto a grey canvas of the
calibration's image size. The camera's frame offset (a trial's
``camera_frame_offsets``, else the calibration's ``[metadata] frame_offsets``)
re-times the 3D onto the camera's own frames.

A camera that fails (its video missing or undecodable, its frame count not
the reconstruction's) is named in :attr:`OverlayRun.errors` and the others are
still written.
"""
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.io.arrays import load_keypoints2d, load_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import output_path
from sportspose.protocols.session import Session, Trial

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup

_F = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CameraJob:
    """One overlay to write: a camera of a trial, its source and what is drawn."""

    trial: str
    camera: str
    out: Path
    source: Path | None
    size: tuple[int, int]
    fps: float
    n_frames: int
    frame_offset: float
    frames: range      # the video frames written
    tracks: Any        # pipeline.overlay.draw.Tracks, for every frame of the video


@dataclass
class OverlayRun:
    """What :func:`write_overlays` wrote, and what it could not."""

    codec: str = ""
    files: dict[tuple[str, str], Path] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def parse_frames(text: str | None) -> tuple[int | None, int | None]:
    """``A:B`` (either side may be empty) as (start, stop), frames ``A..B-1``; None, None for all."""
    if text is None:
        return None, None
    parts = text.split(":")
    if len(parts) != 2:
        raise InputError(f"--frames {text!r}: expected A:B (frames A to B-1, either side may be left empty)")
    out: list[int | None] = []
    for p in parts:
        p = p.strip()
        if not p:
            out.append(None)
            continue
        try:
            out.append(int(p))
        except ValueError:
            raise InputError(f"--frames {text!r}: {p!r} is not a whole frame number") from None
    start, stop = out
    if start is not None and start < 0 or stop is not None and stop < 0:
        raise InputError(f"--frames {text!r}: frame numbers start at 0")
    if start is not None and stop is not None and stop <= start:
        raise InputError(f"--frames {text!r}: B must be greater than A (frames A to B-1)")
    return start, stop


def frame_range(frames: tuple[int | None, int | None], n_frames: int, *, what: str) -> range:
    """The frames of ``--frames`` in a recording of ``n_frames``; InputError if they leave it."""
    start = 0 if frames[0] is None else frames[0]
    stop = n_frames if frames[1] is None else frames[1]
    if start >= n_frames or stop > n_frames:
        raise InputError(f"{what}: --frames {frames[0] if frames[0] is not None else ''}:"
                         f"{frames[1] if frames[1] is not None else ''} lies outside the recording of "
                         f"{n_frames} frames (0..{n_frames - 1})")
    return range(start, stop)


def camera_frame_offsets(trial: Trial, calibration: "CameraGroup") -> dict[str, float]:
    """Frame offset per camera of the calibration: the trial's ``camera_frame_offsets``, else the calibration's
    ``[metadata] frame_offsets`` (as every reader of 2D applies them,
    :func:`~sportspose.pipeline.reconstruction.time_offsets.session_offsets`); 0 for cameras not listed."""
    from sportspose.pipeline.reconstruction.time_offsets import session_offsets

    offsets, _ = session_offsets(trial, calibration, calibration.names)
    return dict(zip(calibration.names, (float(k) for k in offsets)))


def find_video(folder: Path, camera: str) -> Path | None:
    """``folder/<camera>.<ext>`` (any video extension), None if there is none; InputError if several."""
    from sportspose.pipeline.detection.video import VIDEO_EXTENSIONS

    hits = sorted(p for p in folder.iterdir() if p.is_file() and p.stem == camera
                  and p.suffix.lower() in VIDEO_EXTENSIONS)
    if len(hits) > 1:
        raise InputError(f"{folder}: camera {camera} has several videos: {', '.join(p.name for p in hits)}")
    return hits[0] if hits else None


def trial_poses(session: Session, poses_dir: Path, trials: Sequence[str] | None, *,
                only: Sequence[str] | None = None) -> tuple[dict[str, _F], list[str]]:
    """Joints (n_frames, 17, 3) mm per trial from ``poses_dir/<trial>/poses3d.npz`` (else the session's poses3d).

    ``trials`` None: every trial that has one; the others are named in the
    notes. ``only``: just these trials, those without one left out silently
    (an empty result is no error).
    """
    if only is not None:
        chosen = [session.trial(t) for t in only]
        if not chosen:
            return {}, []
    else:
        chosen = [session.trial(t) for t in trials] if trials else list(session.trials)
    out, notes = {}, []
    for t in chosen:
        path = output_path(poses_dir, t.name, "poses3d.npz", what="poses3d")
        if not path.is_file() and t.poses3d is not None:
            path = t.poses3d
        if not path.is_file():
            msg = f"trial {t.name}: no {poses_dir / t.name / 'poses3d.npz'}" + \
                  ("" if t.poses3d is None else f" nor {t.poses3d}")
            if trials:
                raise InputError(f"{msg} (run 'sportspose reconstruct SESSION --out {poses_dir}' first)")
            notes.append(f"{msg}: left out")
            continue
        poses = load_poses3d(path)
        if poses.fps is not None and abs(poses.fps - session.fps) > 1e-4 * session.fps:
            raise InputError(f"{path}: fps is {poses.fps:g} Hz but the session's fps is {session.fps:g} Hz")
        out[t.name] = poses.joints
    if not out and only is None:
        raise InputError(f"{poses_dir}: holds no <trial>/poses3d.npz of the session's trials "
                         f"({', '.join(t.name for t in chosen)}); run 'sportspose reconstruct' first")
    return out, notes


def marker_joints(session: Session, poses: Mapping[str, _F], trials: Sequence[str], *,
                  poses_dir: Path | None = None) -> tuple[dict[str, _F], list[str]]:
    """Marker-derived joint centres (n_frames, 17, 3) mm per trial with markers, by the protocol fitted on the
    session's calibration trials (as ``sportspose qa``); the notes say why none are drawn where they are not.

    ``poses`` holds the reconstructions at hand; calibration trials not among
    them are read from ``poses_dir`` (as :func:`trial_poses`).
    """
    from sportspose.protocols.markerset import load_markerset
    from sportspose.qa.validation.c3d import Markers
    from sportspose.qa.validation.protocol_fit import CalibrationTrial, fit_protocol
    from sportspose.qa.validation.sync import apply_offset, check_rates, resample_synchronised

    wanted = [session.trial(t) for t in trials if session.trial(t).markers is not None]
    if not wanted:
        return {}, []
    calib = [t for t in session.trials_of_kind("calibration") if t.markers is not None]
    if poses_dir is not None:        # the fit needs the calibration trials, drawn or not
        more, _ = trial_poses(session, poses_dir, None, only=[t.name for t in calib if t.name not in poses])
        poses = {**poses, **more}
    lacking = [t.name for t in calib if t.name not in poses]
    if not calib or lacking:
        why = ("no calibration trial with markers to fit the joint protocol on" if not calib else
               f"calibration trials {', '.join(lacking)} have no poses3d in --poses to fit the joint protocol on")
        return {}, [f"marker-derived joints not drawn: {why}"]

    def synced(t: Trial, n: int) -> tuple[_F, tuple[str, ...]]:
        assert t.markers is not None
        m = Markers.from_c3d(t.markers)
        positions, offset = m.positions, t.marker_frame_offset
        if not check_rates(m.rate, session.fps, source=t.markers, resample=True):
            positions, offset = resample_synchronised(positions, m.rate, session.fps, offset)
        return apply_offset(positions, n, offset), tuple(m.labels)

    loaded = {t.name: synced(t, len(poses[t.name])) for t in {t.name: t for t in calib + wanted
                                                              if t.name in poses}.values()}
    markerset = load_markerset(session.markerset) if session.markerset is not None else None
    fit = fit_protocol([CalibrationTrial(t.name, *loaded[t.name], poses[t.name]) for t in calib],
                       triplets=markerset.triplets if markerset else None,
                       candidates=markerset.markers if markerset else None)
    out = {}
    for t in wanted:
        if t.name in loaded:
            out[t.name] = fit.map(*loaded[t.name], source=t.markers)
    return out, []


def plan_overlays(session: Session, poses_dir: Path, out_dir: Path, *, trials: Sequence[str] | None = None,
                  cameras: Sequence[str] | None = None, frames: tuple[int | None, int | None] = (None, None),
                  fmt: str = "mp4") -> tuple[list[CameraJob], OverlayRun]:
    """Every camera of every trial to draw, checked before anything is written."""
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.detection.video import video_info
    from sportspose.pipeline.detection.video_size import padding_only
    from sportspose.pipeline.overlay.draw import camera_tracks

    run = OverlayRun()
    poses, notes = trial_poses(session, poses_dir, trials)
    run.notes += notes
    if session.calibration is None:
        raise InputError(f"{session.source}: trials {', '.join(poses)} cannot be drawn: session.toml gives no "
                         "'calibration', so there is no camera to project into and no image size")
    group = CameraGroup.from_toml(session.calibration)
    if cameras:
        unknown = [c for c in cameras if c not in group.names]
        if unknown:
            raise InputError(f"{session.calibration}: no camera {', '.join(unknown)}; cameras are "
                             f"{', '.join(group.names)}")
    names = [c for c in group.names if not cameras or c in cameras]
    markers, notes = marker_joints(session, poses, list(poses), poses_dir=poses_dir)
    run.notes += notes
    jobs = []
    for name, joints in poses.items():
        trial = session.trial(name)
        offsets = camera_frame_offsets(trial, group)
        det: dict[str, _F] = {}
        if trial.keypoints2d is not None:
            kp = load_keypoints2d(trial.keypoints2d)
            if kp.keypoints.shape[0] != joints.shape[0]:
                raise InputError(f"{trial.keypoints2d}: {kp.keypoints.shape[0]} frames but the trial's poses3d has "
                                 f"{joints.shape[0]}")
            det = {c: kp.keypoints[:, i] for i, c in enumerate(kp.cameras)}
        else:
            run.notes.append(f"trial {name}: no keypoints2d, so no detections or residuals drawn")
        if trial.videos is not None and not trial.videos.is_dir():
            run.errors.append(f"trial {name}: its videos folder {trial.videos} is not a folder (or does not exist)")
            continue
        for cam_name in names:
            cam = group[cam_name]
            what = f"trial {name}, camera {cam_name}"
            source, fps, n = None, session.fps, joints.shape[0]
            size = (int(round(cam.size[0])), int(round(cam.size[1])))
            if trial.videos is not None:
                try:
                    source = find_video(trial.videos, cam_name)
                    if source is None:
                        raise InputError(f"{trial.videos}: no video for camera {cam_name} (expected "
                                         f"{cam_name}.<ext>)")
                    n, vfps, size = video_info(source)
                except InputError as exc:
                    run.errors.append(f"{what}: {exc}")
                    continue
                fps = vfps if np.isfinite(vfps) and vfps > 0 else session.fps
                if n != joints.shape[0]:
                    run.errors.append(f"{what}: {source} has {n} frames but the poses3d has {joints.shape[0]}")
                    continue
                if size != (int(round(cam.size[0])), int(round(cam.size[1]))):
                    said = (f"{source.name} is {size[0]} x {size[1]} px but the calibration gives "
                            f"{cam.size[0]:g} x {cam.size[1]:g} px")
                    if not padding_only(size, cam.size):      # pixels of another size mean nothing here
                        run.errors.append(f"{what}: {said}: the video is not the calibrated camera's picture "
                                          "(rescaled, cropped or turned)")
                        continue
                    run.notes.append(f"{what}: {said} (an encoder's padding to a multiple of 16 px: drawn as it is)")
            rng = frame_range(frames, n, what=what)
            sub = cam_name if fmt == "png" else f"{cam_name}.mp4"
            tracks = camera_tracks(cam, joints, detections=det.get(cam_name), marker_joints=markers.get(name),
                                   frame_offset=offsets.get(cam_name, 0.0))
            jobs.append(CameraJob(name, cam_name, output_path(out_dir, name, sub), source, size, fps, n,
                                  offsets.get(cam_name, 0.0), rng, tracks))
        missing_det = [c for c in names if det and c not in det]
        if missing_det:
            run.notes.append(f"trial {name}: keypoints2d has no camera {', '.join(missing_det)}: drawn without "
                             "detections")
    return jobs, run


def write_overlays(session: Session, poses_dir: Path, out_dir: Path, *, trials: Sequence[str] | None = None,
                   cameras: Sequence[str] | None = None, frames: tuple[int | None, int | None] = (None, None),
                   fmt: str = "mp4", progress: bool = True) -> OverlayRun:
    """Write ``out_dir/<trial>/<camera>.mp4`` (or ``<camera>/frame_NNNNNN.png``) for every trial and camera.

    Parameters
    ----------
    session : Session
    poses_dir : path
        ``poses_dir/<trial>/poses3d.npz`` (reconstruct's output).
    out_dir : path
    trials, cameras : sequence of str, optional
        Only these (default: every trial with a poses3d, every camera).
    frames : (int or None, int or None)
        Video frames ``start..stop-1`` (:func:`parse_frames`).
    fmt : {"mp4", "png"}
    progress : bool
        A tqdm bar over the frames (stderr).

    Returns
    -------
    OverlayRun
        Its ``errors`` name each camera that could not be drawn; the others are written.
    """
    from tqdm import tqdm

    from sportspose.pipeline.overlay.draw import make_style
    from sportspose.pipeline.overlay.render import render_camera

    jobs, run = plan_overlays(session, Path(poses_dir), Path(out_dir), trials=trials, cameras=cameras,
                              frames=frames, fmt=fmt)
    total = sum(len(job.frames) for job in jobs)
    with tqdm(total=total, desc="overlay", unit="frame", disable=not progress or None, leave=False) as bar:
        for job in jobs:
            tracks = job.tracks
            style = make_style(*job.size, markers=tracks.markers is not None)
            bar.set_postfix_str(f"{job.trial}/{job.camera}")
            try:
                run.codec = render_camera(job.out, tracks, style, frames=job.frames, fps=job.fps, fmt=fmt,
                                          source=job.source, label=f"{job.trial}  {job.camera}",
                                          n_total=job.n_frames, progress=bar.update)
            except InputError as exc:
                run.errors.append(f"trial {job.trial}, camera {job.camera}: {exc}")
                continue
            run.files[(job.trial, job.camera)] = job.out
    return run
