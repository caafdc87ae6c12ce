"""The official LIBERO demonstration layout: one reader and one writer for upstream files and ours.

Layout (see docs/ARCHITECTURE.md): ``data`` group with attrs ``env_args``/``problem_info``/``bddl_file_*``/
``num_demos``/``total``; ``data/demo_i/{actions, states, robot_states, rewards, dones, obs/...}``.
Upstream files store images raw (upside-down); ours record ``tracepolicy_image_convention``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from tracepolicy.errors import BadFileError
from tracepolicy.io import atomic_path

# Keys every demo must have (upstream files also have these).
REQUIRED_DEMO_KEYS = ("actions", "states", "rewards", "dones")
# Observation keys of the official layout and the trailing shape each must have.
OBS_TRAILING_SHAPES = {
    "gripper_states": (2,),
    "joint_states": (7,),
    "ee_states": (6,),
    "ee_pos": (3,),
    "ee_ori": (3,),
}
IMAGE_OBS_KEYS = ("agentview_rgb", "eye_in_hand_rgb")
# Our attribute names (upstream files lack them).
ATTR_CONVENTION = "tracepolicy_image_convention"
ATTR_STAGES = "tracepolicy_stages"
# JSON-encoded attributes, decoded on read.
JSON_ATTRS = (
    "env_args",
    "problem_info",
    "tracepolicy_cameras",
    "tracepolicy_resolution",
    ATTR_STAGES,
    "tracepolicy_layout_refused",
)


class DemoFileError(BadFileError):
    """A demo file that does not follow the official layout; the message names the file and key."""


@dataclass
class DemoData:
    """One demonstration in memory, in the official layout's key names."""

    actions: np.ndarray  # (T, 7)
    states: np.ndarray  # (T, S) flattened MuJoCo state before each action
    obs: dict[str, np.ndarray]  # official obs keys -> (T, ...)
    rewards: np.ndarray  # (T,)
    dones: np.ndarray  # (T,)
    robot_states: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return int(self.actions.shape[0])


def _encode_attr(value):
    if isinstance(value, dict | list | tuple) and not isinstance(value, np.ndarray):
        return json.dumps(value)
    return value


def _decode_attrs(attrs: h5py.AttributeManager) -> dict:
    out = {}
    for key, value in attrs.items():
        if isinstance(value, bytes):
            value = value.decode()
        if key in JSON_ATTRS and isinstance(value, str):
            try:
                value = json.loads(value)
            except json.JSONDecodeError:
                pass  # upstream files sometimes store plain strings; keep them as they are
        out[key] = value
    return out


def _demo_index(key: str) -> int:
    m = re.fullmatch(r"demo_(\d+)", key)
    return int(m.group(1)) if m else -1


def write_demo_file(
    path: str | os.PathLike,
    demos: Iterable[DemoData],
    data_attrs: dict,
    compress_images: bool = True,
) -> Path:
    """Write demos to ``path`` atomically: a temp file in the same folder, then ``os.replace``.

    An existing file at ``path`` stays intact until the new one is complete.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        total = 0
        with h5py.File(tmp, "w") as f:
            grp = f.create_group("data")
            n = 0
            for i, demo in enumerate(demos):
                _write_demo(grp.create_group(f"demo_{i}"), demo, compress_images)
                total += demo.num_samples
                n += 1
            for key, value in data_attrs.items():
                grp.attrs[key] = _encode_attr(value)
            grp.attrs["num_demos"] = n
            grp.attrs["total"] = total
    return path


def _write_demo(g: h5py.Group, demo: DemoData, compress_images: bool) -> None:
    g.create_dataset("actions", data=np.asarray(demo.actions, dtype=np.float64))
    g.create_dataset("states", data=np.asarray(demo.states, dtype=np.float64))
    g.create_dataset("rewards", data=np.asarray(demo.rewards, dtype=np.uint8))
    g.create_dataset("dones", data=np.asarray(demo.dones, dtype=np.uint8))
    if demo.robot_states is not None:
        g.create_dataset("robot_states", data=np.asarray(demo.robot_states, dtype=np.float64))
    obs = g.create_group("obs")
    for key, value in demo.obs.items():
        value = np.asarray(value)
        if value.dtype == np.uint8 and value.ndim == 4 and compress_images:
            # Per-frame chunks keep random access cheap; lzf is fast and ships with h5py.
            obs.create_dataset(key, data=value, chunks=(1, *value.shape[1:]), compression="lzf")
        else:
            obs.create_dataset(key, data=value)
    g.attrs["num_samples"] = demo.num_samples
    for key, value in demo.attrs.items():
        g.attrs[key] = _encode_attr(value)


class DemoFileReader:
    """Read and validate a demo file in the official layout (upstream or ours).

    Use as a context manager or call ``close()``. Every layout problem raises ``DemoFileError`` naming the
    file and the key.
    """

    def __init__(self, path: str | os.PathLike, validate: bool = True):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"demo file not found: {self.path}")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as e:
            raise DemoFileError(f"{self.path}: not a readable HDF5 file ({e})") from e
        if "data" not in self._f:
            self.close()
            raise DemoFileError(
                f"{self.path}: missing group 'data' (official LIBERO layout expected)"
            )
        self._data = self._f["data"]
        self.data_attrs = _decode_attrs(self._data.attrs)
        self.demo_keys = sorted((k for k in self._data if _demo_index(k) >= 0), key=_demo_index)
        if not self.demo_keys:
            self.close()
            raise DemoFileError(f"{self.path}: group 'data' holds no 'demo_<i>' groups")
        if validate:
            for key in self.demo_keys:
                self._validate_demo(key)

    # -- metadata -------------------------------------------------------------------------------
    @property
    def num_demos(self) -> int:
        return len(self.demo_keys)

    @property
    def image_convention(self) -> str:
        """``upright`` for our files; upstream files carry no attribute and store raw renders."""
        return str(self.data_attrs.get(ATTR_CONVENTION, "raw"))

    @property
    def render_profile(self) -> str | None:
        """The render profile of the frames: ours record it; upstream files are rendered by
        upstream LIBERO itself (the ``libero`` profile). None for one of ours without it."""
        if ATTR_CONVENTION not in self.data_attrs:
            return "libero"
        profile = self.data_attrs.get("tracepolicy_render_profile")
        return None if profile is None else str(profile)

    @property
    def image_keys(self) -> list[str]:
        obs = self._data[self.demo_keys[0]]["obs"]
        return [k for k in obs if obs[k].ndim == 4 and obs[k].dtype == np.uint8]

    def demo_attrs(self, key: str) -> dict:
        return _decode_attrs(self._group(key).attrs)

    def demo_length(self, key: str) -> int:
        return int(self._group(key)["actions"].shape[0])

    # -- data -----------------------------------------------------------------------------------
    def demo(self, key: str, obs_keys: Iterable[str] | None = None) -> DemoData:
        """Load one demo into memory (``obs_keys`` limits which observations are read)."""
        g = self._group(key)
        obs_group = g["obs"]
        keys = list(obs_group) if obs_keys is None else list(obs_keys)
        obs = {}
        for k in keys:
            if k not in obs_group:
                raise DemoFileError(
                    f"{self.path}: {key}/obs has no key '{k}' (has {sorted(obs_group)})"
                )
            obs[k] = obs_group[k][()]
        return DemoData(
            actions=g["actions"][()],
            states=g["states"][()],
            obs=obs,
            rewards=g["rewards"][()],
            dones=g["dones"][()],
            robot_states=g["robot_states"][()] if "robot_states" in g else None,
            attrs=_decode_attrs(g.attrs),
        )

    def _group(self, key: str) -> h5py.Group:
        if key not in self._data:
            raise DemoFileError(f"{self.path}: no demo '{key}' (has {self.demo_keys[:5]}...)")
        return self._data[key]

    def _validate_demo(self, key: str) -> None:
        g = self._data[key]
        where = f"{self.path}: data/{key}"
        for k in REQUIRED_DEMO_KEYS:
            if k not in g:
                raise DemoFileError(f"{where} is missing '{k}'")
        if "obs" not in g:
            raise DemoFileError(f"{where} is missing the 'obs' group")
        actions = g["actions"]
        if actions.ndim != 2 or actions.shape[1] != 7:
            raise DemoFileError(f"{where}/actions has shape {actions.shape}; expected (T, 7)")
        T = actions.shape[0]
        if T == 0:
            raise DemoFileError(f"{where}/actions is empty")
        for k in ("states", "rewards", "dones"):
            if g[k].shape[0] != T:
                raise DemoFileError(f"{where}/{k} has {g[k].shape[0]} rows; actions has {T}")
        for k, value in g["obs"].items():
            if value.shape[0] != T:
                raise DemoFileError(f"{where}/obs/{k} has {value.shape[0]} rows; actions has {T}")
            trailing = OBS_TRAILING_SHAPES.get(k)
            if trailing is not None and tuple(value.shape[1:]) != trailing:
                raise DemoFileError(
                    f"{where}/obs/{k} has shape {value.shape}; expected (T, {', '.join(map(str, trailing))})"
                )
            if k in IMAGE_OBS_KEYS and (
                value.ndim != 4 or value.shape[-1] != 3 or value.dtype != np.uint8
            ):
                raise DemoFileError(
                    f"{where}/obs/{k} has shape {value.shape} {value.dtype}; expected (T, H, W, 3) uint8"
                )

    def close(self) -> None:
        if getattr(self, "_f", None) is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> DemoFileReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
