"""Time ``sportspose qa`` on a subject of 27 trials with poses3d given (issue 15: target 5 s).

Builds (once, seeded, with ``sportspose.qa.synth``) a session of 2 calibration
and 25 evaluation trials (5 activities x 5 repetitions, 6,869 frames at 90 Hz),
reconstructs it once so that every trial gives ``poses3d``, and writes two
session files over the same trials: ``poses3d.toml`` (poses3d and markers only:
what a lab that reconstructed elsewhere brings) and ``session.toml`` (also
keypoints2d, so that ``qa`` runs the rig check as well).

Each timed run is a fresh process, as a user's ``sportspose qa`` is, so import
costs count. The child wraps the workbench's stages with timers and runs the
CLI; the parent prints the median of ``--runs`` runs of the process wall time
and of each stage:

    imports       sportspose's CLI, the workbench, pandas, matplotlib (what a run imports up front)
    load          poses3d.npz and markers.c3d of every trial, synchronised
    protocol fit  the joint-protocol weights (paper Eq. 5)
    scoring       reference joints, errors, sync check (shown on its own too), coverage, tables
    figures       each figure type of the report, then the HTML around them; "draw + PNG" is the
                  time in plots._png (main: savefig of every figure; here: the single-panel
                  figures, as error_over_time draws and encodes its stacked panels itself)
    csv           per_activity.csv, per_joint.csv, protocol_fit.csv

plus the peak resident memory of a run and the load average before and after.
``--baseline-python PATH`` interleaves runs of another install's interpreter
(for example a venv with main's sportspose) with this one, run for run, and
prints the ratio of the medians, which survives the load better than either
figure. ``--rig-check`` adds one run of ``session.toml`` with the rig check
and camera ablation (what they cost on top).

    .venv/bin/python benchmarks/bench_qa.py [--runs 5] [--workdir DIR] [--baseline-python PATH] [--rig-check]
"""
import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ("imports", "load", "protocol fit", "scoring", "  sync check", "joint_bars", "error_over_time",
          "error_distributions", "bland_altman", "marker_gaps", "protocol_fit_bars", "  draw + PNG of figures",
          "html", "csv", "camera check")
FIGURES = ("joint_bars", "error_over_time", "error_distributions", "bland_altman", "marker_gaps",
           "protocol_fit_bars")
SEED = 0
REPS = 5


# ----------------------------------------------------------------------------- the session

def build_session(root):
    """Write the synthetic subject under ``root`` once (a stamp file marks it complete)."""
    root = Path(root)
    stamp = root / "BUILT"
    if stamp.is_file() and stamp.read_text() == f"seed {SEED} reps {REPS}\n":
        return root
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session
    from sportspose.qa.synth import write_session

    t0 = time.perf_counter()
    write_session(root, seed=SEED, reps=REPS, overwrite=True)
    # reconstruct refuses an --out inside the session it reads: write beside it, then move the
    # poses into the session, where the session.toml written below points at them
    beside = root.parent / f"{root.name}_poses3d"
    shutil.rmtree(beside, ignore_errors=True)
    made = reconstruct_session(root, beside, progress=True)
    shutil.rmtree(root / "poses3d", ignore_errors=True)
    shutil.move(beside, root / "poses3d")
    paths = {name: root / "poses3d" / p.relative_to(beside) for name, p in made.items()}
    text = (root / "session.toml").read_text()
    with_poses, only_poses = [], []
    for line in text.splitlines():
        if line.startswith("keypoints2d = "):
            name = line.split('"')[1].split("/")[1]
            poses = f'poses3d = "{paths[name].relative_to(root).as_posix()}"'
            with_poses += [line, poses]
            only_poses.append(poses)
        else:
            with_poses.append(line)
            only_poses.append(line)
    (root / "session.toml").write_text("\n".join(with_poses) + "\n")
    (root / "poses3d.toml").write_text("\n".join(only_poses) + "\n")
    stamp.write_text(f"seed {SEED} reps {REPS}\n")
    print(f"built the session in {time.perf_counter() - t0:.0f} s: {root}", file=sys.stderr)
    return root


# ----------------------------------------------------------------------------- one timed run (child)

def child(session, out, camera_check):
    """Run the CLI's qa with the workbench's stages timed; print one JSON line."""
    t_start = time.perf_counter()
    totals = {}

    def timed(stage, fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[stage] = totals.get(stage, 0.0) + time.perf_counter() - t0
        return wrapper

    def wrap(module, name, stage):
        if hasattr(module, name):          # another install may lack a helper: its stage stays 0
            setattr(module, name, timed(stage, getattr(module, name)))

    from sportspose.qa import cli
    from sportspose.qa.validation import plots, report, tables, workbench  # noqa: F401 (report: its import time counts)
    totals["imports"] = time.perf_counter() - t_start

    wrap(workbench, "_markerless", "load")
    wrap(workbench, "_load_markers", "load")
    wrap(workbench, "fit_protocol", "protocol fit")
    wrap(workbench, "check_offset", "  sync check")
    wrap(workbench, "write_report", "report")
    wrap(workbench, "_camera_check", "camera check")
    wrap(tables, "write_csv", "csv")
    for name in FIGURES:
        wrap(plots, name, name)
    wrap(plots, "_png", "  draw + PNG of figures")
    wrap(workbench, "run_qa", "run_qa")

    args = ["qa", str(session), "--out", str(out)] + ([] if camera_check else ["--no-camera-check"])
    with open(os.devnull, "w") as null:
        stdout, sys.stdout = sys.stdout, null
        try:
            rc = cli.main(args)
        finally:
            sys.stdout = stdout
    if rc != 0:
        raise SystemExit(f"sportspose {' '.join(args)} exited {rc}")
    figures = sum(totals.get(f, 0.0) for f in FIGURES)
    totals["html"] = totals.pop("report", 0.0) - figures
    run = totals.pop("run_qa")
    totals["scoring"] = run - sum(totals.get(k, 0.0) for k in
                                  ("load", "protocol fit", "html", "csv", "camera check")) - figures
    totals["process"] = time.perf_counter() - t_start
    totals["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(totals))


# ----------------------------------------------------------------------------- the parent

def run_child(python, session, out, *, camera_check=False):
    cmd = [python, str(Path(__file__).resolve()), "--child", str(session), str(out)]
    if camera_check:
        cmd.append("--camera-check")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(out).parent)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    totals = json.loads(proc.stdout.strip().splitlines()[-1])
    totals["wall"] = wall
    return totals


def median(values):
    values = sorted(values)
    n = len(values)
    return 0.5 * (values[(n - 1) // 2] + values[n // 2])


def summary(label, runs):
    walls = [r["wall"] for r in runs]
    print(f"\n{label}: {len(runs)} runs, wall {median(walls):.2f} s median (min {min(walls):.2f}, "
          f"max {max(walls):.2f}); peak RSS {median([r['peak_rss_mib'] for r in runs]):.0f} MiB")
    for stage in STAGES:
        values = [r.get(stage, 0.0) for r in runs]
        if any(values):
            print(f"  {stage:<26} {median(values):6.2f} s")
    rest = median([r["wall"] - r["process"] for r in runs])
    print(f"  {'interpreter start and exit':<26} {rest:6.2f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5, help="timed runs of each interpreter (default 5)")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="where the session is built and kept for later runs (default: a temporary folder)")
    ap.add_argument("--baseline-python", metavar="PATH",
                    help="python of another sportspose install, timed run for run with this one")
    ap.add_argument("--rig-check", action="store_true",
                    help="also time one run with the rig check and camera ablation (minutes)")
    ap.add_argument("--child", nargs=2, metavar=("SESSION", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--camera-check", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(*args.child, args.camera_check)
    if args.runs < 1:
        ap.error("--runs must be at least 1")

    with tempfile.TemporaryDirectory(prefix="bench_qa_") as tmp:
        root = build_session(args.workdir or Path(tmp) / "session")
        n_frames = _frames(root)
        pythons = [("this tree", sys.executable)]
        if args.baseline_python:
            pythons.insert(0, ("baseline", args.baseline_python))
        print(f"qa of {root / 'poses3d.toml'}: 27 trials, {n_frames:,} frames, poses3d given, --no-camera-check")
        load_before = os.getloadavg()
        runs = {label: [] for label, _ in pythons}
        for i in range(args.runs):          # interleaved: both feel the same load
            for label, python in pythons:
                out = Path(tmp) / f"out_{label.replace(' ', '_')}_{i}"
                runs[label].append(run_child(python, root / "poses3d.toml", out))
        load_after = os.getloadavg()
        for label, python in pythons:
            summary(f"{label} ({python})", runs[label])
        mine = median([r["wall"] for r in runs["this tree"]])
        print(f"\nthis tree: {n_frames / mine:,.0f} frames/s of QA; target 5 s: {'met' if mine <= 5 else 'NOT met'}")
        if args.baseline_python:
            base = median([r["wall"] for r in runs["baseline"]])
            print(f"baseline / this tree: {base / mine:.2f}x")
        print(f"load average before {_load(load_before)}, after {_load(load_after)} on {os.cpu_count()} CPUs")
        if args.rig_check:
            before = os.getloadavg()
            r = run_child(sys.executable, root / "session.toml", Path(tmp) / "out_rig", camera_check=True)
            print(f"\nwith the rig check and camera ablation (session.toml, keypoints2d too), one run: "
                  f"wall {r['wall']:.1f} s, of which camera check {r.get('camera check', 0.0):.1f} s "
                  f"(+{r['wall'] - mine:.1f} s over the median above); peak RSS {r['peak_rss_mib']:.0f} MiB; "
                  f"load average before {_load(before)}, after {_load(os.getloadavg())}")
    return 0


def _frames(root):
    import numpy as np
    truth = np.load(root / "ground_truth.npz", allow_pickle=False)
    return sum(truth[k].shape[0] for k in truth.files if k.endswith("/keypoints3d"))


def _load(avg):
    return " / ".join(f"{x:.2f}" for x in avg)


if __name__ == "__main__":
    sys.exit(main())
