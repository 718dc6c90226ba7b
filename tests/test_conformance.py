"""Conformance to the interfaces the field's tools check: dm_control's own suite_test.py,
unmodified, pointed at tracking.interfaces.suite; dm_env's EnvironmentTestMixin on every task."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import unittest
from pathlib import Path

import numpy as np
from dm_env import test_utils

from tracking.interfaces import suite

ROOT = Path(__file__).resolve().parent.parent

# Runs dm_control's installed suite_test.py as it is, with the attributes of
# dm_control.suite that it reads pointed at tracking.interfaces.suite, and prints the outcome.
SUITE_TEST = """
import json, sys, unittest
from absl import flags
import tracking.interfaces.suite as ours
from dm_control import suite
for name in ("ALL_TASKS", "BENCHMARKING", "TASKS_BY_DOMAIN", "REWARD_VIZ", "load"):
    setattr(suite, name, getattr(ours, name))
flags.FLAGS(["suite_test"])
from dm_control.suite import suite_test
tests = unittest.defaultTestLoader.loadTestsFromTestCase(suite_test.SuiteTest)
result = unittest.TextTestRunner(stream=sys.stderr, verbosity=0).run(tests)
print(json.dumps({"file": suite_test.__file__, "run": result.testsRun,
                  "failures": [str(t) for t, _ in result.failures + result.errors],
                  "skipped": len(result.skipped)}))
"""


def test_dm_controls_own_suite_test_passes_on_every_task():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", SUITE_TEST], capture_output=True, text=True,
                         timeout=600, cwd=ROOT, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    outcome = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(outcome["file"]).name == "suite_test.py" and "site-packages" in outcome["file"]
    tasks = len(suite.ALL_TASKS)
    # test_constants, then 8 tests per task and the reward-colour test per REWARD_VIZ task
    assert outcome["run"] == 1 + 8 * tasks + len(suite.REWARD_VIZ)
    assert set(suite.REWARD_VIZ) == set(suite.ALL_TASKS)
    assert outcome["failures"] == [] and outcome["skipped"] == 0, outcome


# --------------------------------------------------------------- dm_env's test mixin


def _mixin_case(domain: str, task: str) -> type:
    class Case(test_utils.EnvironmentTestMixin, unittest.TestCase):
        def make_object_under_test(self):  # 4 control steps an episode, so episodes end
            return suite.load(domain, task, task_kwargs={"random": 0, "time_limit": 2.0})

        def make_action_sequence(self):
            spec = self.environment.action_spec()
            rng = np.random.default_rng(1)
            for _ in range(10):
                yield rng.uniform(spec.minimum, spec.maximum)

    Case.__name__ = Case.__qualname__ = f"TestDmEnv_{task}"
    return Case


for _domain, _task in suite.ALL_TASKS:
    globals()[f"TestDmEnv_{_task}"] = _mixin_case(_domain, _task)
