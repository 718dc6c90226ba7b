"""Every example of the README runs as written.

Each fenced ``bash``/``sh``, ``python`` and ``toml`` block of README.md is a test, found
by the extractor below (a new block is picked up with no change here). Shell and Python
blocks run in a fresh folder with this checkout's ``tracking`` first on the path; a TOML
block must load as a scenario.

A block opts into a faster variant, or out, with HTML comments right above its fence,
one per line (invisible on the rendered page):

    <!-- readme-test: replace "--seeds 0-19" -> "--seeds 0-1" -->   (text must be there)
    <!-- readme-test: skip: why -->

Every fenced block of the README is either run or skipped with a reason: a block in another
language, or none (a synopsis, a tree), needs the skip directive, and a line-by-line scan of
the fences, independent of the extractor, checks that the tests see every block.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LANGUAGES = {"bash": "shell", "sh": "shell", "python": "python", "toml": "toml"}

_FENCE = re.compile(r"^```([\w+-]*)[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
_DIRECTIVE = re.compile(r"^<!--\s*readme-test:\s*(.*?)\s*-->[ \t]*$")
_REPLACE = re.compile(r'^replace\s+"(.*)"\s*->\s*"(.*)"$')


@dataclass(frozen=True)
class Block:
    line: int  # of the opening fence
    kind: str | None  # shell, python or toml; None: not runnable (another language or none)
    language: str  # as the fence gives it ("" when none)
    code: str  # with the directives' replacements applied
    skip: str | None  # why not, when skipped

    @property
    def id(self) -> str:
        return f"README.md:{self.line}:{self.kind or self.language or 'plain'}"


def readme_blocks(text: str) -> list[Block]:
    """Every fenced block of the README, with the directives just above its fence applied."""
    lines = text.splitlines()
    blocks = []
    for match in _FENCE.finditer(text):
        kind = LANGUAGES.get(match.group(1))
        start = text.count("\n", 0, match.start())  # 0-based line of the fence
        code, skip = match.group(2), None
        above = start - 1
        directives = []
        while above >= 0 and _DIRECTIVE.match(lines[above]):
            directives.insert(0, _DIRECTIVE.match(lines[above]).group(1))
            above -= 1
        for d in directives:
            if d.startswith("skip:"):
                skip = d[len("skip:"):].strip()
            elif (m := _REPLACE.match(d)) is not None:
                old, new = m.group(1), m.group(2)
                assert old in code, f"README.md:{start + 1}: directive {d!r}: text not found"
                code = code.replace(old, new)
            else:
                raise AssertionError(f"README.md:{start + 1}: unknown directive {d!r}")
        blocks.append(Block(start + 1, kind, match.group(1), code, skip))
    return blocks


BLOCKS = readme_blocks(README.read_text(encoding="utf-8"))


def run_block(block: Block, cwd: Path) -> subprocess.CompletedProcess:
    """Run a shell or Python block in ``cwd``; ``tracking`` is this checkout's."""
    bin_dir = cwd / ".bin"
    bin_dir.mkdir(exist_ok=True)
    shim = bin_dir / "tracking"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m tracking "$@"\n')
    shim.chmod(0o755)
    env = dict(os.environ, PYTHONPATH=str(ROOT), PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
               XDG_CACHE_HOME=str(cwd / ".cache"))
    if block.kind == "shell":
        cmd = ["bash", "-euo", "pipefail", "-c", block.code]
    else:
        cmd = [sys.executable, "-c", block.code]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def fence_lines(text: str) -> list[int]:
    """The line numbers of the opening fences, by a plain scan: a line that starts with
    three backticks opens a block, the next one closes it."""
    fences = [i + 1 for i, line in enumerate(text.splitlines()) if line.startswith("```")]
    assert len(fences) % 2 == 0, f"README.md:{fences[-1]}: a fence is never closed"
    return fences[::2]


def test_every_readme_block_is_run_or_skipped_with_a_reason():
    text = README.read_text(encoding="utf-8")
    assert [b.line for b in BLOCKS] == fence_lines(text)  # the tests see every block
    unrun = [b.id for b in BLOCKS if b.kind is None and not b.skip]
    assert unrun == [], (f"{unrun}: blocks no test runs; give each a language "
                         f"({', '.join(LANGUAGES)}) or a '<!-- readme-test: skip: why -->'")
    assert all(b.skip is None or b.skip.strip() for b in BLOCKS)
    kinds = [b.kind for b in BLOCKS if b.skip is None]
    assert kinds.count("shell") >= 3 and kinds.count("python") >= 2 and "toml" in kinds


def test_the_block_check_catches_a_block_no_test_runs():
    text = ("# t\n\n```console\n$ tracking run\n```\n\n<!-- readme-test: skip: a tree -->\n"
            "```\nmodels/\n```\n\n```bash\ntracking scenarios\n```\n")
    blocks = readme_blocks(text)
    assert [b.line for b in blocks] == fence_lines(text) == [3, 8, 12]
    assert [(b.kind, b.skip) for b in blocks] == [(None, None), (None, "a tree"),
                                                  ("shell", None)]


@pytest.mark.parametrize("block", BLOCKS, ids=[b.id for b in BLOCKS])
def test_readme_block_runs(block: Block, tmp_path):
    if block.skip:
        pytest.skip(block.skip)
    assert block.kind is not None, f"{block.id}: no test runs this block (see the module doc)"
    if block.kind == "toml":
        from tracking.problem.scenario import scenario_from_dict

        scenario_from_dict(tomllib.loads(block.code), source=block.id)
        return
    proc = run_block(block, tmp_path)
    assert proc.returncode == 0, f"{block.id} failed:\n{proc.stdout}\n{proc.stderr}"
    assert "Traceback" not in proc.stderr
    assert "not used by this run" not in proc.stderr, proc.stderr
    for out in re.findall(r"tracking sweep .*?--out (\S+)", block.code, re.S):
        # a sweep in the README sweeps something its runs use: every setting differs
        agg = json.loads((tmp_path / out / "aggregate.json").read_text())
        errors = [a["metrics"]["tracking_error"]["mean"] for a in agg]
        assert len(errors) > 1 and len(set(errors)) == len(errors), (out, errors)
