"""Every setting of the rig calibration (:class:`CalibrationParams`) and the choices each takes.

Kept apart from the calibration code (numpy and the error type only) so that
the ``calibrate`` command builds its options from here without importing
OpenCV and scipy.
"""
from dataclasses import dataclass
from typing import Literal, get_args

from sportspose.protocols.errors import InputError
from sportspose.protocols.settings import check_settings, setting

# Each setting's choices: a Literal type for the annotations, its tuple (or dict) for the checks.
WorldFrame = Literal["camera", "floor"]
ViewMethod = Literal["cover", "all"]
Solver = Literal["schur", "scipy"]
SyncMode = Literal["auto", "check", "none"]
IntrinsicsMode = Literal["refine", "fixed"]
Loss = Literal["huber", "soft_l1", "cauchy", "arctan", "linear"]
DistortionModel = Literal["k1k2p1p2k3", "k1k2p1p2", "rational", "fisheye"]
CornerRefinement = Literal["edges", "subpix", "contour", "apriltag", "none"]

WORLD_FRAMES: tuple[WorldFrame, ...] = get_args(WorldFrame)
VIEW_METHODS: tuple[ViewMethod, ...] = get_args(ViewMethod)
SOLVERS: tuple[Solver, ...] = get_args(Solver)
SYNC_MODES: tuple[SyncMode, ...] = get_args(SyncMode)
INTRINSICS: tuple[IntrinsicsMode, ...] = get_args(IntrinsicsMode)
LOSSES: tuple[Loss, ...] = get_args(Loss)
# Lens models of intrinsics from the views -> distortion coefficients each refines.
DISTORTION_MODELS: dict[DistortionModel, int] = {"k1k2p1p2k3": 5, "k1k2p1p2": 4, "rational": 8, "fisheye": 4}
# ArUco marker corner refinement -> OpenCV's cornerRefinementMethod ("edges": ours, after none).
REFINEMENTS: dict[CornerRefinement, str] = {
    "edges": "CORNER_REFINE_NONE", "subpix": "CORNER_REFINE_SUBPIX", "contour": "CORNER_REFINE_CONTOUR",
    "apriltag": "CORNER_REFINE_APRILTAG", "none": "CORNER_REFINE_NONE"}
DEFAULT_REFINE: CornerRefinement = "edges"



# Floors of the robust loss scale and the corner outlier threshold, px (see CalibrationParams' check).
MIN_LOSS_SCALE_PX = 0.01
MIN_OUTLIER_PX = 0.1

@dataclass(frozen=True)
class CalibrationParams:
    """Every setting of the rig calibration, with its default (the one place defaults live).

    Each field's range, unit, one-line help and full explanation are its
    :class:`~sportspose.protocols.settings.Setting` (``docs/options.md`` lists
    them); ``calibrate``'s options are built from them. ``floor_frame`` is a
    row of the observations (after ``every``), not a source frame number.
    """

    world: WorldFrame = setting(
        "camera", choices=WORLD_FRAMES, help="world frame: the reference camera's, or the floor (Z up)",
        doc="'camera': the world is --reference-camera's frame (default: the first INPUT). 'floor': the board "
            "lies on the floor in --floor-frame; world Z up, floor z = 0.")
    reference_camera: str | None = setting(
        None, optional=True, metavar="NAME", help="camera fixed as the world for --world camera (default: the first)",
        doc="The camera held fixed in the bundle adjustment, and the world frame for --world camera; default "
            "the first INPUT.")
    floor_frame: int | None = setting(
        None, optional=True, integer=True, lo=0, metavar="I",
        help="--world floor: frame (after --every) with the board on the floor",
        doc="For --world floor (required there): index of the frame in which the board lies on the floor, "
            "counted after --every (a row of the observations, not the source frame number).")
    intrinsics: IntrinsicsMode = setting(
        "refine", choices=INTRINSICS, flag="--intrinsics-mode",
        help="refine intrinsics in the adjustment, or keep Zhang's",
        doc="'refine': the intrinsics estimated from the views are refined in the bundle adjustment; "
            "'fixed': Zhang's estimate is kept. Intrinsics taken from a file (--intrinsics) are always kept.")
    distortion_model: DistortionModel = setting(
        "k1k2p1p2k3", choices=tuple(DISTORTION_MODELS), flag="--distortion",
        help="lens model of intrinsics estimated from the views",
        doc="'k1k2p1p2k3': OpenCV's 5 coefficients, with k3 held at 0 for a camera whose lens it folds back "
            "inside the image when its corners fit as well. 'k1k2p1p2': 4 (k3 = 0). 'rational': OpenCV's 8. "
            "'fisheye': OpenCV's fisheye model, 4.")
    loss: Loss = setting("huber", choices=LOSSES, help="robust loss of the bundle adjustment",
                         doc="The robust loss of the bundle adjustment (scipy's names); 'linear' is plain least "
                             "squares.")
    loss_scale_px: float = setting(
        1.0, lo=0, lo_open=True, hi=1e4, unit="px", flag="--loss-scale", metavar="PX",
        help="residual at which the robust loss turns from quadratic",
        doc="The residual, px, at which the robust loss turns from quadratic to its robust branch.")
    solver: Solver = setting(
        "schur", choices=SOLVERS, help="bundle adjustment solver: schur (sparse) or scipy",
        doc="'schur': our Levenberg-Marquardt with the Schur complement over the board poses (sparse, fast on "
            "many views). 'scipy': scipy.optimize.least_squares, the reference implementation.")
    max_iterations: int = setting(
        100, integer=True, lo=1, hi=10_000, metavar="N", help="Levenberg-Marquardt iterations per bundle adjustment",
        doc="The most Levenberg-Marquardt iterations of each bundle adjustment.")
    min_views: int | None = setting(
        None, optional=True, integer=True, lo=3, hi=100_000, metavar="N",
        help="board views needed for intrinsics (default: as the lens model needs)",
        doc="Usable board views a camera needs for its intrinsics. Default: as many as the lens model and the "
            "corners per view need (minimum_views: 3 for a 4 x 7 chessboard), k3 left out below what it needs; "
            "Zhang's method needs at least 3.")
    min_corners: int | None = setting(
        None, optional=True, integer=True, lo=4, hi=100_000, metavar="N",
        help="corners a view needs to count (default: the board's)",
        doc="Corners a view needs to count. Default: the board's: 2 markers of an ArUco board, 6 ChArUco "
            "corners, every chessboard corner.")
    views: ViewMethod = setting(
        "cover", choices=VIEW_METHODS, help="which frames are used: cover (up to --max-views) or all",
        doc="'cover': keep the frames that cover each camera's image and board poses, up to --max-views. "
            "'all': every frame with a usable view.")
    max_views: int = setting(200, integer=True, lo=2, hi=100_000, metavar="N",
                             help="most frames kept by --views cover",
                             doc="The most frames --views cover keeps.")
    reject_view_factor: float | None = setting(
        3.0, optional=True, lo=1, lo_open=True, hi=1e3, metavar="F",
        help="drop a view whose RMS error exceeds F times the median view's",
        doc="After the first adjustment, drop a camera's view whose RMS reprojection error exceeds F times "
            "the median view's (and 1 px), then adjust again. --no-view-rejection keeps every view.")
    outlier_px: float | None = setting(
        None, optional=True, lo=0, lo_open=True, hi=1e4, unit="px", metavar="PX",
        help="drop corners with a residual above PX and adjust again (default: keep all)",
        doc="After the adjustments, drop corners whose residual exceeds this and adjust again. Default: keep "
            "them all (the robust loss down-weights them).")
    sync: SyncMode = setting(
        "auto", choices=SYNC_MODES, help="frame offsets between cameras: shift, warn or ignore",
        doc="'auto': a camera whose corners fit the others' board poses clearly better a frame or two on is "
            "shifted (and the shift is reported). 'check': only warns. 'none': frames are simultaneous by "
            "index, unchecked.")
    max_frame_offset: int = setting(
        2, integer=True, lo=1, hi=100, unit="frames", metavar="N", help="largest frame offset --sync tries",
        doc="Offsets up to this many frames either way are tried by --sync auto and check.")
    every: int = setting(1, integer=True, lo=1, hi=100_000, metavar="K", help="detect the board in every K-th frame",
                         doc="Detect the board in every K-th frame of each input.")
    corner_refinement: CornerRefinement = setting(
        DEFAULT_REFINE, choices=tuple(REFINEMENTS), help="ArUco boards: how marker corners are refined",
        doc="ArUco boards only: 'edges' fits lines to the marker sides (ours); 'subpix', 'contour' and "
            "'apriltag' are OpenCV's refinements; 'none' keeps the detected corners. ChArUco and chessboard "
            "corners are refined by OpenCV.")

    def __post_init__(self) -> None:
        check_settings(self)
        if self.loss_scale_px < MIN_LOSS_SCALE_PX:
            raise InputError(f"loss_scale_px is {self.loss_scale_px:g} px but must be at least {MIN_LOSS_SCALE_PX:g} px: "
                             "corners are found to about 0.03 px, so a smaller scale makes every residual an outlier "
                             "whose weight underflows and leaves the normal equations singular")
        if self.outlier_px is not None and self.outlier_px < MIN_OUTLIER_PX:
            raise InputError(f"outlier_px is {self.outlier_px:g} px but must be at least {MIN_OUTLIER_PX:g} px: the "
                             "corner detector's own noise (0.03-0.3 px) exceeds a smaller threshold, which would drop "
                             "nearly every corner and leave the cameras without data")
        if self.world == "floor" and self.floor_frame is None:
            raise InputError("world='floor' needs floor_frame: the frame in which the board lies on the floor")
