"""``sportspose batch`` on a LocalCluster of 2 worker processes, against the commands run one by one.

The synthetic dataset is small (3 subjects, 2 activities, 30 frames per
trial) so that the whole module runs in well under a minute on 2 cores.
"""
import contextlib
import csv
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sportspose.protocols.errors import InputError
from sportspose.qa.batch.dataset import load_batch_dataset
from sportspose.qa.batch.plan import STEPS, parse_steps
from sportspose.qa.batch.runner import BatchOptions, run_batch
from sportspose.qa.cli import main
from sportspose.qa.synth import subject_plan, write_dataset

distributed = pytest.importorskip("distributed")

STEPS_NO_DETECT = ("reconstruct", "qa", "check-cameras", "stats")
NO_ABLATION = {"ablation": False}          # the rig check without the ablation: shorter tests
N_FRAMES = 30
ACTS = ("tennis", "jump")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=40)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("dataset") / "lab"
    write_dataset(root, n_subjects=3, seed=3, activities=ACTS, n_frames=N_FRAMES)
    return root


@pytest.fixture(scope="module")
def batch_out(dataset, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    result = run_batch(dataset, out, steps=STEPS_NO_DETECT, client=client, progress=False, echo=lambda _: None,
                       options=BatchOptions(check_cameras=NO_ABLATION))
    assert result.exit_code == 0, result.failures
    return out, result


def _manifest(out):
    return json.loads((Path(out) / "batch_manifest.json").read_text())["tasks"]


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def test_results_are_byte_identical_to_the_commands_one_by_one(dataset, batch_out, tmp_path):
    out, result = batch_out
    names = ["S01", "S02", "S03"]
    ref = tmp_path / "ref"
    for name in names:
        assert main(["reconstruct", str(dataset / name), "--out", str(ref / name / "poses3d"), "--no-progress"]) == 0
        # with a check-cameras step, qa leaves the rig check to it
        assert main(["qa", str(dataset / name), "--out", str(ref / name / "qa"), "--no-camera-check"]) == 0
        assert main(["check-cameras", str(dataset / name), "--out", str(ref / name / "camera_check"),
                     "--no-progress", "--no-ablation"]) == 0
    args = ["stats", *(str(ref / n / "poses3d") for n in names)]
    for n in names:
        args += ["--name", n]
    assert main(args + ["--out", str(ref / "stats")]) == 0
    for name in names:
        mine = _files(out / "sessions" / name / "poses3d")
        assert mine and mine == _files(ref / name / "poses3d"), name
        theirs = _files(ref / name / "qa")
        # qa alone reconstructed into qa/poses3d; the batch's qa scores the batch's own reconstruction
        theirs = {k: v for k, v in theirs.items() if not k.startswith("poses3d/")}
        assert _files(out / "sessions" / name / "qa") == theirs, name
        checked = _files(out / "sessions" / name / "camera_check")
        assert "camera_check.csv" in checked and checked == _files(ref / name / "camera_check"), name
    assert _files(out / "stats") == _files(ref / "stats")
    # Every task ran once, on the cluster's worker processes (not in the test process).
    tasks = _manifest(out)
    assert {r["action"] for r in tasks.values()} == {"ran"} and {r["status"] for r in tasks.values()} == {"done"}
    n_trials = sum(2 + len(acts) for _, _, acts in subject_plan(3, seed=3, activities=ACTS))
    assert len(tasks) == n_trials + 3 + 3 + 1 + 1       # reconstructions, qa and check-cameras per subject, ...
    assert result.counts == {"ran": len(tasks), "skipped": 0, "failed": 0}
    # The manifest's hashes are the files' sha256.
    rec = tasks["reconstruct/S02/tennis_01"]
    kp = dataset / "S02" / "trials" / "tennis_01" / "keypoints2d.npz"
    assert rec["inputs"]["dataset:S02/trials/tennis_01/keypoints2d.npz"]["sha256"] == \
        hashlib.sha256(kp.read_bytes()).hexdigest()
    (rel, state), = rec["outputs"].items()
    assert rel == "sessions/S02/poses3d/tennis_01/poses3d.npz"
    assert state["sha256"] == hashlib.sha256((out / rel).read_bytes()).hexdigest()
    assert (out / "batch_errors.csv").read_text() == "session,trial,step,message\n"


def test_dataset_table_is_each_subjects_table2_then_mean_and_sd(batch_out):
    out, _ = batch_out
    table = pd.read_csv(out / "dataset_table.csv", keep_default_na=False)
    subjects = {n: pd.read_csv(out / "sessions" / n / "qa" / "per_activity.csv") for n in ("S01", "S02", "S03")}
    for n, per_activity in subjects.items():
        mine = table[(table["row"] == "subject") & (table["subject"] == n)]
        assert list(mine["activity"]) == list(per_activity["activity"])
        np.testing.assert_allclose(mine["pa_mpjpe_mm"].astype(float), per_activity["pa_mpjpe_mm"], atol=1e-4)
    for activity in ("tennis", "jump", "Total"):
        values = [float(s.loc[s["activity"] == activity, "mean_error_mm"].iloc[0]) for s in subjects.values()
                  if (s["activity"] == activity).any()]
        mean = table[(table["row"] == "mean") & (table["activity"] == activity)].iloc[0]
        sd = table[(table["row"] == "sd") & (table["activity"] == activity)].iloc[0]
        assert int(mean["n_subjects"]) == len(values) >= 2
        assert float(mean["mean_error_mm"]) == pytest.approx(statistics.mean(values), abs=1e-4)
        assert float(sd["mean_error_mm"]) == pytest.approx(statistics.stdev(values), abs=1e-4)
    assert list(table["row"].iloc[-2:]) == ["mean", "sd"] and table["activity"].iloc[-1] == "Total"


def test_rerun_skips_every_task_and_redoes_only_what_an_edit_touches(dataset, batch_out, client, tmp_path):
    out, first = batch_out
    before = _files(out / "sessions")
    again = run_batch(dataset, out, steps=STEPS_NO_DETECT, client=client, progress=False, echo=lambda _: None,
                       options=BatchOptions(check_cameras=NO_ABLATION))
    tasks = _manifest(out)
    assert {r["action"] for r in tasks.values()} == {"skipped"} and len(tasks) == first.counts["ran"]
    assert again.counts == {"ran": 0, "skipped": len(tasks), "failed": 0}
    assert _files(out / "sessions") == before
    # Moved together, an edited input redoes its task and those that read its outputs; nothing else.
    lab, copy = tmp_path / "lab", tmp_path / "out"
    shutil.copytree(dataset, lab)
    shutil.copytree(out, copy)
    kp = lab / "S01" / "trials" / "jump_01" / "keypoints2d.npz"
    shutil.copyfile(lab / "S02" / "trials" / "jump_01" / "keypoints2d.npz", kp)
    lost = copy / "sessions" / "S03" / "qa" / "per_joint.csv"
    lost.unlink()                                                       # a lost output is made again
    # Meanwhile a worker process dies inside a qa task: the scheduler reschedules it. The edited
    # session's qa: its inputs changed, so its retry must run. (S03's retry may rightly skip: its
    # inputs are unchanged and a killed first attempt may already have written the lost file again.)
    pids, killed = client.run(os.getpid), []

    def kill_a_busy_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for addr, keys in client.processing().items():
                if any(str(k).startswith("qa/S01") for k in keys) and addr in pids:
                    time.sleep(0.2)
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.append(addr)
                    return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    edited = run_batch(lab, copy, steps=STEPS_NO_DETECT, client=client, progress=False, echo=lambda _: None,
                       options=BatchOptions(check_cameras=NO_ABLATION))
    killer.join()
    assert killed, "no worker was killed"
    assert edited.counts["failed"] == 0, edited.failures
    ran = sorted(k for k, r in _manifest(copy).items() if r["action"] == "ran")
    assert ran == ["check-cameras/S01", "qa/S01", "qa/S03", "reconstruct/S01/jump_01", "report", "stats"], \
        (ran, edited.counts)
    assert lost.read_bytes() == (out / "sessions" / "S03" / "qa" / "per_joint.csv").read_bytes()
    client.wait_for_workers(2, timeout=60)                              # the nanny restarted it
    # Other reconstruction parameters redo every reconstruction and what reads poses3d; not the rig check.
    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams
    run_batch(lab, copy, steps=STEPS_NO_DETECT, client=client, progress=False, echo=lambda _: None,
              options=BatchOptions(reconstruction=ReconstructionParams(cutoff_hz=5.0), check_cameras=NO_ABLATION))
    ran = {k.split("/")[0] for k, r in _manifest(copy).items() if r["action"] == "ran"}
    skipped = {k.split("/")[0] for k, r in _manifest(copy).items() if r["action"] == "skipped"}
    assert ran == {"reconstruct", "qa", "stats", "report"} and skipped == {"check-cameras"}
    # --force redoes all.
    forced = run_batch(lab, copy, steps=("reconstruct",), client=client, force=True, progress=False,
                       echo=lambda _: None)
    assert forced.counts["ran"] == sum(1 for k in _manifest(copy) if k.startswith("reconstruct/"))


def _break_camera(session):
    """Remove cam_04 from calibration.toml: every trial's keypoints2d then names a camera it lacks."""
    path = session / "calibration.toml"
    text = path.read_text()
    start = text.index("[cam_04]")
    end = text.index("[cam_05]")
    path.write_text(text[:start] + text[end:])


def test_one_broken_session_is_recorded_and_the_others_complete(dataset, client, tmp_path, capsys):
    lab = tmp_path / "lab"
    shutil.copytree(dataset, lab)
    _break_camera(lab / "S02")
    (lab / "S03" / "trials" / "jump_01" / "keypoints2d.npz").write_bytes(b"not an npz")
    out = tmp_path / "out"
    code = main(["batch", str(lab), "--out", str(out), "--no-progress", "--no-ablation", "--scheduler",
                 client.scheduler.address])
    assert code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "failures, one line each" in err
    with open(out / "batch_errors.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by_session = {}
    for r in rows:
        by_session.setdefault(r["session"], []).append(r)
        assert "\n" not in r["message"] and "Traceback" not in r["message"]
    assert set(by_session) == {"S02", "S03"}
    s02 = by_session["S02"]
    assert {r["step"] for r in s02} == {"reconstruct", "qa", "check-cameras"}
    assert all("cam_04" in r["message"] for r in s02 if r["step"] == "reconstruct")
    assert [(r["step"], r["trial"]) for r in by_session["S03"]] == [("reconstruct", "jump_01"), ("qa", "")]
    assert "not run: the earlier steps of trial(s) jump_01 failed" in by_session["S03"][1]["message"]
    # S03's rig check ran on its other trials and says which it left out
    check = _manifest(out)["check-cameras/S03"]
    assert check["status"] == "done" and check["summary"]["left_out"] == ["jump_01"]
    assert "keypoints2d.npz" in by_session["S03"][0]["message"]
    # S01 is complete; S03's other trials too; stats ran on every trial that was reconstructed.
    assert (out / "sessions" / "S01" / "qa" / "report.html").is_file()
    assert not (out / "sessions" / "S02" / "qa").exists()
    assert sorted(p.parent.name for p in (out / "sessions" / "S03" / "poses3d").glob("*/poses3d.npz")) == \
        ["rom_01", "static_01", "tennis_01"]
    kin = pd.read_csv(out / "stats" / "kinematics.csv")
    assert sorted(set(kin["dataset"])) == ["S01", "S03"]
    table = pd.read_csv(out / "dataset_table.csv", keep_default_na=False)
    assert sorted(set(table.loc[table["row"] == "subject", "subject"])) == ["S01"]
    report = (out / "dataset_report.html").read_text()
    assert "S02 / static_01: reconstruct failed" in report and "cam_04" in report


def test_bad_datasets_and_options_exit_2_naming_them(dataset, tmp_path, capsys):
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    assert main(["batch", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert f"DATASET {empty} holds no session" in capsys.readouterr().err
    twice = tmp_path / "twice.toml"
    twice.write_text(f'[[session]]\npath = "{dataset / "S01"}"\n[[session]]\npath = "{dataset / "S02"}"\n'
                     'name = "s01"\n')
    assert main(["batch", str(twice), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "two sessions are named 's01' and 'S01'" in err and str(dataset / "S02") in err
    assert main(["batch", str(dataset), "--out", str(dataset / "S02" / "batch")]) == 2
    assert f"lies inside the input folder {dataset / 'S02'}" in capsys.readouterr().err
    assert main(["batch", str(dataset / "S01"), "--out", str(tmp_path / "o")]) == 2
    assert "is a session folder" in capsys.readouterr().err
    assert main(["batch", str(dataset), "--out", str(tmp_path / "o"), "--steps", "reconstruct,fly"]) == 2
    assert "unknown step 'fly'" in capsys.readouterr().err
    assert main(["batch", str(dataset), "--out", str(tmp_path / "o"), "--model", str(tmp_path / "none.onnx")]) == 2
    assert f"--model {tmp_path / 'none.onnx'}: file not found" in capsys.readouterr().err
    assert main(["batch", str(dataset), "--out", str(tmp_path / "o"), "--workers", "2", "--scheduler",
                 "tcp://127.0.0.1:1"]) == 2
    assert "--workers sizes the local cluster" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert "Traceback" not in capsys.readouterr().err
    with pytest.raises(InputError, match="no step"):
        parse_steps(" , ")
    assert parse_steps("stats,reconstruct") == ("reconstruct", "stats") and parse_steps(",".join(STEPS)) == STEPS


def test_unreachable_scheduler_is_named_within_10_s(dataset, tmp_path, capsys):
    with socket.socket() as s:                   # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    start = time.monotonic()
    assert main(["batch", str(dataset), "--out", str(tmp_path / "o"), "--scheduler", address]) == 2
    assert time.monotonic() - start < 10
    err = capsys.readouterr().err
    assert f"--scheduler {address}: no Dask scheduler answered within 5 s" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_running_cluster_gets_the_same_graph(dataset, batch_out, client, tmp_path, capsys):
    out, _ = batch_out
    mine = tmp_path / "out"
    assert main(["batch", str(dataset), "--out", str(mine), "--steps", "reconstruct",
                 "--scheduler", client.scheduler.address, "--no-progress"]) == 0
    assert f"Dask scheduler {client.scheduler.address}, 2 workers" in capsys.readouterr().err
    assert _files(mine / "sessions") == {k: v for k, v in _files(out / "sessions").items() if "/poses3d/" in k}


def test_batch_takes_the_reconstruct_options_and_reruns_when_they_change(dataset, client, tmp_path, capsys):
    from sportspose.pipeline.io.arrays import load_poses3d
    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams

    mine, alone = tmp_path / "out", tmp_path / "alone"
    options = ["--cutoff-hz", "5", "--path-beam", "8", "--no-refine"]
    argv = ["batch", str(dataset), "--out", str(mine), "--steps", "reconstruct", "--scheduler",
            client.scheduler.address, "--no-progress"]
    assert main([*argv, *options]) == 0
    want = ReconstructionParams(cutoff_hz=5.0, path_beam=8, refine=False)
    written = sorted((mine / "sessions" / "S01").rglob("poses3d.npz"))
    assert len(written) > len(ACTS)             # the calibration trials too
    assert all(ReconstructionParams.from_json(str(load_poses3d(p).extras["params"])) == want for p in written)
    # the same bytes as the reconstruct command with the same options
    assert main(["reconstruct", str(dataset / "S01"), "--out", str(alone), "--no-progress", *options]) == 0
    assert {p.parent.name: p.read_bytes() for p in written} == \
        {p.parent.name: p.read_bytes() for p in sorted(alone.rglob("poses3d.npz"))}
    # the manifest's parameters hold them: the same options skip, a changed one reruns every reconstruction
    assert main([*argv, *options]) == 0
    assert {r["action"] for r in _manifest(mine).values()} == {"skipped"}
    assert main([*argv, "--cutoff-hz", "5", "--path-beam", "8"]) == 0
    tasks = _manifest(mine)
    assert {r["action"] for k, r in tasks.items() if k.startswith("reconstruct/")} == {"ran"}
    assert all(r["params"]["reconstruction"]["refine"] is True for k, r in tasks.items() if k.startswith("reconstruct/"))
    capsys.readouterr()


def test_a_killed_run_is_finished_by_the_next(dataset, batch_out, client, tmp_path):
    out, first = batch_out
    mine = tmp_path / "out"
    cmd = [sys.executable, "-c", "import sys; from sportspose.qa.cli import main; sys.exit(main(sys.argv[1:]))",
           "batch", str(dataset), "--out", str(mine), "--steps", ",".join(STEPS_NO_DETECT), "--workers", "1",
           "--no-progress", "--no-ablation"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    manifest = mine / "batch_manifest.json"
    deadline = time.monotonic() + 120
    done_before = {}
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if manifest.is_file():
                try:
                    done_before = json.loads(manifest.read_text())["tasks"]
                except (json.JSONDecodeError, KeyError):
                    done_before = {}
                if len(done_before) >= 3:
                    break
            time.sleep(0.02)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)     # the client, its scheduler and its worker, mid-task
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended by itself (exit {proc.returncode})"
    done_before = json.loads(manifest.read_text())["tasks"]
    total = first.counts["ran"]
    assert 3 <= len(done_before) < total, "the run was not killed mid-way"
    result = run_batch(dataset, mine, steps=STEPS_NO_DETECT, client=client, progress=False, echo=lambda _: None,
                       options=BatchOptions(check_cameras=NO_ABLATION))
    tasks = _manifest(mine)
    assert sorted(k for k, r in tasks.items() if r["action"] == "skipped") == sorted(done_before)
    assert result.counts == {"ran": total - len(done_before), "skipped": len(done_before), "failed": 0}
    assert _files(mine / "sessions") == _files(out / "sessions")
    assert not [p for p in mine.rglob(".*.tmp*")]     # no temporary file of a killed writer left


def test_dataset_report_has_every_subject_and_renders_in_chromium(batch_out, tmp_path):
    out, _ = batch_out
    text = (out / "dataset_report.html").read_text()
    for section in ("Subjects side by side", "Worst subjects and joints", "Camera check per subject",
                    "Failed or not scored"):
        assert f"<h2>{section}" in text
    import re
    links = re.findall(r'href="([^"]+)"', text)
    assert {"sessions/S01/qa/report.html", "sessions/S02/qa/report.html", "sessions/S03/qa/report.html"} <= set(links)
    assert all((out / link).is_file() for link in links)
    assert not re.search(r"(src|href)=\"(https?:)?//", text)
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 3     # errors, subject x joint, cameras
    assert "sessions/S02/camera_check/report.html" in links
    # The camera table holds each subject's pooled held-out error of camera_check.csv; no camera is flagged.
    check = pd.read_csv(out / "sessions" / "S02" / "camera_check" / "camera_check.csv")
    pooled = check[check["trial"] == "all"].set_index("camera")
    row = re.search(r'camera_check/report.html">S02</a></td>(.*?)</tr>', text).group(1)
    cells = re.findall(r"<td[^>]*>([^<]*)</td>", row)
    assert cells == [f"{pooled.loc[c, 'mean_px']:.2f}" for c in pooled.index] and len(cells) == 7
    totals = pd.read_csv(out / "dataset_table.csv", keep_default_na=False)
    worst = totals[(totals["row"] == "subject") & (totals["activity"] == "Total")].sort_values(
        "mean_error_mm", ascending=False)["subject"].iloc[0]
    assert text.index(f'>{worst}</a></td><td>') < text.index("joint (worst first)")
    from test_report import _chromium_or_skip
    browser = _chromium_or_skip()
    import cv2
    shot = tmp_path / "dataset.png"
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1280,2400",
           (out / "dataset_report.html").as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.is_file(), f"chromium wrote no screenshot (exit {proc.returncode}): {proc.stderr[-500:]}"
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (2400, 1280)
    # The page is drawn: dark text and coloured plots, not a blank or an error page.
    dark = (img.max(axis=2) < 80).mean()
    colour = (np.ptp(img.astype(int), axis=2) > 60).mean()
    assert dark > 0.005 and colour > 0.02


def test_detect_in_the_batch_equals_the_detect_command(tmp_path, client):
    from test_detect import heatmap_model, make_session

    lab = tmp_path / "lab"
    session = make_session(lab)
    model = heatmap_model(tmp_path)
    out = tmp_path / "out"
    result = run_batch(lab, out, steps=("detect",), client=client, progress=False, echo=lambda _: None,
                       options=__import__("sportspose.qa.batch.runner", fromlist=["BatchOptions"]).BatchOptions(
                           model=str(model)))
    assert result.exit_code == 0 and list(result.records) == ["detect/session/t1"]
    assert main(["detect", str(session), "--model", str(model), "--out", str(tmp_path / "ref")]) == 0
    assert (out / "sessions" / "session" / "keypoints2d" / "t1" / "keypoints2d.npz").read_bytes() == \
        (tmp_path / "ref" / "t1" / "keypoints2d.npz").read_bytes()
    rec = result.records["detect/session/t1"]
    videos = sorted(Path(p).name for p in rec["inputs"] if p.endswith(".avi"))
    assert videos == ["cam_01.avi", "cam_03.avi"] and any(p.endswith(".onnx") for p in rec["inputs"])
    # A trial with only videos is reconstructed from the batch's detection, after it.
    again = run_batch(lab, out, steps=("detect", "reconstruct"), client=client, progress=False,
                      echo=lambda _: None, options=__import__("sportspose.qa.batch.runner",
                                                              fromlist=["BatchOptions"]).BatchOptions(model=str(model)))
    assert again.records["detect/session/t1"]["action"] == "skipped"
    rec = again.records["reconstruct/session/t1"]
    assert "out:sessions/session/keypoints2d/t1/keypoints2d.npz" in rec["inputs"], rec
    assert again.records["reconstruct/session/t2"]["status"] == "failed"      # its keypoints2d.npz is missing
    assert "keypoints2d.npz" in again.records["reconstruct/session/t2"]["message"]


def test_synth_subjects_writes_a_dataset_of_one_rig(tmp_path, capsys):
    out = tmp_path / "lab"
    assert main(["synth", str(out), "--subjects", "3", "--frames", "20", "--activities", "tennis", "jump", "soccer",
                 "--seed", "5"]) == 0
    assert "3 subject sessions" in capsys.readouterr().out
    ds = load_batch_dataset(out / "dataset.toml")
    assert [s.name for s in ds.sessions] == ["S01", "S02", "S03"] and ds.title == "synthetic lab, seed 5"
    assert [s.name for s in load_batch_dataset(out).sessions] == ["S01", "S02", "S03"]
    plan = subject_plan(3, seed=5, activities=("tennis", "jump", "soccer"))
    assert len({seed for _, seed, _ in plan}) == 3
    calib = {(out / n / "calibration.toml").read_bytes() for n, _, _ in plan}
    assert len(calib) == 1                                       # one rig
    statures = set()
    for (name, seed, acts), entry in zip(plan, ds.sessions):
        s = entry.session
        assert s.subject == name and 2 <= len(acts) <= 3
        evaluation = [t.activity for t in s.trials if t.kind == "evaluation"]
        assert evaluation == list(acts)
        assert f"seed = {seed}" in (out / name / "session.toml").read_text()
        with np.load(out / name / "ground_truth.npz", allow_pickle=False) as truth:
            statures.add(float(np.nanmax(truth["static_01/keypoints3d"][..., 2])))
    assert len(statures) == 3                                     # bodies differ
    assert main(["synth", str(out), "--subjects", "2"]) == 2       # not empty


def test_thread_budget_is_set_per_process(monkeypatch):
    # (The detectors and the reconstruction read it: a batch task sets it to 1.)
    from sportspose.pipeline.threads import THREADS_ENV, thread_budget

    monkeypatch.setenv(THREADS_ENV, "1")
    assert thread_budget() == 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert thread_budget() == 3
    for bad in ("0", "-2", "many", ""):
        monkeypatch.setenv(THREADS_ENV, bad)
        assert thread_budget() == len(os.sched_getaffinity(0))


def test_a_hostile_or_broken_manifest_never_skips_work(tmp_path):
    from sportspose.qa.batch.manifest import MANIFEST, load_manifest, up_to_date

    good = {"step": "stats", "status": "done", "params": {"a": 1}, "summary": {},
            "inputs": {"dataset:x": {"sha256": "ab", "size": 1, "mtime_ns": 5}},
            "outputs": {"stats/kinematics.csv": {"sha256": "cd", "size": 3}}}
    bad = {"escape": dict(good, outputs={"../../etc/passwd": {"sha256": "cd", "size": 3}}),
           "absolute": dict(good, outputs={"/etc/passwd": {"sha256": "cd", "size": 3}}),
           "no-hash": dict(good, inputs={"dataset:x": {"size": 1, "mtime_ns": 5}}),
           "list": ["not", "a", "record"], "status": dict(good, status="perhaps")}
    (tmp_path / MANIFEST).write_text(json.dumps({"version": 1, "dataset": "x", "tasks": {"good": good, **bad}}))
    assert list(load_manifest(tmp_path)) == ["good"]
    (tmp_path / "stats").mkdir()
    (tmp_path / "stats" / "kinematics.csv").write_text("abc")
    inputs = {"dataset:x": {"sha256": "ab", "size": 1, "mtime_ns": 5}}
    assert up_to_date(good, {"a": 1}, inputs, tmp_path)
    assert not up_to_date(good, {"a": 2}, inputs, tmp_path)                       # other parameters
    assert not up_to_date(good, {"a": 1}, {"dataset:x": dict(inputs["dataset:x"], sha256="ff")}, tmp_path)
    assert not up_to_date(good, {"a": 1}, {**inputs, "dataset:y": inputs["dataset:x"]}, tmp_path)
    assert not up_to_date(good, {"a": 1}, {"dataset:x": None}, tmp_path)          # an input gone
    (tmp_path / "stats" / "kinematics.csv").unlink()
    assert not up_to_date(good, {"a": 1}, inputs, tmp_path)                       # output gone
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(InputError, match="not a batch manifest.*--force"):
        load_manifest(tmp_path)


def test_a_detect_task_whose_trial_lost_its_videos_fails_with_a_message(dataset, tmp_path):
    # Planned from a session.toml with videos, run on one without (edited in between): a failed record
    # naming the trial, not a TypeError that Dask retries and records as "TypeError: expected str ...".
    from sportspose.protocols.session import load_session
    from sportspose.qa.batch.tasks import execute

    session = load_session(dataset / "S01")
    trial = session.trials[0]
    assert trial.videos is None
    spec = {"key": f"detect/S01/{trial.name}", "step": "detect", "session": "S01", "trial": trial.name,
            "session_path": str(session.source), "out": str(tmp_path / "out"), "roots": {}, "previous": None,
            "force": False, "files": {}, "options": {"detect": {"model": None, "max_frames": None}}}
    record = execute(spec)
    assert record["status"] == "failed" and record["outputs"] == {}
    assert f"trial {trial.name!r} has no 'videos' folder" in record["message"]


@pytest.mark.parametrize("step, options, named", [
    ("qa", {"qa": {"thresholds": {"max_mpjpe_mm": -1.0}}}, "max_mpjpe_mm is -1 mm but expected >= 0 mm"),
    ("reconstruct", {"reconstruct": {"outlier_significance": 0.9}}, "outlier_significance is 0.9 but expected"),
])
def test_a_bad_option_in_a_spec_is_a_failed_record_not_a_crash_to_retry(dataset, tmp_path, step, options, named):
    # Thresholds raised a plain ValueError: Dask retried it as a crash. Every bad value is an InputError.
    from sportspose.qa.batch.tasks import execute

    spec = {"key": f"{step}/S01", "step": step, "session": "S01", "trial": "jump_01",
            "session_path": str(dataset / "S01" / "session.toml"), "out": str(tmp_path / "out"), "roots": {},
            "previous": None, "force": False, "files": {}, "options": options}
    record = execute(spec)
    assert record["status"] == "failed" and record["outputs"] == {}
    assert named in record["message"]


def test_dataset_report_shows_a_verdict_that_is_not_text_as_missing():
    # A skipped qa task's summary comes from the manifest on disk, which may hold anything.
    from sportspose.qa.batch.dataset_report import _verdict, _verdict_class

    for verdict in (3, ["PASS"], {"a": 1}, None):
        s = {"name": "S01", "summary": {"verdict": verdict}}
        assert _verdict(s) == "—" and _verdict_class(s) is None
    s = {"name": "S01", "summary": {"verdict": "FAIL"}}
    assert _verdict(s) == "FAIL" and _verdict_class(s) == "fail"


def test_tasks_of_a_session_without_calibration_fail_with_the_commands_message(dataset, tmp_path):
    # session.toml may leave out 'calibration' when every trial gives poses3d; a trial that also gives
    # keypoints2d is planned for reconstruct and check-cameras, which need the cameras: a failed record
    # with the commands' message, not a TypeError (Path(None)) that Dask retries.
    from sportspose.qa.batch.tasks import execute

    root = tmp_path / "S01"
    shutil.copytree(dataset / "S01", root)
    text = (root / "session.toml").read_text()
    assert 'calibration = "calibration.toml"' in text
    text = text.replace('calibration = "calibration.toml"', "")
    text = re.sub(r'keypoints2d = "(trials/\w+)/keypoints2d.npz"',
                  lambda m: f'{m.group(0)}\nposes3d = "{m.group(1)}/poses3d.npz"', text)
    (root / "session.toml").write_text(text)
    for kp in root.glob("trials/*/keypoints2d.npz"):
        shutil.copy(kp, kp.with_name("poses3d.npz"))     # only its path is read here
    trial = "tennis_01"
    common = {"session": "S01", "session_path": str(root), "out": str(tmp_path / "out"), "roots": {},
              "previous": None, "force": False, "options": {"reconstruct": {}, "check-cameras": {}}}
    for step, key, what in (("reconstruct", f"reconstruct/S01/{trial}", "reconstructing trials from keypoints2d"),
                            ("check-cameras", "check-cameras/S01", "the rig check")):
        record = execute({**common, "key": key, "step": step, "trial": trial if step == "reconstruct" else None,
                          "files": {}})
        assert record["status"] == "failed", record
        assert f"{what} needs the cameras' calibration" in record["message"]


def test_priorities_put_what_others_wait_for_first_then_the_largest_trials(dataset):
    # Dask runs higher priorities first: a session's qa as soon as it is ready, then the trials by input size,
    # so that the longest trial does not start last and leave a worker idle at the end.
    from types import SimpleNamespace

    from sportspose.qa.batch.plan import plan_tasks
    from sportspose.qa.batch.runner import _Driver

    ds = load_batch_dataset(dataset)
    driver = SimpleNamespace(entries={e.name: e for e in ds.sessions})
    tasks = plan_tasks(ds, ("reconstruct", "qa", "stats"))
    prio = {t.key: _Driver._priority(driver, t) for t in tasks}   # type: ignore[arg-type]
    trials = [t for t in tasks if t.trial is not None]
    for t in tasks:
        if t.trial is None:
            assert prio[t.key] > max(prio[u.key] for u in trials)
    sizes = {t.key: (dataset / t.session / "trials" / t.trial / "keypoints2d.npz").stat().st_size for t in trials}
    assert len(set(sizes.values())) > 1
    assert sorted(sizes, key=lambda k: (-sizes[k], k)) == sorted(sizes, key=lambda k: (-prio[k], k))


def test_dataset_report_says_why_nothing_is_ranked_when_no_subject_was_scored():
    from sportspose.qa.batch.dataset_report import build_dataset_html, dataset_table
    html = build_dataset_html({"sessions": [], "title": "empty"}, dataset_table({}), {}, {})
    section = html.split("<h2>Worst subjects and joints</h2>", 1)[1].split("<h2>", 1)[0]
    assert "Nothing to rank: no subject was scored by qa" in section      # not an empty section
