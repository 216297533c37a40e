"""A second process for the lobe fit's independent refinements.

The forward-model fit (:mod:`clmatcap.decompose.lobes`) runs in Python on
one core, and nothing else of its file can run meanwhile: everything after
it needs its ν.  Python threads do not help (two fits on two threads took
1.2-1.5× as long as one after the other: the GIL), but the search has
independent branches: the two refinements of each ν_low scan, and the
second held ν_low's placement of the lights, which does not depend on the
first; and half of each scan's grid of costs.  A :class:`Helper` is one
child process that takes such a piece while the caller does the other.

Exactness
    The helper builds its own :class:`~clmatcap.decompose.lobes._Model` from
    the same samples and runs the same refinement, so its answer is the
    caller's bit for bit: the model is a function of its samples and z
    alone (its caches hold exact values; the NNLS's warm start changes the
    path to the active set, not the set nor the solve on it).  Tests hold
    the fit with and without a helper equal.

When
    Only where a core would otherwise wait: one conversion at a time
    (``convert --jobs 1`` over several files, ``bench``), on at least two
    cores.  The helper starts in the background at ``nice`` 10 (its imports
    take about a second); until it has said it is ready, and whenever it is
    busy, the caller simply runs both refinements itself.  A helper that
    dies or stops answering is dropped and the fit goes on alone.
    ``CLMATCAP_FIT_HELPER=0`` turns it off.

Protocol
    One request at a time over a pipe: (kind, samples, arguments) in, with
    the samples only when the model is not the last request's (None then);
    out, the refinement (or None) for ``refine`` (z0, free, tol), the list of
    costs for ``costs`` (the z's).
"""

from __future__ import annotations

import atexit
import collections
import logging
import os
import signal
import subprocess
import sys
import threading
import weakref
from multiprocessing.connection import Connection

log = logging.getLogger(__name__)

#: Seconds a caller waits for an answer before it drops the helper and refines alone; a
#: refinement takes milliseconds.
ANSWER_TIMEOUT_S = 30.0
READY = "ready"


def _serve(conn) -> None:
    """The helper process: refinements on request until the pipe closes."""
    # Ctrl-C reaches the whole process group: the caller decides what stops (a batch finishes
    # the files in flight), and this process ends when its pipe closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(10)  # its start-up must not slow the caller's device work
    except OSError:
        pass
    import numpy as np

    from clmatcap.decompose import lobes

    # A first refinement loads the compiled loops and MINPACK (a few hundred ms): done before
    # the helper says it is ready, on a small model of one light.
    theta = np.linspace(0.0, 1.2, 64)
    warm = lobes._Model(
        theta, np.linspace(-3.0, 3.0, 64), np.exp(-theta * theta / 0.1) + 0.1, ("low", "high"), 0.01
    )
    lobes._least_squares(warm, np.array([0.0, 0.0, 0.3, 0.5]), tol=lobes.SEARCH_TOL)
    conn.send(READY)
    model = None
    while True:
        try:
            kind, samples, args = conn.recv()
        except EOFError:
            return
        if samples is not None:  # a new model; else the last one again
            model = lobes._Model(*samples)
        if kind == "refine":
            z0, free, tol = args
            answer = lobes._least_squares(model, z0, free, tol=tol)
        else:
            answer = [model.cost(z) for z in args]
        try:
            conn.send(answer)
        except (BrokenPipeError, OSError):  # the caller has gone (it closed at exit mid-request)
            return


def _main(argv: list[str]) -> None:
    """``python -m clmatcap.decompose.fit_helper READ_FD WRITE_FD``: serve on those pipe ends."""
    read_fd, write_fd = (int(a) for a in argv)
    _serve(_Duplex(Connection(read_fd, writable=False), Connection(write_fd, readable=False)))


class _Duplex:
    """Two one-way pipe ends as one connection (``send``, ``recv``, ``poll``, ``close``)."""

    def __init__(self, incoming: Connection, outgoing: Connection):
        self._in, self._out = incoming, outgoing

    def send(self, obj) -> None:
        self._out.send(obj)

    def recv(self):
        return self._in.recv()

    def poll(self, timeout: float = 0.0) -> bool:
        return self._in.poll(timeout)

    def close(self) -> None:
        self._in.close()
        self._out.close()


class Pending:
    """A request the helper was given (a refinement, or costs); :meth:`result` waits for it."""

    def __init__(self, helper: Helper):
        self._helper = helper
        self._done = False
        self._value = None
        self.failed = False

    def result(self):
        """The helper's answer (a ``_Refined`` or None, or the costs); raises :class:`HelperLost` if
        it died."""
        self._helper._collect(self)
        if self.failed:
            raise HelperLost("the fit helper stopped answering")
        return self._value


class HelperLost(RuntimeError):
    """The helper process died or stopped answering."""


class Helper:
    """One helper process (module docstring).  Thread-safe: one request in flight at a time."""

    def __init__(self):
        # A fresh interpreter that imports this module alone: unlike multiprocessing's spawn it
        # does not import the caller's main script again.
        to_child, from_child = os.pipe(), os.pipe()
        child_fds = (to_child[0], from_child[1])
        # One BLAS thread: OpenBLAS's idle threads spin for a while after each call, on the core
        # the caller is computing on.
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self._process = subprocess.Popen(
            [sys.executable, "-m", __name__, *map(str, child_fds)],
            pass_fds=child_fds,
            close_fds=True,
            env=env,
        )
        for fd in child_fds:
            os.close(fd)
        self._conn = _Duplex(
            Connection(from_child[0], writable=False), Connection(to_child[1], readable=False)
        )
        self._lock = threading.Lock()
        self._ready = False
        self._alive = True
        self._current: Pending | None = None
        self.handed: collections.Counter = collections.Counter()  # requests it took, by kind
        self._model: weakref.ref | None = None  # the model whose samples it holds

    @property
    def alive(self) -> bool:
        """False once the helper was lost or closed."""
        return self._alive

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the helper to have started; whether it has."""
        with self._lock:
            try:
                if self._alive and not self._ready and self._conn.poll(timeout):
                    self._ready = self._conn.recv() == READY
            except (EOFError, OSError):
                self._lost()
            return self._alive and self._ready

    def _free(self) -> bool:
        """Whether a request can go now (under the lock): ready, alive, and not working."""
        if not self._alive:
            return False
        try:
            if not self._ready:
                if not self._conn.poll():
                    return False
                self._ready = self._conn.recv() == READY
                return self._ready
            if self._current is not None:
                if not self._conn.poll():
                    return False
                self._current._value, self._current._done = self._conn.recv(), True
                self._current = None
        except (EOFError, OSError):
            self._lost()
            return False
        return True

    def _lost(self) -> None:
        if self._alive:
            log.warning("the fit helper process stopped; the fit goes on in this process alone")
        self._alive = False
        if self._current is not None:
            self._current.failed = True
            self._current = None

    def try_refine(self, model, z0, free, tol) -> Pending | None:
        """Hand ``_least_squares(model, z0, free, tol=tol)`` to the helper, or None when it cannot
        take it now (not ready, busy or gone): the caller then refines itself."""
        return self._try("refine", model, (z0, free, tol))

    def try_costs(self, model, zs) -> Pending | None:
        """Hand ``[model.cost(z) for z in zs]`` to the helper, or None (as :meth:`try_refine`)."""
        return self._try("costs", model, list(zs))

    def _try(self, kind: str, model, args) -> Pending | None:
        if not self._lock.acquire(blocking=False):
            return None
        try:
            if not self._free():
                return None
            # The samples go once per model (sending them costs about a millisecond a time).
            same = self._model is not None and self._model() is model
            samples = (
                None if same else (model.theta, model.phi, model.data, model.filters, model.weight_scale)
            )
            try:
                self._conn.send((kind, samples, args))
            except (OSError, ValueError):
                self._lost()
                return None
            self._model = weakref.ref(model)
            self._current = Pending(self)
            self.handed[kind] += 1
            return self._current
        finally:
            self._lock.release()

    def _collect(self, pending: Pending) -> None:
        with self._lock:
            if pending._done or pending.failed:
                return
            try:
                if not self._conn.poll(ANSWER_TIMEOUT_S):
                    raise OSError("no answer")
                pending._value, pending._done = self._conn.recv(), True
                self._current = None
            except (EOFError, OSError):
                self._lost()
                self.close()

    def close(self) -> None:
        """Stop the process (it ends when its pipe closes)."""
        self._alive = False
        self._conn.close()
        try:
            self._process.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()


_helper: Helper | None = None
_stop_at_exit = False


def enabled_by_environment() -> bool:
    """False where ``CLMATCAP_FIT_HELPER`` is 0 (or "no", "off", "false")."""
    from clmatcap.process import switched_on

    return switched_on("CLMATCAP_FIT_HELPER")


def start() -> Helper | None:
    """Start this process's helper (once), unless the environment turns it off or there is one
    core; returns it."""
    global _helper, _stop_at_exit
    if _helper is None and enabled_by_environment() and (os.cpu_count() or 1) >= 2:
        try:
            _helper = Helper()
        except (OSError, ValueError) as exc:  # no interpreter to start, no pipes to pass
            log.info("no fit helper process (%s): the fit runs in this process alone", exc)
            return None
        if not _stop_at_exit:
            atexit.register(stop)
            _stop_at_exit = True
    return _helper


def stop() -> None:
    """Stop this process's helper, if any."""
    global _helper
    if _helper is not None:
        _helper.close()
        _helper = None


def current() -> Helper | None:
    """This process's helper, or None."""
    return _helper


if __name__ == "__main__":
    _main(sys.argv[1:])

__all__ = ["Helper", "HelperLost", "Pending", "current", "start", "stop", "enabled_by_environment"]
