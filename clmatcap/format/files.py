"""Atomic file writes and file hashes: the one implementation the whole package uses.

Every file clmatcap writes (EXR maps, sidecars, run reports, the HTML page)
is written to a new temporary file beside its target and renamed onto it,
so a reader sees the old file or the new one, never a part.  Temporary names
are ``.NAME.<8 hex>.tmp`` (``.STEM.<8 hex>.tmp.SUFFIX`` when the suffix must
stay last, as OpenImageIO picks a writer from it); :data:`TEMPORARY` matches
both, and the batch runner removes those a killed run left.

This module imports nothing of clmatcap, so that the readers and writers of
every subpackage can use it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
from collections.abc import Callable
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None

#: Temporary names of :func:`temporary_beside`: ``.NAME.hex.tmp`` or ``.STEM.hex.tmp.SUFFIX``.
TEMPORARY = re.compile(r"^\.(?P<base>.+)\.[0-9a-f]{8}\.tmp(?P<suffix>\.[A-Za-z0-9]+)?$")

_CREATE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def temporary_name(path: Path, *, suffix_last: bool = False) -> Path:
    """A fresh random temporary name beside ``path`` (not created)."""
    token = secrets.token_hex(4)
    if suffix_last:
        return path.with_name(f".{path.stem}.{token}.tmp{path.suffix}")
    return path.with_name(f".{path.name}.{token}.tmp")


def temporary_beside(path: str | os.PathLike, *, suffix_last: bool = False) -> tuple[int, Path]:
    """Create a new, empty temporary file beside ``path``; returns its open descriptor and name.

    Same folder (``os.replace`` must not cross file systems), hidden, opened
    with ``O_EXCL | O_NOFOLLOW``: a file or symlink planted at the name makes
    the creation fail instead of being written through, and a fresh random
    name is tried.  Mode 0o666 less the umask, as a plain ``open`` gives.

    Raises
    ------
    OSError
        The folder is missing or not writable, the disk is full: the message
        names ``path`` and keeps the errno.
    """
    path = Path(path)
    for _ in range(64):
        tmp = temporary_name(path, suffix_last=suffix_last)
        try:
            return os.open(tmp, _CREATE, 0o666), tmp
        except FileExistsError:
            continue
        except OSError as exc:
            # the message as it is (OSError(errno, text) would print "[Errno N] text"), errno kept
            named = OSError(f"{path}: cannot write: {exc.strerror}")
            named.errno = exc.errno
            raise named from None
    raise FileExistsError(f"{path}: no free temporary name beside it")


def write_atomic(
    path: str | os.PathLike, write: Callable[[Path], None], *, suffix_last: bool = False
) -> None:
    """Run ``write(tmp)`` on a new temporary file beside ``path``, fsync it, then rename it onto ``path``.

    ``os.replace`` swaps the directory entry, so a symlink at ``path`` is
    replaced, never written through; the temporary file is removed on any
    failure (an interrupt included).  The temporary file is locked
    (``flock``) while it is written, so that another process can tell a live
    write from the leftover of a killed one.
    """
    path = Path(path)
    fd, tmp = temporary_beside(path, suffix_last=suffix_last)
    try:
        if fcntl is not None:
            # Held until the rename: a run cleaning up after a killed one sees a live writer's file.
            fcntl.flock(fd, fcntl.LOCK_EX)
        write(tmp)
        os.fsync(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    finally:
        os.close(fd)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 text atomically (:func:`write_atomic`)."""

    def write(tmp: Path) -> None:
        # O_NOFOLLOW again: the name was created by us a moment ago and must still be ours.
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0))
        with open(fd, "w", encoding="utf-8") as handle:
            handle.write(text)

    write_atomic(path, write)


def write_json_atomic(path: str | os.PathLike, data) -> None:
    """Write JSON atomically (:func:`write_text_atomic`); NaN and infinities are refused (ValueError)."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def hash_file(path: str | os.PathLike, *, head: int = 0) -> tuple[str, bytes]:
    """The sha256 (hex) of a file's bytes and its first ``head`` bytes, in one read."""
    digest = hashlib.sha256()
    first = b""
    with open(path, "rb") as handle:
        while chunk := handle.read(1 << 20):
            if len(first) < head:
                first += chunk[: head - len(first)]
            digest.update(chunk)
    return digest.hexdigest(), first


def sha256_file(path: str | os.PathLike) -> str:
    """The sha256 (hex) of a file's bytes, as sidecars record ``source.sha256``."""
    return hash_file(path)[0]


def sha256_json(value) -> str:
    """The sha256 of a JSON value in canonical form (sorted keys, no spaces): a settings digest."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


__all__ = [
    "TEMPORARY",
    "temporary_beside",
    "temporary_name",
    "write_atomic",
    "write_text_atomic",
    "write_json_atomic",
    "hash_file",
    "sha256_file",
    "sha256_json",
]
