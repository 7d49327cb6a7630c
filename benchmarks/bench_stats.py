"""Time the dataset statistics (paper Sec. 4.2) on synthetic datasets of realistic size.

Prints the median of several runs of: kinematics of one dataset (all frames),
local movement of 50,000 poses (the paper's subset, 50 voxel sides), and the
whole ``compute_stats`` of two datasets; frames per second and peak memory.

    .venv/bin/python benchmarks/bench_stats.py [--frames 180000] [--runs 5]
"""
import argparse
import os
import resource

import numpy as np
from sportspose.qa.stats.compute import compute_stats, valid_poses
from sportspose.qa.stats.datasets import Dataset, Sequence
from sportspose.qa.stats.local_movement import local_movement
from sportspose.qa.stats.speed import dataset_kinematics

from loadavg import load_average
from timing import median_time



def random_walk_dataset(name, n_frames, *, seq_len=900, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 300, (17, 3)) + (0, 0, 1000)
    seqs = []
    for k in range(0, n_frames, seq_len):
        n = min(seq_len, n_frames - k)
        seqs.append(Sequence(f"s{k}", base + rng.normal(0, 5, (n, 17, 3)).cumsum(axis=0), 90.0))
    return Dataset(name, tuple(seqs))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=180_000, help="frames per dataset (default 180000)")
    ap.add_argument("--runs", type=int, default=5, help="runs per measurement (default 5)")
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    a = random_walk_dataset("a", args.frames, seed=0)
    b = random_walk_dataset("b", args.frames, seed=1)
    poses = valid_poses(a, 50_000, seed=0)

    t_kin = median_time(lambda: dataset_kinematics(a), args.runs)
    t_lm = median_time(lambda: [local_movement(poses, p) for p in ("wrist", "ankle")], args.runs)
    t_all = median_time(lambda: compute_stats([a, b]), args.runs)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"kinematics, {args.frames} frames: median {t_kin:.3f} s ({args.frames / t_kin:,.0f} frames/s)")
    print(f"local movement, 50000 poses x 2 parts x 50 sides: median {t_lm:.3f} s")
    print(f"compute_stats, 2 datasets x {args.frames} frames: median {t_all:.3f} s "
          f"({2 * args.frames / t_all:,.0f} frames/s)")
    print(f"peak resident memory: {peak_mb:.0f} MB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
