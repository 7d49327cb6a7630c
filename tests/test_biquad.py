"""The numpy zero-lag Butterworth (the sync check's filter) against scipy.signal, its independent original."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.signal import butter, lfilter, lfilter_zi, sosfiltfilt

from sportspose.pipeline.reconstruction.biquad import (
    MIN_FRAMES,
    butter2_lowpass,
    butterworth_zero_lag,
    filtfilt,
    lfilter_from,
    steady_state,
)
from sportspose.pipeline.reconstruction.filtering import butterworth_filter, min_filter_length
from sportspose.protocols.errors import InputError


@pytest.mark.parametrize("cutoff, fs", [(6.0, 90.0), (0.5, 90.0), (12.0, 100.0), (49.0, 100.0), (6.0, 1000.0)])
def test_design_is_scipys_butter(cutoff, fs):
    b, a = butter2_lowpass(cutoff, fs=fs)
    sb, sa = butter(2, cutoff, fs=fs)
    np.testing.assert_allclose(b, sb, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a, sa, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(steady_state(b, a), lfilter_zi(sb, sa), rtol=1e-12)


def test_one_pass_is_lfilter_from_a_state():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(700, 5)).cumsum(axis=0)
    b, a = butter2_lowpass(6.0, fs=90.0)
    state = rng.normal(size=(5, 2))
    ours = lfilter_from(x, b, a, state)
    theirs = np.stack([lfilter(b, a, x[:, i], zi=state[i])[0] for i in range(5)], axis=1)
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-10 * np.abs(theirs).max())


@pytest.mark.parametrize("n", [MIN_FRAMES, 11, 250, 9000])
@pytest.mark.parametrize("cutoff", [6.0, 0.5, 40.0])
def test_forward_backward_is_sosfiltfilt(n, cutoff):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, 51)).cumsum(axis=0) + 100 * np.sin(np.arange(n) / 7)[:, None]
    ours = filtfilt(x, *butter2_lowpass(cutoff, fs=90.0))
    theirs = sosfiltfilt(butter(2, cutoff, fs=90.0, output="sos"), x, axis=0)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-11 * np.abs(theirs).max())


def test_gaps_and_shape_as_the_reconstructions_filter():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(400, 17, 3)).cumsum(axis=0)
    x[rng.random(x.shape) < 0.1] = np.nan
    x[:30, 4] = np.nan          # a leading gap
    x[:, 9] = np.nan            # a joint never seen
    ours = butterworth_zero_lag(x, 6.0, fs=90.0)
    theirs = butterworth_filter(x, 6.0, fs=90.0)
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(theirs))
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-11 * np.nanmax(np.abs(theirs)))


def test_too_short_and_bad_cutoff_as_the_reconstructions_filter():
    assert MIN_FRAMES == min_filter_length()
    short = np.zeros((MIN_FRAMES - 1, 3))
    for fn in (butterworth_zero_lag, butterworth_filter):
        with pytest.raises(InputError, match=f"segment of {MIN_FRAMES - 1} frames is too short"):
            fn(short, 6.0, fs=90.0)
        with pytest.raises(InputError, match="Nyquist"):
            fn(np.zeros((50, 3)), 45.0, fs=90.0)


def test_qa_of_poses3d_never_imports_scipy_signal(tmp_path):
    """The sync check used to pay ``import scipy.signal`` (about a second) on every QA run."""
    from test_qa import make_scene_session

    root, _ = make_scene_session(tmp_path / "s", activities=("jump",), n_frames=120)
    code = textwrap.dedent(f"""
        import sys
        from sportspose.qa.validation.workbench import run_qa
        result = run_qa({str(root)!r}, {str(tmp_path / 'out')!r}, progress=False)
        assert result.evaluation[0].sync.lag is not None
        print(sorted(m for m in sys.modules if m.startswith("scipy.signal")))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "[]"
