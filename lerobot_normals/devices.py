"""Torch device names given on the command line (``--device``), resolved to the device a run uses.

One resolver for every command that takes one (``study``, ``pretrain``) and for the learned normal
estimators' ``device`` option, built on LeRobot's own
``lerobot.utils.device_utils`` (``auto_select_torch_device``, ``get_safe_torch_device``), so "auto"
means what it means to ``lerobot-train``. It adds what those leave to the first CUDA call: a CUDA
index past the visible GPUs, and an error that names the flag instead of an assertion deep in a run.
"""

from __future__ import annotations

__all__ = ["resolve_device"]


def resolve_device(name: str, flag: str = "--device") -> str:
    """The torch device ``name`` means on this machine, as a string (``"auto"``: LeRobot's
    ``auto_select_torch_device``); a ValueError naming ``flag`` when it is not a device or not here
    (LeRobot's ``get_safe_torch_device`` checks the family, this the CUDA index too)."""
    name = str(name).strip()
    if name == "cpu":  # without importing torch: every CPU study, and the tests, start here
        return name
    import torch
    from lerobot.utils.device_utils import auto_select_torch_device, get_safe_torch_device

    if name == "auto":
        return str(auto_select_torch_device())
    try:
        device = get_safe_torch_device(name)
    except (ValueError, RuntimeError) as err:
        raise ValueError(
            f"{flag}={name!r}: {str(err).rstrip('.')}. Use {flag}=cpu, or {flag}=auto to take a GPU only "
            "where torch sees one"
        ) from None
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(
            f"{flag}={name!r}: torch sees {torch.cuda.device_count()} CUDA device(s) (indices from 0); "
            f"pick one of them, or {flag}=cuda for the current one"
        )
    return name
