"""ArUco board detection per camera: images or video frames -> marker corners, sub-pixel.

Detections of one camera over frames are a dense array (n_frames, n_points, 2)
of distorted pixel coordinates in :attr:`Board.points_3d` order, NaN where a
marker was not found, so that a whole rig is (n_cams, n_frames, n_points, 2)
with frames simultaneous by index (FORMATS.md, "Calibration inputs").
"""
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sportspose.protocols.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
REFINEMENTS = {"subpix": "CORNER_REFINE_SUBPIX", "contour": "CORNER_REFINE_CONTOUR",
               "apriltag": "CORNER_REFINE_APRILTAG", "none": "CORNER_REFINE_NONE"}


def make_detector(board, *, refine="subpix", window_px=5):
    """A ``cv2.aruco.ArucoDetector`` for the board's dictionary.

    Parameters
    ----------
    refine : {"subpix", "contour", "apriltag", "none"}
        Corner refinement; "subpix" runs ``cornerSubPix`` on each corner.
    window_px : int
        Half-size of the refinement window, px.
    """
    if refine not in REFINEMENTS:
        raise InputError(f"refine is {refine!r} but expected one of {', '.join(REFINEMENTS)}")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, REFINEMENTS[refine])
    params.cornerRefinementWinSize = int(window_px)
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    return cv2.aruco.ArucoDetector(board.aruco_dictionary(), params)


def detect_board(image, board, *, detector=None):
    """Corners of the board's markers in one image.

    Parameters
    ----------
    image : ndarray, shape (h, w) or (h, w, 3), uint8
    board : Board
    detector : cv2.aruco.ArucoDetector, optional
        From :func:`make_detector`; made when omitted.

    Returns
    -------
    ndarray, shape (n_points, 2)
        Pixels in ``board.points_3d`` order; NaN for markers not found (or found
        twice, which a board with unique ids cannot produce).
    """
    if detector is None:
        detector = make_detector(board)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = detector.detectMarkers(image)
    out = np.full((board.n_points, 2), np.nan)
    if ids is None or len(ids) == 0:
        return out
    ids = np.asarray(ids).ravel()
    index = {mid: i for i, mid in enumerate(board.ids)}
    unique, counts = np.unique(ids, return_counts=True)
    once = set(unique[counts == 1].tolist())
    for mid, c in zip(ids.tolist(), corners):
        if mid in index and mid in once:
            k = index[mid]
            out[4 * k:4 * k + 4] = np.asarray(c, float).reshape(4, 2)
    return out


@dataclass(frozen=True, eq=False)
class BoardObservations:
    """Board corners seen by every camera of a rig over simultaneous frames.

    Attributes
    ----------
    names : tuple of str, length n_cams
    sizes : tuple of (width, height), length n_cams
        Image size of each camera, px.
    points : ndarray, shape (n_cams, n_frames, n_points, 2)
        Distorted pixels, NaN where not seen.
    frame_numbers : ndarray, shape (n_frames,)
        Source frame index of each row (``every`` k-th frame of the inputs).
    """

    names: tuple
    sizes: tuple
    points: np.ndarray
    frame_numbers: np.ndarray

    @property
    def n_cams(self):
        return self.points.shape[0]

    @property
    def n_frames(self):
        return self.points.shape[1]

    @property
    def seen(self):
        """True where a corner was detected, shape (n_cams, n_frames, n_points)."""
        return np.isfinite(self.points).all(axis=-1)


def camera_frames(path, *, every=1):
    """Grey frames of one camera input: a video file or a folder of images.

    Parameters
    ----------
    path : path
        Video (anything OpenCV opens) or a folder whose images, in sorted
        file-name order, are the frames.
    every : int
        Keep frames 0, every, 2 * every, ...

    Yields
    ------
    (int, ndarray of shape (h, w), uint8)
        Source frame index and image.
    """
    path = Path(path)
    if every < 1:
        raise InputError(f"every is {every} but must be >= 1")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        for i in range(0, len(files), every):
            img = cv2.imread(str(files[i]), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f"{files[i]}: not a readable image")
            yield i, img
        return
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: unreadable video (OpenCV cannot open it)")
        i = 0
        got_any = False
        while True:
            ok = cap.grab()
            if not ok:
                break
            if i % every == 0:
                ok, frame = cap.retrieve()
                if not ok or frame is None:
                    raise InputError(f"{path}: unreadable video (frame {i} cannot be decoded)")
                got_any = True
                yield i, frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            i += 1
        if not got_any:
            raise InputError(f"{path}: unreadable video (no frame could be decoded)")
    finally:
        cap.release()


def detect_inputs(paths, board, *, every=1, refine="subpix", progress=True):
    """Detect the board in every camera input (one video or image folder per camera).

    Cameras are named by the file or folder name without extension. Frames are
    simultaneous by index; a camera with fewer frames has NaN for the rest.

    Returns
    -------
    BoardObservations
    """
    from tqdm import tqdm

    paths = [Path(p) for p in paths]
    names = [p.name.split(".")[0] if p.is_file() else p.name for p in paths]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"camera inputs must have distinct names; {', '.join(dup)} appear more than once")
    detector = make_detector(board, refine=refine)
    per_cam, sizes, numbers = [], [], {}
    for name, path in zip(names, paths):
        rows, size = [], None
        frames = camera_frames(path, every=every)
        for i, img in tqdm(frames, desc=f"detect {name}", unit="frame", disable=None if progress else True):
            h, w = img.shape[:2]
            if size is None:
                size = (float(w), float(h))
            elif size != (float(w), float(h)):
                raise InputError(f"{path}: frame {i} is {w}x{h} px but earlier frames are {size[0]:g}x{size[1]:g}")
            rows.append(detect_board(img, board, detector=detector))
            numbers[len(rows) - 1] = i
        per_cam.append(np.array(rows).reshape(len(rows), board.n_points, 2))
        sizes.append(size)
    n = max(len(p) for p in per_cam)
    points = np.full((len(paths), n, board.n_points, 2), np.nan)
    for c, p in enumerate(per_cam):
        points[c, :len(p)] = p
    return BoardObservations(names=tuple(names), sizes=tuple(sizes), points=points,
                             frame_numbers=np.array([numbers[k] for k in range(n)]))
