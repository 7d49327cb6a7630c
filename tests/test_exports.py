"""C3D (read back with ezc3d), TRC (OpenSim header) and CSV exports of poses3d."""
import csv

import ezc3d
import numpy as np
import pytest

from sportspose.pipeline.io.exports import export_c3d, export_csv, export_poses, export_trc
from sportspose.protocols.skeleton import JOINT_NAMES


@pytest.fixture
def joints():
    j = np.random.default_rng(0).normal(0, 500, (12, 17, 3)) + [0, 0, 1000]
    j[4, 9] = np.nan
    return j


def test_c3d_round_trip(tmp_path, joints):
    export_c3d(tmp_path / "p.c3d", joints, fps=90.0)
    c = ezc3d.c3d(str(tmp_path / "p.c3d"))
    point = c["parameters"]["POINT"]
    assert tuple(point["LABELS"]["value"]) == JOINT_NAMES
    assert point["UNITS"]["value"] == ["mm"] and point["RATE"]["value"][0] == 90.0
    back = np.transpose(c["data"]["points"][:3], (2, 1, 0))
    assert back.shape == joints.shape
    ok = np.isfinite(joints)
    np.testing.assert_allclose(back[ok], joints[ok], atol=1e-3)     # C3D stores float32
    assert np.isnan(back[4, 9]).all()


def _read_trc(path):
    return [line.split("\t") for line in path.read_text().splitlines()]


def test_trc_header_and_values(tmp_path, joints):
    export_trc(tmp_path / "p.trc", joints, fps=90.0)
    rows = _read_trc(tmp_path / "p.trc")
    assert rows[0][:3] == ["PathFileType", "4", "(X/Y/Z)"] and rows[0][3] == "p.trc"
    header = dict(zip(rows[1], rows[2]))
    assert float(header["DataRate"]) == 90.0 and float(header["CameraRate"]) == 90.0
    assert int(header["NumFrames"]) == 12 and int(header["NumMarkers"]) == 17 and header["Units"] == "mm"
    assert rows[3][:3] == ["Frame#", "Time", "nose"] and rows[3][2::3] == list(JOINT_NAMES)
    assert rows[4][2:5] == ["X1", "Y1", "Z1"] and rows[4][-1] == "Z17"
    data = rows[6:]
    assert len(data) == 12 and data[0][0] == "1" and float(data[1][1]) == pytest.approx(1 / 90, abs=1e-5)
    values = np.array([[float(v) if v else np.nan for v in r[2:]] for r in data]).reshape(12, 17, 3)
    # Pose2Sim's axes (its zup2yup), Y up: TRC (X, Y, Z) = world (y, z, x).
    expected = np.stack([joints[..., 1], joints[..., 2], joints[..., 0]], axis=-1)
    np.testing.assert_allclose(values, expected, atol=1e-4, equal_nan=True)
    assert rows[0][4] == "TRC (X, Y, Z) = world (y, z, x), Y up (Pose2Sim)"
    export_trc(tmp_path / "r.trc", joints, fps=90.0, axes="rotate-x")       # the former default
    r = np.array([[float(v) if v else np.nan for v in r[2:]] for r in _read_trc(tmp_path / "r.trc")[6:]])
    expected = np.stack([joints[..., 0], joints[..., 2], -joints[..., 1]], axis=-1)
    np.testing.assert_allclose(r.reshape(12, 17, 3), expected, atol=1e-4, equal_nan=True)
    export_trc(tmp_path / "w.trc", joints, fps=90.0, axes="world")
    w = np.array([[float(v) if v else np.nan for v in r[2:]] for r in _read_trc(tmp_path / "w.trc")[6:]])
    np.testing.assert_allclose(w.reshape(12, 17, 3), joints, atol=1e-4, equal_nan=True)


def test_csv_round_trip(tmp_path, joints):
    export_csv(tmp_path / "p.csv", joints, fps=90.0)
    with open(tmp_path / "p.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:5] == ["frame", "time_s", "nose_x_mm", "nose_y_mm", "nose_z_mm"] and len(rows[0]) == 53
    values = np.array([[float(v) if v else np.nan for v in r[2:]] for r in rows[1:]]).reshape(12, 17, 3)
    np.testing.assert_allclose(values, joints, atol=1e-4, equal_nan=True)


def test_export_by_suffix_and_bad_input(tmp_path, joints):
    # The suffix picks the writer: the same bytes as that writer's own output (C3D by content,
    # as its header may hold a date).
    for suffix, writer in ((".csv", export_csv), (".trc", export_trc)):
        export_poses(tmp_path / f"by_suffix{suffix}", joints, fps=50.0)
        writer(tmp_path / f"direct{suffix}", joints, fps=50.0)
        by_suffix = (tmp_path / f"by_suffix{suffix}").read_text().replace("by_suffix", "direct")
        assert by_suffix == (tmp_path / f"direct{suffix}").read_text(), suffix
    export_poses(tmp_path / "by_suffix.c3d", joints, fps=50.0)
    c = ezc3d.c3d(str(tmp_path / "by_suffix.c3d"))
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 50.0
    ok = np.isfinite(joints)
    np.testing.assert_allclose(np.transpose(c["data"]["points"][:3], (2, 1, 0))[ok], joints[ok], atol=1e-3)
    with pytest.raises(ValueError, match="'xlsx' is not one of"):
        export_poses(tmp_path / "p.xlsx", joints, fps=50.0)
    with pytest.raises(ValueError, match=r"joints has shape \(12, 16, 3\)"):
        export_csv(tmp_path / "q.csv", joints[:, :16], fps=50.0)


def _opensim_tokens(line):
    """Fields of a TRC line as OpenSim 4's FileAdapter::tokenize splits them on tabs:
    empty fields between tabs are kept, an empty field after the last tab is not."""
    fields = line.split("\t")
    return fields[:-1] if fields and fields[-1] == "" else fields


def test_trc_reads_as_opensim_reads_it(tmp_path, joints):
    # The checks of OpenSim's TRCFileAdapter::extendRead, including a frame whose
    # LAST marker is missing (empty fields there would make the row one short).
    j = joints.copy()
    j[7, 16] = np.nan
    export_trc(tmp_path / "p.trc", j, fps=90.0)
    lines = (tmp_path / "p.trc").read_text().split("\n")
    assert lines[0].split("\t")[0] == "PathFileType"
    keys = [k for k in _opensim_tokens(lines[1]) if k]
    assert keys == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                    "OrigDataStartFrame", "OrigNumFrames"]
    assert len([v for v in _opensim_tokens(lines[2]) if v]) == len(keys)
    labels = [v for v in _opensim_tokens(lines[3]) if v]
    assert labels[:2] == ["Frame#", "Time"] and labels[2:] == list(JOINT_NAMES)
    xyz = [v for v in _opensim_tokens(lines[4]) if v]
    assert xyz == [f"{a}{i}" for i in range(1, 18) for a in "XYZ"]
    assert lines[5] == ""
    rows = [_opensim_tokens(line) for line in lines[6:] if line]
    assert len(rows) == 12 and all(len(r) == 2 + 3 * 17 for r in rows)
    assert all(v != "" for r in rows for v in r)                 # no empty field anywhere
    values = np.array([[float(v) for v in r[2:]] for r in rows]).reshape(12, 17, 3)   # as std::stod
    assert np.isnan(values[7, 16]).all() and np.isnan(values[4, 9]).all()
    assert np.isfinite(values).sum() == np.isfinite(j).sum()


def test_c3d_reads_back_as_markers(tmp_path, joints):
    # The QA side's own reader: labels, rate, mm, gaps as NaN.
    from sportspose.qa.validation.c3d import Markers
    export_c3d(tmp_path / "p.c3d", joints, fps=90.0)
    m = Markers.from_c3d(tmp_path / "p.c3d")
    assert m.labels == JOINT_NAMES and m.rate == 90.0 and m.units == "mm" and m.positions.shape == joints.shape
    ok = np.isfinite(joints)
    np.testing.assert_allclose(m.positions[ok], joints[ok], atol=1e-3)
    assert np.isnan(m.positions[4, 9]).all() and np.isfinite(m.positions).sum() == ok.sum()
