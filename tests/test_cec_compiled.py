"""CEC's compiled NLP functions (tracking/controllers/cec/compiled.py): the same solutions
as the interpreted ones on recorded states, a disk cache keyed by the problem (a changed
model rebuilds, the same one reuses), the fallback without a compiler, and the benchmark
on MuJoCo. The identified model's NLP is built at horizon 1 so the compiles stay short;
they happen once per test session, in a session-wide temporary cache."""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil

import numpy as np
import pytest

from tracking.controllers.cec import CecOptions, CecProblem, CecSolvers, compiled
from tracking.controllers.cec.controller import CecController
from tracking.core.errors import OptionError
from tracking.interfaces.cli import main
from tracking.plants.actuated import ActuatedUnicycle
from tracking.problem.scenario import load_scenario

# MuJoCo's identified model of models/diffdrive.xml, rounded (the fit's own numbers are
# not needed: any model with an actuator response gives the RK4 NLP under test).
MODEL = ActuatedUnicycle(radius=0.033, track=0.13, J_sigma=0.0051, J_delta=0.0049,
                         tau_max=0.645, k_v=0.0925, g_v=0.995, g_w=0.997, g_wv=0.0216)
# IPOPT with every solver compiled (codegen=on); FATROP's compiled solve (codegen=auto's
# default on this model) is tests/test_cec_fatrop.py's.
OPTIONS = CecOptions(horizon=1, codegen="on", solver="ipopt")


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    """A session-wide cache directory with the default problem's library compiled once.
    The environment is restored before the tests (``in_cache`` sets it for each): held
    for the session, it let every later test of the suite compile."""
    path = tmp_path_factory.mktemp("cec_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(compiled.CACHE_ENV, str(path))
        mp.delenv(compiled.COMPILER_ENV, raising=False)
        mp.delenv(compiled.SWITCH_ENV, raising=False)
        if compiled.find_compiler() is None:
            pytest.skip("no C compiler on this machine")
        solvers = CecSolvers(CecProblem(load_scenario("lissajous"), OPTIONS, MODEL))
        assert solvers.compiled
    return path


@pytest.fixture
def in_cache(cache, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(cache))
    monkeypatch.delenv(compiled.COMPILER_ENV, raising=False)
    monkeypatch.delenv(compiled.SWITCH_ENV, raising=False)
    return cache


def _libraries(path):
    return {p.name: p.stat().st_mtime_ns for p in path.glob("*.so")}


def test_compiled_and_interpreted_solutions_agree_on_recorded_states(in_cache,
                                                                    record_solver_inputs):
    """The solver inputs of a noisy closed loop of the interpreted CEC (the kinematic
    plant moves, CEC plans with the identified model) replayed into both."""
    scenario = load_scenario("lissajous")
    ctrl = CecController(dataclasses.replace(OPTIONS, codegen="off"))
    calls = record_solver_inputs(ctrl, scenario, MODEL, 12, 3)
    assert not ctrl.solvers.compiled
    fast = CecSolvers(CecProblem(scenario, OPTIONS, MODEL))
    slow = CecSolvers(CecProblem(scenario, dataclasses.replace(OPTIONS, codegen="off"), MODEL))
    assert fast.compiled and not slow.compiled
    for w0, p, lx, lg, rescue in calls:
        w_fast = fast.call(w0, p, lx, lg, rescue)[0]
        w_slow = slow.call(w0, p, lx, lg, rescue)[0]
        assert np.allclose(w_fast, w_slow, atol=10 * OPTIONS.tol, rtol=0)
        assert fast.last_solver.stats()["success"] == slow.last_solver.stats()["success"]
    moved = [c for c in calls if np.ptp(c[1][:3]) > 0]
    assert len(moved) >= 10  # the states really changed along the run


def test_the_same_problem_loads_the_cached_library_without_compiling(in_cache):
    before = _libraries(in_cache)
    solvers = CecSolvers(CecProblem(load_scenario("lissajous"), OPTIONS, MODEL))
    _ = solvers.rescue_solver  # IPOPT again: the same library
    assert solvers.compiled and set(solvers.libraries.values()) <= {
        str(in_cache / name) for name in before}
    assert _libraries(in_cache) == before  # no new file, none rewritten


def test_a_changed_model_parameter_compiles_a_new_library(in_cache):
    before = _libraries(in_cache)
    changed = dataclasses.replace(MODEL, J_sigma=MODEL.J_sigma * 1.5)
    solvers = CecSolvers(CecProblem(load_scenario("lissajous"), OPTIONS, changed))
    after = _libraries(in_cache)
    assert solvers.compiled
    new = set(after) - set(before)
    assert len(new) == 1 and solvers.libraries["ipopt"] == str(in_cache / new.pop())
    assert {k: after[k] for k in before} == before  # the old entry is kept as it was


def test_no_compiler_falls_back_to_interpreted_functions_and_says_so_once(
        in_cache, monkeypatch, caplog):
    monkeypatch.setenv(compiled.COMPILER_ENV, "no-such-compiler-xyz")
    monkeypatch.setattr(compiled, "_warned", set())
    before = _libraries(in_cache)
    scenario = load_scenario("lissajous")
    with caplog.at_level(logging.WARNING, logger="tracking"):
        first = CecSolvers(CecProblem(scenario, OPTIONS, MODEL))
        second = CecSolvers(CecProblem(scenario, dataclasses.replace(OPTIONS, horizon=2),
                                       MODEL))
    assert not first.compiled and not second.compiled
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "no C compiler found" in warnings[0].getMessage()
    assert "no-such-compiler-xyz" in warnings[0].getMessage()
    assert _libraries(in_cache) == before
    ctrl = CecController(OPTIONS)  # and the controller runs on the fallback
    ctrl.reset(scenario, MODEL)
    u = ctrl.act(0, scenario.reference.sample(np.arange(1))[0])
    assert np.all(np.isfinite(u)) and not ctrl.info()["compiled"]
    assert ctrl.solving.rescues == 0 and ctrl.solver_failures == 0


def test_native_code_only_where_the_compiler_says_what_it_means(tmp_path):
    # a compiler that cannot report its target (here: one that fails every call) gets
    # no CPU flags; gcc reports one, and what it resolves to names the library
    fake = tmp_path / "cc-without-targets"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    assert compiled.cpu_target(str(fake)) == ((), "")
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not on PATH: nothing to resolve -march=native with")
    flags, cpu = compiled.cpu_target(gcc)
    assert flags == (compiled.NATIVE,) and len(cpu) == 16


def test_codegen_off_compiles_nothing(in_cache):
    before = _libraries(in_cache)
    options = dataclasses.replace(OPTIONS, horizon=2, codegen="off")
    solvers = CecSolvers(CecProblem(load_scenario("lissajous"), options, MODEL))
    assert not solvers.compiled and _libraries(in_cache) == before


def test_codegen_option_is_checked():
    with pytest.raises(OptionError, match="codegen"):
        CecOptions(codegen="fast")


def test_bench_cec_runs_on_mujoco_with_noisy_seeds(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["bench", "cec", "--sim", "mujoco", "--seeds", "2", "--set",
                 "time.duration=2", "--set", "cec.horizon=2", "--set", "cec.codegen=off",
                 "--json", str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    assert data["sim"] == "mujoco" and data["steps"] == 4
    assert data["fast_controller_info"]["model"]["name"] == "identified"
    noisy = data["noisy"]
    assert noisy["seeds"] == [0, 1] and len(noisy["tracking_error"]) == 2
    assert 0 < noisy["median_ms"] <= noisy["p99_ms"]
    assert noisy["collisions"] == [0, 0]
    assert "noise on, seeds 0..1" in capsys.readouterr().out


def test_two_processes_asking_at_once_compile_one_library(tmp_path):
    """Two processes that build the same new problem at the same time (the bench's workers
    do): one compiles, the other waits for it and loads the library it made."""
    import os
    import subprocess
    import sys

    if compiled.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    code = ("import logging, sys; logging.basicConfig(level=logging.INFO, stream=sys.stdout)\n"
            "from tracking.controllers.cec import CecOptions, CecProblem, CecSolvers\n"
            "from tracking.plants.prediction import EulerModel\n"
            "from tracking.problem.scenario import load_scenario\n"
            "s = CecSolvers(CecProblem(load_scenario('circle'), CecOptions(horizon=2, "
            "codegen='on', solver='ipopt'), EulerModel()))\n"
            "print('COMPILED', s.compiled)\n")
    env = {**os.environ, compiled.CACHE_ENV: str(tmp_path)}
    env.pop(compiled.SWITCH_ENV, None)
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert all("COMPILED True" in o for o in outs), outs
    assert sum("compiling CEC's NLP" in o for o in outs) == 1, outs
    assert len(list(tmp_path.glob("*.so"))) == 1
