"""The synthetic detector's defaults are measured on real detections: the measurement, checked on known truth."""
import pytest
from pose2sim_demo import FPS, calibration, keypoints

from sportspose.qa.synth.detector import DetectorErrors
from sportspose.qa.synth.detector_fit import fit_detector, measure_detections, simulated_stats


@pytest.fixture(scope="module")
def p2():
    return measure_detections(keypoints("P2"), calibration(), fps=FPS)


def test_real_detections_give_the_documented_figures(p2):
    # The figures of qa/synth/detector.py's docstring, measured again on the real OpenPose detections.
    assert p2.n_detections == 6353
    assert (round(p2.jitter_px, 1), round(p2.offset_px, 1), round(p2.camera_offset_spread_px)) == (4.4, 4.8, 9)
    assert (round(p2.gross_rate, 3), round(p2.swap_rate, 4), round(p2.outlier_rate, 3)) == (0.022, 0.0011, 0.021)
    assert tuple(round(v) for v in p2.gross_px) == (53, 70, 238) and round(p2.gross_run_frames) == 3
    assert (round(p2.body_miss_rate, 3), round(p2.face_miss_rate, 2)) == (0.009, 0.20)
    assert tuple(round(v, 2) for v in p2.confidence_right) == (0.59, 0.14)


def test_the_defaults_reproduce_the_real_figures_on_the_real_rig(p2):
    # Fitted, not copied: the default detector simulated on the demo's four cameras and measured the same
    # way gives what the real detections gave.
    sim = simulated_stats(DetectorErrors(), calibration(), fps=FPS)
    assert sim.jitter_px == pytest.approx(p2.jitter_px, rel=0.05)
    assert sim.offset_px == pytest.approx(p2.offset_px, rel=0.1)
    assert sim.gross_rate == pytest.approx(p2.gross_rate, abs=0.003)
    assert sim.body_miss_rate == pytest.approx(p2.body_miss_rate, abs=0.002)
    assert sim.face_miss_rate == pytest.approx(p2.face_miss_rate, abs=0.02)
    # ... which the measured figures themselves, used as settings, do not (the measurement is biased).
    naive = simulated_stats(DetectorErrors(pixel_sigma=p2.jitter_px, bias_sigma=p2.offset_px), calibration(), fps=FPS)
    assert naive.offset_px < 0.7 * p2.offset_px


def test_the_other_real_trials_show_no_detector_errors():
    # Static (12 identical frames) and P1 (0.1 px jitter, confidence 1.0): no detector's errors to fit.
    for trial in ("static", "P1"):
        s = measure_detections(keypoints(trial), calibration(), fps=FPS)
        assert s.gross_rate == 0.0 and s.body_miss_rate == 0.0 and s.jitter_px < 0.2
        assert s.confidence_right == (1.0, 0.0)


def test_fit_recovers_a_known_detector():
    # Known truth: a detector with chosen settings, simulated on the real rig and measured; the fit
    # from those figures finds the settings again (same motion: the points leaving the image count as
    # misses, and their share depends on the motion).
    known = DetectorErrors(pixel_sigma=3.0, bias_sigma=6.0, outlier_rate=0.03, miss_rate=0.02, face_miss_rate=0.1)
    target = simulated_stats(known, calibration(), fps=FPS, seed=3)
    fitted, sim = fit_detector(target, calibration(), fps=FPS, seed=3)
    assert fitted.pixel_sigma == pytest.approx(3.0, rel=0.1)
    assert fitted.bias_sigma == pytest.approx(6.0, rel=0.2)
    assert fitted.outlier_rate == pytest.approx(0.03, abs=0.006)
    assert fitted.miss_rate == pytest.approx(0.02, abs=0.005)
    assert fitted.face_miss_rate == pytest.approx(0.1, abs=0.02)


def test_fit_starts_from_settings_whose_face_misses_follow_the_body(p2):
    # face_miss_rate None means the face points miss at miss_rate (DetectorErrors.harsh()); a fit started
    # there runs as one started from that rate written out (it raised TypeError on None + float).
    start = DetectorErrors.harsh()
    fitted, _ = fit_detector(p2, calibration(), fps=FPS, start=start, rounds=1)
    spelled, _ = fit_detector(p2, calibration(), fps=FPS, start=start.replace(face_miss_rate=start.miss_rate),
                              rounds=1)
    assert fitted == spelled
    assert 0.0 <= fitted.face_miss_rate <= 0.4
