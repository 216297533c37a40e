"""Batch work: finding MatCaps, planning their outputs, running the
conversions in parallel, and the run report; manifests describe a job.

Modules: :mod:`~clmatcap.batch.discover`, :mod:`~clmatcap.batch.plan`,
:mod:`~clmatcap.batch.worker`, :mod:`~clmatcap.batch.executors`,
:mod:`~clmatcap.batch.progress`, :mod:`~clmatcap.batch.report`,
:mod:`~clmatcap.batch.runner` (runs them) and :mod:`~clmatcap.batch.manifest`.
The names below are importable from ``clmatcap.batch`` itself; they are
loaded on first use, so that importing the manifest reader stays light.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "discover": "discover",
    "builtin_sources": "discover",
    "image_extensions": "discover",
    "is_image_name": "discover",
    "Source": "discover",
    "Job": "plan",
    "plan_jobs": "plan",
    "up_to_date": "plan",
    "remove_stale_temporaries": "plan",
    "clean_temporaries": "plan",
    "Task": "worker",
    "convert_task": "worker",
    "InProcessExecutor": "executors",
    "ProcessExecutor": "executors",
    "DaskExecutor": "executors",
    "WorkerLost": "executors",
    "make_executor": "executors",
    "default_jobs": "executors",
    "Progress": "progress",
    "Outcome": "report",
    "build_report": "report",
    "summary_table": "report",
    "REPORT_SCHEMA": "report",
    "run_jobs": "runner",
    "run_batch": "runner",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
