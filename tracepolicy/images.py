"""The library's image convention and explicit converters between conventions.

`upright` (the library's convention) is the true camera image: the vertical flip of robosuite's raw
render, onto which camera matrices project directly. `raw` is robosuite's / upstream HDF5's
upside-down render. `rot180` (LeRobot, OpenVLA, openpi data) is raw rotated by 180 degrees, which is
the upright image mirrored left-right.

Images are arrays shaped (..., H, W, C) (a single (H, W) image is accepted too); leading axes (time,
batch) are kept.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

UPRIGHT = "upright"
RAW = "raw"
ROT180 = "rot180"
CONVENTIONS = (UPRIGHT, RAW, ROT180)


def _check(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(
            f"unknown image convention {convention!r}; expected one of {', '.join(CONVENTIONS)}"
        )


def _image_axes(img: np.ndarray) -> tuple[int, int]:
    """(row axis, column axis) of an image array shaped (..., H, W, C) or (H, W)."""
    if img.ndim == 2:
        return 0, 1
    if img.ndim < 3:
        raise ValueError(
            f"expected an image shaped (..., H, W, C) or (H, W), got shape {img.shape}"
        )
    return img.ndim - 3, img.ndim - 2


def _convert(img: np.ndarray, convention: str) -> np.ndarray:
    # Each conversion is its own inverse, so to_upright and from_upright share it.
    _check(convention)
    img = np.asarray(img)
    rows, cols = _image_axes(img)
    if convention == RAW:
        img = np.flip(img, axis=rows)
    elif convention == ROT180:
        img = np.flip(img, axis=cols)
    return np.ascontiguousarray(img)


def to_upright(img: np.ndarray, convention: str) -> np.ndarray:
    """Convert an image (or stack of images) from `convention` to the library's upright convention."""
    return _convert(img, convention)


def from_upright(img: np.ndarray, convention: str) -> np.ndarray:
    """Convert an upright image (or stack) to `convention` (e.g. to write upstream-style files)."""
    return _convert(img, convention)


def points_to_upright(xy: np.ndarray, convention: str, height: int, width: int) -> np.ndarray:
    """Map continuous pixel points (x = column, y = row) drawn on a `convention` image of size
    (height, width) onto the upright image. Points outside the image are mapped, not clipped."""
    _check(convention)
    xy = np.array(xy, dtype=np.float64 if np.asarray(xy).dtype == np.float64 else np.float32)
    if xy.shape[-1] != 2:
        raise ValueError(f"expected points shaped (..., 2), got shape {xy.shape}")
    if convention == RAW:
        xy[..., 1] = height - xy[..., 1]
    elif convention == ROT180:
        xy[..., 0] = width - xy[..., 0]
    return xy


def points_from_upright(xy: np.ndarray, convention: str, height: int, width: int) -> np.ndarray:
    """Inverse of `points_to_upright` (each mapping is its own inverse)."""
    return points_to_upright(xy, convention, height, width)


def resize_images(images: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, H, W) float -> (N, C, size, size): antialiased bilinear, the library's one resampling
    (dataset frames, policy inputs)."""
    return F.interpolate(
        images, size=(size, size), mode="bilinear", antialias=True, align_corners=False
    )


def resize_frames(frames: np.ndarray, size: int, chunk: int = 512) -> np.ndarray:
    """Resize uint8 ``(T, H, W, 3)`` frames to ``(T, size, size, 3)`` with `resize_images`, rounded;
    ``chunk`` frames at a time (bounded memory for a whole demo file)."""
    if frames.shape[1] == size and frames.shape[2] == size:
        return frames
    out = np.empty((frames.shape[0], size, size, 3), dtype=np.uint8)
    for i in range(0, frames.shape[0], chunk):
        x = torch.from_numpy(np.ascontiguousarray(frames[i : i + chunk])).permute(0, 3, 1, 2)
        y = resize_images(x.float(), size)
        out[i : i + chunk] = y.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()
    return out
