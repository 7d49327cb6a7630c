"""The real 4-camera footage in tests/data/pose2sim_demo/ (Pose2Sim's demo, BSD-3): loaders for tests and benchmarks.

Three real trials, each (keypoints (frames, 4, 17, 3), Pose2Sim's TRC joints (frames, 17, 3) mm):
``static`` (12 frames), ``P1`` and ``P2`` (100 frames, the two people of the
associated JSON, person 0 = P1). 60 Hz, OpenPose BODY_25B (its first 17
keypoints are COCO-17), confidence 0 where not seen.
"""
from pathlib import Path

import numpy as np

from sportspose.pipeline.camera.qualisys import from_qca
from sportspose.pipeline.detection.import_2d import load_openpose
from sportspose.pipeline.reconstruction.refine import refine_points
from sportspose.protocols.skeleton import JOINT_NAMES

ROOT = Path(__file__).resolve().parent / "data" / "pose2sim_demo"
QCA = ROOT / "calibration" / "Calib.qca.txt"
POSE2SIM_TOML = ROOT / "calibration" / "Calib_qualisys.toml"
FPS = 60.0
TRIALS = {
    "static": ("S00_P00_T00_StaticTrial", 0, "S00_P00_T00_StaticTrial_0-12.trc"),
    "P1": ("S00_P01_T02_Participants1-2", 0, "S00_P01_T02_Participants1-2_P1_0-100.trc"),
    "P2": ("S00_P01_T02_Participants1-2", 1, "S00_P01_T02_Participants1-2_P2_0-100.trc"),
}
# COCO-17 joint name -> Pose2Sim TRC marker (TRC has no eyes or ears).
_TRC_NAMES = {"nose": "Nose", "left_shoulder": "LShoulder", "right_shoulder": "RShoulder", "left_elbow": "LElbow",
              "right_elbow": "RElbow", "left_wrist": "LWrist", "right_wrist": "RWrist", "left_hip": "LHip",
              "right_hip": "RHip", "left_knee": "LKnee", "right_knee": "RKnee", "left_ankle": "LAnkle",
              "right_ankle": "RAnkle"}


def calibration(**options):
    """The QTM calibration read by :func:`from_qca`, cameras cam_01..cam_04."""
    return from_qca(QCA, **options)


def keypoints(trial):
    """(frames, 4, 17, 3) keypoints of a trial, camera order cam_01..cam_04."""
    folder, person, _ = TRIALS[trial]
    folders = {f"cam_{c:02d}": ROOT / folder / "pose-associated" / f"cam{c:02d}_json" for c in range(1, 5)}
    kp, cams = load_openpose(folders, layout="BODY_25B", person=person)
    assert cams == ("cam_01", "cam_02", "cam_03", "cam_04")
    return kp


def read_trc(path):
    """Pose2Sim's TRC: marker names and positions (frames, markers, 3) in its own axes and unit (m)."""
    lines = Path(path).read_text().splitlines()
    names = [n.strip() for n in lines[3].split("\t")[2::3]]
    rows = [line.split("\t")[2:] for line in lines[5:] if line.strip()]
    data = np.array([[float(v) if v.strip() else np.nan for v in row[:3 * len(names)]] for row in rows])
    return names, data.reshape(len(rows), len(names), 3)


def trc_joints(trial):
    """Pose2Sim's triangulation of a trial as COCO-17 world joints (frames, 17, 3), mm; NaN for eyes and ears.

    Pose2Sim's TRC is Y up: world (Z up) x = TRC Z, y = TRC X, z = TRC Y.
    """
    folder, _, trc = TRIALS[trial]
    names, xyz = read_trc(ROOT / folder / "pose-3d" / trc)
    world = xyz[..., [2, 0, 1]] * 1000.0
    out = np.full((world.shape[0], len(JOINT_NAMES), 3), np.nan)
    for j, joint in enumerate(JOINT_NAMES):
        if joint in _TRC_NAMES:
            out[:, j] = world[:, names.index(_TRC_NAMES[joint])]
    return out


def refined_rms(cams, kp):
    """RMS over joint-views of the residuals of points triangulated and refined over every camera, px."""
    seen = kp[..., 2] > 0
    pixels = np.where(seen[..., None], kp[..., :2], np.nan)
    pix = np.swapaxes(pixels, 1, 2).reshape(-1, len(cams), 2)                  # per point, cameras last
    start = cams.triangulate(pix)
    w = np.swapaxes(seen, 1, 2).reshape(-1, len(cams)).astype(float)
    pts = refine_points(cams, start, pix, w, iterations=10)
    residual = np.linalg.norm(cams.project(pts) - pix, axis=-1)
    return float(np.sqrt(np.nanmean(residual ** 2)))
