"""Placements into an enclosure with one open side (a microwave): carried in level through the
opening (the geometry is `..cavity`)."""

from __future__ import annotations

import numpy as np

from .. import skills
from ..affordances import (
    Grasp,
    _unit,
    cup_handle_grasp,
)
from ..cavity import Cavity, find_cavity
from ..plan import Stage
from ..skills import OPEN
from .base import StageBase

CAVITY_GAP = 0.008  # what a thing put into a cavity, and the hand in front of it, keep clear


class CavityStages(StageBase):
    def _handle_facing(self, stage: Stage, cavity: Cavity, obstacles: list) -> Grasp | None:
        """For a thing going into `cavity`: a pinch of its handle, if it has one that faces the
        opening already (the mug of libero_10 task 9 stands so in all 50 init states; turning a
        held mug round is not done) and the hand comes down onto it clear of other things."""
        g = cup_handle_grasp(self.scene, stage.object, self.rng)
        if g is None:
            return None
        radial = _unit(g.pos[:2] - self.scene.body_pos(stage.object)[:2])
        facing = float(radial @ cavity.out)
        if facing < np.cos(np.radians(45)) or self._descent_penetration(g, obstacles) > 0.0:
            self.ctx.log.append(f"handle of {stage.object} not usable (facing {facing:.2f})")
            return None
        return g

    def _cavity(self, stage: Stage) -> Cavity | None:
        """The enclosure an `In` placement goes into through one open side, or None."""
        key = (stage.object, stage.target)
        if key not in self._cavities:
            target, found = stage.target, None
            into_site = stage.predicate[:1] == ["in"] and target in self.env.object_sites_dict
            if into_site and self.scene.has_site(target):
                holder = self.scene.site_body(target)
                found = find_cavity(self.scene, self.scene.site_pos(target), holder)
            self._cavities[key] = found
        return self._cavities[key]

    def _put_into_cavity(self, stage: Stage, cav: Cavity):
        """Carry the held thing level in front of the opening, slide it in just above the floor
        as deep as the hand can follow without passing the opening, set it down, and draw the
        hand back out the way it came (the roof is over where the hand would rise)."""
        scene, ctx = self.scene, self.ctx
        body, a = stage.object, cav.axis
        across = 1 - a
        out = np.array([*cav.out, 0.0])
        box, origin, grip = scene.world_box(body), scene.body_pos(body), scene.eef_pos
        held = grip - origin  # the grip as held, from the object's origin
        if box.hi[2] - box.lo[2] > cav.ceiling - cav.floor - 2 * CAVITY_GAP:
            ctx.log.append(f"{body} is too tall for the opening of {stage.target}")
            return False
        # Depths are measured from the opening plane inwards.
        grip_depth = -(scene.hand_reach(scene.eef_mat, -out) + CAVITY_GAP)
        origin_depth = grip_depth + held[:2] @ cav.out
        site = scene.site_pos(stage.target)
        half = np.abs(scene.site_mat(stage.target) @ scene.site_size(stage.target))
        near = min(cav.depth(site - half), cav.depth(site + half))
        far = max(cav.depth(site - half), cav.depth(site + half))
        if not near + 0.005 <= origin_depth <= far - 0.005:
            ctx.log.append(
                f"holding {body} so, the hand cannot follow it into {stage.target} "
                f"(origin {origin_depth:.3f} m in, the region is {near:.3f}-{far:.3f} m in)"
            )
            return False
        lo, hi = self._footprint(body)
        z_in = cav.floor + CAVITY_GAP + (grip[2] - box.lo[2])
        # In pieces: the open door's world-aligned box, turned 14 degrees off the axis, reaches 5
        # cm past the door where the hand goes by it (libero_10 task 9, init state 11).
        obstacles = scene.obstacle_boxes(self._scene_bodies(), exclude=[body], piece=0.03)
        mat = scene.eef_mat

        def at(depth: float, lateral: float) -> np.ndarray:  # the grip for the origin there
            p = np.zeros(3)
            p[a] = cav.opening - depth * cav.out[a]
            p[across] = lateral
            return p + held * [1, 1, 0] + [0, 0, z_in]

        run_in = max(float(np.max(np.array([lo, hi]) @ -cav.out)), 0.0) + 0.02
        centre = float(site[across])
        offsets = sorted(np.arange(-0.08, 0.08 + 1e-9, 0.005), key=abs)
        chosen = None
        for off in offsets:
            lateral = centre + off
            if lateral + lo[across] < cav.lateral[0] + CAVITY_GAP:
                continue
            if lateral + hi[across] > cav.lateral[1] - CAVITY_GAP:
                continue
            way = np.linspace(-run_in - origin_depth, 0.0, 8)  # the grip's way in, as offsets
            poses = [at(origin_depth + d, lateral) for d in way]
            if max(scene.hand_penetration(p, mat, obstacles, 0.003) for p in poses) <= 0.0:
                chosen = lateral
                break
        if chosen is None:
            ctx.log.append(f"no clear way into {stage.target} for the hand holding {body}")
            return False
        grip_in, grip_entry = at(origin_depth, chosen), at(-run_in, chosen)
        ctx.log.append(
            f"into {stage.target}: origin {origin_depth:.3f} m in, lateral {chosen - centre:+.3f}"
        )
        # Carry high enough that the hand clears things on the way (the 20 cm hand's end met the
        # edge of the half-open door: libero_10 task 9, init state 11).
        carry_z = self._transit_height(grip_entry, mat, obstacles)
        if scene.eef_pos[2] < carry_z - 0.01:
            yield from skills.move_to(ctx, [*scene.eef_pos[:2], carry_z], tol=0.015, max_steps=40)
        yield from skills.carry(
            ctx, body, grip_entry[:2] - held[:2], max(scene.eef_pos[2], carry_z)
        )
        yield from skills.move_to(ctx, [*scene.eef_pos[:2], z_in], tol=0.008, max_steps=60)
        yield from skills.move_to(ctx, grip_in, tol=0.006, max_steps=80, speed=0.5)
        yield from skills.lower_until_contact(
            ctx, body, cav.floor, object_xy=grip_in[:2] - held[:2]
        )
        yield from skills.hold(ctx, 8, OPEN)
        yield from skills.move_to(ctx, scene.eef_pos + out * 0.08, tol=0.015, max_steps=40)
        yield from skills.move_to(ctx, scene.eef_pos + [0, 0, 0.06], tol=0.02, max_steps=30)
        return True
