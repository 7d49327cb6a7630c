"""The numbers the QA judges by: the report's pass/fail thresholds and the rig check's detection cut.

A module light enough for the command line to build its options from (the
report's tables and plots load only when a report is written). Each field's
range, unit and help are its :class:`~sportspose.protocols.settings.Setting`.
"""
from dataclasses import dataclass

from sportspose.protocols.settings import check_settings, setting


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits for a new rig install (all on the ``Total`` row, mm).

    The defaults leave headroom above the paper's Table 2 (34.5 / 38.9 / 29.1 mm).
    """

    max_mean_error_mm: float = setting(
        50.0, lo=0, unit="mm", metavar="MM", help="pass/fail: largest Total mean error",
        doc="The verdict fails when the Total row's mean joint error exceeds this (the paper's Table 2: 34.5 mm).")
    max_mpjpe_mm: float = setting(
        55.0, lo=0, unit="mm", metavar="MM", help="pass/fail: largest Total MPJPE",
        doc="The verdict fails when the Total row's hip-aligned MPJPE exceeds this (the paper: 38.9 mm).")
    max_pa_mpjpe_mm: float = setting(
        40.0, lo=0, unit="mm", metavar="MM", help="pass/fail: largest Total PA-MPJPE",
        doc="The verdict fails when the Total row's Procrustes-aligned MPJPE exceeds this (the paper: 29.1 mm).")
    max_fit_rms_mm: float = setting(
        30.0, lo=0, unit="mm", metavar="MM", help="pass/fail: largest joint-protocol fit RMS",
        doc="The verdict fails when the RMS residual of the joint-protocol fit (markers to joints, over the "
            "calibration trials) exceeds this for a joint.")
    max_sync_lag_frames: int = setting(
        1, integer=True, lo=0, hi=100_000, unit="frames", flag="--max-sync-lag", metavar="FRAMES",
        help="pass/fail and warning: largest sync-check lag",
        doc="The sync check cross-correlates markers and markerless joints; a lag beyond this many frames "
            "(either way) is a warning and fails the verdict.")

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class RigCheckSettings:
    """The numbers of the rig check without markers (``check-cameras``, and ``qa``'s own)."""

    min_confidence: float = setting(
        0.5, lo=0, hi=1, metavar="C", help="least confidence of a held-out detection to be scored",
        doc="Detections of the held-out camera with a confidence of at least C are compared with the "
            "projection of the other cameras' reconstruction; less confident ones are not scored.")

    def __post_init__(self) -> None:
        check_settings(self)


#: The rig check's default detection cut.
MIN_CONFIDENCE: float = RigCheckSettings().min_confidence
