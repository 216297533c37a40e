"""Batch conversion: find MatCaps, name their outputs, convert them in parallel, report.

The stages of a batch run (``clmatcap convert``), one module each:

1. **Discovery** (:mod:`clmatcap.batch.discover`): files, folders and globs
   into input files; clmatcap's own outputs are left out.
2. **Planning** (:mod:`clmatcap.batch.plan`): each input's output folder and
   unique name (the output tree mirrors the input tree), the skip check
   (:func:`~clmatcap.batch.plan.up_to_date`: the set's maps are verified from
   their headers against the sidecar), and the clean-up of a killed run.
3. **Conversion** (:mod:`clmatcap.batch.executors`, :mod:`clmatcap.batch.worker`):
   in this process, a pool of spawned workers, or a Dask cluster, all
   running :func:`~clmatcap.batch.worker.convert_task`.
4. **Progress** (:mod:`clmatcap.batch.progress`): the bar, the log policy,
   the signals.
5. **Report** (:mod:`clmatcap.batch.report`), with each file's quality
   verdict (ok, suspect, degenerate) from its sidecar, skipped files' too,
   and one log line per suspect or degenerate file.

This module runs them (:func:`run_jobs`, :func:`run_batch`).

Safety: every output is written under a temporary name and renamed, the
sidecar last, and the three files of a set carry the same identity, so a
killed run leaves a consistent set (old or new) or one that the next run
recognises as inconsistent and converts again.  Temporary files a killed
run left behind are removed by the next run, unless another run is writing
into the same output folder.  Worker processes die with the main process
and ignore SIGINT: on SIGINT the run stops submitting, lets the files in
flight finish and reports (the caller exits 130); on SIGTERM it reports at
once, without waiting for the files in flight; a second signal aborts.  A
file that fails, or crashes its worker, is reported and the batch goes on.
"""

from __future__ import annotations

import collections
import logging
import threading
import time

from clmatcap.batch.discover import Source, builtin_sources, discover, image_extensions, is_image_name
from clmatcap.batch.executors import (
    DaskExecutor,
    InProcessExecutor,
    ProcessExecutor,
    WorkerLost,
    default_jobs,
    make_executor,
)
from clmatcap.batch.plan import (
    LAYER_SUFFIXES,
    OUTPUT_SUFFIXES,
    Job,
    clean_temporaries,
    plan_jobs,
    remove_stale_temporaries,
    up_to_date,
)
from clmatcap.batch.progress import PER_FILE, Interrupt, LogPolicy, Progress
from clmatcap.batch.report import REPORT_SCHEMA, STAGES, Outcome, build_report, summary_table
from clmatcap.batch.worker import Task, components_summary, convert_task
from clmatcap.errors import one_line
from clmatcap.format.files import sha256_file
from clmatcap.format.verdicts import normal_quality, quality_line, quality_of

log = logging.getLogger(__name__)


def _from_sidecar(job: Job, sidecar: dict, reason: str) -> Outcome:
    # A skipped file still counts in the run's suspect/degenerate totals: its existing sidecar says.
    return Outcome(
        job,
        "skipped",
        reason,
        None,
        components_summary(sidecar),
        sidecar.get("device"),
        list(sidecar.get("warnings", [])),
        quality_of(sidecar),
    )


def _log_quality(outcome: Outcome) -> None:
    """One line for a suspect or degenerate file: ``FILE: suspect: low: <hint>; high: <hint>``.

    Not a per-file record (``PER_FILE``): it shows beside a progress bar too.
    Degenerate is a warning, so ``-q`` shows it; suspect is INFO.
    """
    quality = outcome.quality
    if quality and quality["verdict"] != "ok":
        level = logging.WARNING if quality["verdict"] == "degenerate" else logging.INFO
        log.log(level, "%s: %s", outcome.job.source, quality_line(quality))


def _converted(job: Job, result: dict) -> Outcome:
    """The outcome of a file a worker returned."""
    converted = result["status"] == "converted"
    return Outcome(
        job,
        result["status"],
        result.get("reason"),
        result.get("timings_s"),
        result.get("components"),
        result.get("device"),
        result.get("warnings", []),
        normal_quality(result.get("quality")) if converted else None,
    )


class _Run:
    """The state of one :func:`run_jobs` call: what is done, in flight and waiting; each file's log line."""

    def __init__(self, jobs: list[Job], progress: Progress | None, stop: threading.Event, hurry):
        self.jobs, self.progress, self.stop, self.hurry = jobs, progress, stop, hurry
        self.outcomes: dict[int, Outcome] = {}
        self.counter = 0
        self.todo: collections.deque[Job] = collections.deque()
        self.suspects: collections.deque[Job] = collections.deque()  # retried one at a time after a crash
        self.inflight: dict = {}
        self.announced = False
        self.first_submit: float | None = None
        self.last_result: float | None = None

    def finish(self, outcome: Outcome, *, worked: bool) -> None:
        self.counter += 1
        self.outcomes[outcome.job.index] = outcome
        job, counter, total = outcome.job, self.counter, len(self.jobs)
        if outcome.status == "failed":
            log.error("[%d/%d] failed %s: %s", counter, total, job.source, outcome.reason)
        elif outcome.status == "converted":
            t = (outcome.timings_s or {}).get("total", 0.0)
            log.info(
                "[%d/%d] converted %s -> %s (%.2f s)",
                counter,
                total,
                job.source,
                job.output,
                t,
                extra=PER_FILE,
            )
        else:
            log.info("[%d/%d] skipped %s: %s", counter, total, job.source, outcome.reason, extra=PER_FILE)
        _log_quality(outcome)
        if self.progress is not None:
            self.progress.update(done=1, failed=int(outcome.status == "failed"), worked=int(worked))

    def triage(self, force: bool) -> None:
        """Finish the jobs that need no conversion (manifest skips, missing inputs, current outputs)."""
        for job in self.jobs:
            if job.skip_reason is not None:
                self.finish(Outcome(job, "skipped", job.skip_reason), worked=False)
            elif not job.exists:
                self.finish(Outcome(job, "failed", job.error or "no such file or directory"), worked=False)
            else:
                current = None if force else up_to_date(job)
                if current is not None:
                    self.finish(_from_sidecar(job, current, "up to date"), worked=False)
                else:
                    self.todo.append(job)

    def announce_stop(self) -> None:
        if self.announced:
            return
        self.announced = True
        waiting = len(self.todo) + len(self.suspects)
        if self.hurry():
            log.warning(
                "terminated: reporting now; %d file(s) in flight and %d not started are left for a rerun",
                len(self.inflight),
                waiting,
            )
        elif waiting:
            log.warning(
                "interrupted: finishing %d file(s) in flight, %d not started (Ctrl-C again aborts at once)",
                len(self.inflight),
                waiting,
            )

    def submit(self, executor, window: int) -> None:
        # After a worker died, its possible culprits run one at a time.
        isolating = bool(self.suspects) or any(j.attempts for j in self.inflight.values())
        limit = 1 if isolating else window
        while len(self.inflight) < limit and (self.suspects or self.todo):
            job = self.suspects.popleft() if self.suspects else self.todo.popleft()
            if self.first_submit is None:
                self.first_submit = time.perf_counter()
            self.inflight[executor.submit(job.task(executor.device))] = job
            if job.attempts:
                break

    def collect(self, executor) -> bool:
        """Take the results that are in; returns whether a worker died."""
        done = executor.wait(list(self.inflight), timeout=0.2)
        lost = False
        for future in sorted(done, key=lambda f: self.inflight[f].index):
            job = self.inflight.pop(future)
            self.last_result = time.perf_counter()
            try:
                result = executor.result(future)
            except WorkerLost as exc:
                lost = True
                if self.stop.is_set():  # killed with the run (a signal to the process group): not its fault
                    self.outcomes[job.index] = Outcome(job, "not_started", "interrupted")
                elif job.attempts:
                    reason = f"the worker process died converting it ({one_line(exc)})"
                    self.finish(Outcome(job, "failed", reason), worked=True)
                else:
                    job.attempts += 1
                    self.suspects.append(job)
                continue
            self.finish(_converted(job, result), worked=True)
        return lost

    def loop(self, executor, window: int) -> None:
        while self.todo or self.suspects or self.inflight:
            if self.stop.is_set():
                self.announce_stop()
                if self.hurry():
                    return
            else:
                self.submit(executor, window)
            if not self.inflight:
                return
            if self.collect(executor) and not self.stop.is_set():
                log.warning(
                    "a worker process died; retrying the %d file(s) it may have been converting, "
                    "one at a time",
                    len(self.suspects),
                )
                executor.restart()
            if self.progress is not None:
                self.progress.draw()

    def conversion_seconds(self) -> float | None:
        if self.first_submit is None or self.last_result is None:
            return None
        return self.last_result - self.first_submit

    def results(self) -> list[Outcome]:
        for job in [*self.inflight.values(), *self.suspects, *self.todo]:
            self.outcomes.setdefault(job.index, Outcome(job, "not_started", "interrupted"))
        return [self.outcomes[j.index] for j in self.jobs]


def run_jobs(
    jobs: list[Job],
    executor_factory,
    *,
    force: bool = False,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
    window: int | None = None,
    hurry=None,
    timing: dict | None = None,
):
    """Skip the jobs whose outputs are current and convert the others.

    Parameters
    ----------
    jobs : list of Job
    executor_factory : callable
        ``executor_factory(count) -> executor`` (:func:`make_executor` or one
        of the executor classes); called only when ``count`` > 0 files need
        converting, so a rerun with nothing to do starts no worker.
    force : bool, keyword-only
        Convert even files whose outputs are current.
    progress : Progress, optional
    stop : threading.Event, optional
        When set, no new file is started; files in flight finish.
    window : int, optional
        Files in flight at once (default: the executor's workers).
    hurry : callable, optional
        ``hurry() -> bool``: once ``stop`` is set, whether to cancel the files
        in flight instead of waiting for them (SIGTERM).
    timing : dict, optional
        Receives ``conversion_seconds``: wall time from the first file handed
        out to the last result.

    Returns
    -------
    outcomes : list of Outcome
        In job order.
    interrupted : bool
        Whether ``stop`` was set before every file was done.
    executor : dict
        The executor's description (``kind``, ``workers``...), or ``{"kind": "none"}``.
    """
    stop = stop or threading.Event()
    run = _Run(jobs, progress, stop, hurry or (lambda: False))
    with clean_temporaries(jobs):
        run.triage(force)
        if not run.todo:
            return run.results(), False, {"kind": "none", "workers": 0}
        if progress is not None:
            progress.start = time.perf_counter()  # the rate counts conversions only
        executor = executor_factory(len(run.todo))
        aborted = True
        try:
            run.loop(executor, max(1, window or executor.workers))
            aborted = stop.is_set() and run.hurry()
        finally:
            executor.close(cancel=aborted)
    if timing is not None:
        timing["conversion_seconds"] = run.conversion_seconds()
    outcomes = run.results()
    interrupted = any(o.status == "not_started" for o in outcomes)
    return outcomes, interrupted, executor.describe()


def run_batch(
    jobs: list[Job],
    executor_factory,
    *,
    force: bool = False,
    progress: bool | None = None,
    window: int | None = None,
    output=None,
    manifest=None,
    device: str | None = None,
    stream=None,
) -> dict:
    """Run a planned batch from start to report, with SIGINT/SIGTERM handling and progress.

    Parameters
    ----------
    jobs : list of Job
    executor_factory : callable
        ``executor_factory(count) -> executor``, as :func:`run_jobs` takes it.
    force : bool
    progress : bool or None
        Draw a progress bar (None: when ``stream`` is a terminal).
    window : int, optional
        Files in flight at once (default: the executor's workers).
    output, manifest, device
        Recorded in the report.
    stream : file, optional
        The progress bar's stream (default: stderr).

    Returns
    -------
    dict
        The report (:func:`build_report`); ``totals.interrupted`` tells a
        stopped run apart, ``totals.signal`` says which signal stopped it.
    """
    t0 = time.perf_counter()
    bar = Progress(len(jobs), stream=stream, bar=progress)
    policy = LogPolicy(bar if bar.bar else None)
    handlers = list(logging.getLogger("clmatcap").handlers)
    for h in handlers:
        h.addFilter(policy)
    timing: dict = {}
    try:
        with Interrupt() as interrupt:
            outcomes, interrupted, description = run_jobs(
                jobs,
                executor_factory,
                force=force,
                progress=bar,
                stop=interrupt.event,
                window=window,
                hurry=lambda: interrupt.hurry,
                timing=timing,
            )
    finally:
        bar.close()
        for h in handlers:
            h.removeFilter(policy)
    return build_report(
        outcomes,
        seconds=time.perf_counter() - t0,
        interrupted=interrupted,
        executor=description,
        output=output,
        manifest=manifest,
        device=device,
        conversion_seconds=timing.get("conversion_seconds"),
        signal=interrupt.signal if interrupted else None,
    )


__all__ = [
    "Source",
    "Job",
    "builtin_sources",
    "Task",
    "Outcome",
    "discover",
    "plan_jobs",
    "up_to_date",
    "sha256_file",
    "remove_stale_temporaries",
    "clean_temporaries",
    "convert_task",
    "InProcessExecutor",
    "ProcessExecutor",
    "DaskExecutor",
    "WorkerLost",
    "make_executor",
    "default_jobs",
    "Progress",
    "run_jobs",
    "run_batch",
    "build_report",
    "summary_table",
    "image_extensions",
    "is_image_name",
    "REPORT_SCHEMA",
    "STAGES",
    "OUTPUT_SUFFIXES",
    "LAYER_SUFFIXES",
]
