"""An mp4 per recorded episode, with the trace the policy holds drawn on every frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracepolicy.io import atomic_path
from tracepolicy.traces import draw_trace

FPS = 20  # LIBERO's control rate
MIN_SIDE = 256  # small policy frames are upscaled so the trace is legible


class EpisodeVideo:
    def __init__(self, folder: Path, suite: str, task_id: int, init_state_id: int, camera: str):
        self.folder = Path(folder)
        self.name = f"{suite}_task{task_id:02d}_init{init_state_id:02d}"
        self.camera = camera
        self.frames: list[np.ndarray] = []

    def add(self, obs: dict, trace) -> None:
        img = obs.get("images", {}).get(self.camera)
        if img is None:
            return
        scale = max(1, -(-MIN_SIDE // min(img.shape[:2])))
        img = np.repeat(np.repeat(np.asarray(img), scale, axis=0), scale, axis=1)
        if trace is not None and trace.valid and self.camera == "agentview":
            img = draw_trace(img, trace.points)  # traces are normalised agentview xy
        self.frames.append(img)

    def close(self, success: bool) -> Path | None:
        """Write the mp4 atomically; returns its path (None if no frame was recorded)."""
        if not self.frames:
            return None
        import imageio.v2 as imageio

        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{self.name}_{'success' if success else 'failure'}.mp4"
        with (
            atomic_path(path, keep_suffix=True) as tmp,
            imageio.get_writer(tmp, fps=FPS, macro_block_size=1, codec="libx264", quality=7) as w,
        ):
            for f in self.frames:
                w.append_data(f)
        self.frames = []
        return path
