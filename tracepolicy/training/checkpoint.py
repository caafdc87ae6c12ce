"""Self-describing checkpoints: evaluate with no other file, resume training exactly.

Layout of ``{run}/checkpoints/{step:06d}/`` (``last`` is a symlink to the newest, swapped atomically):

- ``model.safetensors``: the EMA weights (the normalisation stats are buffers inside them);
- ``config.json``: ``policy`` (PolicyConfig), ``train`` (resolved training config), ``env`` (suite, tasks,
  resolution, render profile, episode limit, trace schedule), ``cameras``, ``image_convention``, ``step``;
- ``stats.json``: the dataset's normalisation statistics (min/max/mean/std of action and state);
- ``training_state/``: ``model.safetensors`` (raw weights) and ``state.pt`` (optimizer, LR scheduler, EMA,
  RNG states, step) -- plain state dicts, never pickled objects.

A step folder is written under a temporary name, fsynced (files and folder), renamed into place and
the parent folder fsynced, so a crash or a power loss leaves either the old checkpoint or the new one,
never half of one. Temporary folders of killed saves are removed by `remove_stale_temporaries`.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from tracepolicy.errors import BadFileError, MissingFileError
from tracepolicy.io import fsync_dir, read_json
from tracepolicy.policy import PolicyConfig, TracePolicy

FORMAT = "tracepolicy-checkpoint"
FORMAT_VERSION = 1
LAST = "last"
# Names save_checkpoint uses while writing: `.000084.<random>` folders, `.000084.old`, `.last.<pid>`.
_TEMPORARY = re.compile(rf"^\.(\d+\..+|{LAST}\.\d+)$")


@dataclass
class Checkpoint:
    policy: TracePolicy
    config: dict[str, Any]  # config.json
    stats: dict[str, Any]
    path: Path


def _state_dict_for_safetensors(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    # safetensors refuses shared or non-contiguous storage: store independent contiguous copies.
    return {k: v.detach().cpu().contiguous().clone() for k, v in module.state_dict().items()}


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2])},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np.random.set_state(
        ("MT19937", state["numpy"]["keys"].numpy().astype(np.uint32), state["numpy"]["pos"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    run_dir: str | os.PathLike,
    step: int,
    policy: TracePolicy,
    metadata: dict[str, Any],
    stats: dict[str, Any],
    ema=None,
    training_state: dict[str, Any] | None = None,
    keep: int = 0,
) -> Path:
    """Write ``run_dir/checkpoints/{step:06d}`` atomically and point ``last`` at it.

    ``metadata`` holds the JSON-ready ``train``/``env`` entries; ``ema`` (diffusers EMAModel) supplies the
    weights of ``model.safetensors``; ``training_state`` (optimizer, scheduler, ... state dicts) goes to
    ``training_state/state.pt``. ``keep > 0`` deletes all but the newest ``keep`` step folders.
    """
    ckpt_root = Path(run_dir) / "checkpoints"
    ckpt_root.mkdir(parents=True, exist_ok=True)
    name = f"{step:06d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=ckpt_root))
    tmp.chmod(0o755)  # mkdtemp makes it private; checkpoints are meant to be shared
    try:
        raw = _state_dict_for_safetensors(policy)
        if ema is not None:
            ema.store(policy.parameters())
            ema.copy_to(policy.parameters())
            weights = _state_dict_for_safetensors(policy)
            ema.restore(policy.parameters())
        else:
            weights = raw
        save_file(weights, str(tmp / "model.safetensors"), metadata={"format": FORMAT})
        config = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "step": int(step),
            "policy": policy.cfg.to_dict(),
            "cameras": list(policy.cfg.cameras),
            "image_convention": "upright",
            **metadata,
        }
        _write_json(tmp / "config.json", config)
        _write_json(tmp / "stats.json", stats)
        if training_state is not None:
            (tmp / "training_state").mkdir()
            save_file(raw, str(tmp / "training_state" / "model.safetensors"))
            torch.save(training_state, tmp / "training_state" / "state.pt")
        _fsync_tree(tmp)  # the data is on disk before the rename makes it visible
        final = ckpt_root / name
        if final.exists():  # re-saving a step: move the old folder aside before the swap
            old = final.with_name(f".{name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(ckpt_root)
    _point_last(ckpt_root, name)
    if keep > 0:
        steps = sorted(p for p in ckpt_root.iterdir() if p.name.isdigit() and p.is_dir())
        for p in steps[:-keep]:
            if p.name != name:
                shutil.rmtree(p, ignore_errors=True)
    return final


def _fsync_tree(folder: Path) -> None:
    """fsync every file below `folder`, then the folders themselves (deepest first)."""
    for root, _dirs, files in os.walk(folder, topdown=False):
        for f in files:
            with open(os.path.join(root, f), "rb") as fh:
                os.fsync(fh.fileno())
        fsync_dir(Path(root))


def _point_last(ckpt_root: Path, name: str) -> None:
    tmp_link = ckpt_root / f".{LAST}.{os.getpid()}"
    tmp_link.unlink(missing_ok=True)
    os.symlink(name, tmp_link)  # relative: the run folder can be moved
    os.replace(tmp_link, ckpt_root / LAST)
    fsync_dir(ckpt_root)


def remove_stale_temporaries(run_dir: str | os.PathLike) -> list[Path]:
    """Delete what killed saves left in ``run_dir/checkpoints`` (only one trainer writes a run)."""
    root = Path(run_dir) / "checkpoints"
    removed = []
    if root.is_dir():
        for p in root.iterdir():
            if _TEMPORARY.match(p.name):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
                removed.append(p)
    return removed


def _is_complete(folder: Path) -> bool:
    return (folder / "config.json").is_file() and (folder / "model.safetensors").is_file()


def step_folders(ckpt_root: str | os.PathLike) -> list[Path]:
    """The ``{step:06d}`` folders of a ``checkpoints`` folder, oldest first (complete or not)."""
    root = Path(ckpt_root)
    if not root.is_dir():
        return []
    return sorted(
        (p for p in root.iterdir() if p.name.isdigit() and p.is_dir() and not p.is_symlink()),
        key=lambda p: int(p.name),
    )


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A step folder from a step folder, a ``last`` link, a ``checkpoints`` folder or a run folder.

    For a run or ``checkpoints`` folder it is the newest complete step folder: a ``last`` link that
    is broken (or lags behind after a crash between rename and link swap) is not followed blindly.
    """
    p = Path(path)
    if _is_complete(p):
        return p.resolve()
    for root in (p, p / "checkpoints"):
        complete = [f for f in step_folders(root) if _is_complete(f)]
        link = root / LAST
        if complete:
            newest = complete[-1].resolve()
            if link.is_symlink() and (not _is_complete(link) or link.resolve() != newest):
                print(
                    f"note: {link} points to {os.readlink(link)!r}, not to the newest complete "
                    f"checkpoint; using {newest.name}",
                    file=sys.stderr,
                )
            return newest
        if _is_complete(link):
            return link.resolve()
    raise MissingFileError(
        f"no checkpoint at {p}: expected a folder with config.json and model.safetensors "
        "(a checkpoints/{step} folder, its 'last' link, or a run folder)"
    )


def read_checkpoint_config(path: str | os.PathLike) -> dict[str, Any]:
    ckpt = resolve_checkpoint(path)
    config = _read_json(ckpt / "config.json")
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        config = config if isinstance(config, dict) else {}
        raise BadFileError(
            f"{ckpt / 'config.json'}: 'format' is {config.get('format')!r}; expected {FORMAT!r}"
        )
    if config.get("format_version", 0) > FORMAT_VERSION:
        raise BadFileError(
            f"{ckpt / 'config.json'}: format_version {config['format_version']} is newer than this "
            f"library's {FORMAT_VERSION}"
        )
    return config


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> Checkpoint:
    """The EMA policy (eval mode) with its config and stats."""
    ckpt = resolve_checkpoint(path)
    config = read_checkpoint_config(ckpt)
    stats = _read_json(ckpt / "stats.json")
    # The saved weights hold the instruction vectors: no sentence encoder is needed (or contacted).
    policy = TracePolicy(PolicyConfig.from_dict(config["policy"]), stats, encode_instructions=False)
    weights = _load_weights(ckpt / "model.safetensors")
    missing, unexpected = policy.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise BadFileError(
            f"{ckpt / 'model.safetensors'} does not match its config.json policy: "
            f"missing {missing[:5]}, unexpected {unexpected[:5]}"
        )
    return Checkpoint(policy.to(device).eval(), config, stats, ckpt)


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> TracePolicy:
    """A ready policy (EMA weights, eval mode) from a checkpoint, with nothing else needed."""
    return load_checkpoint(path, device).policy


def load_training_state(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(raw weights, state dicts) saved for exact resume."""
    ckpt = resolve_checkpoint(path)
    folder = ckpt / "training_state"
    if not (folder / "state.pt").is_file():
        raise MissingFileError(
            f"{folder}: no training state (this checkpoint can evaluate, not resume)"
        )
    try:
        state = torch.load(folder / "state.pt", weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        raise BadFileError(f"{folder / 'state.pt'}: not a readable training state ({exc})") from exc
    return _load_weights(folder / "model.safetensors"), state


def _read_json(path: Path) -> Any:
    return read_json(path, " (an incomplete checkpoint)", "; the checkpoint is damaged")


def _load_weights(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except FileNotFoundError:
        raise MissingFileError(f"{path}: no such file (an incomplete checkpoint)") from None
    except Exception as exc:  # safetensors raises its own error types for truncated headers/data
        raise BadFileError(
            f"{path}: not a readable safetensors file ({type(exc).__name__}: {exc}); the checkpoint "
            "is truncated or damaged"
        ) from None
