"""Where and how to grasp things: per-category grasp affordances computed from collision geometry.

Hollow things (bowls, plates, ramekins, pans, mugs) are taken by the rim with the fingers straddling the
wall: a top-down grasp at their centre closes on nothing, and a mug (~9.5 cm) is wider than the open hand.
Solid things (bottles, boxes, cans) are taken by the body across their narrower side, no deeper below their
top than the fingers reach. Drawers are taken by the handle (see `handle_grasp`); hinged doors are pushed
on their face (see `door_push`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

RIM_KEYWORDS = ("bowl", "plate", "ramekin", "pan", "basket", "mug")
PALM_CLEARANCE = 0.012  # a body grasp keeps the palm this far above the object's top
TILTED_DISH = np.radians(10)  # a dish leaning more than this is taken where its wall stands upright


@dataclass(frozen=True)
class RimSpot:
    """Where round a dish's rim a rim grasp is (so it can be moved round the rim, see `rim_grasp`)."""

    body: str
    angle: float  # horizontal direction from the rim's centre (radians)
    inset: float  # the grip this far inside the rim
    drop: float  # and this far below it


@dataclass(frozen=True)
class Grasp:
    pos: np.ndarray  # (3,) where the grip site closes
    finger_dir: np.ndarray  # (2,) horizontal unit vector the fingers close along
    kind: str  # "rim", "body" or "handle"
    tilt: float = 0.0  # radians the hand leans about the finger axis from pointing straight down
    centre: np.ndarray | None = None  # (2,) a rim grasp's dish centre: where the rim goes round
    rim: RimSpot | None = None  # a rim grasp's place on the rim


def is_rim_object(category: str) -> bool:
    return any(k in category.lower() for k in RIM_KEYWORDS)


def axis_tilt(mat: np.ndarray) -> float:
    """How far (radians) a body's own z axis leans from world up."""
    return float(np.arccos(np.clip(mat[2, 2], -1.0, 1.0)))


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
        spread = 0.35
        if axis_tilt(mat) > TILTED_DISH:
            # A dish on its edge: take its wall a quarter turn from where it leans, where the
            # wall stands upright for the fingers and the dish hangs level from them once lifted.
            lean = _unit(mat[:2, 2])
            quarters = [np.arctan2(s * lean[0], -s * lean[1]) for s in (1.0, -1.0)]
            base = min(quarters, key=lambda q: abs(np.angle(np.exp(1j * (q - base)))))
            spread = 0.2
        return rim_grasp(
            scene,
            body,
            base + rng.uniform(-spread, spread),
            inset=rng.uniform(0.004, 0.008),
            drop=rng.uniform(0.018, 0.026),
        )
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


def rim_grasp(scene: Scene, body: str, angle: float, inset: float, drop: float) -> Grasp:
    """The fingers straddling a dish's wall where its rim lies in the horizontal direction `angle`
    from the rim's centre: `inset` inside the rim and `drop` below it. The rim is the top circle of
    the dish's own frame, so it tilts with the dish: a bowl slid off a ramekin rests on its edge
    at ~50 degrees, and there the rim runs 8 cm lower on one side than the dish's highest point."""
    box = scene.body_frame_box(body)
    pos, mat = scene.body_pos(body), scene.body_mat(body)
    rim_centre = pos + mat @ (box.center + np.array([0.0, 0.0, box.half[2]]))
    radius = min(box.half[0], box.half[1])
    want = np.array([np.cos(angle), np.sin(angle)])
    # The rim point whose horizontal direction from the centre is `want`: solve in the dish's frame.
    local = np.linalg.solve(mat[:2, :2], want) if abs(mat[2, 2]) > 0.1 else want
    local = local / np.linalg.norm(local)
    rim = rim_centre + mat @ np.array([local[0] * radius, local[1] * radius, 0.0])
    radial = _unit(rim[:2] - rim_centre[:2])
    xy = rim[:2] - radial * inset
    z = max(rim[2] - drop, scene.world_box(body).lo[2] + 0.01)
    return Grasp(
        np.array([xy[0], xy[1], z]),
        radial,
        "rim",
        centre=rim_centre[:2].copy(),
        rim=RimSpot(body, float(np.arctan2(radial[1], radial[0])), inset, drop),
    )


def cup_handle_grasp(scene: Scene, body: str, rng: np.random.Generator) -> Grasp | None:
    """A top-down pinch of the handle standing out of a cup's side (the mug's), the fingers
    closing across it, the palm just clear of the rim; None when `body` has no such handle. Held
    so, the hand stays outside the cup's wall on the handle's side, which is what lets a mug go
    into a microwave whose roof is lower than a hand over the rim (see `cavity`). The handle is
    the geom whose centre lies furthest from the body's vertical axis, if clearly out of the ring
    of the wall's geoms."""
    origin = scene.body_pos(body)
    geoms = scene.collision_geoms(body)
    if len(geoms) < 3:
        return None
    centres = scene.data.geom_xpos[geoms]
    dist = np.linalg.norm(centres[:, :2] - origin[:2], axis=1)
    k = int(np.argmax(dist))
    if dist[k] < np.median(dist) + 0.01:
        return None
    radial = _unit(centres[k, :2] - origin[:2])
    tangent = np.array([-radial[1], radial[0]])
    top = scene.world_box(body).hi[2]
    z = top - scene.palm_depth() - PALM_CLEARANCE - rng.uniform(0.0, 0.004)
    xy = centres[k, :2] + tangent * rng.uniform(-0.002, 0.002)
    return Grasp(np.array([xy[0], xy[1], z]), tangent, "handle")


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


@dataclass(frozen=True)
class DoorPush:
    """Where a hinged door (vertical axis) is pushed to swing it: a point on the face that the
    pusher stands in front of, as the door stands now, and the horizontal directions round it."""

    point: np.ndarray  # (3,) on the face, at `radius` from the hinge line, at the door's top
    radial: np.ndarray  # (2,) unit: from the hinge towards the door's free edge
    along: np.ndarray  # (2,) unit: the way the point moves (the face looks out along -along)
    radius: float  # from the hinge line
    free_radius: float  # the door's outermost point from the hinge line
    top: float  # the door's top


def door_push(scene: Scene, door_body: str, hinge: np.ndarray, sense: float, radius: float):
    """The push point of `door_body` turning `sense` (+1: counter-clockwise seen from above) about
    the vertical line through `hinge`, at `radius` from it (a fraction of the door's width is
    typical: past it a handle may stick out). The face is that of the geoms spanning `radius`, so
    a handle elsewhere on the door does not count."""
    geoms = scene.collision_geoms(door_body, subtree=False)
    boxes = [scene.geom_corners([g]) for g in geoms]
    pts = np.concatenate(boxes)
    rel = pts[:, :2] - hinge[:2]
    free_radius = float(np.linalg.norm(rel, axis=1).max())
    # The door's direction from the hinge: the long horizontal axis of its widest geom (the
    # panel), pointing away from the hinge. The middle of all its geometry would lean towards a
    # handle that sticks out of the face (7 degrees on the microwave).
    widest, u, best = 0, np.zeros(2), -1.0
    for g in geoms:
        half = scene.model.geom_aabb[g][3:]
        mat = scene.data.geom_xmat[g].reshape(3, 3)
        for k in range(3):
            horizontal = np.linalg.norm(mat[:2, k])
            if horizontal > 0.9 and half[k] > best:
                widest, u, best = g, mat[:2, k] / horizontal, half[k]
    if (scene.data.geom_xpos[widest][:2] - hinge[:2]) @ u < 0:
        u = -u
    along = sense * np.array([-u[1], u[0]])  # z x u, turned with the sense of rotation
    out = -along
    face = -np.inf
    for corners in boxes:
        r = (corners[:, :2] - hinge[:2]) @ u
        if r.min() <= radius <= r.max():
            face = max(face, float(((corners[:, :2] - hinge[:2]) @ out).max()))
    if not np.isfinite(face):  # no geom spans the radius: the outermost face of all
        face = float((rel @ out).max())
    top = float(pts[:, 2].max())
    point = np.array([*(hinge[:2] + radius * u + face * out), top])
    return DoorPush(point, u, along, radius, free_radius, top)
