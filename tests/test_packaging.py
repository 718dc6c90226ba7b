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
              "tracking/scenarios/lissajous.toml", "tracking/scenarios/circle.toml"):
        assert f in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import tracking.world as w; from tracking.scenario import load_scenario; "
            "m = w.build_model(load_scenario('lissajous')); print(w.MODELS_DIR, m.ngeom)")
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    models_dir, ngeom = out.stdout.split()
    assert Path(models_dir) == site / "tracking" / "models" and int(ngeom) > 6
