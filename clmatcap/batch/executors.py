"""Executors: who converts the files of a batch run.

:class:`InProcessExecutor` converts in the calling process (one job);
:class:`ProcessExecutor` keeps a pool of spawned worker processes, each with
its OpenCL context and programs compiled once; :class:`DaskExecutor` hands
files to a Dask cluster.  All run the same
:func:`clmatcap.batch.worker.convert_task`, so the outputs and the report do
not depend on the executor.  The interface the runner uses: ``workers``,
``device``, ``submit(task)``, ``wait(futures, timeout)``, ``result(future)``
(raising :class:`WorkerLost` when a worker died), ``restart()``,
``close(cancel=)`` and ``describe()``.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
import threading
import time

from clmatcap.batch import worker
from clmatcap.batch.worker import Task, init_worker
from clmatcap.errors import ClmatcapError, one_line

log = logging.getLogger(__name__)


#: Seconds the first file waits, after the warm-up, for the fit helper to have started (about a
#: second from the executor's creation); it goes on without it after that.
HELPER_READY_WAIT_S = 3.0


class WorkerLost(Exception):
    """The process converting a file died (crash, kill) before returning."""


class InProcessExecutor:
    """Converts in the calling process, one file at a time (``--jobs 1``).

    With ``fit_helper``, the lobe fit's independent refinements go to a helper
    process on the core that would otherwise wait (:mod:`clmatcap.decompose.fit_helper`;
    the same outputs).  Its start-up costs about a second of that core, so
    :func:`make_executor` asks for it for more than one file, or for one file
    in a process that warms up first (:func:`clmatcap.batch.worker.warm_up`),
    which gives it that second.
    """

    kind = "in-process"

    def __init__(self, device: str | None = None, *, fit_helper: bool = False):
        self.device = device
        self.workers = 1
        self._helper = None
        self._started = False
        if fit_helper:
            from clmatcap.decompose import fit_helper as helpers

            self._helper = None if helpers.current() else helpers.start()

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": 1}

    def submit(self, task: Task):
        if not self._started:
            # The process's warm-up first, while the helper starts; then the helper's last
            # moments of start-up, so that they do not take a core from the first file.
            self._started = True
            worker.warm_up(task.device, task.settings)
            if self._helper is not None:
                self._helper.wait_ready(HELPER_READY_WAIT_S)
        future = concurrent.futures.Future()
        future.set_result(worker.convert_task(task))
        return future

    def wait(self, futures, timeout: float):
        return {f for f in futures if f.done()}

    def result(self, future) -> dict:
        return future.result()

    def restart(self) -> None:
        pass

    def close(self, *, cancel: bool = False) -> None:
        if self._helper is not None:  # only the helper this executor started
            from clmatcap.decompose import fit_helper

            fit_helper.stop()
            self._helper = None


class ProcessExecutor:
    """A pool of spawned worker processes, each with its own OpenCL context.

    Parameters
    ----------
    workers : int
    device : str or None
        Device spec each worker passes to :func:`clmatcap.opencl.device.get_context`.
    threads : int or None
        PoCL threads per worker (``POCL_MAX_PTHREAD_COUNT``, unless already set).
    function : callable
        What a worker runs per file: :func:`clmatcap.batch.worker.convert_task` (a module-level
        function, so that it pickles).
    """

    kind = "local"

    def __init__(self, workers: int, device: str | None = None, *, threads: int | None = None, function=None):
        self.workers, self.device, self.threads = int(workers), device, threads
        self.function = function or worker.convert_task
        self._mp = multiprocessing.get_context("spawn")
        self._queue = self._mp.Queue()
        self._listener = threading.Thread(target=self._forward_logs, daemon=True, name="clmatcap-worker-logs")
        self._listener.start()
        self._pool = None
        self._start()

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": self.workers}

    def _start(self) -> None:
        level = logging.getLogger("clmatcap").getEffectiveLevel()
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=self._mp,
            initializer=init_worker,
            initargs=(os.getpid(), level, self._queue, self.threads),
        )

    def _forward_logs(self) -> None:
        while True:
            try:
                record = self._queue.get()
            except (EOFError, OSError, ValueError):
                return
            if record is None:
                return
            logger = logging.getLogger(record.name)
            if logger.isEnabledFor(record.levelno):
                logger.handle(record)

    def submit(self, task: Task):
        return self._pool.submit(self.function, task)

    def wait(self, futures, timeout: float):
        done, _ = concurrent.futures.wait(
            futures, timeout=timeout, return_when=concurrent.futures.FIRST_COMPLETED
        )
        return done

    def result(self, future) -> dict:
        try:
            return future.result()
        except concurrent.futures.process.BrokenProcessPool as exc:
            raise WorkerLost(str(exc) or "a worker process died") from exc

    def restart(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._start()

    def close(self, *, cancel: bool = False) -> None:
        if cancel:
            # An abort (second Ctrl-C): stop the workers now rather than let them finish
            # their files; what they leave are temporary names that the next run removes.
            for process in list(getattr(self._pool, "_processes", {}).values()):
                process.terminate()
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)
        self._queue.put(None)
        self._listener.join(timeout=5)
        self._queue.close()


class DaskExecutor:
    """Hands files to a Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

    The workers must see the input and output paths (a shared file system)
    and have clmatcap installed; each worker process keeps one OpenCL
    context.  Start workers with one thread each (``dask worker --nthreads 1``):
    tasks on threads of one process take turns on its context.
    """

    kind = "dask"

    def __init__(self, address: str, device: str | None = None):
        try:
            from distributed import Client
        except ImportError as exc:
            raise ClmatcapError("--scheduler needs Dask: pip install 'clmatcap[dask]'") from exc
        try:
            self.client = Client(address, timeout=30, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClmatcapError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
        self.address = address
        self.device = device
        self.workers = max(1, sum(self.client.nthreads().values()))

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": self.workers, "scheduler": self.address}

    def submit(self, task: Task):
        return self.client.submit(worker.convert_task, task, pure=False)

    def wait(self, futures, timeout: float):
        # distributed.wait would need this client as the default one: poll instead.
        deadline = time.monotonic() + timeout
        while True:
            done = {f for f in futures if f.done()}
            if done or time.monotonic() >= deadline:
                return done
            time.sleep(0.01)

    def result(self, future) -> dict:
        try:
            return future.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost scheduler, ...
            return {"status": "failed", "reason": one_line(f"dask: {type(exc).__name__}: {exc}")}

    def restart(self) -> None:
        pass

    def close(self, *, cancel: bool = False) -> None:
        self.client.close()


def default_jobs() -> int:
    """The number of usable cores."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def make_executor(
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    device: str | None = None,
    todo: int | None = None,
):
    """The executor for a run: Dask with a scheduler address, else local processes.

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: the cores); 1 converts in this process.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler (Dask is imported only then).
    device : str, optional
        OpenCL device spec for the workers.
    todo : int, optional
        Files to convert: no more workers than that are started, and one file
        converts without the fit helper unless this process is still to warm up.
    """
    if scheduler:
        return DaskExecutor(scheduler, device)
    jobs = jobs or default_jobs()
    if todo is not None:
        jobs = max(1, min(jobs, todo))
    if jobs == 1:
        return InProcessExecutor(device, fit_helper=todo is None or todo > 1 or worker.warms_up())
    cores = default_jobs()
    return ProcessExecutor(jobs, device, threads=max(1, cores // jobs))


__all__ = [
    "WorkerLost",
    "InProcessExecutor",
    "ProcessExecutor",
    "DaskExecutor",
    "make_executor",
    "default_jobs",
]
