"""Every example of the README runs as written.

Each fenced ``bash``/``sh``, ``python`` and ``toml`` block of README.md is a test, found
by the extractor below (a new block is picked up with no change here). Shell and Python
blocks run in a fresh folder with this checkout's ``tracking`` first on the path; a TOML
block must load as a scenario.

A block opts into a faster variant, or out, with HTML comments right above its fence,
one per line (invisible on the rendered page):

    <!-- readme-test: replace "--seeds 0-19" -> "--seeds 0-1" -->   (text must be there)
    <!-- readme-test: skip: why -->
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

_FENCE = re.compile(r"^```(\w+)[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
_DIRECTIVE = re.compile(r"^<!--\s*readme-test:\s*(.*?)\s*-->[ \t]*$")
_REPLACE = re.compile(r'^replace\s+"(.*)"\s*->\s*"(.*)"$')


@dataclass(frozen=True)
class Block:
    line: int  # of the opening fence
    kind: str  # shell, python or toml
    code: str  # with the directives' replacements applied
    skip: str | None  # why not, when skipped

    @property
    def id(self) -> str:
        return f"README.md:{self.line}:{self.kind}"


def readme_blocks(text: str) -> list[Block]:
    """The README's runnable blocks, with the directives just above each fence applied."""
    lines = text.splitlines()
    blocks = []
    for match in _FENCE.finditer(text):
        kind = LANGUAGES.get(match.group(1))
        if kind is None:
            continue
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
        blocks.append(Block(start + 1, kind, code, skip))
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


def test_the_readme_has_blocks_to_run():
    kinds = [b.kind for b in BLOCKS if b.skip is None]
    assert kinds.count("shell") >= 3 and kinds.count("python") >= 2 and "toml" in kinds


@pytest.mark.parametrize("block", BLOCKS, ids=[b.id for b in BLOCKS])
def test_readme_block_runs(block: Block, tmp_path):
    if block.skip:
        pytest.skip(block.skip)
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
