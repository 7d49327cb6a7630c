"""Pose errors of paper Eq. (7): mean error, MPJPE (hip-aligned), PA-MPJPE.

Every metric is computed per frame over the joints present in both skeletons,
then averaged over frames (FORMATS.md). A joint missing (NaN) in the reference
or the prediction is left out of that frame; a frame with no joint left is
left out of the average. All functions are vectorised over frames.
"""
from typing import Literal, get_args, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.skeleton import mid_hip

# The three columns of Table 2: tau of Eq. (7) is the identity, a hip
# translation, or the best similarity transform (Procrustes).
Alignment = Literal["none", "hip", "procrustes"]
ALIGNMENTS: tuple[Alignment, ...] = get_args(Alignment)
METRIC_COLUMNS: dict[Alignment, str] = {"none": "mean_error_mm", "hip": "mpjpe_mm", "procrustes": "pa_mpjpe_mm"}


def present(points: ArrayLike) -> NDArray[np.bool_]:
    """ndarray of bool, shape (...,): every coordinate of the point is finite."""
    return np.all(np.isfinite(points), axis=-1)


def hip_align(prediction: ArrayLike, reference: ArrayLike) -> NDArray[np.float64]:
    """Translate the prediction so that its mid-hip lies on the reference's.

    Parameters
    ----------
    prediction, reference : ndarray, shape (n_frames, 17, 3)

    Returns
    -------
    ndarray, shape (n_frames, 17, 3)
        NaN in frames where a hip is missing in either skeleton.
    """
    shift = mid_hip(reference) - mid_hip(prediction)
    return np.asarray(prediction, dtype=float) + shift[:, None, :]


def procrustes_align(prediction: ArrayLike, reference: ArrayLike, *, min_points: int = 3,
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Align each frame of the prediction to the reference by a similarity transform.

    Umeyama's least-squares solution (rotation, isotropic scale, translation),
    with the reflection removed, over the joints present in both; batched SVD
    over frames.

    Parameters
    ----------
    prediction, reference : ndarray, shape (n_frames, n_joints, 3)
    min_points : int, keyword-only
        Frames with fewer shared joints are NaN (three fix a similarity).

    Returns
    -------
    aligned : ndarray, shape (n_frames, n_joints, 3)
        ``scale * R @ p + t`` for every joint of the prediction.
    scale : ndarray, shape (n_frames,)
    rotation : ndarray, shape (n_frames, 3, 3)
    translation : ndarray, shape (n_frames, 3)
    """
    P = np.asarray(prediction, dtype=float)
    Q = np.asarray(reference, dtype=float)
    both = present(P) & present(Q)  # (F, J)
    n = both.sum(axis=1)
    w = both[..., None].astype(float)
    safe_n = np.maximum(n, 1)[:, None]
    P0, Q0 = np.where(both[..., None], P, 0.0), np.where(both[..., None], Q, 0.0)
    mu_p, mu_q = P0.sum(1) / safe_n, Q0.sum(1) / safe_n
    Pc, Qc = (P0 - mu_p[:, None]) * w, (Q0 - mu_q[:, None]) * w
    cov = np.einsum("fji,fjk->fik", Qc, Pc)  # sum_j q_j p_j^T, (F, 3, 3)
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    S = np.ones_like(D)
    S[:, 2] = sign
    R = np.einsum("fij,fj,fjk->fik", U, S, Vt)
    var_p = (Pc ** 2).sum(axis=(1, 2))
    ok = (n >= min_points) & (var_p > 0)
    scale = np.divide((D * S).sum(1), var_p, out=np.full(n.shape, np.nan), where=ok)
    t = mu_q - scale[:, None] * np.einsum("fij,fj->fi", R, mu_p)
    aligned = scale[:, None, None] * np.einsum("fik,fjk->fji", R, P) + t[:, None]
    aligned[~ok] = np.nan
    return aligned, scale, R, t


def joint_errors(prediction: ArrayLike, reference: ArrayLike, *, alignment: Alignment = "none") -> NDArray[np.float64]:
    """Euclidean error of every joint in every frame after an alignment.

    Parameters
    ----------
    prediction, reference : ndarray, shape (n_frames, 17, 3)
    alignment : {"none", "hip", "procrustes"}, keyword-only

    Returns
    -------
    ndarray, shape (n_frames, 17)
        In the input's unit; NaN where the joint is missing in either, or the
        alignment is undefined in that frame.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment is {alignment!r}; expected one of {', '.join(ALIGNMENTS)}")
    prediction = np.asarray(prediction, dtype=float)
    reference = np.asarray(reference, dtype=float)
    if prediction.shape != reference.shape:
        raise ValueError(f"prediction has shape {prediction.shape} but reference has {reference.shape}")
    if alignment == "hip":
        prediction = hip_align(prediction, reference)
    elif alignment == "procrustes":
        prediction = procrustes_align(prediction, reference)[0]
    return np.linalg.norm(prediction - reference, axis=-1)


def all_joint_errors(prediction: ArrayLike, reference: ArrayLike) -> dict[Alignment, NDArray[np.float64]]:
    """:func:`joint_errors` for every alignment: dict alignment -> (n_frames, 17)."""
    return {a: joint_errors(prediction, reference, alignment=a) for a in ALIGNMENTS}


def frame_means(errors: ArrayLike) -> NDArray[np.float64]:
    """Mean over joints per frame, NaN-aware.

    Parameters
    ----------
    errors : ndarray, shape (n_frames, n_joints)

    Returns
    -------
    ndarray, shape (n_frames,)
        NaN in frames without any joint.
    """
    errors = np.asarray(errors, dtype=float)
    ok = np.isfinite(errors)
    count = ok.sum(axis=-1)
    total = np.where(ok, errors, 0.0).sum(axis=-1)
    return np.divide(total, count, out=np.full(total.shape, np.nan), where=count > 0)


@overload
def nan_mean(values: ArrayLike, axis: None = None) -> float: ...
@overload
def nan_mean(values: ArrayLike, axis: int | tuple[int, ...]) -> float | NDArray[np.float64]: ...
def nan_mean(values: ArrayLike, axis: int | tuple[int, ...] | None = None) -> float | NDArray[np.float64]:
    """Mean of the finite values (NaN where there are none), without a RuntimeWarning."""
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values)
    count = ok.sum(axis=axis)
    total = np.where(ok, values, 0.0).sum(axis=axis)
    if np.ndim(total) == 0:
        return float(total / count) if count else float("nan")
    return np.divide(total, count, out=np.full(np.shape(total), np.nan), where=count > 0)


def summarise(errors: ArrayLike) -> tuple[float, int]:
    """The Eq. (7) scalar: per-frame joint mean, averaged over frames.

    Parameters
    ----------
    errors : ndarray, shape (n_frames, n_joints)

    Returns
    -------
    value : float
        NaN when no frame has a joint.
    n_frames : int
        Frames that entered the average.
    """
    per_frame = frame_means(errors)
    return nan_mean(per_frame), int(np.isfinite(per_frame).sum())


def mean_error(prediction: ArrayLike, reference: ArrayLike) -> float:
    """Mean per-joint error without alignment (Table 2 "Mean error")."""
    return summarise(joint_errors(prediction, reference, alignment="none"))[0]


def mpjpe(prediction: ArrayLike, reference: ArrayLike) -> float:
    """Mean per-joint error after aligning the mid-hips (Table 2 "MPJPE")."""
    return summarise(joint_errors(prediction, reference, alignment="hip"))[0]


def pa_mpjpe(prediction: ArrayLike, reference: ArrayLike) -> float:
    """Mean per-joint error after per-frame similarity Procrustes (Table 2 "PA-MPJPE")."""
    return summarise(joint_errors(prediction, reference, alignment="procrustes"))[0]
