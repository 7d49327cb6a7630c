"""Aligning joint protocols (paper Sec. 5.2, Eq. 2-6).

Each markerless joint J is expressed in a local frame of three markers,
``A w + M1 = J`` with ``A = [v1/|v1|, v2/|v2|, v3/|v3|]``, ``v1 = M2 - M1``,
``v2 = M3 - M1``, ``v3 = v1 x v2`` (Eq. 2-4). One ``w`` per joint is fitted by
least squares over every frame of every calibration trial (Eq. 5) and then maps
the markers of evaluation trials to reference joints (Eq. 6).

A fit can fail as a value: a :class:`JointFit` with ``reason`` set (a marker
that is missing, a triplet that is collinear, too few frames), never an
exception in the maths.
"""
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.markerset import Triplet
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

# Smallest sine of the angle between v1 and v2 for a usable frame (about 3 deg):
# below it v3 and the frame's orientation are dominated by marker noise.
MIN_SINE = 0.05
MIN_FRAMES = 10
# An automatic third marker must give a usable frame in at least this share of
# the frames where M1, M2 and the joint are seen, so that a marker seen in a
# handful of frames cannot win with a small residual.
MIN_COVERAGE = 0.5

# A joint's triplet as chosen: three markers, or the two nearest with no usable third (a failed
# automatic choice), or None (too few candidates).
ChosenTriplet = tuple[str, str, str | None] | None
TripletChoice = Literal["fixed", "auto"]
# (triplet, how it was chosen, why it cannot be fitted or None, the missing marker or None)
_Choice = tuple[ChosenTriplet, TripletChoice, str | None, str | None]
_F = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CalibrationTrial:
    """One calibration trial, synchronised: row ``t`` of both arrays is the same instant.

    markers : ndarray, shape (n_frames, n_markers, 3), mm, NaN gaps
    labels : tuple of str, length n_markers
    joints : ndarray, shape (n_frames, 17, 3), markerless joints, mm
    """

    name: str
    markers: NDArray[np.float64]
    labels: tuple[str, ...]
    joints: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class JointFit:
    """The fitted local-frame weights of one joint, or why there are none.

    ``w`` is NaN and ``reason`` says why when the fit failed. ``fit_rms_mm`` is
    the root mean square 3D residual over the ``n_frames`` calibration frames
    used; ``loto_rms_mm`` the same for leave-one-trial-out predictions (NaN with
    fewer than two calibration trials). ``choice`` is ``"fixed"`` (from
    markerset.toml) or ``"auto"``.
    """

    joint: str
    triplet: ChosenTriplet
    w: NDArray[np.float64]
    fit_rms_mm: float
    n_frames: int
    loto_rms_mm: float = float("nan")
    choice: TripletChoice = "fixed"
    reason: str | None = None
    missing_marker: str | None = None

    @property
    def ok(self) -> bool:
        return self.reason is None


@dataclass(frozen=True, eq=False)
class ProtocolFit:
    """Weights for all 17 joints; see :func:`fit_protocol`."""

    joints: tuple[JointFit, ...] = field(default_factory=tuple)
    trials: tuple[str, ...] = field(default_factory=tuple)

    @property
    def weights(self) -> NDArray[np.float64]:
        """ndarray, shape (17, 3): NaN rows for joints whose fit failed."""
        return np.stack([j.w for j in self.joints])

    @property
    def failures(self) -> tuple[JointFit, ...]:
        return tuple(j for j in self.joints if not j.ok)

    def map(self, markers: ArrayLike, labels: Sequence[str], *, source: StrPath | None = None) -> NDArray[np.float64]:
        """Reference joints from markers (Eq. 6).

        Parameters
        ----------
        markers : ndarray, shape (n_frames, n_markers, 3)
        labels : sequence of str, length n_markers
        source : str or Path, optional
            The marker file, named when a triplet marker is missing.

        Returns
        -------
        ndarray, shape (n_frames, 17, 3)
            NaN for joints whose fit failed and where a marker is missing.
        """
        markers = np.asarray(markers, dtype=float)
        index = {lab: i for i, lab in enumerate(labels)}
        out = np.full((markers.shape[0], N_JOINTS, 3), np.nan)
        fitted = [j for j in self.joints if j.ok]
        if not fitted:
            return out
        triplets = [cast(Triplet, jf.triplet) for jf in fitted]  # a fit that succeeded has its three markers
        for jf, triplet in zip(fitted, triplets):
            for m in triplet:
                if m not in index:
                    where = f"{source}: " if source is not None else ""
                    raise InputError(f"{where}marker {m!r} of the {jf.joint} triplet "
                                     f"({', '.join(triplet)}) is not in the file")
        tri = np.array([[index[m] for m in triplet] for triplet in triplets])  # (k, 3)
        cols = [JOINT_NAMES.index(jf.joint) for jf in fitted]
        A = local_frames(markers[:, tri[:, 0]], markers[:, tri[:, 1]], markers[:, tri[:, 2]])
        w = np.stack([jf.w for jf in fitted])
        out[:, cols] = map_joints(A, markers[:, tri[:, 0]], w)
        return out


def local_frames(m1: ArrayLike, m2: ArrayLike, m3: ArrayLike, *, min_sine: float = MIN_SINE) -> NDArray[np.float64]:
    """The local basis A of Eq. (2) and (4).

    Parameters
    ----------
    m1, m2, m3 : ndarray, shape (..., 3)
    min_sine : float, keyword-only
        Frames where ``|v1 x v2| < min_sine |v1| |v2|`` (markers close to
        collinear) are degenerate.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Columns ``v1/|v1|``, ``v2/|v2|``, ``v3/|v3|``; NaN where a marker is
        missing or the triplet is degenerate. As in the paper, ``v3`` is the
        cross product of the unnormalised ``v1``, ``v2`` (its unit vector is the
        same either way) and ``v2`` is not orthogonalised against ``v1``, so A is
        a general, non-orthogonal basis.
    """
    m1, m2, m3 = np.broadcast_arrays(*(np.asarray(m, dtype=float) for m in (m1, m2, m3)))
    v1, v2 = m2 - m1, m3 - m1
    v3 = np.cross(v1, v2)
    n1, n2, n3 = (np.linalg.norm(v, axis=-1, keepdims=True) for v in (v1, v2, v3))
    good = (n3 >= min_sine * n1 * n2) & (n1 > 0) & (n2 > 0)  # False where NaN
    safe = lambda v, n: np.divide(v, n, out=np.full(v.shape, np.nan), where=good)  # noqa: E731
    return np.stack([safe(v1, n1), safe(v2, n2), safe(v3, n3)], axis=-1)


def map_joints(A: NDArray[np.float64], m1: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (6): ``A w + M1``.

    Parameters
    ----------
    A : ndarray, shape (..., 3, 3)
    m1 : ndarray, shape (..., 3)
    w : ndarray, shape (..., 3), broadcast against the frames

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return np.einsum("...ij,...j->...i", A, w) + m1


def solve_weights(A: ArrayLike, m1: ArrayLike,
                  joints: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Least-squares weights of Eq. (5), batched, over frames where all is finite.

    Parameters
    ----------
    A : ndarray, shape (..., n_frames, 3, 3)
    m1 : ndarray, shape (..., n_frames, 3)
    joints : ndarray, shape (..., n_frames, 3)

    Returns
    -------
    w : ndarray, shape (..., 3)
        NaN where the normal equations are singular (no usable frame).
    rms : ndarray, shape (...)
        Root mean square 3D residual, mm.
    n : ndarray of int, shape (...)
        Frames used.
    """
    A, m1, joints = (np.asarray(x, dtype=float) for x in (A, m1, joints))
    batch = np.broadcast_shapes(A.shape[:-2], m1.shape[:-1], joints.shape[:-1])
    A = np.broadcast_to(A, batch + (3, 3))
    m1, joints = np.broadcast_to(m1, batch + (3,)), np.broadcast_to(joints, batch + (3,))
    ok = np.isfinite(A).all(axis=(-2, -1)) & np.isfinite(m1).all(-1) & np.isfinite(joints).all(-1)
    A0 = np.where(ok[..., None, None], A, 0.0)
    b = np.where(ok[..., None], joints - m1, 0.0)
    # Stacking the frames' 3x3 blocks: A^T A = sum_t A_t^T A_t, A^T b = sum_t A_t^T b_t.
    AtA = np.einsum("...nij,...nik->...jk", A0, A0)
    Atb = np.einsum("...nij,...ni->...j", A0, b)
    n = ok.sum(axis=-1)
    solvable = (n > 0) & (np.abs(np.linalg.det(AtA)) > 1e-12)
    eye = np.broadcast_to(np.eye(3), AtA.shape)
    w = np.linalg.solve(np.where(solvable[..., None, None], AtA, eye), Atb[..., None])[..., 0]
    w = np.where(solvable[..., None], w, np.nan)
    resid = np.einsum("...nij,...j->...ni", A0, np.nan_to_num(w)) - b
    sq = np.where(ok, (resid ** 2).sum(-1), 0.0).sum(-1)
    rms = np.sqrt(np.divide(sq, n, out=np.full(sq.shape, np.nan), where=solvable))
    return w, rms, n


def fit_protocol(trials: Iterable[CalibrationTrial], *, triplets: Mapping[str, Triplet] | None = None,
                 candidates: Sequence[str] | None = None, min_sine: float = MIN_SINE,
                 min_frames: int = MIN_FRAMES) -> ProtocolFit:
    """Fit the joint-protocol weights of one subject (Eq. 5) over all calibration trials.

    Parameters
    ----------
    trials : sequence of CalibrationTrial
    triplets : mapping of joint name to (M1, M2, M3), optional
        Fixed triplets (markerset.toml); other joints get one chosen
        automatically: the two markers closest to the joint (median distance
        over all frames), then the third that leaves the smallest fit residual.
    candidates : sequence of str, optional
        Markers the automatic choice may use (default: all present in every trial).
    min_sine : float, keyword-only
        Degeneracy threshold of :func:`local_frames`.
    min_frames : int, keyword-only
        Fewest usable frames for a fit.

    Returns
    -------
    ProtocolFit
        One :class:`JointFit` per COCO-17 joint, in order; failures carry a reason.
    """
    trials = tuple(trials)
    if not trials:
        raise InputError("no calibration trials: the joint-protocol fit needs at least one trial "
                         "of kind 'calibration' with markers")
    triplets = dict(triplets or {})
    common = [lab for lab in trials[0].labels if all(lab in t.labels for t in trials[1:])]
    pool = {lab: np.concatenate([t.markers[:, t.labels.index(lab)] for t in trials]) for lab in common}
    joints = np.concatenate([np.asarray(t.joints, dtype=float) for t in trials])  # (N, 17, 3)
    trial_id = np.concatenate([np.full(len(t.joints), i) for i, t in enumerate(trials)])
    cand = [m for m in (candidates if candidates is not None else common) if m in pool]

    chosen: dict[str, _Choice] = {}
    for j, name in enumerate(JOINT_NAMES):
        if name in triplets:
            chosen[name] = _check_fixed(name, triplets[name], trials)
        else:
            chosen[name] = _choose_triplet(name, joints[:, j], pool, cand, min_sine=min_sine,
                                           min_frames=min_frames)

    fits = []
    for j, name in enumerate(JOINT_NAMES):
        tri, choice, reason, missing = chosen[name]
        nan3 = np.full(3, np.nan)
        if reason is not None:
            fits.append(JointFit(name, tri, nan3, float("nan"), 0, choice=choice, reason=reason,
                                 missing_marker=missing))
            continue
        tri = cast(Triplet, tri)  # a choice without a reason has its three markers
        A = local_frames(pool[tri[0]], pool[tri[1]], pool[tri[2]], min_sine=min_sine)
        w, rms, n = solve_weights(A, pool[tri[0]], joints[:, j])
        if n < min_frames or not np.isfinite(w).all():
            why = _why_unusable(name, tri, pool, joints[:, j], min_sine, int(n), min_frames)
            fits.append(JointFit(name, tri, nan3, float("nan"), int(n), choice=choice, reason=why))
            continue
        loto = _leave_one_trial_out(A, pool[tri[0]], joints[:, j], trial_id, len(trials))
        fits.append(JointFit(name, tri, w, float(rms), int(n), loto, choice))
    return ProtocolFit(tuple(fits), tuple(t.name for t in trials))


def _check_fixed(joint: str, triplet: Triplet, trials: Sequence[CalibrationTrial]) -> _Choice:
    fixed = cast(Triplet, tuple(triplet))  # a list from a caller becomes the tuple a JointFit holds
    for t in trials:
        for m in triplet:
            if m not in t.labels:
                return (fixed, "fixed",
                        f"marker {m!r} of the {joint} triplet is missing from calibration trial {t.name}", m)
    return fixed, "fixed", None, None


def _choose_triplet(joint: str, target: _F, pool: Mapping[str, _F], cand: Sequence[str], *,
                    min_sine: float, min_frames: int) -> _Choice:
    """(triplet, "auto", reason or None, None) for one joint; target (N, 3)."""
    if len(cand) < 3:
        return None, "auto", f"{joint}: fewer than three candidate markers ({len(cand)})", None
    X = np.stack([pool[m] for m in cand], axis=1)  # (N, K, 3)
    dist = np.linalg.norm(X - target[:, None], axis=-1)  # (N, K)
    seen = np.isfinite(dist)
    count = seen.sum(axis=0)
    usable = count >= min_frames
    if usable.sum() < 3:
        return None, "auto", (f"{joint}: fewer than three markers are seen together with the joint "
                              f"in {min_frames} or more calibration frames"), None
    # Median distance without nanmedian's all-NaN warning: NaN sorts last.
    srt = np.sort(np.where(seen, dist, np.inf), axis=0)
    med = np.take_along_axis(srt, np.maximum((count - 1) // 2, 0)[None], axis=0)[0]
    med = np.where(usable, med, np.inf)
    first, second = np.argsort(med, kind="stable")[:2]
    m1, m2 = cand[first], cand[second]
    rest = [k for k in range(len(cand)) if k not in (first, second) and usable[k]]
    base = np.isfinite(pool[m1]).all(-1) & np.isfinite(pool[m2]).all(-1) & np.isfinite(target).all(-1)
    A = local_frames(pool[m1][None], pool[m2][None], X[:, rest].transpose(1, 0, 2), min_sine=min_sine)
    w, rms, n = solve_weights(A, pool[m1][None], target[None])
    need = max(min_frames, int(np.ceil(MIN_COVERAGE * base.sum())))
    score = np.where((n >= need) & np.isfinite(rms), rms, np.inf)
    if not np.isfinite(score).any():
        return ((m1, m2, None), "auto",
                f"{joint}: no third marker gives a non-degenerate frame with {m1} and {m2} "
                f"(collinear or missing) in {need} or more calibration frames", None)
    return (m1, m2, cand[rest[int(np.argmin(score))]]), "auto", None, None


def _why_unusable(joint: str, tri: Triplet, pool: Mapping[str, _F], target: _F, min_sine: float, n: int,
                  min_frames: int) -> str:
    seen = np.isfinite(target).all(-1)
    for m in tri:
        seen &= np.isfinite(pool[m]).all(-1)
    if seen.sum() < min_frames:
        return (f"{joint} triplet {', '.join(tri)}: markers and joint are seen together in only "
                f"{int(seen.sum())} calibration frames (need {min_frames})")
    return (f"{joint} triplet {', '.join(tri)}: degenerate (markers collinear, sine of the angle "
            f"below {min_sine:g}) in all but {n} of {int(seen.sum())} frames where they are seen "
            f"(need {min_frames})")


def _leave_one_trial_out(A: _F, m1: _F, target: _F, trial_id: NDArray[np.int64], n_trials: int) -> float:
    """Pooled RMS of each trial's residuals under weights fitted on the other trials."""
    if n_trials < 2:
        return float("nan")
    held = trial_id[None, :] == np.arange(n_trials)[:, None]  # (T, N)
    # Fit on the other trials: blank out the held-out frames, batched over trials.
    A_train = np.where(held[..., None, None], np.nan, A[None])
    w, _, n = solve_weights(A_train, m1[None], target[None])
    pred = map_joints(A[None], m1[None], w[:, None])  # (T, N, 3)
    err2 = ((pred - target[None]) ** 2).sum(-1)
    use = held & np.isfinite(err2) & (n[:, None] > 0)
    if not use.any():
        return float("nan")
    return float(np.sqrt(np.where(use, err2, 0.0).sum() / use.sum()))
