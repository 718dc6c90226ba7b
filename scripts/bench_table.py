"""Regenerate the README's benchmark table: run every `tracking bench` command once, side by
side on this machine, and tabulate their figures against the targets.

    python scripts/bench_table.py [--update-readme] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _tables import ROOT, machine, splice_readme

BENCHES = {
    "cec": [],
    "cec-quality": [],
    "gpi": ["--scaling"],
    "mujoco": [],
    "suite": [],
    "sweep": [],
    "model": [],
}


def run_bench(name: str, args: list[str], out: Path) -> dict:
    path = out / f"{name}.json"
    cmd = [sys.executable, "-m", "tracking", "bench", name, *args, "--json", str(path),
           "--force"]
    print("$", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)
    return json.loads(path.read_text())


def table(r: dict) -> str:
    cec, q, gpi, mj, su, sw = (r[k] for k in ("cec", "cec-quality", "gpi", "mujoco", "suite",
                                               "sweep"))
    ident = r["model"]["identified"]
    gc = gpi["controllers"]
    rpm = sw["runs_per_min"]
    most = str(max(map(int, rpm)))
    rows = [
        ("CEC median ms/step (kinematic, noise off)", "tracking bench cec",
         f"{cec['fast_ms']:.3f} ms", "≤ 0.5 ms", cec["fast_ms"] <= 0.5),
        ("CEC p99 ms/step", "tracking bench cec", f"{cec['fast_p99_ms']:.2f} ms", "≤ 5 ms",
         cec["fast_p99_ms"] <= 5.0),
        ("report's method (Opti rebuilt + IPOPT), median / p99", "tracking bench cec",
         f"{cec['naive_ms']:.1f} / {cec['naive_p99_ms']:.1f} ms", "–", None),
        ("CEC speed-up over the report's method (median)", "tracking bench cec",
         f"{cec['ratio']:.0f}x", "≥ 50x", cec["ratio"] >= 50),
        ("CEC noise off: tracking_error", "tracking bench cec-quality",
         f"{q['noise_off']['tracking_error']:.2f}", "≤ 35",
         q["noise_off"]["tracking_error"] <= 35),
        ("CEC noise off: position_rmse", "tracking bench cec-quality",
         f"{q['noise_off']['position_rmse']:.3f} m", "≤ 0.10 m",
         q["noise_off"]["position_rmse"] <= 0.10),
        ("CEC noise off: collisions", "tracking bench cec-quality",
         f"{q['noise_off']['collisions']}", "0", q["noise_off"]["collisions"] == 0),
        ("CEC noise on, seeds 0-9: mean tracking_error", "tracking bench cec-quality",
         f"{q['noise_on']['tracking_error_mean']:.2f}", "≤ 50",
         q["noise_on"]["tracking_error_mean"] <= 50),
        ("CEC noise on: collisions in any seed / NaN controls", "tracking bench cec-quality",
         f"{sum(q['noise_on']['collisions'])} / {q['noise_on']['nan_controls']}", "0 / 0",
         sum(q["noise_on"]["collisions"]) == 0 and q["noise_on"]["nan_controls"] == 0),
        ("GPI grid", "tracking bench gpi",
         f"{gpi['solve']['runs'][0]['n_states']:,} states, "
         f"{gpi['solve']['runs'][0]['n_controls']} controls", "≥ 2M, ≥ 60",
         gpi["checks"]["passed"]["grid"]),
        ("GPI solve time (median of 3)", "tracking bench gpi",
         f"{gpi['solve']['median_solve_time_s']:.1f} s", "≤ 120 s",
         gpi["checks"]["passed"]["solve_time"]),
        ("GPI peak memory (solve process RSS)", "tracking bench gpi",
         f"{gpi['solve']['median_peak_rss_gb']:.2f} GB", "≤ 4 GB",
         gpi["checks"]["passed"]["memory"]),
        ("GPI online ms/step (look-ahead), median", "tracking bench gpi",
         f"{gc['gpi']['step_ms_median']:.3f} ms", "≤ 1 ms", gpi["checks"]["passed"]["online"]),
        ("GPI noise on, seeds 0-9: mean tracking_error", "tracking bench gpi",
         f"{gc['gpi']['mean_tracking_error']:.2f}", "≤ 60",
         gpi["checks"]["passed"]["tracking_error"]),
        ("GPI / CEC mean tracking_error (same run)", "tracking bench gpi",
         f"{gc['gpi']['mean_tracking_error'] / gc['cec']['mean_tracking_error']:.3f}",
         "≤ 1.2", gpi["checks"]["passed"]["vs_cec"]),
        ("GPI collisions (seeds with any)", "tracking bench gpi",
         f"{gc['gpi']['seeds_with_collisions']}", "0", gpi["checks"]["passed"]["collisions"]),
        ("identified model vs MuJoCo, one-step position RMS (fresh excitation)",
         "tracking bench model", f"{1000 * ident['one_step_position_rms_m']:.2f} mm", "≤ 5 mm",
         ident["one_step_position_rms_m"] <= 0.005),
        ("identified model vs MuJoCo, one-step heading RMS (fresh excitation)",
         "tracking bench model", f"{1000 * ident['one_step_heading_rms_rad']:.2f} mrad",
         "≤ 5 mrad", ident["one_step_heading_rms_rad"] <= 0.005),
        ("MuJoCo episode without rendering", "tracking bench mujoco",
         f"{mj['real_time_factor']:.0f}x real time ({mj['ms_per_control_step']:.2f} ms/step)",
         "≥ 100x", mj["real_time_factor"] >= 100),
        ("Offscreen video 640x480 (render + encode)", "tracking bench mujoco",
         f"{mj['render']['fps']:.1f} frames/s", "≥ 30", mj["render"]["fps"] >= 30),
        ("dm_control suite, random actions", "tracking bench suite",
         f"{su['suite_steps_per_s']:.0f} control steps/s ({su['real_time_factor']:.0f}x "
         "real time)", "–", None),
        (f"sweep throughput ({sw['controller']}/{sw['sim']}), 1 → 2 workers",
         "tracking bench sweep",
         f"{rpm['1']:.0f} → {rpm[most]:.0f}"
         f" runs/min, efficiency {100 * sw.get('scaling_efficiency', float('nan')):.0f} %",
         "–", None),
    ]
    lines = ["| figure | command | measured | target | met |", "|---|---|---|---|---|"]
    for name, cmd, val, target, ok in rows:
        mark = "–" if ok is None else ("yes" if ok else "**no**")
        lines.append(f"| {name} | `{cmd}` | {val} | {target} | {mark} |")
    return "\n".join(lines) + (f"\n\nMeasured by `python scripts/bench_table.py` "
                               f"({machine()}; shared machine, medians).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--update-readme", action="store_true")
    ap.add_argument("--keep", metavar="DIR", help="keep the benchmarks' JSON files here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep or tmp)
        out.mkdir(parents=True, exist_ok=True)
        results = {name: run_bench(name, extra, out) for name, extra in BENCHES.items()}
    text = table(results)
    print(text)
    if args.update_readme:
        splice_readme("bench", text)


if __name__ == "__main__":
    main()
