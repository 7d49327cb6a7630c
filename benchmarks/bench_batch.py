"""Time ``sportspose batch`` on synthetic subjects: speed-up of 2 workers over 1, overhead per task.

Writes a synthetic dataset (``--subjects`` subjects, the natural trial lengths
unless ``--frames``), then, on a LocalCluster of worker processes started
outside the timings, runs the batch (reconstruct, qa without its rig check,
stats and the dataset report; ``--check-cameras`` adds that step) ``--runs`` times into fresh folders with 1 and with 2 workers. Prints

- the median wall time per worker count, frames per second, the speed-up;
- the same work as the commands one by one in this process (the peer);
- the scheduling overhead per task: a rerun whose every task is skipped (the
  driver's whole round trip: spec, submit, the worker's hash check, the
  record, the manifest write), and a no-op task through Dask alone;
- per step: tasks, median and largest task time, bytes moved between client
  and worker (the pickled record; the spec is of its size) and file bytes read
  and written;
- peak resident memory of the workers and of this process, the load average
  before and after.

    .venv/bin/python benchmarks/bench_batch.py [--subjects 4] [--runs 3] [--frames N]
"""
import argparse
import contextlib
import io
import os
import pickle
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _one_by_one(dataset, out, check_cameras):
    """The same work as commands, in this process, subject after subject: qa (which reconstructs
    every trial into --poses3d-dir) without its rig check, check-cameras if asked, then stats."""
    from sportspose.qa.cli import main

    names = sorted(p.name for p in dataset.iterdir() if (p / "session.toml").is_file())
    for n in names:
        assert main(["qa", str(dataset / n), "--out", str(out / n / "qa"), "--poses3d-dir",
                     str(out / n / "poses3d"), "--no-camera-check"]) == 0
        if check_cameras:
            assert main(["check-cameras", str(dataset / n), "--out", str(out / n / "camera_check"),
                         "--no-progress"]) == 0
    args = ["stats", *(str(out / n / "poses3d") for n in names)]
    for n in names:
        args += ["--name", n]
    assert main(args + ["--out", str(out / "stats")]) == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=4, help="synthetic subjects (default 4)")
    ap.add_argument("--runs", type=int, default=3, help="runs per worker count (default 3)")
    ap.add_argument("--frames", type=int, default=None, help="frames per trial (default: natural lengths)")
    ap.add_argument("--no-peer", action="store_true", help="skip the commands-one-by-one baseline")
    ap.add_argument("--check-cameras", action="store_true",
                    help="also the check-cameras step (7 held-out reconstructions per trial and the ablation: "
                         "about 8x the reconstruction work)")
    args = ap.parse_args()

    import distributed

    from sportspose.qa.batch.runner import BatchOptions, run_batch
    from sportspose.qa.batch.tasks import qa_options
    from sportspose.qa.synth import write_dataset

    steps = ("reconstruct", "qa", "check-cameras", "stats") if args.check_cameras else ("reconstruct", "qa", "stats")
    options = BatchOptions(qa=qa_options(camera_check=False))        # qa --no-camera-check
    load_before = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        dataset = tmp / "lab"
        write_dataset(dataset, n_subjects=args.subjects, seed=0, n_frames=args.frames)
        frames = 0
        from sportspose.pipeline.io.arrays import load_keypoints2d
        for kp in dataset.rglob("keypoints2d.npz"):
            frames += load_keypoints2d(kp).keypoints.shape[0]
        print(f"dataset: {args.subjects} subjects, {frames} frames of 7 cameras in "
              f"{len(list(dataset.rglob('keypoints2d.npz')))} trials")

        walls, last = {}, None
        for n_workers in (1, 2):
            cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None, silence_logs=40)
            client = distributed.Client(cluster)
            try:
                # Warm the workers (imports) so that the timings are of the work.
                client.run(lambda: __import__("sportspose.qa.validation.workbench"))
                times, cores = [], []
                for r in range(args.runs):
                    out = tmp / f"out_{n_workers}_{r}"
                    cpu0 = sum(client.run(_cpu_seconds).values())
                    wall, result = _timed(lambda: run_batch(dataset, out, steps=steps, client=client,
                                                            options=options, progress=False, echo=lambda _: None))
                    cores.append((sum(client.run(_cpu_seconds).values()) - cpu0) / wall)
                    assert result.exit_code == 0, result.failures
                    times.append(wall)
                walls[n_workers] = times
                if n_workers == 2:
                    last = (out, result)
                    skip_wall, skipped = _timed(lambda: run_batch(dataset, out, steps=steps, client=client,
                                                                  options=options, progress=False,
                                                                  echo=lambda _: None))
                    assert skipped.counts["skipped"] == len(skipped.records)
                    noop = []
                    for _ in range(3):
                        t, _ = _timed(lambda: client.gather([client.submit(int, i, pure=False) for i in range(200)]))
                        noop.append(t / 200)
                    worker_rss = client.run(lambda: __import__("resource").getrusage(0).ru_maxrss / 1024)
            finally:
                client.close()
                cluster.close()
            print(f"--workers {n_workers}: median {statistics.median(times):.2f} s over {len(times)} runs "
                  f"({', '.join(f'{t:.2f}' for t in times)}), {frames / statistics.median(times):,.0f} frames/s, "
                  f"workers busy {statistics.median(cores):.2f} CPUs on average (CPU s / wall s)")

        speedup = statistics.median(walls[1]) / statistics.median(walls[2])
        print(f"speed-up of 2 workers over 1: {speedup:.2f}x (target >= 1.7x on 2 cores)")
        out, result = last
        n_tasks = len(result.records)
        print(f"scheduling overhead per task: {1000 * skip_wall / len(skipped.records):.1f} ms for a skipped task "
              f"(rerun of {len(skipped.records)} tasks in {skip_wall:.2f} s); "
              f"{1000 * statistics.median(noop):.2f} ms for a no-op task through Dask alone")

        print("per step (the last 2-worker run): tasks, median / largest task s, pickled record sent back (the "
              "spec sent out is of its size: paths, parameters, the last record), file MB read / written per task")
        by_step = {}
        for key, rec in result.records.items():
            spec_bytes = len(pickle.dumps(rec))
            read = sum(v["size"] for v in rec["inputs"].values() if v)
            written = sum(v["size"] for v in rec["outputs"].values())
            by_step.setdefault(rec["step"], []).append((rec["seconds"], spec_bytes, read, written, key))
        for step, rows in by_step.items():
            secs = [r[0] for r in rows]
            big = max(rows)
            print(f"  {step:12s} {len(rows):3d} tasks  {statistics.median(secs):6.2f} / {big[0]:6.2f} s "
                  f"({big[4]})  {statistics.median(r[1] for r in rows) / 1e3:6.1f} kB  "
                  f"{statistics.median(r[2] for r in rows) / 1e6:6.2f} / "
                  f"{statistics.median(r[3] for r in rows) / 1e6:6.2f} MB")
        print(f"tasks: {n_tasks}; peak RSS per worker: {', '.join(f'{v:.0f} MB' for v in worker_rss.values())}")

        if not args.no_peer:
            with contextlib.redirect_stdout(io.StringIO()):
                peer, _ = _timed(lambda: _one_by_one(dataset, tmp / "peer", args.check_cameras))
            print(f"peer, the commands one by one in one process: {peer:.2f} s; batch --workers 2 is "
                  f"{peer / statistics.median(walls[2]):.2f}x faster, --workers 1 "
                  f"{peer / statistics.median(walls[1]):.2f}x")
        print(f"peak RSS of this process: {_peak_rss_mb():.0f} MB")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        load_after = os.getloadavg()
        print(f"load average (1, 5, 15 min) before {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}, "
              f"after {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
