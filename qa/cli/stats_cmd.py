"""``sportspose stats INPUT... --out DIR``: dataset statistics of paper Section 4.2."""
import sys
import warnings

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.protocols.session import MAX_FPS
from sportspose.qa.cli.options import number
from sportspose.qa.stats.options import (
    DEFAULT_CUTOFF_HZ,
    DEFAULT_MAX_SIZE_RATIO,
    DEFAULT_N_POSES,
    DEFAULT_N_SIDES,
    LAYOUTS,
    UNITS,
)


def add_parser(subparsers):
    p = subparsers.add_parser(
        "stats", help="speed/acceleration CDFs and local movement of pose datasets (paper Sec. 4.2)",
        description="Compare pose datasets as Section 4.2 of the SportsPose paper: speed and acceleration "
                    "of wrists, ankles and hips (CDF plots, Fig. 3-4) and the local movement of wrists "
                    "and ankles (cover ratio and AUC, Fig. 7). Each INPUT is a dataset: a poses3d.npz, a "
                    "session folder, a folder of poses3d.npz files, the SportsPose release layout, a CSV "
                    "of joints (<joint>_x/_y/_z columns) or a .npy array (COCO-17 or Human3.6M). Writes "
                    "kinematics.csv, local_movement.csv, local_movement_curve.csv, speed_cdf.png, "
                    "acceleration_cdf.png and local_movement.png into DIR.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="dataset files or folders")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--name", action="append", metavar="NAME",
                   help="dataset name in the tables, one per INPUT in order (default: file or folder name "
                        "without extension)")
    p.add_argument("--fps", type=number(lo=0, lo_open=True, hi=MAX_FPS, unit="Hz"), metavar="HZ",
                   help="frame rate in Hz for inputs that carry none (CSV, .npy, poses3d.npz without fps); "
                        "no default")
    p.add_argument("--unit", choices=tuple(UNITS), default=None,
                   help="length unit of CSV and .npy inputs (default: mm for CSV, m for .npy)")
    p.add_argument("--layout", choices=LAYOUTS, default="auto",
                   help="joint layout of .npy inputs (default auto: 32 joints = Human3.6M, 17 = COCO-17)")
    p.add_argument("--n-poses", type=number(lo=1, hi=10**8, integer=True), default=DEFAULT_N_POSES, metavar="N",
                   help=f"poses per dataset drawn for local movement (default {DEFAULT_N_POSES})")
    p.add_argument("--seed", type=number(lo=0, hi=2**63 - 1, integer=True), default=0, metavar="N", help="seed of the pose draw (default 0)")
    p.add_argument("--no-subsample", action="store_true",
                   help="use every pose for local movement; refused when datasets differ in size by more "
                        f"than {DEFAULT_MAX_SIZE_RATIO:g}x")
    p.add_argument("--n-sides", type=number(lo=2, hi=10_000, integer=True), default=DEFAULT_N_SIDES, metavar="N",
                   help=f"number of voxel sides, log-spaced from 1 to 1/1000 of the limb length "
                        f"(default {DEFAULT_N_SIDES})")
    p.add_argument("--cutoff", type=number(lo=0, unit="Hz"), default=DEFAULT_CUTOFF_HZ, metavar="HZ",
                   help=f"Butterworth cutoff in Hz before differentiation, 4th order zero-lag "
                        f"(default {DEFAULT_CUTOFF_HZ:g}, as the pipeline); 0 disables smoothing")
    p.add_argument("--per-sequence", action="store_true",
                   help="also plot the local movement of every sequence of each dataset on its own "
                        "(paper Fig. 6): DIR/local_movement_sequences_<dataset>.png")
    p.set_defaults(func=run)


def _declared_inputs(inputs):
    """The INPUTs, and for session folders every file their session.toml declares."""
    from pathlib import Path

    from sportspose.protocols.session import load_session

    declared = []
    for item in inputs:
        path = Path(item)
        declared.append(path)
        if (path / "session.toml").is_file():
            declared.extend(load_session(path).protected)
    return declared


def run(args):
    from sportspose.qa.stats.compute import compute_stats, write_sequence_movement, write_stats
    from sportspose.qa.stats.datasets import load_dataset

    names = args.name or []
    if names and len(names) != len(args.inputs):
        raise InputError(f"--name given {len(names)} times but there are {len(args.inputs)} inputs; "
                         "give one --name per INPUT, in order")
    check_output_dir(args.out, _declared_inputs(args.inputs))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        datasets = [load_dataset(path, name=names[i] if names else None, fps=args.fps, unit=args.unit,
                                 layout=args.layout)
                    for i, path in enumerate(args.inputs)]
        result = compute_stats(datasets, n_poses=args.n_poses, seed=args.seed, subsample=not args.no_subsample,
                               n_sides=args.n_sides, cutoff_hz=args.cutoff or None, progress=True)
    for w in caught:
        print(f"sportspose stats: warning: {w.message}", file=sys.stderr)
    for path in write_stats(result, args.out):
        print(path)
    if args.per_sequence:
        for dataset in datasets:
            print(write_sequence_movement(dataset, args.out, n_sides=args.n_sides))
    return 0
