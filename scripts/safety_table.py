"""Regenerate the README's safety table: run `tracking bench safety` (by default the whole
regression set, baseline, CEC and GPI, both plants, filter off and on, seeds 0-4) and
tabulate its figures.

    python scripts/safety_table.py [--update-readme] [--keep DIR] [bench options ...]
    python scripts/safety_table.py --from-json K.json[:FILTERS] M.json [--update-readme]

Options after the script's own go to `tracking bench safety` unchanged; `--from-json`
tabulates results the bench already wrote (`--json`), one file per plant say, in order
(`FILE:off,kernel` takes only those filters' rows of a file).

A quick subset: `--controllers baseline,cec --sims kinematic --seeds 0-1 --set
time.duration=20`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _tables import ROOT, machine, splice_readme


def run_bench(extra: list[str], out: Path) -> dict:
    path = out / "safety.json"
    cmd = [sys.executable, "-m", "tracking", "bench", "safety", *extra, "--json", str(path),
           "--force"]
    print("$", " ".join(["tracking", *cmd[3:]]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)
    return json.loads(path.read_text())


def _f(v, digits: int) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def table(r: dict, extra: list[str]) -> str:
    head = ["plant", "controller", "filter", "runs with a collision", "collision steps",
            "worst clearance [m]", "mean tracking_error", "× baseline", "solver failures",
            "GPI recoveries", "filter interventions", "median ms/step (filter cost)"]
    own = any("filter_ms_median" in s for s in r["summary"])  # results that time it
    if own:
        head[-1] = "median ms/step (filter cost; the filter's own)"
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in r["summary"]:
        if "mean_tracking_error" not in s:
            continue
        failed = f" ({s['failed_runs']} failed)" if s["failed_runs"] else ""
        cost = (f" (+{s['filter_overhead_ms']:.3f}" if s.get("filter_overhead_ms") is not None
                else "")
        if cost:
            cost += (f"; {s['filter_ms_median']:.3f})" if own and "filter_ms_median" in s
                     else ")")
        lines.append("| " + " | ".join([
            s["sim"], s["controller"], s["filter"],
            f"{s['runs_with_collision']}/{s['runs']}{failed}", str(s["collision_steps"]),
            _f(s["worst_clearance"], 3), _f(s["mean_tracking_error"], 1),
            _f(s["ratio_to_baseline"], 2), str(s["solver_failures"]), str(s["recoveries"]),
            str(s["interventions"]), _f(s["step_ms_median"], 3) + cost]) + " |")
    seeds = (f"seeds {r['seeds'][0]}–{r['seeds'][-1]}" if not r.get("mixed_seeds")
             else "the seeds of each result below")
    what = f"{len(r['scenarios'])} scenarios × {seeds}, noise {'on' if r['noise'] else 'off'}"
    if r["fixed"]:
        what += ", " + ", ".join(f"{k}={v}" for k, v in r["fixed"])
    args = " ".join(extra)
    return "\n".join(lines) + (
        f"\n\nMeasured by `python scripts/safety_table.py{(' ' + args) if args else ''}` "
        f"({what}; {machine()}; shared machine, medians).")


def merged(paths: list[str]) -> tuple[dict, list[str]]:
    """Bench results read back and joined (their summaries in order), with the bench
    command each came from."""
    parts = []
    for arg in paths:  # FILE or FILE:FILTER,FILTER (only those filters' rows)
        path, _, only = arg.partition(":")
        r = json.loads(Path(path).read_text())
        if only:
            keep = only.split(",")
            r = {**r, "filters": [f for f in r["filters"] if f in keep],
                 "summary": [s for s in r["summary"] if s["filter"] in keep]}
        parts.append(r)
    first = parts[0]
    for r in parts[1:]:
        if (r["scenarios"], r["noise"]) != (first["scenarios"], first["noise"]):
            raise SystemExit("--from-json: the results are of different scenarios or noise")
    commands = [f"tracking bench safety --controllers {','.join(r['controllers'])} --sims "
                f"{','.join(r['sims'])} --filter {','.join(map(str, r['filters']))} --seeds "
                f"{r['seeds'][0]}-{r['seeds'][-1]}"
                + "".join(f" --set {k}={v}" for k, v in r["fixed"]) for r in parts]
    mixed = len({tuple(r["seeds"]) for r in parts}) > 1
    return {**first, "mixed_seeds": mixed,
            "summary": [s for r in parts for s in r["summary"]]}, commands


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--update-readme", action="store_true")
    ap.add_argument("--keep", metavar="DIR", help="keep the benchmark's JSON file here")
    ap.add_argument("--from-json", nargs="+", metavar="JSON",
                    help="tabulate these bench results instead of running the bench")
    args, extra = ap.parse_known_args()
    if args.from_json:
        result, commands = merged(args.from_json)
        text = table(result, ["--from-json", *(Path(p).name for p in args.from_json)])
        text += "\n\nThe results: " + "; ".join(f"`{c}`" for c in commands) + "."
    else:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(args.keep or tmp)
            out.mkdir(parents=True, exist_ok=True)
            result = run_bench(extra, out)
        text = table(result, extra)
    print(text)
    if args.update_readme:
        splice_readme("safety", text)


if __name__ == "__main__":
    main()
