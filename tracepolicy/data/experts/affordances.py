"""Where and how to grasp things: per-category grasp affordances computed from collision geometry.

Hollow things (bowls, plates, ramekins, pans, mugs) are taken by the rim with the fingers straddling the
wall: a top-down grasp at their centre closes on nothing, and a mug (~9.5 cm) is wider than the open hand.
Solid things (bottles, boxes, cans) are taken by the body across their narrower side, no deeper below their
top than the fingers reach. Drawers are taken by the handle (see `handle_grasp`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

RIM_KEYWORDS = ("bowl", "plate", "ramekin", "pan", "basket", "mug")
PALM_CLEARANCE = 0.012  # a body grasp keeps the palm this far above the object's top


@dataclass(frozen=True)
class Grasp:
    pos: np.ndarray  # (3,) where the grip site closes
    finger_dir: np.ndarray  # (2,) horizontal unit vector the fingers close along
    kind: str  # "rim", "body" or "handle"
    tilt: float = 0.0  # radians the hand leans about the finger axis from pointing straight down
    centre: np.ndarray | None = None  # (2,) a rim grasp's dish centre: where the rim goes round


def is_rim_object(category: str) -> bool:
    return any(k in category.lower() for k in RIM_KEYWORDS)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)[:2]
    return v / (np.linalg.norm(v) + 1e-9)


def object_grasp(
    scene: Scene, body: str, category: str, rng: np.random.Generator, toward=None
) -> Grasp:
    """A randomised grasp for a movable object, from its collision geometry in its own frame.
    `toward` (a horizontal direction) picks the side of the rim a dish is taken by."""
    box = scene.body_frame_box(body)
    pos, mat = scene.body_pos(body), scene.body_mat(body)
    centre = pos + mat @ box.center
    world = scene.world_box(body)
    top, bottom = world.hi[2], world.lo[2]
    if is_rim_object(category):
        # The rim nearest +y world proved reachable and keeps the bowl level when set down.
        base = np.pi / 2 if toward is None else float(np.arctan2(toward[1], toward[0]))
        angle = base + rng.uniform(-0.35, 0.35)
        radial = np.array([np.cos(angle), np.sin(angle)])
        radius = min(box.half[0], box.half[1])
        xy = centre[:2] + radial * (radius - rng.uniform(0.004, 0.008))
        z = max(top - rng.uniform(0.018, 0.026), bottom + 0.01)
        return Grasp(np.array([xy[0], xy[1], z]), radial, "rim", centre=centre[:2].copy())
    # Close across the narrower of the body's own x and y sides. libero_object's bottles stand on
    # their own y axis, so this is the wider of their two horizontal sides (5.3-5.6 cm for the tall
    # ones); it fits the open hand.
    narrow_axis = 0 if box.half[0] <= box.half[1] else 1
    finger = _unit(mat[:, narrow_axis])
    height = top - bottom
    z = bottom + min(0.06, 0.55 * height) + rng.uniform(-0.008, 0.008)
    # The fingers are only so long: closing deeper below the top than the palm allows brings the
    # palm down on the object. Tall bottles (13-15 cm) taken 6 cm up were tipped over that way,
    # or held only where the palm happened to stop them.
    z = max(z, top - scene.palm_depth() - PALM_CLEARANCE)
    z = float(np.clip(z, bottom + 0.012, top - 0.012))
    xy = centre[:2] + rng.uniform(-0.004, 0.004, size=2)
    return Grasp(np.array([xy[0], xy[1], z]), finger, "body")


def handle_grasp(scene: Scene, drawer_body: str, pull_dir: np.ndarray) -> Grasp:
    """The drawer handle: the collision geometry that sticks out furthest along the pull direction."""
    geoms = scene.collision_geoms(drawer_body, subtree=False)
    reach = []
    for g in geoms:
        corners = scene.geom_corners([g])
        reach.append((corners @ pull_dir).max())
    reach = np.asarray(reach)
    front = [g for g, r in zip(geoms, reach, strict=True) if r >= reach.max() - 0.012]
    pts = scene.geom_corners(front)
    centre = (pts.min(0) + pts.max(0)) / 2
    return Grasp(centre, _unit(pull_dir), "handle")
