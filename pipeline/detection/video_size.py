"""A video's image size against its camera's calibration.

Pixels mean something only at the calibrated image size: a video of another
size (rescaled, cropped, turned) puts every detection at the wrong place. Two
sizes that differ only by an encoder's padding to a multiple of 16 px (H.264
macroblocks: a 1080-row picture stored as 1088 rows, or a calibration made on
the padded size) keep the pixels where they were: that is a warning. Any
other difference is refused.
"""
from collections.abc import Mapping, Sequence

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

MACROBLOCK = 16


def padding_only(video: Sequence[float], calibrated: Sequence[float]) -> bool:
    """Whether (width, height) sizes differ only by padding to a multiple of 16 px, one axis or both."""
    for a, b in zip(video, calibrated):
        a, b = int(round(a)), int(round(b))
        if a == b:
            continue
        big, small = max(a, b), min(a, b)
        if big % MACROBLOCK or big - small >= MACROBLOCK:
            return False
    return True


def check_video_sizes(videos: Mapping[str, StrPath], sizes: Mapping[str, Sequence[float]], *,
                      found: Mapping[str, Sequence[int]] | None = None) -> list[str]:
    """Warnings for videos padded against their calibration; InputError for any other size.

    Parameters
    ----------
    videos : mapping of str to path
        Camera name -> video file.
    sizes : mapping of str to (float, float)
        Camera name -> the calibration's image (width, height), px.
    found : mapping of str to (int, int), optional
        The videos' (width, height) if already read (default: read with OpenCV).

    Returns
    -------
    list of str
        One line per padded video, naming it and both sizes.
    """
    from sportspose.pipeline.detection.video import video_info

    warnings, bad = [], []
    for cam, path in videos.items():
        if cam not in sizes:
            continue
        w, h = found[cam] if found is not None and cam in found else video_info(path)[2]
        cw, ch = (int(round(v)) for v in sizes[cam])
        if (w, h) == (cw, ch):
            continue
        what = f"camera {cam}: {path} is {w} x {h} px but the calibration's image is {cw} x {ch} px"
        if padding_only((w, h), (cw, ch)):
            warnings.append(f"{what} (width x height): an encoder's padding to a multiple of {MACROBLOCK} px; "
                            "the detections are used as they are, the pixels unmoved")
        else:
            turned = (w, h) == (ch, cw)
            bad.append(what + (" (turned: portrait against landscape; calibrate the views as filmed)" if turned
                               else " (width x height): rescaled or cropped footage cannot use this calibration"))
    if bad:
        raise InputError("; ".join(bad))
    return warnings
