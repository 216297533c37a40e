"""The README's shell commands run, verbatim, in a fresh folder.

Conventions the README follows (the lead's README.md is read as it is):

* Fenced blocks whose info string starts with ``sh``, ``bash`` or ``shell`` are
  commands; any other block (``text``, ``toml``, a usage synopsis without a
  language) is not run.
* All runnable blocks run in order in ONE fresh temporary folder, so a block may
  use what an earlier block wrote (``clmatcap samples .`` before ``clmatcap
  estimate demo.exr``).  Each block starts in that folder (a ``cd`` lasts one
  block) and runs under ``bash -eo pipefail``; ``clmatcap`` on PATH is this
  venv's, and ``.venv/bin/`` prefixes are mapped to it.  A leading ``$ `` is
  dropped.
* A block of any language whose info string holds ``file=PATH`` (``json
  file=out/edits.json``) is written to PATH in that folder, in order, before
  the blocks after it run (PATH relative, without ``..``).
* A block is skipped, with its reason shown, when its info string holds
  ``no-run`` (``sh no-run``) or an HTML comment ``<!-- readme: no-run REASON -->``
  sits on the line before its fence; when it uses ``../shared`` (the real
  MatCaps beside the checkout); or when it installs packages (``pip install``,
  ``python3 -m venv``: network and minutes).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SHELLS = ("sh", "bash", "shell")
BLOCK_TIMEOUT_S = 60
_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})(.*)$")
_NO_RUN_COMMENT = re.compile(r"<!--\s*readme:\s*no-run\b(.*?)-->")


@dataclass
class Block:
    line: int  # 1-based line of the opening fence
    info: str
    text: str
    skip: str | None  # the reason it is not run, or None
    file: str | None = None  # for a file block: where its text is written


def _file_target(info: str) -> str | None:
    for word in info.split()[1:]:
        if word.startswith("file="):
            return word[len("file=") :]
    return None


def _skip_reason(info: str, text: str, before: str) -> str | None:
    words = info.split()
    if _file_target(info) is not None:
        return None
    if not words or words[0] not in SHELLS:
        return "not a shell block"
    comment = _NO_RUN_COMMENT.search(before)
    if "no-run" in words[1:] or comment:
        reason = comment.group(1).strip() if comment else ""
        return "marked no-run" + (f": {reason}" if reason else "")
    if "../shared" in text:
        return "needs ../shared (the real MatCaps beside the checkout)"
    if re.search(r"\bpip install\b|-m venv\b", text):
        return "installs packages (network, minutes)"
    return None


def parse_blocks(markdown: str) -> list[Block]:
    """Every fenced block of a Markdown text, with the reason it is skipped (None: it runs)."""
    lines = markdown.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, info, start = m.group(2), m.group(3).strip(), i
        body = []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i])
            i += 1
        i += 1
        text = "\n".join(body)
        before = lines[start - 1] if start > 0 else ""
        blocks.append(Block(start + 1, info, text, _skip_reason(info, text, before), _file_target(info)))
    return blocks


def shell_blocks() -> list[Block]:
    if not README.is_file():
        return []
    blocks = parse_blocks(README.read_text(encoding="utf-8"))
    return [b for b in blocks if b.skip != "not a shell block"]


def test_parser_follows_the_conventions():
    text = "\n".join(
        [
            "```sh",
            "clmatcap samples .",
            "```",
            "<!-- readme: no-run opens a browser -->",
            "```sh",
            "clmatcap view x",
            "```",
            "```sh no-run",
            "rm -rf /",
            "```",
            "```bash",
            "clmatcap convert ../shared/matcaps -o lib",
            "```",
            "```text",
            "clmatcap COMMAND",
            "```",
            "```sh",
            "python3 -m venv .venv && .venv/bin/pip install '.[pocl]'",
            "```",
            "```json file=out/edits.json",
            "[]",
            "```",
        ]
    )
    blocks = parse_blocks(text)
    assert [b.line for b in blocks] == [1, 5, 8, 11, 14, 17, 20]
    assert blocks[0].skip is None and blocks[0].text == "clmatcap samples ."
    assert blocks[1].skip == "marked no-run: opens a browser"
    assert blocks[2].skip == "marked no-run"
    assert "../shared" in blocks[3].skip
    assert blocks[4].skip == "not a shell block"
    assert "installs packages" in blocks[5].skip
    assert blocks[6].skip is None and blocks[6].file == "out/edits.json" and blocks[6].text == "[]"


@pytest.fixture(scope="module")
def readme_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("readme")


def _environment() -> dict:
    bin_dir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bin_dir + os.pathsep + os.environ.get("PATH", ""))
    env.setdefault("PYOPENCL_CTX", "0")
    return env


BLOCKS = shell_blocks()


@pytest.mark.skipif(not README.is_file(), reason="no README.md beside the tests")
@pytest.mark.parametrize("block", BLOCKS, ids=[f"README.md:{b.line}" for b in BLOCKS])
def test_readme_block_runs(block, readme_folder):
    if block.skip:
        pytest.skip(f"README.md:{block.line}: {block.skip}")
    if block.file is not None:
        target = Path(block.file)
        assert not target.is_absolute() and ".." not in target.parts, f"README.md:{block.line}: {block.file}"
        (readme_folder / target).parent.mkdir(parents=True, exist_ok=True)
        (readme_folder / target).write_text(block.text + "\n", encoding="utf-8")
        return
    bin_dir = str(Path(sys.executable).parent)
    script = block.text.replace(".venv/bin/", bin_dir + "/")
    script = "\n".join(line[2:] if line.startswith("$ ") else line for line in script.splitlines())
    proc = subprocess.run(
        ["bash", "-eo", "pipefail", "-c", script],
        cwd=readme_folder,
        env=_environment(),
        capture_output=True,
        text=True,
        timeout=BLOCK_TIMEOUT_S,
    )
    where = f"README.md:{block.line} failed (exit {proc.returncode})"
    assert proc.returncode == 0, f"{where}:\n{block.text}\n--- stderr\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr
