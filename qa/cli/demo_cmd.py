"""``sportspose demo``: the whole chain on the sample session, or on a synthetic one written for the run.

A clone has ``data_samples/`` (``sportspose synth data_samples --seed 0
--frames 150``); a plain ``pip install .`` has not (it is not package data).
Without it the demo writes that same synthetic session into a temporary
folder, says so, runs on it and removes it afterwards.
"""
import argparse
import os
import sys
import tempfile
from contextlib import ExitStack
from pathlib import Path

from sportspose.protocols.files import output_roots
from sportspose.qa.cli.options import number, option

#: Where to look for the sample session instead of the source tree and the working folder.
SAMPLES_ENV = "SPORTSPOSE_DATA_SAMPLES"
#: The synthetic session the demo writes without one: data_samples/'s seed and length.
DEMO_SEED = 0
DEMO_FRAMES = 150


def default_session() -> Path | None:
    """The sample session folder, or None.

    ``$SPORTSPOSE_DATA_SAMPLES`` when set; otherwise ``data_samples/`` beside
    the sportspose sources (a clone, an editable install) or in the working folder.
    """
    override = os.environ.get(SAMPLES_ENV)
    if override:
        candidates = [Path(override)]
    else:
        here = Path(__file__).resolve()
        candidates = [parent / "data_samples" for parent in here.parents] + [Path.cwd() / "data_samples"]
    return next((c for c in candidates if (c / "session.toml").is_file()), None)


def add_parser(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo", help="run reconstruction and QA on the sample session (or a synthetic one), print Table 2",
        description="Run the whole chain on a session: reconstruct every trial that lacks poses3d into "
                    "OUT/poses3d/, then the marker-based QA (with the rig check and camera ablation) into OUT/qa/ "
                    "(per_activity.csv, per_joint.csv, protocol_fit.csv, report.html), and print the Table-2 "
                    "layout (errors in mm). The session is --session, else data_samples/ of the sportspose "
                    f"source tree (${SAMPLES_ENV} names another folder to look in), else - after a plain "
                    "'pip install', which has no data_samples/ - a synthetic session written into a temporary "
                    f"folder for the run ('sportspose synth --seed {DEMO_SEED} --frames {DEMO_FRAMES}', the "
                    "sample session itself) and removed afterwards. The session folder is not modified.")
    option(p, "--session", metavar="DIR", help="session folder (default: data_samples/, else a synthetic one)",
           doc="session folder (default: data_samples/, else a synthetic session written for the run)")
    p.add_argument("--out", default="demo_out", metavar="DIR", help="output folder (default: ./demo_out)")
    option(p, "--frames", type=number(lo=30, hi=100_000, integer=True), default=DEMO_FRAMES, metavar="N",
           help="frames per trial of a synthetic session the demo writes",
           doc=f"frames per trial of the synthetic session, when the demo writes one "
               f"(default: {DEMO_FRAMES}, as data_samples/)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import warnings

    from sportspose.qa.cli.qa_cmd import print_result
    from sportspose.qa.validation.workbench import SyncWarning, run_qa

    out = Path(args.out)
    label = None
    with ExitStack() as stack:
        session = Path(args.session) if args.session else default_session()
        if session is None:
            session = _synthetic_session(stack, args.frames)
            label = (f"synthetic, written for this demo into a temporary folder removed after it ('sportspose "
                     f"synth DIR --seed {DEMO_SEED} --frames {args.frames}' writes it again)")
        elif args.frames != DEMO_FRAMES:
            print(f"demo: note: --frames applies to a synthetic session only; {session} is used as it is",
                  file=sys.stderr)
        print(f"demo: session {session}", file=sys.stderr)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SyncWarning)
            result = run_qa(session, out / "qa", poses3d_dir=out / "poses3d", progress=True)
        if label is not None:       # the report must not send a reader to the deleted folder
            from sportspose.qa.validation.report import write_report
            write_report(result, result.files["report"], session_label=label)
    print_result(result)
    return 0


def _synthetic_session(stack: ExitStack, frames: int) -> Path:
    """Write the demo's synthetic session into a temporary folder that ``stack`` removes."""
    from tqdm import tqdm

    from sportspose.qa.synth import write_session

    where = "beside the sportspose sources or in the working folder"
    if os.environ.get(SAMPLES_ENV):
        where = f"in ${SAMPLES_ENV} ({os.environ[SAMPLES_ENV]})"
    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sportspose_demo_"))) / "session"
    stack.enter_context(output_roots(folder.parent))      # the synthetic session is this command's to write
    print(f"demo: no sample session (data_samples/session.toml) {where}; writing a synthetic session into "
          f"{folder} ('sportspose synth {folder} --seed {DEMO_SEED} --frames {frames}'), removed after the run",
          file=sys.stderr)
    return write_session(folder, seed=DEMO_SEED, n_frames=frames,
                         progress=lambda items: tqdm(items, desc="synth trials", unit="trial", disable=None))
