"""The wheel carries everything a non-editable install needs: every package, the built-in
scenarios and the MJCF models, and the MuJoCo world builds from it."""

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_list_names_every_package_of_the_tree():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"])
    found = set(find_packages(str(ROOT), include=["tracking*"]))
    assert listed == found | {"tracking.models", "tracking.scenarios"}  # the data folders


def test_a_wheel_install_builds_the_mujoco_world(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q",
                    "-w", str(tmp_path)], check=True, capture_output=True, timeout=300)
    wheel = next(tmp_path.glob("tracking-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for f in ("tracking/models/scene.xml", "tracking/models/diffdrive.xml",
              "tracking/scenarios/lissajous.toml", "tracking/scenarios/circle.toml",
              "tracking/scenarios/generated/gen-11-003.csv",  # the two committed sets
              "tracking/scenarios/held-out/mixed-18-000.toml",
              "tracking/scenarios/held-out/mixed-18-000.csv",
              "tracking/interfaces/cli/__init__.py", "tracking/interfaces/cli/run.py",
              "tracking/experiments/arguments.py",
              "tracking/plants/data/cec_commands.csv"):  # identify replays these commands
        assert f in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import tracking.plants.world as w; "
            "from tracking.problem.scenario import load_scenario; "
            "m = w.build_model(load_scenario('lissajous')); print(w.MODELS_DIR, m.ngeom)")
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    models_dir, ngeom = out.stdout.split()
    assert Path(models_dir) == site / "tracking" / "models" and int(ngeom) > 6


def test_layers_point_down_nothing_below_the_cli_imports_it():
    """library <- bench <- CLI: only the command line's own package and ``__main__`` import
    ``tracking.interfaces.cli``; the console script and ``python -m tracking`` reach it."""
    import ast

    offenders = []
    for path in sorted((ROOT / "tracking").rglob("*.py")):
        rel = path.relative_to(ROOT)
        if (rel.parts[:3] == ("tracking", "interfaces", "cli")
                or rel == Path("tracking/__main__.py")):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{rel}: {n}" for n in names if n == "tracking.interfaces.cli"
                          or n.startswith(("tracking.interfaces.cli.", "tracking.cli_"))]
    assert offenders == []
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"tracking": "tracking.interfaces.cli:main"}
    out = subprocess.run([sys.executable, "-m", "tracking", "--help"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 0 and "run" in out.stdout and "bench" in out.stdout, out.stderr


def test_the_docs_are_in_the_repository_and_nothing_refers_outside_it():
    import re

    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    outside = "SPEC" + ".md"  # the developers' page, which users of the repository lack
    for name in tracked:
        path = ROOT / name
        if path.suffix in {".py", ".md", ".toml", ".xml", ".txt", ".cfg", ""} and path.is_file():
            text = path.read_text(errors="replace")
            assert outside not in text, name
    for page in ("README.md", "scenarios.md", "metrics.md", "cli.md", "result-file.md"):
        assert f"docs/{page}" in tracked
    readme = (ROOT / "README.md").read_text()
    assert "(docs/README.md)" in readme
    for md in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for link in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", md.read_text()):
            if not link.startswith(("http://", "https://")):
                assert (md.parent / link).exists(), f"{md.name}: {link}"
