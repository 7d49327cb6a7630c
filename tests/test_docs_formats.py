"""docs/formats.md documents every key the readers accept and every column and file the writers produce.

The keys are taken from the readers' own source (the key names passed to
``get_key`` / ``get_number`` and the like), so a key added to a reader
without a word in docs/formats.md fails here.
"""
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "formats.md").read_text(encoding="utf-8")
FENCED = re.findall(r"```[a-z]*\n(.*?)```", DOC, flags=re.S)
# Everything written `like this` in the prose and tables, split into its words.
SPANS = re.findall(r"`([^`\n]+)`", re.sub(r"```[a-z]*\n.*?```", "", DOC, flags=re.S))
CODE_WORDS = {w for span in SPANS for w in re.findall(r"[A-Za-z_][A-Za-z0-9_.]*", span)}
# Key names also count where they stand in a TOML example block.
TOML_KEYS = set(re.findall(r"^\s*\[*([A-Za-z_][A-Za-z0-9_]*)\]*\s*=?", "\n".join(
    re.findall(r"```toml\n(.*?)```", DOC, flags=re.S)), flags=re.M))
# The helpers that read one key: the key is their second positional argument.
KEY_READERS = {"get_key", "get_number", "_path", "_length", "_count", "_mm_pair"}


def keys_read_by(module):
    """String keys a reader module asks for, plus the string tuples it names ``*_KEYS``."""
    tree = ast.parse((ROOT / module).read_text(encoding="utf-8"))
    keys = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) in KEY_READERS:
            if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                keys.add(node.args[1].value)
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "").endswith("_KEYS") for t in node.targets):
            for const in ast.walk(node.value):
                if isinstance(const, ast.Constant) and isinstance(const.value, str):
                    keys.add(const.value)
    return keys


def documented(name):
    return name in CODE_WORDS or name in TOML_KEYS


@pytest.mark.parametrize("module, least", [
    ("protocols/session.py", {"subject", "fps", "calibration", "markerset", "trial", "name", "kind", "activity",
                              "marker_frame_offset", "keypoints2d", "poses3d", "markers", "videos"}),
    ("protocols/board.py", {"type", "dictionary", "marker_length_mm", "squares_x", "inner_corners_x", "corner_mm"}),
    ("protocols/markerset.py", {"name", "markers", "triplets"}),
    ("qa/batch/dataset.py", {"name", "session", "path"}),
])
def test_every_key_a_reader_accepts_is_documented(module, least):
    keys = keys_read_by(module)
    assert least <= keys, f"the scan of {module} missed {least - keys}: the test no longer sees the reader"
    missing = sorted(k for k in keys if not documented(k))
    assert not missing, f"docs/formats.md does not document {module}'s keys {missing}"


def test_calibration_keys_are_documented():
    src = (ROOT / "pipeline/camera/group.py").read_text(encoding="utf-8")
    tree = ast.parse(src)
    fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "_camera_from_table")
    keys = {c.value for c in ast.walk(fn) if isinstance(c, ast.Constant) and isinstance(c.value, str)
            and re.fullmatch(r"[a-z_]+", c.value)}
    assert {"size", "matrix", "distortions", "rotation", "translation", "name", "fisheye"} <= keys
    assert all(documented(k) for k in keys), sorted(k for k in keys if not documented(k))
    assert documented("metadata") and documented("frame_offsets") and documented("adjusted")


def test_npz_keys_are_documented():
    from sportspose.pipeline.reconstruction.reconstruct import Reconstruction
    tree = ast.parse((ROOT / "pipeline/io/arrays.py").read_text(encoding="utf-8"))
    read = {n.args[0].value for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, "attr", None) == "read" and n.args and isinstance(n.args[0], ast.Constant)}
    read |= {n.args[1].value for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, "id", None) == "_read_names" and isinstance(n.args[1], ast.Constant)}
    assert {"keypoints", "cameras", "joints", "fps"} <= read
    fn = ast.parse(Path(__import__("inspect").getsourcefile(Reconstruction)).read_text(encoding="utf-8"))
    method = next(n for n in ast.walk(fn) if isinstance(n, ast.FunctionDef) and n.name == "npz_extras")
    extras = {k.value for d in ast.walk(method) if isinstance(d, ast.Dict) for k in d.keys
              if isinstance(k, ast.Constant)}
    extras |= {s.slice.value for s in ast.walk(method) if isinstance(s, ast.Subscript)
               and isinstance(s.slice, ast.Constant)}
    assert {"subsets", "reprojection_error", "path_noise_px"} <= extras
    for key in sorted(read | extras | {"joint_names", "people", "frames_tracked"}):
        assert documented(key), key


def test_every_column_written_is_documented():
    from sportspose.qa.batch.dataset_report import TABLE_COLUMNS
    from sportspose.qa.batch.runner import ERROR_COLUMNS
    from sportspose.qa.stats.compute import CURVE_COLUMNS, KINEMATICS_COLUMNS, LOCAL_MOVEMENT_COLUMNS
    from sportspose.qa.validation.calibration_report import COLUMNS as CALIBRATION_COLUMNS
    from sportspose.qa.validation.camera_ablation import ABLATION_COLUMNS
    from sportspose.qa.validation.camera_check import CHECK_COLUMNS, JOINT_COLUMNS
    from sportspose.qa.validation.tables import PER_ACTIVITY_COLUMNS, PER_JOINT_COLUMNS, PROTOCOL_FIT_COLUMNS
    tables = (TABLE_COLUMNS, ERROR_COLUMNS, CURVE_COLUMNS, KINEMATICS_COLUMNS, LOCAL_MOVEMENT_COLUMNS,
              CALIBRATION_COLUMNS, ABLATION_COLUMNS, CHECK_COLUMNS, JOINT_COLUMNS, PER_ACTIVITY_COLUMNS,
              PER_JOINT_COLUMNS, PROTOCOL_FIT_COLUMNS)
    missing = sorted({c for cols in tables for c in cols if c not in CODE_WORDS})
    assert not missing, f"columns written but not in docs/formats.md: {missing}"


# The contract's own names (the shared FORMATS.md, which the tests may not read): keys, files and columns
# that other developers' work writes, listed here so that docs/formats.md keeps them.
CONTRACT = """camera_frame_offsets frame_offsets people frames_tracked marker_frame_offset
per_activity.csv per_joint.csv protocol_fit.csv report.html camera_check.csv camera_check_joints.csv
camera_ablation.csv frame_offset frame_offset_se out_of_sync heldout_px total_mean_error_mm
_refine.csv rotation_change_deg centre_change_mm heldout_before_px heldout_after_px compare.csv
focal_diff_pct principal_point_diff_px distortion_diff_mean_px distortion_diff_max_px rotation_diff_deg
centre_diff_mm board_scores.csv board_geometry_median_mm heldout_median_px kinematics.csv local_movement.csv
local_movement_curve.csv speed_cdf.png acceleration_cdf.png local_movement.png legacy_pattern inverted""".split()


@pytest.mark.parametrize("name", CONTRACT)
def test_the_contracts_names_are_documented(name):
    assert documented(name) or any(name in span for span in SPANS), name


def test_the_csv_convention_is_stated():
    section = DOC.split("## CSV conventions", 1)[1]
    assert "header row" in section and "NaN" in section and "empty field" in section
