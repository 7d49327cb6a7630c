"""Hostile and broken input (issue 14): no code execution, no writes outside --out, no silent garbage.

Each class of bad input is refused where it is read, with one line that names
the file, the key, the camera or the marker; what QA could not score is named
and keeps the verdict from PASS. The seeded fuzz test is tests/test_fuzz_inputs.py.
"""
import ast
import hashlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import load_keypoints2d, load_poses3d, save_keypoints2d
from sportspose.pipeline.io.npz import NpzReader
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import output_path, write_text_atomic
from sportspose.protocols.session import load_session
from sportspose.qa.cli import main

REPO = Path(__file__).resolve().parents[1]
DATA_SAMPLES = REPO / "data_samples"


def run_cli(argv, capsys):
    """(exit code, stderr lines) of an in-process CLI run; a traceback fails the test."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if "error" in ln or "warning" in ln]
    return code, lines


def tree_hashes(root):
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


@pytest.fixture
def session(tmp_path):
    dst = tmp_path / "session"
    shutil.copytree(DATA_SAMPLES, dst, ignore=shutil.ignore_patterns("ground_truth.npz"))
    return dst


def _replace(path, old, new):
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")


# -- never unpickle ----------------------------------------------------------

class _Payload:
    """Pickles to a call that writes a sentinel file: proof that code from the file ran."""

    def __init__(self, sentinel):
        self.sentinel = str(sentinel)

    def __reduce__(self):
        return (exec, (f"open({self.sentinel!r}, 'w').write('ran')",))


def _object_array(sentinel):
    arr = np.empty((), dtype=object)
    arr[()] = _Payload(sentinel)
    return arr


def test_stats_refuses_a_pickled_positions_3d_and_runs_nothing(tmp_path, capsys):
    sentinel = tmp_path / "ran.txt"
    folder = tmp_path / "release" / "trial_a"
    folder.mkdir(parents=True)
    np.savez(folder / "poses3d.npz", positions_3d=_object_array(sentinel), allow_pickle=True)
    code, err = run_cli(["stats", tmp_path / "release", "--out", tmp_path / "out"], capsys)
    assert code == 2 and len(err) == 1
    assert "positions_3d" in err[0] and "never unpickles" in err[0] and "Convert it once" in err[0]
    assert not sentinel.exists()
    # the payload is live: unpickling it does run it (so the assertion above means something)
    with np.load(folder / "poses3d.npz", allow_pickle=True) as z:   # the one exception, _PROOF_LINE
        z["positions_3d"]
    assert sentinel.read_text() == "ran"


@pytest.mark.parametrize("loader, key", [(load_keypoints2d, "keypoints"), (load_poses3d, "joints")])
def test_object_arrays_are_refused_by_every_npz_loader(tmp_path, loader, key):
    sentinel = tmp_path / "ran.txt"
    np.savez(tmp_path / "x.npz", **{key: _object_array(sentinel)}, cameras=np.array(["a"]), allow_pickle=True)
    with pytest.raises(InputError, match=rf"x.npz: key '{key}' holds Python objects .*never unpickles"):
        loader(tmp_path / "x.npz")
    assert not sentinel.exists()


_PROOF_LINE = next(i for i, line in enumerate(Path(__file__).read_text().splitlines(), 1)
                   if line.rstrip().endswith("# the one exception, _PROOF_LINE"))


def test_every_np_load_in_the_project_refuses_pickles():
    """Static check: each np.load / numpy.load call passes allow_pickle=False."""
    calls = []
    for folder in ("protocols", "pipeline", "qa", "benchmarks", "scripts", "tests"):
        for path in (REPO / folder).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "load"
                        and isinstance(node.func.value, ast.Name) and node.func.value.id in ("np", "numpy")):
                    ok = any(k.arg == "allow_pickle" and isinstance(k.value, ast.Constant) and k.value.value is False
                             for k in node.keywords)
                    proof = path.name == "test_hostile_input.py" and node.lineno == _PROOF_LINE
                    calls.append((f"{path.relative_to(REPO)}:{node.lineno}", ok or proof))
    assert len(calls) > 5, "the scan found (almost) no np.load at all"
    assert [where for where, ok in calls if not ok] == []


# -- outputs stay where they belong --------------------------------------------

@pytest.mark.parametrize("name, problem", [
    ("../evil", "starts with '.'"), ("/tmp/evil", "path separator"), ("a/b", "path separator"),
    ("..", "starts with '.'"), (".hidden", "starts with '.'"), ("x\\u0000y", "control character"),
    ("C:evil", "path separator"), (" padded", "whitespace"), ("", "is empty"),
])
def test_trial_names_must_be_plain(session, name, problem, capsys):
    _replace(session / "session.toml", 'name = "tennis_01"', f'name = "{name}"')
    before = tree_hashes(session.parent)
    code, err = run_cli(["reconstruct", session, "--out", session.parent / "out"], capsys)
    assert code == 2 and len(err) == 1 and "session.toml" in err[0] and problem in err[0]
    assert tree_hashes(session.parent) == before


@pytest.mark.parametrize("command", ["reconstruct", "qa", "stats", "detect"])
@pytest.mark.parametrize("where", ["session", "trials", "trials/tennis_01", "parent"])
def test_out_may_not_be_or_hold_an_input(session, command, where, capsys):
    out = session.parent if where == "parent" else session / where.replace("session", "")
    before = tree_hashes(session)
    code, err = run_cli([command, session, "--out", out], capsys)
    assert code == 2 and len(err) == 1 and "--out" in err[0]
    assert "is the input" in err[0] or "holds the input" in err[0] or "inside the input folder" in err[0]
    assert tree_hashes(session) == before


@pytest.mark.parametrize("command", ["detect", "reconstruct", "qa", "check-cameras", "stats"])
@pytest.mark.parametrize("where", ["derived", "trials/new", "link/sub"])
def test_out_inside_the_session_folder_is_refused_by_every_command(session, tmp_path, command, where, capsys):
    # issue 26: no command writes into a session it reads, however the path gets there (a link to it included)
    (tmp_path / "link").symlink_to(session, target_is_directory=True)
    out = (tmp_path if where.startswith("link") else session) / where
    before = tree_hashes(session)
    code, err = run_cli([command, session, "--out", out], capsys)
    assert code == 2 and len(err) == 1 and "lies inside the input folder" in err[0] and str(session) in err[0], err
    assert tree_hashes(session) == before and not (session / "derived").exists()


def test_decoder_log_level_is_set_for_the_command_only(monkeypatch, tmp_path):
    from sportspose.qa.cli import board_cmd

    seen = {}
    monkeypatch.delenv("OPENCV_FFMPEG_LOGLEVEL", raising=False)
    monkeypatch.setattr(board_cmd, "run", lambda args: seen.update(os.environ) or 0)
    assert main(["board", "--out", str(tmp_path / "b.png")]) == 0
    assert seen["OPENCV_FFMPEG_LOGLEVEL"] == "-8" and "OPENCV_FFMPEG_LOGLEVEL" not in os.environ
    seen.clear()
    assert main(["--verbose", "board", "--out", str(tmp_path / "b.png")]) == 0
    assert "OPENCV_FFMPEG_LOGLEVEL" not in seen and seen["SPORTSPOSE_VERBOSE"] == "1"
    assert "SPORTSPOSE_VERBOSE" not in os.environ


def test_a_link_inside_out_cannot_lead_the_write_to_an_input(session, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tennis_01").symlink_to(session / "trials" / "tennis_01", target_is_directory=True)
    before = tree_hashes(session)
    code, err = run_cli(["reconstruct", session, "--trial", "tennis_01", "--out", out, "--no-progress"], capsys)
    assert code == 2 and "outside the output folder" in err[0]
    assert tree_hashes(session) == before
    with pytest.raises(InputError, match="outside the output folder"):
        output_path(out, "..", "x.npz")


def test_atomic_writer_replaces_only_regular_files(tmp_path):
    from sportspose.protocols.files import _check_target

    with pytest.raises(InputError, match="is a device"):
        _check_target("/dev/null")        # checked without writing: never risk the real device
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "dir").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "target")
    (tmp_path / "target").write_text("keep")
    for name, kind in (("fifo", "a FIFO"), ("dir", "a folder"), ("link", "a symbolic link")):
        with pytest.raises(InputError, match=f"{name} exists and is {kind}"):
            write_text_atomic(tmp_path / name, "x")
    assert (tmp_path / "target").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "fifo", "link", "target"]


def test_keypoints_import_writes_whatever_the_name_says(tmp_path, capsys):
    res = tmp_path / "res.json"
    res.write_text(json.dumps([{"image_id": i, "keypoints": [10.0, 20.0, 0.9] * 17, "score": 1.0} for i in range(4)]))
    code, _ = run_cli(["keypoints", "import", "--from", "coco", f"cam_01={res}", "--out", tmp_path / "kp.dat"], capsys)
    assert code == 0
    kp = load_keypoints2d(tmp_path / "kp.dat")      # a real npz, not 0 bytes
    assert kp.keypoints.shape == (4, 1, 17, 3) and kp.cameras == ("cam_01",)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.dat", "res.json"]


def test_a_rerun_writes_the_same_bytes(session, tmp_path, capsys):
    for out in ("a", "b"):
        assert run_cli(["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / out, "--no-progress"],
                       capsys)[0] == 0
    a, b = (tmp_path / out / "jump_01" / "poses3d.npz" for out in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()
    with zipfile.ZipFile(a) as zf:                     # members carry a fixed date, not the time of writing
        assert {i.date_time for i in zf.infolist()} == {(2020, 1, 1, 0, 0, 0)}


_KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    from sportspose.protocols.files import atomic_path
    with atomic_path(sys.argv[1]) as tmp:
        tmp.write_bytes(b"half a file")
        print(tmp, flush=True)
        if sys.argv[2] == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        sys.stdin.readline()          # a live writer: holds its temporary file until told to go on
""")


def test_a_killed_writers_temporary_file_is_removed_by_the_next_run(tmp_path):
    target = tmp_path / "poses3d.npz"
    target.write_bytes(b"previous")
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target), "kill"], capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL
    stale = Path(proc.stdout.strip())
    assert stale.is_file() and stale.name.startswith(".poses3d.npz.") and target.read_bytes() == b"previous"
    # a writer that is alive keeps its temporary file through another run's write
    live = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(target), "wait"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        live_tmp = Path(live.stdout.readline().strip())
        write_text_atomic(target, "new")
        assert not stale.exists() and live_tmp.is_file() and target.read_text() == "new"
    finally:
        live.communicate("\n", timeout=30)
    assert live.returncode == 0 and not live_tmp.exists() and target.read_bytes() == b"half a file"


# -- calibration.toml values ----------------------------------------------------

def _first_value(text, key):
    """Span of the first number after ``key = [`` (or ``key = [[``)."""
    start = text.index(f"{key} = [") + len(f"{key} = [")
    while text[start] == "[":
        start += 1
    return start, text.index(",", start)


@pytest.mark.parametrize("key, value, message", [
    ("rotation", "nan", r"rotation holds 1 non-finite"),
    ("rotation", "inf", r"rotation holds 1 non-finite"),
    ("rotation", "1e30", r"Rodrigues vector of norm > 2 pi"),
    ("rotation", "6.2", r"Rodrigues vector of norm 6\.\d+, but its norm is the rotation angle"),
    ("translation", "inf", r"translation' \(m\) holds 1 non-finite"),
    ("translation", "5000.0", r"translation' \(m\) holds 1 values beyond ±1000"),
    ("matrix", "nan", r"matrix holds 1 non-finite"),
    ("matrix", "0.0", r"focal lengths fx = 0"),
    ("matrix", "-1200.0", r"focal lengths fx = -1200"),
    ("distortions", "nan", r"distortions holds 1 non-finite"),
    ("size", "-1920.0", r"size is \[-1920.0"),
    ("matrix", '"1200"', r"key 'matrix' holds '1200' \(str\) but expected numbers"),
    ("rotation", "true", r"key 'rotation' holds True \(bool\) but expected numbers"),
])
def test_calibration_values_are_checked(session, key, value, message):
    path = session / "calibration.toml"
    text = path.read_text()
    a, b = _first_value(text, key)
    path.write_text(text[:a] + value + text[b:])
    with pytest.raises(InputError, match=message) as info:
        CameraGroup.from_toml(path)
    assert str(path) in str(info.value) and "[cam_01]" in str(info.value)


@pytest.mark.parametrize("old, new, message", [
    ("fisheye = false", 'fisheye = "false"', r"key 'fisheye' is 'false' \(str\) but expected true or false"),
    ("fisheye = false", "fisheye = 0", r"key 'fisheye' is 0 \(int\) but expected true or false"),
    ('name = "cam_01"', 'name = "cam/01"', r"camera name 'cam/01' holds a path separator"),
    ('name = "cam_01"', 'name = "cam\\u0007"', r"camera name 'cam\\x07' holds a control character"),
    ("matrix = [[", "matrix = [[1.0], [", r"key 'matrix' is a ragged array"),
])
def test_calibration_types_and_names(session, old, new, message):
    path = session / "calibration.toml"
    _replace(path, old, new)
    with pytest.raises(InputError, match=message):
        CameraGroup.from_toml(path)


def test_metadata_must_be_a_table(session):
    path = session / "calibration.toml"
    text = path.read_text()
    path.write_text("metadata = 3\n" + text[:text.index("[metadata]")])
    with pytest.raises(InputError, match=r"calibration.toml: key 'metadata' is 3 but expected a table"):
        CameraGroup.from_toml(path)


def test_a_3x3_rotation_must_be_a_rotation(session):
    path = session / "calibration.toml"
    text = path.read_text()
    a = text.index("rotation = [")
    b = text.index("\n", a)
    path.write_text(text[:a] + "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]" + text[b:])
    with pytest.raises(InputError, match=r"\[cam_01\]: key 'rotation' is a 3 x 3 matrix but not a rotation"):
        CameraGroup.from_toml(path)


def test_convert_round_trips_names_and_nested_metadata(session, tmp_path, capsys):
    path = session / "calibration.toml"
    text = path.read_text().replace('[cam_01]\nname = "cam_01"', '["Kamera ä"]\nname = "Kamera ä \\"Süd\\" 1"')
    text = text.replace("[metadata]\n", '[metadata]\nnote = "line 1\\nline 2\\ttab \\\\ \\u0001"\n')
    text += '\n[metadata.rig]\nroom = "Halle B"\nwhen = 2024-05-01T10:00:00Z\nsizes = [1, 2.5]\n'
    path.write_text(text, encoding="utf-8")
    first, second = tmp_path / "a.toml", tmp_path / "b.toml"
    assert run_cli(["calibration", "convert", path, first], capsys)[0] == 0
    assert run_cli(["calibration", "convert", first, second], capsys)[0] == 0
    group = CameraGroup.from_toml(second)
    assert group.names[0] == 'Kamera ä "Süd" 1'
    assert group.metadata["note"] == "line 1\nline 2\ttab \\ \x01"
    assert group.metadata["rig"]["room"] == "Halle B" and group.metadata["rig"]["sizes"] == [1, 2.5]
    assert str(group.metadata["rig"]["when"]) == "2024-05-01 10:00:00+00:00"
    assert first.read_bytes() == second.read_bytes()     # a fixed point: what is written reads back the same
    code, err = run_cli(["calibration", "convert", path, path], capsys)
    assert code == 2 and "is the input" in err[0]


def test_a_camera_named_metadata_survives_the_round_trip(tmp_path):
    group = CameraGroup.from_toml(DATA_SAMPLES / "calibration.toml")
    renamed = group.replace_cameras([group.cameras[0].replace(name="metadata"), *group.cameras[1:]])
    renamed.to_toml(tmp_path / "c.toml")
    assert CameraGroup.from_toml(tmp_path / "c.toml").names == renamed.names


# -- arrays checked as they are read --------------------------------------------

def _kp_arrays():
    with np.load(DATA_SAMPLES / "trials" / "tennis_01" / "keypoints2d.npz", allow_pickle=False) as z:
        return dict(z)


@pytest.mark.parametrize("change, message", [
    (lambda a: {**a, "keypoints": a["keypoints"] > 0}, r"key 'keypoints' has dtype bool but expected integer or float"),
    (lambda a: {**a, "keypoints": a["keypoints"].astype(complex)}, r"has dtype complex128"),
    (lambda a: {**a, "keypoints": np.where(np.isnan(a["keypoints"]), -np.inf, a["keypoints"])},
     r"keypoints x, y \(px\) holds \d+ infinite values"),
    (lambda a: {**a, "fps": np.array([90.0, 90.0])}, r"key 'fps' has shape \(2,\) but expected one number"),
    (lambda a: {**a, "fps": np.float64(np.inf)}, r"key 'fps' is inf but expected a finite number"),
    (lambda a: {**a, "fps": np.float64(-5)}, r"key 'fps' is -5 but expected > 0"),
    (lambda a: {**a, "cameras": np.arange(7)}, r"key 'cameras' has dtype int64 but expected string"),
    (lambda a: {**a, "cameras": np.array(["cam_01"] * 7)}, r"camera name .cam_01. appears more than once; camera names must be unique"),
    (lambda a: {**a, "cameras": np.array(["../up"] + [f"cam_0{i}" for i in range(2, 8)])},
     r"cameras entry|camera name '../up' starts with '.'"),
])
def test_keypoint_arrays_are_checked(tmp_path, change, message):
    np.savez(tmp_path / "k.npz", **change(_kp_arrays()))
    with pytest.raises(InputError, match=message):
        load_keypoints2d(tmp_path / "k.npz")


def test_pixels_far_outside_the_image_name_the_camera(session, capsys):
    path = session / "trials" / "tennis_01" / "keypoints2d.npz"
    arrays = _kp_arrays()
    arrays["keypoints"][10, 3, 9, 0] = 5000.0          # 1920 px wide: more than one image size beyond it
    np.savez(path, **arrays)
    code, err = run_cli(["reconstruct", session, "--trial", "tennis_01", "--out", session.parent / "o",
                         "--no-progress"], capsys)
    assert code == 2 and "frame 10, camera cam_04 (1920 x 1200 px), left_wrist at (5000" in err[0]


def _npy_bytes(shape, dtype="<f8"):
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": dtype, "fortran_order": False, "shape": shape})
    return header.getvalue()


def _zip_member(zf, name, header, n_bytes, fill=b"\x00"):
    """A deflated member: ``header`` then ``n_bytes`` of ``fill``, compressed in chunks (little memory)."""
    info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    with zf.open(info, "w", force_zip64=True) as f:
        f.write(header)
        chunk = fill * (1 << 20)
        for _ in range(n_bytes >> 20):
            f.write(chunk)
        f.write(fill * (n_bytes & ((1 << 20) - 1)))


def test_a_zip_bomb_is_refused_before_it_is_inflated(tmp_path):
    shape = (100_000, 7, 17, 3)            # 286 MB of float64 zeros, deflated to about 0.3 MB
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w") as zf:
        _zip_member(zf, "keypoints.npy", _npy_bytes(shape), int(np.prod(shape)) * 8)
    assert path.stat().st_size < 1_000_000
    with pytest.raises(InputError, match=r"bomb.npz: key 'keypoints' declares shape \(100000, 7, 17, 3\) = 286 MB "
                                         r"stored in 0\.\d\d MB .*more than this file could hold"):
        NpzReader(path, "keypoints file").read("keypoints")


def test_a_header_larger_than_its_member_is_refused(tmp_path):
    path = tmp_path / "short.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("joints.npy", _npy_bytes((1000, 17, 3)) + b"\x00" * 800)
    with pytest.raises(InputError, match=r"short.npz: key 'joints' declares shape \(1000, 17, 3\) \(408000 bytes\) "
                                         r"but its member holds 800 bytes"):
        load_poses3d(path)


@pytest.mark.parametrize("damage, message", [
    (lambda b: b"", r"not a readable .npz file"),
    (lambda b: b[: len(b) // 2], r"not a readable .npz file"),
    (lambda b: b"PK\x03\x04" + bytes(200), r"not a readable .npz file"),
])
def test_broken_npz_files_give_one_line(tmp_path, damage, message):
    good = tmp_path / "good.npz"
    save_keypoints2d(good, _kp_arrays()["keypoints"], [f"cam_0{i}" for i in range(1, 8)])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(damage(good.read_bytes()))
    with pytest.raises(InputError, match=message):
        load_keypoints2d(bad)


def test_corrupt_member_data_and_npy_renamed(tmp_path):
    path = tmp_path / "k.npz"
    save_keypoints2d(path, _kp_arrays()["keypoints"], [f"cam_0{i}" for i in range(1, 8)])
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("keypoints.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for i in range(start + 200, start + 260):        # inside the deflated data, past the .npy header
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(InputError, match=r"k.npz: key 'keypoints' (is not a readable array|cannot be read: corrupt)"):
        load_keypoints2d(path)
    np.save(tmp_path / "a.npy", np.zeros((3, 17, 3)))
    os.replace(tmp_path / "a.npy", tmp_path / "a.npz")
    with pytest.raises(InputError, match=r"a.npz: a single .npy array, not an .npz archive"):
        load_poses3d(tmp_path / "a.npz")


@pytest.mark.parametrize("value, message", [
    ("inf", r"key 'fps' is inf but expected a finite number"),
    ("1e308", r"key 'fps' is 1e\+308 but expected > 0 and <= 100000"),
    ("nan", r"key 'fps' is nan"),
    ("0", r"key 'fps' is 0 but expected > 0"),
    ("true", r"key 'fps' is True \(bool\) but expected a number"),
])
def test_session_fps_is_a_finite_positive_rate(session, value, message):
    _replace(session / "session.toml", "fps = 90.0", f"fps = {value}")
    with pytest.raises(InputError, match=message):
        load_session(session)


@pytest.mark.parametrize("name", ["session.toml", "calibration.toml", "markerset.toml"])
def test_binary_garbage_in_any_toml_is_one_line(session, name, capsys):
    (session / name).write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    code, err = run_cli(["qa", session, "--out", session.parent / "o"], capsys)
    assert code == 2 and len(err) == 1 and name in err[0] and "not UTF-8 text" in err[0]


def test_deeply_nested_toml_is_one_line(session):
    (session / "session.toml").write_text("x = " + "[" * 20000 + "]" * 20000)
    with pytest.raises(InputError, match="nested too deeply"):
        load_session(session)


# -- JSON 2D import ---------------------------------------------------------------

@pytest.mark.parametrize("content, message", [
    (json.dumps({"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.5] * 17}, {"pose_keypoints_2d": [1.0, 2.0]}]}),
     r"people have different numbers of keypoint values \(2, 51\)"),
    (json.dumps({"people": {"pose_keypoints_2d": []}}), r"'people' is \{.*\}, not a list"),
    (json.dumps({"people": [{"pose_keypoints_2d": ["1"] * 51}]}), r"holds '1' \(str\) but expected numbers"),
    (json.dumps({"people": [{"pose_keypoints_2d": [None] * 51}]}), r"holds None \(NoneType\)"),
    (json.dumps({"people": ["me"]}), r"people\[0\] is 'me', not an object"),
    ('{"people": [{"pose_keypoints_2d": [NaN, 1, 1]}]}', r"not valid JSON \(NaN is not a number JSON allows\)"),
    (b"\xff\xfe\x00{", r"byte 0xff at offset 0 is not UTF-8 text"),
    (json.dumps({"people": [{"pose_keypoints_2d": [1.0, 2.0, 7.0] * 17}]}), r"confidence must lie in \[0, 1\]"),
])
def test_openpose_json_problems_name_the_file(tmp_path, content, message, capsys):
    folder = tmp_path / "cam_01"
    folder.mkdir()
    f = folder / "clip_000000000000_keypoints.json"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    code, err = run_cli(["keypoints", "import", "--from", "openpose", "--layout", "COCO-17", f"cam_01={folder}",
                         "--out", tmp_path / "kp.npz"], capsys)
    assert code == 2 and len(err) == 1 and str(f) in err[0]
    assert __import__("re").search(message, err[0]), err[0]
    assert not (tmp_path / "kp.npz").exists()


@pytest.mark.parametrize("results, message", [
    ([{"image_id": 10**12, "keypoints": [1.0, 2.0, 1.0] * 17}], r"image_id 1000000000000 makes 1000000000001 frames"),
    ([{"image_id": 1, "keypoints": [1.0, 2.0, 1.0] * 17, "score": "high"}], r"score 'high' but expected a finite"),
    ([{"image_id": "1", "keypoints": [1.0, 2.0, 1.0] * 17}], r"image_id '1' but expected an integer"),
    ([{"image_id": 1.5, "keypoints": [1.0, 2.0, 1.0] * 17}], r"image_id 1.5 but expected an integer"),
    ({"image_id": 1}, r"expected a list of results"),
    ([{"image_id": 1, "keypoints": "x"}], r"result 0 keypoints is 'x' but expected a list of numbers"),
])
def test_coco_results_problems_name_the_file(tmp_path, results, message, capsys):
    f = tmp_path / "res.json"
    f.write_text(json.dumps(results))
    code, err = run_cli(["keypoints", "import", "--from", "coco", f"cam_01={f}", "--out", tmp_path / "kp.npz"], capsys)
    assert code == 2 and len(err) == 1 and str(f) in err[0]
    assert __import__("re").search(message, err[0]), err[0]


# -- say what was not scored --------------------------------------------------------

@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from test_qa import make_scene_session

    root, _ = make_scene_session(tmp_path_factory.mktemp("scene") / "session", gap_fraction=0.0)
    return root


@pytest.fixture
def scene_copy(scene, tmp_path):
    dst = tmp_path / "session"
    shutil.copytree(scene, dst)
    return dst


def _rewrite_markers(path, change):
    from test_qa import write_c3d

    from sportspose.qa.validation.c3d import Markers
    m = Markers.from_c3d(path)
    write_c3d(path, change(m.positions.copy(), m.labels), m.labels)


def _qa(session, out, capsys, *extra):
    code = main(["qa", str(session), "--out", str(out), *map(str, extra)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, (out / "report.html").read_text(encoding="utf-8") if code == 0 else ""


def test_a_clean_scene_passes(scene_copy, tmp_path, capsys):
    code, out, html = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "PASS: every check within its threshold" in out and "warning: not scored" not in out
    assert 'class="verdict pass"' in html and "Not scored" not in html


def test_an_evaluation_trial_without_markers_is_incomplete_not_pass(scene_copy, tmp_path, capsys):
    _rewrite_markers(scene_copy / "trials" / "tennis_01" / "markers.c3d", lambda p, _: np.full_like(p, np.nan))
    code, out, html = _qa(scene_copy, tmp_path / "out", capsys, "--max-sync-lag", "100000")
    assert code == 0
    assert "evaluation trial tennis_01 (tennis): not scored at all, no marker is present" in out
    assert "Total averages 1 of 2 activities: tennis scored on no frame" in out
    assert "PASS" not in out.split("All errors in mm.")[1]
    assert 'class="verdict fail"' in html or 'class="verdict incomplete"' in html
    assert "warning: Total averages 1 of 2 activities" in html
    code, _, _ = _qa(scene_copy, tmp_path / "out2", capsys, "--fail-exit-code")
    assert code == 1


def test_a_coincident_triplet_scores_its_joint_nowhere_and_says_so(scene_copy, tmp_path, capsys):
    def squash(p, labels):
        i, j, k = (labels.index(m) for m in ("LKNE", "LKNM", "LTHI"))   # left_knee's triplet (markerset.toml)
        p[:, j] = p[:, i]
        p[:, k] = p[:, i]
        return p
    _rewrite_markers(scene_copy / "trials" / "jump_01" / "markers.c3d", squash)
    code, out, html = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "INCOMPLETE: every check within its threshold, but 1 finding(s)" in out
    assert ("evaluation trial jump_01 (jump): scored on 0 of 160 frames: left_knee (its triplet LKNE, LKNM, LTHI "
            "is collinear or coincident") in out
    assert 'class="verdict incomplete"' in html and "Not scored" in html


def test_an_offset_without_overlap_leaves_a_calibration_trial_out_by_name(scene_copy, tmp_path, capsys):
    _replace(scene_copy / "session.toml", 'markers = "trials/static_01/markers.c3d"\nmarker_frame_offset = 3',
             'markers = "trials/static_01/markers.c3d"\nmarker_frame_offset = 5000')
    code, out, _ = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "INCOMPLETE" in out
    assert ("calibration trial static_01: contributes nothing to the joint-protocol fit: marker_frame_offset 5000 "
            "puts markerless frames 0..159 on marker frames 5000..5159, but the C3D has frames 0..167") in out


def test_a_one_frame_evaluation_c3d(scene_copy, tmp_path, capsys):
    _rewrite_markers(scene_copy / "trials" / "jump_01" / "markers.c3d", lambda p, _: p)
    from test_qa import write_c3d

    from sportspose.qa.validation.c3d import Markers
    path = scene_copy / "trials" / "jump_01" / "markers.c3d"
    m = Markers.from_c3d(path)
    write_c3d(path, m.positions[3:4], m.labels)
    code, out, _ = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "evaluation trial jump_01 (jump): not scored at all" in out and "PASS" not in out


# -- options ------------------------------------------------------------------------

@pytest.mark.parametrize("argv, option", [
    (["calibrate", "a", "b", "--out", "c.toml", "--outlier-px", "-1"], "--outlier-px"),
    (["calibrate", "a", "b", "--out", "c.toml", "--loss-scale", "nan"], "--loss-scale"),
    (["calibrate", "a", "b", "--out", "c.toml", "--every", "0"], "--every"),
    (["synth", "s", "--seed", "-1"], "--seed"),
    (["synth", "s", "--pixel-sigma", "nan"], "--pixel-sigma"),
    (["synth", "s", "--frames", "5"], "--frames"),
    (["keypoints", "import", "--from", "coco", "c=x.json", "--out", "k.npz", "--fps", "-5"], "--fps"),
    (["board", "--out", "b.png", "--dpi", "inf"], "--dpi"),
    (["reconstruct", "s", "--out", "o", "--cutoff-hz", "nan"], "--cutoff-hz"),
    (["reconstruct", "s", "--out", "o", "--confidence-threshold", "1.5"], "--confidence-threshold"),
    (["qa", "s", "--out", "o", "--max-mpjpe-mm", "nan"], "--max-mpjpe-mm"),
    (["stats", "s", "--out", "o", "--fps", "0"], "--fps"),
    (["stats", "s", "--out", "o", "--n-poses", "x"], "--n-poses"),
])
def test_bad_options_are_one_line(tmp_path, argv, option, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"argument {option}:" in err[0] and "--help" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_board_sizes_are_bounded(tmp_path, capsys):
    code, err = run_cli(["board", "--out", tmp_path / "b.png", "--dpi", "2400"], capsys)
    assert code == 2 and "3928 Mpx" in err[0] and "use at most 605 dpi" in err[0]
    (tmp_path / "big.toml").write_text('dictionary = "DICT_4X4_50"\nmarker_length_mm = 200000.0\n'
                                       "[[marker]]\nid = 0\ncorner_mm = [0.0, 0.0]\n")
    code, err = run_cli(["board", "--board", tmp_path / "big.toml", "--out", tmp_path / "b.png"], capsys)
    assert code == 2 and "marker_length_mm' is 200000 but expected > 0 and <= 5000" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


def test_board_writes_the_format_of_its_suffix(tmp_path, capsys):
    from PIL import Image

    assert run_cli(["board", "--out", tmp_path / "b.pdf", "--dpi", "50"], capsys)[0] == 0
    pdf = (tmp_path / "b.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    # the page is the sheet at 100 %: 800 x 550 mm = 2267.7 x 1559.1 pt (1575 x 1083 px at 50 dpi)
    box = [float(v) for v in pdf.split(b"/MediaBox [")[1].split(b"]")[0].split()]
    np.testing.assert_allclose(box, [0, 0, 1575 / 50 * 72, 1083 / 50 * 72])
    assert run_cli(["board", "--out", tmp_path / "b.pdf", "--dpi", "50"], capsys)[0] == 0
    assert (tmp_path / "b.pdf").read_bytes() == pdf                     # a rerun gives the same bytes
    assert run_cli(["board", "--out", tmp_path / "b.tiff", "--dpi", "50"], capsys)[0] == 0
    with Image.open(tmp_path / "b.tiff") as im:
        assert im.format == "TIFF" and im.size == (1575, 1083) and round(im.info["dpi"][0]) == 50
    code, err = run_cli(["board", "--out", tmp_path / "b.jpg"], capsys)
    assert code == 2 and "'.jpg' is not a lossless print format" in err[0]


def test_calibrate_refuses_image_folders_of_different_lengths(tmp_path, capsys):
    import cv2

    for name, n in (("cam_01", 4), ("cam_02", 3)):
        (tmp_path / name).mkdir()
        for i in range(n):
            cv2.imwrite(str(tmp_path / name / f"{i:04d}.png"), np.full((40, 60), 128, np.uint8))
    code, err = run_cli(["calibrate", tmp_path / "cam_01", tmp_path / "cam_02", "--out", tmp_path / "c.toml"], capsys)
    assert code == 2 and "image folders hold different numbers of images" in err[0] and "cam_01 4, cam_02 3" in err[0]
    assert not (tmp_path / "c.toml").exists()


def test_decoder_chatter_is_silenced_unless_verbose(tmp_path):
    videos = [tmp_path / "cam_01.mp4", tmp_path / "cam_02.mp4"]
    for v in videos:
        v.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(3000))     # an MP4 without its moov atom
    argv = ["calibrate", *map(str, videos), "--out", str(tmp_path / "c.toml")]
    # A fresh process: OpenCV reads FFmpeg's log level when it opens its first video.
    quiet = subprocess.run([sys.executable, "-m", "sportspose.qa", *argv], capture_output=True, text=True, timeout=120)
    assert quiet.returncode == 2
    assert quiet.stderr.strip().splitlines() == [f"sportspose calibrate: error: {videos[0]}: unreadable video "
                                                 "(OpenCV cannot open it)"]
    loud = subprocess.run([sys.executable, "-m", "sportspose.qa", "--verbose", *argv], capture_output=True, text=True,
                          timeout=120)
    assert loud.returncode == 2 and "moov atom not found" in loud.stderr


def test_image_decoder_chatter_is_silenced(tmp_path):
    import cv2

    from sportspose.pipeline.calibration.board_detection import camera_frames

    folder = tmp_path / "cam_01"
    folder.mkdir()
    ok, png = cv2.imencode(".png", np.full((40, 60), 128, np.uint8))
    raw = bytearray(png.tobytes())
    raw[60:80] = bytes(20)                       # breaks the IDAT CRC: libpng prints to fd 2
    (folder / "0000.png").write_bytes(bytes(raw))
    code = textwrap.dedent(f"""
        from sportspose.pipeline.calibration.board_detection import camera_frames
        from sportspose.protocols.errors import InputError
        try:
            list(camera_frames({str(folder)!r}))
        except InputError as exc:
            print(exc)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "not a readable image" in proc.stdout and proc.stderr == ""
    loud = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "SPORTSPOSE_VERBOSE": "1"})
    assert "libpng" in loud.stderr
    assert camera_frames                          # the module the child imports exists here too


# -- never PASS on less than was asked (issue 26) -------------------------------------

def _drop_markers_key(session_dir, trial):
    _replace(session_dir / "session.toml", f'markers = "trials/{trial}/markers.c3d"\n', "")


def _cut_c3d(path, keep):
    from test_qa import write_c3d

    from sportspose.qa.validation.c3d import Markers
    m = Markers.from_c3d(path)
    write_c3d(path, m.positions[:keep], m.labels)


def test_an_activity_without_markers_is_a_row_that_says_so_and_incomplete(scene_copy, tmp_path, capsys):
    import pandas as pd

    _drop_markers_key(scene_copy, "tennis_01")
    code, out, html = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0
    assert (f"warning: not scored: evaluation trial tennis_01 (tennis): not scored at all, {scene_copy / 'session.toml'} "
            "gives it no 'markers' (frames 0..159 have no reference)") in out
    assert "Total averages 1 of 2 activities: tennis scored on no frame" in out
    verdict = out.split("All errors in mm.")[1]
    assert "PASS" not in verdict and "INCOMPLETE: every check within its threshold, but 2 finding(s)" in verdict
    table = pd.read_csv(tmp_path / "out" / "per_activity.csv")
    tennis = table[table["activity"] == "tennis"].iloc[0]
    assert tennis["n_trials"] == 0 and tennis["n_frames"] == 0 and np.isnan(tennis["mean_error_mm"])
    jump = table[table["activity"] == "jump"].iloc[0]
    total = table[table["activity"] == "Total"].iloc[0]
    assert total["mean_error_mm"] == pytest.approx(jump["mean_error_mm"])     # Total of the one scored row
    # the Table-2 text and the report both carry the row and say it is not scored
    assert re.search(r"Tennis\s+not scored\s+not scored\s+not scored", out)
    assert re.search(r"<tr class=\"bad\"><td>Tennis</td><td>0</td><td>0</td><td>not scored</td>", html)
    assert 'class="verdict incomplete"' in html


def test_markers_that_end_early_are_partly_scored_and_incomplete(scene_copy, tmp_path, capsys):
    # 160 markerless frames at marker_frame_offset 3 need marker frames 3..162; the C3D keeps 0..99
    _cut_c3d(scene_copy / "trials" / "jump_01" / "markers.c3d", 100)
    code, out, html = _qa(scene_copy, tmp_path / "out", capsys)
    c3d = scene_copy / "trials" / "jump_01" / "markers.c3d"
    line = (f"warning: partly scored: evaluation trial jump_01: {c3d} (100 frames, marker_frame_offset 3) covers 97 "
            "of its 160 markerless frames; frames 97..159 (63: 63 beyond the C3D) have no markers and are not scored")
    assert code == 0 and line in out.splitlines()
    assert "INCOMPLETE: every check within its threshold, but 1 finding(s)" in out and "PASS" not in out
    assert "warning: partly scored: evaluation trial jump_01" in html and 'class="verdict incomplete"' in html


def test_markers_that_start_late_name_the_frames_before_them(scene_copy, tmp_path, capsys):
    _replace(scene_copy / "session.toml", 'markers = "trials/rom_01/markers.c3d"\nmarker_frame_offset = 3',
             'markers = "trials/rom_01/markers.c3d"\nmarker_frame_offset = -20')
    code, out, _ = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "PASS" not in out
    assert ("warning: partly scored: calibration trial rom_01: " in out and
            "covers 140 of its 160 markerless frames; frames 0..19 (20: 20 beyond the C3D) have no markers and are "
            "not used by the "
            "joint-protocol fit" in out)


def test_coverage_ranges_are_exact():
    from sportspose.qa.validation.coverage import _ranges, overlap_gaps

    assert _ranges(np.array([0, 1, 2, 5, 7, 8])) == "0..2, 5, 7..8"
    assert overlap_gaps("t", "evaluation", 10, n_marker_frames=10, offset=0, source="m.c3d") == []
    assert overlap_gaps("t", "evaluation", 10, n_marker_frames=5, offset=20, source="m.c3d") == []   # no overlap
    (msg,) = overlap_gaps("t", "evaluation", 10, n_marker_frames=6, offset=-2, source="m.c3d")
    assert "covers 6 of its 10 markerless frames; frames 0..1, 8..9 (4: 4 beyond the C3D)" in msg
    synced = np.ones((10, 3, 3))
    synced[4:6] = np.nan                                    # every marker a gap in frames 4 and 5
    (msg,) = overlap_gaps("t", "evaluation", 10, n_marker_frames=6, offset=-2, source="m.c3d", synced=synced)
    assert "covers 4 of its 10 markerless frames; frames 0..1, 4..5, 8..9 (6: 4 beyond the C3D, 2 where every " \
           "marker is a gap)" in msg


def test_batch_says_incomplete_for_the_same_cases(scene, tmp_path, capsys):
    pytest.importorskip("distributed")
    lab = tmp_path / "lab"
    for name in ("S01", "S02"):
        shutil.copytree(scene, lab / name)
    _replace(lab / "S01" / "session.toml", 'subject = "T1"', 'subject = "S01"')
    _replace(lab / "S02" / "session.toml", 'subject = "T1"', 'subject = "S02"')
    _drop_markers_key(lab / "S01", "tennis_01")
    _cut_c3d(lab / "S02" / "trials" / "jump_01" / "markers.c3d", 100)
    out = tmp_path / "out"
    code = main(["batch", str(lab), "--out", str(out), "--steps", "qa", "--workers", "1", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0 and "Traceback" not in captured.err
    tasks = json.loads((out / "batch_manifest.json").read_text())["tasks"]
    summaries = {r["summary"]["subject"]: r["summary"] for r in tasks.values() if r.get("summary", {}).get("verdict")}
    assert {s: v["verdict"] for s, v in summaries.items()} == {"S01": "INCOMPLETE", "S02": "INCOMPLETE"}
    assert any("evaluation trial tennis_01 (tennis): not scored at all" in w for w in summaries["S01"]["not_scored"])
    assert any(w.startswith("partly scored: evaluation trial jump_01") and "frames 97..159 (63: " in w
               for w in summaries["S02"]["not_scored"])
    report = (out / "dataset_report.html").read_text(encoding="utf-8")
    assert "partly scored: evaluation trial jump_01" in report and "tennis_01 (tennis): not scored at all" in report


# -- bounded work for any file (issue 26) ---------------------------------------------

_LAUNCH = textwrap.dedent("""
    import resource, runpy, sys
    memory, cpu, report = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu))
    sys.argv = ["sportspose", *sys.argv[4:]]
    try:
        runpy.run_module("sportspose.qa", run_name="__main__")
    finally:  # VmHWM is this process image's own peak RSS (wait4's ru_maxrss also counts the parent's, copied at fork)
        with open("/proc/self/status") as status, open(report, "w") as out:
            out.write(next(line.split()[1] for line in status if line.startswith("VmHWM:")))
""")


def bounded_run(argv, *, cwd, memory_mib=2048, cpu_s=60):
    """(exit code, stderr, peak RSS MiB, CPU s) of the CLI in a child held by resource limits.

    The child sets its own address-space and CPU limits before it imports
    anything (a blow-up ends there instead of in the machine's memory) and
    reports its peak RSS (VmHWM) as it exits; a child that never reports
    counts as infinitely large. CPU time comes from wait4, not a wall clock:
    the machine may be loaded.
    """
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "vmhwm"
        proc = subprocess.Popen([sys.executable, "-c", _LAUNCH, str(memory_mib * 2**20), str(cpu_s), str(report),
                                 *map(str, argv)], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
        err = proc.stderr.read().decode()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        rss_mib = int(report.read_text()) / 1024 if report.is_file() else float("inf")
    return proc.returncode, err, rss_mib, usage.ru_utime + usage.ru_stime


def _pkl_shared_nest(levels=60):
    import pickle
    x = [1.0]
    for _ in range(levels):
        x = [x, x]                     # one list referenced twice per level: 2^60 elements to walk
    return pickle.dumps({"cam_01": {"f": x, "c": [960.0, 600.0], "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 3.0]}},
                        protocol=4)


def _pkl_huge_memo():
    import pickle
    # EMPTY_LIST, LONG_BINPUT 2^32 - 2 (CPython's unpickler grows its memo to that many slots), STOP
    return pickle.PROTO + b"\x04" + pickle.EMPTY_LIST + pickle.LONG_BINPUT + struct_le(2**32 - 2) + pickle.STOP


def struct_le(n):
    import struct
    return struct.pack("<I", n)


def _pkl_deep(levels=400):
    import pickle
    return pickle.PROTO + b"\x02" + pickle.EMPTY_LIST * levels + pickle.APPEND * (levels - 1) + pickle.STOP


_YAML_HEAD = "%YAML:1.0\n---\n"
BOMBS = {
    "calib_shared.pkl": (_pkl_shared_nest, r"shared references expand it to more than [\d,]+ elements"),
    "calib_memo.pkl": (_pkl_huge_memo, r"memo index 4,294,967,294 beyond the \d+ opcodes read"),
    "calib_deep.pkl": (_pkl_deep, r"containers nest 33 deep"),
    "rows.yml": (lambda: (_YAML_HEAD + "camera_matrix: !!opencv-matrix\n   rows: 1000000000\n   cols: 1000\n"
                          "   dt: d\n   data: [ 1., 0., 0. ]\nimage_width: 10\nimage_height: 10\n").encode(),
                 r"line 4: matrix rows is '1000000000' but expected an integer from 1 to 10000"),
    "product.yml": (lambda: (_YAML_HEAD + "K: !!opencv-matrix\n   rows: 10000\n   cols: 10000\n   dt: d\n"
                             "   data: [ 1. ]\n").encode(), r"a matrix claims 10000 rows x 10000 cols"),
    "sizes.yml": (lambda: (_YAML_HEAD + "K: !!opencv-nd-matrix\n   sizes: [ 5000, 5000, 5000 ]\n   dt: d\n"
                           "   data: [ 1. ]\n").encode(), r"matrix sizes claim 125,000,000,000 elements"),
    "channels.yml": (lambda: (_YAML_HEAD + "K: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: \"100000000d\"\n"
                              "   data: [ 1. ]\n").encode(), r"dt '100000000d' claims 100000000 channels"),
    "rows.xml": (lambda: ('<?xml version="1.0"?>\n<opencv_storage>\n<K type_id="opencv-matrix"><rows>3</rows>'
                          "<cols>999999999</cols><dt>d</dt><data>1.</data></K>\n</opencv_storage>\n").encode(),
                 r"matrix cols is '999999999' but expected an integer from 1 to 10000"),
    "deep.yml": (lambda: (_YAML_HEAD + "K: " + "[" * 400 + "]" * 400 + "\n").encode(), r"nested 17 deep on line 3"),
    "deep.xml": (lambda: ('<?xml version="1.0"?>\n<opencv_storage>' + "<a>" * 100 + "</a>" * 100
                          + "</opencv_storage>\n").encode(), r"nested 17 deep on line 2"),
    "garbage.yml": (lambda: bytes(range(256)) * 3, r"byte 0x80 at offset 128 is not UTF-8 text"),
    "nul.yml": (lambda: (_YAML_HEAD + "K: [1, 2]\x00\x01\n").encode(), r"control byte 0x00 on line 3"),
    "laughs.qca.txt": (lambda: ('<?xml version="1.0"?>\n<!DOCTYPE c [<!ENTITY a "aaaaaaaaaa">'
                                + "".join(f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">'
                                          for i in range(9))
                                + ']>\n<calibration><cameras><camera serial="&j;"/></cameras></calibration>\n'
                                ).encode(), r"holds a <!DOCTYPE> or <!ENTITY> declaration"),
}


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_tiny_calibration_file_that_claims_gigabytes_is_refused_in_bounded_memory(tmp_path, name):
    make, message = BOMBS[name]
    data = make()
    assert len(data) < 1024
    (tmp_path / name).write_bytes(data)
    code, err, rss_mib, cpu_s = bounded_run(["calibration", "convert", name, "out.toml"], cwd=tmp_path)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err[-2000:]
    assert name in lines[0] and re.search(message, lines[0]), lines[0]
    assert rss_mib < 500 and cpu_s < 5, (rss_mib, cpu_s)
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_the_pickle_bounds_keep_an_ordinary_calibration(tmp_path):
    import pickle

    from sportspose.pipeline.camera.importers import from_calib_pkl
    from sportspose.pipeline.camera.pickle_guard import check_pickle

    shared = np.arange(3.0)
    cams = {f"cam_{i}": {"f": np.array([1000.0, 1000.0]), "c": np.array([960.0, 600.0]), "k": np.zeros(8),
                         "R": np.eye(3), "T": shared, "size": [1920, 1200]} for i in range(7)}
    for protocol in range(0, pickle.HIGHEST_PROTOCOL + 1):
        data = pickle.dumps(cams, protocol=protocol)
        check_pickle(data, "x.pkl")                     # the same array under 7 cameras is a bounded share
        (tmp_path / "c.pkl").write_bytes(data)
        group = from_calib_pkl(tmp_path / "c.pkl")
        assert [c.name for c in group] == list(cams)
    with pytest.raises(InputError, match=r"x.pkl: refused before unpickling: a container holds itself"):
        loop = []
        loop.append(loop)
        check_pickle(pickle.dumps(loop), "x.pkl")
    with pytest.raises(InputError, match=r"shared references expand"):
        check_pickle(pickle.dumps([[shared] * 1000] * 1000, protocol=4), "x.pkl", max_elements=100_000)


def test_fifo_and_device_inputs_say_what_they_are(tmp_path, capsys):
    os.mkfifo(tmp_path / "calib.pkl")
    code, err = run_cli(["calibration", "convert", tmp_path / "calib.pkl", tmp_path / "c.toml"], capsys)
    assert code == 2 and err == [f"sportspose calibration: error: calibration file {tmp_path / 'calib.pkl'} is a FIFO "
                                 "(named pipe), not a regular file"]
    code, err = run_cli(["calibration", "convert", "/dev/zero", tmp_path / "c.toml", "--from", "yaml"], capsys)
    assert code == 2 and "calibration file /dev/zero is a device, not a regular file" in err[0]
    (tmp_path / "s").mkdir()
    os.mkfifo(tmp_path / "s" / "session.toml")
    code, err = run_cli(["reconstruct", tmp_path / "s", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "is a FIFO (named pipe), not a regular file" in err[0]


# -- writes only inside --out (issue 26) ------------------------------------------------

def _link_cases(session, tmp_path):
    """(argv, the link inside --out that the command would write through) for every command."""
    res = tmp_path / "res.json"
    res.write_text(json.dumps([{"image_id": i, "keypoints": [10.0, 20.0, 0.9] * 17, "score": 1.0} for i in range(4)]))
    out = tmp_path / "out"
    from sportspose.pipeline.io.arrays import save_poses3d
    poses3d = tmp_path / "walk.npz"
    t = np.linspace(0, 2, 180)[:, None, None]
    save_poses3d(poses3d, np.random.default_rng(0).normal(0, 50, (1, 17, 3)) + 1000 * np.sin(t) + [0, 0, 1000],
                 fps=90.0)
    return {
        "reconstruct": (["reconstruct", session, "--trial", "jump_01", "--out", out, "--no-progress"], out / "jump_01"),
        "qa": (["qa", session, "--out", out, "--no-camera-check"], out / "poses3d"),
        "stats": (["stats", poses3d, "--out", out], out / "kinematics.csv"),
        "board": (["board", "--out", out / "b.png", "--dpi", "20"], out / "b.png"),
        "calibration": (["calibration", "convert", session / "calibration.toml", out / "c.toml"], out / "c.toml"),
        "keypoints": (["keypoints", "import", "--from", "coco", f"cam_01={res}", "--out", out / "k.npz"],
                      out / "k.npz"),
        "batch": (["batch", tmp_path / "lab", "--out", out, "--steps", "reconstruct", "--workers", "1",
                   "--no-progress"], out / "sessions"),
        "check-cameras": (["check-cameras", session, "--trial", "jump_01", "--no-ablation", "--out", out,
                           "--no-progress"], out / "camera_check.csv"),
    }


@pytest.mark.parametrize("command", ["reconstruct", "qa", "stats", "board", "calibration", "keypoints", "batch",
                                     "check-cameras"])
def test_no_command_writes_through_a_link_that_leaves_out(session, tmp_path, command, capsys):
    if command == "batch":
        pytest.importorskip("distributed")
        (tmp_path / "lab").mkdir()
        (tmp_path / "lab" / "S01").symlink_to(session, target_is_directory=True)
    argv, link = _link_cases(session, tmp_path)[command]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(elsewhere / link.name if link.suffix else elsewhere, target_is_directory=not link.suffix)
    before = tree_hashes(session)
    code, err = run_cli(argv, capsys)
    assert code == 2 and len(err) == 1, err
    assert "outside the output folder" in err[0] or "is a symbolic link" in err[0], err[0]
    assert list(elsewhere.iterdir()) == [] and tree_hashes(session) == before


def test_the_output_roots_guard_every_atomic_write(tmp_path):
    from sportspose.protocols.files import output_roots

    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "sub").symlink_to(elsewhere, target_is_directory=True)
    with output_roots(out):
        write_text_atomic(out / "a" / "b.txt", "ok")                  # a new folder inside is fine
        for target in (out / "sub" / "x.txt", out / "sub" / "deeper" / "x.txt", tmp_path / "x.txt"):
            with pytest.raises(InputError, match=r"outside the output folder .*refusing to write there"):
                write_text_atomic(target, "no")
        with output_roots(elsewhere):                                 # a nested root (demo's temporary session)
            write_text_atomic(out / "sub" / "x.txt", "yes")
    assert (out / "a" / "b.txt").read_text() == "ok" and (elsewhere / "x.txt").read_text() == "yes"
    assert not (elsewhere / "deeper").exists() and not (tmp_path / "x.txt").exists()
    write_text_atomic(tmp_path / "free.txt", "no roots: anywhere")    # outside the CLI, the caller decides


@pytest.mark.parametrize("target", ["/dev/null.png", "/dev/shm/../null.png", "/proc/self/x.png"])
def test_device_folders_are_never_outputs(target, capsys):
    code, err = run_cli(["board", "--out", target, "--dpi", "20"], capsys)
    assert code == 2 and len(err) == 1 and "devices and kernel files" in err[0], err
    assert not Path("/dev/null.png").exists()


def test_check_cameras_with_a_read_only_out_fails_before_its_work(session, tmp_path, capsys):
    import time
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        start = time.process_time()
        code, err = run_cli(["check-cameras", session, "--out", out / "check", "--no-progress"], capsys)
        assert code == 2 and "is not writable (Permission denied); nothing was done" in err[0]
        assert time.process_time() - start < 5
    finally:
        out.chmod(0o755)


def test_a_full_disk_names_the_file(tmp_path):
    from sportspose.protocols.files import atomic_path

    with pytest.raises(OSError) as info:
        with atomic_path(tmp_path / "table.csv"):
            raise OSError(28, "No space left on device")             # as write() raises it: no filename
    assert info.value.filename == str(tmp_path / "table.csv") and info.value.strerror == "No space left on device"
    assert list(tmp_path.iterdir()) == []


# -- filter and solver bounds (issue 26) ------------------------------------------------

def test_a_cutoff_the_trial_cannot_realise_is_refused_naming_the_floor(session, tmp_path, capsys):
    code, err = run_cli(["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / "r", "--cutoff-hz", "1e-8",
                         "--no-progress"], capsys)
    kp = session / "trials" / "jump_01" / "keypoints2d.npz"
    assert code == 2 and err == [f"sportspose reconstruct: error: trial jump_01 ({kp}): --cutoff-hz 1e-08 is below "
                                 "0.5357 Hz, the lowest frequency its 150 frames at 90 Hz hold (one cycle over them "
                                 "and the filter's padding); give at least 0.5357 Hz"]   # 90 Hz / (150 + 2 x 9)
    assert not (tmp_path / "r").exists()
    assert run_cli(["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / "r", "--cutoff-hz", "0.536",
                    "--no-progress"], capsys)[0] == 0                # the floor itself is realised
    poses = tmp_path / "r" / "jump_01" / "poses3d.npz"
    code, err = run_cli(["stats", poses, "--out", tmp_path / "s", "--cutoff", "1e-8"], capsys)
    assert code == 2 and len(err) == 1
    assert "dataset 'poses3d', sequence 'jump_01': cutoff 1e-08 Hz is below 0.5357 Hz, the lowest frequency a " \
           "150-frame series at 90 Hz holds" in err[0]


def test_the_filter_floor_against_scipy():
    from scipy.signal import butter, sosfiltfilt

    from sportspose.pipeline.reconstruction.filtering import butterworth_filter

    x = np.random.default_rng(1).normal(size=(200, 3))
    np.testing.assert_allclose(butterworth_filter(x, 0.45, fs=90.0),
                               sosfiltfilt(butter(2, 0.45, fs=90.0, output="sos"), x, axis=0), atol=1e-12)
    from sportspose.pipeline.reconstruction.filtering import lowest_cutoff, min_filter_length
    assert lowest_cutoff(200, fs=90.0) == pytest.approx(90.0 / (200 + 2 * (min_filter_length() - 1)))
    with pytest.raises(InputError, match=r"cutoff 1e-08 Hz at 90 Hz is numerically singular; a 200-frame series "
                                         r"needs at least 0.4128 Hz"):
        butterworth_filter(x, 1e-8, fs=90.0)


@pytest.mark.parametrize("option, value, message", [
    ("--loss-scale", "1e-300", "loss_scale_px is 1e-300 px but must be at least 0.01 px"),
    ("--outlier-px", "1e-3", "outlier_px is 0.001 px but must be at least 0.1 px"),
])
def test_tiny_loss_scales_and_outlier_thresholds_are_refused_with_the_reason(tmp_path, option, value, message,
                                                                             capsys):
    code, err = run_cli(["calibrate", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "c.toml", option, value],
                        capsys)
    assert code == 2 and len(err) == 1 and message in err[0] and "0.03" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_the_loss_scale_floor_still_converges():
    from test_calibrate import _corner_problem

    from sportspose.pipeline.calibration.bundle_adjust import bundle_adjust, reprojection_residuals
    from sportspose.pipeline.calibration.params import MIN_LOSS_SCALE_PX

    rig, board, R, T, px, seen, noise = _corner_problem()
    ci, vi, pi = np.nonzero(seen)
    obs = px[ci, vi, pi] + noise[ci, vi, pi]
    cams = np.array([np.r_[c.rotation, c.translation, c.matrix[0, 0], c.matrix[1, 1], c.matrix[0, 2], c.matrix[1, 2],
                           c.distortion, np.zeros(8 - c.distortion.size)] for c in rig])
    start = cams.copy()
    start[1:, 3:6] += 15.0
    c, b, info = bundle_adjust(start, np.c_[R, T], board.points_3d, ci, vi, pi, obs, f_scale_px=MIN_LOSS_SCALE_PX)
    err = np.linalg.norm(reprojection_residuals(c, b, board.points_3d, ci, vi, pi, obs), axis=1)
    assert info.success and err.mean() < 0.3


# -- names that work everywhere (issue 26) -----------------------------------------------

@pytest.mark.parametrize("name, problem", [
    ("CON", "is the device name CON on Windows"),
    ("nul", "is the device name NUL on Windows"),
    ("com7.trial", "is the device name COM7 on Windows"),
    ("LPT1 ", "starts or ends with whitespace"),
    ("jump.", "ends with '.'"),
    ("jump\u00a001", "holds U+00A0 NO-BREAK SPACE, which prints like a space"),
    ("jump\u200b01", "holds a control character"),                       # zero-width space (format character)
    ("jump\u202f01", "holds U+202F NARROW NO-BREAK SPACE"),
    ("jump\u300001", "holds U+3000 IDEOGRAPHIC SPACE"),
    ("\U0001f3be" * 100, "is 400 bytes in UTF-8 (a file name holds at most 255)"),
])
def test_trial_names_that_fail_on_some_system_are_refused_before_any_write(session, tmp_path, name, problem, capsys):
    _replace(session / "session.toml", 'name = "jump_01"', f'name = "{name}"')
    code, err = run_cli(["reconstruct", session, "--out", tmp_path / "out", "--no-progress"], capsys)
    assert code == 2 and len(err) == 1 and problem in err[0] and str(session / "session.toml") in err[0], err
    assert not (tmp_path / "out").exists()


def test_plain_names_still_pass():
    from sportspose.protocols.errors import check_plain_name

    for name in ("jump_01", "Tennis serve 2", "CONSOLE", "con-1", "NULL", "COM10", "sprint.v2", "Søren_01", "跳_01",
                 "\U0001f3be" * 63):
        assert check_plain_name("trial name", name) == name


def test_trial_names_differing_only_in_case_are_refused_naming_both(session, tmp_path, capsys):
    _replace(session / "session.toml", 'name = "tennis_01"', 'name = "Jump_01"')
    code, err = run_cli(["reconstruct", session, "--out", tmp_path / "out", "--no-progress"], capsys)
    assert code == 2 and len(err) == 1
    assert "trial name 'jump_01' and 'Jump_01' differ only in case or Unicode form" in err[0] or \
        "trial name 'Jump_01' and 'jump_01' differ only in case or Unicode form" in err[0], err[0]
    from sportspose.protocols.errors import check_unique_names
    with pytest.raises(InputError, match=r"camera name 'cam_\u00c5' and 'cam_A\u030a' differ only in case"):
        check_unique_names("camera name", ["cam_A\u030a", "cam_\u00c5"])   # decomposed and composed: one on APFS


def test_duplicate_camera_names_name_the_file(tmp_path, capsys):
    calib = (DATA_SAMPLES / "calibration.toml").read_text()
    (tmp_path / "c.toml").write_text(calib.replace('name = "cam_02"', 'name = "CAM_01"'))
    code, err = run_cli(["calibration", "convert", tmp_path / "c.toml", tmp_path / "d.toml"], capsys)
    assert code == 2 and err == [f"sportspose calibration: error: {tmp_path / 'c.toml'}: camera name 'CAM_01' and "
                                 "'cam_01' differ only in case or Unicode form (one file on macOS and Windows); "
                                 "camera names must be unique"]


def test_a_dataset_listing_one_session_twice_is_refused_naming_both(session, tmp_path, capsys):
    (tmp_path / "dataset.toml").write_text(f'[[session]]\npath = "{session}"\nname = "S01"\n\n'
                                           f'[[session]]\npath = "{session}/../session/"\nname = "S02"\n')
    code, err = run_cli(["batch", tmp_path / "dataset.toml", "--out", tmp_path / "out", "--steps", "stats"], capsys)
    assert code == 2 and len(err) == 1
    assert f"sessions 'S01' ({session}) and 'S02' ({session}/../session) are the same folder" in err[0], err[0]


# -- impossible rigs are named (issue 26) ------------------------------------------------

def _turned(cam):
    """The camera turned 180 deg about its own y axis, at the same place: it faces away from the scene."""
    import dataclasses

    from sportspose.pipeline.camera.rotation import matrix_to_rodrigues
    R = np.diag([-1.0, 1.0, -1.0]) @ cam.R
    return dataclasses.replace(cam, rotation=matrix_to_rodrigues(R), translation=-R @ cam.center)


def _rig_case(session, change_cameras=None, change_keypoints=None):
    import dataclasses

    rig = CameraGroup.from_toml(session / "calibration.toml")
    if change_cameras:
        CameraGroup(tuple(change_cameras(rig, dataclasses.replace)), rig.metadata).to_toml(session / "calibration.toml")
    if change_keypoints:
        path = session / "trials" / "jump_01" / "keypoints2d.npz"
        kp = load_keypoints2d(path)
        save_keypoints2d(path, change_keypoints(kp.keypoints.copy(), rig), kp.cameras, fps=kp.fps)


@pytest.mark.parametrize("case, message", [
    ("behind", r"the rig cannot triangulate: fewer than 2 of its 7 cameras can contribute \(cam_01: only 0% of the "
               r"[\d,]+ points triangulated from the detections lie in front of it"),
    ("identical", r"cameras cam_01, .*, cam_07 are too close together to triangulate: the widest pair \(cam_01, "
                  r"cam_02, 0 mm apart, 3000 mm from the scene\) sees it under 0.000 deg, but 2 px of detector noise"),
    ("outside", r"fewer than 2 of its 7 cameras can contribute \(cam_01: 100% of its [\d,]+ detections \(sampled\) "
                r"lie outside its 1920 x 1200 px image"),
    ("fold", r"fewer than 2 of its 7 cameras can contribute \(cam_01: its lens model folds back over 9\d% of the "
             r"image \(distortion -5,"),
])
def test_an_impossible_rig_is_an_error_before_any_reconstruction(session, tmp_path, case, message, capsys):
    cases = {
        "behind": dict(change_cameras=lambda rig, _: [_turned(c) for c in rig]),
        "identical": dict(change_cameras=lambda rig, rep: [rep(rig.cameras[0], name=c.name) for c in rig]),
        "outside": dict(change_keypoints=lambda kp, rig: kp + np.r_[1.2 * 1920, 0, 0]),
        "fold": dict(change_cameras=lambda rig, rep: [rep(c, distortion=np.r_[-5.0, c.distortion[1:]]) for c in rig]),
    }
    _rig_case(session, **cases[case])
    for argv in (["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / "out", "--no-progress"],
                 ["check-cameras", session, "--trial", "jump_01", "--out", tmp_path / "check", "--no-progress"]):
        code, err = run_cli(argv, capsys)
        assert code == 2 and len(err) == 1 and "jump_01/keypoints2d.npz: " in err[0], err
        assert re.search(message, err[0]), err[0]
    assert not (tmp_path / "out" / "jump_01").exists()


def test_one_camera_facing_away_is_named_and_the_others_reconstruct(session, tmp_path, capsys):
    _rig_case(session, change_cameras=lambda rig, _: [_turned(c) if c.name == "cam_03" else c for c in rig])
    code = main(["reconstruct", str(session), "--trial", "jump_01", "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0 and "jump_01: camera cam_03: only 0% of the" in err and "lie in front of it" in err
    poses = load_poses3d(tmp_path / "out" / "jump_01" / "poses3d.npz")
    assert np.isfinite(poses.joints).mean() > 0.95


def test_the_rig_check_on_a_synthetic_rig_against_its_geometry():
    from sportspose.pipeline.reconstruction.rig_check import MAX_DEPTH_ERROR, check_rig
    from sportspose.qa.synth.rig import make_rig

    rig = make_rig(seed=0)
    X = np.random.default_rng(0).normal(0, 300, (40, 17, 3)) + [0, 0, 1000]
    kp = np.concatenate([np.moveaxis(rig.project(X), 2, 1), np.ones((40, len(rig), 17, 1))], axis=-1)
    result = check_rig(kp, rig)
    assert result.unusable == {} and result.warnings == ()
    # the widest pair's angle, computed independently: the cameras' directions from the scene's median point
    centre = np.median(X.reshape(-1, 3), axis=0)
    d = rig.centers - centre
    d /= np.linalg.norm(d, axis=1)[:, None]
    widest = np.degrees(np.arccos(np.clip(d @ d.T, -1, 1)).max())
    assert result.best_angle_deg == pytest.approx(widest, abs=0.5)
    # noise that the widest pair cannot overcome: sqrt(2) sigma / (f angle) > MAX_DEPTH_ERROR
    f = float(np.median([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in rig]))
    sigma = 1.01 * np.radians(widest) * f * MAX_DEPTH_ERROR / np.sqrt(2)
    with pytest.raises(InputError, match="too close together to triangulate"):
        check_rig(kp, rig, noise_px=sigma)
    check_rig(kp, rig, noise_px=0.97 * sigma)


def test_check_cameras_never_says_none_above_the_ceiling_and_ablation_drops_absurd_values():
    import pandas as pd

    from sportspose.qa.validation.camera_ablation import HELDOUT, MAX_VALUE, drop_absurd
    from sportspose.qa.validation.camera_check import ALL_TRIALS, CameraCheck, HeldOut

    rows = [{"camera": c, "trial": ALL_TRIALS, "median_px": v, "flag": "ok"} for c, v in (("a", 2000.0), ("b", 20.0))]
    check = CameraCheck((HeldOut("t", ("a", "b"), np.zeros((2, 1, 17, 2))),), pd.DataFrame(rows), pd.DataFrame(),
                        ceilings_px=(56.6, 56.6))
    assert check.flagged == () and check.above_ceiling == {"a": 2000.0}
    assert check.flag_line() == ("flagged: none; above the ceiling (2.5% of the image diagonal) of the median held-out "
                                 "error: a 2000 px: the calibration or the keypoints do not fit this footage")
    assert not check.passed and check.verdict.startswith("FAIL: held-out error above 2.5% of the image diagonal for a")
    notes = []
    values = drop_absurd({(1, 1): 12.0, (1, 0): 3.05e17}, {(1, 1): "a+b", (1, 0): "a"}, HELDOUT, notes)
    assert values[(1, 1)] == 12.0 and np.isnan(values[(1, 0)]) and MAX_VALUE < 3.05e17
    assert notes == [f"1 rig(s) judged beyond {MAX_VALUE:g} px (first a: 3.05e+17 px): not a measurement, the rig "
                     "cannot triangulate; left empty"]


# -- silent all-missing cameras are errors naming the camera (issue 26) ---------------------

def test_a_person_beyond_every_files_people_names_the_camera(tmp_path, capsys):
    for cam in ("cam_01", "cam_02"):
        folder = tmp_path / cam
        folder.mkdir()
        for f in range(3):
            (folder / f"t_{f:012d}_keypoints.json").write_text(json.dumps(
                {"version": 1.3, "people": [{"pose_keypoints_2d": [10.0, 20.0, 0.9] * 17}]}))
    argv = ["keypoints", "import", "--from", "openpose", f"cam_01={tmp_path / 'cam_01'}",
            f"cam_02={tmp_path / 'cam_02'}", "--out", tmp_path / "kp.npz"]
    code, err = run_cli([*argv, "--person", "100000"], capsys)
    assert code == 2 and err == [f"sportspose keypoints: error: {tmp_path / 'cam_01'}: camera cam_01 has no detection "
                                 "in any of its 3 frames (person 100000 is beyond every file's 'people' or has no "
                                 "keypoints in any); it would be an all-missing camera"]
    assert not (tmp_path / "kp.npz").exists()
    assert run_cli([*argv, "--person", "0"], capsys)[0] == 0


def test_an_empty_coco_results_list_names_the_camera(tmp_path, capsys):
    full, empty = tmp_path / "a.json", tmp_path / "b.json"
    full.write_text(json.dumps([{"image_id": i, "keypoints": [10.0, 20.0, 0.9] * 17, "score": 1.0} for i in range(4)]))
    empty.write_text("[]")
    code, err = run_cli(["keypoints", "import", "--from", "coco", f"cam_01={full}", f"cam_02={empty}", "--out",
                         tmp_path / "kp.npz"], capsys)
    assert code == 2 and len(err) == 1
    assert f"{empty}: camera cam_02 has no detection in any of its 4 frames (its results file lists no result" in err[0]


def test_a_model_that_returns_nan_names_the_camera(tmp_path):
    from test_detect import make_session

    from sportspose.pipeline.detection.detect import detect_videos

    class NanForCam03:
        def reset(self):
            pass

        def detect(self, frames, cameras):
            out = np.full((len(cameras), 17, 3), 0.9)
            out[..., :2] = 10.0
            out[list(cameras).index("cam_03")] = np.nan          # a broken model: NaN for one view
            return out

    root = make_session(tmp_path)
    videos = {c: root / "trials" / "t1" / "videos" / f"{c}.avi" for c in ("cam_01", "cam_03")}
    with pytest.raises(InputError, match=r"cam_03.avi: camera cam_03 has no detection in any of its 3 frames \(the "
                                         r"model found no person, or returned NaN"):
        detect_videos(videos, NanForCam03())


def test_stats_on_an_all_missing_input_is_an_error_not_tables_of_zero(tmp_path, capsys):
    from sportspose.pipeline.io.arrays import save_poses3d

    save_poses3d(tmp_path / "void.npz", np.full((50, 17, 3), np.nan), fps=90.0)
    code, err = run_cli(["stats", tmp_path / "void.npz", "--out", tmp_path / "out"], capsys)
    assert code == 2 and err == ["sportspose stats: error: dataset 'void': none of its 50 frames gives a wrist, ankle "
                                 "or hip position in consecutive frames (all missing?): every table would hold "
                                 "n_samples 0"]
    assert not (tmp_path / "out" / "kinematics.csv").exists()


def test_an_npz_with_two_members_of_one_name_is_refused(tmp_path, capsys):
    import warnings as _warnings

    good = io.BytesIO()
    np.save(good, np.zeros((2, 1, 17, 3)))
    other = io.BytesIO()
    np.save(other, np.ones((2, 1, 17, 3)))
    path = tmp_path / "kp.npz"
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore", UserWarning)          # zipfile: "Duplicate name"
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("keypoints.npy", good.getvalue())
            zf.writestr("keypoints.npy", other.getvalue())
            zf.writestr("cameras.npy", b"")
    with pytest.raises(InputError, match=r"kp.npz: the zip holds 2 members named 'keypoints.npy'; an .npz has one"):
        load_keypoints2d(path)


def test_fifo_and_device_npz_inputs_say_what_they_are(tmp_path):
    os.mkfifo(tmp_path / "kp.npz")
    with pytest.raises(InputError, match=r"kp.npz is a FIFO \(named pipe\), not a regular file"):
        load_keypoints2d(tmp_path / "kp.npz")
    with pytest.raises(InputError, match=r"/dev/zero is a device, not a regular file"):
        load_keypoints2d("/dev/zero")


def test_a_huge_max_lag_costs_no_more_than_the_recording_allows():
    import tracemalloc

    from sportspose.qa.validation.sync import cross_correlate_lag

    rng = np.random.default_rng(4)
    ref = rng.normal(size=(68, 17, 3))
    sig = ref[3:63] + rng.normal(0, 0.01, (60, 17, 3))          # markerless frame i = marker frame i + 3
    tracemalloc.start()
    lag, corr = cross_correlate_lag(ref, sig, offset=0, max_lag=100_000, min_overlap=20)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20 * 2**20          # 89 lags scored; all 200,001 would hold 200,001 x 60 x 51 floats (4.9 GB)
    assert lag == 3 and corr > 0.99
    assert cross_correlate_lag(ref, sig, offset=0, max_lag=10, min_overlap=20) == (lag, corr)
    assert cross_correlate_lag(ref, sig, offset=500, max_lag=10, min_overlap=20)[0] is None   # no overlap at all


@pytest.mark.parametrize("target, command", [
    ("trials/jump_01/markers.c3d", "qa"),
    ("calibration.toml", "reconstruct"),
    ("trials/jump_01/keypoints2d.npz", "reconstruct"),
    ("session.toml", "reconstruct"),
])
@pytest.mark.parametrize("kind", ["fifo", "dev_zero"])
def test_every_session_input_that_is_a_fifo_or_device_says_what_it_is(session, tmp_path, target, command, kind,
                                                                      capsys):
    path = session / target
    path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    extra = ["--no-camera-check"] if command == "qa" else ["--trial", "jump_01", "--no-progress"]
    code, err = run_cli([command, session, "--out", tmp_path / "out", *extra], capsys)
    what = "a FIFO (named pipe)" if kind == "fifo" else "a device"
    assert code == 2 and len(err) == 1 and f"{path} is {what}, not a regular file" in err[0], err


def test_an_out_under_a_file_fails_before_the_rig_check_does_any_work(session, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, err = run_cli(["check-cameras", session, "--out", tmp_path / "file" / "check", "--no-progress"], capsys)
    assert code == 2 and len(err) == 1 and "is not writable" in err[0] and "nothing was done" in err[0], err


@pytest.mark.parametrize("option, value, message", [
    ("--noise-px", "1e-300", "noise_px is 1e-300 px but must be at least 0.05 px"),
    ("--outlier-significance", "1e-300", "outlier_significance is 1e-300 but must be at least 1e-12"),
])
def test_tiny_reconstruction_noise_and_significance_are_refused_with_the_reason(session, tmp_path, option, value,
                                                                                message, capsys):
    from scipy.stats import chi2

    code, err = run_cli(["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / "o", option, value,
                         "--no-progress"], capsys)
    assert code == 2 and len(err) == 1 and message in err[0] and not (tmp_path / "o").exists()
    if option == "--outlier-significance":          # the 7.4 sigma the message states, from scipy
        assert np.sqrt(chi2.isf(1e-12, 2)) == pytest.approx(7.4, abs=0.05)


def test_duplicate_cameras_of_an_imported_calibration_name_the_file(tmp_path, capsys):
    import pickle

    cams = [{"name": n, "f": [1000.0, 1000.0], "c": [960.0, 600.0], "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 3.0]}
            for n in ("cam_01", "cam_01")]
    (tmp_path / "c.pkl").write_bytes(pickle.dumps(cams))
    code, err = run_cli(["calibration", "convert", tmp_path / "c.pkl", tmp_path / "c.toml"], capsys)
    assert code == 2 and err == [f"sportspose calibration: error: {tmp_path / 'c.pkl'}: camera name 'cam_01' appears "
                                 "more than once; camera names must be unique"]


def test_every_command_declares_the_output_root_the_guard_holds_it_to():
    """Each subcommand writes under an option the CLI hands to output_roots (--out, OUT, --poses3d-dir)."""
    import argparse

    from sportspose.qa.cli import COMMANDS, _output_roots, build_parser

    def leaves(parser, prefix=()):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield prefix, parser
        for action in subs:
            for name, sub in action.choices.items():
                yield from leaves(sub, prefix + (name,))

    found = {}
    for path, parser in leaves(build_parser()):
        dests = {a.dest for a in parser._actions}
        found[path] = dests & {"out", "output"}
        assert found[path], f"sportspose {' '.join(path)} has no output option the guard knows"
    assert {p[0] for p in found} == set(COMMANDS)
    ns = argparse.Namespace(out="/data/o", poses3d_dir="/data/p")
    assert _output_roots(ns) == ["/data/o", "/data/p"]
    assert _output_roots(argparse.Namespace(out="/data/b.png")) == ["/data"]      # a file: its folder
    assert _output_roots(argparse.Namespace(output="/data/calib")) == ["/data"]    # OUT is always a file


def test_markers_that_stop_tracking_are_partly_scored(scene_copy, tmp_path, capsys):
    def stop(p, _):
        p[120:] = np.nan                         # every marker invalid from marker frame 120 on (file length kept)
        return p
    _rewrite_markers(scene_copy / "trials" / "tennis_01" / "markers.c3d", stop)
    code, out, _ = _qa(scene_copy, tmp_path / "out", capsys)
    assert code == 0 and "PASS" not in out.split("All errors in mm.")[1]
    assert ("warning: partly scored: evaluation trial tennis_01: " in out and "covers 117 of its 160 markerless "
            "frames; frames 117..159 (43: 43 where every marker is a gap)" in out), out


def test_bounded_run_measures_the_child_not_this_process():
    ballast = np.ones(300 * 2**20 // 8)                   # 300 MiB here: a forked child would start with them
    code, err, rss_mib, cpu_s = bounded_run(["--version"], cwd=REPO)
    assert code == 0 and rss_mib < 250 and ballast.sum() > 0, (rss_mib, err)


def test_a_one_camera_trial_names_its_file(session, tmp_path, capsys):
    path = session / "trials" / "jump_01" / "keypoints2d.npz"
    kp = load_keypoints2d(path)
    save_keypoints2d(path, kp.keypoints[:, :1], kp.cameras[:1], fps=kp.fps)
    code, err = run_cli(["reconstruct", session, "--trial", "jump_01", "--out", tmp_path / "o", "--no-progress"],
                        capsys)
    assert code == 2 and err == [f"sportspose reconstruct: error: {path}: keypoints has 1 camera(s) but a "
                                 "reconstruction needs 2 to 63 cameras"]
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
    rig = CameraGroup.from_toml(session / "calibration.toml")
    with pytest.raises(InputError, match=r"^k.npz: keypoints has 1 camera\(s\) \(cam_01\) but a reconstruction "
                                         r"needs 2 to 63 cameras$"):
        reconstruct_trial(kp.keypoints[:, :1], rig.subset(["cam_01"]), fps=90.0, source="k.npz")
