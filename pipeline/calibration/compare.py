"""Two calibrations of one rig side by side, and each judged without a reference (``calibration compare``).

Per camera (cameras matched by name; by order when the two files share no name):

- focal length difference, % of A's (the mean of fx and fy), and principal
  point difference, px;
- the distortion difference as a displacement field: over a grid of the
  image, each pixel's ray by A's lens is put back into the image by B's lens
  through A's pinhole; the mean and max distance from the pixel, px. The
  pinhole differences are reported apart, so this is the lenses' own
  disagreement;
- rotation (deg) and centre (mm) differences after the similarity transform
  (rotation, translation, scale) that best maps B's world onto A's: the
  rotation is the chordal mean of the per-camera world rotations, then scale
  and translation by least squares on the camera centres;
- the alignment-free relative rotation of every camera pair (``R_j R_i^T``),
  A's against B's, deg.

With board footage (the same board views through every camera), each
calibration is also judged without a reference (DESIGN.md: another tool's
calibration is a peer, not the truth):

- board geometry: each corner triangulated from every camera that saw it, and
  every pair of corners of a frame compared with their distance on the
  board; the median absolute error, mm;
- held-out error: each camera's corners predicted by triangulating from the
  other cameras and projecting into it; the median distance to the detected
  corner, px.

Each calibration is scored with its own frame offsets: those in its
``[metadata] frame_offsets``, else, per camera, the whole-frame offset within
``max_offset`` that gives that camera the least held-out error.
"""
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import rotation_angle_deg
from sportspose.protocols.board import Board
from sportspose.protocols.errors import InputError

GRID_STEP_PX = 16.0


@dataclass(frozen=True)
class CameraDifference:
    """How camera ``name`` differs between calibrations A and B (B aligned to A's world)."""

    name: str
    focal_diff_pct: float
    principal_point_diff_px: float
    distortion_diff_mean_px: float
    distortion_diff_max_px: float
    rotation_diff_deg: float
    centre_diff_mm: float


@dataclass(frozen=True, eq=False)
class Comparison:
    """The per-camera differences, the pairs' relative rotations and the alignment.

    Attributes
    ----------
    cameras : tuple of CameraDifference
    pairs : tuple of (str, str, float)
        (camera i, camera j, difference of their relative rotation in deg).
    scale : float
        B's world scaled by this maps onto A's.
    matched_by : str
        "name" or "order".
    fields : dict of str -> ndarray, shape (ny, nx)
        Per camera, the distortion displacement (px) over the grid.
    grids : dict of str -> (ndarray, ndarray)
        Per camera, the grid's x and y pixel coordinates, shape (nx,), (ny,).
    """

    cameras: tuple[CameraDifference, ...]
    pairs: tuple[tuple[str, str, float], ...]
    scale: float
    matched_by: str
    fields: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    grids: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = field(default_factory=dict)


def match_cameras(a: CameraGroup, b: CameraGroup) -> tuple[list[tuple[Camera, Camera]], str]:
    """Camera pairs (A's, B's): by name, or by order when no name is shared and the counts agree."""
    common = [n for n in a.names if n in b.names]
    if common:
        missing = sorted((set(a.names) ^ set(b.names)))
        if missing:
            raise InputError(f"the calibrations do not hold the same cameras: {', '.join(missing)} in only one "
                             f"(A has {', '.join(a.names)}; B has {', '.join(b.names)})")
        return [(a[n], b[n]) for n in a.names], "name"
    if len(a) != len(b):
        raise InputError(f"the calibrations share no camera name and hold {len(a)} and {len(b)} cameras "
                         f"(A: {', '.join(a.names)}; B: {', '.join(b.names)})")
    return list(zip(a, b)), "order"


def distortion_field(a: Camera, b: Camera, *, step_px: float = GRID_STEP_PX,
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Displacement between A's and B's lens over the image, px.

    Each grid pixel u is undistorted by A's lens (the ray A assigns to it,
    ``x = A.undistort(u)``) and distorted again by B's lens through A's
    pinhole: ``|K_A D_B(x) - u|``, B's lens's disagreement with A's at that
    pixel. NaN where A's lens has no inverse (it folds back; see
    ``Camera.undistortable``).

    Returns
    -------
    xs : ndarray, shape (nx,)
    ys : ndarray, shape (ny,)
    field : ndarray, shape (ny, nx)
    """
    if tuple(a.size) != tuple(b.size):
        raise InputError(f"camera {a.name}: image sizes differ ({a.size[0]:g} x {a.size[1]:g} px in A, "
                         f"{b.size[0]:g} x {b.size[1]:g} px in B): not the same camera setting")
    w, h = float(a.size[0]), float(a.size[1])
    xs = np.linspace(0.0, w - 1.0, max(2, int(np.ceil(w / step_px)) + 1))
    ys = np.linspace(0.0, h - 1.0, max(2, int(np.ceil(h / step_px)) + 1))
    u = np.stack(np.meshgrid(xs, ys), axis=-1)                                  # (ny, nx, 2)
    xy = a.undistort(u)
    d = np.linalg.norm(b.replace(matrix=a.matrix).distort(xy) - u, axis=-1)
    d[~a.undistortable(u)] = np.nan
    return xs, ys, d


def align_similarity(a: CameraGroup | Sequence[Camera], b: CameraGroup | Sequence[Camera],
                     ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """The similarity ``x_A = s Q x_B + T`` that best maps B's world onto A's.

    ``Q`` is the chordal mean of ``R_A,i^T R_B,i`` over the cameras (camera i
    sees the same ray in both: ``R_B,i = R_A,i Q``); ``s`` and ``T`` by least
    squares on the camera centres given ``Q`` (``s`` = 1 for one camera).

    Returns
    -------
    s : float
    Q : ndarray, shape (3, 3)
    T : ndarray, shape (3,)
    """
    Ra = np.stack([c.R for c in a])
    Rb = np.stack([c.R for c in b])
    M = np.einsum("nji,njk->ik", Ra, Rb)                                        # sum R_A^T R_B
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    Ca = np.stack([c.center for c in a])
    Cb = np.stack([c.center for c in b]) @ Q.T
    ma, mb = Ca.mean(axis=0), Cb.mean(axis=0)
    den = float(np.sum((Cb - mb) ** 2))
    s = float(np.sum((Ca - ma) * (Cb - mb)) / den) if den > 1e-9 else 1.0
    return s, Q, ma - s * mb


def compare_calibrations(a: CameraGroup, b: CameraGroup, *, step_px: float = GRID_STEP_PX) -> Comparison:
    """Per-camera differences of B from A (see the module's docstring)."""
    pairs, how = match_cameras(a, b)
    ca, cb = [p[0] for p in pairs], [p[1] for p in pairs]
    s, Q, T = align_similarity(ca, cb)
    out, fields, grids = [], {}, {}
    for x, y in pairs:
        xs, ys, d = distortion_field(x, y, step_px=step_px)
        fields[x.name], grids[x.name] = d, (xs, ys)
        rot = float(rotation_angle_deg(x.R.T @ (y.R @ Q.T)))                      # A's rotation against B's, aligned
        centre = float(np.linalg.norm(x.center - (s * Q @ y.center + T)))
        fa, fb = float(np.mean(x.focal)), float(np.mean(y.focal))
        ok = np.isfinite(d)
        out.append(CameraDifference(
            name=x.name, focal_diff_pct=100.0 * (fb - fa) / fa,
            principal_point_diff_px=float(np.linalg.norm(y.principal_point - x.principal_point)),
            distortion_diff_mean_px=float(d[ok].mean()) if ok.any() else float("nan"),
            distortion_diff_max_px=float(d[ok].max()) if ok.any() else float("nan"),
            rotation_diff_deg=rot, centre_diff_mm=centre))
    rel = []
    for i in range(len(pairs)):
        for j in range(i + 1, len(pairs)):
            ra = ca[j].R @ ca[i].R.T
            rb = cb[j].R @ cb[i].R.T
            rel.append((ca[i].name, ca[j].name, float(rotation_angle_deg(ra.T @ rb))))
    return Comparison(cameras=tuple(out), pairs=tuple(rel), scale=s, matched_by=how, fields=fields, grids=grids)


# ---------------------------------------------------------------------------
# reference-free scores on board footage
@dataclass(frozen=True)
class BoardScore:
    """A calibration judged on board footage without a reference.

    Attributes
    ----------
    board_geometry_median_mm : float
        Median |triangulated corner-pair distance - the board's|, mm.
    heldout_median_px : float
        Median distance of each camera's corners from their prediction by the others, px (NaN with 2 cameras).
    frame_offsets : dict of str -> int
        The offsets applied (camera frame i + k = the others' frame i).
    offsets_from : str
        "metadata", "estimated" or "none (2 cameras)".
    n_pairs, n_heldout : int
        Corner pairs and held-out corners the medians are over.
    """

    board_geometry_median_mm: float
    heldout_median_px: float
    frame_offsets: dict[str, int]
    offsets_from: str
    n_pairs: int
    n_heldout: int


def shift_views(points: NDArray[np.float64], offsets: Sequence[int]) -> NDArray[np.float64]:
    """Camera c's row f + offsets[c] as its row f (NaN past the ends).

    Parameters
    ----------
    points : ndarray, shape (n_cams, n_frames, n_points, 2)

    Returns
    -------
    ndarray, shape (n_cams, n_frames, n_points, 2)
    """
    out = np.full_like(points, np.nan)
    n = points.shape[1]
    for c, o in enumerate(offsets):
        src = np.arange(n) + int(o)
        ok = (src >= 0) & (src < n)
        out[c, ok] = points[c, src[ok]]
    return out


def _heldout(cameras: CameraGroup, px: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per camera c, the distance of its corners from the projection of the others' triangulation.

    Parameters
    ----------
    px : ndarray, shape (n_frames, n_points, n_cams, 2)

    Returns
    -------
    ndarray, shape (n_cams, n_frames, n_points)
        px; NaN where c did not see the corner or fewer than two others did.
    """
    n_cams = px.shape[2]
    out = np.full((n_cams,) + px.shape[:2], np.nan)
    for c in range(n_cams):
        others = [k for k in range(n_cams) if k != c]
        sub = cameras.subset([cameras.names[k] for k in others])
        X = sub.triangulate(px[:, :, others])
        pred = cameras[c].project(X)
        out[c] = np.linalg.norm(pred - px[:, :, c], axis=-1)
    return out


def board_score(cameras: CameraGroup, points: NDArray[np.float64], names: Sequence[str], board: Board, *,
                offsets: Mapping[str, float] | None = None, max_offset: int = 2) -> BoardScore:
    """Board geometry and held-out error of one calibration on board detections.

    Parameters
    ----------
    cameras : CameraGroup
        Holds every camera of ``names``.
    points : ndarray, shape (n_cams, n_frames, n_points, 2)
        Detected corners of the footage, cameras in ``names`` order, NaN where unseen.
    offsets : mapping of str -> number, optional
        Frame offsets to apply (whole frames); default: estimated per camera
        within ``max_offset`` by the least held-out error.

    Returns
    -------
    BoardScore
    """
    missing = [n for n in names if n not in cameras.names]
    if missing:
        raise InputError(f"board footage camera {', '.join(missing)} is not in the calibration "
                         f"(it has {', '.join(cameras.names)})")
    if len(names) < 2:
        raise InputError(f"board scores need at least 2 cameras to triangulate; the footage has {len(names)}")
    group = cameras.subset(names)
    n_cams = len(names)
    if offsets is not None:
        bad = {k: v for k, v in offsets.items() if k in names and float(v) != round(float(v))}
        if bad:
            raise InputError(f"frame offsets {bad} are not whole frames; board scores shift whole frames")
        shift = [int(round(float(offsets.get(n, 0)))) for n in names]
        source = "metadata"
    elif n_cams < 3:                                # no camera can be held out: frames as they are
        shift, source = [0] * n_cams, "none (2 cameras)"
    else:
        shift = [0] * n_cams
        for c in range(n_cams):                     # each camera against the others as they are
            best, best_err = 0, np.inf
            for o in range(-max_offset, max_offset + 1):
                trial = list(shift)
                trial[c] = o
                err = _heldout(group, np.moveaxis(shift_views(points, trial), 0, 2))[c]
                med = float(np.nanmedian(err)) if np.isfinite(err).sum() >= 8 else np.inf
                if med < best_err - 1e-9 or (med == best_err and abs(o) < abs(best)):
                    best, best_err = o, med
            shift[c] = best
        source = "estimated"
    px = np.moveaxis(shift_views(points, shift), 0, 2)                         # (n_frames, n_points, n_cams, 2)
    X = group.triangulate(px)                                                  # (n_frames, n_points, 3)
    truth = board.points_3d
    iu, ju = np.triu_indices(truth.shape[0], k=1)
    d_true = np.linalg.norm(truth[iu] - truth[ju], axis=-1)
    d = np.linalg.norm(X[:, iu] - X[:, ju], axis=-1)
    err = np.abs(d - d_true[None])
    err = err[np.isfinite(err)]
    held = _heldout(group, px) if n_cams >= 3 else np.zeros(0)     # held-out error needs two others
    held = held[np.isfinite(held)]
    return BoardScore(board_geometry_median_mm=float(np.median(err)) if err.size else float("nan"),
                      heldout_median_px=float(np.median(held)) if held.size else float("nan"),
                      frame_offsets=dict(zip(names, shift)), offsets_from=source, n_pairs=int(err.size),
                      n_heldout=int(held.size))


def metadata_offsets(group: CameraGroup) -> dict[str, float] | None:
    """A calibration's ``[metadata] frame_offsets`` (camera -> frames), None when it has none."""
    raw = group.metadata.get("frame_offsets")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise InputError(f"calibration metadata frame_offsets is {raw!r} but expected a table camera = frames")
    out = {}
    for k, v in raw.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or abs(v) > 1000:
            raise InputError(f"calibration metadata frame_offsets.{k} is {v!r} but expected a number of frames")
        out[str(k)] = float(v)
    return out
