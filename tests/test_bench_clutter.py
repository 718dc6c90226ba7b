"""``tracking bench cec --obstacles``: CEC's step time against the obstacle count
(tracking/experiments/bench/clutter.py), on scenarios whose obstacles are replaced by N
small ones."""

from __future__ import annotations

import itertools
import json
import math

from tracking.experiments.bench.clutter import RADIUS, cluttered
from tracking.problem.families import CLUTTER_PASSAGE


def test_a_cluttered_scenario_has_n_small_obstacles_that_leave_their_passages():
    sc = cluttered("lissajous", 40, {})
    obs = sc.arena.obstacles
    assert len(obs) == 40 and all(r == RADIUS for _, _, r in obs)
    for (ax, ay, ar), (bx, by, br) in itertools.combinations(obs, 2):
        assert math.hypot(ax - bx, ay - by) - ar - br >= CLUTTER_PASSAGE - 1e-9
    sx, sy, _ = sc.robot.start
    assert all(math.hypot(x - sx, y - sy) - r >= CLUTTER_PASSAGE / 2 for x, y, r in obs)
    assert cluttered("lissajous", 40, {}).arena.obstacles == obs  # the same layout again
    assert cluttered("lissajous", 41, {}).arena.obstacles != obs


def test_bench_cec_obstacles_reports_a_row_per_count(cli, tmp_path):
    out = tmp_path / "clutter.json"
    code, stdout, _ = cli("bench", "cec", "--obstacles", "3,12", "--seeds", "1", "--set",
                          "time.duration=4", "--set", "gpi.n_xy=15", "--json", out)
    assert code == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["obstacles"] for r in rows] == [3, 12]
    assert rows[0]["median_ratio"] == 1.0
    assert rows[1]["median_ratio"] == rows[1]["cec_median_ms"] / rows[0]["cec_median_ms"]
    for r in rows:
        assert r["cec_median_ms"] > 0 and r["cec_p99_ms"] >= r["cec_median_ms"]
        assert r["rmse_ratio"] == r["cec_position_rmse"] / r["gpi_position_rmse"]
    assert stdout.count("\n| 3 |") == 1 and stdout.count("\n| 12 |") == 1


def test_bench_cec_obstacles_refuses_a_bad_count_in_one_line(cli):
    for bad in ("x", "0", "2,500"):
        code, _, err = cli("bench", "cec", "--obstacles", bad)
        assert code == 2 and err.count("\n") == 1 and "--obstacles" in err
