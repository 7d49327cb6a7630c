"""``sportspose calibration refine``: a session's calibration refined on its trials, judged on the others.

The refine itself is :func:`sportspose.pipeline.calibration.refine_extrinsics.refine_extrinsics`;
here the session's trials are read, a camera that would move more than the
limit stops the refine, each camera is held out before and after
(:func:`~sportspose.qa.validation.camera_check.heldout_residuals`, the
protocol of ``check-cameras``) on the trials not used for the refine (all
trials where every one was used), and FILE and ``<FILE stem>_refine.csv``
are written (FORMATS.md).
"""
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from sportspose.pipeline.calibration.refine_extrinsics import PRIOR_DEG, PRIOR_MM
from sportspose.protocols.errors import InputError
from sportspose.protocols.csvfile import write_csv

if TYPE_CHECKING:
    from sportspose.pipeline.calibration.refine_extrinsics import Intrinsics, Refinement
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.protocols.session import Session

REFINE_COLUMNS = ("camera", "rotation_change_deg", "centre_change_mm", "heldout_before_px", "heldout_after_px")
MAX_MOVE_MM = 300.0
MAX_MOVE_DEG = 5.0


@dataclass(frozen=True, eq=False)
class RefineOutcome:
    """What ``calibration refine`` did: the refinement, the per-camera table, the trials it was judged on."""

    refinement: "Refinement"
    table: pd.DataFrame
    judged_on: tuple[str, ...]
    in_sample: bool
    notes: tuple[str, ...] = field(default_factory=tuple)


def refine_csv_path(out_file: str | Path) -> Path:
    """``<FILE stem>_refine.csv`` beside FILE."""
    out = Path(out_file)
    return out.with_name(f"{out.stem}_refine.csv")


def _session_trials(session: "Session", group: "CameraGroup",
                    notes: list[str]) -> list[tuple[str, Any, tuple[str, ...]]]:
    """Every trial with keypoints2d, its cameras' time offsets applied (the trial's ``camera_frame_offsets``,
    else the calibration's ``[metadata] frame_offsets``), as every reader of 2D does."""
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.pipeline.reconstruction.time_offsets import apply_offsets, session_offsets

    out = []
    for t in session.trials:
        if t.keypoints2d is None:
            continue
        kp = load_keypoints2d(t.keypoints2d)
        group.subset(kp.cameras, source=t.keypoints2d)                    # names any camera the calibration lacks
        offsets, origin = session_offsets(t, group, kp.cameras)
        keypoints, record = apply_offsets(kp.keypoints, kp.cameras, offsets, origin, source=f"trial {t.name}")
        if record.describe():
            notes.append(f"{t.name}: {record.describe()}")
        out.append((t.name, keypoints, kp.cameras))
    return out


def heldout_means(group: "CameraGroup", trials: Sequence[tuple[str, Any, Sequence[str]]], *, fps: float,
                  notes: list[str] | None = None) -> dict[str, float]:
    """Each camera's mean held-out error over the trials, px (NaN where it was never scored).

    Parameters
    ----------
    group : CameraGroup
    trials : sequence of (str, ndarray, sequence of str)
        Name, keypoints (n_frames, n_cams, 17, 3), camera names.
    fps : float
    notes : list of str, optional
        Receives a line per trial that could not be judged (fewer than three cameras).

    Returns
    -------
    dict
        Camera name -> mean residual length, px.
    """
    from sportspose.qa.validation.camera_check import MIN_CAMERAS, heldout_residuals

    lengths: dict[str, list[np.ndarray]] = {n: [] for n in group.names}
    for name, kp, names in trials:
        if len(names) < MIN_CAMERAS:
            if notes is not None:
                notes.append(f"trial {name} has {len(names)} cameras: too few to hold one out, not judged")
            continue
        res = heldout_residuals(kp, group.subset(names), fps=fps, source=name)
        for c, cam in enumerate(names):
            e = np.linalg.norm(res[c], axis=-1)
            lengths[cam].append(e[np.isfinite(e)])
    out = {}
    for cam, parts in lengths.items():
        v = np.concatenate(parts) if parts else np.zeros(0)
        out[cam] = float(v.mean()) if v.size else np.nan
    return out


def _mean_of_finite(values: Any) -> float:
    v = np.array(list(values), dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else np.nan


def refine_session(session: "Session", out_file: str | Path, *, trials: Sequence[str] | None = None,
                   intrinsics: "Intrinsics" = "held", max_move_mm: float = MAX_MOVE_MM,
                   max_move_deg: float = MAX_MOVE_DEG, force: bool = False,
                   prior: tuple[float, float] | None = (PRIOR_DEG, PRIOR_MM)) -> RefineOutcome:
    """Refine the session's calibration on its trials and write FILE and its ``_refine.csv``.

    Parameters
    ----------
    session : Session
    out_file : path
        calibration.toml to write (checked by the caller against the inputs).
    trials : sequence of str, optional
        Trials to refine on (default: every trial with keypoints2d).
    intrinsics : {"held", "free"}
    max_move_mm, max_move_deg : float
        A camera whose centre would move farther, or which would turn more,
        stops the refine (InputError naming it) unless ``force``.
    force : bool
    prior : (float, float) or None
        SD of each camera's turn (deg) and centre move (mm) from the calibration; None: no prior.

    Returns
    -------
    RefineOutcome
    """
    from sportspose.pipeline.calibration.refine_extrinsics import refine_extrinsics
    from sportspose.pipeline.camera.group import CameraGroup

    calibration = session.require_calibration("calibration refine")
    group = CameraGroup.from_toml(calibration)
    notes: list[str] = []
    every = _session_trials(session, group, notes)
    if not every:
        raise InputError(f"{session.source}: no trial gives keypoints2d: nothing to refine the calibration on")
    if trials:
        known = {name for name, _, _ in every}
        for name in trials:
            session.trial(name)                                          # names an unknown trial
            if name not in known:
                raise InputError(f"{session.source}: trial {name} gives no keypoints2d to refine on")
    chosen = [t for t in every if not trials or t[0] in trials]
    others = [t for t in every if trials and t[0] not in trials]
    ref = refine_extrinsics(group, chosen, fps=session.fps, intrinsics=intrinsics, prior=prior)
    moved = [f"{n} ({d:.2f} deg, {m:.0f} mm)" for n, d, m in
             zip(group.names, ref.rotation_change_deg, ref.centre_change_mm) if d > max_move_deg or m > max_move_mm]
    if moved and not force:
        raise InputError(f"camera{'s' if len(moved) > 1 else ''} {', '.join(moved)} would move more than --max-move ({max_move_mm / 1000:g} m or "
                         f"{max_move_deg:g} deg): the refine stops (--force writes it anyway); nothing written")
    judge = others or chosen
    before = heldout_means(group, judge, fps=session.fps, notes=notes)
    after = heldout_means(ref.cameras, judge, fps=session.fps)
    b, a = _mean_of_finite(before.values()), _mean_of_finite(after.values())
    if others and np.isfinite(a) and np.isfinite(b) and a >= b:
        notes.append(f"the refined calibration fits {', '.join(t[0] for t in others)} no better than the original "
                     f"(held-out {b:.1f} -> {a:.1f} px, mean over the cameras): keep the original")
    table = pd.DataFrame({"camera": list(group.names), "rotation_change_deg": ref.rotation_change_deg,
                          "centre_change_mm": ref.centre_change_mm,
                          "heldout_before_px": [before[n] for n in group.names],
                          "heldout_after_px": [after[n] for n in group.names]}, columns=list(REFINE_COLUMNS))
    refined = ref.cameras.replace_cameras(ref.cameras.cameras)
    meta = {k: v for k, v in ref.original.metadata.items() if k != "error"}   # a board's error no longer applies
    sim = ref.alignment
    meta["refined"] = {
        "trials": list(ref.trials), "intrinsics": intrinsics, "cameras_refined": list(ref.refined),
        "cameras_fixed": list(ref.fixed), "median_before_px": round(ref.median_before_px, 4),
        "median_after_px": round(ref.median_after_px, 4),
        "noise_px": {k: round(v, 4) for k, v in ref.noise_px.items()},
        "prior_deg_mm": list(prior) if prior is not None else [],
        "alignment_scale": round(sim.scale, 8), "alignment_rotation_deg": round(sim.angle_deg, 6),
        "alignment_translation_mm": [round(float(v), 4) for v in sim.translation]}
    refined = CameraGroup(refined.cameras, meta)
    out = Path(out_file)
    refined.to_toml(out)
    write_csv(refine_csv_path(out), list(REFINE_COLUMNS), table.itertuples(index=False, name=None))
    return RefineOutcome(ref, table, tuple(name for name, _, _ in judge), not others, tuple(notes))
