"""The worker side of a batch run: what one process does to convert one file.

:func:`convert_task` runs wherever the executor puts it (this process, a
spawned worker, a Dask worker) and never raises for a bad file.  Spawned
workers start with :func:`init_worker`: they die with the main process
(``PR_SET_PDEATHSIG`` on Linux), ignore SIGINT (the main process decides when
to stop), send their log records home and size PoCL's thread pool.

Before its first file, each process that converts warms up (:func:`warm_up`):
it converts two small generated MatCaps in a temporary folder, which imports
what a conversion imports, loads the compiled loops from numba's cache and
builds the OpenCL programs.  That costs 1.1-2.0 s once per process here, much
of which would otherwise land in the first file's timings (a fresh
``convert`` of one 400² file reported 0.76-0.87 s, against 0.24-0.34 s after
a warm-up).  ``CLMATCAP_WARM_UP=0`` turns it off.
"""

from __future__ import annotations

import ctypes
import logging
import logging.handlers
import os
import signal
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, replace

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
    (:func:`clmatcap.opencl.device.get_context`), so kernels compile once per
    worker; a process's first task warms it up first (:func:`warm_up`).

    Returns
    -------
    dict
        ``status`` ("converted" or "failed"), ``reason``, ``timings_s``,
        ``components`` (ν, µ, α0 of low and high), ``device``, ``warnings``,
        ``quality`` (the sidecar's, :func:`clmatcap.format.sidecar.quality_of`).
    """
    with _CONVERT_LOCK:
        if warms_up():
            warm_up(task.device, task.settings)
        return _convert(task)


def _convert(task: Task) -> dict:
    from clmatcap.decompose.pipeline import decompose, write_outputs
    from clmatcap.opencl.device import get_context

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


#: The warm-up's generated MatCaps (:func:`clmatcap.validation.bench.write_case`): an 8-bit PNG
#: (the integer decoding) and a half EXR whose two blind spots take the fill's two methods, the
#: closed form (a wide low lobe's) and the Poisson solve (a small one's): each first use
#: loads its own code (the solve's first call had taken 35 ms more than its second).
WARM_UP_CASES = (("sharp-noisy-8-bit", 128), ("rough-clay", 192))
WARM_UP_ENV = "CLMATCAP_WARM_UP"
_warmed_up = False


def warm_up_enabled() -> bool:
    """False where ``CLMATCAP_WARM_UP`` is 0 (or "no", "off", "false")."""
    from clmatcap.process import switched_on

    return switched_on(WARM_UP_ENV)


def warms_up() -> bool:
    """Whether this process's next conversion warms it up first."""
    return not _warmed_up and warm_up_enabled()


def warm_up(device: str | None = None, settings=None) -> float:
    """Make this process ready to convert, once: convert the generated ``WARM_UP_CASES`` in a
    temporary folder (module docstring), with ``settings`` less what belongs to one image (a
    given disk, ROIs, a map size).  Returns the seconds it took (0 when
    done already or turned off); never raises.
    """
    global _warmed_up
    if _warmed_up or not warm_up_enabled():
        return 0.0
    _warmed_up = True
    t = time.perf_counter()
    try:
        from clmatcap.settings import Settings
        from clmatcap.validation.bench import write_case

        settings = settings or Settings()
        settings = replace(
            settings,
            disk=None,
            rois_low=(),
            rois_high=(),
            paraboloid_size=None,
            # the O(M²) definition would take seconds here: its one program builds on first use
            opening="robust" if settings.opening == "reference" else settings.opening,
        )
        with tempfile.TemporaryDirectory(prefix="clmatcap-warm-up-") as folder:
            for name, size in WARM_UP_CASES:
                path = write_case(name, size, folder)
                result = _convert(Task(0, str(path), folder, path.stem, settings, False, device))
                if result["status"] != "converted":
                    log.debug("warm-up on %s: %s", path.name, result["reason"])
    except Exception as exc:  # noqa: BLE001 - it only saves time: a failure here is not the run's
        log.debug("warm-up failed: %s", one_line(exc))
    elapsed = time.perf_counter() - t
    log.info(
        "ready to convert in %.2f s (imports, compiled loops, OpenCL programs; in no file's timings)",
        elapsed,
    )
    return elapsed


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


__all__ = [
    "Task",
    "convert_task",
    "converted_result",
    "init_worker",
    "components_summary",
    "os_reason",
    "warm_up",
    "warm_up_enabled",
    "warms_up",
]
