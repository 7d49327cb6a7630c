"""``sportspose stats INPUT... --out DIR``: dataset statistics of paper Section 4.2."""
import sys
import warnings

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.protocols.session import MAX_FPS
from sportspose.qa.cli.options import add_settings, number, option, settings_from_args
from sportspose.qa.stats.options import LAYOUTS, UNITS, StatsParams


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
    option(p, "--name", action="append", metavar="NAME",
           help="dataset name, one per INPUT in order (default: the file name)",
           doc="dataset name in the tables, one per INPUT in order (default: file or folder name "
               "without extension)")
    option(p, "--fps", type=number(lo=0, lo_open=True, hi=MAX_FPS, unit="Hz"), metavar="HZ",
           help="frame rate of inputs that carry none",
           doc="frame rate in Hz for inputs that carry none (CSV, .npy, poses3d.npz without fps); "
               "no default")
    p.add_argument("--unit", choices=tuple(UNITS), default=None,
                   help="length unit of CSV and .npy inputs (default: mm for CSV, m for .npy)")
    option(p, "--layout", choices=LAYOUTS, default="auto",
           help="joint layout of .npy inputs (default: from the joint count)",
           doc="joint layout of .npy inputs (default auto: 32 joints = Human3.6M, 17 = COCO-17)")
    add_settings(p, StatsParams)
    option(p, "--per-sequence", action="store_true", help="also plot each sequence's local movement on its own",
           doc="also plot the local movement of every sequence of each dataset on its own "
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
        params = settings_from_args(StatsParams, args)
        result = compute_stats(datasets, n_poses=params.n_poses, seed=params.seed, subsample=params.subsample,
                               n_sides=params.n_sides, cutoff_hz=params.cutoff_hz or None, progress=True)
    for w in caught:
        print(f"sportspose stats: warning: {w.message}", file=sys.stderr)
    for path in write_stats(result, args.out):
        print(path)
    if args.per_sequence:
        for dataset in datasets:
            print(write_sequence_movement(dataset, args.out, n_sides=args.n_sides))
    return 0
