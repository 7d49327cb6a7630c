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

from sportspose.protocols.errors import InputError
from sportspose.qa.validation.report import evaluate_thresholds
from sportspose.qa.validation.thresholds import Thresholds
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
    with pytest.raises(InputError, match="max_mean_error_mm is -1 mm but expected >= 0 mm"):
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


# ----------------------------------------------------------------------------- decimation of the time series

def _bin_edges(n, n_bins):
    """Column k holds samples ceil(k n / n_bins) .. ceil((k + 1) n / n_bins) - 1: the same shares, by edges."""
    return [(-(-k * n // n_bins), -(-(k + 1) * n // n_bins)) for k in range(n_bins)]


def test_decimation_keeps_the_extremes_of_every_pixel_column():
    from sportspose.qa.validation.decimate import decimate_extremes

    rng = np.random.default_rng(3)
    n, n_bins = 20_011, 900
    y = 30 + np.cumsum(rng.normal(0, 0.5, n))
    spike = 12_345
    y[spike] = 5_000.0                                   # one frame of a wild error
    y[rng.random(n) < 0.01] = np.nan                     # single missed frames
    y[7_000:7_400] = np.nan                              # a long gap
    keep = decimate_extremes(y, n_bins)
    assert np.all(np.diff(keep) > 0) and keep.size <= 5 * n_bins
    assert spike in keep
    kept = np.zeros(n, bool)
    kept[keep] = True
    for lo, hi in _bin_edges(n, n_bins):
        seg, mine = y[lo:hi], np.where(kept[lo:hi], y[lo:hi], np.nan)
        finite = np.flatnonzero(np.isfinite(seg))
        if finite.size:
            assert np.nanmax(mine) == seg[finite].max() and np.nanmin(mine) == seg[finite].min()
            assert kept[lo + finite[0]] and kept[lo + finite[-1]]      # the line enters and leaves as drawn
        if not np.isfinite(seg).all():
            assert np.isnan(mine[kept[lo:hi]]).any()                  # a gap still breaks the line
    short = np.arange(3_000.0)
    np.testing.assert_array_equal(decimate_extremes(short, n_bins), np.arange(3_000))   # nothing to gain


def test_decimated_error_over_time_draws_what_every_frame_draws(monkeypatch):
    from sportspose.qa.validation import plots

    rng = np.random.default_rng(4)
    n = 27_000                                           # a 5-minute trial at 90 Hz
    # Three lines kept apart, so that each colour's strokes can be compared on their own.
    series = {a: 100 + 150 * k + np.cumsum(rng.normal(0, 0.2, n)) for k, a in enumerate(("none", "hip", "procrustes"))}
    series["procrustes"][20_000] = 900.0                 # a one-frame spike sets the panel's scale
    series["hip"][5_000:5_200] = np.nan
    trials = [("long_01", series)]
    decimated = plots.error_over_time(trials, fps=90.0)
    assert decimated == plots.error_over_time(trials, fps=90.0)            # a rerun gives the same bytes
    monkeypatch.setattr(plots, "decimate_extremes", lambda y, n_bins: np.arange(len(y)))
    full = plots.error_over_time(trials, fps=90.0)
    a, b = (cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int) for png in (decimated, full))
    assert a.shape == b.shape
    # Same strokes: per pixel column, the rows each line colour covers differ by at most a pixel of antialiasing
    # (ink: nearer the line's colour than to the white paper, antialiased edges included).
    for hex_colour in ("#1f77b4", "#ff7f0e", "#2ca02c"):
        bgr = np.array([int(hex_colour[i:i + 2], 16) for i in (5, 3, 1)])
        reach = 0.6 * np.linalg.norm(bgr - 255)
        ink_a, ink_b = (np.linalg.norm(img - bgr, axis=2) < reach for img in (a, b))
        cols_a, cols_b = ink_a.any(axis=0), ink_b.any(axis=0)
        assert cols_b.sum() > 500 and np.mean(cols_a != cols_b) < 0.01, hex_colour
        both = np.flatnonzero(cols_a & cols_b)
        top_a, top_b = ink_a[:, both].argmax(axis=0), ink_b[:, both].argmax(axis=0)
        low_a, low_b = ink_a[::-1, both].argmax(axis=0), ink_b[::-1, both].argmax(axis=0)
        assert np.mean(np.abs(top_a - top_b) <= 1) > 0.99 and np.mean(np.abs(low_a - low_b) <= 1) > 0.99, hex_colour
    # The spike reaches the top of the panel in both.
    green = np.array([0x2c, 0xa0, 0x2c])
    rows = [np.flatnonzero((np.abs(img - green).sum(axis=2) < 60).any(axis=1)) for img in (a, b)]
    assert abs(rows[0][0] - rows[1][0]) <= 1 and rows[0][0] < 0.3 * a.shape[0]
    assert np.mean(np.abs(a - b).sum(axis=2) > 60) < 0.01


def test_error_over_time_stacks_one_panel_per_trial_and_takes_empty_trials():
    from sportspose.qa.validation import plots

    rng = np.random.default_rng(5)
    trial = {a: 30 + rng.normal(0, 2, 200) for a in ("none", "hip", "procrustes")}
    missing = {a: np.full(150, np.nan) for a in ("none", "hip", "procrustes")}      # nothing scored
    heights = []
    for trials in ([("a", trial)], [("a", trial), ("b", missing)], [("a", trial), ("b", missing), ("c", trial)]):
        img = cv2.imdecode(np.frombuffer(plots.error_over_time(trials, fps=90.0), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[1] == 990
        heights.append(img.shape[0])
    assert heights[1] - heights[0] == heights[2] - heights[1] == round(1.9 * 90)
    empty = cv2.imdecode(np.frombuffer(plots.error_over_time([], fps=90.0), np.uint8), cv2.IMREAD_COLOR)
    assert empty.shape == (heights[0], 990, 3)
