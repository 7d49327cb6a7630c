"""The machine's load average, printed before and after each benchmark so that a reader sees how busy it was.

The benchmarks run as scripts (``python benchmarks/<name>.py``), so their folder is on ``sys.path``.
"""
import os


def load_average() -> str:
    """``"0.52 0.61 0.70"``: the 1, 5 and 15 minute load averages."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())
