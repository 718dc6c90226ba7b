"""Gymnasium environments of the suite's tasks: registered, checked by Gymnasium's own
env_checker with no error and no warning, reseeded by reset(seed), rendered offscreen."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tracking.interfaces.gym as tgym
from tracking.interfaces import suite


def test_every_suite_task_has_a_registered_id():
    assert len(tgym.ENV_IDS) == len(suite.ALL_TASKS) == len(set(tgym.ENV_IDS))
    for env_id in tgym.ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", tgym.ENV_IDS)
def test_check_env_passes_without_a_warning(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.close()
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", [i for i in tgym.ENV_IDS if "noisy" in i][:2])
def test_reset_with_a_seed_repeats_the_noisy_episode_and_other_seeds_differ(env_id):
    env = gym.make(env_id)

    def episode(seed):
        obs, info = env.reset(seed=seed)
        poses = [info["pose"]]
        for k in range(6):
            poses.append(env.step(np.full(2, 0.3 if k % 2 else -0.2))[4]["pose"])
        return np.array(poses)

    a, b, c = episode(5), episode(5), episode(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[1:] - a[0], c[1:] - c[0])  # the noise differs, not only the start
    env.close()


def test_rgb_array_rendering_shows_the_arena():
    env = gym.make(tgym.ENV_IDS[0], render_mode="rgb_array", render_width=160,
                   render_height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 5.0
    env.close()


def test_an_episode_runs_to_the_time_limit_and_truncates():
    env = gym.make(tgym.env_id("diffdrive", "circle"), time_limit=3.0)
    env.reset(seed=1)
    steps, truncated = 0, False
    while not truncated:
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated and 0.0 <= reward <= 1.0
        steps += 1
    assert steps == 6
    env.close()


def test_the_readmes_gymnasium_example_runs(tmp_path):
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    section = (root / "README.md").read_text().split("## Gymnasium", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300, env=dict(os.environ, PYTHONPATH=str(root)))
    assert out.returncode == 0, out.stderr
    assert re.fullmatch(r"baseline: return \d+\.\d over 240 steps\n", out.stdout)
