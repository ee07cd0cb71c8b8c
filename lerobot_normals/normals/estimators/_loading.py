"""Helpers shared by learned backends: one clear error when weights cannot be fetched offline.

Every learned backend turns "could not download" (no network, ``HF_HUB_OFFLINE=1``, a cache miss)
into one :class:`WeightsDownloadError` whose message says what failed, what to download and where it
goes. It is a ``RuntimeError`` (what callers caught before it had its own type); its own type lets
the CLIs (``annotate``, ``pretrain``) print the message alone instead of a traceback.
"""

from __future__ import annotations

import contextlib
import socket
import urllib.error
from collections.abc import Iterator

import torch

__all__ = ["WeightsDownloadError", "offline_errors", "download_error", "cuda_to_device"]


class WeightsDownloadError(RuntimeError):
    """A learned estimator's weights (or code) could not be fetched; the message says how to get them."""

    # tracebacks name it by its public import path, not this private module
    __module__ = "lerobot_normals.normals.estimators"


def offline_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean "could not download" (network down, offline mode, missing cache)."""
    errors: list[type[BaseException]] = [
        urllib.error.URLError,
        ConnectionError,
        TimeoutError,
        socket.gaierror,
    ]
    try:  # huggingface_hub raises its own types when HF_HUB_OFFLINE=1 or the cache misses
        from huggingface_hub import errors as hf_errors

        for name in ("OfflineModeIsEnabled", "LocalEntryNotFoundError"):
            if hasattr(hf_errors, name):
                errors.append(getattr(hf_errors, name))
    except ImportError:  # pragma: no cover - huggingface_hub is a dependency
        pass
    try:
        import requests

        errors.append(requests.exceptions.ConnectionError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errors)


def download_error(what: str, instructions: str, err: BaseException) -> WeightsDownloadError:
    """The single error an offline user sees: what failed, what to download and where it goes."""
    return WeightsDownloadError(
        f"could not load {what}: the download failed ({type(err).__name__}: {err}).\n{instructions}"
    )


@contextlib.contextmanager
def cuda_to_device(device: torch.device) -> Iterator[None]:
    """Inside this block, ``.to("cuda")`` / ``.to(0)`` / ``.cuda()`` on modules and tensors go to ``device``.

    Why: some hub entry points (DSINE-hub) hard-code CUDA; on a CPU-only machine we load them
    unchanged and redirect the moves, instead of copying and editing their (non-redistributable) code.
    Only active while loading; a no-op when ``device`` is CUDA.
    """
    if device.type == "cuda":
        yield
        return

    def _fix(args: tuple, kwargs: dict) -> tuple[tuple, dict]:
        def swap(x: object) -> object:
            if isinstance(x, int) and not isinstance(x, bool):
                return device
            if isinstance(x, str) and x.startswith("cuda"):
                return device
            if isinstance(x, torch.device) and x.type == "cuda":
                return device
            return x

        args = tuple(swap(a) for a in args)
        if "device" in kwargs:
            kwargs = {**kwargs, "device": swap(kwargs["device"])}
        return args, kwargs

    module_to, tensor_to = torch.nn.Module.to, torch.Tensor.to
    module_cuda, tensor_cuda = torch.nn.Module.cuda, torch.Tensor.cuda

    def patched_module_to(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        args, kwargs = _fix(args, kwargs)
        return module_to(self, *args, **kwargs)

    def patched_tensor_to(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        args, kwargs = _fix(args, kwargs)
        return tensor_to(self, *args, **kwargs)

    torch.nn.Module.to = patched_module_to  # type: ignore[method-assign]
    torch.Tensor.to = patched_tensor_to  # type: ignore[method-assign]
    torch.nn.Module.cuda = lambda self, *a, **k: module_to(self, device)  # type: ignore[method-assign]
    torch.Tensor.cuda = lambda self, *a, **k: tensor_to(self, device)  # type: ignore[method-assign]
    try:
        yield
    finally:
        torch.nn.Module.to, torch.Tensor.to = module_to, tensor_to  # type: ignore[method-assign]
        torch.nn.Module.cuda, torch.Tensor.cuda = module_cuda, tensor_cuda  # type: ignore[method-assign]
