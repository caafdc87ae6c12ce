"""Where tracepolicy keeps generated data (one cache directory, overridable by $TRACEPOLICY_CACHE)
and where its hydra configs are."""

import os
from importlib.resources import files
from pathlib import Path


def config_dir() -> Path:
    """The `configs/` folder (train.yaml, eval.yaml, the groups): package data of `tracepolicy.configs`,
    so it is found in a checkout, an editable install and a plain `pip install .` alike."""
    return Path(str(files("tracepolicy.configs")))


def cache_dir() -> Path:
    return Path(os.environ.get("TRACEPOLICY_CACHE", Path.home() / ".cache" / "tracepolicy"))


def dataset_dir(suite: str, layouts: str = "official") -> Path:
    """Demos of official init states in `datasets/<suite>`; of sampled layouts apart, in
    `datasets/<suite>-sampled`, so that neither kind ever stands in for the other."""
    return cache_dir() / "datasets" / (suite if layouts == "official" else f"{suite}-{layouts}")


def demo_file(suite: str, task_name: str) -> Path:
    """The upstream file name for a task's demonstrations."""
    return dataset_dir(suite) / f"{task_name}_demo.hdf5"


def trace_sidecar(demo_path: str | os.PathLike) -> Path:
    """Trace labels live beside the demo file, never inside a user's upstream file."""
    p = Path(demo_path)
    return p.with_name(p.name.removesuffix(".hdf5") + ".traces.hdf5")
