"""``sportspose reconstruct SESSION --out DIR``: 2D keypoints -> poses3d.npz per trial (paper Sec. 3.1)."""
import argparse
import sys
from pathlib import Path

from sportspose.pipeline.io.exports import EXPORTERS, TRC_AXES
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.pipeline.reconstruction.time_offsets import SYNC_MODES
from sportspose.qa.cli.keypoints_dir import session_from_args
from sportspose.qa.cli.options import add_settings, option, settings_from_args


def add_parser(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "reconstruct", help="triangulate 3D joints (mm) from the 2D keypoints of a session",
        description="For every trial with keypoints2d (or those named by --trial), write "
                    "DIR/<trial>/poses3d.npz: COCO-17 joints in mm, with provenance (chosen camera subset "
                    "bitmask, reprojection error in px, views used, the parameters as JSON). "
                    "Method 'subsets' is the SportsPose paper's: every camera subset of >= 2 cameras "
                    "triangulated (least confident cameras dropped with --confidence-threshold), a temporal "
                    "shortest path, non-linear refinement and a zero-lag Butterworth filter; the default node "
                    "cost of the path leaves out a camera only when its residual is an outlier.")
    p.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder; DIR/<trial>/poses3d.npz is written")
    option(p, "--trial", action="append", metavar="NAME", default=None,
           help="reconstruct only this trial (repeatable; default: every trial)",
           doc="reconstruct only this trial (repeatable); default: every trial with keypoints2d")
    option(p, "--keypoints", metavar="DIR", help="read DIR/<trial>/keypoints2d.npz (detect's output) instead",
           doc="read DIR/<trial>/keypoints2d.npz (the output of 'sportspose detect') in place of the "
               "session's keypoints2d")
    add_settings(p, ReconstructionParams)
    option(p, "--export", action="append", choices=sorted(EXPORTERS), default=[],
           help="also write DIR/<trial>/poses3d.<fmt> (repeatable)",
           doc="also write DIR/<trial>/poses3d.<fmt> (C3D and CSV in the world frame, mm; TRC for "
               "OpenSim, mm, axes as --trc-axes); repeatable")
    option(p, "--trc-axes", choices=TRC_AXES, default="pose2sim",
           help="TRC axes: pose2sim (X, Y, Z) = world (y, z, x), Y up; rotate-x; world",
           doc="TRC axes: 'pose2sim' TRC (X, Y, Z) = world (y, z, x), Y up, as Pose2Sim writes; "
               "'rotate-x' (x, z, -y), Y up; 'world' (x, y, z), Z up; default pose2sim")
    option(p, "--sync", choices=SYNC_MODES, default="session",
           help="cameras out of time: session offsets, auto (estimated per trial) or off",
           doc="cameras out of time: 'session' applies each trial's camera_frame_offsets (session.toml), "
               "else the calibration's [metadata] frame_offsets; 'auto' starts from those and estimates "
               "each camera's offset in every trial from its 2D (each camera held out against the others, "
               "sub-frame), applying those significant and at least half a frame; 'off' applies none. "
               "Sub-frame offsets interpolate the 2D tracks in time; the offsets applied are written "
               "into poses3d.npz (frame_offsets, params); default session")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def params_from_args(args: argparse.Namespace) -> ReconstructionParams:
    """ReconstructionParams from parsed options (InputError on bad values)."""
    return settings_from_args(ReconstructionParams, args)


def run(args: argparse.Namespace) -> int:
    from sportspose.pipeline.io.exports import export_poses
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session

    params = params_from_args(args)
    session = session_from_args(args, "reconstruct")
    written = reconstruct_session(session, args.out, trials=args.trial, params=params,
                                  progress=not args.no_progress, sync=args.sync,
                                  log=lambda line: print(f"sportspose reconstruct: {line}", file=sys.stderr))
    from sportspose.pipeline.io.arrays import load_poses3d
    from sportspose.pipeline.reconstruction.summary import trial_summary
    for trial, path in written.items():
        poses = load_poses3d(path)
        x = poses.extras
        print(trial_summary(trial, poses.joints, x["reprojection_error"], x["subsets"],
                            [str(c) for c in x["cameras"]]))
        for fmt in args.export:
            assert poses.fps is not None        # reconstruct_session writes the session's rate
            export_poses(Path(path).with_suffix(f".{fmt}"), poses.joints, fps=poses.fps, format=fmt,
                         trc_axes=args.trc_axes)
        print(path)
    return 0
