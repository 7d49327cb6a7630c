"""onnxruntime sessions for the detectors: one place that builds them (threads, providers)."""
from pathlib import Path
from typing import TYPE_CHECKING

from sportspose.pipeline.threads import thread_budget
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

if TYPE_CHECKING:
    import onnxruntime


def onnx_session(path: StrPath, *, threads: int | None = None) -> "onnxruntime.InferenceSession":
    """An onnxruntime CPU session for ``path`` (InputError if it cannot be loaded).

    ``threads`` (default: :func:`~sportspose.pipeline.threads.thread_budget`, so
    ``SPORTSPOSE_THREADS=1`` under ``sportspose batch`` keeps a detect task on one core).
    """
    import onnxruntime as ort
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = int(threads) if threads else thread_budget()
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise InputError(f"{path}: not a loadable ONNX model ({str(exc).splitlines()[0]})") from None
