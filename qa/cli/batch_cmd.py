"""``sportspose batch DATASET --out DIR``: every step of every session, as tasks on Dask."""
import argparse
import os
import sys
from typing import TYPE_CHECKING

from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.qa.cli.options import add_settings, number, option, settings_from_args

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers

_STEPS = "detect,reconstruct,qa,check-cameras,stats"


def add_parser(subparsers: "Subparsers") -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "batch", help="run detect, reconstruct, qa, check-cameras and stats over a whole dataset on Dask",
        description="Run the steps of a lab's workflow over every session of DATASET (a folder of session "
                    "folders, or a dataset.toml listing them) as one task graph on Dask: detect and reconstruct "
                    "per trial, qa and check-cameras per session after its trials, stats once over every "
                    "reconstructed trial, then DIR/dataset_table.csv and DIR/dataset_report.html across "
                    "subjects. Tasks run the commands' own code and pass file paths, so a running Dask cluster "
                    "whose workers see the same files (--scheduler) runs the same graph. Resumable: "
                    "DIR/batch_manifest.json records each task's input hashes, parameters and outputs, and a "
                    "rerun skips what is unchanged. A failing trial or session is recorded in "
                    "DIR/batch_errors.csv and the others go on; the exit status is then 1.")
    p.add_argument("dataset", metavar="DATASET", help="folder of session folders, or a dataset.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; outside every session)")
    option(p, "--steps", default=None, metavar="LIST", help="comma-separated steps to run (default: all)",
           doc=f"comma-separated steps to run, of {_STEPS} (default: all that this installation has)")
    p.add_argument("--workers", type=number(lo=1, hi=4096, integer=True), default=None, metavar="N",
                   help=f"worker processes of the local Dask cluster (default: one per CPU, here {os.cpu_count()})")
    option(p, "--scheduler", metavar="ADDRESS",
           help="a running Dask scheduler (tcp://host:8786) instead of a local one",
           doc="a running Dask scheduler (tcp://host:8786) instead of a local cluster; its workers "
               "must see DATASET and DIR at the same paths and have sportspose installed")
    p.add_argument("--force", action="store_true", help="redo every task, whatever the manifest says")
    p.add_argument("--model", metavar="PATH", help="detect: ONNX COCO-17 top-down model (default: BlazePose)")
    p.add_argument("--max-frames", type=number(lo=1, integer=True), metavar="N",
                   help="detect: only the first N frames of each trial")
    p.add_argument("--resample", action="store_true",
                   help="qa: resample markers to the session fps when the C3D rate differs")
    p.add_argument("--keep-prefix", action="store_true", help="qa: keep subject prefixes of C3D labels")
    p.add_argument("--no-ablation", action="store_true", help="check-cameras: skip the camera ablation")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_settings(p.add_argument_group("reconstruct options (as 'sportspose reconstruct')"), ReconstructionParams)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from sportspose.qa.batch.plan import parse_steps
    from sportspose.qa.batch.runner import BatchOptions, run_batch
    from sportspose.qa.batch.tasks import qa_options

    if args.workers is not None and args.scheduler is not None:
        from sportspose.protocols.errors import InputError
        raise InputError("--workers sizes the local cluster; a running cluster (--scheduler) has its own workers")
    from sportspose.qa.batch.tasks import available_steps

    steps = parse_steps(args.steps, available_steps()) if args.steps is not None else available_steps()
    options = BatchOptions(model=args.model, max_frames=args.max_frames,
                           reconstruction=settings_from_args(ReconstructionParams, args),
                           qa=qa_options(resample_markers=args.resample, strip_prefix=not args.keep_prefix),
                           check_cameras={"ablation": not args.no_ablation})
    result = run_batch(args.dataset, args.out, steps=steps, workers=args.workers, scheduler=args.scheduler,
                       force=args.force, options=options, progress=not args.no_progress,
                       echo=lambda line: print(line, file=sys.stderr))
    return result.exit_code
