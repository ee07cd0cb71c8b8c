"""Build-on-first-use loader for the fused depth -> normals CPU kernel (``_depth_to_normals.c``).

Why not a compiled extension in the wheel: building against torch's headers would pull torch into
pip's build isolation (3 GB) and take minutes; the kernel needs no torch or Python headers, so a
C compiler builds it in under a second on first use. The shared library is cached per source,
compiler and CPU under ``$LEROBOT_NORMALS_CACHE`` (default ``~/.cache/lerobot_normals``), written
atomically so concurrent processes never load half a file. Without a compiler (or with
``LEROBOT_NORMALS_NATIVE=0``) ``depth_to_normals`` uses its torch implementation: same results,
~2.5x slower.

Threads: ctypes releases the GIL during the call, so batch chunks run in parallel on a thread pool
sized by ``torch.get_num_threads()`` (recreated after a fork, e.g. in DataLoader workers).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import math
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path

import torch

from lerobot_normals.fileio import atomic_write

logger = logging.getLogger(__name__)

SOURCE_NAME = "_depth_to_normals.c"
DISABLE_ENV = "LEROBOT_NORMALS_NATIVE"
CACHE_ENV = "LEROBOT_NORMALS_CACHE"
# -fno-math-errno: sqrtf without an errno branch. No -ffast-math: results must match the torch path.
_FLAG_SETS = (
    ["-O3", "-march=native", "-fno-math-errno"],
    ["-O3", "-fno-math-errno"],  # compilers or CPUs without -march=native
)


class NativeKernelUnavailable(RuntimeError):
    """The fused kernel could not be built or loaded; the message says why."""


def cache_dir() -> Path:
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "lerobot_normals"


def native_disabled() -> bool:
    return os.environ.get(DISABLE_ENV, "").strip().lower() in {"0", "false", "no", "off"}


def _cpu_signature() -> str:
    """Machine and CPU feature flags: a cached -march=native build must not move to another CPU."""
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags = line
                break
    except OSError:
        pass
    return f"{platform.system()}-{platform.machine()}-{flags}"


def _compiler() -> list[str] | None:
    cc = shlex.split(os.environ.get("CC", "cc"))
    return cc if cc and shutil.which(cc[0]) else None


@functools.cache
def _load() -> ctypes.CDLL | NativeKernelUnavailable:
    """Build and load once per process; a failure is remembered, not retried on every call."""
    try:
        return _build()
    except NativeKernelUnavailable as err:
        return err


def _build() -> ctypes.CDLL:
    """Compile (once per source/compiler/CPU, cached on disk) and load the kernel."""
    cc = _compiler()
    if cc is None:
        raise NativeKernelUnavailable("no C compiler found (tried $CC or 'cc'); set CC or install gcc/clang")
    source = resources.files("lerobot_normals.normals").joinpath(SOURCE_NAME).read_bytes()
    errors = []
    for flags in _FLAG_SETS:
        key = hashlib.sha256(b"\0".join([source, " ".join(cc + flags).encode(), _cpu_signature().encode()]))
        target = cache_dir() / f"depth_to_normals-{key.hexdigest()[:16]}.so"
        if not target.exists():
            try:
                _compile(cc, flags, source, target)
            except (OSError, subprocess.SubprocessError) as err:
                errors.append(f"{' '.join(cc + flags)}: {err}")
                continue
        try:
            lib = ctypes.CDLL(str(target))
        except OSError as err:
            errors.append(f"loading {target}: {err}")
            continue
        fn = lib.lrn_depth_to_normals
        ptr, i64, f32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float
        fn.argtypes = [ptr, ptr, i64, i64, i64, i64, i64, f32, f32, f32, ptr, ptr]
        fn.restype = ctypes.c_int
        rays = lib.lrn_depth_to_normals_rays
        rays.argtypes = [ptr, ptr, i64, i64, i64, i64, i64, f32, f32, f32, ptr, ptr]
        rays.restype = ctypes.c_int
        return lib
    raise NativeKernelUnavailable("could not build the depth_to_normals kernel: " + "; ".join(errors))


def _compile(cc: list[str], flags: list[str], source: bytes, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp) / SOURCE_NAME
        src.write_bytes(source)

        def build(out: Path) -> None:
            cmd = [*cc, *flags, "-std=gnu99", "-shared", "-fPIC", "-o", str(out), str(src), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            if proc.returncode != 0:
                raise subprocess.SubprocessError(
                    proc.stderr.strip()[-500:] or f"exit status {proc.returncode}"
                )

        atomic_write(target, build)  # other processes see no library or the whole of it, never half


def available() -> bool:
    """Whether the fused kernel can be used (builds it on the first call)."""
    reason = unavailable_reason()
    if reason is not None and not native_disabled():  # asked for by the user: no warning
        _warn_once(reason)
    return reason is None


def unavailable_reason() -> str | None:
    """Why the kernel cannot be used, or None when it can."""
    if native_disabled():
        return f"disabled by {DISABLE_ENV}={os.environ[DISABLE_ENV]}"
    loaded = _load()
    return str(loaded) if isinstance(loaded, NativeKernelUnavailable) else None


@functools.cache
def _warn_once(reason: str) -> None:
    logger.warning("depth_to_normals: using the torch implementation (~2.5x slower): %s", reason)


_pool: tuple[int, int, ThreadPoolExecutor] | None = None


def _executor(threads: int) -> ThreadPoolExecutor:
    global _pool
    if _pool is None or _pool[0] != os.getpid() or _pool[1] != threads:  # a forked child gets new threads
        _pool = (os.getpid(), threads, ThreadPoolExecutor(threads, thread_name_prefix="lerobot_normals"))
    return _pool[2]


def depth_to_normals_native(
    z: torch.Tensor, K: torch.Tensor, min_depth: float, max_depth: float | None, max_grazing_angle_deg: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The fused kernel on validated inputs: z (B, 1, H, W) z-depth on the CPU, K (B or 1, 3, 3)."""
    loaded = _load()
    if isinstance(loaded, NativeKernelUnavailable):
        raise loaded
    fn = loaded.lrn_depth_to_normals
    batch, _, height, width = z.shape
    z = z.detach().to(torch.float32).contiguous()
    K = K.detach().to(device="cpu", dtype=torch.float32).contiguous()
    k_stride = 0 if K.shape[0] == 1 else 9
    normals = torch.empty((batch, 3, height, width), dtype=torch.float32)
    valid = torch.empty((batch, 1, height, width), dtype=torch.bool)
    far = math.inf if max_depth is None else float(max_depth)
    tan_max = math.tan(math.radians(max_grazing_angle_deg))

    def run(b0: int, b1: int) -> int:
        return fn(
            z.data_ptr(),
            K.data_ptr(),
            k_stride,
            b0,
            b1,
            height,
            width,
            min_depth,
            far,
            tan_max,
            normals.data_ptr(),
            valid.data_ptr(),
        )

    _run_chunks(run, batch, height, width)
    return normals, valid


def _run_chunks(run, batch: int, height: int, width: int) -> None:
    """``run(b0, b1)`` over the batch, in one chunk per thread."""
    threads = max(1, min(torch.get_num_threads(), batch))
    if threads == 1:
        codes = [run(0, batch)]
    else:
        step = -(-batch // threads)
        codes = list(_executor(threads).map(lambda b0: run(b0, min(batch, b0 + step)), range(0, batch, step)))
    if any(codes):
        raise MemoryError(f"depth_to_normals: could not allocate a {height}x{width} scratch image")


def depth_to_normals_rays_native(
    s: torch.Tensor,
    rays: torch.Tensor,
    min_depth: float,
    max_depth: float | None,
    max_grazing_angle_deg: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ray-map kernel: s (B, 1, H, W) depth along the rays on the CPU, rays (B or 1, 3, H, W)."""
    loaded = _load()
    if isinstance(loaded, NativeKernelUnavailable):
        raise loaded
    fn = loaded.lrn_depth_to_normals_rays
    batch, _, height, width = s.shape
    s = s.detach().to(torch.float32).contiguous()
    rays = rays.detach().to(device="cpu", dtype=torch.float32).contiguous()
    ray_stride = 0 if rays.shape[0] == 1 else 3 * height * width
    normals = torch.empty((batch, 3, height, width), dtype=torch.float32)
    valid = torch.empty((batch, 1, height, width), dtype=torch.bool)
    far = math.inf if max_depth is None else float(max_depth)
    sin2 = math.sin(math.radians(max_grazing_angle_deg)) ** 2

    def run(b0: int, b1: int) -> int:
        return fn(
            s.data_ptr(),
            rays.data_ptr(),
            ray_stride,
            b0,
            b1,
            height,
            width,
            min_depth,
            far,
            sin2,
            normals.data_ptr(),
            valid.data_ptr(),
        )

    _run_chunks(run, batch, height, width)
    return normals, valid
