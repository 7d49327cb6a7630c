"""Write a complete synthetic session folder (FORMATS.md) and its ground truth.

Layout: session.toml, calibration.toml, markerset.toml, trials/<trial>/
keypoints2d.npz and markers.c3d (written with ezc3d, as Qualisys exports
them), and ground_truth.npz with the truth the QA is checked against.
"""
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from sportspose.pipeline.io.arrays import save_keypoints2d
from sportspose.pipeline.io.exports import write_c3d
from sportspose.pipeline.io.npz import save_npz
from sportspose.protocols.activities import ACTIVITIES, CALIBRATION_ACTIVITIES
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, atomic_path, write_text_atomic
from sportspose.protocols.markerset import default_markerset
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.protocols.tomlfile import toml_string
from sportspose.qa.synth.body import make_subject
from sportspose.qa.synth.detector import ERROR_KINDS, DetectorErrors
from sportspose.qa.synth.rig import MAX_CAMERAS, make_rig
from sportspose.qa.synth.trial import synth_trial, true_protocol_weights

CALIBRATION_TRIALS = (("static_01", "static"), ("rom_01", "range_of_motion"))


def _trial_plan(activities: Iterable[str], reps: int) -> list[tuple[str, str, str]]:
    plan = [(name, "calibration", act) for name, act in CALIBRATION_TRIALS]
    for act in activities:
        for rep in range(1, reps + 1):
            plan.append((f"{act}_{rep:02d}", "evaluation", act))
    return plan


def _check_out_dir(out_dir: StrPath, overwrite: bool) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out} is not empty; choose an empty folder or pass overwrite=True (--overwrite)")
    return out


def write_session(out_dir: StrPath, *, seed: int = 0, activities: Iterable[str] = ACTIVITIES, reps: int = 1,
                  n_frames: int | None = None, errors: DetectorErrors = DetectorErrors(),
                  subject_prefix: str | None = None, overwrite: bool = False, subject_name: str = "S01",
                  marker_lead: int = 5, progress: Callable[[Any], Iterable[Any]] | None = None,
                  rig_seed: int | None = None, cameras: int = 7) -> Path:
    """Write a synthetic session folder and ground_truth.npz.

    Parameters
    ----------
    out_dir : path
        Created if needed; must be empty unless ``overwrite``.
    seed : int
        Seeds rig, subject and every trial (trial seeds derive from it).
    activities : sequence of str
        Evaluation activities, each recorded ``reps`` times ("tennis_01", ...).
        The calibration trials "static_01" and "rom_01" always come first.
    n_frames : int, optional
        Markerless frames per trial; default each activity's natural length.
    errors : DetectorErrors
    subject_prefix : str, optional
        C3D labels carry ``PREFIX:`` as Qualisys / Vicon exports do.
    marker_lead : int
        Marker frames before the first markerless frame (``marker_frame_offset``).
    progress : callable, optional
        Wraps the iterable of trials (e.g. ``tqdm``).
    cameras : int
        Cameras of the rig: 7 is the paper's lab; another count is spread
        around the volume on its pattern (``make_rig(layout="ring")``).
    rig_seed : int, optional
        Seeds the camera rig instead of ``seed`` (the subjects of one lab share a rig).

    Returns
    -------
    Path
        The session folder.
    """
    out = _check_out_dir(out_dir, overwrite)
    unknown = [a for a in activities if a not in ACTIVITIES + CALIBRATION_ACTIVITIES]
    if unknown:
        raise InputError(f"unknown activities {', '.join(map(repr, unknown))}; expected some of {', '.join(ACTIVITIES)}")
    if int(reps) < 1:
        raise InputError(f"reps is {reps} but expected at least 1")
    if isinstance(cameras, bool) or not isinstance(cameras, (int, np.integer)) or not 2 <= cameras <= MAX_CAMERAS:
        raise InputError(f"cameras is {cameras!r} but expected a whole number of cameras in 2..{MAX_CAMERAS}")
    out.mkdir(parents=True, exist_ok=True)
    rig = make_rig(seed=seed if rig_seed is None else rig_seed, n_cams=int(cameras),
                   layout="paper" if cameras == 7 else "ring")
    subject = make_subject(seed=seed, name=subject_name)
    ms = default_markerset()
    assert ms.source is not None                # the packaged default is a file
    rig.to_toml(out / "calibration.toml")
    with ms.source.open("rb") as f:
        markerset_bytes = f.read()
    with atomic_path(out / "markerset.toml") as tmp:
        tmp.write_bytes(markerset_bytes)

    truth = {"joint_names": np.array(JOINT_NAMES), "protocol_weights": true_protocol_weights(subject, ms),
             "error_kinds": np.array(ERROR_KINDS), "marker_labels": np.array(subject.marker_labels)}
    lines = ["# Synthetic session written by `sportspose synth` (sportspose.qa.synth).",
             f"# seed = {int(seed)}, frames per trial = {n_frames or 'natural'}, reps = {int(reps)}; "
             "truth in ground_truth.npz.",
             f"subject = {toml_string(subject.name)}",
             "fps = 90.0                         # Hz, both systems (hardware-synchronised)",
             'calibration = "calibration.toml"',
             'markerset = "markerset.toml"', ""]
    plan = _trial_plan(activities, int(reps))
    items = progress(plan) if progress else plan
    for i, (name, kind, activity) in enumerate(items):
        trial_seed = int(np.random.SeedSequence([int(seed), i]).generate_state(1)[0])
        t = synth_trial(activity, seed=trial_seed, n_frames=n_frames, fps=90.0, rig=rig, subject=subject,
                        errors=errors, marker_lead=marker_lead)
        folder = out / "trials" / name
        save_keypoints2d(folder / "keypoints2d.npz", t.keypoints2d, rig.names, fps=t.fps)
        write_c3d(folder / "markers.c3d", t.markers, t.marker_labels, fps=t.fps, subject_prefix=subject_prefix)
        truth[f"{name}/keypoints3d"] = t.keypoints3d
        truth[f"{name}/joint_centres"] = t.joint_centres
        truth[f"{name}/error_kind"] = t.error_kind
        truth[f"{name}/markers_clean"] = t.markers_clean.astype(np.float32)
        lines += ["[[trial]]", f"name = {toml_string(name)}", f"kind = {toml_string(kind)}",
                  f"activity = {toml_string(activity)}",
                  f'keypoints2d = "trials/{name}/keypoints2d.npz"',
                  f'markers = "trials/{name}/markers.c3d"',
                  f"marker_frame_offset = {t.marker_frame_offset}   # marker frame i + offset = markerless frame i",
                  f"# synthetic trial seed {trial_seed}", ""]
    save_npz(out / "ground_truth.npz", truth)
    write_text_atomic(out / "session.toml", "\n".join(lines))
    return out
