"""Regions inside an enclosure with one open side (a microwave's heating region).

Set down from above, a thing meant for such a region lands on the roof. It has to go in level through
the open side. The hand may not follow it past the opening, because the roof is lower than the hand
holding the thing. This module finds the open side and the opening from the enclosure's own collision
geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Box, Scene

_SIDES = (np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, -1.0]))


@dataclass(frozen=True)
class Cavity:
    out: np.ndarray  # (2,) unit, axis-aligned: from the inside out through the open side
    opening: float  # the opening plane: a world coordinate on the axis of `out`
    floor: float  # top of the enclosure's floor
    ceiling: float  # underside of its roof
    lateral: tuple[float, float]  # the side walls' inner faces: world coordinates across `out`

    @property
    def axis(self) -> int:
        return int(np.flatnonzero(self.out)[0])

    def depth(self, p) -> float:
        """How far the point `p` lies inside the opening plane (negative: in front of it)."""
        return float((self.opening - p[self.axis]) * self.out[self.axis])


def _spans(box: Box, p: np.ndarray) -> bool:
    return bool(np.all(box.lo[:2] <= p[:2]) and np.all(p[:2] <= box.hi[:2]))


def find_cavity(scene: Scene, region_centre: np.ndarray, holder: str) -> Cavity | None:
    """The enclosure round `region_centre` formed by the geoms of the body `holder` (its own only:
    a door is a body of its own), or None when nothing of it roofs the region's centre or when no
    side, or more than one, is open. Boxes are world-aligned, so an enclosure turned on the table
    by other than a quarter turn is seen as somewhat smaller than it is."""
    boxes = [
        Box(c.min(0), c.max(0))
        for c in (scene.geom_corners([g]) for g in scene.collision_geoms(holder, subtree=False))
    ]
    c = np.asarray(region_centre, dtype=float)
    above = [b for b in boxes if b.lo[2] > c[2] and _spans(b, c)]
    below = [b for b in boxes if b.hi[2] <= c[2] and _spans(b, c)]
    if not above or not below:
        return None
    ceiling = min(b.lo[2] for b in above)
    floor = max(b.hi[2] for b in below)
    mid = (floor + ceiling) / 2
    walls = [b for b in boxes if b.lo[2] < mid < b.hi[2]]
    faces = []  # per side: the world coordinate of the nearest wall face, or None
    for d in _SIDES:
        axis = int(np.flatnonzero(d)[0])
        other = 1 - axis
        across = [b for b in walls if b.lo[other] <= c[other] <= b.hi[other]]
        if d[axis] > 0:
            near = [b.lo[axis] for b in across if b.lo[axis] > c[axis]]
            faces.append(min(near) if near else None)
        else:
            near = [b.hi[axis] for b in across if b.hi[axis] < c[axis]]
            faces.append(max(near) if near else None)
    open_sides = [k for k, f in enumerate(faces) if f is None]
    if len(open_sides) != 1:
        return None
    k = open_sides[0]
    out = _SIDES[k]
    axis = int(np.flatnonzero(out)[0])
    # The opening: where the roof ends on the open side.
    roof = [b for b in above if b.lo[2] <= ceiling + 1e-6]
    opening = max(b.hi[axis] for b in roof) if out[axis] > 0 else min(b.lo[axis] for b in roof)
    sides_across = [j for j, d in enumerate(_SIDES) if d[axis] == 0]  # the two across `out`
    lo, hi = sorted(faces[j] for j in sides_across)
    return Cavity(out.copy(), float(opening), float(floor), float(ceiling), (float(lo), float(hi)))
