"""What a QA run could not score, said by name (paper Sec. 5 gives a number only where there is data).

NaN is "missing" everywhere, so a trial without markers, a triplet that is
collinear in every frame or an offset that misses the recording all end as
NaN, and NaN-aware means quietly average over what is left: ``Total`` over
four activities while ``n_trials`` says five. These functions look for each
such hole and describe it; the workbench prints them as warnings, the report
lists them, and the verdict is INCOMPLETE (or FAIL), never PASS, while any
remains.

Every function is pure: arrays in, sentences out.
"""
from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.markerset import Triplet
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.metrics import present
from sportspose.qa.validation.protocol_fit import ProtocolFit

if TYPE_CHECKING:
    import pandas as pd

_F = NDArray[np.float64]  # shapes are in the docstrings

# A finding that starts with this is printed as "warning: partly scored: ..."; the others
# (nothing of a trial, joint or activity scored) as "warning: not scored: ...".
PARTLY = "partly scored: "


def warning_line(finding: str) -> str:
    """The line a finding is printed as: ``warning: partly scored: ...`` or ``warning: not scored: ...``."""
    return f"warning: {finding}" if finding.startswith(PARTLY) else f"warning: not scored: {finding}"


def _ranges(frames: NDArray[np.int64]) -> str:
    """Sorted frame indices as ``a..b, c, d..e``."""
    if frames.size == 0:
        return ""
    breaks = np.flatnonzero(np.diff(frames) != 1)
    starts = np.concatenate([frames[:1], frames[breaks + 1]])
    ends = np.concatenate([frames[breaks], frames[-1:]])
    return ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in zip(starts.tolist(), ends.tolist()))


def _overlap_reason(n_frames: int, n_marker_frames: int, offset: int) -> str | None:
    """Why no marker frame lands on a markerless frame, or None if some do."""
    first, last = offset, offset + n_frames - 1
    if n_marker_frames == 0:
        return "the C3D holds no frames"
    if last < 0 or first > n_marker_frames - 1:
        return (f"marker_frame_offset {offset} puts markerless frames 0..{n_frames - 1} on marker frames "
                f"{first}..{last}, but the C3D has frames 0..{n_marker_frames - 1}")
    return None


def unmarked_gaps(name: str, activity: str, n_frames: int | None, source: object) -> list[str]:
    """The warning for an evaluation trial that gives no ``markers``: none of its frames has a reference.

    Parameters
    ----------
    n_frames : int or None
        Its markerless frames, where known without reconstructing it.
    source : path
        The session file that lists the trial.
    """
    frames = f"frames 0..{n_frames - 1}" if n_frames else "all its frames"
    return [f"evaluation trial {name} ({activity}): not scored at all, {source} gives it no 'markers' "
            f"({frames} have no reference); its activity row and Total leave it out"]


def overlap_gaps(name: str, kind: str, n_frames: int, *, n_marker_frames: int, offset: int,
                 source: object, synced: _F | None = None) -> list[str]:
    """The warning for a trial whose markers cover only some of its markerless frames.

    Markerless frame ``i`` is marker frame ``i + offset``; frames whose marker
    frame lies outside the C3D, or where every marker is a gap (a recording
    that stopped tracking, written out as invalid samples), have no reference.
    A trial with no covered frame at all is reported by
    :func:`calibration_gaps` / :func:`evaluation_gaps`.

    Parameters
    ----------
    n_frames : int
        Markerless frames of the trial.
    n_marker_frames, offset : int
        Frames of the C3D and ``marker_frame_offset`` (after resampling).
    source : path
        The C3D file.
    synced : ndarray, shape (n_frames, n_markers, 3), optional
        The markers on the markerless frames (NaN gaps): frames without any
        marker count as uncovered too.

    Returns
    -------
    list of str
        Empty, or one finding that starts with :data:`PARTLY`.
    """
    frames = np.arange(n_frames)
    off_file = (frames + offset < 0) | (frames + offset >= n_marker_frames)
    empty = ~off_file & (~present(synced).any(axis=1) if synced is not None and synced.shape[1] else False)
    uncovered = frames[off_file | empty]
    if uncovered.size == 0 or uncovered.size == n_frames:
        return []
    what = "scored" if kind == "evaluation" else "used by the joint-protocol fit"
    why = []
    if off_file.any():
        why.append(f"{int(off_file.sum())} beyond the C3D")
    if np.any(empty):
        why.append(f"{int(np.sum(empty))} where every marker is a gap")
    return [f"{PARTLY}{kind} trial {name}: {source} ({n_marker_frames} frames, marker_frame_offset {offset}) "
            f"covers {n_frames - uncovered.size} of its {n_frames} markerless frames; frames {_ranges(uncovered)} "
            f"({uncovered.size}: {', '.join(why)}) have no markers and are not {what}"]


def calibration_gaps(name: str, synced: _F, prediction: _F, *, n_marker_frames: int,
                     offset: int) -> list[str]:
    """Warnings for a calibration trial that gives the protocol fit nothing.

    Parameters
    ----------
    synced : ndarray, shape (n_frames, n_markers, 3)
        Markers on the markerless frames (NaN gaps).
    prediction : ndarray, shape (n_frames, 17, 3)
    n_marker_frames, offset : int
        Frames of the C3D and the trial's ``marker_frame_offset`` (after resampling).

    Returns
    -------
    list of str
    """
    n = prediction.shape[0]
    reason = _overlap_reason(n, n_marker_frames, offset)
    if reason is None and not present(synced).any():
        reason = "no marker is present in any of its frames"
    if reason is None and not present(prediction).any():
        reason = "it has no markerless joint in any frame"
    if reason is None and not (present(synced).any(axis=1) & present(prediction).any(axis=1)).any():
        reason = "markers and markerless joints are never present in the same frame"
    if reason is None:
        return []
    return [f"calibration trial {name}: contributes nothing to the joint-protocol fit: {reason}"]


def evaluation_gaps(name: str, activity: str, reference: _F, prediction: _F, synced: _F,
                    labels: Sequence[str], fit: ProtocolFit, *, n_marker_frames: int, offset: int) -> list[str]:
    """Warnings for an evaluation trial, or joints of it, scored on no frame.

    Parameters
    ----------
    reference, prediction : ndarray, shape (n_frames, 17, 3)
        Marker-derived and markerless joints.
    synced : ndarray, shape (n_frames, n_markers, 3)
    labels : sequence of str
        Marker labels of ``synced``.
    fit : ProtocolFit
        Joints whose fit failed are reported once for the session, not here.

    Returns
    -------
    list of str
    """
    n = prediction.shape[0]
    ref_ok, pred_ok = present(reference), present(prediction)
    scored = (ref_ok & pred_ok).sum(axis=0)                              # (17,)
    fitted = [j for j, jf in enumerate(fit.joints) if jf.ok]
    where = f"evaluation trial {name} ({activity})"
    if not scored.any():
        reason = _overlap_reason(n, n_marker_frames, offset)
        if reason is None and not present(synced).any():
            reason = f"no marker is present in any of its {n} frames"
        if reason is None and not pred_ok.any():
            reason = f"it has no markerless joint in any of its {n} frames"
        if reason is None:
            reason = "no frame has a joint both in the markers' reference and in the markerless result"
        return [f"{where}: not scored at all, {reason}; its activity row and Total leave it out"]
    index = {lab: i for i, lab in enumerate(labels)}
    holes = []
    for j in fitted:
        if scored[j]:
            continue
        tri = cast(Triplet, fit.joints[j].triplet)  # a fitted joint has its three markers
        markers_seen = present(synced[:, [index[m] for m in tri]]).all(axis=1) if all(m in index for m in tri) \
            else np.zeros(n, bool)
        if not ref_ok[:, j].any():
            why = (f"its triplet {', '.join(tri)} is collinear or coincident in every frame where all three "
                   "are present" if markers_seen.any() else
                   f"its triplet {', '.join(tri)} is never present all together")
        elif not pred_ok[:, j].any():
            why = "the markerless result never has it"
        else:
            why = "reference and markerless joint are never present in the same frame"
        holes.append(f"{JOINT_NAMES[j]} ({why})")
    if not holes:
        return []
    return [f"{where}: scored on 0 of {n} frames: " + "; ".join(holes)]


def fit_gaps(fit: ProtocolFit) -> list[str]:
    """One warning per joint whose joint-protocol fit failed: it is scored in no trial."""
    return [f"joint {jf.joint}: not scored in any trial, the joint-protocol fit failed ({jf.reason})"
            for jf in fit.joints if not jf.ok]


def total_gaps(per_activity: "pd.DataFrame", total_label: str = "Total") -> list[str]:
    """A warning when ``Total`` averages fewer activity rows than the table has."""
    rows = per_activity[per_activity["activity"] != total_label]
    empty = rows[~np.isfinite(rows["mean_error_mm"].to_numpy(dtype=float))]
    if empty.empty:
        return []
    return [f"Total averages {len(rows) - len(empty)} of {len(rows)} activities: "
            f"{', '.join(map(str, empty['activity']))} scored on no frame"]
