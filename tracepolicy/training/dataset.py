"""Training samples from official-layout HDF5 demo files and their trace sidecars, held in memory.

Every frame of every demo is one sample. A sample at step ``t`` holds the observations of steps
``t - n_obs + 1 .. t`` and the actions of steps ``t - n_obs + 1 .. t - n_obs + horizon`` (Diffusion
Policy's alignment: the chunk starts at the oldest observation). Indices past either end of the episode
repeat the end frame; actions there are marked in ``action_is_pad``.

Images are converted to the upright convention once at load time, resized to the policy resolution and
kept as one contiguous uint8 array per camera, so a batch is a handful of numpy gathers.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm.auto import tqdm

from tracepolicy.batch_keys import (
    ACTION,
    ACTION_IS_PAD,
    INSTRUCTION,
    STATE,
    TRACE,
    TRACE_DEPTH,
    TRACE_VALID,
    image_key,
)
from tracepolicy.data import sidecar
from tracepolicy.data.hdf5 import DemoFileError, DemoFileReader
from tracepolicy.images import resize_frames, to_upright
from tracepolicy.paths import trace_sidecar
from tracepolicy.training.augment import TraceAugmentation

# Env camera name -> the official HDF5 observation key.
CAMERA_HDF5_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}
# The policy's 8-D state, in this order.
STATE_KEYS = ("ee_pos", "ee_ori", "gripper_states")
TRACE_POINTS = sidecar.TRACE_POINTS


def read_instruction(reader: DemoFileReader) -> str:
    info = reader.data_attrs.get("problem_info")
    if isinstance(info, dict) and info.get("language_instruction"):
        return str(info["language_instruction"]).strip()
    raise DemoFileError(
        f"{reader.path}: data attr 'problem_info' has no 'language_instruction' "
        f"(got {info!r}); the official layout stores the task instruction there"
    )


def start_layouts(reader: DemoFileReader, keys: Sequence[str]) -> dict[str, list[int]]:
    """Where the demos `keys` start: {"init_states": official ids, "layout_seeds": sampled seeds}.
    Upstream demos (no layout attribute) start from official init states."""
    out: dict[str, list[int]] = {"init_states": [], "layout_seeds": []}
    for key in keys:
        a = reader.demo_attrs(key)
        if a.get("tracepolicy_layout") == "sampled":
            out["layout_seeds"].append(int(a["tracepolicy_layout_seed"]))
        elif "init_state_id" in a:
            out["init_states"].append(int(a["init_state_id"]))
    return out


@dataclass
class SampleLayout:
    """The temporal window of a sample: Diffusion Policy's 2 observation / 16 action steps."""

    n_obs_steps: int = 2
    horizon: int = 16

    def windows(
        self, t: np.ndarray, length: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Episode-relative obs and action indices (clamped) and the action pad mask for steps ``t``."""
        t = np.asarray(t)[:, None]
        length = np.asarray(length)[:, None]
        obs = t - self.n_obs_steps + 1 + np.arange(self.n_obs_steps)
        act = t - self.n_obs_steps + 1 + np.arange(self.horizon)
        pad = (act < 0) | (act >= length)
        return np.clip(obs, 0, length - 1), np.clip(act, 0, length - 1), pad


def normalisation_stats(**arrays: np.ndarray) -> dict[str, dict[str, list[float]]]:
    """Per-dimension min/max/mean/std of each named (N, D) array, as the policy's normaliser takes them."""
    out = {}
    for name, values in arrays.items():
        v = np.asarray(values, dtype=np.float64)
        out[name] = {
            "min": v.min(0).tolist(),
            "max": v.max(0).tolist(),
            "mean": v.mean(0).tolist(),
            "std": v.std(0).tolist(),
        }
    return out


class DemoDataset:
    """All frames of a set of demo files, with traces from their sidecars (see module docstring)."""

    def __init__(
        self,
        files: Sequence[str | os.PathLike],
        cameras: Sequence[str] = ("agentview", "robot0_eye_in_hand"),
        image_size: int = 128,
        n_obs_steps: int = 2,
        horizon: int = 16,
        requery_every: int | None = None,
        require_traces: bool = True,
        augmentation: TraceAugmentation | None = None,
        max_demos_per_file: int | None = None,
        progress: bool = True,
        trace_depth: bool = False,  # also each trace's first-point depth (batch key trace_depth)
    ):
        if not files:
            raise ValueError("DemoDataset: no demo files given")
        for cam in cameras:
            if cam not in CAMERA_HDF5_KEYS:
                raise ValueError(
                    f"DemoDataset: unknown camera {cam!r}; expected one of {list(CAMERA_HDF5_KEYS)}"
                )
        self.files = [Path(f) for f in files]
        self.cameras = list(cameras)
        self.image_size = int(image_size)
        self.layout = SampleLayout(n_obs_steps, horizon)
        self.requery_every = requery_every
        self.trace_key = sidecar.trace_key(requery_every)
        self.depth_key = sidecar.depth_key(requery_every) if trace_depth else None
        self.augmentation = augmentation or TraceAugmentation()
        self._load(max_demos_per_file, require_traces, progress)

    # -- loading ---------------------------------------------------------------------------------
    def _file_key(self, path: Path) -> str:
        """A file's name in the records: its name, or folder/name where files come from several
        folders (suites share task file names, e.g. libero_goal and libero_goal_swap)."""
        if len({f.parent for f in self.files}) == 1:
            return path.name
        return f"{path.parent.name}/{path.name}"

    def _plan(self, max_demos: int | None) -> list[tuple[Path, list[str], list[int]]]:
        plan = []
        for path in self.files:
            with DemoFileReader(path) as reader:
                keys = reader.demo_keys[:max_demos] if max_demos else reader.demo_keys
                obs0 = reader._group(keys[0])["obs"]
                for cam in self.cameras:
                    if CAMERA_HDF5_KEYS[cam] not in obs0:
                        raise DemoFileError(
                            f"{path}: {keys[0]}/obs has no '{CAMERA_HDF5_KEYS[cam]}' for camera {cam!r}"
                        )
                for key in STATE_KEYS:
                    if key not in obs0:
                        raise DemoFileError(
                            f"{path}: {keys[0]}/obs has no '{key}' (state needs {STATE_KEYS})"
                        )
                if not plan:  # what the data was recorded with (checkpoints record it)
                    self.source_info = {
                        "resolution": list(obs0[CAMERA_HDF5_KEYS[self.cameras[0]]].shape[1:3]),
                        "image_convention": reader.image_convention,
                        "render_profile": reader.render_profile,
                        "layouts": {},
                    }
                self.source_info["layouts"][self._file_key(path)] = start_layouts(reader, keys)
                plan.append((path, keys, [reader.demo_length(k) for k in keys]))
        return plan

    def _load(self, max_demos: int | None, require_traces: bool, progress: bool) -> None:
        plan = self._plan(max_demos)
        total = sum(sum(lengths) for _, _, lengths in plan)
        s = self.image_size
        self.images = {cam: np.empty((total, s, s, 3), dtype=np.uint8) for cam in self.cameras}
        self.state = np.empty((total, 8), dtype=np.float32)
        self.action = np.empty((total, 7), dtype=np.float32)
        self.trace = np.zeros((total, TRACE_POINTS, 2), dtype=np.float32)
        self.trace_valid = np.zeros(total, dtype=bool)
        self.trace_depth = np.full(total, np.nan, dtype=np.float32) if self.depth_key else None
        self.episode_start = np.empty(total, dtype=np.int64)
        self.episode_length = np.empty(total, dtype=np.int64)
        self.episode_of_frame = np.empty(total, dtype=np.int64)
        self.episodes: list[dict] = []  # file, demo key, instruction, start, length
        self.instructions: list[str] = []
        obs_keys = [CAMERA_HDF5_KEYS[c] for c in self.cameras] + list(STATE_KEYS)
        bar = tqdm(total=total, desc="loading demos", unit="frame", disable=not progress)
        pos = 0
        for path, keys, lengths in plan:
            with DemoFileReader(path, validate=True) as reader:
                instruction = read_instruction(reader)
                if instruction not in self.instructions:
                    self.instructions.append(instruction)
                traces = self._open_sidecar(path, require_traces)
                for key, length in zip(keys, lengths, strict=True):
                    demo = reader.demo(key, obs_keys=obs_keys)
                    sl = slice(pos, pos + length)
                    for cam in self.cameras:
                        frames = to_upright(
                            demo.obs[CAMERA_HDF5_KEYS[cam]], reader.image_convention
                        )
                        self.images[cam][sl] = resize_frames(frames, s)
                    self.state[sl] = np.concatenate([demo.obs[k] for k in STATE_KEYS], axis=1)
                    self.action[sl] = demo.actions
                    if traces is not None:
                        self.trace[sl], self.trace_valid[sl] = self._read_trace(traces, key, length)
                        if self.depth_key:
                            self.trace_depth[sl] = sidecar.read(traces, key, self.depth_key, length)
                    self.episode_start[sl] = pos
                    self.episode_length[sl] = length
                    self.episode_of_frame[sl] = len(self.episodes)
                    self.episodes.append(
                        {
                            "file": str(path),
                            "demo": key,
                            "instruction": instruction,
                            "start": pos,
                            "length": length,
                        }
                    )
                    pos += length
                    bar.update(length)
                if traces is not None:
                    traces.close()
        bar.close()

    def _open_sidecar(self, demo_path: Path, required: bool) -> h5py.File | None:
        path = trace_sidecar(demo_path)
        if not path.is_file():
            if required:
                raise FileNotFoundError(
                    f"trace sidecar not found: {path} (label it with `python -m tracepolicy.data label "
                    f"path={demo_path}`, or train with trace=none)"
                )
            return None
        return sidecar.open_sidecar(path, self.requery_every)

    def _read_trace(self, f: h5py.File, key: str, length: int) -> tuple[np.ndarray, np.ndarray]:
        trace = sidecar.read(f, key, self.trace_key, length)
        valid = np.isfinite(trace).all(axis=(1, 2))
        return np.where(valid[:, None, None], trace, 0.0).astype(np.float32), valid

    # -- sampling --------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.action.shape[0])

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Min/max (and mean/std) of actions and state over every frame: the policy's normaliser."""
        return normalisation_stats(action=self.action, state=self.state)

    def traces_for(self, indices: Sequence[int], rng: np.random.Generator | None = None):
        """The (augmented when ``rng`` is given) traces and validity flags of samples ``indices``."""
        idx = np.asarray(indices, dtype=np.int64)
        trace, valid = self.trace[idx], self.trace_valid[idx]
        if rng is not None and self.augmentation.active:
            trace, valid = self.augmentation(trace, valid, self.image_size, rng)
        return trace, valid

    def get_batch(
        self,
        indices: Sequence[int],
        rng: np.random.Generator | None = None,
        traces: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> dict:
        """A collated batch in the policy's keys (see docs/ARCHITECTURE.md).

        ``rng`` drives trace augmentation; ``traces`` (from ``traces_for``) overrides it, so DDP ranks can
        share one augmentation draw over the global batch.
        """
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(
                f"sample index out of range [0, {len(self)}): {idx.min()}..{idx.max()}"
            )
        start, length = self.episode_start[idx], self.episode_length[idx]
        obs_t, act_t, pad = self.layout.windows(idx - start, length)
        obs_i, act_i = obs_t + start[:, None], act_t + start[:, None]
        trace, valid = traces if traces is not None else self.traces_for(idx, rng)
        batch = {image_key(cam): torch.from_numpy(self.images[cam][obs_i]) for cam in self.cameras}
        batch.update(
            {
                STATE: torch.from_numpy(self.state[obs_i]),
                ACTION: torch.from_numpy(self.action[act_i]),
                ACTION_IS_PAD: torch.from_numpy(pad),
                TRACE: torch.from_numpy(np.ascontiguousarray(trace)),
                TRACE_VALID: torch.from_numpy(np.ascontiguousarray(valid)),
                INSTRUCTION: [self.episodes[e]["instruction"] for e in self.episode_of_frame[idx]],
            }
        )
        if self.trace_depth is not None:
            batch[TRACE_DEPTH] = torch.from_numpy(self.trace_depth[idx])
        return batch

    def __getitem__(self, i: int) -> dict:
        """One unbatched sample (for inspection; training uses ``get_batch``)."""
        batch = self.get_batch([i])
        return {k: v[0] for k, v in batch.items()}


class BatchIndexSampler:
    """Which samples form the batch of a training step: a pure function of (seed, step, rank).

    Each epoch is a fresh permutation seeded by ``(seed, epoch)``; the global batch is cut into equal
    per-rank slices, so 2 ranks see exactly the samples 1 rank sees with twice the batch. No state:
    resuming at step ``s`` continues the same sequence.
    """

    def __init__(
        self, num_samples: int, batch_size: int, seed: int = 0, rank: int = 0, world_size: int = 1
    ):
        if num_samples < 1:
            raise ValueError("BatchIndexSampler: the dataset is empty")
        self.num_samples, self.batch_size = int(num_samples), int(batch_size)
        self.seed, self.rank, self.world_size = int(seed), int(rank), int(world_size)
        self.global_batch = self.batch_size * self.world_size

    def global_indices(self, step: int) -> np.ndarray:
        per_epoch = self.num_samples // self.global_batch
        if per_epoch == 0:  # fewer samples than one batch: draw with replacement
            return np.random.default_rng([self.seed, step]).integers(
                0, self.num_samples, self.global_batch
            )
        epoch, pos = divmod(step, per_epoch)
        perm = np.random.default_rng([self.seed, epoch]).permutation(self.num_samples)
        return perm[pos * self.global_batch : (pos + 1) * self.global_batch]

    def indices(self, step: int) -> np.ndarray:
        return self.global_indices(step)[self.local_slice]

    def augmentation_rng(self, step: int) -> np.random.Generator:
        """One draw per global batch (the same on every rank): slice its result with ``local_slice``."""
        return np.random.default_rng([self.seed, step, 1])

    @property
    def local_slice(self) -> slice:
        return slice(self.rank * self.batch_size, (self.rank + 1) * self.batch_size)
