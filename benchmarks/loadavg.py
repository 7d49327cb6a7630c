"""The machine's load average, printed before and after a benchmark so that a reader sees how busy it was."""
import os


def load_average() -> str:
    """``"0.52 0.61 0.70 (2 CPUs)"``: the 1, 5 and 15 minute load averages and the CPU count."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg()) + f" ({os.cpu_count()} CPUs)"
