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
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from omegaconf import MISSING

from tracepolicy.data import sidecar
from tracepolicy.data.hdf5 import DemoFileReader
from tracepolicy.errors import BadFileError, ConfigError, OutputExistsError
from tracepolicy.images import from_upright, resize_frames, to_upright
from tracepolicy.paths import trace_sidecar
from tracepolicy.training.augment import TraceAugmentation
from tracepolicy.training.dataset import (
    CAMERA_HDF5_KEYS,
    STATE_KEYS,
    TRACE_POINTS,
    normalisation_stats,
    read_instruction,
)

# The public LIBERO sets' feature names: HuggingFaceVLA/libero names the wrist camera ``image2``,
# lerobot/libero_*_image and the IPEC-COMMUNITY sets ``wrist_image``; openpi-style conversions
# drop the ``observation.`` prefixes and say ``actions``. The first name of each is what we write.
LEROBOT_CAMERAS = {
    "agentview": "observation.images.image",
    "robot0_eye_in_hand": "observation.images.image2",
}
FEATURE_ALTERNATIVES = {
    "agentview": ("observation.images.image", "image"),
    "robot0_eye_in_hand": (
        "observation.images.image2",
        "observation.images.wrist_image",
        "wrist_image",
    ),
    "state": ("observation.state", "state"),
    "action": ("action", "actions"),
}
STATE_FEATURE, ACTION_FEATURE = "observation.state", "action"
LEROBOT_CONVENTION = "rot180"
TRACES_FILE = "traces.hdf5"


def feature_name(meta, what: str) -> str:
    """The dataset's feature for ``what`` (a camera, ``state`` or ``action``) among the names the
    public LIBERO sets use (``FEATURE_ALTERNATIVES``)."""
    names = FEATURE_ALTERNATIVES.get(what, (what,))
    for name in names:
        if name in meta.features:
            return name
    kind = f"image feature for camera {what!r}" if what not in ("state", "action") else what
    raise KeyError(
        f"LeRobot dataset {meta.repo_id}: no {kind} (tried {list(names)}; "
        f"features: {sorted(meta.features)})"
    )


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
        trace_depth: bool = False,
    ):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        if trace_depth:
            raise ConfigError(
                f"LeRobot set {repo_id!r}: policy.trace_frame=gripper3d lifts each trace with the "
                "depth rendered at its first point, and a LeRobot set holds no simulator states "
                "to render it from; train it on HDF5 demos (data.source=hdf5)"
            )

        meta = LeRobotDatasetMetadata(repo_id, root=root)
        self.camera_keys = {cam: self._camera_feature(meta, cam) for cam in cameras}
        self.state_key = feature_name(meta, "state")
        self.action_key = feature_name(meta, "action")
        episodes = self._select_episodes(meta, instructions)
        self.fps = int(meta.fps)
        window = {
            **{
                key: [(k - n_obs_steps + 1) / self.fps for k in range(n_obs_steps)]
                for key in self.camera_keys.values()
            },
            self.state_key: [(k - n_obs_steps + 1) / self.fps for k in range(n_obs_steps)],
            self.action_key: [(k - n_obs_steps + 1) / self.fps for k in range(horizon)],
        }
        self.lerobot = LeRobotDataset(
            repo_id, root=root, episodes=episodes, delta_timestamps=window
        )
        self.cameras, self.image_size = list(cameras), int(image_size)
        self.n_obs_steps, self.horizon = n_obs_steps, horizon
        self.image_convention = image_convention
        self.augmentation = augmentation or TraceAugmentation()
        self.requery_every = requery_every
        self.trace_key = sidecar.trace_key(requery_every)

        columns = self.lerobot.hf_dataset.select_columns(
            ["episode_index", "frame_index", "task_index", self.action_key, self.state_key]
        ).with_format("numpy")
        self.episode_index = np.asarray(columns["episode_index"], dtype=np.int64)
        self.frame_index = np.asarray(columns["frame_index"], dtype=np.int64)
        self._actions = np.stack(columns[self.action_key]).astype(np.float32)
        self._states = np.stack(columns[self.state_key]).astype(np.float32)
        task_of = {
            int(i): t for t, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)
        }
        self.task_of_frame = [task_of[int(i)] for i in columns["task_index"]]
        self.instructions = list(dict.fromkeys(self.task_of_frame))
        # The public sets are upstream LIBERO renders; our export records its files' profile.
        self.render_profile = "libero"
        self.trace, self.trace_valid = self._load_traces(traces_path, root, require_traces)
        shape = meta.features[self.camera_keys[self.cameras[0]]]["shape"]
        self.source_info = {
            "resolution": list(shape[:2]) if shape[-1] == 3 else list(shape[1:]),
            "image_convention": image_convention,
            "render_profile": self.render_profile,
            "fps": self.fps,
            "repo_id": repo_id,
        }

    # -- setup ----------------------------------------------------------------------------------
    @staticmethod
    def _camera_feature(meta, cam: str) -> str:
        return feature_name(meta, cam)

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
        with sidecar.open_sidecar(path, self.requery_every) as f:
            if "render_profile" in f.attrs:
                self.render_profile = str(f.attrs["render_profile"])
            for ep in np.unique(self.episode_index):
                rows = np.flatnonzero(self.episode_index == ep)
                values = sidecar.read(f, _episode_group(ep), self.trace_key)
                frames = self.frame_index[rows]
                if frames.max() >= len(values):
                    raise sidecar.SidecarError(
                        f"{path}: '{_episode_group(ep)}/{self.trace_key}' has {len(values)} rows; "
                        f"episode {ep} has frame {frames.max()}"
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
            state=torch.stack([it[self.state_key] for it in items]).float(),
            action=torch.stack([it[self.action_key] for it in items]).float(),
            action_is_pad=torch.stack([it[f"{self.action_key}_is_pad"] for it in items]),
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
    image_size: int | None = None,
    feature_names: dict[str, str] | None = None,
) -> Path:
    """Write demo files (+ their trace sidecars, when present) as a LeRobot dataset at ``root``.

    Images are stored 180°-rotated like the public LIBERO sets; the folder appears atomically.
    ``fps=20`` records the true control rate (the public sets say 10). ``image_size`` resizes
    the frames (the public sets: 256); ``feature_names`` renames features, keyed by camera,
    ``state`` or ``action`` (e.g. ``{"robot0_eye_in_hand": "observation.images.wrist_image"}``,
    another public variant; see ``FEATURE_ALTERNATIVES``).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} exists: export_lerobot writes a new dataset folder")
    defaults = {**LEROBOT_CAMERAS, "state": STATE_FEATURE, "action": ACTION_FEATURE}
    unknown = set(feature_names or {}) - set(defaults)
    if unknown:
        raise ConfigError(
            f"feature_names: unknown keys {sorted(unknown)}; expected {sorted(defaults)}"
        )
    names = {k: (feature_names or {}).get(k, v) for k, v in defaults.items()}
    readers = [DemoFileReader(f) for f in files]
    try:
        first = readers[0].demo(
            readers[0].demo_keys[0], obs_keys=[CAMERA_HDF5_KEYS[c] for c in cameras]
        )
        shapes = {cam: tuple(first.obs[CAMERA_HDF5_KEYS[cam]].shape[1:]) for cam in cameras}
        if image_size:
            shapes = {cam: (int(image_size), int(image_size), 3) for cam in cameras}
        features = {
            names[cam]: {
                "dtype": "video" if use_videos else "image",
                "shape": shapes[cam],
                "names": ["height", "width", "channel"],
            }
            for cam in cameras
        }
        features[names["state"]] = {
            "dtype": "float32",
            "shape": (8,),
            "names": ["x", "y", "z", "ax", "ay", "az", "g0", "g1"],
        }
        features[names["action"]] = {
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
            traces_out.attrs.update(sidecar.FORMAT)
            episode = 0
            total = sum(r.num_demos for r in readers)
            with tqdm(
                total=total, desc="export to LeRobot", unit="demo", disable=not progress
            ) as bar:
                for reader in readers:
                    if reader.render_profile:
                        traces_out.attrs["render_profile"] = reader.render_profile
                    instruction = read_instruction(reader)
                    source = trace_sidecar(reader.path)
                    labels = h5py.File(source, "r") if source.is_file() else None
                    if labels is not None and sidecar.ATTR_REQUERY_EVERY in labels.attrs:
                        k = labels.attrs[sidecar.ATTR_REQUERY_EVERY]
                        traces_out.attrs[sidecar.ATTR_REQUERY_EVERY] = k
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
                        if image_size:
                            images = {c: resize_frames(v, image_size) for c, v in images.items()}
                        state = np.concatenate([demo.obs[k] for k in STATE_KEYS], axis=1).astype(
                            np.float32
                        )
                        for t in range(demo.num_samples):
                            frame = {names[cam]: images[cam][t] for cam in cameras}
                            frame.update(
                                {
                                    names["state"]: state[t],
                                    names["action"]: demo.actions[t].astype(np.float32),
                                    "task": instruction,
                                }
                            )
                            ds.add_frame(frame)
                        ds.save_episode()
                        if labels is not None and key in labels:
                            g = traces_out.create_group(_episode_group(episode))
                            for name in labels[key]:
                                g[name] = labels[key][name][()]
                            g.attrs.update(labels[key].attrs)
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


# ---------------------------------------------------------------- labels without sim states


def task_of_instruction(instruction: str, suite: str | None = None) -> tuple[str, int]:
    """(suite, task id) whose instruction is ``instruction`` (first suite in ``SUITES`` order)."""
    from tracepolicy.envs.libero.suites import SUITES, get_task, n_tasks

    wanted = _normalise_instruction(instruction)
    for name in [suite] if suite else SUITES:
        for i in range(n_tasks(name)):
            if _normalise_instruction(get_task(name, i).language) == wanted:
                return name, i
    raise ConfigError(
        f"no task of {suite or 'the LIBERO suites'} has the instruction {instruction!r}"
    )


@dataclass(frozen=True)
class SceneCamera:
    """A fixed scene camera given by its normalised projection (``scene_camera.scene_projection``)
    at a resolution: the ``CameraModel`` interface (``project``, ``height``, ``width``) that the
    labels use."""

    matrix: np.ndarray  # (3, 4): normalised upright xy ~ matrix @ [X, Y, Z, 1]
    height: int
    width: int

    def project(self, points_world: np.ndarray):
        from tracepolicy.envs.libero.camera import Projection

        pts = np.atleast_2d(np.asarray(points_world, dtype=np.float64))
        uvw = pts @ self.matrix[:, :3].T + self.matrix[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = uvw[:, :2] / uvw[:, 2:3] * np.array([self.width, self.height])
        inside = (uvw[:, 2] > 0) & (xy >= 0).all(1) & (xy < [self.width, self.height]).all(1)
        return Projection(xy, uvw[:, 2], inside)


def label_lerobot(
    root: str | os.PathLike,
    repo_id: str = "lerobot/libero",
    out: str | os.PathLike | None = None,
    suite: str | None = None,
    requery_every: int = 15,
    resolution: int = 128,
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Trace labels for a LeRobot LIBERO dataset from what it holds (no simulator states): the
    grip point from ``observation.state[:3]`` (robosuite's eef position, world frame), grasps
    from the gripper command (``action[6] > 0`` closes), projected with the agentview camera
    model of the episode's task scene (found from its instruction; with ``suite``, episodes of
    other suites are left out, as the reader leaves them out of training). Writes the sidecar the
    reader reads (``{root}/traces.hdf5`` by default), atomically; each episode group records
    ``camera_task`` and the file ``camera_models`` (JSON: ``"suite/task_id"`` -> the (3, 4)
    normalised projection matrix used, ``scene_camera.scene_projection``)."""
    import json

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    from tracepolicy.data.labels import label_gripper_path
    from tracepolicy.data.scene_camera import scene_projection

    root = Path(root)
    out = Path(out) if out else root / TRACES_FILE
    if out.exists() and not force:
        raise OutputExistsError(f"{out} exists (force=true overwrites it, or name another out=)")
    ds = LeRobotDataset(repo_id, root=root)
    meta = ds.meta
    state_key, action_key = feature_name(meta, "state"), feature_name(meta, "action")
    cols = ds.hf_dataset.select_columns(
        ["episode_index", "frame_index", "task_index", state_key, action_key]
    ).with_format("numpy")
    episode = np.asarray(cols["episode_index"], dtype=np.int64)
    frame = np.asarray(cols["frame_index"], dtype=np.int64)
    task_index = np.asarray(cols["task_index"], dtype=np.int64)
    state = np.stack(cols[state_key]).astype(np.float64)
    action = np.stack(cols[action_key]).astype(np.float64)
    task_of = {int(i): t for t, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)}
    if state.shape[1] < 3 or action.shape[1] != 7:
        raise BadFileError(
            f"{root}: '{state_key}' is {state.shape[1]}-D and '{action_key}' "
            f"{action.shape[1]}-D; expected eef position first and 7-D LIBERO actions"
        )
    attrs = {
        **sidecar.FORMAT,
        sidecar.ATTR_REQUERY_EVERY: int(requery_every),
        sidecar.ATTR_RESOLUTION: np.asarray([resolution, resolution], dtype=np.int64),
        "labeller": "gripper_path",
        sidecar.ATTR_LABELLER_VERSION: sidecar.LABELLER_VERSION,
        "source_file": str(root),
    }
    cameras, skipped = {}, 0
    with sidecar.writer(out, attrs) as f:
        for ep in tqdm(np.unique(episode), desc="label episodes", disable=not progress):
            rows = np.flatnonzero(episode == ep)
            rows = rows[np.argsort(frame[rows])]
            if not np.array_equal(frame[rows], np.arange(len(rows))):
                raise BadFileError(f"{root}: episode {ep} has frame indices other than 0..T-1")
            instruction = task_of[int(task_index[rows[0]])]
            try:
                scene = task_of_instruction(instruction, suite)
            except ConfigError:
                if suite is None:
                    raise
                skipped += 1  # the public sets mix the suites: label only the one asked for
                continue
            matrix = scene_projection(*scene, sidecar.CAMERA)
            cam = SceneCamera(matrix, resolution, resolution)
            cameras[f"{scene[0]}/{scene[1]}"] = matrix.tolist()
            labels = label_gripper_path(state[rows, :3], action[rows, 6] > 0, cam, requery_every)
            key = _episode_group(ep)
            sidecar.write_group(f, key, labels)
            f[key].attrs["camera_task"] = f"{scene[0]}/{scene[1]}"
        if not cameras:
            raise ConfigError(f"{root}: no episode has an instruction of {suite}")
        f.attrs["camera_models"] = json.dumps(cameras)
    if skipped:
        print(f"label-lerobot: {skipped} episodes of other suites than {suite} left unlabelled")
    return out


def trace_pixel_errors(
    reference: str | os.PathLike, candidate: str | os.PathLike, resolution: int = 128
) -> dict[str, dict[str, dict[str, float]]]:
    """Per suite and schedule (``trace_requery``, ``trace_once``): median and 90th percentile over
    frames of the mean distance (pixels at ``resolution``) between the 8 points of two sidecars'
    traces; the suite of an episode is the candidate's ``camera_task``."""
    errors: dict[tuple[str, str], list[np.ndarray]] = {}
    with h5py.File(reference, "r") as ref, h5py.File(candidate, "r") as cand:
        for key in sorted(k for k in cand if k.startswith("episode_")):
            if key not in ref:
                raise BadFileError(f"{reference}: no '{key}' (the candidate {candidate} has one)")
            task = cand[key].attrs.get("camera_task", "unknown/0")
            suite = (task.decode() if isinstance(task, bytes) else str(task)).split("/")[0]
            for name in (sidecar.TRACE_REQUERY, sidecar.TRACE_ONCE):
                a, b = sidecar.read(ref, key, name), sidecar.read(cand, key, name)
                if a.shape != b.shape:
                    raise BadFileError(
                        f"'{key}/{name}': {a.shape} in {reference}, {b.shape} in {candidate}"
                    )
                d = np.linalg.norm((a - b) * resolution, axis=-1).mean(axis=-1)
                errors.setdefault((suite, name), []).append(d)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for (suite, name), parts in sorted(errors.items()):
        d = np.concatenate(parts)
        out.setdefault(suite, {})[name] = {
            "median_px": float(np.median(d)),
            "p90_px": float(np.percentile(d, 90)),
            "frames": int(len(d)),
            "episodes": len(parts),
        }
    return out


def error_table(errors: dict, resolution: int = 128) -> str:
    lines = [
        f"| suite | episodes | frames | re-query median / p90 px | single query median / p90 px"
        f" (at {resolution} px) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for suite, e in errors.items():
        r, o = e[sidecar.TRACE_REQUERY], e[sidecar.TRACE_ONCE]
        lines.append(
            f"| {suite} | {r['episodes']} | {r['frames']} | {r['median_px']:.1f} / "
            f"{r['p90_px']:.1f} | {o['median_px']:.1f} / {o['p90_px']:.1f} |"
        )
    return "\n".join(lines)


@dataclass
class LabelLeRobotConfig:
    """``python -m tracepolicy.data label-lerobot root=<LeRobot dataset folder> ...``: trace labels
    from the end-effector path and gripper events (for LeRobot sets, which hold no sim states)."""

    root: str = MISSING
    repo_id: str = "lerobot/libero"
    out: str | None = None  # default: {root}/traces.hdf5, which the reader reads
    suite: str | None = None  # look instructions up in this suite only
    requery_every: int = 15
    resolution: int = 128
    force: bool = False  # overwrite an existing out
    reference: str | None = None  # another sidecar of the same episodes: print the pixel errors


def label_main(argv: list[str] | None = None) -> int:
    from tracepolicy.data.cli_args import parse_command

    cfg = parse_command("label-lerobot", LabelLeRobotConfig, argv)
    if cfg is None:
        return 0
    out = label_lerobot(
        cfg.root, cfg.repo_id, cfg.out, cfg.suite, cfg.requery_every, cfg.resolution, cfg.force
    )
    print(f"{cfg.root} -> {out}")
    if cfg.reference:
        print(error_table(trace_pixel_errors(cfg.reference, out, cfg.resolution), cfg.resolution))
    return 0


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
