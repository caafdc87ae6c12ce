"""A small learned trace planner (upright image + instruction -> 8 points) that trains and runs on a CPU.

Trained on the project's own trace labels: for every demo, the frames at the re-query steps
(t = 0, K, 2K, ...) with their `trace_requery` labels, so it answers the same question the
ground-truth labeller answers at rollout time. Held-out init states measure its accuracy as RMSE /
MAE in pixels at the policy resolution (VABench-V style: per-point Euclidean errors of a trace,
RMSE = sqrt(mean d^2), MAE = mean d, averaged over traces).

    python -m tracepolicy.planners.learned train --data ~/.cache/tracepolicy/datasets/libero_goal --out CKPT
    python -m tracepolicy.planners.learned evaluate --checkpoint CKPT --data ...

Checkpoint: `model.safetensors` + `config.json` (architecture, vocabulary, image size, convention,
held-out ids and metrics); `train_state.pt` (optimizer state dict + step) lets training resume.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from tracepolicy.data import sidecar
from tracepolicy.data.hdf5 import DemoFileReader
from tracepolicy.errors import ConfigError, report_user_errors
from tracepolicy.images import resize_frames, to_upright
from tracepolicy.io import atomic_path, atomic_write
from tracepolicy.paths import trace_sidecar

from .base import N_POINTS, PlanContext, Planner, PlanRequest, Trace, check_image

CHECKPOINT_VERSION = 1


# ---------------------------------------------------------------- data


@dataclass
class TraceSamples:
    """Query frames with their labels. Images are resized to the network's input size at load time."""

    images: np.ndarray  # (N, S, S, 3) uint8 upright, network input size
    instructions: list[str]
    traces: np.ndarray  # (N, 8, 2) float32 normalised
    init_state_ids: np.ndarray  # (N,) int
    steps: np.ndarray  # (N,) int, the query step of each frame
    resolution: tuple[
        int, int
    ]  # (H, W) of the source frames: the policy resolution for pixel metrics

    def __len__(self) -> int:
        return len(self.traces)

    def subset(self, mask: np.ndarray) -> TraceSamples:
        idx = np.flatnonzero(mask)
        return TraceSamples(
            self.images[idx],
            [self.instructions[i] for i in idx],
            self.traces[idx],
            self.init_state_ids[idx],
            self.steps[idx],
            self.resolution,
        )


def demo_files(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """Demo files from files or folders (a folder: every `*_demo.hdf5` in it)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob("*_demo.hdf5"))
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f"no demo file or folder at {p}")
    if not out:
        raise FileNotFoundError(f"no *_demo.hdf5 files in {[str(p) for p in paths]}")
    return out


def file_instruction(data_attrs: dict, path: Path) -> str:
    info = data_attrs.get("problem_info")
    if isinstance(info, dict) and info.get("language_instruction"):
        return str(info["language_instruction"])
    if "tracepolicy_suite" in data_attrs and "tracepolicy_task_id" in data_attrs:
        from tracepolicy.envs.libero import get_task

        return get_task(
            str(data_attrs["tracepolicy_suite"]), int(data_attrs["tracepolicy_task_id"])
        ).language
    raise ValueError(
        f"{path}: data attrs hold no problem_info.language_instruction (nor tracepolicy_suite/task_id): "
        "the instruction is unknown"
    )


def load_samples(
    paths: Iterable[str | os.PathLike], image_size: int, camera_key: str = "agentview_rgb"
) -> TraceSamples:
    """Query frames and `trace_requery` labels of every labelled demo in the given files/folders."""
    images, instructions, traces, inits, steps = [], [], [], [], []
    resolution = None
    files = demo_files(paths)
    for path in tqdm(files, desc="loading demos", unit="file"):
        labels_path = trace_sidecar(path)
        if not labels_path.is_file():
            raise FileNotFoundError(
                f"{path}: no trace label sidecar {labels_path.name}; run `python -m tracepolicy.data label` first"
            )
        # The reader validates the layout; frames are read straight from the official layout so
        # only the query frames are decompressed.
        with (
            DemoFileReader(path) as reader,
            h5py.File(path, "r") as raw,
            sidecar.open_sidecar(labels_path) as labels,
        ):
            instruction = file_instruction(reader.data_attrs, path)
            for key in reader.demo_keys:
                if not sidecar.is_complete(labels, key):
                    continue  # unlabelled, or an interrupted labelling run
                q = sidecar.read(labels, key, sidecar.QUERY_STEP_REQUERY)
                t_query = np.flatnonzero(q == np.arange(len(q)))
                if camera_key not in raw["data"][key]["obs"]:
                    raise ValueError(f"{path}: data/{key}/obs has no {camera_key!r}")
                frames = raw["data"][key]["obs"][camera_key]
                if frames.ndim != 4 or frames.shape[-1] != 3:
                    raise ValueError(
                        f"{path}: data/{key}/obs/{camera_key} has shape {frames.shape}, expected (T, H, W, 3)"
                    )
                res = tuple(int(v) for v in frames.shape[1:3])
                if resolution is None:
                    resolution = res
                elif res != resolution:
                    raise ValueError(
                        f"{path}: {camera_key} is {res}, earlier files are {resolution}"
                    )
                # One read per frame: h5py's list indexing is many times slower on chunked data.
                frame_imgs = to_upright(
                    np.stack([frames[int(t)] for t in t_query]), reader.image_convention
                )
                tr = labels[key][sidecar.TRACE_REQUERY][t_query.tolist()]
                ok = np.all(np.isfinite(tr), axis=(1, 2))
                attrs = reader.demo_attrs(key)
                init_id = int(attrs.get("init_state_id", int(key.split("_")[1])))
                images.append(resize_frames(frame_imgs[ok], image_size))
                traces.append(tr[ok].astype(np.float32))
                instructions += [instruction] * int(ok.sum())
                inits.append(np.full(int(ok.sum()), init_id))
                steps.append(t_query[ok])
    if not traces:
        raise ValueError(
            f"no labelled demos (complete sidecar groups) in {[str(p) for p in files]}"
        )
    return TraceSamples(
        np.concatenate(images),
        instructions,
        np.concatenate(traces),
        np.concatenate(inits),
        np.concatenate(steps),
        resolution,
    )


def parse_id_list(text: str | None) -> list[int] | None:
    """'40-49' / '3,7,9' / '40-44,48' -> ids; None or 'auto' -> None."""
    if text is None or text == "auto":
        return None
    ids: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ConfigError(f"bad init-state list {text!r}: expected e.g. '40-49' or '3,7,9'")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        ids += list(range(lo, hi + 1))
    return ids


def default_holdout(init_ids: np.ndarray, fraction: float = 0.2) -> list[int]:
    """The last `fraction` of the init state ids present (at least one)."""
    uniq = np.unique(init_ids)
    n = max(1, round(len(uniq) * fraction))
    return uniq[-n:].tolist()


# ---------------------------------------------------------------- model


def tokenize(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


@dataclass
class LearnedPlannerConfig:
    image_size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 64)
    text_dim: int = 64
    hidden: int = 256
    vocabulary: list[str] = field(default_factory=list)  # index 0 is padding / unknown


class TracePredictor(nn.Module):
    """Conv encoder (GroupNorm) -> FiLM by a bag-of-words instruction embedding -> MLP -> 8 points.

    The feature map is flattened (not pooled) so where things are in the image survives.
    """

    def __init__(self, cfg: LearnedPlannerConfig):
        super().__init__()
        self.cfg = cfg
        self.word_index = {w: i + 1 for i, w in enumerate(cfg.vocabulary)}
        layers, c_in = [], 5  # RGB + two coordinate channels
        for i, c in enumerate(cfg.channels):
            stride = 2 if i < len(cfg.channels) - 1 else 1
            layers += [nn.Conv2d(c_in, c, 3, stride, 1), nn.GroupNorm(8, c), nn.SiLU()]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        side = cfg.image_size // 2 ** (len(cfg.channels) - 1)
        self.words = nn.EmbeddingBag(
            len(cfg.vocabulary) + 1, cfg.text_dim, mode="mean", padding_idx=0
        )
        self.film = nn.Linear(cfg.text_dim, 2 * c_in)
        self.head = nn.Sequential(
            nn.Linear(c_in * side * side + cfg.text_dim, cfg.hidden),
            nn.SiLU(),
            nn.Linear(cfg.hidden, N_POINTS * 2),
        )
        nn.init.zeros_(self.head[-1].weight)  # start from the image centre
        nn.init.zeros_(self.head[-1].bias)

    def encode_text(self, instructions: Sequence[str]) -> torch.Tensor:
        ids = [[self.word_index.get(w, 0) for w in tokenize(s)] or [0] for s in instructions]
        flat = torch.tensor([i for row in ids for i in row], dtype=torch.long)
        offsets = torch.tensor(np.cumsum([0] + [len(r) for r in ids[:-1]]), dtype=torch.long)
        return self.words(flat.to(self.film.weight.device), offsets.to(self.film.weight.device))

    def forward(self, images_uint8: torch.Tensor, instructions: Sequence[str]) -> torch.Tensor:
        """(B, S, S, 3) uint8 -> (B, 8, 2) normalised points."""
        x = images_uint8.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        b, _, h, w = x.shape
        ys = torch.linspace(-1, 1, h, device=x.device).view(1, 1, h, 1).expand(b, 1, h, w)
        xs = torch.linspace(-1, 1, w, device=x.device).view(1, 1, 1, w).expand(b, 1, h, w)
        feat = self.encoder(torch.cat([x, xs, ys], dim=1))
        text = self.encode_text(instructions)
        gamma, beta = self.film(text).chunk(2, dim=1)
        feat = feat * (1 + gamma[..., None, None]) + beta[..., None, None]
        out = self.head(torch.cat([feat.flatten(1), text], dim=1))
        return 0.5 + out.view(b, N_POINTS, 2)


def random_shift(images: torch.Tensor, traces: torch.Tensor, max_px: int, gen: torch.Generator):
    """Translate each image by up to `max_px` pixels (edges replicated) and its trace with it."""
    if max_px <= 0:
        return images, traces
    b, h, w, _ = images.shape
    x = F.pad(images.permute(0, 3, 1, 2).float(), (max_px,) * 4, mode="replicate")
    d = torch.randint(-max_px, max_px + 1, (b, 2), generator=gen)  # (dx, dy): content moves by +d
    out = torch.stack(
        [
            x[i, :, max_px - dy : max_px - dy + h, max_px - dx : max_px - dx + w]
            for i, (dx, dy) in enumerate(d.tolist())
        ]
    )
    shifted = traces + d.float()[:, None, :] / torch.tensor([w, h], dtype=torch.float32)
    return out.round().to(torch.uint8).permute(0, 2, 3, 1), shifted


def instruction_means(train_set: TraceSamples, instructions: Sequence[str]) -> np.ndarray:
    """The mean training trace of each query's instruction (the overall mean for unseen ones)."""
    overall = train_set.traces.mean(axis=0)
    by_text = {
        text: train_set.traces[[i for i, s in enumerate(train_set.instructions) if s == text]].mean(
            axis=0
        )
        for text in set(train_set.instructions)
    }
    return (
        np.stack([by_text.get(text, overall) for text in instructions])
        if instructions
        else overall[None, :0]
    )


def pixel_errors(
    pred: np.ndarray, target: np.ndarray, resolution: tuple[int, int]
) -> dict[str, float]:
    """VABench-V style errors in pixels of an (H, W) frame: mean over traces of per-trace RMSE and MAE."""
    h, w = resolution
    d = np.linalg.norm((pred - target) * np.array([w, h], np.float64), axis=-1)  # (N, 8)
    return {
        "rmse_px": float(np.sqrt((d**2).mean(axis=1)).mean()),
        "mae_px": float(d.mean()),
        "endpoint_px": float(d[:, -1].mean()),
        "num_traces": int(len(d)),
    }


# ---------------------------------------------------------------- checkpoint


def save_checkpoint(out: Path, model: TracePredictor, info: dict[str, Any]) -> None:
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    with atomic_path(out / "model.safetensors") as tmp:
        save_file(state, tmp)
    config = {
        "version": CHECKPOINT_VERSION,
        "planner": "learned",
        "model": asdict(model.cfg),
        "image_convention": "upright",
        "coords": "normalized_xy",
        **info,
    }
    atomic_write(out / "config.json", json.dumps(config, indent=2))


def load_model(checkpoint: str | os.PathLike, device: str = "cpu") -> tuple[TracePredictor, dict]:
    ckpt = Path(checkpoint)
    cfg_path, weights = ckpt / "config.json", ckpt / "model.safetensors"
    for p in (cfg_path, weights):
        if not p.is_file():
            raise FileNotFoundError(f"learned planner checkpoint {ckpt} has no {p.name}")
    config = json.loads(cfg_path.read_text())
    if config.get("version") != CHECKPOINT_VERSION or config.get("planner") != "learned":
        raise ValueError(
            f"{cfg_path}: not a learned-planner checkpoint of version {CHECKPOINT_VERSION} "
            f"(planner={config.get('planner')!r}, version={config.get('version')!r})"
        )
    m = dict(config["model"])
    m["channels"] = tuple(m["channels"])
    model = TracePredictor(LearnedPlannerConfig(**m))
    model.load_state_dict(load_file(str(weights)))
    return model.to(device).eval(), config


# ---------------------------------------------------------------- training


@torch.no_grad()
def predict(
    model: TracePredictor, images: np.ndarray, instructions: Sequence[str], batch: int = 256
) -> np.ndarray:
    model.eval()
    device = model.film.weight.device
    out = [
        model(torch.from_numpy(images[i : i + batch]).to(device), instructions[i : i + batch])
        .cpu()
        .numpy()
        for i in range(0, len(images), batch)
    ]
    return np.concatenate(out) if out else np.zeros((0, N_POINTS, 2), np.float32)


def train(
    data: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    steps: int = 2000,
    batch_size: int = 64,
    lr: float = 1e-3,
    image_size: int = 64,
    val_init_states: list[int] | None = None,
    seed: int = 0,
    eval_every: int = 500,
    shift_px: int = 2,
    resume: bool = True,
    samples: TraceSamples | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train, evaluate on held-out init states, save the checkpoint; returns its config (with metrics)."""
    out = Path(out)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    samples = samples if samples is not None else load_samples(data, image_size)
    holdout = (
        val_init_states if val_init_states is not None else default_holdout(samples.init_state_ids)
    )
    is_val = np.isin(samples.init_state_ids, holdout)
    train_set, val_set = samples.subset(~is_val), samples.subset(is_val)
    if len(train_set) == 0:
        raise ValueError(f"holding out init states {holdout} leaves no training frames")
    vocab = sorted({w for s in train_set.instructions for w in tokenize(s)})
    model = TracePredictor(LearnedPlannerConfig(image_size=image_size, vocabulary=vocab))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1), eta_min=lr * 0.05)
    start = 0
    state_path = out / "train_state.pt"
    if resume and state_path.is_file() and (out / "model.safetensors").is_file():
        loaded, cfg = load_model(out)
        if cfg["model"]["vocabulary"] == vocab and cfg["model"]["image_size"] == image_size:
            model.load_state_dict(loaded.state_dict())
            st = torch.load(state_path, weights_only=True)
            opt.load_state_dict(st["optimizer"])
            sched.load_state_dict(st["scheduler"])
            start = int(st["step"])
            rng = np.random.default_rng(seed + start)
            gen = torch.Generator().manual_seed(seed + start)

    def info(step: int, metrics: dict) -> dict[str, Any]:
        return {
            "step": step,
            "resolution": list(samples.resolution),
            "val_init_states": [int(i) for i in holdout],
            "num_train_frames": len(train_set),
            "num_val_frames": len(val_set),
            "train_settings": {
                "steps": steps,
                "batch_size": batch_size,
                "lr": lr,
                "shift_px": shift_px,
                "seed": seed,
            },
            "instructions": sorted(set(samples.instructions)),
            "metrics": metrics,
        }

    def evaluate_now() -> dict[str, Any]:
        metrics: dict[str, Any] = {}
        mean_trace = train_set.traces.mean(axis=0, keepdims=True)
        for name, part in (("train", train_set), ("val", val_set)):
            if len(part):
                metrics[name] = pixel_errors(
                    predict(model, part.images, part.instructions), part.traces, samples.resolution
                )
                # Baselines that ignore the image: one mean trace, and the mean trace per instruction.
                metrics[f"{name}_mean_trace_baseline"] = pixel_errors(
                    np.broadcast_to(mean_trace, part.traces.shape), part.traces, samples.resolution
                )
                metrics[f"{name}_instruction_mean_baseline"] = pixel_errors(
                    instruction_means(train_set, part.instructions), part.traces, samples.resolution
                )
        return metrics

    def save(step: int, metrics: dict) -> None:
        save_checkpoint(out, model, info(step, metrics))
        payload = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "step": step}
        with atomic_path(state_path) as tmp:
            torch.save(payload, tmp)

    metrics: dict[str, Any] = {}
    bar = tqdm(
        range(start, steps),
        desc="train learned planner",
        initial=start,
        total=steps,
        disable=not progress,
    )
    for step in bar:
        model.train()
        idx = rng.integers(0, len(train_set), size=min(batch_size, len(train_set)))
        images, targets = random_shift(
            torch.from_numpy(train_set.images[idx]),
            torch.from_numpy(train_set.traces[idx]),
            shift_px,
            gen,
        )
        pred = model(images, [train_set.instructions[k] for k in idx])
        loss = F.mse_loss(pred, targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        bar.set_postfix(loss=f"{loss.item():.5f}")
        if eval_every and (step + 1) % eval_every == 0 and step + 1 < steps:
            metrics = evaluate_now()
            save(step + 1, metrics)
    metrics = evaluate_now()
    metrics["latency"] = measure_latency(model, samples)
    save(steps, metrics)
    return info(steps, metrics)


def measure_latency(model: TracePredictor, samples: TraceSamples, n: int = 50) -> dict[str, float]:
    """Seconds per single-image query at the source resolution (resize included), on this CPU."""
    planner = LearnedPlanner.from_model(model, samples.resolution)
    rng = np.random.default_rng(0)
    h, w = samples.resolution
    frame = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    instr = samples.instructions[0]
    for _ in range(3):
        planner.plan(frame, instr)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        planner.plan(frame, instr)
        times.append(time.perf_counter() - t0)
    return {
        "median_s": float(np.median(times)),
        "p90_s": float(np.percentile(times, 90)),
        "torch_threads": torch.get_num_threads(),
    }


# ---------------------------------------------------------------- planner


class LearnedPlanner(Planner):
    name = "learned"
    max_concurrency = 1  # batched forward instead of threads

    def __init__(self, checkpoint: str | os.PathLike, device: str = "cpu"):
        self.checkpoint = str(checkpoint)
        self.model, self.config = load_model(checkpoint, device)
        digest = hashlib.sha256((Path(checkpoint) / "model.safetensors").read_bytes()).hexdigest()
        self._settings = {"checkpoint": self.checkpoint, "weights_sha256": digest[:16]}

    @classmethod
    def from_model(
        cls, model: TracePredictor, resolution: tuple[int, int] | None = None
    ) -> LearnedPlanner:
        self = cls.__new__(cls)
        self.checkpoint, self.model = "<in memory>", model.eval()
        self.config = {"resolution": list(resolution) if resolution else None}
        self._settings = {"checkpoint": self.checkpoint}
        return self

    def settings(self) -> dict[str, Any]:
        return dict(self._settings)

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        return self.plan_batch([PlanRequest(image, instruction, context)])[0]

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        if not requests:
            return []
        t0 = time.perf_counter()
        size = self.model.cfg.image_size
        imgs = np.stack([resize_frames(check_image(r.image)[None], size)[0] for r in requests])
        with torch.inference_mode():
            pts = self.model(
                torch.from_numpy(imgs).to(self.model.film.weight.device),
                [r.instruction for r in requests],
            )
        pts = pts.cpu().numpy()
        latency = (time.perf_counter() - t0) / len(requests)
        return [Trace(p, latency_s=latency, meta={"batch_size": len(requests)}) for p in pts]


# ---------------------------------------------------------------- command line


def evaluate(
    checkpoint: str | os.PathLike, data: Sequence[str], val_init_states: list[int] | None = None
) -> dict:
    model, config = load_model(checkpoint)
    samples = load_samples(data, model.cfg.image_size)
    holdout = val_init_states if val_init_states is not None else config["val_init_states"]
    part = samples.subset(np.isin(samples.init_state_ids, holdout))
    if not len(part):
        raise ConfigError(
            f"--val-init-states: no frames from init states {holdout} in {list(data)} "
            f"(found {sorted(set(samples.init_state_ids.tolist()))}); name the init states of the data"
        )
    result = pixel_errors(
        predict(model, part.images, part.instructions), part.traces, samples.resolution
    )
    result["latency"] = measure_latency(model, samples)
    result["val_init_states"] = holdout
    result["resolution"] = list(samples.resolution)
    return result


@report_user_errors  # a bad value or file: one line and exit status 2
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m tracepolicy.planners.learned", description=__doc__.split("\n")[0]
    )
    sub = ap.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train on HDF5 demos + trace label sidecars")
    t.add_argument("--data", nargs="+", required=True, help="demo files or folders of *_demo.hdf5")
    t.add_argument("--out", required=True, help="checkpoint folder")
    t.add_argument("--steps", type=int, default=2000)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--image-size", type=int, default=64)
    t.add_argument(
        "--val-init-states",
        default="auto",
        help="held-out init state ids, e.g. 40-49 (auto: last 20%%)",
    )
    t.add_argument("--eval-every", type=int, default=500)
    t.add_argument(
        "--shift-px", type=int, default=2, help="random translation augmentation (input pixels)"
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--no-resume", action="store_true", help="start over even if OUT holds a training state"
    )
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    e = sub.add_parser(
        "evaluate", help="RMSE/MAE (pixels) on held-out init states and latency per query"
    )
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--data", nargs="+", required=True)
    e.add_argument("--val-init-states", default=None, help="default: the ids held out in training")
    e.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.command == "train":
        result = train(
            args.data,
            args.out,
            steps=args.steps,
            batch_size=args.batch_size,
            lr=args.lr,
            image_size=args.image_size,
            val_init_states=parse_id_list(args.val_init_states),
            seed=args.seed,
            eval_every=args.eval_every,
            shift_px=args.shift_px,
            resume=not args.no_resume,
        )
        print(json.dumps(result["metrics"], indent=2))
    else:
        print(
            json.dumps(
                evaluate(args.checkpoint, args.data, parse_id_list(args.val_init_states)), indent=2
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
