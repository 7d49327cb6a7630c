"""Rebuild this folder's derived files from the shared caliscope footage (run from the repository root).

    .venv/bin/python tests/data/caliscope_charuco/make_data.py ../shared/data/real/caliscope_charuco

Writes ``corners_sportspose.npz`` (sportspose's ChArUco detections of every frame
of the four videos: ``points`` (4, 57, 12, 2) px, NaN where unseen, ``names``)
and ``frames/`` (one grey frame per camera in which it sees the whole board,
lossless PNG, and cam_1's frame 0, which shows no board, as JPEG).
"""
import sys
from pathlib import Path

import cv2
import numpy as np

from sportspose.pipeline.calibration.board_detection import camera_frames, detect_inputs
from sportspose.protocols.board import load_board

here = Path(__file__).resolve().parent
src = Path(sys.argv[1]) / "calibration" / "extrinsic"
videos = [src / f"cam_{c}.mp4" for c in range(4)]
board = load_board(here / "BOARD.toml")
obs = detect_inputs(videos, board, progress=False)
np.savez_compressed(here / "corners_sportspose.npz", points=obs.points, names=np.array(obs.names))
out = here / "frames"
out.mkdir(exist_ok=True)
for c, video in enumerate(videos):
    n = np.isfinite(obs.points[c, ..., 0]).sum(axis=1)
    whole = np.flatnonzero(n == board.n_points)
    pick = int(whole[np.argmin(np.abs(whole - obs.n_frames // 2))])
    for i, img in camera_frames(video):
        if i == pick:
            cv2.imwrite(str(out / f"cam_{c}_{i:03d}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if c == 1 and i == 0:
            assert n[0] == 0
            cv2.imwrite(str(out / "cam_1_000_no_board.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
print("wrote", here / "corners_sportspose.npz", "and", sorted(p.name for p in out.iterdir()))
