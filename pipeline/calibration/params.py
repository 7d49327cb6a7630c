"""Every setting of the rig calibration (:class:`CalibrationParams`) and the choices each takes.

Kept apart from the calibration code (numpy and the error type only) so that
the ``calibrate`` command builds its options from here without importing
OpenCV and scipy.
"""
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from sportspose.protocols.errors import InputError, check_choice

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

    Attributes
    ----------
    world : {"camera", "floor"}
        "camera": world = ``reference_camera``'s frame (default the first).
        "floor": the board lies on the floor in ``floor_frame``; world Z up.
    reference_camera : str or None
        Camera fixed in the bundle adjustment and world for ``world="camera"``.
    floor_frame : int or None
        Row of the observations (after ``every``, not the source frame number)
        where the board lies on the floor; required for ``world="floor"``.
    intrinsics : {"refine", "fixed"}
        Refine the intrinsics in the bundle adjustment or keep Zhang's
        (intrinsics taken from a file are always kept).
    distortion_model : {"k1k2p1p2k3", "k1k2p1p2", "rational", "fisheye"}
        Lens model of the intrinsics estimated from the views.
    loss : {"huber", "soft_l1", "cauchy", "arctan", "linear"}
        Robust loss of the bundle adjustment.
    loss_scale_px : float
        Residual (px) at which the robust loss turns from quadratic.
    solver : {"schur", "scipy"}
        See :func:`~sportspose.pipeline.calibration.bundle_adjust.bundle_adjust`.
    max_iterations : int
        Levenberg-Marquardt iterations per bundle adjustment.
    min_views : int or None
        Usable views a camera needs for its intrinsics; None (default): as
        many as the lens model and the corners per view need
        (:func:`~sportspose.pipeline.calibration.intrinsics.minimum_views`:
        3 for a 4 x 7 chessboard), k3 left out below what it needs.
    min_corners : int or None
        Corners a view needs to count (default the board's: 2 markers of an
        ArUco board, 6 ChArUco corners, every chessboard corner).
    views : {"cover", "all"}
        "cover": the frames that cover each camera's image and board poses, up
        to ``max_views``; "all": every frame with a usable view.
    max_views : int
        Most frames kept by ``views="cover"``.
    reject_view_factor : float or None
        After the first adjustment, drop a camera's view whose RMS
        reprojection error exceeds this many times the median view's (and
        ``1 px``); None keeps every view.
    outlier_px : float or None
        After the adjustments, drop corners with residuals above this and
        adjust again; None keeps them all (the robust loss down-weights them).
    sync : {"auto", "check", "none"}
        Frame offsets between cameras
        (:func:`~sportspose.pipeline.calibration.sync.estimate_frame_offsets`):
        "auto" shifts a camera whose corners fit the others' board poses
        clearly better a few frames on (and says so), "check" only warns,
        "none" takes frames as simultaneous by index without a look.
    max_frame_offset : int
        Offsets up to this many frames either way are tried.
    every : int
        Detect the board in every k-th frame of the inputs.
    corner_refinement : {"edges", "subpix", "contour", "apriltag", "none"}
        ArUco boards only: how marker corners are refined (ChArUco and
        chessboard corners are refined by OpenCV).
    """

    world: WorldFrame = "camera"
    reference_camera: str | None = None
    floor_frame: int | None = None
    intrinsics: IntrinsicsMode = "refine"
    distortion_model: DistortionModel = "k1k2p1p2k3"
    loss: Loss = "huber"
    loss_scale_px: float = 1.0
    solver: Solver = "schur"
    max_iterations: int = 100
    min_views: int | None = None
    min_corners: int | None = None
    views: ViewMethod = "cover"
    max_views: int = 200
    reject_view_factor: float | None = 3.0
    outlier_px: float | None = None
    sync: SyncMode = "auto"
    max_frame_offset: int = 2
    every: int = 1
    corner_refinement: CornerRefinement = DEFAULT_REFINE

    def __post_init__(self) -> None:
        check_choice("world", self.world, WORLD_FRAMES)
        check_choice("intrinsics", self.intrinsics, INTRINSICS)
        check_choice("distortion_model", self.distortion_model, DISTORTION_MODELS)
        check_choice("loss", self.loss, LOSSES)
        check_choice("solver", self.solver, SOLVERS)
        check_choice("views", self.views, VIEW_METHODS)
        check_choice("sync", self.sync, SYNC_MODES)
        check_choice("corner_refinement", self.corner_refinement, REFINEMENTS)
        for name, least in (("max_iterations", 1), ("min_views", 3), ("max_views", 2), ("every", 1),
                            ("max_frame_offset", 1)):
            value = getattr(self, name)
            if value is None and name == "min_views":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise InputError(f"{name} is {value!r} but must be an integer >= {least}")
        for name in ("min_corners", "floor_frame"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer))
                                      or value < (4 if name == "min_corners" else 0)):
                raise InputError(f"{name} is {value!r} but must be an integer >= {4 if name == 'min_corners' else 0}")
        if not (np.isfinite(self.loss_scale_px) and self.loss_scale_px > 0):
            raise InputError(f"loss_scale_px is {self.loss_scale_px} but must be a positive number of px")
        if self.loss_scale_px < MIN_LOSS_SCALE_PX:
            raise InputError(f"loss_scale_px is {self.loss_scale_px:g} px but must be at least {MIN_LOSS_SCALE_PX:g} px: "
                             "corners are found to about 0.03 px, so a smaller scale makes every residual an outlier "
                             "whose weight underflows and leaves the normal equations singular")
        for name in ("reject_view_factor", "outlier_px"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > (1.0 if name == "reject_view_factor" else 0)):
                raise InputError(f"{name} is {value} but must be a number > {1 if name == 'reject_view_factor' else 0}")
        if self.outlier_px is not None and self.outlier_px < MIN_OUTLIER_PX:
            raise InputError(f"outlier_px is {self.outlier_px:g} px but must be at least {MIN_OUTLIER_PX:g} px: the "
                             "corner detector's own noise (0.03-0.3 px) exceeds a smaller threshold, which would drop "
                             "nearly every corner and leave the cameras without data")
        if self.world == "floor" and self.floor_frame is None:
            raise InputError("world='floor' needs floor_frame: the frame in which the board lies on the floor")
