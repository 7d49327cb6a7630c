"""Seeded fuzz of every loader through the command that reads it (issue 14).

A valid file of each kind (session, calibration, marker set, board TOML,
keypoints and poses3d npz, C3D, OpenPose and COCO JSON) is mutated: truncated,
bytes flipped or inserted, values changed in type, set to NaN / inf / huge,
tables nested, names made path-like. Each mutated copy goes through the
command(s) that read it, and every run must end either

- with exit 0 and outputs that read back with finite numbers (NaN is "missing"
  and allowed, an infinity is not), or
- with exit 2 and exactly one ``error:`` line on stderr, no traceback,

and must leave the input tree byte for byte as it was.

Every case has its own seed; a failure prints it with the line that reruns
exactly that case::

    SPORTSPOSE_FUZZ_SEED=<seed> SPORTSPOSE_FUZZ_CASES=1 pytest tests/test_fuzz_inputs.py -k <kind>

``SPORTSPOSE_FUZZ_CASES=N`` runs N cases per kind (more coverage, longer);
the default keeps the whole file under 60 s on a 2-core machine.
"""
import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import struct
import time
import traceback
from pathlib import Path

import numpy as np
import pytest

from sportspose.qa.cli import main

BASE_SEED = int(os.environ.get("SPORTSPOSE_FUZZ_SEED", "14000"))
CASES = os.environ.get("SPORTSPOSE_FUZZ_CASES")
# (cases, seconds at most) per kind: the QA runs draw a report (about 2 s each), the others are quick. The
# budget only cuts a run short after MIN_CASES, so a loaded machine runs fewer cases but never fails for time.
MIN_CASES = 2
PLAN = {"session": (12, 8), "calibration": (16, 7), "markerset": (3, 10), "board": (25, 3),
        "keypoints": (14, 7), "poses3d": (5, 7), "c3d": (4, 12), "openpose": (25, 3), "coco": (25, 3),
        # issue 26: bombs run in a child under rlimits; names must be refused; coverage must never PASS;
        # a link inside --out must never be written through
        "calib_pkl": (5, 6), "opencv_yaml": (6, 6), "names": (10, 4), "coverage": (3, 10), "out_links": (5, 6)}
# The kinds whose every case is hostile: exit 0 is a failure (names), or exit 0 must not say PASS (coverage).
STRICT = {"names"}
BOUNDED = {"calib_pkl", "opencv_yaml"}        # run in a child process: peak RSS and CPU time are judged

SPECIAL_NUMBERS = ["nan", "inf", "-inf", "1e308", "-1e308", "9223372036854775807", "-9223372036854775808",
                   "0", "-1", "1e-320", "0.5"]
SPECIAL_VALUES = SPECIAL_NUMBERS + ['"text"', '""', "true", "false", "[]", "[1, 2]", "[[[[1.0]]]]", "{a = 1}",
                                    '"../../outside"', '"/abs/path"', '"a\\u0000b"', '"\\u202etxt.exe"',
                                    "1979-05-27T07:32:00Z", '"' + "x" * 300 + '"']


# -- the valid inputs -----------------------------------------------------------

@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A small synthetic session, its poses3d, an OpenPose folder, a COCO file and a board TOML."""
    from sportspose.qa.synth import write_session

    root = tmp_path_factory.mktemp("fuzz_base")
    session = write_session(root / "session", seed=3, activities=("jump",), n_frames=30)
    (session / "ground_truth.npz").unlink()
    assert main(["reconstruct", str(session), "--trial", "jump_01", "--out", str(root / "rec"), "--no-progress"]) == 0
    extra = root / "extra"
    extra.mkdir()
    shutil.copy(root / "rec" / "jump_01" / "poses3d.npz", extra / "poses3d.npz")
    with np.load(session / "trials" / "jump_01" / "keypoints2d.npz", allow_pickle=False) as z:
        kp = z["keypoints"][:, :2]                                   # 30 frames, 2 cameras
    for c in range(2):
        folder = extra / "openpose" / f"cam_0{c + 1}"
        folder.mkdir(parents=True)
        for f in range(kp.shape[0]):
            flat = np.where(np.isfinite(kp[f, c]), kp[f, c], 0.0).ravel().round(3).tolist()
            (folder / f"jump_{f:012d}_keypoints.json").write_text(json.dumps(
                {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": flat}]}))
    results = [{"image_id": f, "category_id": 1, "score": 0.9,
                "keypoints": np.where(np.isfinite(kp[f, 0]), kp[f, 0], 0.0).ravel().round(3).tolist()}
               for f in range(kp.shape[0])]
    (extra / "coco.json").write_text(json.dumps(results))
    from sportspose.protocols.board import default_board
    shutil.copy(default_board().source, extra / "board.toml")
    return root


# -- mutations ------------------------------------------------------------------

def mutate_bytes(data, rng):
    """Truncate, flip, insert or zero bytes; returns (bytes, description)."""
    n = len(data)
    op = rng.choice(["truncate", "flip", "insert", "zero", "empty"])
    if op == "empty" or n == 0:
        return b"", "emptied"
    if op == "truncate":
        at = int(rng.integers(0, n))
        return data[:at], f"truncated to {at} of {n} bytes"
    if op == "flip":
        out = bytearray(data)
        where = rng.integers(0, n, int(rng.integers(1, 9)))
        for i in where:
            out[i] ^= int(rng.integers(1, 256))
        return bytes(out), f"flipped bytes at {sorted(where.tolist())}"
    if op == "insert":
        at, k = int(rng.integers(0, n)), int(rng.integers(1, 64))
        return data[:at] + rng.bytes(k) + data[at:], f"inserted {k} random bytes at {at}"
    at, k = int(rng.integers(0, n)), int(rng.integers(1, 512))
    return data[:at] + bytes(min(k, n - at)) + data[at + k:], f"zeroed {k} bytes at {at}"


_ASSIGNMENT = re.compile(r"^(\s*[\w\"\-.]+\s*=\s*)(.+)$", re.M)
_NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d+)?(e[-+]?\d+)?(?![\w.])")


def mutate_toml(text, rng):
    """A value's type or size changed, a table nested or added, a line dropped, or bytes broken."""
    op = rng.choice(["value", "number", "nest", "drop", "duplicate", "bytes"])
    lines = list(_ASSIGNMENT.finditer(text))
    if op == "value" and lines:
        m = lines[int(rng.integers(len(lines)))]
        new = str(rng.choice(SPECIAL_VALUES))
        return text[:m.start(2)] + new + text[m.end(2):], f"value of '{m.group(1).strip()}' -> {new}"
    numbers = list(_NUMBER.finditer(text))
    if op == "number" and numbers:
        m = numbers[int(rng.integers(len(numbers)))]
        new = str(rng.choice(SPECIAL_NUMBERS))
        return text[:m.start()] + new + text[m.end():], f"number {m.group()} at {m.start()} -> {new}"
    if op == "nest":
        headers = [m for m in re.finditer(r"^\[\[?([^\]]+)\]\]?$", text, re.M)]
        if headers and rng.random() < 0.5:
            m = headers[int(rng.integers(len(headers)))]
            return text[:m.end()] + "\n[" + m.group(1) + ".nested.deeper]\nx = 1\n" + text[m.end():], \
                f"nested a table under [{m.group(1)}]"
        return text + "\n[extra.table]\nkey = [1, {a = 2}]\n", "appended a nested table"
    if op in ("drop", "duplicate") and lines:
        m = lines[int(rng.integers(len(lines)))]
        if op == "drop":
            return text[:m.start()] + text[m.end():], f"dropped '{m.group(1).strip()}'"
        return text[:m.end()] + "\n" + m.group(0) + text[m.end():], f"duplicated '{m.group(1).strip()}'"
    data, what = mutate_bytes(text.encode(), rng)
    return data, what


def _random_value(rng):
    pool = [None, "x", "../../up", 1e308, -1, 0, [], {}, [1, 2], True, 10**30, [[[]]], {"a": [None]}, -1e-300]
    return pool[int(rng.integers(len(pool)))]


def mutate_json(data, rng):
    """Replace a random node, delete a key, write NaN, or break the bytes."""
    op = rng.choice(["node", "node", "delete", "nan", "bytes"])
    if op == "bytes":
        return mutate_bytes(json.dumps(data).encode(), rng)
    paths = []

    def walk(node, path):
        paths.append(path)
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, path + (k,))
        elif isinstance(node, list):
            for i, v in enumerate(node[:60]):
                walk(v, path + (i,))
    walk(data, ())
    path = paths[int(rng.integers(len(paths)))]
    data = json.loads(json.dumps(data))
    if not path:
        new = _random_value(rng)
        return json.dumps(new).encode(), f"whole document -> {new!r}"
    parent = data
    for k in path[:-1]:
        parent = parent[k]
    if op == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
        return json.dumps(data).encode(), f"deleted {list(path)}"
    if op == "nan":
        parent[path[-1]] = "__NAN__"
        return json.dumps(data).replace('"__NAN__"', str(rng.choice(["NaN", "Infinity", "-Infinity"]))).encode(), \
            f"{list(path)} -> a NaN/Infinity literal"
    new = _random_value(rng)
    parent[path[-1]] = new
    return json.dumps(data).encode(), f"{list(path)} -> {new!r}"


def mutate_npz(path, rng):
    """Change one array's values, dtype or shape, drop or add a key, or break the zip's bytes."""
    op = rng.choice(["values", "dtype", "shape", "drop", "add", "scalar", "bytes", "bytes"])
    if op == "bytes":
        data, what = mutate_bytes(path.read_bytes(), rng)
        path.write_bytes(data)
        return what
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    key = sorted(arrays)[int(rng.integers(len(arrays)))]
    a = arrays[key]
    if op == "values" and a.dtype.kind == "f" and a.size:
        a = a.copy()
        idx = rng.integers(0, a.size, int(rng.integers(1, max(2, a.size // 3))))
        value = float(rng.choice([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e6, -5.0, 2.0]))
        a.flat[idx] = value
        what = f"{key}: {idx.size} values -> {value}"
    elif op == "dtype":
        kind = str(rng.choice(["bool", "int8", "float16", "complex128", "U3", "object"]))
        try:
            with np.errstate(invalid="ignore", over="ignore"):   # NaN cast to int: whatever it gives is the test
                a = np.array(a, dtype=object) if kind == "object" else a.astype(kind)
        except ValueError:                                      # names as numbers: keep them as objects
            a, kind = np.array(a, dtype=object), "object"
        what = f"{key}: dtype -> {kind}"
    elif op == "shape" and a.size:
        a = a.reshape(-1) if rng.random() < 0.5 else np.moveaxis(a, 0, -1) if a.ndim > 1 else a[None]
        what = f"{key}: shape -> {a.shape}"
    elif op == "drop":
        del arrays[key]
        what = f"dropped {key}"
        a = None
    elif op == "add":
        arrays["extra"] = rng.normal(size=(3, 2))
        what = "added key 'extra'"
    else:
        a = np.array(rng.choice([np.nan, -1.0, 0.0, 1e308]))
        what = f"{key} -> the scalar {float(a)}"
    if a is not None:
        arrays[key] = a
    np.savez(path, **arrays, allow_pickle=True)     # object arrays are written pickled: the loaders must refuse them
    return what


def mutate_c3d(path, rng):
    """Break the header, the parameters or the data of a C3D, or write hostile values with ezc3d."""
    op = rng.choice(["header", "parameters", "data", "values", "rate", "labels"])
    raw = path.read_bytes()
    if op in ("header", "parameters", "data"):
        lo, hi = {"header": (0, 512), "parameters": (512, 512 * int(raw[0] or 2) + 2048),
                  "data": (2048, len(raw))}[op]
        hi = min(hi, len(raw))
        out = bytearray(raw)
        where = rng.integers(lo, max(lo + 1, hi), int(rng.integers(1, 6)))
        for i in where:
            out[min(i, len(out) - 1)] ^= int(rng.integers(1, 256))
        if rng.random() < 0.3:
            out = out[:int(rng.integers(0, len(out)))]
        path.write_bytes(bytes(out))
        return f"{op}: flipped bytes at {sorted(where.tolist())}"
    import ezc3d

    c3d = ezc3d.c3d(str(path))
    if op == "values":
        pts = c3d["data"]["points"]
        value = float(rng.choice([np.nan, np.inf, 1e30, -1e12, 0.0]))
        idx = rng.integers(0, pts[:3].size, int(rng.integers(1, 200)))
        flat = pts[:3].reshape(-1)
        flat[idx] = value
        pts[:3] = flat.reshape(pts[:3].shape)
        c3d["data"]["points"] = pts
        what = f"{idx.size} coordinates -> {value}"
    elif op == "rate":
        # ezc3d aborts the process writing a rate of 0, so a placeholder is written and then patched.
        value = float(rng.choice([0.0, -90.0, np.nan, np.inf, 1e30, 45.0]))
        c3d["parameters"]["POINT"]["RATE"]["value"] = [12345.0]
        c3d.write(str(path))
        raw = path.read_bytes()
        placeholder = struct.pack("<f", 12345.0)
        assert placeholder in raw
        path.write_bytes(raw.replace(placeholder, struct.pack("<f", value)))
        return f"POINT:RATE -> {value}"
    else:
        labels = list(c3d["parameters"]["POINT"]["LABELS"]["value"])
        i = int(rng.integers(len(labels)))
        labels[i] = str(rng.choice(["", "A:B:C", labels[0], "x" * 30, "\t"]))
        c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
        what = f"label {i} -> {labels[i]!r}"
    c3d.write(str(path))
    return what


# -- issue 26: bombs, names, coverage, links ----------------------------------------

def hostile_pickle(rng):
    """A calib.pkl that is small and claims or expands to gigabytes (or a valid one, mutated)."""
    import pickle
    import struct as _struct

    op = rng.choice(["shared", "memo", "deep", "wide_shared", "valid_mutated"])
    if op == "shared":
        levels, fan = int(rng.integers(24, 90)), int(rng.integers(2, 5))
        x = [1.0]
        for _ in range(levels):
            x = [x] * fan
        return pickle.dumps({"cam_01": {"f": x, "c": [1.0, 2.0], "R": [0.0, 0.0, 0.0], "T": [0, 0, 1]}},
                            protocol=int(rng.integers(2, 6))), f"{levels} levels of {fan} shared references"
    if op == "memo":
        idx = int(rng.integers(2**20, 2**32 - 1))
        return (pickle.PROTO + b"\x04" + pickle.EMPTY_LIST + pickle.LONG_BINPUT + _struct.pack("<I", idx)
                + pickle.STOP), f"memo index {idx}"
    if op == "deep":
        n = int(rng.integers(33, 480))
        return (pickle.PROTO + b"\x02" + pickle.EMPTY_LIST * n + pickle.APPEND * (n - 1) + pickle.STOP,
                f"lists nested {n} deep")
    if op == "wide_shared":
        row = np.zeros(int(rng.integers(100, 1000)))
        k = int(rng.integers(10_000, 60_000))
        data = pickle.dumps({"cam_01": {"f": [row] * k, "c": [1.0, 2.0], "R": [0.0, 0.0, 0.0], "T": [0, 0, 1]}},
                            protocol=4)
        return data, f"one array of {row.size} referenced {k} times"
    cams = {f"cam_0{i}": {"f": [1000.0, 1000.0], "c": [960.0, 600.0], "k": [0.0] * 5, "R": [0.1 * i, 0.0, 0.0],
                          "T": [0.0, 0.0, 3.0], "size": [1920, 1200]} for i in range(1, 4)}
    data, what = mutate_bytes(pickle.dumps(cams, protocol=int(rng.integers(0, 6))), rng)
    return data, f"a valid calib.pkl, {what}"


_YAML_OK = ("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [ 1000., 0., 960., 0., 1000., 600., 0., 0., 1. ]\n"
            "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
            "   data: [ 0., 0., 0., 0., 0. ]\nimage_width: 1920\nimage_height: 1200\n")


def hostile_yaml(rng):
    """An OpenCV YAML / XML calibration that claims huge matrices, nests deep, or holds binary (name, bytes, what)."""
    op = rng.choice(["rows", "cols", "sizes", "dt", "deep", "deep_block", "binary", "xml_claim", "xml_deep", "bytes"])
    big = str(int(rng.choice([10**5, 10**6, 10**9, 2**31 - 1, 10**12])))
    if op in ("rows", "cols"):
        return "c.yml", _YAML_OK.replace(f"{op}: 3", f"{op}: {big}", 1).encode(), f"{op}: {big}"
    if op == "sizes":
        dims = ", ".join(str(int(v)) for v in rng.integers(200, 5000, int(rng.integers(2, 5))))
        text = _YAML_HEAD + f"camera_matrix: !!opencv-nd-matrix\n   sizes: [ {dims} ]\n   dt: d\n   data: [ 1. ]\n"
        return "c.yml", text.encode(), f"sizes [{dims}]"
    if op == "dt":
        dt = f"{int(rng.integers(5, 10**9))}{rng.choice(list('ucwsifd'))}"
        return "c.yml", _YAML_OK.replace("dt: d", f'dt: "{dt}"', 1).encode(), f"dt {dt}"
    if op == "deep":
        n = int(rng.integers(17, 450))
        opener = str(rng.choice(["[", "{a: "]))
        closer = "]" if opener == "[" else "}"
        return "c.yml", (_YAML_HEAD + "K: " + opener * n + closer * n + "\n").encode(), f"{opener!r} nested {n} deep"
    if op == "deep_block":
        n = int(rng.integers(17, 40))
        text = _YAML_HEAD + "".join(" " * i + f"k{i}:\n" for i in range(n)) + " " * n + "v: 1\n"
        return "c.yml", text.encode(), f"block maps nested {n} deep"
    if op == "binary":
        return "c.yml", rng.bytes(int(rng.integers(16, 900))), "random bytes"
    if op == "xml_claim":
        text = ('<?xml version="1.0"?>\n<opencv_storage>\n<K type_id="opencv-matrix"><rows>3</rows>'
                f"<cols>{big}</cols><dt>d</dt><data>1.</data></K>\n</opencv_storage>\n")
        return "c.xml", text.encode(), f"XML cols {big}"
    if op == "xml_deep":
        n = int(rng.integers(17, 100))
        return "c.xml", ('<?xml version="1.0"?>\n<opencv_storage>' + "<a>" * n + "</a>" * n
                         + "</opencv_storage>\n").encode(), f"XML nested {n} deep"
    data, what = mutate_bytes(_YAML_OK.encode(), rng)
    return "c.yml", data, f"a valid YAML, {what}"


_YAML_HEAD = "%YAML:1.0\n---\n"


def hostile_name(rng, others):
    """A trial name that fails on some operating system, or collides with ``others`` ignoring case."""
    op = rng.choice(["reserved", "trailing", "space", "long", "case"])
    if op == "reserved":
        base = str(rng.choice(["CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                               *(f"LPT{i}" for i in range(1, 10))]))
        base = "".join(c.lower() if rng.random() < 0.5 else c for c in base)
        return base + str(rng.choice(["", ".txt", ".trial", ".a.b"]))
    if op == "trailing":
        return "jump" + str(rng.choice([".", "..", ". "]))
    if op == "space":
        ch = str(rng.choice(["\u00a0", "\u2007", "\u202f", "\u3000", "\u2002", "\u200a", "\u200b", "\ufeff"]))
        return "jump" + ch + "01"
    if op == "long":
        unit = str(rng.choice(["\U0001f3be", "\u8df3", "\u00e9", "\U0001f600"]))
        return unit * (256 // len(unit.encode()) + int(rng.integers(1, 40)))
    other = str(rng.choice(sorted(others)))
    flipped = "".join(c.upper() if c.islower() else c.lower() for c in other)
    return flipped if flipped != other else other.upper()


def mutate_names(session, rng):
    text = (session / "session.toml").read_text(encoding="utf-8")
    names = re.findall(r'^name = "([^"]+)"', text, re.M)
    victim = str(rng.choice(names))
    new = hostile_name(rng, set(names) - {victim})
    escaped = json.dumps(new)[1:-1]                            # a TOML basic string accepts JSON's escapes
    (session / "session.toml").write_text(text.replace(f'name = "{victim}"', f'name = "{escaped}"', 1),
                                          encoding="utf-8")
    return f"trial {victim} renamed {new!r}"


def mutate_coverage(session, rng):
    """Leave part of what qa is asked to score without markers; qa must then never say PASS."""
    from test_qa import write_c3d

    from sportspose.qa.validation.c3d import Markers

    text = (session / "session.toml").read_text(encoding="utf-8")
    op = rng.choice(["truncate", "offset", "unmarked_activity", "late_start"])
    c3d = session / "trials" / "jump_01" / "markers.c3d"
    m = Markers.from_c3d(c3d)
    n_frames = 30
    offset = int(re.search(r'markers = "trials/jump_01/markers.c3d"\nmarker_frame_offset = (-?\d+)', text).group(1))
    if op == "truncate":
        keep = int(rng.integers(offset + 1, offset + n_frames))
        write_c3d(c3d, m.positions[:keep], m.labels, rate=m.rate)
        return f"jump_01's C3D cut to {keep} of {len(m.positions)} frames"
    if op in ("offset", "late_start"):
        new = offset + int(rng.integers(len(m.positions) - offset - n_frames + 1, len(m.positions) - offset + 5)) \
            if op == "offset" else -int(rng.integers(1, n_frames + 5))
        text = text.replace(f'markers = "trials/jump_01/markers.c3d"\nmarker_frame_offset = {offset}',
                            f'markers = "trials/jump_01/markers.c3d"\nmarker_frame_offset = {new}')
        (session / "session.toml").write_text(text, encoding="utf-8")
        return f"jump_01's marker_frame_offset {offset} -> {new}"
    activity = str(rng.choice(["tennis", "soccer", "volley", "running"]))
    block = text[text.index('[[trial]]\nname = "jump_01"'):]
    block = block.split("\n\n[[trial]]")[0]
    extra = (block.replace('name = "jump_01"', f'name = "{activity}_01"')
             .replace('activity = "jump"', f'activity = "{activity}"'))
    extra = "\n".join(ln for ln in extra.splitlines() if not ln.startswith("markers ="))
    (session / "session.toml").write_text(text.rstrip("\n") + "\n\n" + extra + "\n", encoding="utf-8")
    return f"a second evaluation trial {activity}_01 without markers"


def link_case(work, rng):
    """(argv, the link inside --out that points outside it) for a random command."""
    s, e, out = work / "session", work / "extra", work / "out"
    cases = [
        (["reconstruct", s, "--trial", "jump_01", "--out", out, "--no-progress"], out / "jump_01"),
        (["qa", s, "--out", out, "--no-camera-check"], out / "poses3d"),
        (["stats", e / "poses3d.npz", "--out", out, "--fps", "90", "--n-poses", "40", "--n-sides", "4"],
         out / "kinematics.csv"),
        (["board", "--out", out / "b.png", "--dpi", "10"], out / "b.png"),
        (["calibration", "convert", s / "calibration.toml", out / "c.toml"], out / "c.toml"),
        (["keypoints", "import", "--from", "coco", f"cam_01={e / 'coco.json'}", "--out", out / "kp.npz"],
         out / "kp.npz"),
    ]
    return cases[int(rng.integers(len(cases)))]


# -- running and judging ----------------------------------------------------------

def tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


def _check_outputs(out):
    """Every output reads back: npz and CSV numbers are finite or NaN, TOML is a calibration, PNG is a PNG."""
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.io.npz import NpzReader

    for p in sorted(Path(out).rglob("*")) if Path(out).exists() else ():
        if not p.is_file():
            continue
        assert not p.name.startswith("."), f"temporary file left behind: {p}"
        if p.suffix == ".npz":
            with NpzReader(p, "output") as z:
                for k in z.files:
                    a = z.read(k, "iufbU")
                    assert a.dtype.kind not in "f" or not np.isinf(a).any(), f"{p}: {k} holds infinities"
        elif p.suffix == ".csv":
            import pandas as pd
            table = pd.read_csv(p)
            num = table.select_dtypes("number").to_numpy(dtype=float)
            assert not np.isinf(num).any(), f"{p} holds infinities"
        elif p.suffix == ".toml":
            CameraGroup.from_toml(p)
        elif p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{p} is not a PNG"


def run_command(argv, stdout=None):
    """(exit code, stderr) of the CLI in this process; an exception escaping it is returned as text."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout or io.StringIO()):
            code = main([str(a) for a in argv])
    except BaseException:  # noqa: BLE001 - anything escaping main is the failure being looked for
        return "exception", err.getvalue() + traceback.format_exc()
    return code, err.getvalue()


# Which file each kind mutates, how, and the commands that read it.
def _plan(kind, work):
    s = work / "session"
    e = work / "extra"
    out = work / "out"
    rec = ["reconstruct", s, "--out", out, "--no-progress"]
    table = {
        "calib_pkl": (work / "calib.pkl", "pkl", [["calibration", "convert", work / "calib.pkl", out / "c.toml"]]),
        "opencv_yaml": (work / "c.yml", "yaml", [["calibration", "convert", work / "c.yml", out / "c.toml"]]),
        "names": (s / "session.toml", "names", [rec]),
        "coverage": (s / "session.toml", "coverage", [["qa", s, "--out", out, "--no-camera-check"]]),
        "session": (s / "session.toml", "toml", [rec]),
        "calibration": (s / "calibration.toml", "toml",
                        [["calibration", "convert", s / "calibration.toml", out / "c.toml"], rec + ["--trial", "jump_01"]]),
        "markerset": (s / "markerset.toml", "toml", [["qa", s, "--out", out]]),
        "board": (e / "board.toml", "toml", [["board", "--board", e / "board.toml", "--out", out / "b.png", "--dpi", "10"]]),
        "keypoints": (s / "trials" / "jump_01" / "keypoints2d.npz", "npz", [rec + ["--trial", "jump_01"]]),
        "poses3d": (e / "poses3d.npz", "npz",
                    [["stats", e / "poses3d.npz", "--out", out, "--fps", "90", "--n-poses", "40", "--n-sides", "4"]]),
        "c3d": (s / "trials" / "jump_01" / "markers.c3d", "c3d", [["qa", s, "--out", out]]),
        "openpose": (e / "openpose" / "cam_01" / "jump_000000000004_keypoints.json", "json",
                     [["keypoints", "import", "--from", "openpose", f"cam_01={e / 'openpose' / 'cam_01'}",
                       f"cam_02={e / 'openpose' / 'cam_02'}", "--out", out / "kp.npz"]]),
        "coco": (e / "coco.json", "json",
                 [["keypoints", "import", "--from", "coco", f"cam_01={e / 'coco.json'}", "--out", out / "kp.npz"]]),
    }
    return table[kind]


def mutate(path, how, rng):
    if how == "pkl":
        data, what = hostile_pickle(rng)
        path.write_bytes(data)
        return what
    if how == "names":
        return mutate_names(path.parent, rng)
    if how == "coverage":
        return mutate_coverage(path.parent, rng)
    if how == "toml":
        data, what = mutate_toml(path.read_text(encoding="utf-8"), rng)
        path.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8", "surrogatepass"))
        return what
    if how == "json":
        data, what = mutate_json(json.loads(path.read_text()), rng)
        path.write_bytes(data)
        return what
    if how == "npz":
        return mutate_npz(path, rng)
    return mutate_c3d(path, rng)


@pytest.mark.parametrize("kind", list(PLAN))
def test_fuzz(kind, base, tmp_path):
    n_cases, budget = PLAN[kind]
    n_cases = int(CASES) if CASES else n_cases
    start, done, outcomes = time.perf_counter(), 0, {0: 0, 2: 0}
    for i in range(n_cases):
        if not CASES and done >= MIN_CASES and time.perf_counter() - start > budget:
            break
        seed = BASE_SEED + i
        work = tmp_path / f"case_{i}"
        shutil.copytree(base, work, ignore=shutil.ignore_patterns("rec"))
        rng = np.random.default_rng([seed, sorted(PLAN).index(kind)])
        if kind == "out_links":
            argv, link = link_case(work, rng)
            elsewhere = work / "elsewhere"
            elsewhere.mkdir()
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(elsewhere / link.name if link.suffix else elsewhere, target_is_directory=not link.suffix)
            target, what, commands = link, f"{link.relative_to(work)} -> {elsewhere.relative_to(work)}", [argv]
        else:
            target, how, commands = _plan(kind, work)
            if kind == "opencv_yaml":
                name, data, what = hostile_yaml(rng)
                target = work / name
                target.write_bytes(data)
                commands = [["calibration", "convert", target, work / "out" / "c.toml"]]
            else:
                what = mutate(target, how, rng)
        before = tree_hashes(work / "session"), tree_hashes(work / "extra")
        context = (f"fuzz {kind} seed {seed}: {target.relative_to(work)}: {what}\n  rerun: SPORTSPOSE_FUZZ_SEED={seed} "
                   f"SPORTSPOSE_FUZZ_CASES=1 pytest tests/test_fuzz_inputs.py -k {kind}")
        for argv in commands:
            stdout = io.StringIO()
            if kind in BOUNDED:
                code, err = _bounded(argv, context)
            else:
                code, err = run_command(argv, stdout)
            _verdict(code, err, work, before, context, argv)
            _verdict_26(kind, code, err, stdout.getvalue(), work, context, argv)
            outcomes[code] = outcomes.get(code, 0) + 1
        shutil.rmtree(work)
        done += 1
    print(f"fuzz {kind}: {done} cases from seed {BASE_SEED}, outcomes {outcomes}")


def _verdict(code, err, work, before, context, argv):
    errors = [ln for ln in err.splitlines() if ": error: " in ln]
    problem = None
    if code == "exception" or "Traceback" in err:
        problem = "a traceback"
    elif code == 0:
        try:
            _check_outputs(work / "out")
        except Exception as exc:  # noqa: BLE001
            problem = f"exit 0 but an output does not read back: {exc}"
    elif code == 2:
        if len(errors) != 1:
            problem = f"exit 2 with {len(errors)} error lines"
    else:
        problem = f"exit {code}"
    if problem is None and (tree_hashes(work / "session"), tree_hashes(work / "extra")) != before:
        problem = "the inputs changed"
    if problem is not None:
        pytest.fail(f"{context}\n  command: sportspose {argv[0]}\n  problem: {problem}\n  stderr:\n{err[-3000:]}",
                    pytrace=False)


def _bounded(argv, context):
    """The command in a child under rlimits; its peak RSS and CPU time must stay within issue 26's bounds."""
    from test_hostile_input import bounded_run

    code, err, rss_mib, cpu_s = bounded_run(argv, cwd=Path(argv[2]).parent)
    if rss_mib >= 500 or cpu_s >= 5:
        pytest.fail(f"{context}\n  peak RSS {rss_mib:.0f} MiB, CPU {cpu_s:.1f} s (bounds 500 MiB, 5 s)\n{err[-2000:]}",
                    pytrace=False)
    return code, err


def _verdict_26(kind, code, err, out, work, context, argv):
    """The stricter rules of issue 26's kinds."""
    problem = None
    if kind in STRICT and code != 2:
        problem = f"exit {code}: a trial name that fails on some system was accepted"
    elif kind in STRICT and "session.toml" not in err:
        problem = "the error does not name session.toml"
    elif kind == "coverage" and code == 0:
        verdict = out.split("All errors in mm.")[-1]
        if "PASS" in verdict or not re.search(r"^warning: (not|partly) scored: ", out, re.M):
            problem = "qa said PASS (or named nothing) with part of what it was asked to score missing"
    elif kind == "out_links":
        elsewhere = work / "elsewhere"
        if any(elsewhere.iterdir()):
            problem = f"wrote through the link: {sorted(p.name for p in elsewhere.iterdir())}"
    if problem is not None:
        pytest.fail(f"{context}\n  command: sportspose {argv[0]}\n  problem: {problem}\n  stdout:\n{out[-2000:]}"
                    f"\n  stderr:\n{err[-2000:]}", pytrace=False)
