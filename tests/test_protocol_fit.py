"""Joint-protocol alignment (paper Eq. 2-6): local frames, least squares, triplet choice, failures."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.protocol_fit import (
    CalibrationTrial,
    fit_protocol,
    local_frames,
    map_joints,
    solve_weights,
)

LABELS = ("A", "B", "C", "D", "E")


def rigid_trial(name, n, seed, *, noise=0.0):
    """Markers A, B, C, E and every joint on one rigid body; D wanders on its own."""
    rng = np.random.default_rng(seed)
    body = np.random.default_rng(99)  # same body in every trial
    local_m = np.array([[0, 0, 0], [80, 0, 0], [0, 120, 0], [0, 0, 0], [300, 300, 300]], float)
    local_j = body.normal(0, 30, (17, 3)) + [20, 20, 10]
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(0, 500, (n, 3))
    markers = np.einsum("fij,mj->fmi", R, local_m) + t[:, None]
    markers[:, 3] = t + rng.normal(0, 60, (n, 3))  # D: near the joints, not rigid with them
    joints = np.einsum("fij,mj->fmi", R, local_j) + t[:, None]
    return CalibrationTrial(name, markers, LABELS, joints + rng.normal(0, noise, joints.shape)), joints


def test_local_frames_are_normalised_and_degenerate_is_nan():
    m1 = np.zeros((2, 3))
    m2 = np.array([[3.0, 0, 0], [2.0, 0, 0]])
    m3 = np.array([[0.0, 5, 0], [4.0, 1e-3, 0]])  # second: collinear
    A = local_frames(m1, m2, m3)
    np.testing.assert_allclose(A[0], np.eye(3), atol=1e-12)
    assert np.isnan(A[1]).all()
    m3[0] = np.nan
    assert np.isnan(local_frames(m1, m2, m3)[0]).all()


def test_local_frame_is_eq4_not_orthonormalised():
    # Eq. (4): the columns are v1, v2 and v3 = v1 x v2 each scaled to unit length;
    # v2 is NOT made orthogonal to v1. Hand-computed: v1 = (2, 0, 0), v2 = (1, 1, 0),
    # v1 x v2 = (0, 0, 2).
    A = local_frames(np.zeros(3), np.array([2.0, 0, 0]), np.array([1.0, 1, 0]))
    r = np.sqrt(0.5)
    np.testing.assert_allclose(A, [[1, r, 0], [0, r, 0], [0, 0, 1]], atol=1e-15)
    # The paper crosses the unnormalised v1, v2; normalising them first gives the
    # same unit v3 (only the length of the cross product changes).
    rng = np.random.default_rng(4)
    m1, m2, m3 = rng.normal(size=(3, 20, 3)) * 100
    v1, v2 = m2 - m1, m3 - m1
    u3 = np.cross(v1 / np.linalg.norm(v1, axis=-1, keepdims=True), v2 / np.linalg.norm(v2, axis=-1, keepdims=True))
    np.testing.assert_allclose(local_frames(m1, m2, m3)[..., 2], u3 / np.linalg.norm(u3, axis=-1, keepdims=True),
                               atol=1e-12)


def test_solve_weights_matches_stacked_lstsq():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(50, 3, 3))
    m1 = rng.normal(size=(50, 3))
    J = rng.normal(size=(50, 3)) * 10
    A[7] = np.nan  # a frame with a gap is left out
    w, rms, n = solve_weights(A, m1, J)
    keep = np.arange(50) != 7
    w_ref = np.linalg.lstsq(A[keep].reshape(-1, 3), (J - m1)[keep].reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(w, w_ref, rtol=1e-10)
    resid = np.einsum("fij,j->fi", A[keep], w_ref) + m1[keep] - J[keep]
    assert rms == pytest.approx(np.sqrt((resid ** 2).sum(1).mean()))
    assert n == 49


def test_fixed_triplets_recover_the_mapping():
    trials = [rigid_trial("c1", 60, 1)[0], rigid_trial("c2", 40, 2)[0]]
    fixed = {name: ("A", "B", "C") for name in JOINT_NAMES}
    fit = fit_protocol(trials, triplets=fixed)
    assert not fit.failures
    # Local frame of A, B, C is the body frame here (v1 = x, v2 = y), so w = joint - A in body coords.
    body = np.random.default_rng(99)
    local_j = body.normal(0, 30, (17, 3)) + [20, 20, 10]
    np.testing.assert_allclose(fit.weights, local_j, atol=1e-8)
    assert all(j.fit_rms_mm < 1e-8 and j.loto_rms_mm < 1e-8 and j.n_frames == 100 for j in fit.joints)
    evaluation, truth = rigid_trial("e", 30, 5)
    np.testing.assert_allclose(fit.map(evaluation.markers, LABELS), truth, atol=1e-8)


def test_auto_choice_takes_two_closest_then_best_third():
    trials = []
    for i in (1, 2):
        t, _ = rigid_trial(f"c{i}", 80, i, noise=1.0)
        markers = t.markers.copy()
        # D: not rigid with the body, 150 mm above A; a worse third than the rigid C and E.
        markers[:, 3] = markers[:, 0] + [0, 0, 150] + np.random.default_rng(i).normal(0, 40, (80, 3))
        trials.append(CalibrationTrial(t.name, markers, LABELS, t.joints))
    fit = fit_protocol(trials)
    markers = np.concatenate([t.markers for t in trials])
    joints = np.concatenate([t.joints for t in trials])
    for j, jf in enumerate(fit.joints):
        assert jf.ok and jf.choice == "auto"
        dist = np.median(np.linalg.norm(markers - joints[:, j:j + 1], axis=-1), axis=0)
        assert set(jf.triplet[:2]) == {LABELS[k] for k in np.argsort(dist)[:2]}
        assert "D" not in jf.triplet
        # The chosen third gives the smallest residual of all possible thirds.
        for other in set(LABELS) - set(jf.triplet):
            m = [markers[:, LABELS.index(x)] for x in (*jf.triplet[:2], other)]
            _, rms, _ = solve_weights(local_frames(*m), m[0], joints[:, j])
            assert rms >= jf.fit_rms_mm - 1e-9
        assert jf.fit_rms_mm < 2.5  # 1 mm noise per coordinate -> about sqrt(3) mm


def test_one_trial_has_no_leave_one_trial_out():
    fit = fit_protocol([rigid_trial("c1", 80, 1, noise=1.0)[0]])
    assert all(np.isnan(j.loto_rms_mm) and j.ok for j in fit.joints)


def _explicit_frames(m1, m2, m3):
    """Eq. 2-4 written out frame by frame: columns v1/|v1|, v2/|v2|, v3/|v3|."""
    out = []
    for a, b, c in zip(m1, m2, m3):
        v1, v2 = b - a, c - a
        v3 = np.cross(v1, v2)
        out.append(np.column_stack([v1 / np.linalg.norm(v1), v2 / np.linalg.norm(v2), v3 / np.linalg.norm(v3)]))
    return np.array(out)


def test_leave_one_trial_out_is_held_out_prediction():
    # Each trial's joints sit a few mm apart (a marker placed differently per trial), so a
    # fit that never saw a trial predicts it worse than the pooled fit does. The reference
    # is computed here independently: per held-out trial, lstsq on the stacked rows of
    # the others, then the pooled RMS of the held-out predictions.
    trials, frames = [], []
    for i in range(3):
        t, _ = rigid_trial(f"c{i}", 50, i, noise=3.0)
        A = _explicit_frames(*(t.markers[:, k] for k in range(3)))
        shift = np.random.default_rng(40 + i).normal(0, 6.0, 3)           # in the markers' frame
        trials.append(CalibrationTrial(t.name, t.markers, LABELS, t.joints + (A @ shift)[:, None]))
        frames.append(A)
    fit = fit_protocol(trials, triplets={n: ("A", "B", "C") for n in JOINT_NAMES})
    for j, jf in enumerate(fit.joints):
        err2 = []
        for k in range(len(trials)):
            A = np.concatenate([frames[i] for i in range(3) if i != k])
            b = np.concatenate([trials[i].joints[:, j] - trials[i].markers[:, 0] for i in range(3) if i != k])
            w = np.linalg.lstsq(A.reshape(-1, 3), b.reshape(-1), rcond=None)[0]
            pred = frames[k] @ w + trials[k].markers[:, 0]
            err2.append(((pred - trials[k].joints[:, j]) ** 2).sum(axis=1))
        loto = np.sqrt(np.concatenate(err2).mean())
        assert jf.loto_rms_mm == pytest.approx(loto, rel=1e-9)
        assert jf.loto_rms_mm > 1.1 * jf.fit_rms_mm                 # the shifts show only out of sample


def test_degenerate_and_missing_are_failures_with_reasons():
    trial, _ = rigid_trial("c1", 40, 1)
    markers = trial.markers.copy()
    markers[:, 4] = markers[:, 0] + 2.0 * (markers[:, 1] - markers[:, 0])  # E on the line A-B
    t = CalibrationTrial("c1", markers, LABELS, trial.joints)
    fit = fit_protocol([t], triplets={"nose": ("A", "B", "E"), "left_eye": ("A", "B", "ZZZ")})
    nose, eye = fit.joints[0], fit.joints[1]
    assert not nose.ok and "nose triplet A, B, E: degenerate" in nose.reason
    assert np.isnan(nose.w).all()
    assert not eye.ok and eye.missing_marker == "ZZZ"
    assert "marker 'ZZZ' of the left_eye triplet is missing from calibration trial c1" in eye.reason
    assert fit.joints[2].ok  # the others are unaffected
    mapped = fit.map(trial.markers, LABELS)
    assert np.isnan(mapped[:, :2]).all() and np.isfinite(mapped[:, 2:]).all()


def test_too_few_frames_and_no_trials():
    trial, _ = rigid_trial("c1", 40, 1)
    markers = trial.markers.copy()
    markers[5:, 2] = np.nan
    fit = fit_protocol([CalibrationTrial("c1", markers, LABELS, trial.joints)],
                       triplets={"nose": ("A", "B", "C")})
    assert "seen together in only 5 calibration frames" in fit.joints[0].reason
    with pytest.raises(InputError, match="no calibration trials"):
        fit_protocol([])


def test_map_names_missing_marker_and_joint():
    trial, _ = rigid_trial("c1", 40, 1)
    fit = fit_protocol([trial], triplets={n: ("A", "B", "C") for n in JOINT_NAMES})
    with pytest.raises(InputError, match=r"eval\.c3d: marker 'C' of the nose triplet \(A, B, C\) is not in the file"):
        fit.map(trial.markers[:, :2], ("A", "B"), source="eval.c3d")


def test_map_joints_is_eq6():
    A = np.eye(3)[None].repeat(2, 0)
    assert map_joints(A, np.ones((2, 3)), np.array([1.0, 2.0, 3.0]))[1].tolist() == [2.0, 3.0, 4.0]
