"""Synthetic views of a calibration board through a known camera, for tests and benchmarks of calibration.

:func:`render_board_view` renders what a :class:`~sportspose.pipeline.camera.Camera`
sees of the board at a known pose: for every (super-sampled) image pixel it undoes
the lens distortion, intersects the ray with the board plane, and samples the
sheet (:func:`sportspose.pipeline.calibration.board_print.board_image`), so the
result follows the camera model exactly; then blur and noise.
"""
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import map_coordinates

from sportspose.pipeline.calibration.board_print import board_image
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix
from sportspose.protocols.board import AnyBoard, Board, CharucoBoard, ChessBoard, default_board
from sportspose.protocols.errors import InputError

_F = NDArray[np.float64]  # shapes are in the docstrings


def lab_board(kind: Literal["aruco", "charuco", "chessboard"]) -> Board:
    """A board of each type sized for the synthetic 7-camera lab (about the paper's 800 x 550 mm).

    "aruco": the paper's six markers; "charuco": 7 x 5 squares of 100 mm with
    75 mm DICT_4X4_50 markers; "chessboard": 9 x 6 inner corners, 80 mm squares.
    """
    if kind == "charuco":
        return CharucoBoard(dictionary="DICT_4X4_50", squares_x=7, squares_y=5, square_length_mm=100.0,
                            marker_length_mm=75.0)
    if kind == "chessboard":
        return ChessBoard(inner_corners_x=9, inner_corners_y=6, square_length_mm=80.0)
    if kind == "aruco":
        return default_board()
    raise InputError(f"board kind is {kind!r} but expected 'aruco', 'charuco' or 'chessboard'")


def board_to_camera(camera: Camera, board_rotation: ArrayLike,
                    board_translation: ArrayLike) -> tuple[_F, _F]:
    """Board plane -> camera coordinates for a board pose in the world.

    Parameters
    ----------
    camera : Camera
    board_rotation : ndarray, shape (3,)
        Rodrigues vector, board -> world.
    board_translation : ndarray, shape (3,)
        Board origin in world, mm.

    Returns
    -------
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)
    """
    Rb = rodrigues_to_matrix(np.asarray(board_rotation, float))
    R = camera.R @ Rb
    t = camera.R @ np.asarray(board_translation, float) + camera.translation
    return R, t


def render_board_view(camera: Camera, board: AnyBoard, board_rotation: ArrayLike,
                      board_translation: ArrayLike, *, texture: NDArray[np.uint8] | None = None,
                      texture_px_per_mm: float = 1.5, background: int = 110, supersample: int = 3,
                      blur_sigma: float = 0.6, noise_sigma: float = 2.0, rng: np.random.Generator | None = None,
                      image: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
    """What ``camera`` sees of the board at a pose: an 8-bit grey image.

    Only the board's bounding box is rendered (the rest is ``background``);
    the pixel model is exact up to the sampling: distorted pixel -> normalised
    ray (the camera's own undistortion, interpolated from a 4 px grid) -> board
    plane -> sheet texture, averaged over ``supersample``^2 samples per pixel.

    Parameters
    ----------
    camera : Camera
    board : Board
    board_rotation, board_translation : ndarray, shape (3,)
        Board -> world pose (Rodrigues vector, mm).
    texture : ndarray, shape (h, w), optional
        :func:`board_image` at ``texture_px_per_mm``; made when omitted.
    background : int
        Grey level around the board.
    supersample : int
        Samples per pixel along each axis (anti-aliasing).
    blur_sigma : float
        Gaussian blur in pixels after sampling (optics); 0 for none.
    noise_sigma : float
        Gaussian noise in grey levels; 0 for none.
    rng : numpy.random.Generator, optional
        Needed when ``noise_sigma`` > 0 (seeded: reruns are identical).
    image : ndarray, shape (height, width), uint8, optional
        Draw into this image instead of a fresh background.

    Returns
    -------
    ndarray, shape (height, width), uint8
    """
    w, h = (int(v) for v in camera.size)
    out = np.full((h, w), background, np.float32) if image is None else image.astype(np.float32)
    if texture is None:
        texture = board_image(board, px_per_mm=texture_px_per_mm, white=235, black=25)
    R, t = board_to_camera(camera, board_rotation, board_translation)
    box = _board_bbox(camera, board, R, t, pad=4)
    if box is not None:
        x0, y0, x1, y1 = box
        s = int(supersample)
        us = x0 + (np.arange((x1 - x0) * s) + 0.5) / s - 0.5
        vs = y0 + (np.arange((y1 - y0) * s) + 0.5) / s - 0.5
        xn, yn = _undistorted_grid(camera, us, vs)
        # Ray (xn, yn, 1) meets the plane z_board = 0: [X, Y, 1] ~ H^-1 [xn, yn, 1], H = [r1 r2 t].
        Hinv = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
        den = Hinv[2, 0] * xn + Hinv[2, 1] * yn + Hinv[2, 2]
        X = (Hinv[0, 0] * xn + Hinv[0, 1] * yn + Hinv[0, 2]) / den
        Y = (Hinv[1, 0] * xn + Hinv[1, 1] * yn + Hinv[1, 2]) / den
        ppm = texture.shape[1] / board.size_mm[0]
        sx, sy = board.sheet_origin_mm                  # the sheet's top-left on the board plane
        mapx = ((X - sx) * ppm - 0.5).astype(np.float32)
        mapy = ((Y - sy) * ppm - 0.5).astype(np.float32)
        patch = cv2.remap(texture.astype(np.float32), mapx, mapy, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        inside = (patch >= 0) & (den > 0)
        base = cv2.resize(out[y0:y1, x0:x1], (patch.shape[1], patch.shape[0]), interpolation=cv2.INTER_NEAREST)
        patch = np.where(inside, patch, base)
        out[y0:y1, x0:x1] = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        if blur_sigma > 0:
            m = int(np.ceil(4 * blur_sigma))
            bx0, by0, bx1, by1 = max(x0 - m, 0), max(y0 - m, 0), min(x1 + m, w), min(y1 + m, h)
            out[by0:by1, bx0:bx1] = cv2.GaussianBlur(out[by0:by1, bx0:bx1], (0, 0), blur_sigma)
    if noise_sigma > 0:
        if rng is None:
            raise InputError("render_board_view: noise_sigma > 0 needs a seeded rng")
        out += rng.normal(0.0, noise_sigma, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _board_bbox(camera: Camera, board: AnyBoard, R: _F, t: _F, *,
                pad: int) -> tuple[int, int, int, int] | None:
    """Integer pixel box (x0, y0, x1, y1) around the board's image, or None if unseen."""
    W, H = board.size_mm
    s = np.linspace(0.0, 1.0, 41)
    edge = np.concatenate([np.stack([s * W, 0 * s], -1), np.stack([W + 0 * s, s * H], -1),
                           np.stack([s * W, H + 0 * s], -1), np.stack([0 * s, s * H], -1)])
    edge = edge + np.asarray(board.sheet_origin_mm, float)
    cam = np.column_stack([edge, np.zeros(len(edge))]) @ R.T + t
    if (cam[:, 2] <= 1.0).any():
        return None
    px = camera.distort(cam[:, :2] / cam[:, 2:3])
    w, h = camera.size
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - pad
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + pad
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, int(w)), min(y1, int(h))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return x0, y0, x1, y1


def _undistorted_grid(camera: Camera, us: _F, vs: _F, *, step: float = 4.0) -> tuple[_F, _F]:
    """Normalised coordinates of the pixel grid us x vs, shape (len(vs), len(us)) each.

    The camera's undistortion is computed on a coarse grid (``step`` px) and
    interpolated bilinearly in float64 (error ~1e-3 px for lens distortion).
    """
    gx = np.arange(us[0] - step, us[-1] + 2 * step, step)
    gy = np.arange(vs[0] - step, vs[-1] + 2 * step, step)
    grid = np.stack(np.meshgrid(gx, gy), axis=-1)
    norm = camera.undistort(grid)
    cu = (us - gx[0]) / step
    cv_ = (vs - gy[0]) / step
    coords = np.stack(np.meshgrid(cv_, cu, indexing="ij"))
    xn = map_coordinates(norm[..., 0], coords, order=1)
    yn = map_coordinates(norm[..., 1], coords, order=1)
    return xn, yn


def sample_board_poses(cameras: CameraGroup, board: AnyBoard, n_poses: int, *,
                       rng: np.random.Generator,
                       volume_mm: Sequence[tuple[float, float]] = ((-900, 900), (-900, 900), (400, 1900)),
                       max_tilt_deg: float = 40.0, min_views: int = 2) -> tuple[_F, _F]:
    """Random board poses facing the rig, for synthetic calibrations.

    Each pose puts the board centre uniformly in ``volume_mm`` and turns its
    printed face towards a random camera, tilted by up to ``max_tilt_deg`` and
    turned in-plane at random. Poses seen whole (all corners in the image,
    face towards the camera at < 75 deg) by fewer than ``min_views`` cameras are
    drawn again.

    Parameters
    ----------
    cameras : CameraGroup
    board : Board
    n_poses : int
    rng : numpy.random.Generator

    Returns
    -------
    rotations : ndarray, shape (n_poses, 3)
        Board -> world Rodrigues vectors.
    translations : ndarray, shape (n_poses, 3)
        Board origin in world, mm.
    """
    from scipy.spatial.transform import Rotation

    lo = np.array([v[0] for v in volume_mm], float)
    hi = np.array([v[1] for v in volume_mm], float)
    centers = cameras.centers
    rots: list[NDArray[np.float64]] = []
    trans: list[NDArray[np.float64]] = []
    for _ in range(100 * n_poses):
        if len(rots) == n_poses:
            break
        c = rng.uniform(lo, hi)
        face = centers[rng.integers(len(centers))] - c  # printed face normal = -z_board
        face /= np.linalg.norm(face)
        tilt = Rotation.from_rotvec(np.deg2rad(max_tilt_deg) * rng.uniform(0, 1) * _unit_perp(face, rng))
        z = -tilt.apply(face)
        x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
        x -= z * (x @ z)
        x /= np.linalg.norm(x)
        Rb = np.column_stack([x, np.cross(z, x), z])
        Rb = Rb @ Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)]).as_matrix()
        tb = c - Rb @ board.center_3d
        corners = board.points_3d @ Rb.T + tb
        seen = 0
        for cam in cameras:
            to_cam = cam.center - c
            cos = (-Rb[:, 2]) @ to_cam / np.linalg.norm(to_cam)
            if cos > np.cos(np.deg2rad(75)) and (cam.depth(corners) > 0).all() and cam.in_image(cam.project(corners), margin=5).all():
                seen += 1
        if seen >= min_views:
            rots.append(Rotation.from_matrix(Rb).as_rotvec())
            trans.append(tb)
    if len(rots) < n_poses:
        raise InputError(f"could not place {n_poses} board poses seen by >= {min_views} cameras")
    return np.array(rots), np.array(trans)


def _unit_perp(v: _F, rng: np.random.Generator) -> _F:
    a = rng.normal(size=3)
    a -= v * (a @ v)
    return a / np.linalg.norm(a)
