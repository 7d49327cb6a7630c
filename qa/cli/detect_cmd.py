"""``sportspose detect SESSION [--trial NAME] [--model PATH] --out DIR``: videos -> keypoints2d.npz."""
import argparse
from typing import TYPE_CHECKING

from sportspose.qa.cli.options import number, option

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(subparsers: "Subparsers") -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "detect", help="2D keypoints (COCO-17) from the synchronised videos of a session",
        description="Run a top-down 2D pose model on every trial of SESSION that has a 'videos' folder "
                    "(one <camera>.<ext> per camera of calibration.toml, read in lockstep) and write "
                    "DIR/<trial>/keypoints2d.npz: x, y in image pixels and confidence in [0, 1], NaN where "
                    "no person was found, cameras in calibration order. The session folder is not "
                    "modified. Default model: BlazePose (full), shipped in the package (Apache-2.0), "
                    "converted to ONNX at first use; no network is used.")
    p.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; outside SESSION)")
    p.add_argument("--trial", metavar="NAME", help="only this trial (default: every trial with videos)")
    option(p, "--model", metavar="PATH", help="ONNX COCO-17 top-down model (default: BlazePose)",
           doc="ONNX COCO-17 top-down model: input (N, 3, H, W) RGB with ImageNet normalisation, "
               "output heatmaps (N, 17, h, w) (HRNet) or SimCC (N, 17, W*k), (N, 17, H*k) "
               "(RTMPose). Default: BlazePose (full), whose model files ship in the package")
    p.add_argument("--max-frames", type=number(lo=1, integer=True), metavar="N",
                   help="only the first N frames of each trial")
    option(p, "--device", choices=("auto", "cpu", "cuda"), default="auto",
           help="onnxruntime provider: auto (CUDA if installed), cpu or cuda",
           doc="Where the pose model runs: 'auto' uses onnxruntime's CUDAExecutionProvider when the installed "
               "onnxruntime has it (the gpu extra) and the CPU otherwise; 'cuda' refuses to run without it; "
               "the provider that ran is printed on stderr. Default: auto")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import sys

    from sportspose.pipeline.detection import detect
    detector = detect.load_detector(args.model, device=args.device)
    print(f"detect: {detector.name} on onnxruntime {detector.provider} (--device {args.device})", file=sys.stderr)
    written = detect.detect_session(args.session, args.out, trial=args.trial, model=args.model,
                             max_frames=args.max_frames, progress=True, detector=detector,
                             warn=lambda line: print(f"warning: {line}", file=sys.stderr))
    for path in written:
        print(path, file=sys.stdout)
    return 0
