"""References: the course's Lissajous, circles and CSV files, sampled vectorised."""

import math

import numpy as np
import pytest

from tracking.core.errors import ScenarioError
from tracking.problem.reference import Circle, Lissajous
from tracking.problem.scenario import load_scenario


def test_lissajous_matches_the_course_definition():
    ref = Lissajous(dt=0.5)
    k = np.arange(0, 240)
    a, b, A, B = 2 * math.pi / 50, 3 * 2 * math.pi / 50, 2.0, 2.0
    t = (k % 100) * 0.5  # the starter code wraps k by the period T = round(2π / (a·Δ)) = 100
    expected = np.column_stack([
        A * np.sin(a * t + math.pi / 2), B * np.sin(b * t),
        np.arctan2(B * b * np.cos(b * t), A * a * np.cos(a * t + math.pi / 2)),
    ])
    got = ref.sample(k)
    assert got.shape == (240, 3)
    np.testing.assert_allclose(got[:, :2], expected[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(got[:, 2] - expected[:, 2]), 1.0, atol=1e-12)


def test_lissajous_period_is_100_steps_and_unknown_for_irrational_ratios():
    assert Lissajous(dt=0.5).period_steps == 100
    assert Lissajous(dt=0.5, b=math.sqrt(2) * 0.1).period_steps is None


def test_default_reference_passes_inside_c1_and_turns_faster_than_the_robot_can():
    sc = load_scenario("lissajous")
    r = sc.reference.sample(np.arange(0, 100))
    clear = sc.arena.clearances(r[:, :2])
    assert clear[:, 0].min() == pytest.approx(-0.30, abs=0.01)  # inside C1
    assert 0 < clear[:, 1].min() < 0.1  # grazes C2
    rate = np.abs(np.diff(np.unwrap(r[:, 2]))) / sc.dt
    assert rate.max() > 1.0  # above the ω limit


def test_window_unwraps_headings_from_a_wrapped_start():
    ref = Circle(dt=0.5, radius=1.0, speed=1.0)  # heading turns 0.5 rad per step
    w = ref.window(5, 30)
    assert -math.pi <= w[0, 2] < math.pi
    np.testing.assert_allclose(np.diff(w[:, 2]), 0.5, atol=1e-12)


def test_circle_runs_counter_clockwise_and_clockwise_with_tangent_heading():
    ccw = Circle(dt=0.5, radius=2.0, speed=0.5).sample([0, 1])
    np.testing.assert_allclose(ccw[0], [2.0, 0.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(ccw[1, :2], [2 * math.cos(0.125), 2 * math.sin(0.125)])
    cw = Circle(dt=0.5, radius=2.0, speed=-0.5).sample([0, 1])
    assert cw[0, 2] == pytest.approx(-math.pi / 2)
    assert cw[1, 1] < 0
    assert Circle(dt=0.5).period_steps == 60


def test_csv_reference_interpolates_and_takes_heading_from_the_tangent(write_scenario):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\n',
                          csv="t,x,y\n0,0,0\n1,1,0\n2,1,1\n")
    ref = load_scenario(path).reference
    s = ref.sample([0, 1, 2, 4, 8])  # t = 0, 0.5, 1.0, 2.0 and past the end (held)
    np.testing.assert_allclose(s[:, :2], [[0, 0], [0.5, 0], [1, 0], [1, 1], [1, 1]], atol=1e-12)
    assert s[0, 2] == pytest.approx(0.0)
    assert s[3, 2] == pytest.approx(math.pi / 2)
    assert ref.period_steps is None


def test_csv_reference_with_theta_column_and_periodic_repeat(write_scenario):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\nperiodic = true\n',
                          csv="t,x,y,theta\n0,0,0,0.1\n2,2,0,0.3\n")
    ref = load_scenario(path).reference
    np.testing.assert_allclose(ref.sample([1])[0], [0.5, 0.0, 0.15], atol=1e-12)
    np.testing.assert_allclose(ref.sample([5])[0], ref.sample([1])[0], atol=1e-12)
    assert ref.period_steps == 4


@pytest.mark.parametrize("csv, reason", [
    ("t,x,y\n0,0,0\n", "at least 2 rows"),
    ("t,x,y\n0,0,0\n1,a,0\n", "not a number"),
    ("t,x,y\n0,0,0\n0,1,0\n", "not increasing"),
    ("time,x,y\n0,0,0\n1,1,0\n", "header"),
])
def test_bad_csv_files_are_refused_naming_the_key(write_scenario, csv, reason):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\n', csv=csv)
    with pytest.raises(ScenarioError, match=reason) as err:
        load_scenario(path)
    assert err.value.key == "reference.path"
