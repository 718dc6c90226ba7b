"""The package's folders are its layers (tracking/__init__.py): import-linter checks the
contract in pyproject.toml, and a change that breaks it is caught with the import named.
The size limits of the code (modules, functions) are checked here too."""

import ast
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tracking"
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60


def lint_imports(cwd: Path) -> subprocess.CompletedProcess:
    code = "import sys; from importlinter.cli import lint_imports_command; lint_imports_command()"
    env = dict(os.environ, PYTHONPATH=str(cwd))
    return subprocess.run([sys.executable, "-c", code, "--no-cache"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def layers() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    contract = next(c for c in config["contracts"] if c["type"] == "layers")
    return [name.strip() for layer in contract["layers"] for name in layer.split("|")]


def test_the_layer_contract_holds():
    out = lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Contracts: 2 kept, 0 broken." in out.stdout


def test_every_module_of_the_package_sits_in_a_layer():
    names = set(layers())
    assert names == {"interfaces", "experiments", "output", "controllers", "plants",
                     "problem", "core"}
    for path in PACKAGE.iterdir():
        if path.suffix == ".py":
            assert path.name in {"__init__.py", "__main__.py"}, f"{path.name} is in no layer"
        elif path.is_dir() and path.name != "__pycache__":
            assert path.name in names | {"scenarios"}, f"tracking/{path.name} is in no layer"


def test_an_upward_import_fails_the_contract_and_is_named(tmp_path):
    shutil.copytree(PACKAGE, tmp_path / "tracking",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    errors = tmp_path / "tracking" / "core" / "errors.py"
    errors.write_text(errors.read_text() + "\nimport tracking.experiments.run  # noqa\n")
    out = lint_imports(tmp_path)
    assert out.returncode != 0
    assert "tracking.core.errors -> tracking.experiments.run" in out.stdout, out.stdout


def _cli_argument_table(path: Path, name: str) -> bool:
    """A command line's argument table: the ``register`` functions that only declare
    arguments (they read as a table, one option a line)."""
    return name == "register" and ("cli" in path.parts or "bench" in path.parts)


def test_no_module_or_function_is_too_long():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        rel = path.relative_to(ROOT)
        if len(text.splitlines()) > MAX_MODULE_LINES:
            long.append(f"{rel}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                size = node.end_lineno - node.lineno + 1
                if size > MAX_FUNCTION_LINES and not _cli_argument_table(path, node.name):
                    long.append(f"{rel}: {node.name}() {size} lines")
    assert not long, long
