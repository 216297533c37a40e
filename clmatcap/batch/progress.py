"""What a batch run shows while it runs: the progress bar, the log policy, and the signals that stop it.

On a terminal a redrawn bar (files done, rate, ETA, failures); elsewhere one
log line per file.  :class:`LogPolicy` decides which log records reach the
user during a run, by logger prefix (:data:`USER_FACING`), so moving a module
within those packages never changes what is shown.  :class:`Interrupt` turns
the first SIGINT or SIGTERM into "stop submitting, finish or cancel, report".
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time

#: Loggers whose INFO records a run shows (the runner's per-file lines, the CLI's own lines); below
#: WARNING, the pipeline's and the other stages' records show only at DEBUG level.
USER_FACING = ("clmatcap.batch", "clmatcap.cli")
#: ``extra=`` of the runner's one-line-per-file records (left out beside a progress bar).
PER_FILE = {"clmatcap_per_file": True}


def user_facing(name: str, prefixes=USER_FACING) -> bool:
    """Whether logger ``name`` is one of ``prefixes`` or below one of them (``clmatcap.batch.runner``)."""
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Files done out of total, rate, ETA and failures: a redrawn bar on a terminal, log lines otherwise.

    Parameters
    ----------
    total : int
        Files in the run.
    stream : file, optional
        Where the bar goes (default: stderr).
    bar : bool, optional
        Draw the bar; default: when ``stream`` is a terminal.
    """

    def __init__(self, total: int, *, stream=None, bar: bool | None = None, width: int = 24):
        self.stream = stream if stream is not None else sys.stderr
        self.bar = bool(self.stream.isatty()) if bar is None else bar
        self.total, self.width = total, width
        self.done = self.failed = self.worked = 0
        self.start = time.perf_counter()
        self._drawn = False
        self._last = 0.0
        self._lock = threading.RLock()

    def line(self, now: float | None = None) -> str:
        """The bar's text."""
        now = time.perf_counter() if now is None else now
        elapsed = max(now - self.start, 1e-9)
        rate = self.worked / elapsed
        remaining = self.total - self.done
        eta = remaining / rate if rate > 0 else (0.0 if remaining == 0 else float("inf"))
        filled = int(round(self.width * self.done / self.total)) if self.total else self.width
        text = (
            f"[{'#' * filled}{'-' * (self.width - filled)}] {self.done}/{self.total}  "
            f"{rate:.2f} files/s  ETA {_clock(eta)}"
        )
        if self.failed:
            text += f"  {self.failed} failed"
        return text

    def update(self, *, done: int = 0, failed: int = 0, worked: int = 0) -> None:
        with self._lock:
            self.done += done
            self.failed += failed
            self.worked += worked
        self.draw(force=True)

    def draw(self, *, force: bool = False) -> None:
        if not self.bar:
            return
        now = time.perf_counter()
        with self._lock:
            if not force and now - self._last < 0.2:
                return
            self._last = now
            self.stream.write("\r\x1b[K" + self.line(now))
            self.stream.flush()
            self._drawn = True

    def clear(self) -> None:
        if self.bar and self._drawn:
            with self._lock:
                self.stream.write("\r\x1b[K")
                self.stream.flush()
                self._drawn = False

    def close(self) -> None:
        if self.bar:
            with self._lock:
                self.clear()


class LogPolicy(logging.Filter):
    """During a run: one line per file without a bar, the bar alone on a terminal.

    The runner logs one INFO line per converted or skipped file; the
    pipeline's own INFO lines (``wrote ...``) would repeat it, so INFO records
    of loggers outside :data:`USER_FACING` show only at DEBUG level.  With a
    progress bar the per-file lines are left out too (failures and warnings
    still show), and the bar is cleared before any line is written.
    """

    def __init__(self, progress: Progress | None):
        super().__init__()
        self.progress = progress

    def filter(self, record: logging.LogRecord) -> bool:
        debug = logging.getLogger("clmatcap").getEffectiveLevel() <= logging.DEBUG
        if record.levelno < logging.WARNING and not debug:
            if not user_facing(record.name):
                return False
            if self.progress is not None and getattr(record, "clmatcap_per_file", False):
                return False
        if self.progress is not None:
            self.progress.clear()
        return True


_received: set[str] = set()  # the signals an Interrupt of this process has caught


def received(name: str) -> bool:
    """Whether an :class:`Interrupt` of this process caught the signal ``name`` (``SIGTERM``...)."""
    return name in _received


class Interrupt:
    """SIGINT or SIGTERM sets :attr:`event` (the run stops submitting); a second one raises KeyboardInterrupt.

    :attr:`signal` names the first signal (``SIGINT``, ``SIGTERM``).  After
    SIGTERM the run does not wait for the files in flight (:attr:`hurry`):
    a service manager that sends it waits only a few seconds before SIGKILL,
    and the run report must be written by then.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.event = threading.Event()
        self.signal: str | None = None
        self._old: dict = {}

    @property
    def hurry(self) -> bool:
        return self.signal == "SIGTERM"

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.event.is_set():
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name
        _received.add(self.signal)
        self.event.set()

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
        return False


__all__ = ["Progress", "LogPolicy", "Interrupt", "USER_FACING", "PER_FILE", "user_facing", "received"]
