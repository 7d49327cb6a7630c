"""The settings of the reconstruction (:mod:`.reconstruct`): one frozen dataclass, the one place defaults live.

Importing this module is light (numpy and the protocols only), so that the
command line builds its options from these defaults without loading the
pipeline.
"""
import json
from dataclasses import asdict, dataclass, fields

import numpy as np

from sportspose.pipeline.reconstruction.triangulation import (
    DEFAULT_MAX_CANDIDATES,
    EXHAUSTIVE_MAX_CAMERAS,
    GENERATORS,
)
from sportspose.protocols.errors import InputError

__all__ = ["EXHAUSTIVE_MAX_CAMERAS", "METHODS", "PATH_COSTS", "ReconstructionParams"]

METHODS = ("subsets", "all", "best-subset")
PATH_COSTS = ("robust", "distance", "distance+reprojection")



# Floors of the detector noise a user may state and of the outlier test's significance (see the checks).
MIN_NOISE_PX = 0.05
MIN_SIGNIFICANCE = 1e-12

@dataclass(frozen=True)
class ReconstructionParams:
    """Every setting of the reconstruction, with its default (the one place defaults live).

    Attributes
    ----------
    method : {"subsets", "all", "best-subset"}
        "subsets": the paper's method (all camera subsets + temporal path).
        "all": weighted DLT on every camera that saw the joint. "best-subset":
        per point the subset with the lowest reprojection error.
    candidates : {"auto", "exhaustive", "consensus"}
        How the candidate points are formed (:mod:`.triangulation`): every
        camera subset ("exhaustive"), or every camera pair and its RANSAC
        consensus set ("consensus", N (N - 1) candidates for N cameras).
        "auto" (default): exhaustive up to 8 cameras (247 subsets), consensus beyond.
    max_candidates : int
        The most candidates per joint and frame; a rig whose candidates would
        exceed it is refused up front (InputError naming the count). Default
        256: every subset of 8 cameras, or the consensus sets of 16.
    path_cost : {"robust", "distance", "distance+reprojection"}
        "robust" (default): Eq. 1 plus a node cost in the units of the data
        (:mod:`.path_cost`): each active camera costs its squared residual at
        the candidate point in units of sigma (the trial's detector noise,
        estimated robustly), capped at tau^2 (tau: the outlier threshold at
        ``outlier_significance``), scaled to mm by the trial's mm per px; the
        chosen point is then re-solved over the cameras within tau sigma of
        it, so a camera is left out only when its residual is an outlier.
        "distance": the paper's Eq. 1 alone (minimise 3D movement between
        frames; a path that only minimises movement lags fast joints).
        "distance+reprojection": the former hand-set constants, each candidate
        costing ``reprojection_weight`` mm per px of its mean reprojection
        error and ``missing_view_cost`` mm per kept camera it leaves out.
    path_beam : int
        The temporal path keeps, per frame and joint, only this many candidates
        of least node cost (a beam search, :mod:`.temporal_path`); 0: every
        candidate (the exact shortest path). Default 32: of the 120 subsets of
        7 cameras, the path's work per frame falls ~14x; on ten synthetic
        trials the mean 3D error moves by +0.003 mm on average and +0.028 mm
        at most (``benchmarks/bench_reconstruct.py --beams``). With no node
        cost (``path_cost="distance"``) there is nothing to rank by, and every
        candidate is kept.
    confidence_threshold : float
        Detector confidence below which a camera may be dropped before the
        subsets are formed (the paper's Fig. 2 rule uses 0.5), in [0, 1].
        Default 0: no camera is dropped for its confidence, the ``robust``
        path cost leaves out the ones whose residual is an outlier.
    max_dropped_cameras : int
        At most this many cameras dropped per frame and joint (paper: 2).
    min_cameras : int
        Fewest cameras in a subset (and fewest kept after dropping).
    cutoff_hz : float
        Butterworth cutoff, Hz (paper: 6 Hz at 90 Hz).
    filter_order : int
        Overall order of the zero-lag filter (a 2nd-order design run forward and backward = 4).
    smooth : bool
        Apply the Butterworth filter.
    refine : bool
        Refine each chosen point non-linearly over its subset's cameras.
    refine_iterations : int
        Levenberg-Marquardt iterations of the refinement.
    max_gap_frames : int
        Interior gaps (frames without a point) of at most this many frames are
        interpolated and smoothed over; longer gaps stay NaN.
    outlier_significance : float
        ``robust``: the probability, under 2D Gaussian detector noise, that an
        inlier's residual exceeds the threshold beyond which leaving its
        camera out pays (0.001: 3.72 sigma).
    noise_px : float or None
        ``robust``: the detector noise, px per axis; None estimates it from
        the trial (the median absolute residual of its all-camera DLT).
    reprojection_weight : float
        mm of path cost per px of mean reprojection error (``distance+reprojection`` only).
    missing_view_cost : float
        mm of path cost per kept camera left out of a subset (``distance+reprojection`` only).
    chunk_frames : int
        Frames whose candidates are held at once (a memory bound, not a result
        setting): the trial streams through the candidates and the path in
        blocks of this many frames, fewer where a block of them would not fit
        the working-set budget of :mod:`.reconstruct`.
    """

    method: str = "subsets"
    candidates: str = "auto"
    max_candidates: int = DEFAULT_MAX_CANDIDATES
    path_cost: str = "robust"
    path_beam: int = 32
    confidence_threshold: float = 0.0
    max_dropped_cameras: int = 2
    min_cameras: int = 2
    cutoff_hz: float = 6.0
    filter_order: int = 4
    smooth: bool = True
    refine: bool = True
    refine_iterations: int = 3
    max_gap_frames: int = 10
    outlier_significance: float = 0.001
    noise_px: float | None = None
    reprojection_weight: float = 2.0
    missing_view_cost: float = 5.0
    chunk_frames: int = 256

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"method is {self.method!r} but expected one of {', '.join(METHODS)}")
        if self.candidates not in GENERATORS:
            raise InputError(f"candidates is {self.candidates!r} but expected one of {', '.join(GENERATORS)}")
        if isinstance(self.max_candidates, bool) or not isinstance(self.max_candidates, (int, np.integer)) \
                or self.max_candidates < 1:
            raise InputError(f"max_candidates is {self.max_candidates} but must be a whole number >= 1 "
                             "(candidates per joint and frame)")
        if self.path_cost not in PATH_COSTS:
            raise InputError(f"path_cost is {self.path_cost!r} but expected one of {', '.join(PATH_COSTS)}")
        if isinstance(self.path_beam, bool) or not isinstance(self.path_beam, (int, np.integer)) \
                or self.path_beam < 0:
            raise InputError(f"path_beam is {self.path_beam} but must be a whole number >= 0 "
                             "(candidates kept per joint and frame; 0: all)")
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise InputError(f"confidence_threshold is {self.confidence_threshold} but must lie in [0, 1]")
        for name in ("max_dropped_cameras", "max_gap_frames", "refine_iterations"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"{name} is {getattr(self, name)} but must be >= 0")
        if self.min_cameras < 2:
            raise InputError(f"min_cameras is {self.min_cameras} but triangulation needs at least 2")
        if not 0 < self.cutoff_hz < float("inf"):
            raise InputError(f"cutoff_hz is {self.cutoff_hz} but must be a positive number of Hz")
        if self.filter_order < 2 or self.filter_order % 2:
            raise InputError(f"filter_order is {self.filter_order} but must be even and >= 2 "
                             "(the overall order of the forward-backward filter)")
        if not 0.0 < self.outlier_significance < 1.0:
            raise InputError(f"outlier_significance is {self.outlier_significance} but must lie in (0, 1)")
        if self.noise_px is not None and not (np.isfinite(self.noise_px) and self.noise_px > 0):
            raise InputError(f"noise_px is {self.noise_px} but must be a positive number of px (or None: estimated)")
        if self.noise_px is not None and self.noise_px < MIN_NOISE_PX:
            raise InputError(f"noise_px is {self.noise_px:g} px but must be at least {MIN_NOISE_PX:g} px: no 2D "
                             "detector is that exact (2-5 px on sharp views), and a smaller sigma makes every camera "
                             "an outlier, so the subsets drop cameras at random")
        if self.outlier_significance < MIN_SIGNIFICANCE:
            raise InputError(f"outlier_significance is {self.outlier_significance:g} but must be at least "
                             f"{MIN_SIGNIFICANCE:g}: below it the threshold exceeds 7.4 sigma (chi-square, 2 degrees "
                             "of freedom) and the test drops no outlier a detector makes")
        if not (0 <= self.reprojection_weight < float("inf") and 0 <= self.missing_view_cost < float("inf")):
            raise InputError("reprojection_weight and missing_view_cost must be finite and >= 0")
        if self.chunk_frames < 1:
            raise InputError(f"chunk_frames is {self.chunk_frames} but must be >= 1")

    def to_json(self) -> str:
        """The parameters as a JSON object string (stored in poses3d.npz as ``params``)."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ReconstructionParams":
        data = json.loads(text)
        data.setdefault("path_beam", 0)       # written before the beam existed: every candidate was kept
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})
