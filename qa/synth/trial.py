"""One synthetic trial: truth (keypoints, joint centres, markers) and what the systems record.

Frame alignment: the marker stream starts ``marker_lead`` frames before the
markerless one and runs ``marker_tail`` frames past it, so marker frame
``i + marker_frame_offset`` belongs to markerless frame ``i`` (FORMATS.md).
"""
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.activities import ACTIVITIES, CALIBRATION_ACTIVITIES
from sportspose.protocols.errors import InputError
from sportspose.protocols.markerset import MarkerSet, default_markerset
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.synth.activities import SCRIPTS
from sportspose.qa.synth.body import KEYPOINT_OWN_SEGMENTS, SEGMENT_INDEX, Subject, make_subject
from sportspose.qa.synth.detector import DetectorErrors, simulate_detections
from sportspose.qa.synth.forward_kinematics import to_world
from sportspose.qa.synth.motion import smooth_noise, build_motion
from sportspose.qa.synth.rig import make_rig

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup

_F = NDArray[np.float64]  # shapes are in the docstrings

SOFT_TISSUE_CUTOFF_HZ = 3.0   # skin moves over bone slowly compared with the 90 Hz sampling
MARKER_TAIL = 3               # marker frames recorded after the last markerless frame
_MIN_FRAMES = 10


@dataclass(frozen=True, eq=False)
class SynthTrial:
    """A synthetic trial with its truth.

    Attributes
    ----------
    activity : str
    fps : float
    rig : CameraGroup
    subject : Subject
    errors : DetectorErrors
    seed : int
    keypoints3d : ndarray, shape (n_frames, 17, 3)
        True COCO keypoints, mm (what an ideal detector and triangulation
        would give), offset from the anatomical joint centres (paper Fig. 8).
    joint_centres : ndarray, shape (n_frames, 17, 3)
        Anatomical joint centres (facial landmarks for the head points), mm.
    keypoints2d : ndarray, shape (n_frames, n_cams, 17, 3)
        Detections: x, y distorted px (NaN where missed or outside the
        image), confidence in [0, 1] (0 where nothing was reported).
    error_kind : ndarray of int8, shape (n_frames, n_cams, 17)
        ``detector.OK`` ... ``detector.OUTSIDE`` (0 ok, 1 swapped, 2 outlier,
        3 occluded, 4 missed, 5 outside the image).
    markers : ndarray, shape (n_marker_frames, n_markers, 3)
        Recorded markers, mm: soft-tissue displacement and NaN gaps.
        ``n_marker_frames = n_frames + marker_frame_offset + MARKER_TAIL``.
    markers_clean : ndarray, shape (n_marker_frames, n_markers, 3)
        Markers rigidly on their segments, no noise, no gaps.
    marker_labels : tuple of str
    marker_frame_offset : int
        Marker frame ``i + offset`` belongs to markerless frame ``i``.
    segment_rotations : ndarray, shape (n_marker_frames, n_segments, 3, 3)
    segment_origins : ndarray, shape (n_marker_frames, n_segments, 3)
        Segment poses on the marker clock (for tests and plots).
    """

    activity: str
    fps: float
    rig: "CameraGroup"
    subject: Subject
    errors: DetectorErrors
    seed: int
    keypoints3d: _F
    joint_centres: _F
    keypoints2d: _F
    error_kind: NDArray[np.int8]
    markers: _F
    markers_clean: _F
    marker_labels: tuple[str, ...]
    marker_frame_offset: int
    segment_rotations: _F
    segment_origins: _F

    @property
    def n_frames(self) -> int:
        """Markerless frames."""
        return self.keypoints3d.shape[0]

    @property
    def cameras(self) -> tuple[str, ...]:
        """The rig's camera names, in order."""
        return self.rig.names


def natural_frames(activity: str, *, fps: float = 90.0) -> int:
    """Frames of an activity's whole script at ``fps``."""
    _check_activity(activity)
    return int(round(SCRIPTS[activity].duration * fps))


def _check_activity(activity: str) -> None:
    if activity not in SCRIPTS:
        raise InputError(f"unknown activity {activity!r}; the synthetic lab scripts "
                         f"{', '.join(ACTIVITIES + CALIBRATION_ACTIVITIES)}")


def _gaps(rng: np.random.Generator, n_frames: int, n_markers: int, *, mean_count: float = 3.0,
          length: tuple[int, int] = (3, 15)) -> NDArray[np.bool_]:
    """A few short gaps: boolean mask (n_frames, n_markers), True where hidden."""
    mask = np.zeros((n_frames, n_markers), dtype=bool)
    count = rng.poisson(mean_count)
    marker = rng.integers(0, n_markers, count)
    size = rng.integers(length[0], length[1] + 1, count)
    start = rng.integers(0, max(n_frames - length[1], 1), count)
    frame = np.arange(n_frames)[:, None]
    hit = (frame >= start) & (frame < start + size)          # (n_frames, count)
    np.logical_or.at(mask.T, marker, hit.T)
    return mask


def synth_trial(activity: str, *, seed: int = 0, n_frames: int | None = None, fps: float = 90.0,
                rig: "CameraGroup | None" = None, subject: Subject | None = None,
                errors: DetectorErrors = DetectorErrors(), marker_lead: int = 5, soft_tissue: bool = True,
                gaps: bool = True) -> SynthTrial:
    """Simulate one trial of the synthetic lab.

    Parameters
    ----------
    activity : str
        One of ``ACTIVITIES`` or ``CALIBRATION_ACTIVITIES``.
    seed : int
        Seeds the motion variation, placement, markers and detector errors.
    n_frames : int, optional
        Markerless frames; default the whole script (about 2-3 s for the
        sports, 10 s for range of motion). A shorter window is centred on the
        activity's key moment (the hit, the kick, the jump); a longer one
        holds still before and after.
    fps : float
        Hz, both systems.
    rig : CameraGroup, optional
        Default ``make_rig(seed=seed)``.
    subject : Subject, optional
        Default ``make_subject(seed=seed)``.
    errors : DetectorErrors
    marker_lead : int
        Marker frames recorded before the first markerless frame (>= 0).
    soft_tissue, gaps : bool
        Whether ``markers`` carry soft-tissue displacement and gaps.

    Returns
    -------
    SynthTrial
    """
    _check_activity(activity)
    if not fps > 0:
        raise InputError(f"fps is {fps} but expected a positive rate in Hz")
    if int(marker_lead) < 0:
        raise InputError(f"marker_lead is {marker_lead} but expected >= 0 frames")
    script = SCRIPTS[activity]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E1A1]))
    rig = make_rig(seed=seed) if rig is None else rig
    subject = make_subject(seed=seed) if subject is None else subject
    time_scale = rng.uniform(0.95, 1.05)
    duration = script.duration * time_scale
    n = int(round(duration * fps)) if n_frames is None else int(n_frames)
    if n < _MIN_FRAMES:
        raise InputError(f"n_frames is {n} but the synthetic lab needs at least {_MIN_FRAMES}")
    lead, tail = int(marker_lead), MARKER_TAIL
    window = n / fps
    if window < duration:
        t0 = float(np.clip(script.event * time_scale - 0.5 * window, 0.0, duration - window))
    else:
        t0 = 0.5 * (duration - window)
    times = t0 + (np.arange(n + lead + tail) - lead) / fps
    motion = build_motion(subject, activity, times, fps=fps, rng=rng, time_scale=time_scale)
    R, O = motion.rotations, motion.origins

    kp_all = to_world(R, O, subject.keypoint_segments, subject.keypoints_local)
    jc_all = to_world(R, O, subject.keypoint_segments, subject.joint_centres_local)
    clean = to_world(R, O, subject.marker_segments, subject.marker_local)
    markers = clean.copy()
    if soft_tissue:
        markers += (subject.soft_tissue_mm[:, None] / np.sqrt(3.0)
                    * smooth_noise(rng, clean.shape, fps=fps, cutoff_hz=SOFT_TISSUE_CUTOFF_HZ))
    if gaps:
        markers[_gaps(rng, *markers.shape[:2])] = np.nan

    sl = slice(lead, lead + n)
    Rm, Om = R[sl], O[sl]
    caps = (np.einsum("fsij,skj->fski", Rm, subject.capsules) + Om[:, :, None, :])
    normals = np.einsum("fij,kj->fki", Rm[:, SEGMENT_INDEX["head"]], subject.face_normals_local)
    normals[:, np.linalg.norm(subject.face_normals_local, axis=1) == 0] = 0.0
    lateral = Rm[:, SEGMENT_INDEX["pelvis"], :, 1]
    kp2d, codes = simulate_detections(rig, kp_all[sl], capsules=caps, radii=subject.capsule_radii,
                                      face_normals=normals, own_segments=KEYPOINT_OWN_SEGMENTS, lateral_axes=lateral, errors=errors, rng=rng)
    for a in (kp_all, jc_all, kp2d, codes, markers, clean, R, O):
        a.setflags(write=False)
    return SynthTrial(activity=activity, fps=float(fps), rig=rig, subject=subject, errors=errors, seed=int(seed),
                      keypoints3d=kp_all[sl], joint_centres=jc_all[sl], keypoints2d=kp2d, error_kind=codes,
                      markers=markers, markers_clean=clean, marker_labels=subject.marker_labels,
                      marker_frame_offset=lead, segment_rotations=R, segment_origins=O)


def _basis(m1: _F, m2: _F, m3: _F) -> _F:
    """Paper Eq. 2 and 4: A with columns v1/|v1|, v2/|v2|, v3/|v3| (..., 3, 3)."""
    v1, v2 = m2 - m1, m3 - m1
    v3 = np.cross(v1, v2)
    cols = [v / np.linalg.norm(v, axis=-1, keepdims=True) for v in (v1, v2, v3)]
    return np.stack(cols, axis=-1)


def true_protocol_weights(subject: Subject, markerset: MarkerSet | None = None) -> _F:
    """The exact joint-protocol weights w of paper Eq. 3-4 for a subject.

    ``A w + M1 = J`` with A's columns v1/|v1|, v2/|v2|, v3/|v3| (v1 = M2 - M1,
    v2 = M3 - M1, v3 = v1 x v2). Because the three markers of every triplet
    and the keypoint ride one rigid segment, w is constant over time; it is
    computed here in that segment's frame from the noise-free markers.

    Parameters
    ----------
    subject : Subject
    markerset : MarkerSet, optional
        Its fixed triplets (default: the lab-default set, which has one per joint).

    Returns
    -------
    ndarray, shape (17, 3)
        NaN rows for joints without a fixed triplet.
    """
    ms = markerset or default_markerset()
    index = {lab: i for i, lab in enumerate(subject.marker_labels)}
    w = np.full((len(JOINT_NAMES), 3), np.nan)
    for j, joint in enumerate(JOINT_NAMES):
        triplet = ms.triplets.get(joint)
        if triplet is None:
            continue
        missing = [m for m in triplet if m not in index]
        if missing:
            raise InputError(f"triplet of {joint} uses {', '.join(missing)}, not placed on the synthetic subject")
        idx = [index[m] for m in triplet]
        seg = subject.keypoint_segments[j]
        off = [s for s in subject.marker_segments[idx] if s != seg]
        if off:
            raise InputError(f"triplet of {joint} ({', '.join(triplet)}) has markers off the joint's segment; "
                             "its weights would not be constant")
        m1, m2, m3 = subject.marker_local[idx]
        A = _basis(m1, m2, m3)
        w[j] = np.linalg.solve(A, subject.keypoints_local[j] - m1)
    return w


def protocol_joints(markers: _F, marker_labels: Sequence[str], weights: _F,
                    markerset: MarkerSet | None = None) -> _F:
    """Joints from markers by paper Eq. 3 (A w + M1), shape (n_frames, 17, 3).

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
    marker_labels : sequence of str
    weights : ndarray, shape (17, 3)
    """
    ms = markerset or default_markerset()
    index = {lab: i for i, lab in enumerate(marker_labels)}
    out = np.full((markers.shape[0], len(JOINT_NAMES), 3), np.nan)
    for j, joint in enumerate(JOINT_NAMES):
        triplet = ms.triplets.get(joint)
        if triplet is None:
            continue
        m1, m2, m3 = (markers[:, index[m]] for m in triplet)
        out[:, j] = np.einsum("fij,j->fi", _basis(m1, m2, m3), weights[j]) + m1
    return out
