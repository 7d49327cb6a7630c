"""2D keypoints from other tools, mapped to COCO-17: OpenPose JSON folders and COCO results JSON.

Both give ``(n_frames, n_cams, 17, 3)`` keypoints as keypoints2d.npz holds them
(x, y distorted pixels; confidence in [0, 1]; NaN x/y where nothing was
detected) and the camera names, ready for
:func:`sportspose.pipeline.io.arrays.save_keypoints2d`.

Where a frame holds several people, the one with the highest summed
confidence is kept (a single-subject lab), or, for JSON already associated
across cameras (Pose2Sim's ``pose-associated``: the people in the same order in
every camera), the one at a given index (``person=``). The ``*_people`` loaders
keep every person as well, NaN-padded to ``(n_frames, n_cams, max_people, 17, 3)``
(keypoints2d.npz's optional ``people``), for association across views.
"""
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.io.arrays import (
    MAX_ABS_PIXEL,
    MAX_PEOPLE,
    check_camera_names,
    check_every_camera_detected,
    validate_keypoints,
)
from sportspose.protocols.errors import InputError, check_finite, check_number
from sportspose.protocols.files import StrPath, read_utf8
from sportspose.protocols.skeleton import N_JOINTS

# Index in each layout of the COCO-17 joints, in COCO-17 order
# (nose, l/r eye, l/r ear, l/r shoulder, l/r elbow, l/r wrist, l/r hip, l/r knee, l/r ankle).
Layout = Literal["BODY_25", "BODY_25B", "COCO", "COCO-17"]
LAYOUTS: dict[Layout, tuple[int, ...]] = {
    # OpenPose BODY_25: 0 Nose 1 Neck 2-4 R arm 5-7 L arm 8 MidHip 9-11 R leg 12-14 L leg
    # 15 REye 16 LEye 17 REar 18 LEar 19-24 feet
    "BODY_25": (0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11),
    # OpenPose BODY_25B: the 17 COCO keypoints first, in COCO order, then neck, head top, feet.
    "BODY_25B": tuple(range(17)),
    # OpenPose COCO (18): as BODY_25 without MidHip: 8-10 R leg, 11-13 L leg, 14 REye 15 LEye 16 REar 17 LEar
    "COCO": (0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10),
    "COCO-17": tuple(range(17)),
}
_N_POINTS: dict[Layout, int] = {"BODY_25": 25, "BODY_25B": 25, "COCO": 18, "COCO-17": 17}
# A JSON file of a frame, or of a camera's results, is far below this; more is not keypoints.
MAX_JSON_BYTES = 512 * 2**20
# COCO results list only the images with a detection. Frames that no camera lists (nobody
# seen by any camera) may be this many times those listed, plus a slack, before an image
# id is taken for an error rather than a long empty trial.
MAX_UNLISTED_RATIO = 4
UNLISTED_SLACK = 10_000
_NONE = object()


def _layout(layout: Layout | None, n_points: int, where: StrPath) -> Layout:
    if layout is None:
        guesses: dict[int, Layout] = {18: "COCO", 17: "COCO-17"}
        guess = guesses.get(n_points)
        if guess is None:
            raise InputError(f"{where}: {n_points} keypoints per person; name the layout "
                             f"(one of {', '.join(LAYOUTS)}; 25 may be BODY_25 or BODY_25B)")
        layout = guess
    if layout not in LAYOUTS:
        raise InputError(f"layout is {layout!r} but expected one of {', '.join(LAYOUTS)}")
    if n_points != _N_POINTS[layout]:
        raise InputError(f"{where}: {n_points} keypoints per person but layout {layout} has {_N_POINTS[layout]}")
    return layout


def _numbers(values: object, where: StrPath, what: str) -> NDArray[np.float64]:
    """A JSON list of numbers as a float array; InputError for anything else (strings, nulls, lists)."""
    if not isinstance(values, list):
        raise InputError(f"{where}: {what} is {_short(values)} but expected a list of numbers")
    bad = next((v for v in values if isinstance(v, bool) or not isinstance(v, (int, float))), _NONE)
    if bad is not _NONE:
        raise InputError(f"{where}: {what} holds {_short(bad)} ({type(bad).__name__}) but expected numbers")
    return np.array(values, dtype=float)


def _to_coco17(flat: ArrayLike, layout: Layout | None, where: StrPath) -> tuple[NDArray[np.float64], Layout]:
    """(n_people, 3 * n_points) -> (n_people, 17, 3) with NaN x/y where confidence is 0."""
    people = np.asarray(flat, dtype=float)
    if people.ndim != 2 or people.shape[1] % 3:
        raise InputError(f"{where}: keypoints are not x, y, confidence triplets "
                         f"({people.shape[-1] if people.ndim else 0} numbers per person)")
    people = people.reshape(people.shape[0], -1, 3)
    layout = _layout(layout, people.shape[1], where)
    out = people[:, list(LAYOUTS[layout])]
    check_finite("keypoint x, y (px)", out[..., :2], limit=MAX_ABS_PIXEL, source=where, allow_nan=False)
    conf = out[..., 2]
    if not ((conf >= 0) & (conf <= 1)).all():
        raise InputError(f"{where}: keypoint confidence must lie in [0, 1] but ranges over "
                         f"[{conf.min():.3g}, {conf.max():.3g}]")
    missing = ~(out[..., 2] > 0)
    out[..., :2][missing] = np.nan
    out[..., 2][missing] = 0.0
    return out, layout


def _best_person(people: NDArray[np.float64]) -> NDArray[np.float64]:
    """The person (17, 3) with the highest summed confidence, or all-missing."""
    if people.shape[0] == 0:
        empty = np.full((N_JOINTS, 3), np.nan)
        empty[:, 2] = 0.0
        return empty
    return people[np.argmax(people[..., 2].sum(axis=1))]


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _refuse_constant(name: str) -> NoReturn:
    raise ValueError(f"{name} is not a number JSON allows")


def _read_json(path: StrPath, what: str) -> Any:
    """Parse a UTF-8 JSON file; InputError names it when it is missing, too big, not UTF-8 or not JSON."""
    text = read_utf8(path, what, max_bytes=MAX_JSON_BYTES, kind="JSON")
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply to hold keypoints") from None
    except ValueError as exc:  # json.JSONDecodeError, NaN / Infinity
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _openpose_frame(path: Path, layout: Layout | None,
                    person: int | None = None) -> tuple[NDArray[np.float64], Layout | None]:
    """The people of one OpenPose ``*_keypoints.json`` as (n_people, 17, 3), and the layout.

    ``person``: only the entry at that index of ``people`` (none where the file lists fewer).
    """
    data = _read_json(path, "OpenPose JSON file")
    people = data.get("people") if isinstance(data, dict) else None
    if not isinstance(people, list):
        raise InputError(f"{path}: 'people' is {_short(people)}, not a list (not OpenPose JSON)")
    if len(people) > MAX_PEOPLE:
        raise InputError(f"{path}: 'people' lists {len(people)} people but at most {MAX_PEOPLE} per view are kept")
    flat = []
    for i, p in enumerate(people):
        if person is not None and i != person:
            continue
        if not isinstance(p, dict):
            raise InputError(f"{path}: people[{i}] is {_short(p)}, not an object")
        values = _numbers(p.get("pose_keypoints_2d", []), path, f"people[{i}].pose_keypoints_2d")
        if values.size:
            flat.append(values)
    if not flat:
        return np.zeros((0, N_JOINTS, 3)), layout
    lengths = sorted({v.size for v in flat})
    if len(lengths) > 1:
        raise InputError(f"{path}: people have different numbers of keypoint values ({', '.join(map(str, lengths))})")
    return _to_coco17(np.stack(flat), layout, path)


def _pad_people(per_frame: list[list[NDArray[np.float64]]], where: str) -> NDArray[np.float64]:
    """Per camera, per frame (n_people, 17, 3) -> (n_frames, n_cams, max_people, 17, 3), NaN-padded."""
    n_frames, n_cams = len(per_frame[0]), len(per_frame)
    most = max((p.shape[0] for cam in per_frame for p in cam), default=0)
    if most > MAX_PEOPLE:
        raise InputError(f"{where}: a frame lists {most} people but at most {MAX_PEOPLE} per view are kept")
    out = np.full((n_frames, n_cams, max(most, 1), N_JOINTS, 3), np.nan)
    out[..., 2] = 0.0
    for c, cam in enumerate(per_frame):
        for f, p in enumerate(cam):
            out[f, c, :p.shape[0]] = p
    return out


def _openpose_people(folders: Mapping[str, StrPath] | Iterable[StrPath], layout: Layout | None,
                     person: int | None) -> tuple[list[list[NDArray[np.float64]]], tuple[str, ...]]:
    """Per camera, per frame, the people of each file as (n_people, 17, 3)."""
    by_camera: Mapping[str, StrPath] = folders if isinstance(folders, dict) else {Path(f).name: f for f in folders}
    if not by_camera:
        raise InputError("no OpenPose folders given")
    if person is not None and (isinstance(person, bool) or not isinstance(person, int) or person < 0):
        raise InputError(f"person is {person!r} but expected an index >= 0 into each file's 'people'")
    check_camera_names(list(by_camera))
    per_cam = []
    for cam, folder in by_camera.items():
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"OpenPose folder for camera {cam!r} not found: {folder}")
        files = sorted(folder.glob("*_keypoints.json")) or sorted(folder.glob("*.json"))
        if not files:
            raise InputError(f"{folder}: no OpenPose *_keypoints.json files for camera {cam!r}")
        frames = []
        for f in files:
            coco, layout = _openpose_frame(f, layout, person)
            frames.append(coco)
        per_cam.append(frames)
    counts = {cam: len(k) for cam, k in zip(by_camera, per_cam)}
    if len(set(counts.values())) > 1:
        raise InputError("cameras are frame-synchronised but their OpenPose folders hold different numbers "
                         "of frames: " + ", ".join(f"{c} {n}" for c, n in counts.items()))
    return per_cam, tuple(by_camera)


def load_openpose(folders: Mapping[str, StrPath] | Iterable[StrPath], *, layout: Layout | None = None,
                  person: int | None = None) -> tuple[NDArray[np.float64], tuple[str, ...]]:
    """Read OpenPose ``--write_json`` folders, one per camera.

    Parameters
    ----------
    folders : dict of str to path, or sequence of paths
        Camera name -> folder of ``*_keypoints.json`` (one file per frame,
        frames in sorted file-name order). A sequence uses each folder's name
        as the camera name.
    layout : {"BODY_25", "BODY_25B", "COCO", "COCO-17"}, optional
        The model's keypoint layout; inferred for 18 (COCO) and 17 points,
        required for 25 (BODY_25 and BODY_25B both have 25).
    person : int, optional
        Keep the person at this index of each file's ``people`` (associated
        JSON); missing where a file lists fewer, or that entry has no
        keypoints. Default: the most confident person of each file.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : tuple of str
    """
    per_cam, cameras = _openpose_people(folders, layout, person)
    keypoints = np.stack([np.stack([_best_person(p) for p in frames]) for frames in per_cam], axis=1)
    keypoints = validate_keypoints(keypoints, source="OpenPose JSON")
    why = (f"person {person} is beyond every file's 'people' or has no keypoints in any" if person is not None
           else "no file lists a person with keypoints")
    _check_detected(keypoints, folders, why)
    return keypoints, cameras


def _check_detected(keypoints: NDArray[np.float64], folders: Mapping[str, StrPath] | Iterable[StrPath],
                    why: str) -> None:
    by_camera = folders if isinstance(folders, dict) else {Path(f).name: f for f in folders}
    check_every_camera_detected(keypoints, list(by_camera), sources=[Path(f) for f in by_camera.values()], why=why)


def load_openpose_people(folders: Mapping[str, StrPath] | Iterable[StrPath], *, layout: Layout | None = None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """Read OpenPose folders as :func:`load_openpose`, keeping every person of each file.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        The most confident person of each file.
    people : ndarray, shape (n_frames, n_cams, max_people, 17, 3)
        Every person, in the file's order, NaN-padded (confidence 0).
    cameras : tuple of str
    """
    per_cam, cameras = _openpose_people(folders, layout, None)
    keypoints = np.stack([np.stack([_best_person(p) for p in frames]) for frames in per_cam], axis=1)
    keypoints = validate_keypoints(keypoints, source="OpenPose JSON")
    _check_detected(keypoints, folders, "no file lists a person with keypoints")
    return keypoints, _pad_people(per_cam, "OpenPose JSON"), cameras


def _coco_results(path: StrPath, layout: Layout,
                  first_image_id: int) -> dict[int, list[tuple[float, NDArray[np.float64]]]]:
    """{frame: [(score, (17, 3) pose), ...]} of one results file, every person of each image in file order."""
    data = _read_json(path, "COCO results file")
    if not isinstance(data, list):
        raise InputError(f"{path}: expected a list of results (COCO keypoint-results format), got "
                         f"{type(data).__name__}")
    found: dict[int, list[tuple[float, NDArray[np.float64]]]] = {}
    for i, res in enumerate(data):
        if not isinstance(res, dict) or "image_id" not in res or "keypoints" not in res:
            raise InputError(f"{path}: result {i} lacks 'image_id' or 'keypoints'")
        image_id = res["image_id"]
        if isinstance(image_id, bool) or not isinstance(image_id, int):
            raise InputError(f"{path}: result {i} has image_id {_short(image_id)} but expected an integer")
        frame = image_id - first_image_id
        if frame < 0:
            raise InputError(f"{path}: image_id {image_id} is before first_image_id {first_image_id}")
        coco, _ = _to_coco17(_numbers(res["keypoints"], path, f"result {i} keypoints")[None], layout, path)
        score = res.get("score", None)
        if score is None:
            score = float(coco[0, :, 2].sum())
        elif isinstance(score, bool) or not isinstance(score, (int, float)) or not np.isfinite(score):
            raise InputError(f"{path}: result {i} has score {_short(score)} but expected a finite number")
        listed = found.setdefault(frame, [])
        if len(listed) == MAX_PEOPLE:
            raise InputError(f"{path}: image_id {image_id} lists more than {MAX_PEOPLE} people; "
                             f"at most {MAX_PEOPLE} per view are kept")
        listed.append((float(score), coco[0]))
    return found


def load_coco_results(files: Mapping[str, StrPath], *, layout: Layout = "COCO-17", first_image_id: int = 0,
                      n_frames: int | None = None) -> tuple[NDArray[np.float64], tuple[str, ...]]:
    """Read COCO keypoint-results JSON files, one per camera.

    Parameters
    ----------
    files : dict of str to path
        Camera name -> results file: a list of ``{"image_id", "keypoints":
        [x, y, v] * n, "score"}`` (the format of COCO's detection results).
    layout : str
        Keypoint layout of ``keypoints`` (COCO results are COCO-17).
    first_image_id : int
        The image id of frame 0; frame i is image ``first_image_id + i``.
    n_frames : int, optional
        Default: up to the highest image id of any camera. Frames no camera
        lists may be at most ``MAX_UNLISTED_RATIO`` times the listed ones (plus
        ``UNLISTED_SLACK``): an image id of 10^12 is refused, not allocated.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        The best-scoring person of each image; frames without a result are
        missing (NaN x/y, confidence 0).
    cameras : tuple of str
    """
    keypoints, _, cameras = load_coco_results_people(files, layout=layout, first_image_id=first_image_id,
                                                     n_frames=n_frames)
    return keypoints, cameras


def load_coco_results_people(files: Mapping[str, StrPath], *, layout: Layout = "COCO-17", first_image_id: int = 0,
                             n_frames: int | None = None
                             ) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """Read COCO results as :func:`load_coco_results`, keeping every person of each image.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        The best-scoring person of each image.
    people : ndarray, shape (n_frames, n_cams, max_people, 17, 3)
        Every person of each image, in the file's order, NaN-padded (confidence 0).
    cameras : tuple of str
    """
    if not files:
        raise InputError("no COCO results files given")
    check_camera_names(list(files))
    per_cam = {cam: _coco_results(path, layout, first_image_id) for cam, path in files.items()}
    listed = set().union(*(b.keys() for b in per_cam.values()))
    if not listed:
        raise InputError("no results in any COCO results file: " + ", ".join(map(str, files.values())))
    last = max(listed)
    bound = MAX_UNLISTED_RATIO * len(listed) + UNLISTED_SLACK
    if last + 1 > bound and n_frames is None:
        cam = next(c for c, b in per_cam.items() if last in b)
        raise InputError(f"{files[cam]}: image_id {last + first_image_id} makes {last + 1} frames from "
                         f"first_image_id {first_image_id}, but the files list images for only {len(listed)} "
                         f"of them (at most {bound} frames are read); check --first-image-id")
    n = last + 1 if n_frames is None else check_number("n_frames", n_frames, lo=1, integer=True)
    keypoints = np.full((n, len(files), N_JOINTS, 3), np.nan)
    keypoints[..., 2] = 0.0
    most = max((len(v) for found in per_cam.values() for f, v in found.items() if f < n), default=1)
    people = np.full((n, len(files), most, N_JOINTS, 3), np.nan)
    people[..., 2] = 0.0
    for c, found in enumerate(per_cam.values()):
        for frame, poses in found.items():
            if frame < n:
                keypoints[frame, c] = max(poses, key=lambda sp: sp[0])[1]   # the first of equal scores
                people[frame, c, :len(poses)] = np.stack([pose for _, pose in poses])
    keypoints = validate_keypoints(keypoints, source="COCO results")
    check_every_camera_detected(keypoints, list(files), sources=list(files.values()),
                                why="its results file lists no result for these frames (an empty list?)")
    return keypoints, people, tuple(files)
