"""The settings of the reconstruction (:mod:`.reconstruct`): one frozen dataclass, the one place defaults live.

Importing this module is light (numpy and the protocols only), so that the
command line builds its options from these defaults without loading the
pipeline.
"""
import json
from dataclasses import asdict, dataclass, fields

from sportspose.pipeline.reconstruction.triangulation import (
    DEFAULT_MAX_CANDIDATES,
    EXHAUSTIVE_MAX_CAMERAS,
    GENERATORS,
)
from sportspose.protocols.errors import InputError
from sportspose.protocols.settings import check_settings, setting

__all__ = ["EXHAUSTIVE_MAX_CAMERAS", "METHODS", "PATH_COSTS", "ReconstructionParams"]

METHODS = ("subsets", "all", "best-subset")
PATH_COSTS = ("robust", "distance", "distance+reprojection")



# Floors of the detector noise a user may state and of the outlier test's significance (see the checks).
MIN_NOISE_PX = 0.05
MIN_SIGNIFICANCE = 1e-12

@dataclass(frozen=True)
class ReconstructionParams:
    """Every setting of the reconstruction, with its default (the one place defaults live).

    Each field's range, unit, one-line help and full explanation are its
    :class:`~sportspose.protocols.settings.Setting` (``docs/options.md`` lists
    them); ``reconstruct``'s and ``batch``'s options are built from them.
    Defaults: the paper's method with the robust node cost, refined and
    filtered at 6 Hz.
    """

    method: str = setting(
        "subsets", choices=METHODS, help="how each joint is triangulated (subsets: the paper's)",
        doc="'subsets': the paper's method, every camera subset triangulated and one chosen per frame by a "
            "temporal shortest path. 'all': weighted DLT of every camera that saw the joint. 'best-subset': "
            "per point the subset of least reprojection error, no temporal path.")
    candidates: str = setting(
        "auto", choices=GENERATORS, help="how the candidate points are formed",
        doc="'exhaustive': every camera subset of at least --min-cameras (120 for 7 cameras, about 2^N for N). "
            "'consensus': every camera pair and its RANSAC consensus set, N (N - 1) candidates (240 for 16 "
            f"cameras). 'auto': exhaustive up to {EXHAUSTIVE_MAX_CAMERAS} cameras (247 subsets), consensus "
            "beyond.")
    max_candidates: int = setting(
        DEFAULT_MAX_CANDIDATES, integer=True, lo=1, hi=10**6, metavar="N",
        help="most candidates per joint and frame; more is refused",
        doc="The path's work and memory grow with the candidates per joint and frame; a rig whose candidates "
            "would exceed this is refused before any work, with a message naming the count. The default, 256, "
            "holds every subset of 8 cameras (247) or the consensus sets of 16 (240).")
    path_cost: str = setting(
        "robust", choices=PATH_COSTS, help="node cost of the temporal path",
        doc="'robust': the paper's path cost (3D movement between frames, mm) plus a node cost in the units of "
            "the data: each camera costs its squared residual at the candidate point in units of the trial's "
            "detector noise sigma (estimated robustly), capped at tau^2 (tau: the outlier threshold at "
            "--outlier-significance), scaled to mm by the trial's mm per px; the chosen point is then re-solved "
            "over the cameras within tau sigma of it, so a camera is left out only when its residual is an "
            "outlier. 'distance': the paper's movement cost alone (a path that only minimises movement lags "
            "fast joints). 'distance+reprojection': the former hand-set constants, each candidate costing "
            "--reprojection-weight mm per px of its mean reprojection error and --missing-view-cost mm per "
            "kept camera it leaves out.")
    path_beam: int = setting(
        32, integer=True, lo=0, hi=10**6, metavar="K",
        help="candidates the path keeps per frame and joint; 0: all",
        doc="A beam search: the temporal path keeps, per frame and joint, only the K candidates of least node "
            "cost, so its work falls from S^2 to K^2 per frame (for the 120 subsets of 7 cameras, about 14x). "
            "On ten synthetic trials the mean 3D error moves by +0.003 mm on average and +0.028 mm at most "
            "(benchmarks/bench_reconstruct.py --beams). 0: every candidate, the exact shortest path. With no "
            "node cost (--path-cost distance) there is nothing to rank by, and every candidate is kept.")
    confidence_threshold: float = setting(
        0.0, lo=0, hi=1, metavar="C", help="confidence below which a camera may be dropped; 0: none",
        doc="Detector confidence below which a camera may be dropped before the subsets are formed (the "
            "paper's rule uses 0.5, dropping up to --max-dropped-cameras of the least confident). Default 0: "
            "no camera is dropped for its confidence; the robust path cost leaves out the ones whose residual "
            "is an outlier.")
    max_dropped_cameras: int = setting(
        2, integer=True, lo=0, hi=1000, metavar="N", help="most cameras dropped per frame and joint",
        doc="At most this many cameras are dropped per frame and joint for a confidence below "
            "--confidence-threshold (the paper: 2).")
    min_cameras: int = setting(
        2, integer=True, lo=2, hi=1000, metavar="N", help="fewest cameras in a subset",
        doc="Fewest cameras in a triangulated subset, and fewest kept after dropping; triangulation needs 2.")
    cutoff_hz: float = setting(
        6.0, lo=0, lo_open=True, unit="Hz", metavar="HZ", help="Butterworth low-pass cutoff",
        doc="Cutoff of the zero-lag Butterworth low-pass filter (the paper: 6 Hz at 90 Hz). It must lie below "
            "the trial's Nyquist frequency (half its fps); a trial where it does not is refused.")
    filter_order: int = setting(
        4, integer=True, even=True, lo=2, hi=20, metavar="N", help="overall order of the zero-lag filter (even)",
        doc="Overall order of the zero-lag filter: a design of half this order run forward and backward, so 4 "
            "(the biomechanics convention) is a 2nd-order design run twice.")
    smooth: bool = setting(True, negate="--no-smooth", help="skip the Butterworth filter",
                           doc="Leave the chosen (and refined) points unfiltered.")
    refine: bool = setting(True, negate="--no-refine", help="skip the non-linear refinement of the chosen points",
                           doc="Keep each chosen point as triangulated, without the Levenberg-Marquardt "
                               "refinement over its subset's cameras.")
    refine_iterations: int = setting(
        3, integer=True, lo=0, hi=1000, metavar="N", help="Levenberg-Marquardt iterations of the refinement",
        doc="Iterations of the non-linear refinement of each chosen point over its subset's cameras.")
    max_gap_frames: int = setting(
        10, integer=True, lo=0, hi=10**7, unit="frames", metavar="N",
        help="longest gap interpolated; longer ones stay NaN",
        doc="Interior gaps (frames without a point) of at most this many frames are interpolated and smoothed "
            "over; longer gaps, and the frames before the first and after the last point, stay NaN.")
    outlier_significance: float = setting(
        0.001, lo=0, lo_open=True, hi=0.5, metavar="ALPHA",
        help="robust: chance that a right detection counts as an outlier",
        doc="Robust path cost: the probability, under 2D Gaussian detector noise, that a right detection's "
            "residual exceeds the outlier threshold tau = sqrt(-2 ln ALPHA) sigma beyond which leaving its "
            "camera out pays. Default 0.001: 3.72 sigma. At most 0.5 (tau = 1.18 sigma, the median residual "
            "of a right detection): beyond that most right detections would count as outliers.")
    noise_px: float | None = setting(
        None, optional=True, lo=0, lo_open=True, hi=1e4, unit="px", metavar="PX",
        help="robust: detector noise per axis; default: estimated per trial",
        doc="Robust path cost: the detector noise, px per axis. Default: estimated from each trial (the median "
            "absolute residual of its all-camera DLT).")
    reprojection_weight: float = setting(
        2.0, lo=0, hi=1e6, unit="mm/px", metavar="MM_PER_PX",
        help="cost per px of reprojection (distance+reprojection)",
        doc="Path cost --path-cost distance+reprojection only: mm of cost per px of a candidate's mean "
            "reprojection error.")
    missing_view_cost: float = setting(
        5.0, lo=0, hi=1e9, unit="mm", metavar="MM",
        help="cost per camera left out (distance+reprojection)",
        doc="Path cost --path-cost distance+reprojection only: mm of cost per kept camera a candidate's subset "
            "leaves out.")
    chunk_frames: int = setting(
        256, integer=True, lo=1, hi=10**6, unit="frames", metavar="N",
        help="frames held at once (memory, not results)",
        doc="A memory bound, not a result setting: the trial streams through the candidates and the path in "
            "blocks of this many frames, fewer where a block would exceed the working-set budget.")

    person: str = setting(
        "auto", metavar="auto|all|K", help="several people per view: which one to reconstruct",
        doc="Used where keypoints2d.npz holds 'people' (every person of each view: `keypoints import --people "
            "all`); without it the file's 'keypoints' are reconstructed as always. The people of the views "
            "are matched in each frame by triangulation consistency and tracked over time (docs/people.md). "
            "'auto': the person seen longest inside the capture volume (where two thirds of the views "
            "overlap) is DIR/<trial>/poses3d.npz. 'all': that one too, and every person tracked for at "
            "least --min-track frames as DIR/<trial>/people/<k>/poses3d.npz. K: the K-th person tracked "
            "(0-based, in the order they first appear).")
    min_track: int = setting(
        10, integer=True, lo=1, hi=10**7, unit="frames", metavar="N",
        help="--person: fewest frames tracked for a person to count",
        doc="With --person: a track (a person matched in at least two views) shorter than this many frames "
            "is taken for a false detection and is neither written nor counted for K.")
    association_px: float = setting(
        30.0, lo=0, lo_open=True, hi=1e4, unit="px", metavar="PX",
        help="--person: most px from a person's reprojection",
        doc="With --person: a candidate of a view belongs to a person where the median distance of its "
            "joints to the person's reprojection (from a two-view triangulation) is below this, px.")

    def __post_init__(self) -> None:
        check_settings(self)
        if self.person not in ("auto", "all") and not (self.person.isascii() and self.person.isdigit()):
            raise InputError(f"person is {self.person!r} but expected auto, all or a person index K >= 0")
        if self.noise_px is not None and self.noise_px < MIN_NOISE_PX:
            raise InputError(f"noise_px is {self.noise_px:g} px but must be at least {MIN_NOISE_PX:g} px: no 2D "
                             "detector is that exact (2-5 px on sharp views), and a smaller sigma makes every camera "
                             "an outlier, so the subsets drop cameras at random")
        if self.outlier_significance < MIN_SIGNIFICANCE:
            raise InputError(f"outlier_significance is {self.outlier_significance:g} but must be at least "
                             f"{MIN_SIGNIFICANCE:g}: below it the threshold exceeds 7.4 sigma (chi-square, 2 degrees "
                             "of freedom) and the test drops no outlier a detector makes")

    def to_json(self) -> str:
        """The parameters as a JSON object string (stored in poses3d.npz as ``params``)."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ReconstructionParams":
        data = json.loads(text)
        data.setdefault("path_beam", 0)       # written before the beam existed: every candidate was kept
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})
