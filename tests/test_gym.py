"""Gymnasium environments of the suite's tasks: registered, checked by Gymnasium's own
env_checker with no error and no warning, reseeded by reset(seed), rendered offscreen; and
the suite's dm_control environments through shimmy's wrapper, checked by the same checker."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import shimmy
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


def robot_pixels(physics, height, width, camera="top"):
    """(rows, cols) of the pixels where the camera sees one of the robot's geoms."""
    model = physics.model
    seg = physics.render(height=height, width=width, camera_id=camera, segmentation=True)
    base = model.name2id("base", "body")
    robot = [g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] == base]
    return np.nonzero((seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & np.isin(seg[..., 0], robot))


def test_rgb_array_rendering_is_the_chosen_camera_at_the_chosen_size_and_shows_the_robot():
    env = gym.make(tgym.ENV_IDS[0], render_mode="rgb_array", render_width=160,
                   render_height=120)
    env.reset(seed=0)
    physics = env.unwrapped.dm_env.physics
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, physics.render(height=120, width=160, camera_id="top"))
    before = robot_pixels(physics, 120, 160)
    for _ in range(4):  # drive on: the frame changes where the robot was and is, only there
        env.step(np.array([1.0, 0.0]))
    moved = np.any(env.render() != frame, axis=-1)
    after = robot_pixels(physics, 120, 160)
    assert moved[before].all() and moved[after].all() and moved.mean() < 0.02
    overview = gym.make(tgym.ENV_IDS[0], render_mode="rgb_array", render_width=160,
                        render_height=120, render_camera="overview")
    overview.reset(seed=0)
    other = overview.render()
    np.testing.assert_array_equal(other, overview.unwrapped.dm_env.physics.render(
        height=120, width=160, camera_id="overview"))
    assert np.any(other != frame, axis=-1).mean() > 0.5
    blind = gym.make(tgym.ENV_IDS[0])
    blind.reset(seed=0)
    assert blind.render() is None  # no render_mode: no frame
    blind.close()
    overview.close()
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


# --------------------------------------------------------------- through shimmy

# What check_env says of any dm_control environment through shimmy: dm_control's unbounded
# observation specs become infinite Box bounds, and the wrapper has no render mode set.
SHIMMY_NOTES = ("observation space maximum value is infinity",
                "observation space minimum value is -infinity",
                "Not able to test alternative render modes")


@pytest.mark.parametrize("domain, task", suite.ALL_TASKS, ids=[t for _, t in suite.ALL_TASKS])
def test_check_env_passes_through_shimmy_on_every_task(domain, task):
    env = shimmy.DmControlCompatibilityV0(suite.load(domain, task))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # the noisy tasks failed: "Deterministic step observations ..."
    env.close()
    others = [str(w.message) for w in caught
              if not any(note in str(w.message) for note in SHIMMY_NOTES)]
    assert others == []


def shimmy_episode(env, seed, steps=5):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        out.append(env.step(np.array([0.5, 0.4 if k % 2 else -0.3]))[0])
    return {key: np.stack([o[key] for o in out]) for key in out[0]}


@pytest.mark.parametrize("random", [None, 5])
def test_shimmys_reset_with_a_seed_repeats_a_noisy_episode(random):
    env = shimmy.DmControlCompatibilityV0(suite.load("diffdrive", "circle_noisy", task_kwargs={
        "random": random, "random_start": False}))  # the fixed start: what differs is noise
    a, b, c = shimmy_episode(env, 5), shimmy_episode(env, 5), shimmy_episode(env, 6)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert not np.array_equal(a["pose"], c["pose"])
    env.close()
