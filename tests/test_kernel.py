"""The robust viability kernel and the filter on it (issue 22), on the kinematic plant:
real kernels, real runs; the rollouts that judge the filter are written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.controllers.kernel import Kernel, KernelSpec, kernel_for, leave_probability
from tracking.experiments.run import run
from tracking.plants import make_simulator, plant_scenario
from tracking.plants.prediction import EulerModel
from tracking.problem.scenario import load_scenario

SCENARIO = "tracking/scenarios/generated/gen-11-000.toml"  # the baseline alone collides


@pytest.fixture(scope="module")
def scenario():
    return plant_scenario("kinematic", load_scenario(SCENARIO))


@pytest.fixture(scope="module")
def kernel(cache, scenario) -> Kernel:
    return kernel_for(scenario, EulerModel(), KernelSpec())


@pytest.fixture(scope="module")
def kfilter(cache, scenario, kernel):
    c = make_controller("baseline", None, {"filter": True, "method": "kernel"})
    c.reset(scenario, EulerModel())
    return c


def test_doomed_state_is_outside_and_open_space_inside(kernel, scenario):
    cx, cy, r = scenario.arena.obstacles[1]  # (0.07, 1.90), r 0.50
    # facing the obstacle, 0.08 m from it: one period's noise box (0.12 m) reaches it
    doomed = np.array([cx, cy - r - 0.08, math.pi / 2])
    assert not kernel.contains(doomed, np.zeros(2))
    # facing a wall 0.1 m away: noise pushes it in before it can turn away
    assert not kernel.contains(np.array([2.9, 0.0, 0.0]), np.zeros(2))
    # the open middle of the arena, every heading
    for th in np.linspace(-math.pi, math.pi, 16, endpoint=False):
        assert kernel.contains(np.array([1.5, -2.0, th]), np.zeros(2))
    assert 0.5 < kernel.info["viable_cells"] / kernel.info["free_cells"] < 1.0


def test_chosen_control_keeps_every_corner_of_the_box_inside(kernel, kfilter, scenario):
    """1,000 grid states of the kernel, a random nominal control each: the filter's control,
    rolled out here by the Euler step, sends all 8 corners of the disturbance box into
    kernel cells, and those cells are clear of every obstacle and wall."""
    rng = np.random.default_rng(0)
    p, t, i, j = np.nonzero(kernel.viable)
    pick = rng.choice(len(i), 1000, replace=False)
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    dt = scenario.dt
    corners = np.array([[sx, sy, st] for sx in (-1, 1) for sy in (-1, 1) for st in (-1, 1)])
    changed = 0
    for n in pick:
        x = np.array([kernel.x[i[n]], kernel.y[j[n]], kernel.theta[t[n]]])
        nominal = rng.uniform(lo, hi)
        u = kfilter.filter(x, nominal)
        changed += not np.array_equal(u, nominal)
        assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
        nxt = x + dt * np.array([math.cos(x[2]) * u[0], math.sin(x[2]) * u[0], u[1]])
        box = nxt + corners * np.array(kernel.box)
        assert kernel.contains(box, u).all(), (x, nominal, u)
        assert (scenario.arena.clearance(box[:, :2], scenario.robot.radius) >= 0).all()
    assert 0 < changed < 1000  # some nominal controls were kept, some replaced


def test_filtered_baseline_no_longer_collides(cache, scenario):
    sim = make_simulator("kinematic", scenario)
    alone = run(scenario, sim, make_controller("baseline"), seed=0)
    assert alone.metrics["collisions"] > 0
    sim = make_simulator("kinematic", scenario)
    c = make_controller("baseline", None, {"filter": True, "method": "kernel"})
    res = run(scenario, sim, c, seed=0)
    assert res.metrics["collisions"] == 0
    assert res.metrics["min_clearance"] > 0.0
    safety = c.info()["safety"]
    assert safety["method"] == "kernel" and safety["interventions"] > 0
    assert c.counters()["interventions"] == safety["interventions"]
    assert safety["leave_probability"] == pytest.approx(leave_probability(3.0))


def test_leave_probability_follows_k():
    assert leave_probability(3.0) == pytest.approx(1 - (1 - 0.0026998) ** 3, rel=1e-4)
    assert leave_probability(2.0) > leave_probability(3.0) > leave_probability(4.0)


def test_start_outside_warns_once_and_steers_out(cache, scenario, caplog):
    c = make_controller("baseline", None, {"filter": True, "method": "kernel"})
    c.reset(scenario, EulerModel())
    x = np.array([2.95, 0.0, 0.0])  # facing the wall, 0.05 m from it
    with caplog.at_level("WARNING", logger="tracking"):
        u = c.filter(x, np.array([1.0, 0.0]), 0)
        c.filter(x, np.array([1.0, 0.0]), 1)
    warnings = [r for r in caplog.records if "outside the safe set" in r.message]
    assert len(warnings) == 1 and "\n" not in warnings[0].message
    assert u[0] < 1.0  # not on into the wall
    assert c.interventions == 2 and c.outside_steps == 2


def test_cache_roundtrip_and_damaged_file(kernel, scenario, tmp_path):
    """Both computed sets (the kernel, the safe-probability set) read back what they wrote,
    and a damaged file is one line naming it."""
    from tracking.controllers.safe_probability import (
        ProbabilitySpec,
        SafeProbability,
        compute_probability,
    )
    from tracking.core.errors import UserError

    safe = compute_probability(scenario, EulerModel(), ProbabilitySpec(cell=0.2, headings=8))
    for made, cls, array, words in ((kernel, Kernel, "viable", "safety kernel file"),
                                    (safe, SafeProbability, "W", "safe-probability file")):
        path = tmp_path / f"{array}.npz"
        made.save(path)
        back = cls.load(path)
        assert back.key == made.key
        assert np.array_equal(getattr(back, array), getattr(made, array))
        path.write_bytes(b"not a set")
        with pytest.raises(UserError, match=f"not a readable {words}"):
            cls.load(path)


def test_cli_kernel_plot(cache, tmp_path, capsys):
    from tracking.interfaces.cli import main

    png = tmp_path / "kernel.png"
    assert main(["safety", "kernel", "--scenario", SCENARIO, "--set", "safety.method=kernel",
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "viable:" in out and png.stat().st_size > 10_000
    assert main(["safety", "kernel", "--scenario", SCENARIO, "--set", "safety.method=kernel",
                 "--set", "safety.k=-1"]) == 2
    assert "safety.k" in capsys.readouterr().err
    # the sampled filter computes no set: refused in one line
    assert main(["safety", "kernel", "--scenario", SCENARIO, "--set",
                 "safety.method=sampled"]) == 2
    err = capsys.readouterr().err
    assert "safety.method=sampled" in err and len(err.strip().splitlines()) == 1


def _box_in(kernel: Kernel, cells: np.ndarray, y: np.ndarray, p: int) -> bool:
    """Whether every cell (the points nearest a node) that the disturbance box about pose
    ``y`` touches is one of ``cells[p]``, and the box stays on the grid: written out here
    from the definition, node by node."""
    box = np.asarray(kernel.box)

    def touched(nodes, centre, r, h, periodic=False):
        d = np.abs(nodes - centre)
        if periodic:
            d = np.abs((nodes - centre + math.pi) % (2 * math.pi) - math.pi)
        return np.maximum(d - r, 0.0) < h / 2 - 1e-9  # the box reaches the node's cell

    if not (kernel.x[0] - kernel.hx / 2 < y[0] - box[0] and y[0] + box[0] < kernel.x[-1]
            + kernel.hx / 2 and kernel.y[0] - kernel.hy / 2 < y[1] - box[1]
            and y[1] + box[1] < kernel.y[-1] + kernel.hy / 2):
        return False
    ti = touched(kernel.theta, y[2], box[2], kernel.htheta, periodic=True)
    xi = touched(kernel.x, y[0], box[0], kernel.hx)
    yi = touched(kernel.y, y[1], box[1], kernel.hy)
    return bool(cells[p][np.ix_(ti, xi, yi)].all())


def test_coarse_kernel_is_the_greatest_fixed_point_by_brute_force(cache, scenario):
    """On a coarse grid the fast construction gives exactly the set the definition gives,
    iterated here node by node and control by control from the collision-free nodes."""
    from tracking.controllers.kernel import compute_kernel, control_grid

    spec = KernelSpec(cell=0.2, headings=8, n_v=3, n_w=3)  # a box wider than half a cell
    fast = compute_kernel(scenario, EulerModel(), spec)
    U = control_grid(scenario, spec)
    X, Y = np.meshgrid(fast.x, fast.y, indexing="ij")
    clear = scenario.arena.clearance(np.stack([X, Y], -1), scenario.robot.radius)
    K = np.broadcast_to(clear >= 0.5 * math.hypot(fast.hx, fast.hy),
                        fast.viable.shape).copy()
    start = int(K.sum())
    model = EulerModel()
    while True:
        nxt = K.copy()
        for _, t, i, j in zip(*np.nonzero(K), strict=True):
            x = np.array([fast.x[i], fast.y[j], fast.theta[t]])
            nxt[0, t, i, j] = any(_box_in(fast, K, model.step(x, u, u, scenario.dt), 0)
                                  for u in U)
        if np.array_equal(nxt, K):
            break
        K = nxt
    assert 0 < K.sum() < start  # the iteration removed nodes, and kept some
    assert np.array_equal(fast.viable, K)


def test_mujoco_kernel_is_a_fixed_point_by_rollout(cache):
    """On MuJoCo's identified model (coarse grid): from every kernel node some control of
    the grid sends the whole disturbance box into kernel cells and keeps the swept path
    clear, checked by rolling the model out here; the kernel is computed in seconds."""
    from tracking.controllers.kernel import compute_kernel

    sc = plant_scenario("mujoco", load_scenario(SCENARIO))
    model = make_simulator("mujoco", sc, noise=False).prediction_model()
    spec = KernelSpec(cell=0.4, headings=8, prev_v=3, prev_w=3)
    kern = compute_kernel(sc, model, spec)
    assert kern.info["time_s"] < 60 and 0 < kern.info["viable_cells"] < kern.info["free_cells"]
    rng = np.random.default_rng(1)
    p, t, i, j = np.nonzero(kern.viable)
    for n in rng.choice(len(i), 60, replace=False):
        x = np.array([kern.x[i[n]], kern.y[j[n]], kern.theta[t[n]]])
        prev = kern.prev[p[n]]
        found = False
        for q, u in enumerate(kern.prev):
            path = np.stack(model.path(x, u, prev, sc.dt, 16))
            if (sc.arena.clearance(path[:, :2], sc.robot.radius) < 0).any():
                continue
            if _box_in(kern, kern.viable, model.step(x, u, prev, sc.dt), q):
                found = True
                break
        assert found, (x, prev)


def test_one_command_cell_is_the_vectorised_one():
    from tracking.controllers.kernel_grid import prev_cell, prev_cell_one

    prev = np.array([[v, w] for v in np.linspace(0.0, 1.0, 6) for w in np.linspace(-1, 1, 5)])
    rng = np.random.default_rng(1)
    # inside, outside the box and exactly halfway between nodes (rounding ties)
    U = np.vstack([rng.uniform(-0.3, 1.3, (300, 2)), [[0.1, -0.75], [0.3, 0.25], [0.9, 0.75]]])
    cells = prev_cell(prev, (6, 5), U)
    assert [prev_cell_one(prev, (6, 5), u) for u in U] == cells.tolist()
