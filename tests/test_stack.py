"""The software stack a result is recorded with, and what counts as a difference between two."""

import copy
import subprocess
from importlib import metadata
from pathlib import Path

import mujoco
import pytest

from tracepolicy.stack import PACKAGES, describe_stack, software_stack, stack_differences


def test_the_stack_names_the_installed_versions_and_the_commit():
    stack = software_stack()
    assert stack["packages"]["mujoco"] == mujoco.__version__
    assert stack["packages"]["torch"] == metadata.version("torch")
    assert set(stack["packages"]) == set(PACKAGES) and stack["cpu"] and stack["python"]
    root = Path(__file__).resolve().parent.parent
    git = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True
    )
    if git.returncode != 0:
        pytest.skip("not a git checkout")
    assert stack["code"].split("+")[0] == git.stdout.strip()


def test_differences_name_packages_python_and_cpu_but_not_the_commit():
    a = software_stack()
    b = copy.deepcopy(a)
    assert stack_differences(a, b) == []
    b["code"] = "0123456789ab"
    assert stack_differences(a, b) == []  # results of two commits are compared on purpose
    b["packages"]["numpy"], b["cpu"] = "0.0.1", "another CPU"
    assert stack_differences(a, b) == [
        f"numpy {a['packages']['numpy']} vs 0.0.1",
        f"cpu {a['cpu']} vs another CPU",
    ]
    assert stack_differences(a, None) == [] and stack_differences({}, b) == []  # not recorded


def test_the_report_line_lists_what_is_installed():
    line = describe_stack(software_stack())
    assert f"torch {metadata.version('torch')}" in line and "Python 3.12" in line
    assert describe_stack(None) == "not recorded"
