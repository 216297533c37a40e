"""The run report of a batch run (schema ``clmatcap.report/1``) and its plain-text summary.

Times: ``totals.seconds`` is the run's wall time; ``conversion_seconds`` the
wall time from the first file handed to a worker to the last one back, which
the conversion rate is taken over; ``stage_seconds`` add up the workers'
stage times (more than the wall time with several workers).  A run that
converted nothing states no rate.
"""

from __future__ import annotations

import collections
import os
import statistics
from dataclasses import dataclass, field

from clmatcap import __version__
from clmatcap.format.sidecar import REPORT_SCHEMA_ID, quality_line

REPORT_SCHEMA = REPORT_SCHEMA_ID
STAGES = ("read", "separate", "estimate", "unwarp", "inpaint", "write", "total")


@dataclass
class Outcome:
    """How one job ended."""

    job: object  # clmatcap.batch.plan.Job
    status: str  # converted, skipped, failed, not_started
    reason: str | None = None
    timings_s: dict | None = None
    components: dict | None = None
    device: str | None = None
    warnings: list = field(default_factory=list)
    quality: dict | None = None  # the sidecar's verdict; None without a sidecar (failed, not started)


def build_report(
    outcomes: list[Outcome],
    *,
    seconds: float,
    interrupted: bool = False,
    executor: dict | None = None,
    output: str | os.PathLike | None = None,
    manifest: str | os.PathLike | None = None,
    device: str | None = None,
    conversion_seconds: float | None = None,
    signal: str | None = None,
) -> dict:
    """The machine-readable report of a run (schema ``clmatcap.report/1``).

    Parameters
    ----------
    outcomes : list of Outcome
    seconds : float
        Wall time of the whole run.
    interrupted : bool
    executor : dict, optional
        ``{"kind": ..., "workers": ...}``.
    output, manifest : path-like, optional
    device : str, optional
        Used when no file was converted in this run (nothing reported a device).
    conversion_seconds : float, optional
        Wall time of the conversions alone (default: ``seconds``): the rate's denominator.
    signal : str, optional
        The signal that stopped the run (``SIGINT``, ``SIGTERM``).

    Returns
    -------
    dict
        ``files`` (one entry per input, in order: ``source``, ``output``,
        ``status``, ``reason``, ``note``, ``timings_s``, ``components``,
        ``device``, ``warnings``, ``quality``) and ``totals`` (``files``,
        ``converted``, ``skipped``, ``failed``, ``not_started``, ``seconds``,
        ``files_per_second``, ``conversion_seconds``, ``converted_per_second``,
        ``stage_seconds``, ``interrupted``, ``signal``, ``suspect``,
        ``degenerate``).  ``files_per_second`` counts the files converted, skipped
        or failed (not those left unstarted) over ``seconds``; ``converted_per_second`` is over
        ``conversion_seconds`` (0 when nothing was converted).  ``suspect`` and
        ``degenerate`` count converted and skipped files alike.
    """
    counts = collections.Counter(o.status for o in outcomes)
    verdicts = collections.Counter(o.quality["verdict"] for o in outcomes if o.quality)
    stage_seconds = {s: 0.0 for s in STAGES}
    devices = sorted({o.device for o in outcomes if o.status == "converted" and o.device})
    files = []
    for o in outcomes:
        if o.status == "converted" and o.timings_s:
            for s in STAGES:
                stage_seconds[s] += float(o.timings_s.get(s, 0.0))
        files.append(
            {
                "source": os.fspath(o.job.source),
                "output": os.fspath(o.job.output),
                "status": o.status,
                "reason": o.reason,
                "note": o.job.note,
                "timings_s": o.timings_s,
                "components": o.components,
                "device": o.device,
                "warnings": o.warnings,
                "quality": o.quality,
            }
        )
    seconds = max(float(seconds), 1e-9)
    busy = max(float(conversion_seconds if conversion_seconds is not None else seconds), 1e-9)
    return {
        "schema": REPORT_SCHEMA,
        "tool": {"name": "clmatcap", "version": __version__},
        "device": "; ".join(devices) if devices else device,
        "executor": executor or {},
        "output": os.fspath(output) if output is not None else None,
        "manifest": os.fspath(manifest) if manifest is not None else None,
        "totals": {
            "files": len(outcomes),
            "converted": counts["converted"],
            "skipped": counts["skipped"],
            "failed": counts["failed"],
            "not_started": counts["not_started"],
            "seconds": round(seconds, 4),
            # Files the run dealt with: those an interruption left unstarted are no part of the rate.
            "files_per_second": round((len(outcomes) - counts["not_started"]) / seconds, 4),
            "conversion_seconds": round(busy, 4) if counts["converted"] else 0.0,
            "converted_per_second": round(counts["converted"] / busy, 4) if counts["converted"] else 0.0,
            "stage_seconds": {s: round(v, 4) for s, v in stage_seconds.items()},
            "interrupted": bool(interrupted),
            "signal": signal,
            "suspect": verdicts["suspect"],
            "degenerate": verdicts["degenerate"],
        },
        "files": files,
    }


def _counts_line(report: dict) -> str:
    """``converted 46 (3 suspect, 2 degenerate), skipped 0, failed 0``: each status with its flagged files."""
    parts = []
    for status in ("converted", "skipped", "failed", "not_started"):
        files = [f for f in report["files"] if f["status"] == status]
        if status == "not_started" and not files:
            continue
        verdicts = collections.Counter((f.get("quality") or {}).get("verdict") for f in files)
        flagged = ", ".join(f"{verdicts[v]} {v}" for v in ("suspect", "degenerate") if verdicts[v])
        parts.append(f"{status.replace('_', ' ')} {len(files)}" + (f" ({flagged})" if flagged else ""))
    return ", ".join(parts)


def summary_table(report: dict) -> str:
    """A plain-text summary of a report: counts, time, rate, median stage times, failures, suspect files.

    The last line counts the files by status, with the suspect and
    degenerate ones of each: ``converted 46 (3 suspect, 2 degenerate), skipped 0, failed 0``.
    """
    t = report["totals"]
    lines = [f"{'status':<12}{'files':>7}"]
    for status in ("converted", "skipped", "failed", "not_started"):
        if t[status] or status in ("converted", "failed"):
            lines.append(f"{status.replace('_', ' '):<12}{t[status]:>7}")
    lines.append(f"{'total':<12}{t['files']:>7}   in {t['seconds']:.2f} s, {_rate(t)}")
    converted = [f for f in report["files"] if f["status"] == "converted" and f["timings_s"]]
    if converted:
        medians = {s: statistics.median(float(f["timings_s"].get(s, 0.0)) for f in converted) for s in STAGES}
        lines.append("median s/file  " + "  ".join(f"{s} {v:.3f}" for s, v in medians.items()))
    if report.get("device"):
        lines.append(f"device       {report['device']}")
    if t["interrupted"]:
        by = f" by {t['signal']}" if t.get("signal") else ""
        lines.append(f"interrupted{by}: rerun the same command to finish the job")
    failed = [f for f in report["files"] if f["status"] == "failed"]
    if failed:
        lines.append("")
        lines.append("failed:")
        width = min(60, max(len(f["source"]) for f in failed))
        for f in failed:
            lines.append(f"  {f['source']:<{width}}  {f['reason']}")
    flagged = [f for f in report["files"] if (f.get("quality") or {}).get("verdict", "ok") != "ok"]
    if flagged:
        lines.append("")
        lines.append("suspect or degenerate:")
        lines.extend(f"  {f['source']}: {quality_line(f['quality'])}" for f in flagged)
    lines.append("")
    lines.append(_counts_line(report))
    return "\n".join(lines)


def _rate(totals: dict) -> str:
    """``3.10 files/s converted`` over the conversions' wall time, or ``nothing converted``."""
    if not totals.get("converted"):
        return "nothing converted"
    rate = totals.get("converted_per_second", 0.0)
    busy = totals.get("conversion_seconds") or totals["seconds"]
    return f"{rate:.2f} files/s converted (over {busy:.2f} s)"


__all__ = ["Outcome", "build_report", "summary_table", "REPORT_SCHEMA", "STAGES"]
