"""LeRobot-format LIBERO datasets: read through lerobot's ``LeRobotDataset``, export ours with it.

Reading (``LeRobotLiberoDataset``): episodes are kept when all their tasks are instructions of the
suite (the public sets mix the four suites); images arrive 180°-rotated and are converted with
``to_upright(img, "rot180")``; sequence windows use ``delta_timestamps`` in units of the dataset's own
``fps`` metadata (10 in the public LIBERO sets although control runs at 20 Hz: one window step is one
recorded frame either way). Traces come from a sidecar keyed by episode and frame:

    {root}/traces.hdf5  attrs as the demo sidecar (camera, image_convention=upright, coords, requery_every)
                        group episode_{episode_index:06d}: trace_requery / trace_once (T, 8, 2) float32,
                        query_step_requery / query_step_once (T,) int32; row = frame_index

Exporting (``export_lerobot``): our demo files become a LeRobot dataset (``LeRobotDataset.create``,
``add_frame``, ``save_episode``) in the same conventions as the public LIBERO sets, plus that sidecar.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
import torch

from tracepolicy.data.hdf5 import DemoFileReader
from tracepolicy.images import from_upright, to_upright
from tracepolicy.paths import trace_sidecar
from tracepolicy.training.augment import TraceAugmentation
from tracepolicy.training.dataset import (
    CAMERA_HDF5_KEYS,
    STATE_KEYS,
    TRACE_POINTS,
    normalisation_stats,
    read_instruction,
    resize_frames,
    trace_key,
)

# The public LIBERO sets' feature names (HuggingFaceVLA/libero, lerobot/libero*).
LEROBOT_CAMERAS = {
    "agentview": "observation.images.image",
    "robot0_eye_in_hand": "observation.images.image2",
}
WRIST_ALTERNATIVES = ("observation.images.image2", "observation.images.wrist_image")
STATE_FEATURE, ACTION_FEATURE = "observation.state", "action"
LEROBOT_CONVENTION = "rot180"
TRACES_FILE = "traces.hdf5"


def _episode_group(episode_index: int) -> str:
    return f"episode_{int(episode_index):06d}"


def _normalise_instruction(text: str) -> str:
    return " ".join(str(text).lower().split())


class LeRobotLiberoDataset:
    """A LeRobot LIBERO dataset with the ``DemoDataset`` interface (``get_batch``, ``stats``, ...)."""

    def __init__(
        self,
        repo_id: str,
        root: str | os.PathLike | None = None,
        instructions: Sequence[str] | None = None,
        traces_path: str | os.PathLike | None = None,
        cameras: Sequence[str] = ("agentview", "robot0_eye_in_hand"),
        image_size: int = 128,
        n_obs_steps: int = 2,
        horizon: int = 16,
        requery_every: int | None = None,
        require_traces: bool = True,
        augmentation: TraceAugmentation | None = None,
        image_convention: str = LEROBOT_CONVENTION,
        progress: bool = True,
    ):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(repo_id, root=root)
        self.camera_keys = {cam: self._camera_feature(meta, cam) for cam in cameras}
        episodes = self._select_episodes(meta, instructions)
        self.fps = int(meta.fps)
        window = {
            **{
                key: [(k - n_obs_steps + 1) / self.fps for k in range(n_obs_steps)]
                for key in self.camera_keys.values()
            },
            STATE_FEATURE: [(k - n_obs_steps + 1) / self.fps for k in range(n_obs_steps)],
            ACTION_FEATURE: [(k - n_obs_steps + 1) / self.fps for k in range(horizon)],
        }
        self.lerobot = LeRobotDataset(
            repo_id, root=root, episodes=episodes, delta_timestamps=window
        )
        self.cameras, self.image_size = list(cameras), int(image_size)
        self.n_obs_steps, self.horizon = n_obs_steps, horizon
        self.image_convention = image_convention
        self.augmentation = augmentation or TraceAugmentation()
        self.requery_every = requery_every
        self.trace_key = trace_key(requery_every)

        columns = self.lerobot.hf_dataset.select_columns(
            ["episode_index", "frame_index", "task_index", ACTION_FEATURE, STATE_FEATURE]
        ).with_format("numpy")
        self.episode_index = np.asarray(columns["episode_index"], dtype=np.int64)
        self.frame_index = np.asarray(columns["frame_index"], dtype=np.int64)
        self._actions = np.stack(columns[ACTION_FEATURE]).astype(np.float32)
        self._states = np.stack(columns[STATE_FEATURE]).astype(np.float32)
        task_of = {
            int(i): t for t, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)
        }
        self.task_of_frame = [task_of[int(i)] for i in columns["task_index"]]
        self.instructions = list(dict.fromkeys(self.task_of_frame))
        self.trace, self.trace_valid = self._load_traces(traces_path, root, require_traces)
        shape = meta.features[self.camera_keys[self.cameras[0]]]["shape"]
        self.source_info = {
            "resolution": list(shape[:2]) if shape[-1] == 3 else list(shape[1:]),
            "image_convention": image_convention,
            "render_profile": None,
            "fps": self.fps,
            "repo_id": repo_id,
        }

    # -- setup ----------------------------------------------------------------------------------
    @staticmethod
    def _camera_feature(meta, cam: str) -> str:
        names = [LEROBOT_CAMERAS.get(cam)] + (
            list(WRIST_ALTERNATIVES) if cam == "robot0_eye_in_hand" else []
        )
        for name in names:
            if name in meta.features:
                return name
        raise KeyError(
            f"LeRobot dataset {meta.repo_id}: no image feature for camera {cam!r} (tried {names}; "
            f"features: {sorted(meta.features)})"
        )

    @staticmethod
    def _select_episodes(meta, instructions: Sequence[str] | None) -> list[int] | None:
        if instructions is None:
            return None
        wanted = {_normalise_instruction(s) for s in instructions}
        keep = [
            int(ep["episode_index"])
            for ep in meta.episodes
            if all(_normalise_instruction(t) in wanted for t in ep["tasks"])
        ]
        if not keep:
            raise ValueError(
                f"LeRobot dataset {meta.repo_id}: no episode has a task among the suite's instructions "
                f"{sorted(wanted)[:3]}...; its tasks are {list(meta.tasks.index)[:5]}..."
            )
        return keep

    def _load_traces(self, path, root, required: bool) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.episode_index)
        trace, valid = np.zeros((n, TRACE_POINTS, 2), np.float32), np.zeros(n, bool)
        path = Path(path) if path else (Path(root) / TRACES_FILE if root else None)
        if path is None or not path.is_file():
            if required:
                raise FileNotFoundError(
                    f"LeRobot trace sidecar not found: {path} (expected groups episode_NNNNNN with "
                    f"'{self.trace_key}' rows per frame; train with trace=none to go without)"
                )
            return trace, valid
        with h5py.File(path, "r") as f:
            for attr, expected in (("image_convention", "upright"), ("coords", "normalized_xy")):
                got = f.attrs.get(attr)
                got = got.decode() if isinstance(got, bytes) else got
                if got != expected:
                    raise ValueError(f"{path}: attr '{attr}' is {got!r}; expected {expected!r}")
            if (
                self.requery_every is not None
                and int(f.attrs.get("requery_every", -1)) != self.requery_every
            ):
                raise ValueError(
                    f"{path}: labelled with requery_every={f.attrs.get('requery_every')!r}; "
                    f"training asks for {self.requery_every}"
                )
            for ep in np.unique(self.episode_index):
                rows = np.flatnonzero(self.episode_index == ep)
                key = f"{_episode_group(ep)}/{self.trace_key}"
                if key not in f:
                    raise KeyError(f"{path}: missing '{key}' for episode {ep}")
                values = f[key][()]
                frames = self.frame_index[rows]
                if frames.max() >= len(values):
                    raise ValueError(
                        f"{path}: '{key}' has {len(values)} rows; episode {ep} has frame {frames.max()}"
                    )
                trace[rows] = values[frames]
        valid = np.isfinite(trace).all(axis=(1, 2))
        trace[~valid] = 0.0
        return trace, valid

    # -- the DemoDataset interface ------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.episode_index)

    @property
    def num_episodes(self) -> int:
        return len(np.unique(self.episode_index))

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Over the selected episodes only (the public sets' own stats cover every suite)."""
        return normalisation_stats(action=self._actions, state=self._states)

    def traces_for(self, indices, rng: np.random.Generator | None = None):
        idx = np.asarray(indices, dtype=np.int64)
        trace, valid = self.trace[idx], self.trace_valid[idx]
        if rng is not None and self.augmentation.active:
            trace, valid = self.augmentation(trace, valid, self.image_size, rng)
        return trace, valid

    def _images(self, value: torch.Tensor) -> np.ndarray:
        """lerobot's float (S, 3, H, W) in [0, 1] -> upright uint8 (S, size, size, 3)."""
        frames = (value.permute(0, 2, 3, 1) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()
        return resize_frames(to_upright(frames, self.image_convention), self.image_size)

    def get_batch(self, indices, rng: np.random.Generator | None = None, traces=None) -> dict:
        idx = np.asarray(indices, dtype=np.int64)
        items = [self.lerobot[int(i)] for i in idx]
        trace, valid = traces if traces is not None else self.traces_for(idx, rng)
        batch = {
            f"images.{cam}": torch.from_numpy(np.stack([self._images(it[key]) for it in items]))
            for cam, key in self.camera_keys.items()
        }
        batch.update(
            state=torch.stack([it[STATE_FEATURE] for it in items]).float(),
            action=torch.stack([it[ACTION_FEATURE] for it in items]).float(),
            action_is_pad=torch.stack([it[f"{ACTION_FEATURE}_is_pad"] for it in items]),
            trace=torch.from_numpy(np.ascontiguousarray(trace)),
            trace_valid=torch.from_numpy(np.ascontiguousarray(valid)),
            instruction=[it["task"] for it in items],
        )
        return batch

    def __getitem__(self, i: int) -> dict:
        return {k: v[0] for k, v in self.get_batch([i]).items()}


def export_lerobot(
    files: Sequence[str | os.PathLike],
    repo_id: str,
    root: str | os.PathLike,
    fps: int = 20,
    cameras: Sequence[str] = ("agentview", "robot0_eye_in_hand"),
    use_videos: bool = False,
    progress: bool = True,
) -> Path:
    """Write demo files (+ their trace sidecars, when present) as a LeRobot dataset at ``root``.

    Images are stored 180°-rotated like the public LIBERO sets; the folder appears atomically.
    ``fps=20`` records the true control rate (the public sets say 10).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} exists: export_lerobot writes a new dataset folder")
    readers = [DemoFileReader(f) for f in files]
    try:
        first = readers[0].demo(
            readers[0].demo_keys[0], obs_keys=[CAMERA_HDF5_KEYS[c] for c in cameras]
        )
        features = {
            LEROBOT_CAMERAS[cam]: {
                "dtype": "video" if use_videos else "image",
                "shape": tuple(first.obs[CAMERA_HDF5_KEYS[cam]].shape[1:]),
                "names": ["height", "width", "channel"],
            }
            for cam in cameras
        }
        features[STATE_FEATURE] = {
            "dtype": "float32",
            "shape": (8,),
            "names": ["x", "y", "z", "ax", "ay", "az", "g0", "g1"],
        }
        features[ACTION_FEATURE] = {
            "dtype": "float32",
            "shape": (7,),
            "names": ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"],
        }
        root.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
        tmp.rmdir()  # LeRobotDataset.create wants to make the folder itself
        try:
            ds = LeRobotDataset.create(
                repo_id,
                fps=fps,
                features=features,
                root=tmp,
                robot_type="panda",
                use_videos=use_videos,
            )
            traces_out = h5py.File(tmp / TRACES_FILE, "w")
            traces_out.attrs.update(
                camera="agentview", image_convention="upright", coords="normalized_xy"
            )
            episode = 0
            total = sum(r.num_demos for r in readers)
            with tqdm(
                total=total, desc="export to LeRobot", unit="demo", disable=not progress
            ) as bar:
                for reader in readers:
                    instruction = read_instruction(reader)
                    sidecar = trace_sidecar(reader.path)
                    labels = h5py.File(sidecar, "r") if sidecar.is_file() else None
                    if labels is not None and "requery_every" in labels.attrs:
                        traces_out.attrs["requery_every"] = labels.attrs["requery_every"]
                    for key in reader.demo_keys:
                        demo = reader.demo(
                            key, obs_keys=[CAMERA_HDF5_KEYS[c] for c in cameras] + list(STATE_KEYS)
                        )
                        images = {
                            cam: from_upright(
                                to_upright(
                                    demo.obs[CAMERA_HDF5_KEYS[cam]], reader.image_convention
                                ),
                                LEROBOT_CONVENTION,
                            )
                            for cam in cameras
                        }
                        state = np.concatenate([demo.obs[k] for k in STATE_KEYS], axis=1).astype(
                            np.float32
                        )
                        for t in range(demo.num_samples):
                            frame = {LEROBOT_CAMERAS[cam]: images[cam][t] for cam in cameras}
                            frame.update(
                                {
                                    STATE_FEATURE: state[t],
                                    ACTION_FEATURE: demo.actions[t].astype(np.float32),
                                    "task": instruction,
                                }
                            )
                            ds.add_frame(frame)
                        ds.save_episode()
                        if labels is not None and key in labels:
                            g = traces_out.create_group(_episode_group(episode))
                            for name in labels[key]:
                                g[name] = labels[key][name][()]
                        episode += 1
                        bar.update(1)
                    if labels is not None:
                        labels.close()
            traces_out.close()
            ds.finalize()
            os.replace(tmp, root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        for r in readers:
            r.close()
    return root


def main(argv: list[str] | None = None) -> int:
    """``python -m tracepolicy.training.lerobot_io --repo-id me/libero_goal_ours --root out/ FILE...``"""
    import argparse

    parser = argparse.ArgumentParser(
        description="export demo files (+ trace sidecars) to LeRobot format"
    )
    parser.add_argument("files", nargs="+", help="*_demo.hdf5 files in the official layout")
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--root", required=True, help="a new folder for the dataset")
    parser.add_argument("--fps", type=int, default=20)
    parser.add_argument("--videos", action="store_true", help="encode videos instead of PNG frames")
    args = parser.parse_args(argv)
    out = export_lerobot(args.files, args.repo_id, args.root, fps=args.fps, use_videos=args.videos)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
