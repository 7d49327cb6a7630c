"""Extrinsics from scene points, Pose2Sim's "scene" method (``sportspose calibrate --scene-points FILE``).

Known 3D points of the capture volume (floor marks, the corners of a box, a
surveyed wand) and where each camera sees them give each camera's pose: first
by ``cv2.solvePnP`` (SQPnP, refined by Levenberg-Marquardt), with the
intrinsics fixed; then every camera pose and every point together in a bundle
adjustment, the points held near their measured places by a prior of
``point_sigma_mm`` (a measured point is as good as the tape that measured it),
so that the cameras agree with each other, not only each with the tape.

scene.toml (metres, world frame, Z up)::

    point_sigma_mm = 5.0                      # optional: how well the points are known, mm (default 5)
    [points]
    names = ["A", "B", "C", "D", "E"]         # optional labels
    xyz_m = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.8]]
    [pixels]                                  # per camera, one [x, y] per point (distorted image px); nan: unseen
    cam_01 = [[512.3, 700.1], [910.0, 698.2], [nan, nan], [480.5, 402.9], [700.0, 300.0]]

A camera needs at least 4 points it sees, not all on one line.
"""
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.protocols.errors import InputError, check_number
from sportspose.protocols.files import StrPath
from sportspose.protocols.tomlfile import get_key, read_toml

MAX_SCENE_POINTS = 10_000
MIN_SCENE_POINTS = 4


@dataclass(frozen=True, eq=False)
class ScenePoints:
    """Known points and their pixels.

    Attributes
    ----------
    points : ndarray, shape (n_points, 3)
        World coordinates, mm.
    pixels : dict of str -> ndarray, shape (n_points, 2)
        Per camera, distorted pixels, NaN where unseen.
    names : tuple of str
    point_sigma_mm : float
    """

    points: NDArray[np.float64]
    pixels: dict[str, NDArray[np.float64]]
    names: tuple[str, ...]
    point_sigma_mm: float = 5.0


@dataclass(frozen=True, eq=False)
class SceneCalibration:
    """Cameras posed from scene points, with what each rests on.

    Attributes
    ----------
    cameras : CameraGroup
        Translations in mm.
    points : ndarray, shape (n_points, 3)
        The points as adjusted, mm.
    n_points : dict of str -> int
    pnp_rms_px, rms_px : dict of str -> float
        Reprojection RMS after solvePnP alone and after the adjustment.
    point_shift_mm : ndarray, shape (n_points,)
        How far the adjustment moved each point from its measured place.
    """

    cameras: CameraGroup
    points: NDArray[np.float64]
    n_points: dict[str, int]
    pnp_rms_px: dict[str, float]
    rms_px: dict[str, float]
    point_shift_mm: NDArray[np.float64]


def load_scene_points(path: StrPath) -> ScenePoints:
    """Read scene.toml (see the module's docstring); InputError names the file, key and camera."""
    path = Path(path)
    data = read_toml(path, "scene points file")
    for key in data:
        if key not in ("points", "pixels", "point_sigma_mm"):
            raise InputError(f"{path}: key '{key}' is not a scene points key (points, pixels, point_sigma_mm)")
    table = get_key(data, "points", dict, source=path)
    xyz = _array(get_key(table, "xyz_m", list, source=path, where="points"), 3, "points.xyz_m", path,
                 allow_nan=False)
    n = xyz.shape[0]
    if n > MAX_SCENE_POINTS:
        raise InputError(f"{path}: points.xyz_m holds {n} points, more than {MAX_SCENE_POINTS}")
    if np.abs(xyz).max(initial=0.0) > 1000.0:
        raise InputError(f"{path}: points.xyz_m reaches {np.abs(xyz).max():g} m; scene points are in metres "
                         "(within 1 km of the origin)")
    names = get_key(table, "names", list, source=path, where="points", default=[f"p{i}" for i in range(n)])
    if len(names) != n or not all(isinstance(s, str) for s in names):
        raise InputError(f"{path}: points.names has {len(names)} entries but points.xyz_m has {n} points; "
                         "expected one name (a string) per point")
    pixels = get_key(data, "pixels", dict, source=path)
    if not pixels:
        raise InputError(f"{path}: [pixels] names no camera")
    out = {}
    for cam, rows in pixels.items():
        if not isinstance(rows, list):
            raise InputError(f"{path}: pixels.{cam} is not a list of [x, y]")
        px = _array(rows, 2, f"pixels.{cam}", path, allow_nan=True)
        if px.shape[0] != n:
            raise InputError(f"{path}: pixels.{cam} has {px.shape[0]} rows but there are {n} points; "
                             "expected one [x, y] per point ([nan, nan] where the camera does not see it)")
        if (np.abs(px[np.isfinite(px)]) > 1e5).any():
            raise InputError(f"{path}: pixels.{cam} holds a coordinate beyond 100000 px")
        out[str(cam)] = px
    sigma = check_number("key 'point_sigma_mm'", data.get("point_sigma_mm", 5.0), lo=0.0, lo_open=True, hi=1e4,
                         source=path)
    return ScenePoints(points=1000.0 * xyz, pixels=out, names=tuple(names), point_sigma_mm=float(sigma))


def _array(rows: list[Any], width: int, label: str, path: Path, *, allow_nan: bool) -> NDArray[np.float64]:
    """A list of ``width``-long rows of numbers as a float array; InputError with the shape received."""
    try:
        arr = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {label} is not a list of [{', '.join('xyz'[:width])}] numbers") from None
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(f"{path}: {label} has shape {arr.shape} but expected (n_points, {width})")
    if not allow_nan and not np.isfinite(arr).all():
        raise InputError(f"{path}: {label} holds a number that is not finite")
    if allow_nan and (np.isinf(arr).any() or (np.isnan(arr).any(axis=1) & ~np.isnan(arr).all(axis=1)).any()):
        raise InputError(f"{path}: {label} holds an infinite number or a half-missing [x, y]")
    return arr


def _check_points(name: str, X: NDArray[np.float64]) -> None:
    """A camera's points: at least 4, not all on one line."""
    if X.shape[0] < MIN_SCENE_POINTS:
        raise InputError(f"camera {name}: sees {X.shape[0]} scene points but a pose needs at least "
                         f"{MIN_SCENE_POINTS}")
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-6 * max(s[0], 1e-9):
        raise InputError(f"camera {name}: its {X.shape[0]} scene points lie on one line, which leaves its rotation "
                         "about that line free; give points off the line")


def calibrate_scene(scene: ScenePoints, intrinsics: CameraGroup, *, refine: bool = True) -> SceneCalibration:
    """Each camera's pose from the scene points by solvePnP, then all together in a bundle adjustment.

    Parameters
    ----------
    scene : ScenePoints
    intrinsics : CameraGroup
        K, distortion and size of every camera in ``scene.pixels`` (matched
        by name); held fixed.
    refine : bool
        Run the joint adjustment after PnP.

    Returns
    -------
    SceneCalibration
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    names = list(scene.pixels)
    missing = [n for n in names if n not in intrinsics.names]
    if missing:
        raise InputError(f"scene points name camera {', '.join(missing)} but the intrinsics have "
                         f"{', '.join(intrinsics.names)}")
    cams = [intrinsics[n] for n in names]
    X0 = scene.points
    seen = {n: np.isfinite(scene.pixels[n]).all(axis=1) for n in names}
    poses = np.zeros((len(names), 6))
    pnp_rms = {}
    for c, (name, cam) in enumerate(zip(names, cams)):
        m = seen[name]
        _check_points(name, X0[m])
        obj = X0[m].astype(np.float64).reshape(-1, 1, 3)
        img = scene.pixels[name][m].astype(np.float64).reshape(-1, 1, 2)
        D = np.asarray(cam.distortion, float)
        ok, rvec, tvec = cv2.solvePnP(obj, img, cam.matrix, D, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise InputError(f"camera {name}: solvePnP found no pose for its {int(m.sum())} scene points")
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, cam.matrix, D, rvec, tvec)
        poses[c] = np.concatenate([np.ravel(rvec), np.ravel(tvec)])
        posed = cam.replace(rotation=poses[c, :3], translation=poses[c, 3:])
        if (posed.depth(X0[m]) <= 0).any():
            raise InputError(f"camera {name}: solvePnP puts scene points behind the camera; check that the pixels "
                             "are listed in the order of points.xyz_m")
        pnp_rms[name] = _rms(posed.project(X0[m]) - scene.pixels[name][m])
    X = X0.copy()
    if refine:
        cam_i = np.concatenate([np.full(int(seen[n].sum()), c) for c, n in enumerate(names)])
        pt_i = np.concatenate([np.flatnonzero(seen[n]) for n in names])
        obs = np.concatenate([scene.pixels[n][seen[n]] for n in names])
        n_c, n_p = len(names), X0.shape[0]
        sigma = scene.point_sigma_mm

        def residuals(p: NDArray[np.float64]) -> NDArray[np.float64]:
            pose = p[:6 * n_c].reshape(n_c, 6)
            pts = p[6 * n_c:].reshape(n_p, 3)
            out = np.empty((cam_i.size, 2))
            for c, cam in enumerate(cams):
                m = cam_i == c
                out[m] = cam.replace(rotation=pose[c, :3], translation=pose[c, 3:]).project(pts[pt_i[m]])
            return np.concatenate([(out - obs).ravel(), ((pts - X0) / sigma).ravel()])

        sparsity = lil_matrix((2 * cam_i.size + 3 * n_p, 6 * n_c + 3 * n_p), dtype=int)
        rows = np.arange(cam_i.size)
        for k in range(6):
            sparsity[2 * rows, 6 * cam_i + k] = 1
            sparsity[2 * rows + 1, 6 * cam_i + k] = 1
        for k in range(3):
            sparsity[2 * rows, 6 * n_c + 3 * pt_i + k] = 1
            sparsity[2 * rows + 1, 6 * n_c + 3 * pt_i + k] = 1
            sparsity[2 * cam_i.size + 3 * np.arange(n_p) + k, 6 * n_c + 3 * np.arange(n_p) + k] = 1
        fit = least_squares(residuals, np.concatenate([poses.ravel(), X0.ravel()]), jac_sparsity=sparsity,
                            method="trf", x_scale="jac", loss="huber", f_scale=2.0, max_nfev=200)
        poses = fit.x[:6 * n_c].reshape(n_c, 6)
        X = fit.x[6 * n_c:].reshape(n_p, 3)
    final = [cam.replace(rotation=poses[c, :3], translation=poses[c, 3:]) for c, cam in enumerate(cams)]
    rms = {n: _rms(cam.project(X[seen[n]]) - scene.pixels[n][seen[n]]) for n, cam in zip(names, final)}
    group = CameraGroup(tuple(final), {"adjusted": bool(refine), "world": "scene points",
                                       "error": float(np.mean(list(rms.values()))),
                                       "source": "sportspose calibrate (scene points: solvePnP"
                                                 + (" + bundle adjustment, intrinsics fixed)" if refine else ")")})
    return SceneCalibration(cameras=group, points=X, n_points={n: int(seen[n].sum()) for n in names},
                            pnp_rms_px=pnp_rms, rms_px=rms, point_shift_mm=np.linalg.norm(X - X0, axis=1))


def _rms(d: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def scene_report(result: SceneCalibration) -> str:
    """Per camera the points, the RMS after PnP and after the adjustment; how far the points moved."""
    lines = ["scene points: camera poses by solvePnP, then a bundle adjustment with the intrinsics fixed",
             f"{'camera':<12} {'points':>6} {'pnp_rms_px':>10} {'rms_px':>8}"]
    for n in result.n_points:
        lines.append(f"{n:<12} {result.n_points[n]:>6d} {result.pnp_rms_px[n]:>10.3f} {result.rms_px[n]:>8.3f}")
    s = result.point_shift_mm
    lines.append(f"points moved from their measured places by median {np.median(s):.1f} mm, at most {s.max():.1f} mm")
    return "\n".join(lines) + "\n"

