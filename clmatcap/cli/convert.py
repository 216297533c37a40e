"""``clmatcap convert``: plan a batch (inputs, settings, output folder, workers), then run it.

The command only gathers options; :func:`plan_run` turns them into a
:class:`RunPlan` (checking everything that can be checked before work
starts: settings, manifest, output folder, worker count) and
:func:`execute` runs it through :mod:`clmatcap.batch.runner`.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import click

from clmatcap.cli.errors import printable, signal_exit_code
from clmatcap.cli.params import (
    OPTION_NAMES,
    absolute_paths_option,
    check_boxes,
    cl_context,
    decomposition_options,
    given,
    make_settings,
    output_option,
    size_option,
)
from clmatcap.errors import ClmatcapError
from clmatcap.io.images import pixel_budget

log = logging.getLogger(__name__)

#: Memory of a worker before any image (measured: the interpreter, OpenCL, compiled kernels).
WORKER_BASE_BYTES = 200 * 2**20
#: Memory per input pixel of a conversion, an upper bound (measured peak RSS above the base: 445-447
#: bytes per pixel at 1024², 255-331 at 2048², 280 at 3072² and 4096²).
WORKER_BYTES_PER_PIXEL = 450

SETTING_OPTIONS = (
    "opening",
    "paraboloid_size",
    "colorspace",
    "separate",
    "disk",
    "rois_low",
    "rois_high",
    "signal",
    "signal_low",
    "signal_high",
    "rim_band",
    "working_space",
    "denoise",
)


class OutputError(ClmatcapError):
    """The output folder cannot be created or written; exit status 1."""


@dataclass
class RunPlan:
    """A batch ready to run: the jobs, where they go, and how many workers."""

    jobs: list
    outdir: Path
    jobs_count: int | None
    manifest: object | None = None
    sources: list = field(default_factory=list)


def worker_memory_bytes(max_pixels: int) -> int:
    """The most memory one worker needs for an input of ``max_pixels`` pixels (measured model)."""
    return WORKER_BASE_BYTES + WORKER_BYTES_PER_PIXEL * int(max_pixels)


def _available_memory() -> int | None:
    """MemAvailable from /proc/meminfo, bytes (None where there is no such file)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def cap_jobs(requested: int | None, *, scheduler: str | None) -> int | None:
    """The worker count: at most the cores, and no more workers than memory holds at the pixel budget.

    With a scheduler, ``--jobs`` counts files in flight on the cluster and is left alone.
    A request above the cap is lowered with a warning that says why.
    """
    if scheduler is not None:
        return requested
    from clmatcap.batch.runner import default_jobs

    cores = default_jobs()
    per_worker = worker_memory_bytes(pixel_budget())
    available = _available_memory()
    by_memory = max(1, available // per_worker) if available else cores
    cap = max(1, min(cores, by_memory))
    if requested is not None and requested > cap:
        why = f"{cores} usable cores"
        if by_memory < cores:
            why = f"{available / 2**30:.1f} GiB available at {per_worker / 2**30:.1f} GiB per worker"
        log.warning("--jobs %d: capped at %d (%s)", requested, cap, why)
        return cap
    return requested if requested is not None else (cap if cap < cores else None)


def check_output_folder(outdir: Path) -> None:
    """Create the output folder and prove it writable, before any work: one line when it is not."""
    try:
        Path(outdir).mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".clmatcap-probe-", dir=outdir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        from clmatcap.errors import os_error_reason

        raise OutputError(f"{outdir}: output folder is not writable: {os_error_reason(exc)}") from None


def _builtin_sources(outdir: Path, names):
    """clmatcap's generated MatCaps, kept in OUTDIR/.sources so that reruns can skip them."""
    from clmatcap.batch.runner import builtin_sources

    try:
        return builtin_sources(Path(outdir) / ".sources", names)
    except ValueError as exc:  # an unknown name in a manifest's `builtin`
        raise click.UsageError(str(exc)) from exc


def _base_settings(click_ctx, values: dict, job_file):
    """The run's settings: the manifest's defaults, then the options given on the command line."""
    if job_file is None:
        return make_settings(values, option_names=OPTION_NAMES)
    explicit = {k: v for k, v in values.items() if given(click_ctx, k)}
    return make_settings({**job_file.defaults, **explicit}, option_names=OPTION_NAMES)


def _sources(inputs, outdir: Path, job_file) -> list:
    from clmatcap.batch.runner import discover

    if job_file is not None:
        sources = discover([p for p, _ in job_file.inputs], outdir=outdir, exclude=job_file.excluded)
        if job_file.builtin:
            names = None if job_file.builtin is True else job_file.builtin
            sources = _builtin_sources(outdir, names) + sources
    elif inputs:
        sources = discover(inputs, outdir=outdir)
    else:
        log.info("no input given: converting the built-in demo MatCap")
        sources = _builtin_sources(outdir, ["demo"])
    if not sources:
        log.warning("no input files found")
    return sources


def plan_run(click_ctx, inputs, outdir, manifest, values: dict, *, keep_layers: bool, jobs, scheduler):
    """Check the request and plan its jobs (no conversion yet).

    Raises
    ------
    click.UsageError, ManifestError, SettingsError
        The request is wrong (exit status 2).
    OutputError
        The output folder cannot be written (exit status 1).
    """
    from clmatcap.batch.manifest import load_manifest
    from clmatcap.batch.runner import plan_jobs

    if manifest is not None and inputs:
        raise click.UsageError("give INPUTS or --manifest, not both")
    job_file = load_manifest(manifest) if manifest is not None else None
    if job_file is not None:
        outdir = outdir if outdir is not None else job_file.output
        if outdir is None:
            raise click.UsageError(f"{manifest} names no output folder: give -o/--output")
        keep_layers = keep_layers if given(click_ctx, "keep_layers") else job_file.keep_layers
    elif outdir is None:
        raise click.UsageError("Missing option '-o' / '--output'.")
    base = _base_settings(click_ctx, values, job_file)
    jobs = cap_jobs(jobs, scheduler=scheduler)
    check_output_folder(outdir)
    sources = _sources(inputs, Path(outdir), job_file)

    def settings_for(path):
        return (base, False, None) if job_file is None else job_file.settings_for(path, base)

    planned = plan_jobs(sources, outdir, settings_for)
    for job in planned:
        job.keep_layers = keep_layers
    if job_file is not None:
        for rule in job_file.unused_rules([s.path for s in sources]):
            log.warning(
                "%s:%s: [[file]] path %s matches no input", job_file.path, rule.line, ", ".join(rule.patterns)
            )
    return RunPlan(jobs=planned, outdir=Path(outdir), jobs_count=jobs, manifest=job_file, sources=sources)


def execute(click_ctx, plan: RunPlan, *, force: bool, scheduler, quiet: bool) -> dict:
    """Run a plan on local workers or a Dask cluster and return the run report."""
    from clmatcap.batch.runner import make_executor, run_batch

    device = click_ctx.obj["device"]
    device_label = None
    if scheduler is None:
        from clmatcap.opencl.device import find_device

        found = find_device(device)  # fail here, once, rather than in every worker
        device_label = f"{found.name.strip()} ({found.platform.name.strip()})"

    def executor_factory(count):
        return make_executor(jobs=plan.jobs_count, scheduler=scheduler, device=device, todo=count)

    return run_batch(
        plan.jobs,
        executor_factory,
        force=force,
        progress=False if quiet else None,
        window=plan.jobs_count if scheduler else None,
        output=plan.outdir,
        manifest=plan.manifest.path if plan.manifest else None,
        device=device_label,
    )


def write_reports(
    click_ctx, report: dict, plan: RunPlan, *, report_path, report_html, as_json, quiet, absolute_paths=False
):
    """The JSON report file, the JSON or summary on stdout, and the HTML report, as asked.

    The HTML report cuts absolute paths to file names unless ``absolute_paths``.
    """
    from clmatcap.batch.runner import summary_table

    if report_path is not None:
        from clmatcap.format.sidecar import write_json_atomic

        try:
            report_path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(report_path, report)
        except OSError as exc:
            from clmatcap.errors import os_error_reason

            raise OutputError(f"{report_path}: cannot write the report: {os_error_reason(exc)}") from None
    if as_json:
        click.echo(json.dumps(report, indent=2))
    elif not quiet:
        click.echo(summary_table(_printable(report)))
    if report_html is not None:
        from clmatcap.export.report import write_html_report

        write_html_report(
            cl_context(click_ctx),
            plan.outdir,
            report_html,
            run_reports=[report_path] if report_path is not None else [report],
            absolute_paths=absolute_paths,
        )


def _printable(report: dict) -> dict:
    """The report with control characters in file names and reasons escaped: one line per file."""
    files = [
        {**f, **{k: printable(f[k]) for k in ("source", "reason") if isinstance(f.get(k), str)}}
        for f in report.get("files", [])
    ]
    return {**report, "files": files}


def _exit_now(code: int) -> None:
    """End the process with ``code`` at once, its report written and its streams flushed.

    After SIGTERM the run has terminated its workers and written its report; a
    service manager waits only seconds before SIGKILL.  The interpreter's own
    exit joins the process pool's threads, which once hung after terminated
    workers (a CI run): nothing is left for it to do.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


@click.command()
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@output_option(
    "Folder for NAME.low.exr, NAME.high.exr and NAME.json.  Input folders are mirrored "
    "below it.  Required unless the manifest names one (then this overrides it).",
    folder=True,
    required=False,
    dest="outdir",
)
@decomposition_options
@size_option(
    8192, "Paraboloid half size S (maps are 2S × S).  Default: the disk's diameter.", dest="paraboloid_size"
)
@click.option(
    "--keep-layers",
    is_flag=True,
    help="Also write the MatCap-space components (NAME.low.matcap.exr, NAME.low.balanced.exr, ...).",
)
@click.option(
    "-m",
    "--manifest",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="A TOML job (see manifests/): inputs, output folder, defaults, per-file overrides.  "
    "Options given here override its defaults.",
)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(1, 1024),
    default=None,
    help="Worker processes, each with its own OpenCL context (default: the cores; 1 converts in "
    "this process); capped at the cores and at what memory holds at the pixel budget.  With "
    "--scheduler: files in flight (default: the cluster's threads).",
)
@click.option("--force", is_flag=True, help="Convert even files whose outputs are current.")
@click.option(
    "--scheduler",
    metavar="tcp://HOST:PORT",
    default=None,
    help="Run on a Dask distributed cluster (pip install 'clmatcap[dask]'); the workers must "
    "see the same paths.",
)
@click.option(
    "--report",
    "report_path",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write the run's report (JSON: per-file status, stage timings, ν and µ, totals) here.",
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the report as JSON on stdout instead of the summary."
)
@click.option("-q", "--quiet", is_flag=True, help="As `clmatcap -q`: only warnings and errors.")
@click.option(
    "--report-html",
    "report_html",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="After the run, write the HTML library report of OUTDIR here (as `clmatcap report`).",
)
@absolute_paths_option
@click.pass_context
def convert(click_ctx, inputs, outdir, manifest, keep_layers, jobs, force, scheduler, **options):
    """Decompose MatCap files into EXR pairs and JSON sidecars.

    INPUTS are files, folders (walked recursively for every image format
    OpenImageIO reads) or globs.  Files whose outputs are current (same
    source hash, tool version and settings) are skipped, so an interrupted
    run is finished by running it again.  Exit status: 0 when every file was
    converted or skipped, 1 when some failed, 2 on a usage error, 130 when
    interrupted (Ctrl-C), 143 when stopped by SIGTERM.

    With no INPUTS, converts clmatcap's built-in generated MatCap.
    """
    quiet = options.pop("quiet") or click_ctx.obj.get("quiet", False)
    if quiet:
        logging.getLogger("clmatcap").setLevel(logging.WARNING)
    outputs = {k: options.pop(k) for k in ("report_path", "report_html", "as_json", "absolute_paths")}
    values = {k: options[k] for k in SETTING_OPTIONS}
    values["rois_low"] = check_boxes(values["rois_low"], "--roi-low")
    values["rois_high"] = check_boxes(values["rois_high"], "--roi-high")
    plan = plan_run(
        click_ctx, inputs, outdir, manifest, values, keep_layers=keep_layers, jobs=jobs, scheduler=scheduler
    )
    try:
        report = execute(click_ctx, plan, force=force, scheduler=scheduler, quiet=quiet)
    except KeyboardInterrupt:  # a second Ctrl-C: no report, but the outputs written are whole
        click.echo("clmatcap: aborted; rerun the same command to finish the job", err=True)
        click_ctx.exit(130)
    write_reports(click_ctx, report, plan, quiet=quiet, **outputs)
    totals = report["totals"]
    if totals["interrupted"]:
        from clmatcap.batch.progress import received

        code = signal_exit_code(totals.get("signal"))
        if totals.get("signal") == "SIGTERM" and received("SIGTERM"):
            _exit_now(code)
        click_ctx.exit(code)
    if totals["failed"]:
        click_ctx.exit(1)
