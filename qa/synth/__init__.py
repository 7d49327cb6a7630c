"""The synthetic lab: a known rig, subject, motion, markers and detector errors,
so that every stage can be checked against truth (``sportspose synth``)."""
from .rig import look_at, make_rig

__all__ = ["look_at", "make_rig"]
