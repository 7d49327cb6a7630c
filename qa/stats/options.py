"""The settings of ``sportspose stats`` and their defaults, in a module light enough for the command line
to build its options from (numpy, pandas and the plots load only when the statistics run).

Each field's range, unit and help are its :class:`~sportspose.protocols.settings.Setting`.
"""
from dataclasses import dataclass

from sportspose.protocols.settings import check_settings, setting

DEFAULT_MAX_SIZE_RATIO = 2.0      # --no-subsample refused when datasets differ in size by more
LAYOUTS = ("auto", "coco17", "h36m17", "h36m32")
UNITS = {"mm": 1.0, "m": 1000.0}


@dataclass(frozen=True)
class StatsParams:
    """The tunable values of the dataset statistics (paper Section 4.2)."""

    n_poses: int = setting(
        50_000, integer=True, lo=1, hi=10**8, metavar="N", help="poses per dataset drawn for local movement",
        doc="Poses drawn at random from each dataset for the local movement, so that datasets of different "
            "size are compared on as many poses (the paper: 50,000).")
    seed: int = setting(0, integer=True, lo=0, hi=2**63 - 1, metavar="N", help="seed of the pose draw",
                        doc="Seed of the random pose draw; the same seed draws the same poses.")
    subsample: bool = setting(
        True, negate="--no-subsample", help="use every pose for local movement",
        doc=f"Use every valid pose for the local movement instead of --n-poses of each dataset; refused when "
            f"the datasets differ in size by more than {DEFAULT_MAX_SIZE_RATIO:g}x.")
    n_sides: int = setting(
        50, integer=True, lo=2, hi=10_000, metavar="N", help="number of voxel sides for local movement",
        doc="Number of voxel sides of the local movement, log-spaced from 1 to 1/1000 of the limb length.")
    cutoff_hz: float = setting(
        6.0, lo=0, unit="Hz", flag="--cutoff", metavar="HZ", help="Butterworth cutoff before differentiation; 0: none",
        doc="Cutoff of the zero-lag 4th-order Butterworth filter applied before speeds and accelerations are "
            "differentiated (the pipeline's 6 Hz); 0 disables the smoothing.")

    def __post_init__(self) -> None:
        check_settings(self)


_D = StatsParams()
DEFAULT_N_POSES = _D.n_poses          # poses per dataset drawn for local movement
DEFAULT_N_SIDES = _D.n_sides          # voxel sides, log-spaced from 1 to 1/1000 of the limb length
DEFAULT_CUTOFF_HZ = _D.cutoff_hz      # Butterworth cutoff before differentiation, as the pipeline
