"""FORMATS.md "CSV conventions": one writer, a header row, and a missing number (NaN) as an empty field.

Every CSV the program writes goes through ``sportspose.protocols.csvfile``; each
writer is driven here with a NaN and its file read back with the csv module.
"""
import ast
import csv
import dataclasses
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sportspose.pipeline.io.exports import export_csv
from sportspose.protocols.csvfile import csv_field, csv_text, write_csv
from sportspose.qa.batch.dataset_report import write_dataset_outputs
from sportspose.qa.validation import tables

ROOT = Path(__file__).resolve().parents[1]


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def test_field_text_of_every_kind_of_value():
    assert csv_field(float("nan")) == "" and csv_field(np.float32("nan")) == "" and csv_field(None) == ""
    assert csv_field(1.23456) == "1.2346" and csv_field(np.float32(0.5)) == "0.5000"
    assert csv_field(float("inf")) == "inf" and csv_field(-np.inf) == "-inf"      # a number, not a gap
    assert csv_field(np.int64(7)) == "7" and csv_field(3) == "3"
    assert csv_field(True) == "True" and csv_field(np.bool_(False)) == "False"
    assert csv_field("a,b") == "a,b"                                                 # quoted by the writer
    assert csv_field(0.1, None) == "0.1" and csv_field(1e-300, None) == "1e-300"


def test_text_round_trips_and_quotes_only_where_needed():
    rng = np.random.default_rng(3)
    values = rng.normal(0, 1e3, 50) * 10.0 ** rng.integers(-8, 8, 50)
    header = ["name", "value", "gap"]
    rows = [(f"t{i}, \"q\"\n", v, np.nan) for i, v in enumerate(values)]
    text = csv_text(header, rows, float_format=None)
    assert text.startswith("name,value,gap\n") and "\r" not in text.replace("\r\n", "")
    back = list(csv.reader(io.StringIO(text)))
    assert back[0] == header and len(back) == 51
    for (name, v, _), got in zip(rows, back[1:]):
        assert got[0] == name and float(got[1]) == v and got[2] == ""        # repr: every float exact
    with pytest.raises(ValueError, match="CSV row 1 has 2 fields but the header has 3"):
        csv_text(header, [(1, 2, 3), (1, 2)])


def test_write_is_atomic_and_stays_within(tmp_path):
    path = write_csv(tmp_path / "t.csv", ["a"], [(np.nan,), (1.0,)])
    # A lone empty field is written "" (csv's rule: an empty line would be no row at all).
    assert path.read_bytes() == b'a\n""\n1.0000\n'
    assert _rows(path) == [["a"], [""], ["1.0000"]]
    assert pd.read_csv(path)["a"].isna().tolist() == [True, False]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]          # no temporary left


def test_per_activity_csv_writes_an_unscored_activity_as_empty_fields(tmp_path):
    # One activity whose every joint-frame lacks a reference: its three errors are NaN.
    scored = np.full((10, 17), 20.0)
    unscored = np.full((10, 17), np.nan)
    trials = [tables.TrialErrors("jump_01", "jump", {a: scored for a in ("none", "hip", "procrustes")}),
              tables.TrialErrors("tennis_01", "tennis", {a: unscored for a in ("none", "hip", "procrustes")})]
    per_activity = tables.per_activity_table(trials)
    assert math.isnan(per_activity.loc[1, "mean_error_mm"])
    tables.write_csv(per_activity, tmp_path / "per_activity.csv")
    rows = _rows(tmp_path / "per_activity.csv")
    assert rows[0] == list(tables.PER_ACTIVITY_COLUMNS)
    assert rows[2] == ["tennis", "1", "0", "", "", ""]
    assert rows[1] == ["jump", "1", "10", "20.0000", "20.0000", "20.0000"]
    assert "nan" not in (tmp_path / "per_activity.csv").read_text().lower()
    tables.write_csv(tables.per_joint_table(trials), tmp_path / "per_joint.csv")
    joint_rows = _rows(tmp_path / "per_joint.csv")
    assert joint_rows[18][:4] == ["tennis_01", "tennis", "nose", "0"] and joint_rows[18][4:] == ["", "", ""]


def test_export_csv_writes_a_missing_joint_as_empty_fields(tmp_path):
    joints = np.arange(2 * 17 * 3, dtype=float).reshape(2, 17, 3)
    joints[1, 3] = np.nan
    export_csv(tmp_path / "j.csv", joints, fps=90.0)
    rows = _rows(tmp_path / "j.csv")
    assert rows[0][:5] == ["frame", "time_s", "nose_x_mm", "nose_y_mm", "nose_z_mm"]
    assert rows[2][0:2] == ["1", "0.011111"]
    assert rows[2][2 + 9:2 + 12] == ["", "", ""] and rows[2][2 + 12] == f"{joints[1, 4, 0]:.4f}"
    assert rows[1][2:5] == ["0.0000", "1.0000", "2.0000"]


def test_stats_tables_write_nan_as_an_empty_field(tmp_path):
    from test_stats_cli import dataset

    from sportspose.qa.stats.compute import compute_stats, write_stats

    result = compute_stats([dataset("d", 300)], n_poses=200, n_sides=5)
    kin = result.kinematics.copy()
    kin.loc[0, "p95_speed_m_s"] = np.nan
    write_stats(dataclasses.replace(result, kinematics=kin), tmp_path)
    rows = _rows(tmp_path / "kinematics.csv")
    col = rows[0].index("p95_speed_m_s")
    assert rows[1][col] == "" and rows[2][col] != ""
    # No float format here: the stats tables keep every digit (repr reads back the same float).
    assert float(rows[2][rows[0].index("mean_speed_m_s")]) == kin.loc[1, "mean_speed_m_s"]


def test_dataset_table_writes_an_undefined_sd_as_an_empty_field(tmp_path):
    trials = [tables.TrialErrors("jump_01", "jump", {a: np.full((5, 17), 10.0) for a in ("none", "hip", "procrustes")})]
    (tmp_path / "S01" / "qa").mkdir(parents=True)
    tables.write_csv(tables.per_activity_table(trials), tmp_path / "S01" / "qa" / "per_activity.csv")
    tables.write_csv(tables.per_joint_table(trials), tmp_path / "S01" / "qa" / "per_joint.csv")
    files = {"title": "one subject", "stats": None,
             "sessions": [{"name": "S01", "subject": "S01", "qa": "done", "qa_dir": "S01/qa",
                           "camera_check": "none", "summary": {"verdict": "PASS", "not_scored": []}}]}
    write_dataset_outputs(tmp_path, files)
    rows = _rows(tmp_path / "dataset_table.csv")
    sd = [r for r in rows if r[0] == "sd"]
    assert sd and all(r[-3:] == ["", "", ""] for r in sd)      # one subject: no sample sd
    assert [r for r in rows if r[0] == "mean"][0][-3:] == ["10.0000"] * 3


def _calls(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            owner = getattr(f.value, "id", "") if isinstance(f, ast.Attribute) else ""
            yield owner, name, node.lineno


def test_every_csv_the_program_writes_goes_through_the_one_writer():
    offenders = []
    for pkg in ("protocols", "pipeline", "qa"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path.relative_to(ROOT).as_posix() == "protocols/csvfile.py":
                continue
            for owner, name, line in _calls(ast.parse(path.read_text(encoding="utf-8"))):
                if name == "to_csv" or (owner == "csv" and name in ("writer", "DictWriter")):
                    offenders.append(f"{path.relative_to(ROOT)}:{line} {owner + '.' if owner else ''}{name}")
    assert offenders == []
