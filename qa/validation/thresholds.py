"""The pass/fail thresholds of the QA report, in a module light enough for the command line to build its
options from (the report's tables and plots load only when a report is written)."""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits for a new rig install (all on the ``Total`` row, mm).

    The defaults leave headroom above the paper's Table 2 (34.5 / 38.9 / 29.1 mm).
    """

    max_mean_error_mm: float = 50.0
    max_mpjpe_mm: float = 55.0
    max_pa_mpjpe_mm: float = 40.0
    max_fit_rms_mm: float = 30.0
    max_sync_lag_frames: int = 1

    def __post_init__(self) -> None:
        for name in ("max_mean_error_mm", "max_mpjpe_mm", "max_pa_mpjpe_mm", "max_fit_rms_mm",
                     "max_sync_lag_frames"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"threshold {name} is {value!r}; expected a non-negative number")
