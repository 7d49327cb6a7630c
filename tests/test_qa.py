"""End-to-end QA on sessions with known truth.

``make_scene_session`` writes a small lab session of rigid segments: every
joint and the markers of its default triplet ride on one segment, so the
joint-protocol mapping (paper Eq. 3) is exact and known. Markerless results
are the true joints plus known noise, given as poses3d so no reconstruction
is involved.
"""
import csv
import shutil
import textwrap

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportspose.pipeline.arrays_io import save_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.markerset import default_markerset
from sportspose.protocols.skeleton import JOINT_NAMES, mid_hip
from sportspose.qa.cli import main
from sportspose.qa.metrics import procrustes_align
from sportspose.qa.protocol_fit import local_frames
from sportspose.qa.synth import make_rig
from sportspose.qa.workbench import run_qa

FPS = 90.0

# Segment of every joint, and the markers on each segment (default marker set).
SEGMENTS = {
    "head": (["HATF", "HATL", "HATR"], ["nose", "left_eye", "right_eye", "left_ear", "right_ear"]),
    "trunk": (["C7", "CLAV", "STRN", "LSHO", "RSHO"], ["left_shoulder", "right_shoulder"]),
    "pelvis": (["LASI", "RASI", "LPSI", "RPSI"], ["left_hip", "right_hip"]),
    "l_upper": (["LUPA", "LELB", "LELM"], ["left_elbow"]),
    "r_upper": (["RUPA", "RELB", "RELM"], ["right_elbow"]),
    "l_fore": (["LFRA", "LWRA", "LWRB"], ["left_wrist"]),
    "r_fore": (["RFRA", "RWRA", "RWRB"], ["right_wrist"]),
    "l_thigh": (["LTHI", "LKNE", "LKNM"], ["left_knee"]),
    "r_thigh": (["RTHI", "RKNE", "RKNM"], ["right_knee"]),
    "l_shank": (["LTIB", "LANK", "LMED"], ["left_ankle"]),
    "r_shank": (["RTIB", "RANK", "RMED"], ["right_ankle"]),
    "l_foot": (["LHEE", "LTOE"], []),
    "r_foot": (["RHEE", "RTOE"], []),
}
LABELS = tuple(m for markers, _ in SEGMENTS.values() for m in markers)


def write_c3d(path, positions, labels, *, rate=FPS, units="mm"):
    """Write markers (n_frames, n_markers, 3) in ``units`` (NaN gaps) with ezc3d."""
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    data = np.ones((4, len(labels), positions.shape[0]))
    data[:3] = np.moveaxis(positions, 0, -1).transpose(1, 0, 2)
    c3d["data"]["points"] = data
    c3d.write(str(path))


def scene(seed, n_frames, motion_seed):
    """Markers (n_frames, M, 3) and joints (n_frames, 17, 3), mm, of rigid moving segments.

    The body (segment geometry) comes from ``seed``, the motion from ``motion_seed``.
    """
    body = np.random.default_rng(seed)
    motion = np.random.default_rng(10_000 + motion_seed)
    t = np.arange(n_frames) / FPS
    markers = np.zeros((n_frames, len(LABELS), 3))
    joints = np.zeros((n_frames, 17, 3))
    for mlabels, jnames in SEGMENTS.values():
        centre = np.array([0.0, 0.0, 1000.0]) + body.normal(0, 300, 3)
        local_m = body.normal(0, 60, (len(mlabels), 3))
        local_j = body.normal(0, 40, (len(jnames), 3))
        base = Rotation.from_rotvec(body.normal(0, 1, 3))
        axis = motion.normal(size=3)
        axis /= np.linalg.norm(axis)
        freq, phase = motion.uniform(0.3, 1.2), motion.uniform(0, 2 * np.pi)
        angle = 1.2 * np.sin(2 * np.pi * freq * t + phase)
        R = (Rotation.from_rotvec(angle[:, None] * axis) * base).as_matrix()
        shift = centre + 200 * np.sin(2 * np.pi * 0.4 * t[:, None] + motion.uniform(0, 6, 3))
        cols = [LABELS.index(m) for m in mlabels]
        markers[:, cols] = np.einsum("fij,mj->fmi", R, local_m) + shift[:, None]
        if jnames:
            idx = [JOINT_NAMES.index(j) for j in jnames]
            joints[:, idx] = np.einsum("fij,mj->fmi", R, local_j) + shift[:, None]
    return markers, joints


def true_weights(markers, joints):
    """Generator mapping w (17, 3) for the default triplets, from frame 0 (exact for rigid segments)."""
    ms = default_markerset()
    w = np.zeros((17, 3))
    for j, name in enumerate(JOINT_NAMES):
        m = [markers[0, LABELS.index(x)] for x in ms.triplets[name]]
        A = local_frames(*m)
        w[j] = np.linalg.solve(A, joints[0, j] - m[0])
    return w


def make_scene_session(root, *, activities=("jump", "tennis"), reps=1, n_frames=160, offset=3,
                       noise=(1.0, 8.0), bias_mm=(0.0, 0.0, 0.0), marker_rate=FPS, gap_fraction=0.05,
                       markerset=True, seed=0):
    """Write a session folder with known truth; returns (root, truth dict)."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed + 1000)
    make_rig(seed=0).to_toml(root / "calibration.toml")
    truth, lines = {}, [f'subject = "T1"\nfps = {FPS}\ncalibration = "calibration.toml"']
    if markerset:
        shutil.copy(default_markerset().source, root / "markerset.toml")
        lines.append('markerset = "markerset.toml"')
    trials = [("static_01", "calibration", "static"), ("rom_01", "calibration", "range_of_motion")]
    trials += [(f"{a}_{r + 1:02d}", "evaluation", a) for a in activities for r in range(reps)]
    for i, (name, kind, activity) in enumerate(trials):
        d = root / "trials" / name
        d.mkdir(parents=True)
        n_marker_frames = n_frames + offset + 5
        markers, joints = scene(seed, n_marker_frames, i)  # one body, a new motion per trial
        sl = slice(offset, offset + n_frames)
        sigma = noise[0] if kind == "calibration" else noise[1]
        pred = joints[sl] + rng.normal(0, sigma, (n_frames, 17, 3)) + np.asarray(bias_mm)
        if kind == "evaluation":
            pred[rng.random((n_frames, 17)) < 0.02] = np.nan  # markerless misses
        gapped = markers.copy()
        gapped[rng.random(markers.shape[:2]) < gap_fraction] = np.nan
        if marker_rate != FPS:
            from sportspose.qa.sync import resample
            gapped = resample(gapped, FPS, marker_rate)
        write_c3d(d / "markers.c3d", gapped, LABELS, rate=marker_rate)
        save_poses3d(d / "poses3d.npz", pred, fps=FPS)
        truth[name] = {"joints": joints[sl], "pred": pred, "markers": gapped, "activity": activity, "kind": kind}
        lines.append(textwrap.dedent(f"""\
            [[trial]]
            name = "{name}"
            kind = "{kind}"
            activity = "{activity}"
            poses3d = "trials/{name}/poses3d.npz"
            markers = "trials/{name}/markers.c3d"
            marker_frame_offset = {offset}"""))
    (root / "session.toml").write_text("\n\n".join(lines) + "\n")
    truth["weights"] = true_weights(*scene(seed, 2, 0))
    return root, truth


