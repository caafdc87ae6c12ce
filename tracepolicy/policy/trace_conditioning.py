"""How the 8-point trace enters the policy: as tokens, or drawn (raster channels / RGB overlay).

Drawing happens in torch, in the coordinates of the (cropped) policy image: a point with normalised
position p lands at pixel `p * image_size - crop_offset`, so the drawing moves with the crop exactly.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

# Overlay colours at the start and the end of the path (time-coded: interpolated along arc length).
OVERLAY_START_RGB = (0.0, 1.0, 0.0)
OVERLAY_END_RGB = (1.0, 0.0, 0.0)


def polyline_field(points_px: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Distance from each pixel centre to a polyline, and the arc fraction of its closest point.

    points_px (N, P, 2) continuous pixel (x, y) -> distance (N, H, W), fraction (N, H, W) in [0, 1].
    """
    dtype, device = points_px.dtype, points_px.device
    ys = torch.arange(height, device=device, dtype=dtype) + 0.5
    xs = torch.arange(width, device=device, dtype=dtype) + 0.5
    pix = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).reshape(1, 1, -1, 2)

    start, end = points_px[:, :-1], points_px[:, 1:]  # (N, P-1, 2)
    seg = end - start
    seg_len = seg.norm(dim=-1)  # (N, P-1)
    rel = pix - start[:, :, None]  # (N, P-1, HW, 2)
    u = (rel * seg[:, :, None]).sum(-1) / seg_len.square().clamp_min(1e-12)[:, :, None]
    u = u.clamp(0.0, 1.0)
    dist = (rel - u[..., None] * seg[:, :, None]).norm(dim=-1)  # (N, P-1, HW)

    nearest = dist.argmin(dim=1, keepdim=True)
    dist = dist.gather(1, nearest).squeeze(1)
    arc_start = torch.cumsum(seg_len, dim=1) - seg_len
    arc_at = arc_start[:, :, None] + u * seg_len[:, :, None]
    total = seg_len.sum(dim=1).clamp_min(1e-12)[:, None]
    fraction = arc_at.gather(1, nearest).squeeze(1) / total
    return dist.reshape(-1, height, width), fraction.reshape(-1, height, width)


def draw_trace_maps(
    points_px: Tensor, valid: Tensor, height: int, width: int, line_width: float
) -> tuple[Tensor, Tensor]:
    """Anti-aliased coverage (N, H, W) in [0, 1] and arc fraction (N, H, W); zero where not valid."""
    dist, fraction = polyline_field(points_px, height, width)
    coverage = (0.5 * line_width + 0.5 - dist).clamp(0.0, 1.0)
    coverage = coverage * valid.to(coverage.dtype)[:, None, None]
    return coverage, fraction


def draw_trace_blobs(
    points_px: Tensor, valid: Tensor, height: int, width: int, sigma: float
) -> tuple[Tensor, Tensor]:
    """A Gaussian blob (std `sigma` px) per point instead of a line: coverage (N, H, W) is the
    largest blob value at each pixel and fraction (N, H, W) the time code (k / (P - 1)) of that
    point, so the raster carries where the path goes and when, and survives downsampling."""
    dtype, device = points_px.dtype, points_px.device
    ys = torch.arange(height, device=device, dtype=dtype) + 0.5
    xs = torch.arange(width, device=device, dtype=dtype) + 0.5
    pix = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).reshape(1, 1, -1, 2)
    d2 = (pix - points_px[:, :, None]).square().sum(-1)  # (N, P, HW)
    blobs = torch.exp(-0.5 * d2 / sigma**2)
    coverage, nearest = blobs.max(dim=1)
    fraction = nearest.to(dtype) / max(points_px.shape[1] - 1, 1)
    coverage = coverage * valid.to(dtype)[:, None]
    return coverage.reshape(-1, height, width), fraction.reshape(-1, height, width)


def raster_channels(coverage: Tensor, fraction: Tensor, channels: int) -> Tensor:
    """Time-coded raster: 1 channel = coverage * (0.25 + 0.75 * fraction); 2 = [coverage, coverage * fraction]."""
    if channels == 1:
        return (coverage * (0.25 + 0.75 * fraction))[:, None]
    return torch.stack([coverage, coverage * fraction], dim=1)


def overlay_rgb(rgb: Tensor, coverage: Tensor, fraction: Tensor, alpha: float) -> Tensor:
    """Blend the time-coded polyline onto rgb (N, 3, H, W) in [0, 1]."""
    start = torch.tensor(OVERLAY_START_RGB, dtype=rgb.dtype, device=rgb.device)[None, :, None, None]
    end = torch.tensor(OVERLAY_END_RGB, dtype=rgb.dtype, device=rgb.device)[None, :, None, None]
    colour = start + fraction[:, None] * (end - start)
    a = (alpha * coverage)[:, None]
    return rgb * (1.0 - a) + colour * a


class TraceTokenEncoder(nn.Module):
    """Per-point features + index embeddings -> per-token MLP -> flattened -> (B, dim).

    The features of a point are its normalised xy mapped to [-1, 1] (`point_features`), and in the
    gripper frame also its offset from the gripper at each observation step. A missing trace
    (`valid` false) is replaced by a learned "no trace" embedding.
    """

    def __init__(self, n_points: int, dim: int, in_features: int = 2):
        super().__init__()
        self.point_proj = nn.Linear(in_features, dim)
        self.index_embedding = nn.Parameter(torch.randn(n_points, dim) * 0.02)
        self.token_mlp = nn.Sequential(nn.Mish(), nn.Linear(dim, dim), nn.Mish())
        self.pool = nn.Linear(n_points * dim, dim)
        self.no_trace = nn.Parameter(torch.zeros(dim))

    def forward(self, features: Tensor, valid: Tensor) -> Tensor:
        tokens = self.point_proj(features) + self.index_embedding
        pooled = self.pool(self.token_mlp(tokens).flatten(1))
        return torch.where(valid[:, None], pooled, self.no_trace.expand_as(pooled))


# Gripper-relative offsets are scaled so that a typical reach (~0.25 of the image) is ~1.
RELATIVE_SCALE = 4.0


def gripper_image_xy(ee_pos: Tensor, projection: Tensor) -> Tensor:
    """ee_pos (B, S, 3) world, projection (B, 3, 4) normalised -> (B, S, 2) normalised upright xy."""
    homogeneous = torch.cat([ee_pos, torch.ones_like(ee_pos[..., :1])], dim=-1)
    uvw = torch.einsum("bij,bsj->bsi", projection, homogeneous)
    return uvw[..., :2] / uvw[..., 2:3].clamp_min(1e-6)


def point_features(points: Tensor, gripper_xy: Tensor | None) -> Tensor:
    """(B, P, 2) normalised points [, (B, S, 2) gripper xy] -> (B, P, 2 [+ 2 S]) token inputs."""
    features = [points * 2.0 - 1.0]
    if gripper_xy is not None:
        offsets = (points[:, None] - gripper_xy[:, :, None]) * RELATIVE_SCALE  # (B, S, P, 2)
        features.append(offsets.permute(0, 2, 1, 3).flatten(2))
    return torch.cat(features, dim=-1)


def trace_numbers(points: Tensor, valid: Tensor, gripper_xy: Tensor | None) -> Tensor:
    """The raw trace vector of late fusion / local conditioning: (B, 2 P + 1).

    The points in [-1, 1] (image frame) or their offsets from the newest gripper position (gripper
    frame), then the validity flag; zeros for a missing trace."""
    if gripper_xy is None:
        numbers = points * 2.0 - 1.0
    else:
        numbers = (points - gripper_xy[:, -1:]) * RELATIVE_SCALE
    flag = valid.to(points.dtype)[:, None]
    return torch.cat([numbers.flatten(1) * flag, flag], dim=1)


# Metric offsets (metres, world frame) are scaled so that a typical reach (~0.2 m) is ~1.
METRIC_SCALE = 5.0


def lift_trace(points: Tensor, first_depth: Tensor, projection: Tensor) -> Tensor:
    """The trace in 3-D world coordinates, (B, P, 3): every point unprojected at the camera depth
    rendered under its first point.

    points (B, P, 2) normalised upright xy, first_depth (B,) metres, projection (B, 3, 4) the
    camera's normalised projection (its last row gives the camera depth, as
    `CameraModel.normalized_projection_matrix` does). One depth per trace is what a 2-D planner's
    output adds up to. On libero_goal's oracle labels this puts the trace's first point 1-6 cm and
    its end 2-25 cm (medians per task) from the object's true positions, the end worst where the
    path rises onto the cabinet (`python -m tracepolicy.data lift-error`); lifting onto the table
    plane through the first point instead was off by up to 59 cm on rising paths.
    """
    m, p4 = projection[..., :3], projection[..., 3]
    m_inv = torch.linalg.inv(m)
    centre = -torch.einsum("bij,bj->bi", m_inv, p4)  # M C + p4 = 0
    # X = C + d * ray is the point of camera depth d seen at (x, y): M X + p4 = d (x, y, 1)
    homogeneous = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
    rays = torch.einsum("bij,bpj->bpi", m_inv, homogeneous)
    return centre[:, None] + first_depth[:, None, None] * rays


def lifted_point_features(points: Tensor, lifted: Tensor, ee_pos: Tensor) -> Tensor:
    """(B, P, 2) normalised points, (B, P, 3) lifted points, (B, S, 3) end effector ->
    (B, P, 2 + 3 S): each point's image position and its metric offset from the gripper at every
    observation step."""
    offsets = (lifted[:, None] - ee_pos[:, :, None]) * METRIC_SCALE  # (B, S, P, 3)
    return torch.cat([points * 2.0 - 1.0, offsets.permute(0, 2, 1, 3).flatten(2)], dim=-1)


def lifted_trace_numbers(lifted: Tensor, valid: Tensor, ee_pos: Tensor) -> Tensor:
    """The raw vector of late fusion / local conditioning for a lifted trace: (B, 3 P + 1), the
    points' metric offsets from the newest end-effector position, then the validity flag."""
    numbers = (lifted - ee_pos[:, -1:]) * METRIC_SCALE
    flag = valid.to(lifted.dtype)[:, None]
    return torch.cat([numbers.flatten(1) * flag, flag], dim=1)


def normalised_to_crop_pixels(points: Tensor, image_size: int, offsets_xy: Tensor) -> Tensor:
    """points (N, P, 2) normalised -> pixels of the crop whose top-left corner is offsets_xy (N, 2)."""
    return points * image_size - offsets_xy[:, None, :].to(points.dtype)
