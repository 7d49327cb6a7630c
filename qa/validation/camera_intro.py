"""The opening of the check-cameras report: what was checked (session, trials, cameras) and how to read px."""
from typing import TYPE_CHECKING

import numpy as np

from sportspose.pipeline.overlay.draw import RESIDUAL_STEPS_PX
from sportspose.qa.validation.report_html import Html, escape

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.protocols.session import Session
    from sportspose.qa.validation.camera_check import CameraCheck


def intro_html(session: "Session", check: "CameraCheck", cameras: "CameraGroup") -> Html:
    """Session, trials (frames each), cameras (image size) and a guide to the held-out px.

    Parameters
    ----------
    session : Session
    check : CameraCheck
    cameras : CameraGroup
        The calibration of the checked cameras (their image sizes).
    """
    trials = ", ".join(f"{h.trial} ({h.residuals.shape[1]} frames)" for h in check.heldout)
    sizes = ", ".join(f"{c.name} {c.size[0]:g} x {c.size[1]:g} px" for c in cameras)
    diag = float(np.median([np.hypot(*c.size) for c in cameras]))
    lo, hi = RESIDUAL_STEPS_PX
    return Html(
        f'<p class="note">Session {escape(str(session.source))}; calibration '
        f"{escape(str(session.calibration))}; {len(check.heldout)} trial(s): {escape(trials)}; "
        f"cameras: {escape(sizes)}.</p>"
        '<h3>Reading the pixels</h3><p class="note">A held-out error is the distance between a camera\'s own '
        "detection of a joint and where the other cameras' reconstruction puts it in that camera. On a well "
        "calibrated, synchronised rig it is the 2D detector's own scatter, not zero. As a guide (the colours of "
        f"the overlays): below {lo:g} px is as close as 2D detections get; {lo:g}-{hi:g} px is the usual scatter "
        f"of a keypoint detector, larger on soft joints (hips, shoulders); above {hi:g} px on a joint points at a "
        "detection on the wrong limb, a swapped side, a timing offset or a bad "
        f"calibration (the median image diagonal here is {diag:.0f} px; the synthetic lab's detector, fitted to "
        "real OpenPose detections, gives a median of about 14 px on 1920 x 1200 images). A calibration fault shows "
        "as a systematic offset: the same shift in every frame (the 'offset px' column; the flag says which cameras "
        "the check finds off, by the rule below), a timing fault as an offset that follows the motion. The "
        "overlay videos (sportspose overlay) use the same colours: residual lines green below "
        f"{lo:g} px, orange to {hi:g} px, red above.</p>")
