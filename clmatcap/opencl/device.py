"""OpenCL device choice, one context per process, and programs built once.

Order of choice: an explicit ``device`` argument (``--device``), then the
``PYOPENCL_CTX`` environment variable, then the first usable device.  A
device spec is either ``P:D`` (platform and device indices, as
``PYOPENCL_CTX`` takes them), ``P`` alone, or a case-insensitive substring of
the device or platform name (``pthread``, ``nvidia``).
"""

from __future__ import annotations

import functools
import logging
import os
import threading
from importlib import resources
from pathlib import Path

import numpy as np
import pyopencl as cl

from clmatcap.errors import NoDeviceError

log = logging.getLogger(__name__)

NO_PLATFORM_HELP = (
    "no OpenCL platform found; install a CPU device with "
    "`pip install 'clmatcap[pocl]'` (PoCL), or a vendor OpenCL driver"
)

_lock = threading.Lock()
_contexts: dict[str, cl.Context] = {}


def kernel_dir() -> Path:
    """The folder holding the ``.cl`` sources (inside the wheel, or the repo)."""
    packaged = resources.files("clmatcap") / "kernels"
    if packaged.is_dir():
        return Path(str(packaged))
    repo = Path(__file__).resolve().parents[2] / "kernels"
    if repo.is_dir():
        return repo
    raise NoDeviceError(f"OpenCL kernel sources not found (looked in {packaged} and {repo})")


def _platforms() -> list[cl.Platform]:
    try:
        platforms = cl.get_platforms()
    except (cl.Error, RuntimeError) as exc:  # PLATFORM_NOT_FOUND_KHR and friends
        raise NoDeviceError(NO_PLATFORM_HELP) from exc
    if not platforms:
        raise NoDeviceError(NO_PLATFORM_HELP)
    return platforms


def _all_devices() -> list[tuple[int, int, cl.Device]]:
    found = []
    for p_index, platform in enumerate(_platforms()):
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        found.extend((p_index, d_index, dev) for d_index, dev in enumerate(devices))
    if not found:
        raise NoDeviceError(NO_PLATFORM_HELP)
    return found


def list_devices() -> list[str]:
    """Human-readable ``P:D  name (platform)`` lines, for ``--device`` help."""
    return [f"{p}:{d}  {dev.name.strip()} ({dev.platform.name.strip()})" for p, d, dev in _all_devices()]


def find_device(spec: str | None = None) -> cl.Device:
    """Resolve a device spec (see module docstring); ``None`` means the default order."""
    if spec is None:
        spec = os.environ.get("PYOPENCL_CTX") or None
    devices = _all_devices()
    if spec is None or spec.strip() == "":
        return devices[0][2]
    spec = spec.strip()
    parts = spec.split(":")
    if all(part.strip().isdigit() for part in parts if part.strip()) and len(parts) <= 2:
        p_index = int(parts[0])
        d_index = int(parts[1]) if len(parts) == 2 and parts[1].strip() else 0
        for p, d, dev in devices:
            if p == p_index and d == d_index:
                return dev
    else:
        needle = spec.lower()
        for _, _, dev in devices:
            if needle in dev.name.lower() or needle in dev.platform.name.lower():
                return dev
    raise NoDeviceError(f"OpenCL device {spec!r} not found; available: " + "; ".join(list_devices()))


def get_context(spec: str | None = None) -> cl.Context:
    """The process-wide context for the chosen device (made once per device)."""
    device = find_device(spec)
    key = f"{device.platform.name}|{device.name}|{device.int_ptr}"
    with _lock:
        ctx = _contexts.get(key)
        if ctx is None:
            ctx = cl.Context([device])
            _contexts[key] = ctx
            log.debug("OpenCL context on %s", device_name(ctx))
    return ctx


def device_name(ctx: cl.Context) -> str:
    """Device and platform name, as recorded in sidecars and reports."""
    dev = ctx.devices[0]
    return f"{dev.name.strip()} ({dev.platform.name.strip()})"


@functools.cache
def _queue(ctx: cl.Context) -> cl.CommandQueue:
    return cl.CommandQueue(ctx)


def get_queue(ctx: cl.Context) -> cl.CommandQueue:
    """One in-order queue per context."""
    return _queue(ctx)


@functools.cache
def _build(ctx: cl.Context, name: str, defines: tuple[tuple[str, str], ...]) -> cl.Program:
    folder = kernel_dir()
    source = (folder / f"{name}.cl").read_text(encoding="utf-8")
    options = [f"-I{folder}"] + [f"-D{key}={value}" for key, value in defines]
    log.debug("building %s.cl with %s", name, options)
    return cl.Program(ctx, source).build(options=options)


def get_program(ctx: cl.Context, name: str, **defines) -> cl.Program:
    """Build ``kernels/<name>.cl`` once per context (and per set of ``-D`` defines).

    Defines are only for what changes the code (channel count, work-group
    size); image sizes are kernel arguments, so a new size never recompiles.
    """
    return _build(ctx, name, tuple(sorted((k, str(v)) for k, v in defines.items())))


def round_up(value: int, multiple: int) -> int:
    """Global sizes are padded to a multiple of the explicit local size."""
    return (value + multiple - 1) // multiple * multiple


def to_device(queue: cl.CommandQueue, array: np.ndarray) -> cl.Buffer:
    """A read-only device copy of a C-contiguous float32 array."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    return cl.Buffer(queue.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=array)
