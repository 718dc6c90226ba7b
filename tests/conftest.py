"""Shared fixtures: scenario files on disk and the CLI run in-process."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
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


@pytest.fixture
def record_solver_inputs():
    """``record(ctrl, scenario, model, steps, seed)``: reset the CEC controller ``ctrl`` on
    ``scenario`` with the prediction ``model``, run a noisy closed loop of ``steps`` on the
    kinematic plant and return every solver call's inputs, (w0, p, lam_x0, lam_g0,
    rescue): recorded states to replay into other solvers."""
    from tracking.plants import make_simulator

    def record(ctrl, scenario, model, steps: int, seed: int) -> list:
        ctrl.reset(scenario, model)
        calls, original = [], ctrl.solvers.call

        def call(w0, p, lam_x0, lam_g0, rescue=False, cold=False, full=False):
            calls.append((np.array(w0), np.array(p), np.array(lam_x0), np.array(lam_g0),
                          rescue))
            return original(w0, p, lam_x0, lam_g0, rescue, cold, full)

        ctrl.solvers.call = call
        sim = make_simulator("kinematic", scenario, noise=True)
        state = sim.reset(seed)
        for k in range(steps):
            u = ctrl.act(k, state)
            state = sim.step(u)
            ctrl.applied(u)
        sim.close()
        return calls

    return record


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """An empty ``XDG_CACHE_HOME`` for the module's tests (kernels, safe sets, policies)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()
