"""Eq. (7) metrics: mean error, hip-aligned MPJPE, similarity PA-MPJPE."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportspose.qa.validation.metrics import (
    frame_means,
    joint_errors,
    mean_error,
    mpjpe,
    nan_mean,
    pa_mpjpe,
    procrustes_align,
    summarise,
)


def svd_similarity(p, q):
    """Textbook Umeyama for one frame, (n, 3) each: returns aligned p."""
    mp, mq = p.mean(0), q.mean(0)
    pc, qc = p - mp, q - mq
    U, D, Vt = np.linalg.svd(qc.T @ pc / len(p))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    c = np.trace(np.diag(D) @ S) / (pc ** 2).sum(1).mean()
    return c * p @ R.T + (mq - c * R @ mp)


def test_pa_mpjpe_matches_an_explicit_svd_on_random_data():
    rng = np.random.default_rng(0)
    pred, ref = rng.normal(size=(40, 17, 3)) * 200, rng.normal(size=(40, 17, 3)) * 200
    pred[3, 5] = np.nan
    ref[7, [0, 1]] = np.nan
    got = joint_errors(pred, ref, alignment="procrustes")
    for f in range(40):
        ok = np.isfinite(pred[f]).all(1) & np.isfinite(ref[f]).all(1)
        aligned = svd_similarity(pred[f][ok], ref[f][ok])
        np.testing.assert_allclose(got[f][ok], np.linalg.norm(aligned - ref[f][ok], axis=1), rtol=1e-9, atol=1e-9)
        assert np.isnan(got[f][~ok]).all()
    expect = np.mean([np.nanmean(got[f]) for f in range(40)])
    assert pa_mpjpe(pred, ref) == pytest.approx(expect)


def test_similarity_transform_is_undone_exactly():
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(6, 17, 3)) * 300
    R = Rotation.random(6, random_state=2).as_matrix()
    pred = 0.7 * np.einsum("fij,fkj->fki", R, ref) + rng.normal(0, 500, (6, 1, 3))
    assert pa_mpjpe(pred, ref) < 1e-9
    _, scale, rot, _ = procrustes_align(pred, ref)
    np.testing.assert_allclose(scale, 1 / 0.7)
    np.testing.assert_allclose(rot, np.transpose(R, (0, 2, 1)), atol=1e-12)
    assert mean_error(pred, ref) > 100


def test_reflection_is_not_allowed():
    ref = np.random.default_rng(3).normal(size=(1, 17, 3)) * 100
    mirrored = ref * [-1, 1, 1]
    _, _, rot, _ = procrustes_align(mirrored, ref)
    assert np.linalg.det(rot[0]) == pytest.approx(1.0)
    assert pa_mpjpe(mirrored, ref) > 1.0


def test_hand_computable_cases():
    ref = np.zeros((2, 17, 3))
    ref[:, :, 0] = np.arange(17)
    ref[:, :, 1] = np.arange(17) ** 2 % 5
    # Every joint 10 mm off along z in frame 0, 20 mm in frame 1.
    pred = ref + np.array([[0, 0, 10.0]], ndmin=3).transpose(1, 0, 2) * [[[1]], [[2]]]
    assert mean_error(pred, ref) == pytest.approx(15.0)
    assert mpjpe(pred, ref) == pytest.approx(0.0)  # a pure shift vanishes after hip alignment
    assert pa_mpjpe(pred, ref) == pytest.approx(0.0, abs=1e-9)
    # Only the left wrist is 17 mm off: mean error 1 mm per frame; the hips stay put.
    pred = ref.copy()
    pred[:, 9, 2] += 17.0
    assert mean_error(pred, ref) == pytest.approx(1.0)
    assert mpjpe(pred, ref) == pytest.approx(1.0)
    # Moving the left hip by 2 mm moves the mid-hip by 1 mm: every other joint is 1 mm off.
    pred = ref.copy()
    pred[:, 11, 0] += 2.0
    assert mean_error(pred, ref) == pytest.approx(2 / 17)
    assert mpjpe(pred, ref) == pytest.approx((16 * 1.0 + 1.0) / 17)


def test_three_point_procrustes_case():
    # Three points: an equilateral triangle scaled by 2 and rotated 90 deg about z.
    ref = np.array([[[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]], float)
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)
    pred = 2 * ref @ Rz.T + 5
    aligned, scale, rot, _ = procrustes_align(pred, ref)
    np.testing.assert_allclose(aligned, ref, atol=1e-12)
    assert scale[0] == pytest.approx(0.5)
    np.testing.assert_allclose(rot[0], Rz.T, atol=1e-12)


def test_missing_joints_left_out_and_empty_frames_skipped():
    ref = np.random.default_rng(4).normal(size=(3, 17, 3)) * 100
    pred = ref + [0, 0, 3.0]
    pred[0, :5] = np.nan      # frame 0: 12 joints scored
    pred[1] = np.nan          # frame 1: nothing scored, left out of the average
    ref[2, 16] = np.nan       # frame 2: reference gap
    err = joint_errors(pred, ref)
    assert np.isnan(err[0, :5]).all() and np.isnan(err[2, 16])
    value, n = summarise(err)
    assert value == pytest.approx(3.0) and n == 2
    assert np.isnan(frame_means(err)[1])
    hip = joint_errors(pred, ref, alignment="hip")
    assert np.isfinite(hip[0, 5:]).all() and np.isnan(hip[1]).all()
    # Fewer than three shared joints: no similarity, NaN, no warning.
    few = pred.copy()
    few[2, 2:] = np.nan
    assert np.isnan(joint_errors(few, ref, alignment="procrustes")[2]).all()


def test_nan_mean_guards_empty():
    assert np.isnan(nan_mean([np.nan, np.nan]))
    np.testing.assert_array_equal(nan_mean(np.array([[1.0, np.nan], [np.nan, np.nan]]), axis=0), [1.0, np.nan])


def test_unknown_alignment_and_shape_mismatch():
    with pytest.raises(ValueError, match="alignment is 'umeyama'"):
        joint_errors(np.zeros((1, 17, 3)), np.zeros((1, 17, 3)), alignment="umeyama")
    with pytest.raises(ValueError, match=r"prediction has shape \(1, 17, 3\) but reference has \(2, 17, 3\)"):
        joint_errors(np.zeros((1, 17, 3)), np.zeros((2, 17, 3)))


def test_per_activity_pools_frames_and_total_is_unweighted():
    # Hand-made errors: jump = 10 frames at 1 mm and 30 at 3 mm (pooled: 2.5 mm);
    # tennis = 5 frames at 10 mm. Total = (2.5 + 10) / 2 = 6.25 mm; by frames it
    # would be 150 / 45 = 3.33, by trials (1 + 3 + 10) / 3 = 4.67.
    from sportspose.qa.validation.tables import TrialErrors, per_activity_table

    def trial(name, activity, n, value):
        e = np.full((n, 17), float(value))
        return TrialErrors(name, activity, {"none": e, "hip": e + 1.0, "procrustes": e / 2})

    table = per_activity_table([trial("jump_01", "jump", 10, 1.0), trial("tennis_01", "tennis", 5, 10.0),
                                trial("jump_02", "jump", 30, 3.0)])
    assert list(table["activity"]) == ["jump", "tennis", "Total"]
    assert list(table["n_trials"]) == [2, 1, 3] and list(table["n_frames"]) == [40, 5, 45]
    np.testing.assert_allclose(table["mean_error_mm"], [2.5, 10.0, 6.25], atol=1e-12)
    np.testing.assert_allclose(table["mpjpe_mm"], [3.5, 11.0, 7.25], atol=1e-12)
    np.testing.assert_allclose(table["pa_mpjpe_mm"], [1.25, 5.0, 3.125], atol=1e-12)
