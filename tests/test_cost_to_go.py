"""CEC beyond its horizon and in narrow passages: the pads that keep a passage the robot
fits through open, the geodesic cost-to-go and GPI's value as the terminal cost. Real
CasADi solves on the real kinematic simulator; distances checked against geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.controllers.cec import CecOptions
from tracking.controllers.cec.cost_to_go import ValueTable
from tracking.controllers.cec.guidance import DETOUR, Geodesic
from tracking.controllers.clearance import PASSAGE_SHARE, PASSAGE_SIGMAS, ClearancePolicy
from tracking.controllers.gpi.grid import Grid
from tracking.controllers.gpi.policy_file import PolicyData
from tracking.core.errors import OptionError
from tracking.experiments.run import run
from tracking.plants.kinematic import KinematicSimulator
from tracking.problem.generate import generate_one
from tracking.problem.scenario import load_scenario

# A 1.5 m circle whose right side runs up between two obstacles 0.25 m apart: CEC's
# stage pads (0.15 m and more) would close the gap for a point robot.
CORRIDOR = """
name = "corridor"
[time]
duration = 30.0
[robot]
start = [1.5, -1.2, 1.5708]
[reference]
kind = "circle"
center = [0.0, 0.0]
radius = 1.5
speed = 0.12
phase = -0.4
[arena]
obstacles = [[1.075, 0.0, 0.3], [1.925, 0.0, 0.3]]
"""


def _gap_crossings(states: np.ndarray) -> int:
    """Steps whose move crosses the line y = 0 between the two obstacles' surfaces."""
    y0, y1 = states[:-1, 1], states[1:, 1]
    cross = (y0 < 0) & (y1 >= 0)
    s = -y0[cross] / (y1[cross] - y0[cross])
    x = states[:-1, 0][cross] + s * (states[1:, 0][cross] - states[:-1, 0][cross])
    return int(np.sum((x > 1.375) & (x < 1.625)))


def test_pads_open_a_passage_the_robot_fits_through_and_only_there(write_scenario):
    sc = load_scenario(write_scenario(CORRIDOR))
    policy = ClearancePolicy.from_options(sc, cec=CecOptions().for_plant())
    gap = 0.25
    cap = sc.robot.radius + PASSAGE_SHARE * (gap / 2 - sc.robot.radius)
    for t in range(1, 10):
        obstacles, walls = policy.stage_pads(t, sc.arena)
        assert policy.stage_pad(t) >= gap / 2  # the uncapped pads close it ...
        assert obstacles == pytest.approx([cap, cap])  # ... the capped ones leave a lane
        assert 2 * obstacles.max() < gap
        assert np.allclose(walls, policy.stage_pad(t))  # the walls are far: untouched
    default = load_scenario("lissajous")
    pol = ClearancePolicy.from_options(default, cec=CecOptions().for_plant())
    for t in range(1, 10):  # no passage the default's pads close: all as before
        obstacles, walls = pol.stage_pads(t, default.arena)
        assert np.allclose(obstacles, pol.stage_pad(t)) and np.allclose(walls, pol.stage_pad(t))


def test_a_passage_the_plan_runs_into_is_opened_before_the_robot_gets_there(
        write_scenario):
    """The pads are capped next to the passages the robot, its reference window or its
    last plan are in. Without the plan a robot waiting at a passage's mouth, farther from
    its midpoint than the gap's half-width and the margin, kept the uncapped pads while its
    plan pressed into the passage: it stalled there (MuJoCo, the regression set's
    gen-11-004 tracked 73.6 against 49.8 with the plan, seeds 0-4, measured)."""
    sc = load_scenario(write_scenario(CORRIDOR))
    ctrl = make_controller("cec")
    ctrl.reset(sc, KinematicSimulator(sc, noise=False).prediction_model())
    far = np.array([-1.5, 0.0, 0.0])
    ref = np.tile(far, (ctrl.options.horizon + 1, 1))
    gaps, walls = ctrl._passages(far, ref)
    assert np.all(np.isinf(gaps)) and np.all(np.isinf(walls))  # nothing near: all pads kept
    plan = np.column_stack([np.full(11, 1.5), np.linspace(-1.0, 0.0, 11)])
    ctrl._plan = plan  # a plan from well below the gap to its midpoint (1.5, 0)
    gaps, walls = ctrl._passages(far, ref)
    assert gaps == pytest.approx([0.25, 0.25])  # both sides of the 0.25 m gap capped
    assert np.all(np.isinf(walls))
    ctrl._plan = plan[:6]  # stopping 0.5 m short of the midpoint: out of reach
    gaps, _ = ctrl._passages(far, ref)
    assert np.all(np.isinf(gaps))


def test_a_gap_narrower_than_the_robot_stays_closed(write_scenario):
    sc = load_scenario(write_scenario(CORRIDOR.replace(
        "[robot]", "[robot]\nradius = 0.15")))  # 0.25 m < 2 × 0.15 m: it does not fit
    policy = ClearancePolicy.from_options(sc, cec=CecOptions().for_plant())
    gaps, _ = policy.passage_gaps(sc.arena)
    assert np.all(gaps > 2 * sc.robot.radius)  # the 0.25 m gap is not one of them
    obstacles, _ = policy.stage_pads(1, sc.arena)
    assert np.allclose(obstacles, policy.stage_pad(1))


def test_cec_drives_through_a_passage_narrower_than_its_pads(write_scenario):
    """Noise off, CEC follows the circle up through the 0.25 m gap without touching
    either obstacle. Its swept path is checked (``path_points`` = 2), so it cannot hop
    over the gap between two samples: with the uncapped pads it went around instead
    (no crossing, tracking_error 58, measured), with the capped ones it tracks (8.6)."""
    sc = load_scenario(write_scenario(CORRIDOR))
    ctrl = make_controller("cec", {"path_points": 2})
    result = run(sc, KinematicSimulator(sc, noise=False), ctrl, seed=0)
    assert result.metrics["collisions"] == 0
    assert _gap_crossings(result.states) == 1
    assert result.metrics["min_clearance"] > 0.0
    assert result.metrics["tracking_error"] < 10.0


def test_a_passage_without_room_for_the_noise_is_closed_to_the_shortest_paths_too(
        write_scenario):
    """A 0.1 m footprint leaves 2.5 cm a side in the 0.25 m gap, under PASSAGE_SIGMAS·σ:
    the pads stay whole there, and the geodesic cost-to-go, its two sides grown by that
    room, goes round it as they do. With shortest paths that kept the footprint alone the
    plan went through the closed pads, paying their slack (here 1 crossing, 4.6 cm from
    an obstacle, tracking_error 9.7; round it 27.3, measured)."""
    sc = load_scenario(write_scenario(CORRIDOR.replace("[robot]", "[robot]\nradius = 0.1")))
    ctrl = make_controller("cec", {"path_points": 2})
    ctrl.reset(sc, KinematicSimulator(sc, noise=False).prediction_model())
    policy = ctrl.problem.policy
    assert 0.25 / 2 - sc.robot.radius < PASSAGE_SIGMAS * policy.sigma  # no room: closed
    found = policy.passages(sc.arena)
    assert not np.any((found.a == 0) & (found.b == 1))  # the obstacles' gap is no passage
    below, above = np.array([1.5, -0.6]), np.array([1.5, 0.6])
    assert not ctrl.geodesic.visible(below, above)  # the gap is shut to the shortest paths
    round_it = ctrl.geodesic.target(below, above)
    assert round_it is not None and abs(round_it[0] - 1.5) > 0.3  # ... which go round
    wide = load_scenario(write_scenario(CORRIDOR))  # the point robot: 3σ of room a side
    ctrl.reset(wide, KinematicSimulator(wide, noise=False).prediction_model())
    assert ctrl.geodesic.visible(below, above)  # open, as its pads are
    result = run(sc, KinematicSimulator(sc, noise=False), make_controller(
        "cec", {"path_points": 2}), seed=0)
    assert _gap_crossings(result.states) == 0
    assert result.metrics["collisions"] == 0
    assert result.metrics["min_clearance"] > 0.1  # round the obstacles, not between them


def test_only_the_sides_of_a_passage_closed_for_the_noise_are_grown(write_scenario):
    """closing_growth: PASSAGE_SIGMAS·σ on both sides of a passage between two obstacles
    that the robot fits through without that room each side, twice it on an obstacle whose
    passage to a wall is such; nothing for a passage with the room, one the robot does
    not fit through (shut by the footprint already), or one whose obstacle has another
    such passage (a row of three, as in clutter)."""
    sc = load_scenario(write_scenario("""
name = "gaps"
[robot]
radius = 0.1
start = [-2.0, -2.0, 0.0]
[arena]
bounds = [-3.0, 3.0, -3.0, 3.0]
obstacles = [[-1.0, 0.0, 0.3], [-0.45, 0.0, 0.2], [1.0, 0.0, 0.3], [1.9, 0.0, 0.3],
             [0.0, 2.45, 0.3], [0.0, -1.5, 0.3], [0.55, -1.5, 0.1],
             [-2.2, 1.0, 0.2], [-1.5, 1.0, 0.2], [-0.8, 1.0, 0.2]]
"""))
    policy = ClearancePolicy.from_options(sc, cec=CecOptions().for_plant())
    need = PASSAGE_SIGMAS * policy.sigma
    # gaps: 0-1 0.05 m (under the 0.2 m footprint: shut already), 2-3 0.3 m (0.05 a side:
    # closed for the noise), obstacle 4 to the top wall 0.25 m (closed), 5-6 0.15 m
    # (under the footprint), 7-8 and 8-9 0.3 m (closed, but 8 has two), the rest wide open
    grow = policy.closing_growth(sc.arena)
    assert grow == pytest.approx([0.0, 0.0, need, need, 2 * need, 0.0, 0.0, 0.0, 0.0, 0.0])
    wide = load_scenario(write_scenario(
        'name = "g"\n[robot]\nstart = [-2.0, -2.0, 0.0]\n'
        '[arena]\nobstacles = [[1.0, 0.0, 0.3], [1.9, 0.0, 0.3]]\n'))
    roomy = ClearancePolicy.from_options(wide, cec=CecOptions().for_plant())
    assert np.all(roomy.closing_growth(wide.arena) == 0.0)  # the point robot: 0.15 m a side


def test_the_growth_never_closes_a_passage_the_pads_keep_open(write_scenario):
    """Two obstacles in a 2 m high arena, each 0.25 m from its wall (closed for the noise)
    and 0.4 m apart (0.1 m a side for the 0.1 m footprint: open). Growing each by the 4σ
    its wall passage lacks left the open passage 0.2 − 0.32 wide to the shortest paths:
    the way along the arena was cut (an infinite distance, found by review). Their
    closed passages are left ungrown, and the way stays the straight line."""
    sc = load_scenario(write_scenario("""
name = "two"
[robot]
radius = 0.1
start = [-1.1, 0.0, 1.5708]
[reference]
kind = "circle"
center = [-1.9, 0.0]
radius = 0.8
[arena]
bounds = [-3.0, 3.0, -1.0, 1.0]
obstacles = [[0.0, 0.475, 0.275], [0.0, -0.475, 0.275]]
"""))
    policy = ClearancePolicy.from_options(sc, cec=CecOptions().for_plant())
    found = policy.passages(sc.arena)
    assert np.any((found.a == 0) & (found.b == 1))  # the pads keep it open
    grow = policy.closing_growth(sc.arena)
    assert np.all(grow == 0.0)
    geo = Geodesic(sc, sc.robot.radius, 0.05, grow)
    p, r = np.array([-1.5, 0.0]), np.array([1.5, 0.0])
    dist, _ = geo.field(geo.cell(r))
    assert dist[geo.cell(p)] == pytest.approx(3.0, rel=0.02)
    assert geo.visible(p, r)


def test_geodesic_distance_matches_the_shortest_way_around_a_circle(write_scenario):
    sc = load_scenario(write_scenario("""
name = "one"
[arena]
obstacles = [[0.0, 0.0, 1.0]]
"""))
    pad = 0.2
    geo = Geodesic(sc, pad, resolution=0.05)
    R = 1.0 + pad
    p, r = np.array([0.0, -1.5]), np.array([0.0, 1.5])
    assert not geo.visible(p, r)
    # Tangent, arc, tangent: the taut string around the inflated circle, 34 % longer
    # than the straight line (over DETOUR).
    tangent = math.sqrt(1.5**2 - R**2)
    arc = R * (math.pi - 2 * math.acos(R / 1.5))
    exact = 2 * tangent + arc
    assert exact > (1 + DETOUR) * 3.0
    target = geo.target(p, r)
    assert target is not None
    assert np.linalg.norm(target - p) == pytest.approx(exact, rel=0.03)
    # The first leg is a tangent to the inflated circle: its line misses it by < 1 cell.
    u = (target - p) / np.linalg.norm(target - p)
    miss = abs(u[0] * -p[1] - u[1] * -p[0])  # the centre's distance from the line along u
    assert miss == pytest.approx(R, abs=0.05)
    # Where the line of sight is clear there is no virtual target and no offset.
    q = np.array([2.0, -1.5])
    assert geo.visible(p, q) and geo.target(p, q) is None
    offsets = geo.offsets(np.array([p, p]), np.array([q, r]))
    assert np.all(offsets[0] == 0) and np.any(offsets[1] != 0)
    # A detour under DETOUR (round the obstacle's side): no target either.
    side = np.array([1.25, 1.2])
    assert not geo.visible(p, side) and geo.target(p, side) is None
    assert geo.target(p, side, detour=0.0) is not None  # guided when any detour counts


def test_a_reference_inside_an_obstacle_seen_from_its_side_gets_no_virtual_target(
        write_scenario):
    """The reference may run through an obstacle (the default scenario's passes 0.3 m
    inside one). Seen from the side it passes, the Euclidean cost already pulls the plan
    to the obstacle's edge: the line of sight is taken to the reference's nearest free
    point, and a plan's point inside the obstacle (its unconstrained last stage) at its
    edge. Past the obstacle's centre, the way round is long again and guided."""
    sc = load_scenario(write_scenario("""
name = "one"
[arena]
obstacles = [[0.0, 0.0, 1.0]]
"""))
    geo = Geodesic(sc, 0.2, resolution=0.05)
    R = 1.2
    inside = np.array([[0.3, -0.9], [0.0, 0.0], [5.0, 0.0]])
    free = geo.free_points(inside)
    assert np.hypot(*free[0]) == pytest.approx(R)  # pushed radially to the edge ...
    assert free[0] / np.hypot(*free[0]) == pytest.approx(inside[0] / np.hypot(*inside[0]))
    assert geo._free(free).all()  # ... every point lands in the free space
    assert free[2] == pytest.approx([geo.hi[0], 0.0])  # past a wall: into the box
    assert geo.free_points(np.array([[2.0, 0.5]]))[0] == pytest.approx([2.0, 0.5])
    plan = np.array([[0.6, -1.3], [0.2, -1.1]])  # the second inside the inflated circle
    refs = np.array([[0.2, -0.9], [-0.2, -0.9]])  # the reference through the obstacle
    assert not geo.visible(plan, refs).any()  # blocked, taken literally
    assert np.all(geo.offsets(plan, refs) == 0)  # but seen from its side: not guided
    behind = np.array([[0.0, 0.9]])  # inside too, but on the far side
    assert geo.target(np.array([0.0, -1.5]), behind[0]) is not None


def test_a_plan_pressed_against_an_obstacle_is_guided_round_it(write_scenario):
    """A plan's point at an obstacle's edge with the reference far behind it: the way round
    is under DETOUR longer (24 %), but it leaves at a right angle to the straight line,
    where the Euclidean gradient points into the obstacle and the plan stalls. With
    ``guidance_angle`` the point gets a virtual target along that first leg; far from the
    obstacle, where the way round turns less than the angle, it does not."""
    sc = load_scenario(write_scenario("""
name = "one"
[arena]
obstacles = [[0.0, 0.0, 1.0]]
"""))
    geo = Geodesic(sc, 0.2, resolution=0.05)
    p, r = np.array([0.0, -1.21]), np.array([0.0, 2.7])
    assert not geo.visible(p, r)
    assert geo.target(p, r) is None  # angle 180 (off): a small detour, Euclidean
    target = geo.target(p, r, angle=45.0)
    assert target is not None
    leg = (target - p) / np.linalg.norm(target - p)
    assert abs(leg[1]) < math.cos(math.radians(45.0))  # along the edge, not at r
    far = np.array([0.0, -2.7])  # the way round turns asin(1.2 / 2.7) = 26 deg here
    assert not geo.visible(far, r)
    assert geo.target(far, r, angle=45.0) is None
    assert geo.target(far, r, angle=20.0) is not None
    offsets = geo.offsets(np.array([p, far]), np.array([r, r]), angle=45.0)
    assert np.any(offsets[0] != 0) and np.all(offsets[1] == 0)


def test_guidance_angle_ends_a_stall_behind_an_obstacle_on_mujoco():
    """Held-out mixed-18-022 on MuJoCo, seed 4: at 45 s the plan is pressed against the
    0.25 m obstacle of the figure-eight's lower lobe with the reference behind it. The way
    round is under DETOUR longer, so the default (``guidance_angle`` 180, off) leaves the
    cost Euclidean, whose gradient points into the obstacle, and the robot turns on the
    spot behind it (tracking_error 136.5, measured). At 30 degrees the first leg's angle
    guides it round (27.8, as the other seeds track). Both with the 0.15 m margin and
    FATROP's full solve: at MuJoCo's default (0.10 m, by plant) this seed no longer stalls
    (28.5), nor with the real-time iteration, the default solver (30.7, measured)."""
    from tracking.plants import make_simulator, plant_scenario

    sc = plant_scenario("mujoco", load_scenario("tracking/scenarios/held-out/mixed-18-022.toml"))

    def error(angle):
        r = run(sc, make_simulator("mujoco", sc, noise=True),
                make_controller("cec", {"guidance_angle": angle, "margin": 0.15,
                                        "solver": "fatrop"}), seed=4)
        assert r.metrics["collisions"] == 0
        return r.metrics["tracking_error"]

    stalled, guided = error(180.0), error(30.0)
    assert guided < 45.0 < 100.0 < stalled


def test_cec_tracks_a_figure_eight_through_an_obstacle_within_1_2x_gpi():
    """Issue 18's family: a small obstacle on a figure-eight's crossing, noise off. The
    default (geodesic) cost-to-go leads CEC round the obstacle to the reference behind it:
    its tracking_error is within 1.2x GPI's and better than the Euclidean cost's (measured
    on this draw: 26.7, GPI 30.5, Euclidean 41.8)."""
    sc = generate_one(77, 3, "crossing").scenario
    assert CecOptions().cost_to_go == "geodesic"

    def error(name, options=None):
        result = run(sc, KinematicSimulator(sc, noise=False), make_controller(name, options),
                     seed=0)
        assert result.metrics["collisions"] == 0
        return result.metrics["tracking_error"]

    cec, gpi = error("cec"), error("gpi")
    assert cec <= 1.2 * gpi
    assert cec < error("cec", {"cost_to_go": "euclidean"})


def _fake_policy(fn) -> PolicyData:
    x = np.linspace(-1.5, 1.5, 31)
    th = np.linspace(-np.pi, np.pi, 22, endpoint=False)
    grid = Grid(x=x, y=x, theta=th, v=np.array([0.0, 1.0]), w=np.array([-1.0, 1.0]),
                period=4, periodic=True)
    X, Y, TH = np.meshgrid(x, x, th, indexing="ij")
    values = np.stack([fn(X, Y, TH) + k for k in range(4)])
    return PolicyData(grid=grid, values=values, policy=np.zeros(values.shape, np.int16),
                      far_value=np.full(5, 1e3), terminal_value=values[0],
                      fingerprint="", solver_options={}, info={})


def test_the_value_model_is_the_local_quadratic_of_gpis_values():
    """On values that are a quadratic (plus the slice number), the model recovers it: its
    gradient and curvature at ē, and its value there, for the slice of the step."""
    table = ValueTable(_fake_policy(lambda x, y, t: 3 * x**2 + 2 * y**2 + x * y
                                    + 0.5 * (1 - np.cos(t)) + x))
    e_bar = np.array([0.3, -0.2, 0.1])
    params = table.model(6, e_bar)  # step 6: slice 2 of 4
    assert params[:3] == pytest.approx(e_bar)
    x, y = 0.3, -0.2
    c = 3 * x**2 + 2 * y**2 + x * y + 0.5 * (1 - np.cos(0.1)) + x + 2
    assert params[3] == pytest.approx(c, abs=0.02)  # linear interpolation's bias
    assert params[4:6] == pytest.approx([6 * x + y + 1, 4 * y + x], abs=0.05)
    H = params[7:].reshape(3, 3)
    assert H[:2, :2].ravel() == pytest.approx([6, 1, 1, 4], abs=0.3)
    assert np.all(np.linalg.eigvalsh(H) > 0)  # convex, however V bends


def test_cost_to_go_options_run_and_bad_ones_are_refused(write_scenario):
    with pytest.raises(OptionError, match="cost_to_go"):
        CecOptions(cost_to_go="dijkstra")
    with pytest.raises(OptionError, match="guidance_resolution"):
        CecOptions(guidance_resolution=0.0)
    with pytest.raises(OptionError, match="guidance_detour"):
        CecOptions(guidance_detour=-0.1)
    for bad in (-1.0, 181.0, float("nan")):
        with pytest.raises(OptionError, match="guidance_angle"):
            CecOptions(guidance_angle=bad)
    sc = load_scenario("lissajous", {"time.duration": 8.0})
    for kind in ("geodesic", "gpi"):
        ctrl = make_controller("cec", {"cost_to_go": kind})
        result = run(sc, KinematicSimulator(sc, noise=False), ctrl, seed=0)
        assert result.controller_info["cost_to_go"] == kind
        assert result.metrics["collisions"] == 0
        assert result.metrics["tracking_error"] < 40.0  # 16 steps from an offset start


def test_the_nlp_constrains_the_nearest_obstacles_in_a_fixed_number_of_slots():
    """With 30 obstacles and ``max_obstacles`` = 4 the NLP has 4 obstacle slots per stage;
    each step fills them with the 4 obstacles nearest the robot (one that stays among them
    keeps its slot), and the run, noise off, touches none of the 30."""
    rng = np.random.default_rng(3)
    obstacles = []
    while len(obstacles) < 30:  # small ones off the circle of radius 1.5 the robot tracks
        c = rng.uniform(-2.7, 2.7, 2)
        if abs(np.hypot(*c) - 1.5) > 0.35 and all(np.hypot(*(c - o[:2])) > 0.3
                                                   for o in obstacles):
            obstacles.append([round(float(c[0]), 3), round(float(c[1]), 3), 0.08])
    sc = load_scenario("circle", {"arena.obstacles": obstacles, "time.duration": 20.0})
    ctrl = make_controller("cec", {"max_obstacles": 4})
    ctrl.reset(sc)
    assert ctrl.problem.K == 4 and ctrl.problem.n_per_stage == 4 + 4
    seen = []
    orig = ctrl._slots

    def spy(state, gaps):
        values = orig(state, gaps)
        clear = sc.arena.clearances(state[:2])[:30]
        assert set(ctrl._slot_ids) == set(np.argsort(clear)[:4].tolist())
        seen.append(list(ctrl._slot_ids))
        return values

    ctrl._slots = spy
    result = run(sc, KinematicSimulator(sc, noise=False), ctrl, seed=0)
    assert result.metrics["collisions"] == 0
    assert len({tuple(s) for s in seen}) > 3  # the slots followed the robot round
    for s0, s1 in zip(seen, seen[1:], strict=False):  # one obstacle swapped: one slot moved
        if len(set(s0) - set(s1)) == 1:
            assert sum(a != b for a, b in zip(s0, s1, strict=True)) == 1
    assert result.controller_info["obstacle_slots"] == 4
    assert result.metrics["tracking_error"] < 30.0
