"""The safety filters' and GPI's step cost on MuJoCo with the identified model's numeric
rollouts three ways: compiled C looping over the poses (the code's way where a C compiler
is found), a CasADi function in its virtual machine (the way without one) and plain numpy
(the way before both), side by side in one process on one scenario, seed 0, twice each,
interleaved.

    python scripts/filter_cost.py [SCENARIO]

Prints per case the median ms a step, the tracking_error and the collision steps: the
trajectories are the same both ways, so only the time differs (docs/safety.md).
"""
import os
import statistics
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
from tracking.controllers import make_controller
from tracking.experiments.run import run
from tracking.plants import actuated, make_simulator, plant_scenario
from tracking.plants.actuated import ActuatedUnicycle
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import load_scenario

FAST_STEP, FAST_PATH = ActuatedUnicycle.step, ActuatedUnicycle.path_array
COMPILED_BATCH = actuated.compiled_batch
WAYS = ("numpy", "casadi", "compiled")
CASES = [("gpi", None), ("baseline", {"filter": True, "method": "sampled"}),
         ("baseline", {"filter": True, "method": "kernel"}),
         ("baseline", {"filter": True, "method": "probability"}), ("baseline", None)]


def numpy_step(self, x, u, u_prev, dt):
    return self.path(x, u, u_prev, dt, 1)[-1]


def use(way: str, model: ActuatedUnicycle) -> None:
    """The identified model's numeric rollouts one of the ``WAYS``."""
    fast = way != "numpy"
    ActuatedUnicycle.step = FAST_STEP if fast else numpy_step
    ActuatedUnicycle.path_array = FAST_PATH if fast else PlantModel.path_array
    actuated.compiled_batch = COMPILED_BATCH if way == "compiled" else (lambda fn, kind: None)
    model.__dict__.pop("_path_functions", None)  # built again the chosen way


def main() -> None:
    sc = plant_scenario("mujoco", load_scenario(sys.argv[1] if len(sys.argv) > 1
                                                else "lissajous"))
    sim = make_simulator("mujoco", sc)
    model = sim.prediction_model()  # the one every run's controller and filter share
    sim.close()
    res: dict = {}
    for _ in range(2):
        for way in WAYS:
            use(way, model)
            for ctrl, opts in CASES:
                c = make_controller(ctrl, None, opts) if opts else make_controller(ctrl)
                r = run(sc, make_simulator("mujoco", sc), c, seed=0)
                key = (ctrl, opts.get("method", "sampled") if opts else "no filter", way)
                res.setdefault(key, []).append((r.metrics["step_time_ms"]["median"],
                                                r.metrics["tracking_error"],
                                                r.metrics["collisions"]))
    for (ctrl, filt, how), v in res.items():
        print(f"{ctrl:8s} {filt:11s} {how:8s} median {statistics.median(x[0] for x in v):.3f}"
              f" ms/step, tracking_error {v[0][1]:.2f}, collision steps {v[0][2]}")


if __name__ == "__main__":
    main()
