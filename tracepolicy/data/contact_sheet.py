"""A PNG grid of first frames with their ground-truth traces drawn, for a person to look at.

``python -m tracepolicy.data contact-sheet path=<demo file> [out=sheet.png] [max_demos=16]``
``python -m tracepolicy.data contact-sheet suite=libero_goal`` (first demos of every task file)

Frames are re-rendered from each demo's ``states`` at the label resolution (upright, agentview),
so the sheet shows exactly the frame the labels were projected into. Missing labels are made first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from PIL import Image, ImageDraw

from tracepolicy.io import atomic_path
from tracepolicy.traces import draw_trace


@dataclass
class ContactSheetConfig:
    path: str | None = None  # a demo file, or a folder of *_demo.hdf5 files
    suite: str | None = None  # every demo file of this suite in the cache
    out: str | None = None  # PNG path; default beside the (first) demo file
    max_demos: int = 16  # per demo file
    schedule: str = "once"  # which label to draw at step 0: "once" or "requery" (same at t = 0)
    columns: int = 4
    scale: int = 2  # upscale frames so thin lines stay visible
    requery_every: int = 15


def _first_frames(demo_path: Path, keys: list[str], resolution, env=None) -> list[np.ndarray]:
    from tracepolicy.data.hdf5 import DemoFileReader
    from tracepolicy.data.labels import CAMERA, reset_to_demo, task_of_file
    from tracepolicy.envs.libero import LiberoEnv

    with DemoFileReader(demo_path, validate=False) as reader:
        suite, task_id = task_of_file(reader.data_attrs, demo_path)
        profile = str(reader.data_attrs.get("tracepolicy_render_profile", "libero"))
        own_env = env is None
        if own_env:
            env = LiberoEnv(
                suite, task_id, cameras=(CAMERA,), resolution=resolution, render_profile=profile
            )
        try:
            frames = []
            for key in keys:
                reset_to_demo(env, reader.demo_attrs(key))
                env.set_sim_state(reader._group(key)["states"][0])
                frames.append(env.render_images()[CAMERA])
        finally:
            if own_env:
                env.close()
    return frames


def _tile(frame: np.ndarray, trace: np.ndarray, caption: str, scale: int) -> np.ndarray:
    img = Image.fromarray(frame).resize(
        (frame.shape[1] * scale, frame.shape[0] * scale), Image.Resampling.NEAREST
    )
    out = draw_trace(np.asarray(img), trace)
    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    draw.rectangle([0, 0, pil.width, 11], fill=(0, 0, 0))
    draw.text((2, 0), caption, fill=(255, 255, 255))
    return np.asarray(pil)


def contact_sheet(demo_paths, out, cfg: ContactSheetConfig | None = None, env=None) -> Path:
    """Write the sheet of ``demo_paths`` (labelling any that lack an up-to-date sidecar) to ``out``.
    ``env``: a ``LiberoEnv`` of the files' task at the label resolution to reuse (one file only)."""
    import imageio.v3 as iio

    from tracepolicy.data.labels import label_file
    from tracepolicy.paths import trace_sidecar

    cfg = cfg or ContactSheetConfig()
    if cfg.schedule not in ("once", "requery"):
        raise ValueError(f"schedule must be 'once' or 'requery', got {cfg.schedule!r}")
    tiles = []
    for demo_path in map(Path, demo_paths):
        label_file(demo_path, requery_every=cfg.requery_every, progress=False, env=env)
        with h5py.File(trace_sidecar(demo_path), "r") as f:
            resolution = tuple(int(v) for v in f.attrs["resolution"])
            keys = sorted(
                (k for k in f if k.startswith("demo_")), key=lambda k: int(k.split("_")[1])
            )[: cfg.max_demos]
            labels = [
                (f[k][f"trace_{cfg.schedule}"][0], bool(f[k]["fallback"][0]), f[k].attrs["stages"])
                for k in keys
            ]
        frames = _first_frames(demo_path, keys, resolution, env)
        task = demo_path.name.removesuffix("_demo.hdf5")
        for key, frame, (trace, fallback, _stages) in zip(keys, frames, labels, strict=True):
            caption = f"{task[:26]}  {key}" + (" [gripper]" if fallback else "")
            tiles.append(_tile(frame, trace, caption, cfg.scale))
    if not tiles:
        raise ValueError("no demos to draw")
    h, w = tiles[0].shape[:2]
    cols = max(1, min(cfg.columns, len(tiles)))
    rows = -(-len(tiles) // cols)
    sheet = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        th, tw = tile.shape[:2]
        sheet[r * h : r * h + th, c * w : c * w + tw] = tile
    out = Path(out)
    with atomic_path(out) as tmp:
        iio.imwrite(tmp, sheet, extension=".png")
    return out


def main(argv: list[str] | None = None) -> int:
    from tracepolicy.data.cli_args import parse_command
    from tracepolicy.data.labels import LabelConfig, demo_files

    cfg = parse_command("contact-sheet", ContactSheetConfig, argv)
    if cfg is None:
        return 0
    files = demo_files(LabelConfig(path=cfg.path, suite=cfg.suite))
    if cfg.suite and cfg.path is None and cfg.max_demos == ContactSheetConfig.max_demos:
        cfg.max_demos = 1  # a suite sheet: the first demo of every task
    out = cfg.out or (
        files[0].with_name(files[0].name.removesuffix(".hdf5") + ".contact.png")
        if len(files) == 1
        else files[0].parent / "contact_sheet.png"
    )
    print(contact_sheet(files, out, cfg))
    return 0
