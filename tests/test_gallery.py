"""The worst-frame galleries: check-cameras' (held-out residual) and qa's (error against the markers) pick the
truly worst frames of synthetic sessions with a planted error, embed drawn thumbnails and link the overlays."""
import base64
import re

import cv2
import numpy as np
import pytest
from test_overlay import detections_of, walker, write_synthetic_session
from test_qa import make_scene_session

from sportspose.pipeline.io.arrays import load_poses3d, save_poses3d
from sportspose.qa.cli import main
from sportspose.qa.synth.rig import make_rig
from sportspose.qa.validation.camera_check import HeldOut
from sportspose.qa.validation.gallery import worst_heldout, worst_marker_frames
from sportspose.qa.validation.workbench import run_qa

PLANTED = (7, 13)


def thumbnails(text):
    return [cv2.imdecode(np.frombuffer(base64.b64decode(d), np.uint8), cv2.IMREAD_COLOR)
            for d in re.findall(r'src="data:image/jpeg;base64,([A-Za-z0-9+/=]+)"', text)]


def test_worst_heldout_ranks_camera_frames_by_their_mean_residual():
    rng = np.random.default_rng(0)
    res = rng.normal(0, 2, (3, 20, 17, 2))
    res[1, 4] += 30                                             # camera b, frame 4: the worst
    res[2, 9, :5] += 60                                         # camera c, frame 9: five joints far off
    res[0, 2, 2:] = np.nan                                      # two joints scored only: not ranked
    res[0, 2, :2] = 1000
    picks = worst_heldout([HeldOut("t", ("a", "b", "c"), res)], 3)
    assert [(p.camera, p.frame) for p in picks[:2]] == [("b", 4), ("c", 9)]
    length = np.linalg.norm(res[1, 4], axis=-1)
    assert picks[0].error == np.mean(length) and picks[0].unit == "px"
    assert all((p.camera, p.frame) != ("a", 2) for p in picks)


def test_check_cameras_gallery_shows_the_planted_frames_first_and_links_the_overlay(tmp_path):
    rig = make_rig(seed=0, n_cams=4)
    joints = walker(24)
    det = detections_of(rig, joints)
    det[..., :2] += np.random.default_rng(2).normal(0, 1.0, det[..., :2].shape)
    for f, shift in zip(PLANTED, (90.0, 60.0)):                 # cam_02 wrong by a whole body part
        det[f, 1, :, 0] += shift
    root = write_synthetic_session(tmp_path / "s", rig=rig, joints=joints, detections=det)
    out = tmp_path / "check"
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out / "overlays"),
                 "--camera", "cam_02", "--no-progress"]) == 0
    assert main(["check-cameras", str(root), "--out", str(out), "--no-ablation", "--no-progress"]) == 0
    text = (out / "report.html").read_text(encoding="utf-8")
    labels = re.findall(r"<figcaption>([^<]*)</figcaption>", text)
    assert len(labels) == 8
    assert labels[0].startswith("walk, frame 7, cam_02: ") and labels[1].startswith("walk, frame 13, cam_02: ")
    assert float(labels[0].split(": ")[1].split()[0]) > float(labels[1].split(": ")[1].split()[0]) > 30
    assert 'href="overlays/walk/cam_02.mp4#t=0.117"' in text           # frame 7 at 60 Hz
    thumbs = thumbnails(text)
    assert len(thumbs) == 8 and all(t.shape[0] == 220 for t in thumbs)
    first = thumbs[0].astype(int)
    assert (np.abs(first - 128).max(axis=-1) > 60).mean() > 0.01       # drawn on, not a bare canvas


@pytest.mark.filterwarnings("ignore::sportspose.qa.validation.workbench.SyncWarning")   # the planted error's
def test_qa_gallery_shows_the_frames_with_a_planted_error(tmp_path):
    root, _ = make_scene_session(tmp_path / "session", activities=("jump",), n_frames=60)
    path = root / "trials" / "jump_01" / "poses3d.npz"
    poses = load_poses3d(path)
    bad = poses.joints.copy()
    bad[[20, 41]] += np.array([250.0, 0.0, 0.0])                # the markerless body off by 25 cm
    save_poses3d(path, bad, fps=poses.fps)
    result = run_qa(root, tmp_path / "qa", progress=False, camera_check=False)
    worst = worst_marker_frames(result.evaluation, 2)
    assert sorted(f for _, f, _ in worst) == [20, 41] and all(e > 200 for _, _, e in worst)
    text = (tmp_path / "qa" / "report.html").read_text(encoding="utf-8")
    labels = re.findall(r"<figcaption>([^<]*)</figcaption>", text)
    assert {lab.split(",")[1].strip() for lab in labels[:2]} == {"frame 20", "frame 41"}
    assert all(lab.startswith("jump_01, ") and " mm " in lab + " " for lab in labels[:2])
    assert len(thumbnails(text)) == len(labels) == 8
