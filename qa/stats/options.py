"""The settings of ``sportspose stats`` and their defaults, in a module light enough for the command line
to build its options from (numpy, pandas and the plots load only when the statistics run)."""

DEFAULT_N_POSES = 50_000          # poses per dataset drawn for local movement
DEFAULT_MAX_SIZE_RATIO = 2.0      # --no-subsample refused when datasets differ in size by more
DEFAULT_N_SIDES = 50              # voxel sides, log-spaced from 1 to 1/1000 of the limb length
DEFAULT_CUTOFF_HZ = 6.0           # Butterworth cutoff before differentiation, as the pipeline
LAYOUTS = ("auto", "coco17", "h36m17", "h36m32")
UNITS = {"mm": 1.0, "m": 1000.0}
