"""The worker side of a batch run: what one process does to convert one file.

:func:`convert_task` runs wherever the executor puts it (this process, a
spawned worker, a Dask worker) and never raises for a bad file.  Spawned
workers start with :func:`init_worker`: they die with the main process
(``PR_SET_PDEATHSIG`` on Linux), ignore SIGINT (the main process decides when
to stop), send their log records home and size PoCL's thread pool.
"""

from __future__ import annotations

import ctypes
import logging
import logging.handlers
import os
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass

from clmatcap.errors import ClmatcapError, one_line, os_error_path, os_error_reason
from clmatcap.format.verdicts import quality_of

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Task:
    """What a worker needs to convert one file (picklable; paths absolute)."""

    index: int
    source: str
    outdir: str
    stem: str
    settings: object
    keep_layers: bool
    device: str | None


_CONVERT_LOCK = threading.Lock()  # Dask may run several tasks on threads of one process


def components_summary(sidecar: dict) -> dict:
    """ν, µ and α0 of both components of a sidecar object, as run reports list them (None where absent)."""
    out = {}
    comps = sidecar.get("components") if isinstance(sidecar.get("components"), dict) else {}
    for name in ("low", "high"):
        c = comps.get(name) if isinstance(comps.get(name), dict) else {}
        out[name] = {"nu": c.get("nu"), "mu": c.get("mu"), "base_color": c.get("base_color")}
    return out


def os_reason(exc: OSError) -> str:
    """An OS error named for what it is (``disk full``, ``permission denied``), with its file if known."""
    path = os_error_path(exc)
    return f"{path}: {os_error_reason(exc)}" if path else os_error_reason(exc)


def convert_task(task: Task) -> dict:
    """Convert one file (in whichever process runs it) and say how it went.

    Never raises for a bad file: every exception becomes ``status: failed``
    with a one-line reason.  The OpenCL context is the process's cached one
    (:func:`clmatcap.opencl.device.get_context`), so kernels compile once per worker.

    Returns
    -------
    dict
        ``status`` ("converted" or "failed"), ``reason``, ``timings_s``,
        ``components`` (ν, µ, α0 of low and high), ``device``, ``warnings``,
        ``quality`` (the sidecar's, :func:`clmatcap.format.sidecar.quality_of`).
    """
    from clmatcap.decompose.pipeline import decompose, write_outputs
    from clmatcap.opencl.device import get_context

    with _CONVERT_LOCK:
        for attempt in (1, 2):
            try:
                ctx = get_context(task.device)
                dec = decompose(ctx, task.source, settings=task.settings)
                sidecar = write_outputs(dec, task.outdir, task.stem, keep_layers=task.keep_layers)
                break
            except ClmatcapError as exc:
                reason = one_line(exc)
                prefix = f"{task.source}: "
                return {
                    "status": "failed",
                    "reason": reason[len(prefix) :] if reason.startswith(prefix) else reason,
                }
            except OSError as exc:
                log.debug("%s: %s", task.source, traceback.format_exc())
                return {"status": "failed", "reason": os_reason(exc)}
            except Exception as exc:  # noqa: BLE001 - one bad file never stops the batch
                if attempt == 1 and "BUILD_PROGRAM_FAILURE" in str(exc):
                    # PoCL compiles with LLVM in this process, and LLVM deletes its temporary
                    # files on SIGINT: a Ctrl-C during a build fails it once; build again.
                    log.debug("%s: OpenCL build failed, trying once more: %s", task.source, one_line(exc))
                    continue
                log.debug("%s: %s", task.source, traceback.format_exc())
                return {
                    "status": "failed",
                    "reason": one_line(f"internal error: {type(exc).__name__}: {exc}"),
                }
    return converted_result(sidecar)


def converted_result(sidecar: dict) -> dict:
    """What :func:`convert_task` returns for a file converted into ``sidecar``'s set."""
    return {
        "status": "converted",
        "reason": None,
        "timings_s": sidecar["timings_s"],
        "components": components_summary(sidecar),
        "device": sidecar["device"],
        "warnings": list(sidecar.get("warnings", [])),
        "quality": quality_of(sidecar),
    }


def _die_with_parent(parent: int) -> None:
    """Make this worker die with the main process, so a SIGKILLed run leaves no orphans writing."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    else:

        def watch():
            while True:
                if os.getppid() != parent:
                    os._exit(1)
                time.sleep(0.5)

        threading.Thread(target=watch, daemon=True, name="clmatcap-parent-watch").start()
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)


def init_worker(parent: int, level: int, queue, threads: int | None) -> None:
    """Worker process start: die with the parent, ignore SIGINT, send logs home, size PoCL."""
    _die_with_parent(parent)
    # The main process handles SIGINT (a terminal's Ctrl-C reaches the whole group):
    # the worker finishes its file and the main process stops handing out new ones.
    # Blocked too, before any thread starts: LLVM (PoCL's compiler) installs its own
    # SIGINT handler while it builds, which would delete its temporary files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    if threads:
        # Before PoCL starts: several workers on few cores should not each spawn a thread per core.
        os.environ.setdefault("POCL_MAX_PTHREAD_COUNT", str(threads))
    root = logging.getLogger("clmatcap")
    root.handlers[:] = [logging.handlers.QueueHandler(queue)] if queue is not None else []
    root.setLevel(level)
    root.propagate = False


__all__ = ["Task", "convert_task", "converted_result", "init_worker", "components_summary", "os_reason"]
