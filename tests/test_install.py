"""A plain (non-editable) `pip install .` finds its hydra configs: planners by name, the policy
presets and every yaml of configs/ come from the installed package, not from a checkout."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "tracepolicy", "envs", "planners", "configs")

CHECK = """
import sys
from pathlib import Path
import tracepolicy
from tracepolicy.paths import config_dir
from tracepolicy.planners import available_planners, planner_config
from tracepolicy.policy import PolicyConfig

site, checkout = Path(sys.argv[1]), Path(sys.argv[2])
assert Path(tracepolicy.__file__).is_relative_to(site), tracepolicy.__file__
assert config_dir().is_relative_to(site), config_dir()
shipped = sorted(p.relative_to(checkout).as_posix() for p in checkout.rglob("*.yaml"))
installed = sorted(p.relative_to(config_dir()).as_posix() for p in config_dir().rglob("*.yaml"))
assert installed == shipped, (installed, shipped)
assert {"oracle", "learned", "embodied_r1"} <= set(available_planners())
assert planner_config("oracle")._target_.endswith("OraclePlanner")
assert PolicyConfig.preset("smoke", instructions=["x"]).image_size == 32
print("ok")
"""


def test_a_non_editable_install_finds_its_configs(tmp_path):
    src, site = tmp_path / "src", tmp_path / "site"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    src.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    # A copy: setuptools writes build/ into the source tree. No index is contacted (--no-deps).
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
        + ["--no-compile", "--target", str(site), str(src)],
        check=True,
        capture_output=True,
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run(
        [sys.executable, "-c", CHECK, str(site), str(ROOT / "configs")],
        cwd=tmp_path,  # not the checkout: its tracepolicy/ folder must not be importable
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr
