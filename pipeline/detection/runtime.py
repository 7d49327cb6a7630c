"""onnxruntime sessions for the detectors: one place that builds them (threads, providers)."""
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from sportspose.pipeline.threads import thread_budget
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

if TYPE_CHECKING:
    import onnxruntime

DEVICES = ("auto", "cpu", "cuda")
Device = Literal["auto", "cpu", "cuda"]
CUDA_PROVIDER = "CUDAExecutionProvider"
CPU_PROVIDER = "CPUExecutionProvider"
CUDA_HINT = "install onnxruntime-gpu in place of onnxruntime, on a machine with an NVIDIA driver"


def available_providers() -> list[str]:
    """The execution providers of the installed onnxruntime."""
    import onnxruntime as ort
    return list(ort.get_available_providers())


def providers_for(device: str) -> list[str]:
    """onnxruntime providers for ``--device``: ``cuda`` (refused if absent), ``cpu``, or ``auto`` (CUDA if there)."""
    if device not in DEVICES:
        raise InputError(f"device is {device!r} but expected one of {', '.join(DEVICES)}")
    have = available_providers()
    if device == "cuda" and CUDA_PROVIDER not in have:
        raise InputError(f"--device cuda: the installed onnxruntime has no {CUDA_PROVIDER} "
                         f"(it has {', '.join(have)}); {CUDA_HINT}, or use --device cpu")
    if device == "cpu" or CUDA_PROVIDER not in have:
        return [CPU_PROVIDER]
    return [CUDA_PROVIDER, CPU_PROVIDER]


def onnx_session(path: StrPath, *, threads: int | None = None,
                 device: Device = "cpu") -> "onnxruntime.InferenceSession":
    """An onnxruntime session for ``path`` (InputError if it cannot be loaded).

    ``threads`` (default: :func:`~sportspose.pipeline.threads.thread_budget`, so
    ``SPORTSPOSE_THREADS=1`` under ``sportspose batch`` keeps a detect task on one core).
    ``device``: see :func:`providers_for`; ``session.get_providers()[0]`` is the one that runs.
    """
    import onnxruntime as ort
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    providers = providers_for(device)
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = int(threads) if threads else thread_budget()
    # Idle workers sleep instead of spinning: detection decodes in a thread beside the model, and
    # spinning workers took its core (7 cameras on 2 cores: 22 frames/s without spinning, 12 with).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=providers)
    except Exception as exc:  # onnxruntime raises its own exception types
        raise InputError(f"{path}: not a loadable ONNX model ({str(exc).splitlines()[0]})") from None
