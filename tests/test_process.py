"""The command line's process-wide choices (clmatcap.process)."""

from __future__ import annotations

import os

import pytest

from clmatcap.process import HUGEPAGE_ENV, prefer_small_pages

multiarray = pytest.importorskip("numpy._core.multiarray")


@pytest.fixture
def hugepage_setting():
    """numpy's huge-page setting, put back after the test."""
    before = multiarray._set_madvise_hugepage(True)
    yield
    multiarray._set_madvise_hugepage(before)


def test_small_pages_unless_the_user_says(monkeypatch, hugepage_setting):
    monkeypatch.delenv(HUGEPAGE_ENV, raising=False)
    prefer_small_pages()
    assert multiarray._set_madvise_hugepage(False) is False  # it was off
    assert os.environ[HUGEPAGE_ENV] == "0"  # and workers spawned from here start with it off


def test_the_users_setting_stays(monkeypatch, hugepage_setting):
    monkeypatch.setenv(HUGEPAGE_ENV, "1")
    prefer_small_pages()
    assert multiarray._set_madvise_hugepage(True) is True  # left on
