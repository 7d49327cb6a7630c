"""``sportspose reconstruct SESSION --out DIR``: 2D keypoints -> poses3d.npz per trial (paper Sec. 3.1)."""
import argparse
import sys
from dataclasses import fields
from pathlib import Path

from sportspose.pipeline.io.exports import EXPORTERS, TRC_AXES
from sportspose.pipeline.reconstruction.params import METHODS, PATH_COSTS, ReconstructionParams
from sportspose.pipeline.reconstruction.time_offsets import SYNC_MODES
from sportspose.pipeline.reconstruction.triangulation import EXHAUSTIVE_MAX_CAMERAS, GENERATORS
from sportspose.qa.cli.keypoints_dir import session_from_args
from sportspose.qa.cli.options import number

_D = ReconstructionParams()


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
    p.add_argument("--trial", action="append", metavar="NAME", default=None,
                   help="reconstruct only this trial (repeatable); default: every trial with keypoints2d")
    p.add_argument("--keypoints", metavar="DIR",
                   help="read DIR/<trial>/keypoints2d.npz (the output of 'sportspose detect') in place of the "
                        "session's keypoints2d")
    p.add_argument("--method", choices=METHODS, default=_D.method,
                   help="'subsets' (paper), 'all' (weighted DLT of every camera that saw the joint), "
                        f"'best-subset' (per point the subset of least reprojection error); default {_D.method}")
    p.add_argument("--candidates", choices=GENERATORS, default=_D.candidates,
                   help="how the candidate points are formed: 'exhaustive' (every camera subset of >= --min-cameras: "
                        "120 for 7 cameras, 2^N for N), 'consensus' (every camera pair and its RANSAC consensus set: "
                        f"N (N - 1), 240 for 16 cameras), 'auto' (exhaustive up to {EXHAUSTIVE_MAX_CAMERAS} cameras, "
                        f"consensus beyond); default {_D.candidates}")
    p.add_argument("--max-candidates", type=number(lo=1, hi=10**6, integer=True), default=_D.max_candidates,
                   metavar="N",
                   help="most candidate points per joint and frame (the path's work and memory grow with it): a rig "
                        "whose candidates would exceed it is refused before any work, naming the count; default "
                        f"{_D.max_candidates} (every subset of 8 cameras: 247, the consensus sets of 16: 240)")
    p.add_argument("--path-beam", type=number(lo=0, hi=10**6, integer=True), default=_D.path_beam, metavar="K",
                   help="the temporal path keeps per frame and joint only the K candidates of least node cost (a beam "
                        "search: the path's work falls from S^2 to K^2 per frame); 0: every candidate, the exact "
                        f"shortest path; default {_D.path_beam}")
    p.add_argument("--chunk-frames", type=number(lo=1, hi=10**6, integer=True), default=_D.chunk_frames, metavar="N",
                   help="frames whose candidates are held at once (memory, not results: fewer where a block would "
                        f"exceed the working-set budget); default {_D.chunk_frames}")
    p.add_argument("--path-cost", choices=PATH_COSTS, default=_D.path_cost,
                   help="'robust': the paper's Eq. 1 plus each candidate's truncated least-squares score over every "
                        "camera, residuals in multiples of the trial's own robust detector noise, a camera left out "
                        "only as an outlier; 'distance': Eq. 1 (3D movement between frames, mm) alone; "
                        "'distance+reprojection': Eq. 1 plus the former hand-set node cost (mm per px of reprojection "
                        f"error and mm per camera left out); default {_D.path_cost}")
    p.add_argument("--outlier-significance", type=number(lo=0, lo_open=True, hi=0.5), default=_D.outlier_significance,
                   metavar="ALPHA",
                   help="robust: probability that a right detection's residual exceeds the outlier threshold "
                        f"(0..0.5); default {_D.outlier_significance} (3.72 sigma)")
    p.add_argument("--noise-px", type=number(lo=0, lo_open=True, hi=1e4, unit="px"), default=None, metavar="PX",
                   help="robust: the detector noise, px per axis; default: estimated from each trial")
    p.add_argument("--confidence-threshold", type=number(lo=0, hi=1), default=_D.confidence_threshold, metavar="C",
                   help="detector confidence (0..1) below which a camera may be dropped before the subsets are "
                        f"formed (the paper's Fig. 2 uses 0.5); default {_D.confidence_threshold}: none dropped")
    p.add_argument("--max-dropped-cameras", type=number(lo=0, hi=1000, integer=True), default=_D.max_dropped_cameras,
                   metavar="N",
                   help=f"most cameras dropped per frame and joint (count); default {_D.max_dropped_cameras}")
    p.add_argument("--min-cameras", type=number(lo=2, hi=1000, integer=True), default=_D.min_cameras, metavar="N",
                   help=f"fewest cameras in a subset (count); default {_D.min_cameras}")
    p.add_argument("--cutoff-hz", type=number(lo=0, lo_open=True, unit="Hz"), default=_D.cutoff_hz, metavar="HZ",
                   help=f"Butterworth low-pass cutoff in Hz; default {_D.cutoff_hz}")
    p.add_argument("--filter-order", type=number(lo=2, hi=20, integer=True), default=_D.filter_order, metavar="N",
                   help=f"overall order of the zero-lag (forward-backward) filter, even; default {_D.filter_order}")
    p.add_argument("--no-smooth", action="store_true", help="skip the Butterworth filter")
    p.add_argument("--no-refine", action="store_true", help="skip the non-linear refinement of the chosen points")
    p.add_argument("--max-gap-frames", type=number(lo=0, hi=10**7, integer=True), default=_D.max_gap_frames, metavar="N",
                   help="interior gaps of at most N frames are interpolated and smoothed over; longer gaps "
                        f"stay NaN (frames); default {_D.max_gap_frames}")
    p.add_argument("--reprojection-weight", type=number(lo=0, hi=1e6), default=_D.reprojection_weight, metavar="MM_PER_PX",
                   help=f"path cost in mm per px of reprojection error (distance+reprojection); default {_D.reprojection_weight}")
    p.add_argument("--missing-view-cost", type=number(lo=0, hi=1e9, unit="mm"), default=_D.missing_view_cost, metavar="MM",
                   help=f"path cost in mm per kept camera a subset leaves out (distance+reprojection); default {_D.missing_view_cost}")
    p.add_argument("--export", action="append", choices=sorted(EXPORTERS), default=[],
                   help="also write DIR/<trial>/poses3d.<fmt> (C3D and CSV in the world frame, mm; TRC for "
                        "OpenSim, mm, axes as --trc-axes); repeatable")
    p.add_argument("--trc-axes", choices=TRC_AXES, default="pose2sim",
                   help="TRC axes: 'pose2sim' TRC (X, Y, Z) = world (y, z, x), Y up, as Pose2Sim writes; "
                        "'rotate-x' (x, z, -y), Y up; 'world' (x, y, z), Z up; default pose2sim")
    p.add_argument("--sync", choices=SYNC_MODES, default="session",
                   help="cameras out of time: 'session' applies each trial's camera_frame_offsets (session.toml), "
                        "else the calibration's [metadata] frame_offsets; 'auto' starts from those and estimates "
                        "each camera's offset in every trial from its 2D (each camera held out against the others, "
                        "sub-frame), applying those significant and at least half a frame; 'off' applies none. "
                        "Sub-frame offsets interpolate the 2D tracks in time; the offsets applied are written "
                        "into poses3d.npz (frame_offsets, params); default session")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def params_from_args(args: argparse.Namespace) -> ReconstructionParams:
    """ReconstructionParams from parsed options (InputError on bad values)."""
    known = {f.name for f in fields(ReconstructionParams)}
    values = {k: v for k, v in vars(args).items() if k in known}
    values["smooth"] = not args.no_smooth
    values["refine"] = not args.no_refine
    return ReconstructionParams(**values)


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
