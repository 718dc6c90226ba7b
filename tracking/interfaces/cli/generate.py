"""``tracking scenarios generate``: procedural scenarios written as scenario files."""

from __future__ import annotations

import argparse
from pathlib import Path

from tracking.core.errors import UserError
from tracking.experiments.arguments import seed
from tracking.problem.families import FAMILY_NAMES


def register(scenarios: argparse.ArgumentParser) -> None:
    """Add ``generate`` under the ``tracking scenarios`` parser."""
    sub = scenarios.add_subparsers(dest="action", metavar="ACTION",
                                   parser_class=type(scenarios))
    g = sub.add_parser("generate", help="write procedural scenarios (TOML, plus CSV curves)",
                       description="Write N random scenarios that validate and are solvable "
                       "by the rule of docs/scenarios-generated.md, from one family: "
                       "classic (the default: 1 to 5 obstacles, Lissajous, circle and random "
                       "closed CSV references, slow to beyond the turn-rate limit, starts off "
                       "the reference), crossing, hairpin, polygon, corridor, facing, timing, "
                       "clutter, or mixed (a family drawn at random for each scenario).")
    g.add_argument("--count", type=int, required=True, help="how many scenarios")
    g.add_argument("--family", default="classic", choices=FAMILY_NAMES,
                   help="the family to draw from (default: classic; see "
                   "docs/scenarios-generated.md)")
    g.add_argument("--seed", type=seed, default=0, help="seed of the draw (default: 0)")
    g.add_argument("--out", required=True, metavar="DIR", help="folder to write them into")
    g.add_argument("--force", action="store_true", help="overwrite existing files")
    g.set_defaults(func=cmd_generate)


def cmd_generate(args: argparse.Namespace) -> int:
    from tracking.core.files import atomic_output
    from tracking.problem.generate import generate, solvability_problems
    from tracking.problem.scenario import load_scenario

    if not 1 <= args.count <= 10_000:
        raise UserError(f"--count {args.count}: must be between 1 and 10000")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is not a folder")
    items = generate(args.count, args.seed, args.family)
    if not args.force:
        taken = [f for item in items for f in item.files if (out / f).exists()]
        if taken:
            more = f" and {len(taken) - 1} more" if len(taken) > 1 else ""
            raise UserError(f"--out {out}: {taken[0]}{more} exist (pass --force to overwrite)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create it: {exc.strerror or exc}") from None
    for item in items:
        if item.csv is not None:
            with atomic_output(out / f"{item.name}.csv", encoding="utf-8") as fh:
                fh.write(item.csv)
        with atomic_output(out / f"{item.name}.toml", encoding="utf-8") as fh:
            fh.write(item.toml)
    for item in items:  # what was written loads and keeps the rule (its family's W)
        problems = solvability_problems(load_scenario(out / f"{item.name}.toml"), item.passage)
        if problems:
            raise RuntimeError(f"{item.name}: generated but not solvable: {problems[0]}")
    family = "" if args.family == "classic" else f", family {args.family}"
    print(f"wrote {len(items)} scenarios to {out} (seed {args.seed}{family})")
    return 0
