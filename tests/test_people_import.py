"""`keypoints import --people all`: every person of each file kept as keypoints2d.npz's `people`."""
import json

import numpy as np
import pytest

from sportspose.pipeline.detection.import_2d import (load_coco_results, load_coco_results_people, load_openpose,
                                                     load_openpose_people)
from sportspose.pipeline.io.arrays import MAX_PEOPLE, load_keypoints2d, save_keypoints2d
from sportspose.pipeline.io.npz import save_npz
from sportspose.protocols.errors import InputError
from sportspose.qa import cli


def _pose(offset, conf):
    """(17, 3) COCO-17 pose: joint j at (offset + 10 j, offset + 2 j) px."""
    j = np.arange(17.0)
    return np.stack([offset + 10 * j, offset + 2 * j, np.full(17, conf)], axis=1)


def _write_openpose(folder, frames):
    folder.mkdir(parents=True)
    for i, people in enumerate(frames):
        (folder / f"clip_{i:012d}_keypoints.json").write_text(json.dumps(
            {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p.ravel().tolist()}
                                        for p in people]}))


def test_openpose_people_keeps_every_person_in_file_order(tmp_path):
    a, b, c = _pose(0, 0.4), _pose(300, 0.9), _pose(600, 0.6)
    _write_openpose(tmp_path / "cam_a", [[a, b, c], [c]])
    _write_openpose(tmp_path / "cam_b", [[], [b, a]])
    folders = {"cam_a": tmp_path / "cam_a", "cam_b": tmp_path / "cam_b"}
    kp, people, cams = load_openpose_people(folders, layout="COCO-17")
    assert cams == ("cam_a", "cam_b") and people.shape == (2, 2, 3, 17, 3)
    np.testing.assert_array_equal(people[0, 0], np.stack([a, b, c]))
    np.testing.assert_array_equal(people[1, 1, :2], np.stack([b, a]))
    # padding: NaN x, y and confidence 0, where a file lists fewer people
    assert np.isnan(people[0, 1, :, :, :2]).all() and (people[0, 1, :, :, 2] == 0).all()
    assert np.isnan(people[1, 0, 1:, :, :2]).all()
    # keypoints stays the most confident person, as without --people all
    single, _ = load_openpose(folders, layout="COCO-17")
    np.testing.assert_array_equal(kp, single)
    np.testing.assert_array_equal(kp[0, 0], b)


def test_coco_people_keeps_every_result_of_an_image(tmp_path):
    a, b = _pose(0, 0.5), _pose(400, 0.8)
    res = [{"image_id": 7, "keypoints": a.ravel().tolist(), "score": 0.3},
           {"image_id": 7, "keypoints": b.ravel().tolist(), "score": 0.9},
           {"image_id": 8, "keypoints": a.ravel().tolist(), "score": 0.5}]
    (tmp_path / "a.json").write_text(json.dumps(res))
    (tmp_path / "b.json").write_text(json.dumps(res[2:]))
    files = {"a": tmp_path / "a.json", "b": tmp_path / "b.json"}
    kp, people, cams = load_coco_results_people(files, first_image_id=7)
    assert people.shape == (2, 2, 2, 17, 3)
    np.testing.assert_array_equal(people[0, 0], np.stack([a, b]))
    np.testing.assert_array_equal(kp[0, 0], b)                    # the higher score
    assert np.isnan(people[0, 1, :, :, :2]).all()                 # b.json lists nothing for image 7
    np.testing.assert_array_equal(kp, load_coco_results(files, first_image_id=7)[0])


def test_too_many_people_in_a_file_is_refused(tmp_path):
    _write_openpose(tmp_path / "cam_a", [[_pose(0, 0.5)] * (MAX_PEOPLE + 1)])
    with pytest.raises(InputError, match=f"'people' lists {MAX_PEOPLE + 1} people but at most {MAX_PEOPLE}"):
        load_openpose_people([tmp_path / "cam_a"], layout="COCO-17")


def test_cli_people_all_round_trips_and_reruns_give_same_bytes(tmp_path, capsys):
    a, b = _pose(0, 0.4), _pose(300, 0.9)
    _write_openpose(tmp_path / "in" / "cam_01", [[a, b], [b]])
    _write_openpose(tmp_path / "in" / "cam_02", [[b], [a, b]])
    out = tmp_path / "kp.npz"
    argv = ["keypoints", "import", "--from", "openpose", "--layout", "COCO-17", "--people", "all",
            f"cam_01={tmp_path / 'in' / 'cam_01'}", f"cam_02={tmp_path / 'in' / 'cam_02'}", "--out", str(out)]
    assert cli.main(argv) == 0
    assert "every person kept (up to 2 per view)" in capsys.readouterr().out
    first = out.read_bytes()
    k = load_keypoints2d(out)
    assert k.people is not None and k.people.shape == (2, 2, 2, 17, 3)
    np.testing.assert_array_equal(k.people[1, 1], np.stack([a, b]))
    np.testing.assert_array_equal(k.keypoints[1, 1], b)
    assert cli.main(argv) == 0 and out.read_bytes() == first
    # without --people all there is no key: readers of today see the file they always saw
    assert cli.main(argv[:6] + argv[8:]) == 0
    assert load_keypoints2d(out).people is None
    # --person and --people all together: a clear refusal
    assert cli.main(argv + ["--person", "1"]) == 2
    err = capsys.readouterr().err
    assert "--person and --people all exclude each other" in err and "Traceback" not in err


def test_reader_refuses_people_of_another_shape(tmp_path):
    kp = np.stack([np.stack([_pose(0, 0.5)] * 2)] * 3)          # (3, 2, 17, 3)
    path = tmp_path / "kp.npz"
    save_npz(path, {"keypoints": kp, "cameras": np.array(["c1", "c2"]),
                    "people": np.full((3, 4, 2, 17, 3), np.nan)})
    with pytest.raises(InputError, match=r"people has shape \(3, 4, 2, 17, 3\) but expected "
                                         r"\(3, 2, max_people, 17, 3\) to match keypoints \(3, 2, 17, 3\)"):
        load_keypoints2d(path)
    bad = np.full((3, 2, 1, 17, 3), np.nan)
    bad[0, 0, 0, 0] = (1.0, 2.0, 7.0)                             # confidence 7
    save_npz(path, {"keypoints": kp, "cameras": np.array(["c1", "c2"]), "people": bad})
    with pytest.raises(InputError, match="people.*confidence must lie in"):
        load_keypoints2d(path)
    with pytest.raises(InputError, match="people has shape"):
        save_keypoints2d(path, kp, ["c1", "c2"], people=np.zeros((3, 2, 17, 3)))
