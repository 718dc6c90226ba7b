"""Shared by the table scripts: run sweeps into a results folder and splice Markdown
tables into README.md between ``<!-- BEGIN name -->`` and ``<!-- END name -->``."""

from __future__ import annotations

import os
import platform
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def machine() -> str:
    return f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}"


def splice_readme(name: str, table: str, readme: Path = ROOT / "README.md") -> None:
    """Replace the block named ``name`` in README.md with ``table``."""
    text = readme.read_text(encoding="utf-8")
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"README.md has no block {begin} ... {end}")
    text = pattern.sub(lambda _: f"{begin}\n{table.strip()}\n{end}", text)
    readme.write_text(text, encoding="utf-8")
    print(f"README.md: updated block {name}")
