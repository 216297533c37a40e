"""Discovery: the input files a batch run converts, from files, folders and globs.

Folders are walked recursively and every file whose extension OpenImageIO
reads (case-insensitive) is taken; hidden files and folders, the output
folder and clmatcap's own outputs are left out: maps beside their sidecar,
maps of a killed run whose sidecar never came (told by their ``clmatcap:``
header), and the thumbnail folder ``PAGE_files/`` beside an HTML report
``PAGE.html``.  Globs are expanded by our own walker (``**`` does not follow
symlinked folders, loops end); a file named explicitly is always tried,
whatever its extension.
"""

from __future__ import annotations

import functools
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from clmatcap.batch.manifest import has_glob, normalise
from clmatcap.errors import ClmatcapError

log = logging.getLogger(__name__)

#: OpenImageIO pseudo formats that are not image files.
_NOT_FILES = {"null", "nul", "term"}
_OUR_OUTPUT = re.compile(r"^(?P<stem>.+)\.(?:low|high)(?:\.matcap|\.balanced)?\.exr$", re.IGNORECASE)
#: The suffix of the HTML report's thumbnail folder (``PAGE_files`` beside ``PAGE.html``).
_THUMBNAILS = "_files"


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


def _written_by_us(path: str | os.PathLike) -> bool:
    """Whether an EXR's header says clmatcap wrote it (a map of a killed run whose sidecar never came)."""
    from clmatcap.format.integrity import read_header

    try:
        return bool(read_header(path)[2])
    except (ClmatcapError, OSError):
        return False


def _is_our_output(folder: str | os.PathLike, name: str, names) -> bool:
    """Whether ``folder/name`` is a clmatcap output: ``STEM.low.exr``... beside ``STEM.json`` (in ``names``),
    or, unpaired, with a ``clmatcap:`` header."""
    m = _OUR_OUTPUT.match(name)
    if not m:
        return False
    return f"{m.group('stem')}.json" in names or _written_by_us(os.path.join(folder, name))


def _is_thumbnail_folder(folder: str | os.PathLike, name: str, names) -> bool:
    """Whether ``folder/name`` is an HTML report's thumbnail folder: ``PAGE_files`` beside ``PAGE.html``."""
    if not name.endswith(_THUMBNAILS) or len(name) == len(_THUMBNAILS):
        return False
    page = name[: -len(_THUMBNAILS)] + ".html"
    return page in names or os.path.isfile(os.path.join(folder, page))


def _in_thumbnails(folder: Path) -> bool:
    """Whether ``folder`` is, or is below, an HTML report's thumbnail folder."""
    return any(_is_thumbnail_folder(f.parent, f.name, ()) for f in (folder, *folder.parents))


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
        names = set(files)
        dirs[:] = sorted(
            d
            for d in dirs
            if not d.startswith(".")
            and normalise(os.path.join(folder, d)) not in skip_dirs
            and not _is_thumbnail_folder(folder, d, names)
        )
        for name in sorted(files):
            if name.startswith(".") or not is_image_name(name):
                continue
            if _is_our_output(folder, name, names):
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
    for item in inputs:
        text = os.fspath(item)
        path = Path(text)
        if base is not None and not path.is_absolute():
            path = Path(base) / path
        errors: list[tuple[Path, str]] = []
        if has_glob(text) and not path.exists():
            found = _from_glob(text, path, skip_dirs, errors)
        elif path.is_dir():
            found = [Source(f, _mirror_dir(f, path)) for f in _walk(path, skip_dirs, errors)]
            if not found and not errors:
                log.warning("%s: holds no image file", text)
        else:
            found = [Source(path, Path("."), exists=path.exists())]
        # Folders that could not be listed fail as inputs of their own (a run that silently skipped
        # them reported "0 failed"); a folder met twice is reported once.
        for folder, reason in errors:
            log.warning("%s: %s", folder, reason)
            found.append(Source(folder, Path("."), exists=False, error=reason))
        for src in found:
            _add(sources, seen, src, exclude)
    return sources


def _add(sources: list[Source], seen: set[str], src: Source, exclude) -> None:
    """Append ``src`` unless it was met before or ``exclude`` leaves it out."""
    key = os.path.realpath(src.path) if src.exists else normalise(src.path)
    if key in seen:
        log.debug("%s: given more than once; converted once", src.path)
        return
    if src.exists and exclude is not None and exclude(src.path):
        log.debug("%s: excluded", src.path)
        return
    seen.add(key)
    sources.append(src)


def _from_glob(text: str, path: Path, skip_dirs: set[str], errors: list) -> list[Source]:
    """The sources a glob names: its matching image files, and the files below its matching folders.

    Our own expansion, not glob.glob: its ``**`` follows symlinked folders
    (loops ran for ever).  Matches are normalised, so that ``..`` after a
    wildcard leaves no ``..`` in them, and outputs mirror the glob's
    wildcard-free leading folder.
    """
    matches = [_display_path(m) for m in _expand_glob(os.fspath(path), errors)]
    root = _glob_root(os.fspath(path))
    files = [
        m
        for m in matches
        if m.is_file()
        and not m.name.startswith(".")
        and is_image_name(m.name)
        and not _inside(m, skip_dirs)
        and not _is_our_output(m.parent, m.name, {p.name for p in m.parent.glob("*.json")})
        and not _in_thumbnails(m.parent)
    ]
    dirs = [m for m in matches if m.is_dir() and not _inside(m, skip_dirs) and not _in_thumbnails(m)]
    if not files and not dirs and not errors:
        log.warning("%s: matches no image file", text)
    found = [Source(f, _mirror_dir(f, root)) for f in files]
    for d in dirs:
        found.extend(Source(f, _mirror_dir(f, root)) for f in _walk(d, skip_dirs, errors))
    return found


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


__all__ = ["Source", "discover", "builtin_sources", "image_extensions", "is_image_name"]
