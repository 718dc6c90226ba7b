"""Controller plugins (issue 21): entry points and module:Class paths everywhere a
controller is named, `tracking controllers`, one line for a broken plugin, and the worked
example of docs/extending.md, whose fenced blocks run here in order."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.test_readme import readme_blocks
from tracking import controllers as registry_module
from tracking.controllers import (
    CONTROLLERS,
    PluginError,
    controller_class,
    make_controller,
    plugins,
)
from tracking.experiments import registry
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.problem.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "extending.md"
EXAMPLE = ROOT / "examples" / "pure_pursuit"

BROKEN = '''
import numpy as np
from tracking.controllers import Controller


class NoAct(Controller):
    name = "no_act"


class NotAController:
    name = "not_a_controller"

    def act(self, k, state):
        return np.zeros(2)


class WrongShape(Controller):
    name = "wrong_shape"

    def act(self, k, state):
        return np.zeros(3)


class NaNControl(Controller):
    name = "nan_control"

    def act(self, k, state):
        return np.array([np.nan, 0.0]) if k == 2 else np.zeros(2)


class OutOfBox(Controller):
    name = "out_of_box"

    def act(self, k, state):
        return np.array([100.0, 0.0])
'''


@pytest.fixture
def clean_registry(monkeypatch):
    """The controller registry and TRACKING_CONTROLLERS as they were, after the test."""
    saved = dict(CONTROLLERS), dict(registry_module.PLUGINS)
    monkeypatch.setenv(plugins.ENV, os.environ.get(plugins.ENV, ""))
    yield
    CONTROLLERS.clear()
    CONTROLLERS.update(saved[0])
    registry_module.PLUGINS.clear()
    registry_module.PLUGINS.update(saved[1])


@pytest.fixture
def broken(tmp_path, monkeypatch, clean_registry):
    """A folder on the path with the broken plugins and one that fails to import."""
    (tmp_path / "broken_plugins.py").write_text(BROKEN)
    (tmp_path / "broken_import.py").write_text("import no_such_module_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


CASES = [
    ("broken_import:Thing", "cannot import module 'broken_import': ModuleNotFoundError: "
     "No module named 'no_such_module_xyz'"),
    ("broken_plugins:Missing", "module 'broken_plugins' has no 'Missing'"),
    ("broken_plugins:NoAct", "does not define act(k, state)"),
    ("broken_plugins:NotAController", "is not a subclass of tracking.controllers.Controller"),
    ("broken_plugins:WrongShape", "controller wrong_shape at step 0: returned a control of "
     "shape (3,), expected 2 numbers"),
    ("broken_plugins:NaNControl", "controller nan_control at step 2: returned [nan, 0.0], "
     "not a finite control"),
    ("broken_plugins:OutOfBox", "controller out_of_box at step 0: returned (v, ω) = "
     "[100.0, 0.0], outside the control box"),
]


@pytest.mark.parametrize("spec, reason", CASES, ids=[c[0] for c in CASES])
def test_a_broken_plugin_is_one_line_and_exit_2(cli, broken, spec, reason):
    code, out, err = cli("run", "--controller", spec, "--set", "time.duration=10",
                         "--no-progress")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("tracking run: error: ") and reason in err, err
    name = spec.partition(":")[2] if "step" not in reason else reason.split()[1]
    assert spec in err or name in err  # the line names the plugin


@pytest.mark.parametrize("spec, reason", CASES[4:], ids=[c[0] for c in CASES[4:]])
def test_a_plugin_with_bad_controls_is_a_failed_row_of_a_sweep(cli, broken, tmp_path,
                                                               spec, reason):
    out_dir = tmp_path / "sweep"
    code, out, err = cli("sweep", "--controllers", spec, "--set", "time.duration=10",
                         "--seeds", "0", "--workers", "1", "--out", out_dir, "--no-progress")
    assert code == 0, err
    rows = [json.loads(line) for line in (out_dir / "runs.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["status"] == "failed"
    assert rows[0]["controller"] == reason.split()[1]  # the class's name
    assert rows[0]["error"] == f"ControlError: {reason}" or reason in rows[0]["error"]
    assert "failed: " in out and reason.split(":")[0] in out


@pytest.mark.parametrize("spec, reason", CASES[:4], ids=[c[0] for c in CASES[:4]])
def test_a_plugin_that_does_not_load_stops_a_sweep_in_one_line(cli, broken, tmp_path,
                                                               spec, reason):
    code, _, err = cli("sweep", "--controllers", f"baseline,{spec}", "--seeds", "0",
                       "--out", tmp_path / "sweep", "--no-progress")
    assert code == 2 and err.count("\n") == 1 and reason in err and spec in err, err
    assert not (tmp_path / "sweep").exists()


def test_an_unknown_name_lists_what_is_installed(cli):
    code, _, err = cli("run", "--controller", "nope", "--no-progress")
    assert code == 2 and err.count("\n") == 1
    assert "unknown controller 'nope'" in err and "baseline, cec, gpi" in err
    assert "module:Class" in err


def test_a_module_path_takes_its_class_name_as_namespace(broken, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    spec = "pure_pursuit.controller:PurePursuit"
    with pytest.raises(Exception, match="unknown option namespace"):
        registry.options_class("pure_pursuit")  # not known before it is named
    cls = controller_class(spec)
    assert cls.name == "pure_pursuit" and CONTROLLERS["pure_pursuit"] == spec
    assert f"pure_pursuit={spec}" in os.environ[plugins.ENV]  # for worker processes
    # --set pure_pursuit.KEY reaches its Options with the built-ins' checks
    assert registry.build("pure_pursuit", {"lookahead": 4}).lookahead == 4
    with pytest.raises(Exception, match="pure_pursuit.lookahead: must be >= 1"):
        registry.build("pure_pursuit", {"lookahead": 0})
    with pytest.raises(Exception, match="pure_pursuit.lookahed: unknown option"):
        registry.build("pure_pursuit", {"lookahed": 1})
    # the safety filter wraps it like any controller
    sc = load_scenario("lissajous", {"time.duration": 10})
    alone = run(sc, make_simulator("kinematic", sc), make_controller(spec), seed=0)
    filtered = make_controller(spec, {"lookahead": 2}, {"filter": True})
    # (the default filter: safety.method = probability)
    assert type(filtered).__name__ == "ProbabilityFilter" and filtered.name == "pure_pursuit"
    res = run(sc, make_simulator("kinematic", sc), filtered, seed=0)
    assert res.controller == alone.controller == "pure_pursuit"
    assert res.counters["interventions"] > 0 and alone.metrics["collisions"] > 0
    assert res.metrics["collisions"] == 0


def test_a_class_name_taken_by_a_built_in_is_refused(broken):
    (broken / "shadow.py").write_text(textwrap.dedent('''
        from tracking.controllers.baseline import BaselineController

        class Mine(BaselineController):
            pass  # keeps the name "baseline"
    '''))
    with pytest.raises(PluginError, match=r"name 'baseline' is taken by .*\(a built-in\)"):
        controller_class("shadow:Mine")
    assert CONTROLLERS["baseline"].startswith("tracking.controllers.baseline")


def test_reserved_names_are_the_other_namespaces():
    assert plugins.RESERVED == registry.SCENARIO_TABLES | {"safety", "video"}


def test_a_nan_control_under_the_safety_filter_is_still_one_line(cli, broken):
    code, _, err = cli("run", "--controller", "broken_plugins:NaNControl", "--set",
                       "time.duration=10", "--set", "safety.filter=true", "--no-progress")
    assert code == 2 and err.count("\n") == 1 and "nan_control" in err, err


# --- an installed package: entry points, and the worked example of docs/extending.md ----

def _env(site: Path, cwd: Path) -> dict[str, str]:
    bin_dir = cwd / ".bin"
    bin_dir.mkdir(exist_ok=True)
    shim = bin_dir / "tracking"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m tracking "$@"\n')
    shim.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k != plugins.ENV}
    return dict(env, PYTHONPATH=f"{ROOT}{os.pathsep}{site}", PLUGIN_DIR=str(site),
                PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", MUJOCO_GL="egl",
                XDG_CACHE_HOME=str(cwd / ".cache"))


def test_an_entry_point_that_fails_to_import_is_one_line(tmp_path):
    site = tmp_path / "site"
    info = site / "broken_ep-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-ep\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[tracking.controllers]\nbroken_ep = broken_ep_module:Thing\ncec = x:Y\n")
    env = _env(site, tmp_path)
    proc = subprocess.run([sys.executable, "-m", "tracking", "run", "--controller",
                           "broken_ep"], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert ("controller plugin broken_ep (broken_ep_module:Thing): cannot import module "
            "'broken_ep_module': ModuleNotFoundError") in proc.stderr
    listing = subprocess.run([sys.executable, "-m", "tracking", "controllers"], env=env,
                             cwd=tmp_path, capture_output=True, text=True)
    assert listing.returncode == 0, listing.stderr
    assert "broken_ep  (plugin, broken_ep_module:Thing, entry point of broken-ep 0.1)" \
        in listing.stdout and "error: controller plugin broken_ep" in listing.stdout
    assert "cec  (refused: x:Y, entry point of broken-ep 0.1): name 'cec' is taken" \
        in listing.stdout  # a built-in's name stays the built-in's


DOC_BLOCKS = readme_blocks(DOC.read_text(encoding="utf-8"))


def test_the_docs_code_is_the_examples():
    """The controller and the entry point the doc shows are the example package's."""
    shown = [b.code for b in DOC_BLOCKS if b.skip and "examples/pure_pursuit" in b.skip]
    assert (EXAMPLE / "pure_pursuit" / "controller.py").read_text() in shown
    pyproject = (EXAMPLE / "pyproject.toml").read_text()
    assert any(code in pyproject and "entry-points" in code for code in shown)


def test_the_worked_example_runs_as_the_doc_says(tmp_path):
    """Every runnable block of docs/extending.md, in order, in one folder: the example
    installed by pip (into a folder of its own, so the environment is left as it was),
    then run, swept, tuned, benched and filtered; the result files hold its figures."""
    shutil.copytree(EXAMPLE, tmp_path / "examples" / "pure_pursuit")  # builds stay there
    env = _env(tmp_path / "site", tmp_path)
    runnable = [b for b in DOC_BLOCKS if not b.skip]
    assert sum(b.kind == "shell" for b in runnable) >= 6
    for block in runnable:
        assert block.kind in ("shell", "python"), block.id
        cmd = (["bash", "-euo", "pipefail", "-c", block.code] if block.kind == "shell"
               else [sys.executable, "-c", block.code])
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, f"{DOC.name}:{block.line}:\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr and "not used by this run" not in proc.stderr
    result = json.loads((tmp_path / "run.json").read_text())
    assert result["controller"] == "pure_pursuit" and result["steps"] == 20
    assert np.isfinite(result["metrics"]["tracking_error"])
    filtered = json.loads((tmp_path / "filtered.json").read_text())
    assert filtered["controller"] == "pure_pursuit" and "safety" in filtered["controller_info"]
    assert filtered["counters"]["interventions"] > 0 and filtered["metrics"]["collisions"] == 0
    rows = [json.loads(line) for line in (tmp_path / "sweep" / "runs.jsonl").read_text()
            .splitlines()]
    mine = sorted(r["seed"] for r in rows if r["controller"] == "pure_pursuit")
    assert mine == [0, 1, 2] and all(r["status"] == "ok" for r in rows)
    bench = json.loads((tmp_path / "bench.json").read_text())
    assert bench["controllers"] == ["baseline", "pure_pursuit"]
    text = json.dumps(bench)
    assert '"controller": "pure_pursuit"' in text and not bench.get("failed")
    trials = [json.loads(line) for line in (tmp_path / "study" / "runs.jsonl").read_text()
              .splitlines()]
    assert trials and {r["controller"] for r in trials} == {"pure_pursuit"}
    assert all(r["status"] == "ok" for r in trials)
