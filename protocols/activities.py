"""Trial kinds and the activities of the SportsPose paper."""

# calibration trials fit the joint protocol, evaluation trials are scored,
# capture trials are only reconstructed (FORMATS.md).
TRIAL_KINDS = ("calibration", "evaluation", "capture")

# The five activities of the paper, in the order of its Table 2.
ACTIVITIES = ("baseball_pitch", "jump", "tennis", "volleyball", "soccer")

# The paper's calibration recordings: a static pose with arms out, and slow
# range-of-motion movements.
CALIBRATION_ACTIVITIES = ("static", "range_of_motion")

ACTIVITY_LABELS = {
    "baseball_pitch": "Baseball pitch",
    "jump": "Jump",
    "tennis": "Tennis",
    "volleyball": "Volleyball",
    "soccer": "Soccer",
    "static": "Static",
    "range_of_motion": "Range of motion",
}


def activity_label(activity: str) -> str:
    """Human label of an activity for tables; free-text activities pass through."""
    return ACTIVITY_LABELS.get(activity, activity.replace("_", " ").capitalize())
