"""Shared fixtures: scenario files on disk and the CLI run in-process."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# CEC's compiled solves (cec.codegen=auto: FATROP on the MuJoCo plant) cost ~30 s of
# compile per new problem; the suite runs the interpreted functions, which give the same
# iterates (tests/test_cec_compiled.py and tests/test_cec_fatrop.py check that, compiled).
os.environ.setdefault("TRACKING_CEC_CODEGEN", "off")


@pytest.fixture
def write_scenario(tmp_path: Path):
    """Write a TOML scenario file (and optionally a CSV next to it); return its path."""

    def write(text: str, name: str = "scen.toml", csv: str | None = None,
              csv_name: str = "ref.csv") -> Path:
        if csv is not None:
            (tmp_path / csv_name).write_text(csv)
        path = tmp_path / name
        path.write_text(text)
        return path

    return write


@pytest.fixture
def cli(capsys):
    """Run ``tracking ARGS`` in-process; return (exit code, stdout, stderr)."""
    from tracking.interfaces.cli import main

    def call(*args: str) -> tuple[int, str, str]:
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse's own exits
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return code, out.out, out.err

    return call


@pytest.fixture
def caplog(caplog):
    """pytest's caplog, also fed by the ``tracking`` logger directly: once a test has run
    the command line in-process (the ``cli`` fixture), that logger no longer propagates to
    the root logger, where caplog listens (:func:`tracking.interfaces.cli.configure_messages`).
    Each record is captured once, whatever ran before."""
    log = logging.getLogger("tracking")
    propagate = log.propagate
    log.addHandler(caplog.handler)
    log.propagate = False
    yield caplog
    log.removeHandler(caplog.handler)
    log.propagate = propagate
