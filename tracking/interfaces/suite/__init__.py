"""The tracking problem as a dm_control task suite.

```python
import numpy as np

from tracking.interfaces import suite

env = suite.load("diffdrive", "lissajous_noisy", task_kwargs={"random": 0})
spec = env.action_spec()
time_step = env.reset()
while not time_step.last():
    time_step = env.step(np.random.uniform(spec.minimum, spec.maximum))
```

Domains are modules with a ``SUITE`` registry (``dm_control.utils.containers.TaggedTasks``);
``ALL_TASKS`` lists every ``(domain, task)`` pair, ``BENCHMARKING`` those tagged
``benchmarking`` (actions normalised to [-1, 1]), ``REWARD_VIZ`` those that colour the
robot by the reward, as in ``dm_control.suite``; dm_control's own ``suite_test.py`` passes
with these in place of its suite's.
:func:`rollout` drives an environment with one of the project's controllers.
"""

from __future__ import annotations

import collections
from typing import Any

from tracking.interfaces.suite import diffdrive
from tracking.interfaces.suite.adapter import EnvironmentSimulator, SuiteRollout, rollout

_DOMAINS = {"diffdrive": diffdrive}


def _get_tasks(tag: str | None) -> tuple[tuple[str, str], ...]:
    """(domain, task) pairs, all of them or those with ``tag``."""
    result = []
    for domain_name in sorted(_DOMAINS):
        tasks = _DOMAINS[domain_name].SUITE
        if tag is not None:
            tasks = tasks.tagged(tag)
        result.extend((domain_name, task_name) for task_name in tasks)
    return tuple(result)


def _get_tasks_by_domain(tasks) -> dict[str, tuple[str, ...]]:
    result = collections.defaultdict(list)
    for domain_name, task_name in tasks:
        result[domain_name].append(task_name)
    return {k: tuple(v) for k, v in result.items()}


# Every (domain name, task name) pair.
ALL_TASKS = _get_tasks(tag=None)
# Subsets of ALL_TASKS, by tag.
BENCHMARKING = _get_tasks("benchmarking")  # actions normalised to [-1, 1]
NOISY = _get_tasks("noisy")  # the scenario's state noise on
REPORT = _get_tasks("report")  # the report's problem (the lissajous scenario)
EXTRA = tuple(sorted(set(ALL_TASKS) - set(BENCHMARKING)))
NO_REWARD_VIZ = _get_tasks("no_reward_visualization")  # none: every task colours the robot
REWARD_VIZ = tuple(sorted(set(ALL_TASKS) - set(NO_REWARD_VIZ)))
# Domain name -> its task names.
TASKS_BY_DOMAIN = _get_tasks_by_domain(ALL_TASKS)


def load(domain_name: str, task_name: str, task_kwargs: dict[str, Any] | None = None,
         environment_kwargs: dict[str, Any] | None = None,
         visualize_reward: bool = False):
    """The environment of ``task_name`` in ``domain_name`` (a
    ``dm_control.rl.control.Environment``).

    ``task_kwargs``: the task factory's keyword arguments (``random``, ``time_limit``,
    ``random_start`` (default True: a random initial state each episode; False: the
    scenario's fixed start), ``preview_steps``, ``obstacle_count``; for ``scenario`` also
    ``scenario``, ``overrides``, ``noise``, ``normalised_actions``). ``environment_kwargs``:
    passed to the Environment (``flat_observation``, ``legacy_step``). ``visualize_reward``:
    colour the robot's shell by the reward in rendered frames."""
    if domain_name not in _DOMAINS:
        raise ValueError(f"Domain {domain_name!r} does not exist "
                         f"(domains: {', '.join(sorted(_DOMAINS))}).")
    domain = _DOMAINS[domain_name]
    if task_name not in domain.SUITE:
        raise ValueError(f"Level {task_name!r} does not exist in domain {domain_name!r} "
                         f"(tasks: {', '.join(domain.SUITE)}).")
    kwargs = dict(task_kwargs or {})
    if environment_kwargs is not None:
        kwargs["environment_kwargs"] = environment_kwargs
    env = domain.SUITE[task_name](**kwargs)
    env.task.visualize_reward = visualize_reward
    env.task.task_name = f"{domain_name}/{task_name}"
    return env


__all__ = ["ALL_TASKS", "BENCHMARKING", "EXTRA", "NOISY", "NO_REWARD_VIZ", "REPORT",
           "REWARD_VIZ", "TASKS_BY_DOMAIN", "EnvironmentSimulator", "SuiteRollout", "load",
           "rollout"]
