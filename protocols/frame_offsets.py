"""Camera time offsets as files give them: session.toml ``camera_frame_offsets``, calibration.toml ``frame_offsets``.

Convention (FORMATS.md): camera frame ``i + k`` shows the instant of the other
cameras' frame ``i``; ``k`` may be fractional; cameras not listed have 0.
"""
from collections.abc import Mapping

from sportspose.protocols.errors import InputError, check_number, check_plain_name
from sportspose.protocols.files import StrPath

# Frames a camera may be off. Hand-started cameras are seconds apart at most;
# beyond this (about 80 s at 120 Hz) a value is a typo, not an offset.
MAX_CAMERA_FRAME_OFFSET = 10_000.0


def frame_offset_table(value: object, what: str, *, source: StrPath | None = None,
                       integer: bool = False) -> dict[str, float]:
    """A table ``{camera = k, ...}`` checked: plain camera names, finite numbers within ±MAX_CAMERA_FRAME_OFFSET.

    Parameters
    ----------
    value : object
        What the TOML file holds under the key.
    what : str
        The key, for messages (``"trial[2] (tennis_01).camera_frame_offsets"``).
    source : path, optional
        The file, for messages.
    integer : bool
        Refuse fractional offsets.

    Returns
    -------
    dict of str to float
        In file order.
    """
    where = f"{source}: " if source is not None else ""
    if not isinstance(value, Mapping):
        raise InputError(f"{where}key '{what}' is {value!r} ({type(value).__name__}) but expected a table "
                         "{camera = frames, ...}")
    out: dict[str, float] = {}
    for name, k in value.items():
        check_plain_name(f"key '{what}': camera", name, source=source)
        out[name] = float(check_number(f"key '{what}.{name}'", k, lo=-MAX_CAMERA_FRAME_OFFSET,
                                       hi=MAX_CAMERA_FRAME_OFFSET, integer=integer, source=source))
    return out
