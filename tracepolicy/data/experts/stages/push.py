"""Pushes across the table along a route round the other things (`..push` plans it): dishes towed
by the rim, other things pushed from behind."""

from __future__ import annotations

import numpy as np

from .. import push, skills
from ..affordances import (
    _unit,
    is_rim_object,
    object_grasp,
)
from ..plan import Stage
from ..skills import CLOSE, FINGERTIP_BELOW_GRIP, OPEN
from .base import PUSHER_HALF_WIDTH, StageBase

HOVER = 0.003  # a towed dish's held side is raised this much: less drag on the table
TOW_LOOKAHEAD = 0.05  # the rim side held faces the route this far ahead
# How far from the robot's base a towed dish's centre may go. Past ~0.77 m (the hand leading on
# the rim, at table height) the elbow reaches its joint limit and the tow crawls (libero_goal
# task 5: routes round the cream cheese at x = 0.09-0.11 timed out, those at 0.05 took 197 steps).
TOW_REACH = 0.76


class PushStages(StageBase):
    def _push_goal(self, stage: Stage) -> tuple[np.ndarray, np.ndarray]:
        """The xy box the object's origin must end in, kept 1 cm inside the goal region."""
        scene = self.scene
        if scene.has_site(stage.target):
            pos = scene.site_pos(stage.target)[:2]
            half = np.abs(scene.site_mat(stage.target) @ scene.site_size(stage.target))[:2]
        else:
            pos = scene.world_box(scene.object_body(stage.target)).center[:2]
            half = np.full(2, 0.02)
        half = np.maximum(half - 0.01, 0.004)
        return pos - half, pos + half

    def _obstacles(self, stage: Stage, box) -> list:
        """Footprints of everything the pushed object must go round (not flat things under it)."""
        scene, out = self.scene, []
        for name in [*self.env.objects_dict, *self.env.fixtures_dict]:
            if name in (stage.bddl_object, stage.target):
                continue
            other = scene.world_box(scene.object_body(name))
            if other.hi[2] < box.lo[2] + 0.005:
                continue
            out.append((other.lo[:2], other.hi[:2]))
        return out

    def _push(self, stage: Stage):
        """Push an object into a region along a route round the other things. Dishes are taken by
        the rim on the side they move towards and slid along the table: their flared rim slopes
        too gently to push (a finger rides up it and tips the dish); other things from behind."""
        scene, ctx = self.scene, self.ctx
        box = scene.world_box(stage.object)
        radius = min(box.half[0], box.half[1])
        goal_lo, goal_hi = self._push_goal(stage)
        route = push.plan_route(
            scene.body_pos(stage.object)[:2],
            goal_lo,
            goal_hi,
            self._obstacles(stage, box),
            radius,
            reach=(scene.robot_base_pos[:2], TOW_REACH),
        )
        ctx.log.append(f"push route {np.round(route, 3).tolist()}")
        if is_rim_object(self._category(stage.bddl_object)):
            ok = yield from self._slide_dish(stage, route)
        else:
            ok = yield from self._push_from_behind(stage, route, box, radius)
        yield from skills.move_to(ctx, scene.eef_pos + np.array([0, 0, 0.08]), tol=0.02)
        return ok and self._predicate_holds(stage)

    def _follow(self, stage: Stage, route, reach: float | None, z: float, lead: float = 0.02):
        """Steer the object's centre along `route` (pure pursuit). A pusher (`reach` set) goes
        `reach` ahead of the centre along the pursuit direction; a hand holding the object
        (`reach` None) translates with it, keeping the grasp. Returns "arrived", "timeout" or,
        when holding, "lost" (the object no longer follows) or "turn" (the route turned away
        from the side it is held by: a sideways tow twists it out of the fingers)."""
        scene, ctx = self.scene, self.ctx
        speed = min(ctx.speed, self.rng.uniform(0.3, 0.45))
        offset = scene.eef_pos[:2] - scene.body_pos(stage.object)[:2]
        for _ in range(250):
            centre = scene.body_pos(stage.object)[:2]
            left = np.linalg.norm(route[-1] - centre)
            if left < 0.008:
                return "arrived"
            d = _unit(push.lookahead(route, centre, 0.04) - centre)
            if reach is None:
                held = scene.eef_pos[:2] - centre
                if np.linalg.norm(held - offset) > 0.015:
                    return "lost"
                if left > 0.03 and d @ _unit(held) < 0.5:
                    return "turn"
            base = scene.eef_pos[:2] if reach is None else centre + d * reach
            yield ctx.action([*(base + d * min(lead, left)), z], speed=speed)
        return "timeout"

    def _tow_side(self, stage: Stage, route) -> np.ndarray:
        """The rim side to hold: the one facing the route a little ahead (the dish trails)."""
        centre = self.scene.body_pos(stage.object)[:2]
        return _unit(push.lookahead(route, centre, TOW_LOOKAHEAD) - centre)

    def _slide_dish(self, stage: Stage, route):
        """Take the rim on the side the route leads to and tow the dish; take it again where the
        route turns or the dish slips."""
        scene, ctx = self.scene, self.ctx
        category = self._category(stage.bddl_object)
        for _attempt in range(5):
            g = object_grasp(
                scene, stage.object, category, self.rng, toward=self._tow_side(stage, route)
            )
            # A low approach: the dish is flat and the episode is short.
            if (yield from skills.grasp(ctx, g, stage.object, approach=0.04, settle=6)):
                status = yield from self._follow(stage, route, None, scene.eef_pos[2] + HOVER)
                ctx.log.append(f"slide: {status}")
                if status == "arrived":
                    yield from skills.hold(ctx, 8, OPEN)
                    return True
            else:
                ctx.log.append(f"rim grasp of {stage.object} failed, retrying")
            yield from skills.release(ctx, retreat=0.03)
        return False

    def _push_from_behind(self, stage: Stage, route, box, radius: float):
        """Solid things: closed fingers low behind them (not exercised by libero_goal)."""
        scene, ctx = self.scene, self.ctx
        reach = -(radius + PUSHER_HALF_WIDTH)
        z = box.lo[2] + FINGERTIP_BELOW_GRIP + min(0.012, 2 * box.half[2] - 0.004)
        centre = scene.body_pos(stage.object)[:2]
        d = _unit(push.lookahead(route, centre, 0.05) - centre)
        ctx.gripper = CLOSE
        ctx.orientation = None
        ctx.yaw = skills.yaw_for_fingers(np.array([-d[1], d[0]]))  # fingers across the push
        start = centre + d * (reach - 0.01)
        yield from skills.move_to(
            ctx, [*scene.eef_pos[:2], max(scene.eef_pos[2], z + 0.1)], tol=0.02
        )
        yield from skills.move_to(ctx, [*start, z + 0.1], tol=0.015)
        yield from skills.move_to(ctx, [*start, z], tol=0.008, speed=0.6)
        return (yield from self._follow(stage, route, reach, z)) == "arrived"
