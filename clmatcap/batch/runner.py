"""Batch conversion: find MatCaps, name their outputs, convert them in parallel, report.

The stages of a batch run (``clmatcap convert``):

1. **Discovery** (:func:`discover`).  Folders are walked recursively and
   every file whose extension OpenImageIO reads (case-insensitive) is taken;
   hidden files and folders, the output folder and clmatcap's own outputs are
   left out.  Globs are expanded; a file named explicitly is always tried,
   whatever its extension.
2. **Naming** (:func:`plan_jobs`).  The output tree mirrors the input tree:
   ``ROOT/a/b/gold.png`` → ``OUTDIR/a/b/gold.{low.exr,high.exr,json}``, where
   ROOT is the folder given (or a glob's wildcard-free leading folder); a
   file given by name goes to the top of OUTDIR.  Inputs that would share
   outputs (``gold.png`` and ``gold.jpg``; names are compared
   case-insensitively, so the outputs are safe on any file system) are
   renamed deterministically: each gets its extension appended (``gold_png``,
   ``gold_jpg``), then ``_2``, ``_3``… in sorted order if that still clashes;
   each rename is logged and noted in the report.
3. **Skipping** (:func:`up_to_date`).  A file whose three outputs exist and
   whose sidecar records the same source sha256, tool version and settings
   is skipped (``force=True`` redoes it).
4. **Conversion** by an executor: in the main process (one job), a pool of
   spawned worker processes (:class:`ProcessExecutor`; each makes its OpenCL
   context and compiles its programs once and keeps them), or a Dask
   cluster (:class:`DaskExecutor`).  All run the same :func:`convert_task`,
   so the outputs and the report do not depend on the executor.
5. **Report** (:func:`build_report`, :func:`summary_table`), with each
   file's quality verdict (ok, suspect, degenerate) from its sidecar —
   skipped files' too — and one log line per suspect or degenerate file.

Safety: every output is written under a temporary name and renamed, the
sidecar last, so a killed run leaves complete files or none; temporary files
a killed run left behind are removed by the next run.  Worker processes die
with the main process (``PR_SET_PDEATHSIG`` on Linux) and ignore SIGINT: on
SIGINT the run stops submitting, lets the files in flight finish and reports
(the caller exits 130); a second SIGINT aborts at once.  A file that fails —
or crashes its worker — is reported and the batch goes on.
"""

from __future__ import annotations

import collections
import concurrent.futures
import ctypes
import functools
import hashlib
import json
import logging
import logging.handlers
import math
import multiprocessing
import os
import re
import signal
import statistics
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from clmatcap import __version__
from clmatcap.batch.manifest import has_glob, normalise
from clmatcap.errors import ClmatcapError
from clmatcap.format.sidecar import normal_quality, quality_line, quality_of

log = logging.getLogger(__name__)

REPORT_SCHEMA = "clmatcap.report/1"
#: The files one conversion writes (the sidecar last).
OUTPUT_SUFFIXES = (".low.exr", ".high.exr", ".json")
#: The extra files of ``keep_layers``.
LAYER_SUFFIXES = (".low.matcap.exr", ".low.balanced.exr", ".high.matcap.exr", ".high.balanced.exr")
STAGES = ("read", "separate", "estimate", "unwarp", "inpaint", "write", "total")
#: OpenImageIO pseudo formats that are not image files.
_NOT_FILES = {"null", "nul", "term"}
#: Temporary names of images.write_exr (.NAME.hex.tmp.SUFFIX) and sidecar.write_json_atomic (.NAME.hex.tmp).
_TEMPORARY = re.compile(r"^\.(?P<base>.+)\.[0-9a-f]{8}\.tmp(?P<suffix>\.[A-Za-z0-9]+)?$")
_OUR_OUTPUT = re.compile(r"^(?P<stem>.+)\.(?:low|high)(?:\.matcap|\.balanced)?\.exr$", re.IGNORECASE)


# ----------------------------------------------------------------------------- discovery


@functools.lru_cache(maxsize=1)
def image_extensions() -> frozenset[str]:
    """Lower-case file extensions (no dot) of every format this OpenImageIO reads.

    From OpenImageIO's global attribute ``extension_list``
    (``"openexr:exr,sxr;tiff:tif,tiff;..."``), without its pseudo formats
    (``null``, ``term``).
    """
    import OpenImageIO as oiio

    found = set()
    for entry in oiio.get_string_attribute("extension_list").split(";"):
        fmt, _, extensions = entry.partition(":")
        if fmt.strip().lower() in _NOT_FILES:
            continue
        found.update(e.strip().lower() for e in extensions.split(",") if e.strip())
    return frozenset(found - _NOT_FILES)


def is_image_name(name: str) -> bool:
    """Whether a file name has an extension OpenImageIO reads (case-insensitive)."""
    suffix = Path(name).suffix
    return bool(suffix) and suffix[1:].lower() in image_extensions()


@dataclass(frozen=True)
class Source:
    """One input file and where its outputs go relative to the output folder.

    Attributes
    ----------
    path : pathlib.Path
        The file, as found (relative paths stay relative, for display).
    subdir : pathlib.Path
        Its folder relative to the output folder (``.`` for the top).
    exists : bool
        False for a path named explicitly that does not exist (reported as failed).
    error : str or None
        Set (with ``exists=False``) for a folder discovery could not read:
        the reason its job fails with, e.g. ``cannot read folder: permission denied``.
    """

    path: Path
    subdir: Path = Path(".")
    exists: bool = True
    #: Why discovery could not use this path (a folder it cannot read); the job then fails with it.
    error: str | None = None


def _glob_root(pattern: str) -> Path:
    """The leading folders of a glob that hold no wildcard."""
    parts = Path(pattern).parts
    fixed = []
    for part in parts[:-1]:
        if has_glob(part):
            break
        fixed.append(part)
    return Path(*fixed) if fixed else Path(".")


def _is_our_output(name: str, names) -> bool:
    """Whether ``name`` is a clmatcap output (``STEM.low.exr``...) with its ``STEM.json`` in ``names``."""
    m = _OUR_OUTPUT.match(name)
    return bool(m) and f"{m.group('stem')}.json" in names


def _inside(path: str | os.PathLike, folders: set[str]) -> bool:
    text = normalise(path)
    return any(text == f or text.startswith(f.rstrip("/") + "/") for f in folders)


def _read_error(exc: OSError) -> str:
    """``cannot read folder: permission denied``: one line for a folder listing that failed."""
    why = (
        "permission denied"
        if isinstance(exc, PermissionError)
        else (exc.strerror or type(exc).__name__).lower()
    )
    return f"cannot read folder: {why}"


def _walk(root: Path, skip_dirs: set[str], errors: list | None = None) -> list[Path]:
    """Image files below ``root``, in sorted order, without hidden entries or our outputs.

    Symlinked folders are not followed (``os.walk``'s default), and a folder
    whose resolved path was already walked is not walked again (a bind mount
    or a symlinked root could otherwise loop).  A folder that cannot be
    listed is appended to ``errors`` as ``(path, reason)`` instead of being
    skipped silently, so the run reports it as failed.
    """
    found = []
    visited: set[str] = set()

    def failed(exc: OSError) -> None:
        if errors is not None:
            errors.append((Path(exc.filename if exc.filename is not None else root), _read_error(exc)))

    for folder, dirs, files in os.walk(root, onerror=failed):
        real = os.path.realpath(folder)
        if real in visited:
            dirs[:] = []
            continue
        visited.add(real)
        dirs[:] = sorted(
            d for d in dirs if not d.startswith(".") and normalise(os.path.join(folder, d)) not in skip_dirs
        )
        names = set(files)
        for name in sorted(files):
            if name.startswith("."):
                continue
            if not is_image_name(name):
                continue
            if _is_our_output(name, names):
                log.debug("%s: a clmatcap output, not an input", os.path.join(folder, name))
                continue
            found.append(Path(folder) / name)
    return found


def _listdir(folder: str, errors: list) -> list:
    """``os.scandir`` entries of a folder, sorted by name; a failure is recorded in ``errors``."""
    try:
        with os.scandir(folder or ".") as it:
            return sorted(it, key=lambda e: e.name)
    except (FileNotFoundError, NotADirectoryError):
        return []
    except OSError as exc:
        errors.append((Path(folder or "."), _read_error(exc)))
        return []


def _recursive_dirs(base: str, errors: list) -> list[str]:
    """``base`` and every non-hidden folder below it, as ``**`` matches them.

    Unlike :func:`glob.glob`, symlinked folders are not followed (two
    symlinks to ``.`` made glob's ``**`` run for ever), and each resolved
    folder is visited once.
    """
    out, stack, visited = [], [base], set()
    while stack:
        folder = stack.pop()
        real = os.path.realpath(folder or ".")
        if real in visited:
            continue
        visited.add(real)
        out.append(folder)
        subs = []
        for entry in _listdir(folder, errors):
            try:
                if entry.name.startswith(".") or not entry.is_dir(follow_symlinks=False):
                    continue
            except OSError:
                continue
            subs.append(os.path.join(folder, entry.name))
        stack.extend(reversed(subs))
    return out


def _expand_glob(pattern: str, errors: list) -> list[str]:
    """The paths matching a glob, as :func:`glob.glob` with ``recursive=True`` gives them.

    Component by component: a wildcard-free part (``..`` included) is joined
    as it is, ``*``/``?``/``[...]`` match names in the folder (hidden ones
    only when the part starts with ``.``), ``**`` matches the folder and
    every folder below it without following symlinked folders.  Folders that
    cannot be listed go to ``errors`` as ``(path, reason)``.
    """
    import fnmatch

    path = Path(pattern)
    parts = list(path.parts[1:] if path.anchor else path.parts)
    current = [path.anchor]  # "" for a relative pattern: os.path.join("", name) is name
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        found: list[str] = []
        for base in current:
            if part == "**":
                dirs = _recursive_dirs(base, errors)
                found.extend(dirs)
                if last:  # a trailing ** also matches the files below
                    for d in dirs:
                        found.extend(
                            os.path.join(d, e.name)
                            for e in _listdir(d, errors)
                            if not e.name.startswith(".") and not e.is_dir()
                        )
            elif not has_glob(part):
                candidate = os.path.join(base, part)
                if os.path.lexists(candidate):
                    found.append(candidate)
            else:
                found.extend(
                    os.path.join(base, e.name)
                    for e in _listdir(base, errors)
                    if (part.startswith(".") or not e.name.startswith("."))
                    and fnmatch.fnmatchcase(e.name, part)
                )
        # Only folders can hold the next part (a symlinked folder named by * is still taken, as glob does:
        # one level, no recursion, so no loop).
        current = found if last else [f for f in found if os.path.isdir(f or ".")]
    return sorted(set(f or "." for f in current))


def _mirror_dir(file: str | os.PathLike, root: str | os.PathLike) -> Path:
    """Where ``file``'s outputs go below the output folder: its folder relative to ``root``.

    Both are normalised first (absolute, ``..`` resolved), so a glob such as
    ``lib/*/../../x/*.exr`` cannot produce a relative path that climbs out of
    the output folder.  A file not below ``root`` goes to the top of the output
    folder (``.``): never outside it.
    """
    parent = os.path.normpath(os.path.abspath(os.path.dirname(os.fspath(file))))
    top = os.path.normpath(os.path.abspath(root))
    try:
        rel = os.path.relpath(parent, top)
    except ValueError:  # another drive (Windows)
        return Path(".")
    if rel == os.curdir:
        return Path(".")
    if os.path.isabs(rel) or rel == os.pardir or rel.startswith(os.pardir + os.sep):
        log.debug("%s: not below %s; its outputs go to the top of the output folder", file, root)
        return Path(".")
    return Path(rel)


def _display_path(match: str) -> Path:
    """A glob match, normalised (``a/b/../c`` -> ``a/c``) when that names the same file."""
    norm = os.path.normpath(match)
    try:
        return Path(norm) if norm == match or os.path.samefile(norm, match) else Path(match)
    except OSError:
        return Path(match)


def discover(
    inputs, *, base: str | os.PathLike | None = None, outdir: str | os.PathLike | None = None, exclude=None
) -> list[Source]:
    """Expand files, folders and globs into input files.

    Parameters
    ----------
    inputs : iterable of str or path-like
        Files (always taken), folders (walked recursively, image extensions
        only) and globs (``**`` for any depth; image extensions only).
    base : path-like, optional, keyword-only
        Folder that relative inputs are relative to (a manifest's); default:
        the working directory.
    outdir : path-like, optional
        The output folder: never walked into.
    exclude : callable, optional
        ``exclude(path) -> bool`` for files to leave out.

    Returns
    -------
    list of Source
        In input order, each folder's files sorted; a file reached twice is
        kept once.  Missing explicit paths come back with ``exists=False``, and
        so do folders that cannot be read (with ``error`` set).  Symlinked
        folders are not followed by folder walks or ``**``.
    """

    skip_dirs = {normalise(outdir)} if outdir is not None else set()
    sources: list[Source] = []
    seen: set[str] = set()

    def add(src: Source) -> None:
        key = os.path.realpath(src.path) if src.exists else normalise(src.path)
        if key in seen:
            log.debug("%s: given more than once; converted once", src.path)
            return
        if src.exists and exclude is not None and exclude(src.path):
            log.debug("%s: excluded", src.path)
            return
        seen.add(key)
        sources.append(src)

    for item in inputs:
        text = os.fspath(item)
        path = Path(text)
        if base is not None and not path.is_absolute():
            path = Path(base) / path
        errors: list[tuple[Path, str]] = []
        if has_glob(text) and not path.exists():
            # Our own expansion, not glob.glob: its ** follows symlinked folders (loops ran for ever).
            # Matches are normalised, so that `..` after a wildcard leaves no `..` in them.
            matches = [_display_path(m) for m in _expand_glob(os.fspath(path), errors)]
            root = _glob_root(os.fspath(path))
            files = [
                m
                for m in matches
                if m.is_file()
                and not m.name.startswith(".")
                and is_image_name(m.name)
                and not _inside(m, skip_dirs)
                and not _is_our_output(m.name, {p.name for p in m.parent.glob("*.json")})
            ]
            dirs = [m for m in matches if m.is_dir() and not _inside(m, skip_dirs)]
            if not files and not dirs and not errors:
                log.warning("%s: matches no image file", text)
            for f in files:
                add(Source(f, _mirror_dir(f, root)))
            for d in dirs:
                for f in _walk(d, skip_dirs, errors):
                    add(Source(f, _mirror_dir(f, root)))
        elif path.is_dir():
            files = _walk(path, skip_dirs, errors)
            if not files and not errors:
                log.warning("%s: holds no image file", text)
            for f in files:
                add(Source(f, _mirror_dir(f, path)))
        elif path.exists():
            add(Source(path, Path(".")))
        else:
            add(Source(path, Path("."), exists=False))
        # Folders that could not be listed fail as inputs of their own (a run that silently skipped
        # them reported "0 failed"); a folder met twice is reported once, by add().
        for folder, reason in errors:
            log.warning("%s: %s", folder, reason)
            add(Source(folder, Path("."), exists=False, error=reason))
    return sources


def _same_image(a: Path, b: Path) -> bool:
    """Same pixels and header attributes, ignoring the DateTime OpenImageIO stamps on every write."""
    from clmatcap.io.images import read_exr

    try:
        (pa, xa), (pb, xb) = read_exr(a), read_exr(b)
    except (ClmatcapError, OSError):
        return False
    xa.pop("DateTime", None)
    xb.pop("DateTime", None)
    return pa.shape == pb.shape and bool((pa == pb).all()) and xa == xb


def builtin_sources(folder: str | os.PathLike, names=None) -> list[Source]:
    """clmatcap's built-in generated MatCaps as input files in ``folder``.

    They are generated afresh (:func:`clmatcap.validation.samples.write_builtin_samples`)
    but an existing file with the same pixels and attributes is kept, so its
    bytes — and the sha256 its outputs' sidecars record — stay the same and a
    rerun skips it.

    Parameters
    ----------
    folder : path-like
        Where the generated EXRs live (``OUTDIR/.sources`` for ``convert``).
    names : list of str, optional
        Which ones (default: all).

    Raises
    ------
    ValueError
        An unknown name.
    """
    import shutil
    import tempfile

    from clmatcap.validation.samples import write_builtin_samples

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".new-", dir=folder))
    try:
        sources = []
        for fresh in write_builtin_samples(scratch, names=names):
            target = folder / fresh.name
            if not (target.is_file() and _same_image(fresh, target)):
                os.replace(fresh, target)
            sources.append(Source(target))
        return sources
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


# ----------------------------------------------------------------------------- jobs


@dataclass
class Job:
    """One input file to convert, with its output name and settings.

    Attributes
    ----------
    index : int
        Position in the report.
    source : pathlib.Path
        The input (as found, for display).
    outdir : pathlib.Path
        Folder of its outputs.
    stem : str
        Its outputs are ``stem.low.exr``, ``stem.high.exr``, ``stem.json``.
    settings : clmatcap.decompose.pipeline.Settings
    keep_layers : bool
    skip_reason : str or None
        Set when a manifest says ``skip = true``.
    note : str or None
        A rename after a name clash.
    exists : bool
        False when the input path does not exist.
    error : str or None
        Why it fails without being tried (a folder discovery could not read);
        None means "no such file or directory" when ``exists`` is False.
    """

    index: int
    source: Path
    outdir: Path
    stem: str
    settings: object
    keep_layers: bool = False
    skip_reason: str | None = None
    note: str | None = None
    exists: bool = True
    attempts: int = 0
    error: str | None = None

    @property
    def output(self) -> Path:
        """The outputs' common prefix, ``outdir/stem``."""
        return self.outdir / self.stem

    def output_names(self) -> list[str]:
        suffixes = OUTPUT_SUFFIXES + (LAYER_SUFFIXES if self.keep_layers else ())
        return [self.stem + s for s in suffixes]

    def sidecar_path(self) -> Path:
        return self.outdir / f"{self.stem}.json"

    def task(self, device: str | None) -> Task:
        return Task(
            index=self.index,
            source=os.path.abspath(self.source),
            outdir=os.path.abspath(self.outdir),
            stem=self.stem,
            settings=self.settings,
            keep_layers=self.keep_layers,
            device=device,
        )


def plan_jobs(sources, outdir: str | os.PathLike, settings_for) -> list[Job]:
    """Give every source its output folder and a unique output name.

    Parameters
    ----------
    sources : list of Source
    outdir : path-like
        The output folder; each source's outputs go in ``outdir / source.subdir``.
    settings_for : callable
        ``settings_for(path) -> (Settings, skip: bool, note: str | None)``.

    Returns
    -------
    list of Job
        Sorted by output folder and name, so the plan does not depend on the
        order of the inputs.  Name clashes (same folder and stem, compared
        case-insensitively) are resolved as the module docstring says and
        logged.
    """
    outdir = Path(outdir)
    entries = []
    for src in sources:
        sub = Path(src.subdir)
        entries.append(
            (
                sub.as_posix().casefold(),
                src.path.stem.casefold(),
                src.path.stem,
                src.path.suffix.casefold(),
                os.fspath(src.path),
                src,
            )
        )
    entries.sort(key=lambda e: e[:5])

    groups: dict[tuple[str, str], list] = collections.defaultdict(list)
    for e in entries:
        if (
            getattr(e[5], "error", None) is not None
        ):  # an unreadable folder writes nothing: it must not rename real inputs
            continue
        groups[(e[0], e[1])].append(e)
    taken: dict[str, set[str]] = collections.defaultdict(set)
    for (folder, stem_cf), members in groups.items():
        if len(members) == 1:
            taken[folder].add(stem_cf)

    names: dict[int, tuple[str, str | None]] = {}
    for (folder, stem_cf), members in groups.items():
        if len(members) == 1:
            names[id(members[0][5])] = (members[0][2], None)
            continue
        chosen = []
        for e in members:
            ext = e[5].path.suffix.lstrip(".").lower() or "noext"
            candidate = f"{e[2]}_{ext}"
            k = 2
            while candidate.casefold() in taken[folder]:
                candidate = f"{e[2]}_{ext}_{k}"
                k += 1
            taken[folder].add(candidate.casefold())
            chosen.append(candidate)
        others = ", ".join(os.fspath(e[5].path) for e in members)
        for e, name in zip(members, chosen):
            note = f"name clash with {len(members) - 1} other input(s) ({others}): outputs named {name}"
            names[id(e[5])] = (name, note)
        log.warning(
            "name clash in %s: %s -> %s",
            outdir / members[0][5].subdir,
            ", ".join(e[5].path.name for e in members),
            ", ".join(chosen),
        )

    jobs = []
    for e in entries:
        src = e[5]
        stem, note = names.get(id(src), (src.path.name, None))
        settings, skip, skip_note = settings_for(src.path)
        sub = Path(src.subdir)
        if sub.is_absolute() or os.pardir in sub.parts:  # never write outside outdir, whoever made the Source
            log.debug("%s: subfolder %s is not below the output folder; using its top", src.path, sub)
            sub = Path(".")
        folder = outdir / sub if os.fspath(sub) != "." else outdir
        jobs.append(
            Job(
                index=len(jobs),
                source=src.path,
                outdir=folder,
                stem=stem,
                settings=settings,
                skip_reason=skip_note if skip else None,
                note=note,
                exists=src.exists,
                error=getattr(src, "error", None),
            )
        )
    return jobs


def sha256_file(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes (as the sidecar's ``source.sha256`` records it)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _json_normal(value):
    return json.loads(json.dumps(value))


def up_to_date(job: Job) -> dict | None:
    """The existing sidecar when ``job``'s outputs are complete and current, else None.

    Current means: every output file exists and the sidecar records the
    source's sha256, this clmatcap version and the same settings.
    """
    if not job.exists:
        return None
    for name in job.output_names():
        if not (job.outdir / name).is_file():
            return None
    try:
        sidecar = json.loads(job.sidecar_path().read_text(encoding="utf-8"))
        recorded = (sidecar["source"]["sha256"], sidecar["tool"]["version"], sidecar["settings"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        digest = sha256_file(job.source)
    except OSError:
        return None
    if recorded != (digest, __version__, _json_normal(job.settings.as_dict())):
        return None
    return sidecar


def remove_stale_temporaries(jobs) -> int:
    """Delete the temporary files that a killed run left beside these jobs' outputs.

    Only names that the atomic writers use for one of these jobs' outputs
    (``.NAME.<8 hex>.tmp[.SUFFIX]``) are touched.  Returns how many were removed.
    """
    wanted: dict[Path, set[str]] = collections.defaultdict(set)
    for job in jobs:
        wanted[Path(job.outdir)].update(job.output_names())
    removed = 0
    for folder, names in wanted.items():
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            m = _TEMPORARY.match(entry.name)
            if not m or not entry.is_file(follow_symlinks=False):
                continue
            original = m.group("base") + (m.group("suffix") or "")
            if original in names:
                try:
                    os.unlink(entry.path)
                    removed += 1
                except OSError as exc:
                    log.warning("%s: cannot remove a stale temporary file: %s", entry.path, exc)
    if removed:
        log.info("removed %d temporary file(s) left by an interrupted run", removed)
    return removed


# ----------------------------------------------------------------------------- worker side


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


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _components(sidecar: dict) -> dict:
    out = {}
    for name in ("low", "high"):
        c = sidecar.get("components", {}).get(name, {})
        out[name] = {"nu": c.get("nu"), "mu": c.get("mu"), "base_color": c.get("base_color")}
    return out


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
                reason = _one_line(exc)
                prefix = f"{task.source}: "
                return {
                    "status": "failed",
                    "reason": reason[len(prefix) :] if reason.startswith(prefix) else reason,
                }
            except Exception as exc:  # noqa: BLE001 - one bad file never stops the batch
                if attempt == 1 and "BUILD_PROGRAM_FAILURE" in str(exc):
                    # PoCL compiles with LLVM in this process, and LLVM deletes its temporary
                    # files on SIGINT: a Ctrl-C during a build fails it once; build again.
                    log.debug("%s: OpenCL build failed, trying once more: %s", task.source, _one_line(exc))
                    continue
                log.debug("%s: %s", task.source, traceback.format_exc())
                return {
                    "status": "failed",
                    "reason": _one_line(f"internal error: {type(exc).__name__}: {exc}"),
                }
    return {
        "status": "converted",
        "reason": None,
        "timings_s": sidecar["timings_s"],
        "components": _components(sidecar),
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


def _init_worker(parent: int, level: int, queue, threads: int | None) -> None:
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


# ----------------------------------------------------------------------------- executors


class WorkerLost(Exception):
    """The process converting a file died (crash, kill) before returning."""


class InProcessExecutor:
    """Converts in the calling process, one file at a time (``--jobs 1``)."""

    kind = "in-process"

    def __init__(self, device: str | None = None):
        self.device = device
        self.workers = 1

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": 1}

    def submit(self, task: Task):
        future = concurrent.futures.Future()
        future.set_result(convert_task(task))
        return future

    def wait(self, futures, timeout: float):
        return {f for f in futures if f.done()}

    def result(self, future) -> dict:
        return future.result()

    def restart(self) -> None:
        pass

    def close(self, *, cancel: bool = False) -> None:
        pass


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
        What a worker runs per file: :func:`convert_task` (a module-level
        function, so that it pickles).
    """

    kind = "local"

    def __init__(self, workers: int, device: str | None = None, *, threads: int | None = None, function=None):
        self.workers, self.device, self.threads = int(workers), device, threads
        self.function = function or convert_task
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
            initializer=_init_worker,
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
        return self.client.submit(convert_task, task, pure=False)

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
            return {"status": "failed", "reason": _one_line(f"dask: {type(exc).__name__}: {exc}")}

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
        Files to convert: no more workers than that are started.
    """
    if scheduler:
        return DaskExecutor(scheduler, device)
    jobs = jobs or default_jobs()
    if todo is not None:
        jobs = max(1, min(jobs, todo))
    if jobs == 1:
        return InProcessExecutor(device)
    cores = default_jobs()
    return ProcessExecutor(jobs, device, threads=max(1, cores // jobs))


# ----------------------------------------------------------------------------- progress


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


_PER_FILE = {"clmatcap_per_file": True}


class _LogPolicy(logging.Filter):
    """During a run: one line per file without a bar, the bar alone on a terminal.

    The runner logs one INFO line per converted or skipped file; the
    pipeline's own INFO lines (``wrote ...``) would repeat it, so they show
    only at DEBUG level.  With a progress bar the per-file lines are left
    out too (failures and warnings still show), and the bar is cleared
    before any line is written.
    """

    def __init__(self, progress: Progress | None):
        super().__init__()
        self.progress = progress

    def filter(self, record: logging.LogRecord) -> bool:
        debug = logging.getLogger("clmatcap").getEffectiveLevel() <= logging.DEBUG
        if record.levelno < logging.WARNING and not debug:
            if not record.name.startswith(("clmatcap.batch.runner", "clmatcap.cli.main")):
                return False
            if self.progress is not None and getattr(record, "clmatcap_per_file", False):
                return False
        if self.progress is not None:
            self.progress.clear()
        return True


class _Interrupt:
    """SIGINT sets a flag (the run stops submitting); a second SIGINT raises KeyboardInterrupt."""

    def __init__(self):
        self.event = threading.Event()
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.event.is_set():
            raise KeyboardInterrupt
        self.event.set()

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


# ----------------------------------------------------------------------------- the run


@dataclass
class Outcome:
    """How one job ended."""

    job: Job
    status: str  # converted, skipped, failed, not_started
    reason: str | None = None
    timings_s: dict | None = None
    components: dict | None = None
    device: str | None = None
    warnings: list = field(default_factory=list)
    quality: dict | None = None  # the sidecar's verdict; None without a sidecar (failed, not started)


def _from_sidecar(job: Job, sidecar: dict, reason: str) -> Outcome:
    # A skipped file still counts in the run's suspect/degenerate totals: its existing sidecar says.
    return Outcome(
        job,
        "skipped",
        reason,
        None,
        _components(sidecar),
        sidecar.get("device"),
        list(sidecar.get("warnings", [])),
        quality_of(sidecar),
    )


def _log_quality(outcome: Outcome) -> None:
    """One line for a suspect or degenerate file: ``FILE: suspect: low: <hint>; high: <hint>``.

    Not a per-file record (``_PER_FILE``): it shows beside a progress bar too.
    Degenerate is a warning, so ``-q`` shows it; suspect is INFO.
    """
    quality = outcome.quality
    if quality and quality["verdict"] != "ok":
        level = logging.WARNING if quality["verdict"] == "degenerate" else logging.INFO
        log.log(level, "%s: %s", outcome.job.source, quality_line(quality))


def run_jobs(
    jobs: list[Job],
    executor_factory,
    *,
    force: bool = False,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
    window: int | None = None,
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

    Returns
    -------
    outcomes : list of Outcome
        In job order.
    interrupted : bool
        Whether ``stop`` was set before every file was started.
    executor : dict
        The executor's description (``kind``, ``workers``...), or ``{"kind": "none"}``.
    """
    stop = stop or threading.Event()
    total = len(jobs)
    outcomes: dict[int, Outcome] = {}
    counter = 0

    def finish(outcome: Outcome, *, worked: bool) -> None:
        nonlocal counter
        counter += 1
        outcomes[outcome.job.index] = outcome
        job = outcome.job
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
                extra=_PER_FILE,
            )
        else:
            log.info("[%d/%d] skipped %s: %s", counter, total, job.source, outcome.reason, extra=_PER_FILE)
        _log_quality(outcome)
        if progress is not None:
            progress.update(done=1, failed=int(outcome.status == "failed"), worked=int(worked))

    remove_stale_temporaries(jobs)
    todo: collections.deque[Job] = collections.deque()
    for job in jobs:
        if job.skip_reason is not None:
            finish(Outcome(job, "skipped", job.skip_reason), worked=False)
        elif not job.exists:
            finish(Outcome(job, "failed", job.error or "no such file or directory"), worked=False)
        else:
            current = None if force else up_to_date(job)
            if current is not None:
                finish(_from_sidecar(job, current, "up to date"), worked=False)
            else:
                todo.append(job)
    if not todo:
        return [outcomes[j.index] for j in jobs], False, {"kind": "none", "workers": 0}
    if progress is not None:
        progress.start = time.perf_counter()  # the rate counts conversions only

    executor = executor_factory(len(todo))
    window = max(1, window or executor.workers)
    inflight: dict = {}
    suspects: collections.deque[Job] = collections.deque()
    announced = False
    aborted = True
    try:
        while todo or suspects or inflight:
            if stop.is_set() and not announced:
                announced = True
                if todo or suspects:
                    log.warning(
                        "interrupted: finishing %d file(s) in flight, %d not started "
                        "(Ctrl-C again aborts at once)",
                        len(inflight),
                        len(todo) + len(suspects),
                    )
            if not stop.is_set():
                # After a worker died, its possible culprits run one at a time.
                isolating = bool(suspects) or any(j.attempts for j in inflight.values())
                limit = 1 if isolating else window
                while len(inflight) < limit and (suspects or todo):
                    job = suspects.popleft() if suspects else todo.popleft()
                    inflight[executor.submit(job.task(executor.device))] = job
                    if job.attempts:
                        break
            if not inflight:
                break
            done = executor.wait(list(inflight), timeout=0.2)
            lost = False
            for future in sorted(done, key=lambda f: inflight[f].index):
                job = inflight.pop(future)
                try:
                    result = executor.result(future)
                except WorkerLost as exc:
                    lost = True
                    if job.attempts:
                        finish(
                            Outcome(
                                job, "failed", f"the worker process died converting it ({_one_line(exc)})"
                            ),
                            worked=True,
                        )
                    else:
                        job.attempts += 1
                        suspects.append(job)
                    continue
                converted = result["status"] == "converted"
                finish(
                    Outcome(
                        job,
                        result["status"],
                        result.get("reason"),
                        result.get("timings_s"),
                        result.get("components"),
                        result.get("device"),
                        result.get("warnings", []),
                        normal_quality(result.get("quality")) if converted else None,
                    ),
                    worked=True,
                )
            if lost:
                log.warning(
                    "a worker process died; retrying the %d file(s) it may have been converting, "
                    "one at a time",
                    len(suspects),
                )
                executor.restart()
            if progress is not None:
                progress.draw()
        aborted = False
    finally:
        executor.close(cancel=aborted)

    interrupted = bool(todo or suspects)
    for job in list(suspects) + list(todo):
        outcomes[job.index] = Outcome(job, "not_started", "interrupted")
    return [outcomes[j.index] for j in jobs], interrupted, executor.describe()


def build_report(
    outcomes: list[Outcome],
    *,
    seconds: float,
    interrupted: bool = False,
    executor: dict | None = None,
    output: str | os.PathLike | None = None,
    manifest: str | os.PathLike | None = None,
    device: str | None = None,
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

    Returns
    -------
    dict
        ``files`` (one entry per input, in order: ``source``, ``output``,
        ``status``, ``reason``, ``note``, ``timings_s``, ``components``,
        ``device``, ``warnings``, ``quality``) and ``totals`` (``files``,
        ``converted``, ``skipped``, ``failed``, ``not_started``, ``seconds``,
        ``files_per_second``, ``converted_per_second``, ``stage_seconds``,
        ``interrupted``, ``suspect``, ``degenerate``).  ``suspect`` and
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
            "files_per_second": round(len(outcomes) / seconds, 4),
            "converted_per_second": round(counts["converted"] / seconds, 4),
            "stage_seconds": {s: round(v, 4) for s, v in stage_seconds.items()},
            "interrupted": bool(interrupted),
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
    lines.append(
        f"{'total':<12}{t['files']:>7}   in {t['seconds']:.2f} s, {t['files_per_second']:.2f} files/s "
        f"({t['converted_per_second']:.2f} converted/s)"
    )
    converted = [f for f in report["files"] if f["status"] == "converted" and f["timings_s"]]
    if converted:
        medians = {s: statistics.median(float(f["timings_s"].get(s, 0.0)) for f in converted) for s in STAGES}
        lines.append("median s/file  " + "  ".join(f"{s} {v:.3f}" for s, v in medians.items()))
    if report.get("device"):
        lines.append(f"device       {report['device']}")
    if t["interrupted"]:
        lines.append("interrupted: rerun the same command to finish the job")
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
    """Run a planned batch from start to report, with SIGINT handling and progress.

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
        SIGINT run apart.
    """
    t0 = time.perf_counter()
    bar = Progress(len(jobs), stream=stream, bar=progress)
    policy = _LogPolicy(bar if bar.bar else None)
    handlers = list(logging.getLogger("clmatcap").handlers)
    for h in handlers:
        h.addFilter(policy)
    try:
        with _Interrupt() as interrupt:
            outcomes, interrupted, description = run_jobs(
                jobs, executor_factory, force=force, progress=bar, stop=interrupt.event, window=window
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
    "convert_task",
    "InProcessExecutor",
    "ProcessExecutor",
    "DaskExecutor",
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
]
