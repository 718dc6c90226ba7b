"""A sweep's directory: rows appended as runs finish, resume by task id, aggregates.

Files in the sweep directory:
  sweep.json      the sweep's definition (a resume must match it)
  runs.jsonl      one JSON row per finished run, appended and flushed as it finishes
  runs.csv        the same rows as a tidy table
  aggregate.csv   per configuration: n, failed, and mean, std, ci95 of every metric
  aggregate.json  the same as a list of records
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tracking.core.errors import UserError
from tracking.core.files import atomic_output, nulled_non_finite
from tracking.experiments.sweep.execute import METRIC_COLUMNS
from tracking.experiments.sweep.spec import SweepSpec, Task

FIXED_COLUMNS = ["controller", "sim", "noise", "seed", "status", "error"]


def columns(spec_keys: Sequence[str]) -> list[str]:
    return ["task_id", "scenario", *spec_keys, *FIXED_COLUMNS, *METRIC_COLUMNS, "run_wall_s"]


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a JSONL file. Only a torn last line (no newline at its end: a writer killed
    mid-line) is dropped; any other line that is not a JSON row is an error naming it."""
    rows: list[dict[str, Any]] = []
    path = Path(path)
    if not path.exists():
        return rows
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    lines = text.split("\n")
    torn = lines.pop()  # "" when the file ends with a newline
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise UserError(f"{path}: line {number}: not a JSON row ({exc.msg})") from None
        if not isinstance(row, dict) or "task_id" not in row:
            raise UserError(f"{path}: line {number}: not a run row (no task_id)")
        rows.append(row)
    if torn.strip():
        try:
            row = json.loads(torn)
        except json.JSONDecodeError:
            row = None  # torn: the run is simply not recorded
        if isinstance(row, dict) and "task_id" in row:
            rows.append(row)
    return rows


class SweepStore:
    """Owns a sweep directory. ``open`` refuses to touch a directory holding another
    sweep's results, and on ``resume`` keeps the rows already there (one per task)."""

    def __init__(self, out_dir: str | Path, spec: SweepSpec):
        self.dir = Path(out_dir)
        self.spec = spec
        self.cols = columns(spec.keys)
        self.rows: dict[str, dict[str, Any]] = {}

    @property
    def jsonl(self) -> Path:
        return self.dir / "runs.jsonl"

    @property
    def csv(self) -> Path:
        return self.dir / "runs.csv"

    def open(self, resume: bool, retry_failed: bool = False) -> None:
        spec_file = self.dir / "sweep.json"
        if self.dir.exists() and not self.dir.is_dir():
            raise UserError(f"--out {self.dir}: is not a directory")
        if spec_file.exists() or self.jsonl.exists():
            if not resume:
                raise UserError(f"--out {self.dir}: holds a sweep already "
                                "(pass --resume to finish it, or choose another --out)")
            try:
                old = json.loads(spec_file.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise UserError(f"--out {self.dir}: sweep.json unreadable: {exc}") from None
            new = json.loads(json.dumps(self.spec.to_json()))
            if old != new:
                diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise UserError(f"--resume: {self.dir} holds a different sweep "
                                f"(differs in: {', '.join(diff)})")
            wanted = {t.task_id for t in self.spec.tasks()}
            for row in read_rows(self.jsonl):
                if row.get("task_id") in wanted:
                    self.rows[row["task_id"]] = row
            if retry_failed:
                self.rows = {k: r for k, r in self.rows.items() if r.get("status") == "ok"}
        elif resume:
            raise UserError(f"--resume: {self.dir} holds no sweep to resume")
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {self.dir}: cannot create it: {exc.strerror or exc}") from None
        if not os.access(self.dir, os.W_OK | os.X_OK):
            raise UserError(f"--out {self.dir}: is not writable")
        _write_atomic(spec_file, json.dumps(self.spec.to_json(), indent=2) + "\n")
        self._rewrite()

    def pending(self, tasks: Sequence[Task]) -> list[Task]:
        return [t for t in tasks if t.task_id not in self.rows]

    def append(self, row: dict[str, Any]) -> None:
        """Record a finished run in both files, flushed to disk before returning."""
        row, _ = nulled_non_finite(row)
        self.rows[row["task_id"]] = row
        with open(self.jsonl, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(row, allow_nan=False) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        with open(self.csv, "a", newline="", encoding="utf-8") as fh:
            csv.DictWriter(fh, self.cols, extrasaction="ignore").writerow(_csv_row(row))

    def _rewrite(self) -> None:
        """Write both files afresh from the kept rows (compacts torn lines and retries)."""
        ordered = self.ordered_rows()
        _write_atomic(self.jsonl, "".join(json.dumps(r, allow_nan=False) + "\n"
                                          for r in ordered))
        with atomic_output(self.csv, newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, self.cols, extrasaction="ignore")
            w.writeheader()
            for r in ordered:
                w.writerow(_csv_row(r))

    def ordered_rows(self) -> list[dict[str, Any]]:
        """Rows in the sweep's task order (the files hold them in finishing order)."""
        order = {t.task_id: i for i, t in enumerate(self.spec.tasks())}
        return sorted(self.rows.values(), key=lambda r: order.get(r["task_id"], len(order)))

    def write_aggregate(self) -> list[dict[str, Any]]:
        agg = aggregate(self.ordered_rows(), self.spec.keys)
        _write_atomic(self.dir / "aggregate.json",
                      json.dumps(nulled_non_finite(agg)[0], indent=2, allow_nan=False) + "\n")
        group_cols = [*self.spec.keys, "controller", "sim", "noise"]
        cols = [*group_cols, "n", "failed"]
        for m in METRIC_COLUMNS:
            cols += [f"{m}.mean", f"{m}.std", f"{m}.ci95"]
        with atomic_output(self.dir / "aggregate.csv", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, cols, extrasaction="ignore")
            w.writeheader()
            for rec in agg:
                flat = {k: _cell(rec[k]) for k in group_cols + ["n", "failed"]}
                for m in METRIC_COLUMNS:
                    for stat in ("mean", "std", "ci95"):
                        flat[f"{m}.{stat}"] = rec["metrics"][m][stat]
                w.writerow(flat)
        return agg


def aggregate(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Mean, sample standard deviation and 95 % confidence half-width (Student t) of every
    metric over the seeds of each configuration, failed runs counted apart."""
    groups: dict[str, list[dict[str, Any]]] = {}
    heads: dict[str, dict[str, Any]] = {}
    for r in rows:
        head = {k: r.get(k) for k in [*keys, "controller", "sim", "noise"]}
        gid = json.dumps(head, sort_keys=True, default=str)
        groups.setdefault(gid, []).append(r)
        heads[gid] = head
    out = []
    for gid, members in groups.items():
        ok = [r for r in members if r.get("status") == "ok"]
        rec: dict[str, Any] = dict(heads[gid])
        rec.update(n=len(ok), failed=len(members) - len(ok), seeds=sorted(r["seed"] for r in ok))
        rec["metrics"] = {}
        for m in METRIC_COLUMNS:
            rec["metrics"][m] = mean_ci([float(r[m]) for r in ok if r.get(m) is not None])
        out.append(rec)
    return out


def mean_ci(vals: Sequence[float]) -> dict[str, float | None]:
    """Mean, sample standard deviation and 95 % confidence half-width (Student t) of
    ``vals``; None where undefined (no value; the CI of one value)."""
    from scipy import stats

    n = len(vals)
    mean = sum(vals) / n if n else math.nan
    std = (math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1
           else (0.0 if n == 1 else math.nan))
    ci = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": _num(mean), "std": _num(std), "ci95": _num(ci)}


def _num(x: float) -> float | None:
    return None if math.isnan(x) else x


def _cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, list | dict) else v


def _csv_row(row: dict[str, Any]) -> dict[str, Any]:
    return {k: _cell(v) for k, v in row.items()}


def _write_atomic(path: Path, text: str) -> None:
    with atomic_output(path, encoding="utf-8") as fh:
        fh.write(text)
