"""The session a command reads, with ``--keypoints DIR`` (detect's output) applied."""
import argparse
import sys

from sportspose.protocols.session import Session


def session_from_args(args: argparse.Namespace, command: str) -> Session:
    """``load_session(args.session)``, reading keypoints2d from ``args.keypoints`` where given.

    Each trial that the folder does not hold is named on stderr with what it
    reads instead, so that no trial is left out unsaid.
    """
    from sportspose.protocols.keypoints_dir import with_keypoints_dir
    from sportspose.protocols.session import load_session

    session = load_session(args.session)
    if getattr(args, "keypoints", None) is None:
        return session
    session, notes = with_keypoints_dir(session, args.keypoints)
    for note in notes:
        print(f"sportspose {command}: note: {note}", file=sys.stderr)
    return session
