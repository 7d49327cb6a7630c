"""What a newcomer saw in the reports, mended: the ablation plot's x-label inside the image, its note whole, the
calibration views naming their world frame, the demo's deleted session not named, missing frames marked in the
error over time, the check-cameras report naming its session and trials with a guide to the pixels."""
import cv2
import numpy as np
import pandas as pd
import pytest
from test_overlay import detections_of, walker, write_synthetic_session
from test_qa import make_scene_session

from sportspose.qa.cli import main
from sportspose.qa.synth.rig import make_rig
from sportspose.qa.validation import camera_report
from sportspose.qa.validation.calibration_report import view_titles


def test_the_ablation_plots_x_label_lies_inside_the_image(monkeypatch):
    figures = []

    def keep(fig):
        figures.append(fig)
        return b""

    monkeypatch.setattr(camera_report, "_png", keep)

    class Ablation:
        metric = "heldout_px"
        rigs = pd.DataFrame({"cameras": [2, 2, 3, 3, 4], "value": [9.0, 12.0, 7.0, 8.0, 6.5]})
        table = pd.DataFrame({"cameras": [2, 2, 3, 3], "which": ["best", "worst", "best", "worst"],
                              "value": [9.0, 12.0, 7.0, 8.0]})

    camera_report.ablation_plot(Ablation())
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = figures[0]
    canvas = FigureCanvasAgg(fig)
    canvas.draw()                            # as the PNG is drawn
    renderer = canvas.get_renderer()
    label = fig.axes[0].xaxis.label
    assert label.get_text() == "cameras in the rig"
    box, page = label.get_window_extent(renderer), fig.bbox
    assert box.y0 >= page.y0 and box.x0 >= page.x0 and box.x1 <= page.x1


def test_the_ablation_note_says_why_the_full_rig_is_missing():
    from sportspose.qa.validation.camera_ablation import ablation

    rig = make_rig(seed=0, n_cams=4)
    joints = walker(10)
    kp = detections_of(rig, joints)
    result = ablation([("walk", kp, rig)], fps=60.0, progress=False)
    note = next(n for n in result.notes if "full rig" in n)
    assert note == ("the full rig of 4 cameras is not in the table: with every camera in the rig none is left to "
                    "hold out, so rigs of 2 to 3 cameras are judged by their held-out error")


def test_calibration_views_name_the_world_frame():
    assert view_titles("floor, board in frame 3")[0] == "top view (X, Y), world Z up"
    top, side = view_titles("camera cam_0")
    assert "top view" not in top and "cam_0's frame" in top and "Y down" in top
    assert "cam_0" in side


def test_missing_frames_are_shaded_in_the_error_over_time():
    from sportspose.qa.validation import plots

    rng = np.random.default_rng(0)
    series = {a: 30 + rng.normal(0, 2, 300) for a in ("none", "hip", "procrustes")}
    for a in series:
        series[a][100:160] = np.nan                     # 60 frames no alignment could score
    img = cv2.imdecode(np.frombuffer(plots.error_over_time([("t", series)], fps=90.0), np.uint8), cv2.IMREAD_COLOR)
    grey = (np.abs(img.astype(int) - 0xDA).max(axis=-1) <= 12) & (img.std(axis=-1) < 3)   # #999 at 35 % on white
    columns = np.flatnonzero(grey.sum(axis=0) > 0.3 * img.shape[0])
    assert columns.size > 20
    # the shaded columns are one band, about a fifth of the time axis (60 of 300 frames)
    assert columns.max() - columns.min() + 1 == columns.size
    assert 0.15 < columns.size / (0.85 * img.shape[1]) < 0.3
    shown = plots.error_over_time([("t", {a: v[:100] for a, v in series.items()})], fps=90.0)
    plain = cv2.imdecode(np.frombuffer(shown, np.uint8), cv2.IMREAD_COLOR)
    plain_grey = (np.abs(plain.astype(int) - 0xDA).max(axis=-1) <= 12) & (plain.std(axis=-1) < 3)
    assert not (plain_grey.sum(axis=0) > 0.3 * plain.shape[0]).any()    # nothing missing: nothing shaded


@pytest.mark.filterwarnings("ignore::sportspose.qa.validation.workbench.SyncWarning")
def test_a_report_can_name_its_session_without_a_path(tmp_path):
    from sportspose.qa.validation.report import build_html
    from sportspose.qa.validation.workbench import run_qa

    root, _ = make_scene_session(tmp_path / "session", activities=("jump",), n_frames=40)
    result = run_qa(root, tmp_path / "qa", progress=False, camera_check=False)
    assert f"Session {root / 'session.toml'};" in (tmp_path / "qa" / "report.html").read_text(encoding="utf-8")
    text = build_html(result, session_label="synthetic, written for this demo")
    assert "Session synthetic, written for this demo;" in text and str(root) not in text


def test_check_cameras_report_names_session_trials_and_guides_the_pixels(tmp_path):
    rig = make_rig(seed=0, n_cams=4)
    joints = walker(15)
    root = write_synthetic_session(tmp_path / "s", rig=rig, joints=joints, detections=detections_of(rig, joints))
    out = tmp_path / "check"
    assert main(["check-cameras", str(root), "--out", str(out), "--no-ablation", "--no-progress"]) == 0
    text = (out / "report.html").read_text(encoding="utf-8")
    assert f"Session {root / 'session.toml'}" in text and "1 trial(s): walk (15 frames)" in text
    assert "cam_01 1920 x 1200 px" in text
    assert "<h3>Reading the pixels</h3>" in text and "below 5 px" in text and "above 15 px" in text
