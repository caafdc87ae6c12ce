"""Trace geometry: spline smoothing, equal arc-length resampling, pixel <-> normalised, drawing.

A trace is an ordered ``(n, 2)`` array of ``(x, y)`` points (x = column, y = row) sampled at equal
arc length along a cubic-spline smoothing of a path (the Embodied-R1 recipe, n = 8). Everything here
is pure numpy/scipy/PIL so planners, labels and the policy can share it without the simulator.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw
from scipy.interpolate import splev, splprep

N_POINTS = 8
# Points closer than this fraction of the path's bounding-box size count as the same point.
_DUPLICATE_FRACTION = 1e-6
# Dense samples of the smoothed curve used to measure arc length.
_DENSE_SAMPLES = 1024
# Endpoint weight in the smoothing fit: the trace must start where the object is and end where it
# ends up (the label checks test exactly that), while interior noise is smoothed away.
_ENDPOINT_WEIGHT = 100.0


def _as_path(points, name: str = "path") -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ValueError(f"{name} must have shape (N, 2) with N >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _check_n_points(n_points: int) -> None:
    if int(n_points) != n_points or n_points < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {n_points!r}")


def _dedupe(path: np.ndarray) -> np.ndarray:
    """Drop consecutive points that do not move (a held object repeats its position for many steps)."""
    scale = max(float(np.ptp(path, axis=0).max()), 1e-12)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate([[True], step > _DUPLICATE_FRACTION * scale])
    return path[keep]


def cumulative_arc_length(points) -> np.ndarray:
    """Arc length from the first point to each point of a polyline, shape (N,)."""
    pts = _as_path(points)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_arc_length(points, n_points: int = N_POINTS) -> np.ndarray:
    """n points equidistant in arc length along the polyline through ``points`` (ends included).

    A polyline of zero length gives n copies of its point.
    """
    _check_n_points(n_points)
    pts = _as_path(points)
    s = cumulative_arc_length(pts)
    total = s[-1]
    if total <= 0.0:
        return np.repeat(pts[:1], n_points, axis=0).astype(np.float32)
    targets = np.linspace(0.0, total, n_points)
    # np.interp needs strictly increasing xp: zero-length segments would repeat s values.
    keep = np.concatenate([[True], np.diff(s) > 0])
    s, pts = s[keep], pts[keep]
    out = np.stack([np.interp(targets, s, pts[:, 0]), np.interp(targets, s, pts[:, 1])], axis=1)
    return out.astype(np.float32)


def smooth_path(path_xy, smoothing: float = 0.005, n_dense: int = _DENSE_SAMPLES) -> np.ndarray:
    """Dense samples of a cubic smoothing spline through a (noisy, possibly repeated) path.

    ``smoothing`` is the allowed RMS deviation of the spline from the path, as a fraction of the
    path's arc length, so the result does not depend on the units (pixels or normalised). The
    spline is parameterised by chord length and pinned at both ends. A path that does not move
    returns its point; fewer than four distinct points are kept as a polyline.
    """
    path = _as_path(path_xy, "path_xy")
    if smoothing < 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing}")
    pts = _dedupe(path)
    if len(pts) < 4:
        # Too few points for a cubic: a low-degree spline would overshoot corners; keep the polyline.
        return pts.copy()
    chord = cumulative_arc_length(pts)
    u = chord / chord[-1]
    weights = np.ones(len(pts))
    weights[[0, -1]] = _ENDPOINT_WEIGHT
    s = len(pts) * (smoothing * chord[-1]) ** 2
    tck, _ = splprep([pts[:, 0], pts[:, 1]], u=u, w=weights, k=3, s=s)
    dense = np.stack(splev(np.linspace(0.0, 1.0, n_dense), tck), axis=1)
    # Pinning is by weight, not exact: put the ends exactly where the path starts and stops.
    dense[0], dense[-1] = pts[0], pts[-1]
    return dense


def make_trace(path_xy, n_points: int = N_POINTS, smoothing: float = 0.005) -> np.ndarray:
    """The trace of a path: cubic-spline smoothing, then ``n_points`` equidistant in arc length.

    Returns float32 ``(n_points, 2)`` in the units of ``path_xy``; a path that does not move
    returns ``n_points`` copies of its point.
    """
    _check_n_points(n_points)
    return resample_arc_length(smooth_path(path_xy, smoothing), n_points)


# ---------------------------------------------------------------- checks on traces


def arc_length_spacing(trace) -> np.ndarray:
    """Distances between consecutive trace points, shape (n - 1,)."""
    pts = _as_path(trace, "trace")
    return np.linalg.norm(np.diff(pts, axis=0), axis=1)


def spacing_uniformity(trace) -> float:
    """Largest relative deviation of a trace's point spacing from the mean spacing (0 = equal).

    Chords shorten around sharp bends, so a smooth trace scores near 0 and a badly sampled one
    (points bunched at one end) scores near or above 1. A trace that does not move scores 0.
    """
    gaps = arc_length_spacing(trace)
    mean = gaps.mean()
    if mean <= 0.0:
        return 0.0
    return float(np.abs(gaps - mean).max() / mean)


def arc_length_positions(points, curve) -> np.ndarray:
    """Arc-length position along ``curve`` (a dense polyline) of the closest curve point to each point."""
    pts = _as_path(points, "points")
    cur = _as_path(curve, "curve")
    s = cumulative_arc_length(cur)
    if len(cur) == 1:
        return np.zeros(len(pts))
    a, b = cur[:-1], cur[1:]
    ab = b - a
    len2 = np.maximum((ab**2).sum(axis=1), 1e-24)
    # (P, S) projections of every point on every segment.
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(axis=2) / len2[None], 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(proj - pts[:, None, :], axis=2)
    seg = dist.argmin(axis=1)
    seg_len = np.sqrt(len2[seg])
    return s[seg] + t[np.arange(len(pts)), seg] * seg_len


def is_arc_length_ordered(trace, curve, tol: float = 1e-6) -> bool:
    """True when the trace points advance (never go back) along ``curve``."""
    pos = arc_length_positions(trace, curve)
    total = cumulative_arc_length(curve)[-1]
    return bool(np.all(np.diff(pos) >= -tol * max(total, 1e-12)))


def arc_length_gaps_along(trace, curve) -> np.ndarray:
    """Arc-length gaps between consecutive trace points measured along ``curve`` (not chords)."""
    return np.diff(arc_length_positions(trace, curve))


# ---------------------------------------------------------------- coordinates


def _size_hw(size) -> tuple[int, int]:
    if np.isscalar(size):
        h = w = size
    else:
        if len(size) != 2:
            raise ValueError(f"size must be an int or (height, width), got {size!r}")
        h, w = size
    if h <= 0 or w <= 0:
        raise ValueError(f"size must be positive, got {size!r}")
    return int(h), int(w)


def normalize(points_px, size: int | Sequence[int]) -> np.ndarray:
    """Pixel ``(x, y)`` -> normalised ``(x / W, y / H)``; ``size`` is an int or ``(H, W)``. No clipping."""
    h, w = _size_hw(size)
    pts = np.asarray(points_px, dtype=np.float64)
    return (pts / np.array([w, h], dtype=np.float64)).astype(np.float32)


def denormalize(points_norm, size: int | Sequence[int]) -> np.ndarray:
    """Normalised ``(x, y)`` -> pixel coordinates in an image of ``size`` (int or ``(H, W)``)."""
    h, w = _size_hw(size)
    pts = np.asarray(points_norm, dtype=np.float64)
    return (pts * np.array([w, h], dtype=np.float64)).astype(np.float32)


# Depth read-out window: the nearest surface within this many pixels of the point, so a point on an
# object's edge reads the object, not the table or wall behind it.
DEPTH_WINDOW_PX = 1


def depth_at_point(depth, point_norm, window: int = DEPTH_WINDOW_PX) -> float:
    """The depth (metres along the optical axis) at normalised point ``(x, y)`` of an upright
    ``(H, W)`` depth image: the smallest value in the ``(2 window + 1)`` pixel square around it (clipped
    to the image). NaN for a non-finite point."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {depth.shape}")
    x, y = (float(v) for v in np.asarray(point_norm, dtype=np.float64).reshape(2))
    if not (np.isfinite(x) and np.isfinite(y)):
        return float("nan")
    h, w = depth.shape
    col = min(max(int(np.floor(x * w)), 0), w - 1)
    row = min(max(int(np.floor(y * h)), 0), h - 1)
    patch = depth[max(row - window, 0) : row + window + 1, max(col - window, 0) : col + window + 1]
    return float(patch.min())


# ---------------------------------------------------------------- drawing

# Time code: start = blue, middle = green/yellow, end = red (a coarse turbo-like ramp).
_RAMP = np.array(
    [[48, 18, 200], [30, 150, 255], [40, 220, 120], [250, 220, 30], [240, 60, 20]], dtype=np.float64
)


def trace_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 colours running from the trace's start (blue) to its end (red)."""
    t = np.linspace(0.0, 1.0, max(n, 1))
    anchors = np.linspace(0.0, 1.0, len(_RAMP))
    cols = np.stack([np.interp(t, anchors, _RAMP[:, c]) for c in range(3)], axis=1)
    return cols.round().astype(np.uint8)


def draw_trace(
    img, trace_norm, thickness: int | None = None, radius: int | None = None, segments: int = 4
) -> np.ndarray:
    """A copy of ``img`` (H, W, 3) uint8 with the trace drawn as a time-coded polyline plus dots.

    ``trace_norm`` is normalised ``(x, y)`` in the frame of ``img``; line width and dot size scale
    with the image unless given. Non-finite traces (an invalid plan) leave the image unchanged.
    """
    arr = np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"img must be (H, W, 3) uint8, got {arr.shape} {arr.dtype}")
    pts_norm = np.asarray(trace_norm, dtype=np.float64)
    if pts_norm.ndim != 2 or pts_norm.shape[1] != 2:
        raise ValueError(f"trace_norm must have shape (N, 2), got {pts_norm.shape}")
    out = Image.fromarray(np.ascontiguousarray(arr))
    if len(pts_norm) == 0 or not np.all(np.isfinite(pts_norm)):
        return np.asarray(out).copy()
    h, w = arr.shape[:2]
    # PIL puts pixel (i, j)'s centre at integer (i, j); ours is at (i + 0.5, j + 0.5).
    pts = denormalize(pts_norm, (h, w)).astype(np.float64) - 0.5
    thickness = thickness or max(1, round(min(h, w) / 96))
    radius = radius or max(1, round(min(h, w) / 64))
    draw = ImageDraw.Draw(out)
    # Split each segment so the colour changes along it, not just at the points.
    n_seg = max(len(pts) - 1, 0)
    fine = np.concatenate(
        [
            pts[i] + (pts[i + 1] - pts[i]) * np.linspace(0, 1, segments, endpoint=False)[:, None]
            for i in range(n_seg)
        ]
        + [pts[-1:]]
    )
    cols = trace_colors(len(fine))
    for i in range(len(fine) - 1):
        draw.line(
            [tuple(fine[i]), tuple(fine[i + 1])],
            fill=tuple(int(c) for c in cols[i]),
            width=thickness,
        )
    for p, c in zip(pts, trace_colors(len(pts)), strict=True):
        box = [p[0] - radius, p[1] - radius, p[0] + radius, p[1] + radius]
        draw.ellipse(box, fill=tuple(int(v) for v in c), outline=(255, 255, 255))
    return np.asarray(out).copy()
