"""Planning: each input's output name and folder, the skip check, and the clean-up of a killed run.

Naming.  The output tree mirrors the input tree:
``ROOT/a/b/gold.png`` -> ``OUTDIR/a/b/gold.{low.exr,high.exr,json}``, where
ROOT is the folder given (or a glob's wildcard-free leading folder); a file
given by name goes to the top of OUTDIR.  Inputs that would share outputs
(``gold.png`` and ``gold.jpg``; names are compared case-insensitively, so the
outputs are safe on any file system) are renamed deterministically: each gets
its extension appended (``gold_png``, ``gold_jpg``), then ``_2``, ``_3``... in
sorted order if that still clashes; each rename is logged and noted in the
report.

Skipping (:func:`up_to_date`).  A file is skipped when its set is complete
and consistent (:func:`clmatcap.format.sidecar.check_set`: every map's byte
size, header size and identity against the sidecar) and the sidecar records
the source's sha256, this tool version and the same settings.

Clean-up (:func:`clean_temporaries`).  Temporary files a killed run left
beside these outputs are removed, unless another run is writing into the
same output folder (it holds a shared lock on it) or the temporary file is
held by its live writer.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from clmatcap import __version__
from clmatcap.batch.worker import Task
from clmatcap.errors import InputError
from clmatcap.format.files import TEMPORARY, sha256_file
from clmatcap.format.integrity import check_set
from clmatcap.format.sidecar import settings_digest

log = logging.getLogger(__name__)

#: The files one conversion writes (the sidecar last).
OUTPUT_SUFFIXES = (".low.exr", ".high.exr", ".json")
#: The extra files of ``keep_layers``.
LAYER_SUFFIXES = (".low.matcap.exr", ".low.balanced.exr", ".high.matcap.exr", ".high.balanced.exr")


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

    names = _unique_names(entries, outdir)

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


def _unique_names(entries: list, outdir: Path) -> dict[int, tuple[str, str | None]]:
    """``{id(source): (stem, note)}`` for the sources whose names clash (and for the others, stem only)."""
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
    for (folder, _), members in groups.items():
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
    return names


def up_to_date(job: Job) -> dict | None:
    """The existing sidecar when ``job``'s outputs are complete, consistent and current, else None.

    Complete: every output file exists.  Consistent: the maps are the ones
    written with the sidecar (:func:`clmatcap.format.sidecar.check_set`, from
    their headers: a truncated, zero-byte, swapped, resized or mixed map is
    not).  Current: the sidecar and its identity record the source's sha256,
    this clmatcap version and the same settings.  A set that exists but is
    not consistent is logged (it is converted again).
    """
    if not job.exists:
        return None
    for name in job.output_names():
        if not (job.outdir / name).is_file():
            return None
    try:
        sidecar = check_set(job.sidecar_path())
    except InputError as exc:
        log.warning("%s: previous outputs not usable, converting again: %s", job.source, exc)
        return None
    identity = sidecar.identity
    if identity is None:  # written before sets carried an identity: its maps cannot be verified
        return None
    try:
        digest = sha256_file(job.source)
    except OSError:
        return None
    settings = json.loads(json.dumps(job.settings.as_dict()))
    recorded = (sidecar.source_sha256, identity.source_sha256, sidecar.version, identity.version)
    if recorded != (digest, digest, __version__, __version__):
        return None
    if sidecar.settings != settings or identity.settings_sha256 != settings_digest(settings):
        return None
    return sidecar.data


def _lockable(path: str | os.PathLike, flags: int) -> bool | None:
    """Whether an exclusive lock on ``path`` can be had now (tried, then released); None: cannot open it."""
    try:
        fd = os.open(path, flags | os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    finally:
        os.close(fd)
    return True


def _held(path: str) -> bool:
    """Whether a live writer holds ``path`` (:func:`clmatcap.format.files.write_atomic` locks its file)."""
    return _lockable(path, getattr(os, "O_NOFOLLOW", 0)) is not True  # vanished or unreadable: leave it


def remove_stale_temporaries(jobs) -> int:
    """Delete the temporary files that a killed run left beside these jobs' outputs.

    Only names that the atomic writers use for one of these jobs' outputs
    (``.NAME.<8 hex>.tmp[.SUFFIX]``) are touched, and not those a live
    writer holds.  Returns how many were removed.  :func:`clean_temporaries`
    calls this only when no other run writes into the output folder.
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
            m = TEMPORARY.match(entry.name)
            if not m or not entry.is_file(follow_symlinks=False):
                continue
            original = m.group("base") + (m.group("suffix") or "")
            if original not in names or _held(entry.path):
                continue
            try:
                os.unlink(entry.path)
                removed += 1
            except OSError as exc:
                log.warning("%s: cannot remove a stale temporary file: %s", entry.path, exc)
    if removed:
        log.info("removed %d temporary file(s) left by an interrupted run", removed)
    return removed


def _output_root(jobs) -> Path | None:
    """The deepest folder that holds every job's outputs and exists."""
    folders = [os.path.abspath(j.outdir) for j in jobs]
    if not folders:
        return None
    root = Path(os.path.commonpath(folders))
    while not root.is_dir() and root != root.parent:
        root = root.parent
    return root


@contextlib.contextmanager
def clean_temporaries(jobs):
    """For the length of a run: hold a shared lock on the output folder, after removing stale temporaries.

    The stale temporary files of a killed run are removed only when no other
    run holds the output folder or a folder above it; two runs into one
    folder would otherwise delete each other's files in flight.  Yields the
    number of files removed.
    """
    root = _output_root(jobs)
    fd = None
    if root is not None:
        with contextlib.suppress(OSError):
            fd = os.open(root, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        alone = fd is not None and _alone(fd, root)
        removed = remove_stale_temporaries(jobs) if alone else 0
        if fd is not None and not alone:
            log.info("%s: another clmatcap run is writing here: its temporary files are left alone", root)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_SH)  # while this run writes; a concurrent run sees it
        yield removed
    finally:
        if fd is not None:
            os.close(fd)


def _alone(fd: int, root: Path) -> bool:
    """Whether no other run holds ``root`` (``fd``) or a folder above it: exclusive locks, tried."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return all(_lockable(folder, getattr(os, "O_DIRECTORY", 0)) is not False for folder in root.parents)


__all__ = [
    "Job",
    "plan_jobs",
    "up_to_date",
    "remove_stale_temporaries",
    "clean_temporaries",
    "OUTPUT_SUFFIXES",
    "LAYER_SUFFIXES",
]
