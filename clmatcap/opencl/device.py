"""OpenCL device choice, one context per process, and programs built once.

Order of choice: an explicit ``device`` argument (``--device``), then the
``PYOPENCL_CTX`` environment variable, then the first usable device.  A
device spec is either ``P:D`` (platform and device indices, as
``PYOPENCL_CTX`` takes them), ``P`` alone, or a case-insensitive substring of
the device or platform name (``pthread``, ``nvidia``).

Programs and their build options
--------------------------------
``get_program(ctx, name, **defines)`` builds ``kernels/<name>.cl`` once per
context and per set of defines (``-I kernels/`` so that ``#include
"common.h"`` works) and returns the cached :class:`pyopencl.Program`;
``get_kernel(ctx, name, kernel, **defines)`` gives each thread its own
kernel object of it (kernel objects hold their arguments).

A constant that Python and a kernel share (a parameter block's layout, a
block size, a threshold) has its single source in the Python module of the
stage and reaches the kernel as a define::

    PARAM_DEFINES = {"PARAMS": 18, "P_MU": 0}          # in the stage's module
    program = get_program(ctx, "render", **PARAM_DEFINES)

Values become ``-DNAME=value``: ``int`` (and ``bool``, as 1/0) as integer
literals, ``float`` as float literals with the ``f`` suffix (the
round-trip decimal, so the kernel sees ``numpy.float32(value)``), a ``str``
as written (one token, e.g. ``"0.5f"``).  Names must be C identifiers.
The kernel must not supply a default: it declares each define it needs with

    #ifndef NAME
    #error "NAME is a build option (see clmatcap/<stage>.py)"
    #endif

so that a missing define fails the build instead of silently diverging from
Python.  Defines are only for what changes the code; sizes are kernel
arguments, so a new image size never recompiles.
"""

from __future__ import annotations

import functools
import logging
import os
import re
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

#: Lanes of common.h's ``f8`` (float8): kernels written on it handle this many texels per work item.
F8_LANES = 8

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


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def define_literal(name: str, value) -> str:
    """The C literal for one build-option define (module docstring): ints as is, floats with ``f``.

    Raises
    ------
    ValueError
        ``name`` is not a C identifier, or ``value`` is not a finite int,
        bool, float or a literal string without spaces (passed as written).
    """
    if not _IDENTIFIER.match(name):
        raise ValueError(f"kernel define name must be a C identifier, got {name!r}")
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)) and np.isfinite(value):
        return f"{float(value)!r}f"
    if isinstance(value, str) and value and not any(c.isspace() for c in value):
        return value
    raise ValueError(f"kernel define {name} must be a finite int, bool, float or literal, got {value!r}")


def get_program(ctx: cl.Context, name: str, **defines) -> cl.Program:
    """Build ``kernels/<name>.cl`` once per context and per set of ``-D`` defines.

    Parameters
    ----------
    ctx : pyopencl.Context
    name : str
        The kernel file's stem (``"render"`` for ``kernels/render.cl``).
    **defines : int, bool, float or str
        Build-option defines, the single Python source of constants that the
        kernel shares (module docstring); the kernel ``#error``s on a missing one.

    Returns
    -------
    pyopencl.Program
        Built, cached per (context, name, defines).
    """
    literal = tuple(sorted((key, define_literal(key, value)) for key, value in defines.items()))
    return _build(ctx, name, literal)


_kernels = threading.local()


def get_kernel(ctx: cl.Context, name: str, kernel: str, **defines) -> cl.Kernel:
    """One kernel object of ``get_program(ctx, name, **defines)`` per thread, made once.

    A kernel object holds its arguments, so threads must not share one; and
    each new object costs pyopencl an argument-handling setup, so a thread
    keeps its own across calls.
    """
    cache = getattr(_kernels, "cache", None)
    if cache is None:
        cache = _kernels.cache = {}
    key = (ctx.int_ptr, name, kernel, tuple(sorted((k, define_literal(k, v)) for k, v in defines.items())))
    found = cache.get(key)
    if found is None:
        found = cache[key] = cl.Kernel(get_program(ctx, name, **defines), kernel)
    return found


def disk_args(disk) -> tuple:
    """A :class:`clmatcap.conventions.Disk` as kernel arguments: width, height (int) and cx, cy, r (float).

    The order every kernel that takes an image's disk declares them in.
    """
    return (
        np.int32(disk.width),
        np.int32(disk.height),
        np.float32(disk.cx),
        np.float32(disk.cy),
        np.float32(disk.r),
    )


def round_up(value: int, multiple: int) -> int:
    """Global sizes are padded to a multiple of the explicit local size."""
    return (value + multiple - 1) // multiple * multiple


def host_buffer(ctx: cl.Context, array: np.ndarray, *, write: bool = False) -> cl.Buffer:
    """A buffer over a C-contiguous numpy array itself (``USE_HOST_PTR``).

    On a CPU device (PoCL) the kernel reads and writes the array's memory, so
    neither an upload nor a download copies it; other devices copy as they
    need.  A written array holds the results only after :func:`read_back`.
    Keep the array alive, and do not touch it, until then.
    """
    if not array.flags.c_contiguous:
        raise ValueError("host_buffer needs a C-contiguous array")
    flags = (cl.mem_flags.WRITE_ONLY if write else cl.mem_flags.READ_ONLY) | cl.mem_flags.USE_HOST_PTR
    return cl.Buffer(ctx, flags, hostbuf=array)


def read_back(queue: cl.CommandQueue, *pairs: tuple[cl.Buffer, np.ndarray]) -> None:
    """Wait for the queue and make each written :func:`host_buffer` array hold the device's results.

    Mapping a ``USE_HOST_PTR`` buffer for reading synchronises the array (a
    no-op on a CPU device); the map is released at once.
    """
    maps = [
        cl.enqueue_map_buffer(queue, buf, cl.map_flags.READ, 0, arr.shape, arr.dtype)[0] for buf, arr in pairs
    ]
    queue.finish()
    for mapped in maps:
        mapped.base.release(queue)


def to_device(queue: cl.CommandQueue, array: np.ndarray) -> cl.Buffer:
    """A read-only device copy of a C-contiguous float32 array."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    return cl.Buffer(queue.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=array)
