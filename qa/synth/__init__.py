"""The synthetic lab: a known rig, subject, motion, markers and detector errors,
so that every stage can be checked against truth (``sportspose synth``).

>>> t = synth_trial("tennis", seed=0)
>>> t.keypoints3d.shape, t.keypoints2d.shape   # (F, 17, 3) mm, (F, 7, 17, 3)
"""
from sportspose.protocols.activities import ACTIVITIES, CALIBRATION_ACTIVITIES
from sportspose.qa.synth.body import SEGMENTS, Subject, make_subject
from sportspose.qa.synth.dataset_writer import subject_plan, write_dataset
from sportspose.qa.synth.detector import (
                       ERROR_KINDS,
                       MISSED,
                       OCCLUDED,
                       OK,
                       OUTLIER,
                       OUTSIDE,
                       SWAPPED,
                       DetectorErrors,
                       simulate_detections,
)
from sportspose.qa.synth.rig import look_at, make_rig
from sportspose.qa.synth.session_writer import CALIBRATION_TRIALS, write_c3d, write_session
from sportspose.qa.synth.trial import (
                       MARKER_TAIL,
                       SynthTrial,
                       natural_frames,
                       protocol_joints,
                       synth_trial,
                       true_protocol_weights,
)

__all__ = ["ACTIVITIES", "CALIBRATION_ACTIVITIES", "CALIBRATION_TRIALS", "ERROR_KINDS", "MARKER_TAIL", "MISSED",
           "OCCLUDED", "OK", "OUTLIER", "OUTSIDE", "SEGMENTS", "SWAPPED", "DetectorErrors", "Subject",
           "SynthTrial", "look_at", "make_rig", "make_subject", "natural_frames", "protocol_joints",
           "simulate_detections", "subject_plan", "synth_trial", "true_protocol_weights", "write_c3d",
           "write_dataset", "write_session"]
