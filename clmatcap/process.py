"""Process-wide choices of the command line's processes (the CLI, its workers, the benchmark).

numpy asks the kernel for transparent huge pages for arrays of 4 MB and more.
Where the kernel compacts memory on the page fault to find them (THP
``defrag=madvise``, a common default), big MatCaps pay for it: a 4096²
``convert`` here took 34–40 s with 12.6–16.8 s of system time, and 30.5–31.3 s
with 8.1–8.4 s without, at the same peak memory; 400² and 800² files showed no
difference.  So the command line turns numpy's request off, unless
``NUMPY_MADVISE_HUGEPAGE`` says otherwise.
"""

from __future__ import annotations

import os

HUGEPAGE_ENV = "NUMPY_MADVISE_HUGEPAGE"


def switched_on(name: str) -> bool:
    """An on/off environment switch of clmatcap's (``CLMATCAP_FIT_HELPER``,
    ``CLMATCAP_WARM_UP``): on unless it is set to 0, "no", "off" or "false"."""
    return os.environ.get(name, "1").strip().lower() not in ("0", "no", "off", "false")


def prefer_small_pages() -> None:
    """No transparent huge pages for numpy's arrays in this process and those it spawns,
    unless ``NUMPY_MADVISE_HUGEPAGE`` is set (numpy reads it when imported)."""
    if HUGEPAGE_ENV in os.environ:
        return
    os.environ[HUGEPAGE_ENV] = "0"  # workers spawned later import numpy with it
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy 1.x
        from numpy.core import multiarray
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    if setter is not None:
        setter(False)
