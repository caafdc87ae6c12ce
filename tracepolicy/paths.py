"""Where tracepolicy keeps generated data: one cache directory, overridable by $TRACEPOLICY_CACHE."""

import os
from pathlib import Path


def cache_dir() -> Path:
    return Path(os.environ.get("TRACEPOLICY_CACHE", Path.home() / ".cache" / "tracepolicy"))


def dataset_dir(suite: str) -> Path:
    return cache_dir() / "datasets" / suite


def demo_file(suite: str, task_name: str) -> Path:
    """The upstream file name for a task's demonstrations."""
    return dataset_dir(suite) / f"{task_name}_demo.hdf5"


def trace_sidecar(demo_path: str | os.PathLike) -> Path:
    """Trace labels live beside the demo file, never inside a user's upstream file."""
    p = Path(demo_path)
    return p.with_name(p.name.removesuffix(".hdf5") + ".traces.hdf5")
