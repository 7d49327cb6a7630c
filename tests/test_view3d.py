"""The QA report's 3D view: its data are the trials' joints, it needs nothing from the network, and in headless
Chromium it draws both skeletons, and moving the slider or choosing a trial changes the drawn frame."""
import json
import re
import subprocess

import cv2
import numpy as np
import pytest
from test_qa import make_scene_session
from test_report import _chromium_or_skip

from sportspose.qa.validation.view3d import view_data
from sportspose.qa.validation.workbench import run_qa


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root, _ = make_scene_session(tmp_path_factory.mktemp("s") / "session", activities=("jump", "tennis"),
                                 n_frames=60)
    out = tmp_path_factory.mktemp("qa")
    result = run_qa(root, out, progress=False, camera_check=False)
    return result, out / "report.html"


def test_the_view_carries_every_trials_joints_in_whole_mm(report):
    result, path = report
    text = path.read_text(encoding="utf-8")
    blob = re.search(r'<script type="application/json" id="view3d-data">(.*?)</script>', text, re.S).group(1)
    data = json.loads(blob)
    assert [t["name"] for t in data["trials"]] == [t.name for t in result.evaluation]
    for t, qa in zip(data["trials"], result.evaluation):
        pred = np.array(t["pred"], dtype=float)                     # null (missing) reads as NaN
        assert pred.shape == qa.prediction.shape
        np.testing.assert_array_equal(np.isnan(pred), np.isnan(qa.prediction))
        assert np.nanmax(np.abs(pred - qa.prediction)) <= 0.5
        assert t["ref"] is not None and len(t["ref"]) == len(qa.reference)
    assert not re.search(r"(src|href)=\"(https?:)?//", text) and "<script src" not in text
    scripts = re.findall(r"<script>(.*?)</script>", text, re.S)
    assert scripts and not any(re.search(r"https?:|fetch\(|XMLHttpRequest|import\(", s) for s in scripts)


def test_long_trials_are_thinned_to_the_frame_budget():
    joints = np.zeros((5000, 17, 3))
    data = view_data([("a", joints, None), ("b", joints[:1000], joints[:1000])], fps=100.0, max_frames=2000)
    assert all(t["step"] == 4 for t in data["trials"])          # 3 would keep 1667 + 334 = 2001
    assert len(data["trials"][0]["pred"]) == 1250 and data["trials"][0]["ref"] is None
    assert sum(len(t["pred"]) for t in data["trials"]) <= 2000


def _run(browser, tmp_path, page, *args):
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", *args, page.as_uri()]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


PROBE = """<script>
(function () {
  var canvas = document.getElementById("view3d-canvas"), slider = document.getElementById("view3d-frame");
  var out = {};
  function put(v) { slider.value = String(v); slider.dispatchEvent(new Event("input")); }
  put(0); var a = canvas.toDataURL(); out.first = canvas.dataset.frame;
  put(40); var b = canvas.toDataURL(); out.moved = canvas.dataset.frame;
  put(0); out.back = canvas.toDataURL() === a;
  out.changed = a !== b; out.label = document.getElementById("view3d-label").textContent;
  var choice = document.getElementById("view3d-trial");
  choice.value = "1"; choice.dispatchEvent(new Event("change"));
  out.trial = canvas.dataset.trial; out.trialChanged = canvas.toDataURL() !== a;
  var pre = document.createElement("pre"); pre.id = "probe"; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
})();
</script>"""


def test_moving_the_slider_changes_the_drawn_frame_in_chromium(report, tmp_path):
    browser = _chromium_or_skip()
    result, path = report
    page = tmp_path / "probe.html"
    page.write_text(path.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    proc = _run(browser, tmp_path, page, "--dump-dom", "--virtual-time-budget=3000")
    found = re.search(r'<pre id="probe">(.*?)</pre>', proc.stdout, re.S)
    assert found, f"no probe output (exit {proc.returncode}): {proc.stderr[-500:]}"
    out = json.loads(found.group(1).replace("&quot;", '"'))
    assert out["first"] == "0" and out["moved"] == "40" and out["changed"] and out["back"]
    assert out["label"].startswith("frame 0 / 60, t 0.000 s")
    assert out["trial"] == result.evaluation[1].name and out["trialChanged"]


def test_the_view_renders_both_skeletons_in_headless_chromium(report, tmp_path):
    browser = _chromium_or_skip()
    _, path = report
    page = tmp_path / "only.html"
    only = "<style>body > *:not(#view3d){display:none}</style>"
    page.write_text(path.read_text(encoding="utf-8").replace("</head>", only + "</head>"), encoding="utf-8")
    shot = tmp_path / "view.png"
    proc = _run(browser, tmp_path, page, f"--screenshot={shot}", "--window-size=1200,800")
    assert shot.is_file(), f"chromium wrote no screenshot (exit {proc.returncode}): {proc.stderr[-500:]}"
    img = cv2.imread(str(shot)).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > 150) & (r < 80) & (g > 90) & (g < 160)                 # #1f77b4, the markerless skeleton
    magenta = (r > 180) & (b > 180) & (g < 90)                         # #d62dd6, the marker-derived one
    assert blue.sum() > 300 and magenta.sum() > 200, (blue.sum(), magenta.sum())
