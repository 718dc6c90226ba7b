"""scripts/tuned_table.py, the README's before/after table of the tuned defaults: its
"before" is the report's cost, and a quick run of it tabulates real runs of both sides."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

from tracking.controllers.cec import CecOptions
from tracking.controllers.gpi.options import GPIOptions
from tracking.problem.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "tuned_table.py"


def _module():
    sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location("tuned_table", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_before_is_the_report_cost_and_differs_from_every_default_it_names():
    before = dict(_module().BEFORE)
    report = load_scenario("report").cost
    assert before["cost.Q"] == report.Q[0][0] and before["cost.q"] == report.q
    assert before["cost.R"] == report.R[0][0] and before["cost.gamma"] == report.gamma
    assert before["cost.heading"] == report.heading
    # the defaults tuning changed differ from their "before" values
    default = load_scenario("lissajous").cost
    now = {"cost.R": default.R[0][0], "cost.heading": default.heading,
           "cec.chance_eps": CecOptions().chance_eps, "gpi.margin": GPIOptions().margin}
    for key, value in now.items():
        assert before[key] != value, key


def test_a_quick_run_tabulates_both_sides_of_real_runs():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--controllers", "cec", "--sims", "kinematic",
         "--default-seeds", "0", "--held-out-seeds", "0", "--workers", "1",
         "--set", "time.duration=5"],
        capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| default")
            or line.startswith("| held-out")]
    assert len(rows) == 2
    assert "held-out generated (15)" in rows[1]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        before, after = float(cells[4]), float(cells[5])
        assert before > 0 and after > 0 and before != after  # two costs, two answers
        assert re.fullmatch(r"\d+/\d+", cells[7]) and re.fullmatch(r"\d+/\d+", cells[8])
    assert cells[7].endswith("/15")  # the held-out set: 15 scenarios x 1 seed
    assert "both: time.duration=5" in proc.stdout
