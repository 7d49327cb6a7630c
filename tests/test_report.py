"""The QA report: self-contained HTML, its sections, the verdict, and a real headless browser."""
import base64
import os
import re
import shutil
import subprocess

import cv2
import numpy as np
import pytest
from test_qa import make_scene_session

from sportspose.qa.validation.report import Thresholds, evaluate_thresholds
from sportspose.qa.validation.workbench import run_qa

SECTIONS = ("Verdict", "Quality assessment (Table 2 layout)", "Error per joint", "Error over time",
            "Error distributions", "Bland-Altman", "Marker gaps and synchronisation", "Joint-protocol fit")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root, _ = make_scene_session(tmp_path_factory.mktemp("s") / "session", gap_fraction=0.08)
    out = tmp_path_factory.mktemp("out")
    result = run_qa(root, out, progress=False)
    return result, out / "report.html"


def test_report_is_self_contained_with_all_sections(report):
    result, path = report
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    for section in SECTIONS:
        assert f"<h2>{section}" in text, section
    assert not re.search(r"(src|href)=\"(https?:)?//", text)  # nothing fetched from elsewhere
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 6  # joints, time, distributions, Bland-Altman, gaps, fit
    for data in images:
        img = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 100 and img.std() > 5
    # Table 2 numbers in the report are the ones in per_activity.csv.
    total = result.per_activity.iloc[-1]
    assert f"<td>{total.mean_error_mm:.1f}</td>" in text
    assert "PASS: every check within its threshold" in text
    # Gaps are counted: joint-frames without a reference appear per trial.
    assert all(t.missing_reference > 0 for t in result.evaluation)
    assert f"{result.evaluation[0].scored} / {result.evaluation[0].missing_reference} /" in text


def test_thresholds_decide_the_verdict(report):
    result, _ = report
    syncs = [t.sync for t in result.evaluation]
    assert evaluate_thresholds(result.per_activity, result.fit, syncs, Thresholds()).passed
    strict = evaluate_thresholds(result.per_activity, result.fit, syncs, Thresholds(max_pa_mpjpe_mm=1.0))
    assert not strict.passed and strict.line() == "FAIL: Total pa_mpjpe_mm"
    tight_fit = evaluate_thresholds(result.per_activity, result.fit, syncs, Thresholds(max_fit_rms_mm=0.1))
    assert "protocol fit RMS" in tight_fit.line()
    with pytest.raises(ValueError, match="threshold max_mean_error_mm is -1"):
        Thresholds(max_mean_error_mm=-1)


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _chromium_or_skip():
    """The browser, or skip; under CI (``CI`` set, as .ci/run sets it) a missing browser fails."""
    browser = _chromium()
    if browser is None:
        why = "no chromium on PATH (Debian: apt-get install chromium; .ci/run installs it)"
        if os.environ.get("CI", "").lower() not in ("", "0", "false", "no"):
            pytest.fail(f"CI={os.environ['CI']}: {why}")
        pytest.skip(why)
    return browser


@pytest.mark.parametrize("ci, outcome", [("true", pytest.fail.Exception), ("1", pytest.fail.Exception),
                                         ("", pytest.skip.Exception), ("false", pytest.skip.Exception)])
def test_missing_browser_fails_under_ci_and_skips_elsewhere(monkeypatch, ci, outcome):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setenv("CI", ci)
    with pytest.raises(outcome, match="no chromium on PATH"):
        _chromium_or_skip()


def test_report_renders_in_headless_chromium(report, tmp_path):
    browser = _chromium_or_skip()
    _, path = report
    shot = tmp_path / "report.png"
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1280,2000",
           path.as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.is_file(), f"chromium wrote no screenshot (exit {proc.returncode}): {proc.stderr[-500:]}"
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (2000, 1280)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert gray.std() > 20                  # not a blank page
    assert (gray < 200).mean() > 0.03       # text, tables and plots drawn
    # The green PASS banner of the verdict is on the first screen.
    b, g, r = (img[..., i].astype(int) for i in range(3))
    assert ((g - r > 20) & (g - b > 10) & (g > 180)).sum() > 500


def test_gap_colour_scale_follows_the_largest_gap():
    from sportspose.qa.validation.plots import gap_colour_limit

    assert gap_colour_limit(np.array([[0.0, 0.08], [np.nan, 0.02]])) == pytest.approx(0.10)
    assert gap_colour_limit(np.array([[0.0, 0.001]])) == pytest.approx(0.05)
    assert gap_colour_limit(np.array([[0.93, 1.0]])) == 1.0
    assert gap_colour_limit(np.full((2, 2), np.nan)) == pytest.approx(0.05)
