"""Re-measure the modelling facts behind models/diffdrive.xml (issue 3), each against a
variant of the model that lacks the choice made there. Prints one line per fact.

    python scripts/mujoco_facts.py
"""

from __future__ import annotations

import math
import time

import numpy as np

from tracking.plants._mujoco import mujoco
from tracking.plants.wheels import WheelGeometry
from tracking.plants.world import build_spec
from tracking.problem.scenario import load_scenario

SCENARIO = load_scenario("lissajous", {"robot.start": [-1.0, -1.0, 0.0], "arena.obstacles": []})


def compiled(edit=None) -> mujoco.MjModel:
    spec = build_spec(SCENARIO)
    if edit:
        edit(spec)
    return spec.compile()


def pitch_deg(data) -> float:
    w, x, y, z = data.qpos[3:7]
    return math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))


def yaw_rate(model, data) -> float:
    rot = data.xmat[model.body("base").id].reshape(3, 3)
    return float((rot @ data.qvel[3:6])[2])


def drive(model, commands, seconds=0.5):
    """Apply each (v, ω) for ``seconds``; return per command the time series of
    (t, v, yaw rate) and whether MuJoCo warned."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    wheels = WheelGeometry.from_model(model)
    n = int(round(seconds / model.opt.timestep))
    series = []
    for v, w in commands:
        data.ctrl[:] = wheels.command(v, w)
        rows = []
        for _ in range(n):
            mujoco.mj_step(model, data)
            rot = data.xmat[model.body("base").id].reshape(3, 3)
            fwd = float(rot[:, 0] @ data.qvel[0:3])
            rows.append((data.time, fwd, yaw_rate(model, data)))
        series.append(np.array(rows))
    return series, bool(data.warning.number.sum()), data


def settle_time(rows, target, tol=0.02) -> float:
    """First time after which the yaw rate stays within tol·|target| (+0.01) of target."""
    err = np.abs(rows[:, 2] - target) > tol * abs(target) + 0.01
    if not err.any():
        return 0.0
    last = np.flatnonzero(err)[-1]
    return float(rows[last, 0] - rows[0, 0] + (rows[1, 0] - rows[0, 0]))


def main() -> None:
    cmds = [(0.3, 0.5), (0.6, -0.5), (0.3, 0.5)]

    # 1. Centre of mass: ours between axle and caster vs over the axle.
    def com_over_axle(spec):
        spec.geom("chassis_collision").pos = [0.0, 0.0, 0.003]
    for name, model in (("ours (COM 20 mm behind axle)", compiled()),
                        ("COM over the axle", compiled(com_over_axle))):
        _, _, data = drive(model, [(0.0, 0.0)], 2.0)
        print(f"pitch at rest, {name}: {pitch_deg(data):+.1f} deg")

    # 2. Wheel colliders: sphere (ours) vs cylinder.
    def cylinder_wheels(spec):
        for side in ("left", "right"):
            g = spec.geom(f"{side}_wheel_collision")
            g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            g.size = [0.033, 0.01, 0.0]
            g.alt.zaxis = [0.0, 1.0, 0.0]
    for name, model in (("sphere colliders", compiled()), ("cylinder colliders",
                                                           compiled(cylinder_wheels))):
        series, warned, _ = drive(model, [(0.3, 0.5)], 2.0)
        rate = series[0][-40:, 2].mean()
        print(f"yaw rate for (0.3 m/s, 0.5 rad/s), {name}: {rate:.3f} rad/s "
              f"({100 * (rate / 0.5 - 1):+.1f} %){' WARNING' if warned else ''}")

    # 3. Friction cone: elliptic + impratio 10 (ours) vs pyramidal.
    def pyramidal(spec):
        spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
        spec.option.impratio = 1.0
    for name, model in (("elliptic, impratio 10", compiled()), ("pyramidal, impratio 1",
                                                                compiled(pyramidal))):
        series, _, _ = drive(model, cmds)
        worst = max(np.abs(rows[:, 2] / w - 1)[20:].max() for rows, (_, w) in
                    zip(series[1:], cmds[1:], strict=True))
        settle = max(settle_time(rows, w) for rows, (_, w) in zip(series[1:], cmds[1:],
                                                                   strict=True))
        end = max(abs(rows[-1, 2] / w - 1) for rows, (_, w) in zip(series, cmds, strict=True))
        print(f"yaw rate after a command change, {name}: worst {100 * worst:.0f} % off after "
              f"0.1 s, settled (2 %) in {settle:.2f} s, {100 * end:.1f} % off at step end")

    # 4. Armature on the wheel joints.
    def no_armature(spec):
        for side in ("left", "right"):
            spec.joint(f"{side}_wheel").armature = 0.0
    for name, model in (("armature 0.005 (ours)", compiled()), ("no armature",
                                                                compiled(no_armature))):
        series, warned, _ = drive(model, cmds + [(1.0, 0.0), (0.0, 0.0)])
        ends = [rows[-1, 1:] for rows in series]
        ok = all(np.all(np.abs(e - c) <= 0.05 * np.maximum(np.abs(c), 0.1))
                 for e, c in zip(ends, cmds + [(1.0, 0.0), (0.0, 0.0)], strict=True))
        spread = max(np.std(rows[-20:, 1]) for rows in series)
        print(f"wheel servo, {name}: steps reached within 5 %: {ok}, speed ripple "
              f"{1000 * spread:.1f} mm/s{' WARNING: unstable' if warned else ''}")

    # 5. Physics cost of one 0.5 s control step.
    model = compiled()
    data = mujoco.MjData(model)
    n = int(round(0.5 / model.opt.timestep))
    t0 = time.perf_counter()
    for k in range(200):
        data.ctrl[:] = (10.0, 12.0) if k % 2 else (12.0, 10.0)
        mujoco.mj_step(model, data, n)
    print(f"physics per 0.5 s control step (timestep {model.opt.timestep} s, implicitfast): "
          f"{(time.perf_counter() - t0) / 200 * 1e3:.2f} ms")

    # 6. Offscreen frame time at 640x480, shadows/reflections off vs on.
    model = compiled()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    model.vis.quality.offsamples = 0
    with mujoco.Renderer(model, 480, 640) as r:
        for shadows in (False, True):
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows
            times = []
            for _ in range(20):
                t0 = time.perf_counter()
                r.update_scene(data, camera="top")
                r.render()
                times.append(time.perf_counter() - t0)
            print(f"640x480 frame, shadows and reflections {'on' if shadows else 'off'}: "
                  f"median {1e3 * np.median(times):.1f} ms")


if __name__ == "__main__":
    import argparse

    argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " ")
                            ).parse_args()
    main()
