import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt, sosfreqz

from sportspose.pipeline.reconstruction.filtering import (
    bridge_gaps,
    butterworth_filter,
    butterworth_sos,
    fill_short_gaps,
    min_filter_length,
    short_gaps,
)
from sportspose.protocols.errors import InputError


def test_biomechanics_convention_minus_6_db_at_cutoff():
    # 2nd order run twice: gain at the cutoff is (1/sqrt(2))^2 = 0.5 (-6 dB)
    sos = butterworth_sos(6.0, fs=90.0, order=4)
    assert sos.shape == (1, 6)
    _, h = sosfreqz(sos, worN=[6.0], fs=90.0)
    assert abs(abs(h[0]) ** 2 - 0.5) < 1e-9


def test_matches_scipy_and_has_no_lag():
    t = np.arange(450) / 90.0
    x = np.sin(2 * np.pi * 1.0 * t)[:, None, None] * np.ones((1, 17, 3))
    y = butterworth_filter(x, 6.0, fs=90.0)
    ref = sosfiltfilt(butter(2, 6.0, fs=90.0, output="sos"), x, axis=0)
    np.testing.assert_allclose(y, ref, atol=1e-12)
    # zero phase: away from the ends a 1 Hz sine comes out in phase, scaled by |H|^2
    _, h = sosfreqz(butterworth_sos(6.0, fs=90.0), worN=[1.0], fs=90.0)
    np.testing.assert_allclose(y[90:360, 0, 0], abs(h[0]) ** 2 * x[90:360, 0, 0], atol=1e-3)


def test_gaps_bridged_and_restored():
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(200, 4)), axis=0)
    x[50:60, 1] = np.nan
    x[:5, 2] = np.nan
    x[:, 3] = np.nan
    y = butterworth_filter(x, 6.0, fs=90.0)
    assert np.array_equal(np.isnan(y), np.isnan(x))
    # the gap-free column is unaffected by gaps elsewhere
    np.testing.assert_allclose(y[:, 0], butterworth_filter(x[:, :1], 6.0, fs=90.0)[:, 0])


def test_bridge_gaps_linear_and_constant_ends():
    x = np.array([[np.nan], [1.0], [np.nan], [np.nan], [4.0], [np.nan]])
    np.testing.assert_allclose(bridge_gaps(x)[:, 0], [1, 1, 2, 3, 4, 4])


def test_bad_filter_input():
    with pytest.raises(InputError, match="too short to filter"):
        butterworth_filter(np.zeros((5, 3)), 6.0, fs=90.0)
    with pytest.raises(InputError, match="Nyquist"):
        butterworth_filter(np.zeros((100, 3)), 50.0, fs=90.0)
    with pytest.raises(ValueError, match="must be even"):
        butterworth_sos(6.0, fs=90.0, order=3)


@pytest.mark.parametrize("order", [2, 4, 6, 8])
def test_min_filter_length_is_what_sosfiltfilt_needs(order):
    # scipy itself decides: sosfiltfilt accepts `need` frames and refuses one fewer.
    need = min_filter_length(order=order)
    sos = butterworth_sos(6.0, fs=90.0, order=order)
    sosfiltfilt(sos, np.zeros(need))
    with pytest.raises(ValueError):
        sosfiltfilt(sos, np.zeros(need - 1))
    assert butterworth_filter(np.ones((need, 2)), 6.0, fs=90.0, order=order).shape == (need, 2)
    with pytest.raises(InputError, match=rf"a segment of {need - 1} frames is too short to filter \(needs at least {need}\)"):
        butterworth_filter(np.ones((need - 1, 2)), 6.0, fs=90.0, order=order)


def test_order_4_needs_10_frames():
    # One 2nd-order section: sosfiltfilt pads 3 * (2 * 1 + 1) = 9 frames and needs one more.
    assert min_filter_length(order=4) == 10


def test_short_gaps_are_interior_runs_up_to_max_gap():
    nan = np.nan
    x = np.array([nan, 1.0, nan, nan, 4.0, nan, nan, nan, 8.0, nan])
    missing = np.isnan(x)
    np.testing.assert_array_equal(short_gaps(missing, 2), [0, 0, 1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(short_gaps(missing, 3), [0, 0, 1, 1, 0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(short_gaps(missing, 0), np.zeros(10, bool))
    filled = fill_short_gaps(np.c_[x, x + 10.0][:, None, :], 2)            # (frames, 1, 2): any trailing shape
    np.testing.assert_allclose(filled[:, 0, 0], [nan, 1, 2, 3, 4, nan, nan, nan, 8, nan])
    np.testing.assert_allclose(filled[:, 0, 1], filled[:, 0, 0] + 10.0)
