"""Checking a torch device name before a backend moves weights to it (one line instead of a traceback)."""
from __future__ import annotations

from .registry import BackendError


def check_device(device: object, where: str) -> str:
    """Return ``device`` if torch can use it here, else raise BackendError naming ``where``.

    Catches a malformed name (``"tpu9"``), a GPU that this machine lacks (``"cuda"`` without CUDA,
    ``"cuda:3"`` with two GPUs, ``"mps"`` off Apple silicon). ``"auto"`` is left to the backend.
    """
    if device == "auto":
        return device
    if not isinstance(device, str) or not device:
        raise BackendError(f"{where}: device must be a string such as 'cpu' or 'cuda', got {device!r}")
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise BackendError(f"{where}: device {device!r} is not a torch device (cpu, cuda, cuda:1, mps, ...)") from None
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise BackendError(f"{where}: device {device!r}: no CUDA GPU is usable here; use device = \"cpu\"")
        if dev.index is not None and dev.index >= count:
            raise BackendError(f"{where}: device {device!r}: this machine has {count} CUDA GPU(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise BackendError(f"{where}: device {device!r}: MPS is not available here; use device = \"cpu\"")
    return device
