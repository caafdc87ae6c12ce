"""Articulated fixtures: drawers pulled open by the handle and pushed shut, hinged doors swung
shut, knobs turned."""

from __future__ import annotations

import mujoco
import numpy as np

from .. import skills
from ..affordances import (
    Grasp,
    door_push,
    handle_grasp,
)
from ..plan import Stage, _articulated_object, articulation_is
from ..skills import CLOSE, FINGERTIP_BELOW_GRIP, OPEN
from .base import PUSHER_HALF_WIDTH, StageBase

SHUT_MARGIN = 0.01  # the hand pushing a drawer shut keeps this far from the cabinet, as checked (m)
CLOSE_PITCH = np.radians(35)  # a drawer is pushed shut with the fingers leaning this far forward
# A hinged door is pushed with the closed fingertips this far below its top, so that only the
# fingers touch it and the palm passes over it.
DOOR_PUSH_DEPTH = 0.035
DOOR_PUSH_RADII = (0.62, 0.75)  # the push point, as a fraction of the door's width from the hinge


class ArticulationStages(StageBase):
    def _open_direction(self, stage: Stage) -> tuple[np.ndarray, float]:
        """World direction that opens the articulation and the joint value to aim for."""
        props = _articulated_object(self.env, stage.target).object_properties["articulation"]
        open_q = float(np.mean(props["default_open_ranges"]))
        close_q = float(np.mean(props["default_close_ranges"]))
        sign = np.sign(open_q - close_q)
        d = sign * self.scene.joint_axis_world(stage.joint)
        goal = open_q if stage.kind == "open" else close_q
        return d, goal

    def _open_close(self, stage: Stage):
        """Drawers: take the handle from the front with a sideways gripper and pull; push to close.
        Hinged doors: push shut (`_swing_shut`)."""
        scene, ctx = self.scene, self.ctx
        joint_type = self.env.sim.model.jnt_type[self.env.sim.model.joint_name2id(stage.joint)]
        if joint_type == mujoco.mjtJoint.mjJNT_HINGE and stage.kind == "close":
            return (yield from self._swing_shut(stage))
        if joint_type != mujoco.mjtJoint.mjJNT_SLIDE:
            ctx.log.append(
                f"{stage.joint}: only drawers (slide joints) open; hinged doors only close"
            )
            return False
        pull, goal_q = self._open_direction(stage)
        state = "open" if stage.kind == "open" else "close"
        for _attempt in range(2):
            travel = abs(goal_q - scene.joint_qpos(stage.joint)) + 0.02
            handle = handle_grasp(scene, stage.object, pull).pos
            handle = handle + self.rng.uniform(-0.004, 0.004, size=3) * [1, 0, 1]
            if stage.kind == "open":
                ctx.gripper = OPEN
                side = skills.side_orientation(scene, -pull)
                front = handle + pull * self.rng.uniform(0.10, 0.14)
                # The sideways hand reaches ~10 cm below the grip: cross over the things in
                # front of the cabinet high enough not to sweep them along, then come down.
                obstacles = scene.obstacle_boxes(self._scene_bodies(), exclude=[stage.object])
                z = self._transit_height(front, side, obstacles)
                ctx.log.append(f"transit at z={z:.3f}")
                if scene.eef_pos[2] < z - 0.02:
                    yield from skills.move_to(ctx, [*scene.eef_pos[:2], z], tol=0.02, max_steps=40)
                ctx.orientation = side
                yield from skills.move_to(ctx, [*front[:2], z], tol=0.02, max_steps=60)
                yield from skills.move_to(ctx, front, tol=0.01, max_steps=40)
                yield from skills.move_to(
                    ctx, handle - pull * 0.01, tol=0.012, max_steps=30, speed=0.6
                )
                ctx.log.append(f"handle offset {np.round(scene.eef_pos - handle, 3)}")
                yield from skills.hold(ctx, 14, CLOSE)
                # Pull with a carrot ahead of the hand (steady force) until the joint is open;
                # slowly, since a fast pull slips off the handle.
                speed = self.rng.uniform(0.35, 0.5)
                start_q = scene.joint_qpos(stage.joint)
                height = scene.eef_pos[2]
                for _ in range(int(travel / 0.002)):
                    if articulation_is(self.env, scene, stage.target, state) and abs(
                        scene.joint_qpos(stage.joint) - start_q
                    ) >= abs(goal_q - start_q):
                        break
                    carrot = scene.eef_pos + pull * 0.04
                    carrot[2] = height
                    yield ctx.action(carrot, speed=speed)
                yield from skills.hold(ctx, 6, OPEN)
                yield from skills.move_to(ctx, scene.eef_pos + pull * 0.08, tol=0.02, max_steps=30)
            else:
                # Push with the closed fingers, the hand pitched so they lead: pushed straight
                # down-pointing, a low drawer's last centimetres bring the forearm onto the
                # cabinet's front (libero_10 task 3 stopped 6 cm short).
                ctx.gripper = CLOSE
                ctx.yaw = skills.yaw_for_fingers(np.array([-pull[1], pull[0]]))
                ctx.orientation = skills.pitched_orientation(-pull, CLOSE_PITCH, ctx.yaw)
                front = self._push_spot(stage, handle, pull, ctx.orientation) + pull * 0.04
                yield from skills.move_to(ctx, front + np.array([0, 0, 0.08]), tol=0.015)
                yield from skills.move_to(ctx, front, tol=0.01, speed=0.6)
                # Push with a carrot ahead of the fingers until the drawer is shut: a fixed end
                # point reached "within 1 cm" left the drawer 1-6 mm open at full stretch.
                line = front.copy()
                for _ in range(max(60, int((travel + 0.04) / 0.002))):
                    if articulation_is(self.env, scene, stage.target, state):
                        break
                    along = (scene.eef_pos - line) @ -pull
                    yield ctx.action(line - pull * (along + 0.04), speed=0.6)
                yield from skills.move_to(ctx, scene.eef_pos + pull * 0.05 + [0, 0, 0.06], tol=0.02)
            ctx.orientation = None
            if articulation_is(self.env, scene, stage.target, state):
                return True
            ctx.log.append(f"{stage.kind} {stage.joint}: q={scene.joint_qpos(stage.joint):.3f}")
        return False

    def _swing_shut(self, stage: Stage):
        """A door on a vertical hinge (the microwave's): the closed fingers, pointing down, stand
        in front of its face part-way out from the hinge and push it round until it is shut,
        following the face as it turns."""
        scene, ctx = self.scene, self.ctx
        axis = scene.joint_axis_world(stage.joint)
        if abs(axis[2]) < 0.9:
            ctx.log.append(f"{stage.joint}: only doors hinged about a vertical axis are supported")
            return False
        _, goal_q = self._open_direction(stage)
        hinge = scene.joint_anchor_world(stage.joint)
        for _attempt in range(2):
            sense = float(np.sign(goal_q - scene.joint_qpos(stage.joint)) * np.sign(axis[2]))
            width = door_push(scene, stage.object, hinge, sense, 0.0).free_radius
            radius = width * self.rng.uniform(*DOOR_PUSH_RADII)
            p = door_push(scene, stage.object, hinge, sense, radius)
            z = p.top - DOOR_PUSH_DEPTH + FINGERTIP_BELOW_GRIP
            ctx.gripper = CLOSE
            ctx.orientation = None
            # The fingers close along the face, so it meets their side.
            ctx.yaw = skills.yaw_for_fingers(p.radial)
            stand = np.array([*(p.point[:2] - p.along * (PUSHER_HALF_WIDTH + 0.05)), z])
            mat = skills.top_down_orientation(p.radial)
            # The door itself is an obstacle on the way: the hand must come down in front of it.
            obstacles = scene.obstacle_boxes(self._scene_bodies())
            # Cross above the door's top: turned off the world axes, the door's world-aligned box
            # is far larger than the door (8.8 cm deep at 76 degrees open), so the check cannot
            # tell crossing it from standing in front of it. Crossing at the checked height, the
            # fingertips caught its top edge and swung it wide open (libero_10 task 9, init 11).
            transit = max(
                self._transit_height(stand, mat, obstacles), p.top + FINGERTIP_BELOW_GRIP + 0.02
            )
            ctx.log.append(f"door push at radius {radius:.3f}, transit at z={transit:.3f}")
            if scene.eef_pos[2] < transit - 0.02:
                yield from skills.move_to(
                    ctx, [*scene.eef_pos[:2], transit], tol=0.02, max_steps=40
                )
            yield from skills.move_to(ctx, [*stand[:2], transit], tol=0.02, max_steps=60)
            yield from skills.move_to(ctx, stand, tol=0.01, max_steps=40)
            speed = self.rng.uniform(0.4, 0.6)
            for _ in range(160):
                if articulation_is(self.env, scene, stage.target, "close"):
                    break
                p = door_push(scene, stage.object, hinge, sense, radius)
                # Keep the yaw continuous: the fingers' axis is the same turned by half a turn.
                yaw = skills.yaw_for_fingers(p.radial)
                ctx.yaw = yaw + np.pi * np.round((ctx.yaw - yaw) / np.pi)
                # A carrot 5 cm into the door along its way round: a steady push on the face.
                carrot = np.array([*(p.point[:2] + p.along * (0.05 - PUSHER_HALF_WIDTH)), z])
                yield ctx.action(carrot, speed=speed)
            yield from skills.move_to(
                ctx, scene.eef_pos + [*(-p.along * 0.06), 0.05], tol=0.02, max_steps=30
            )
            if articulation_is(self.env, scene, stage.target, "close"):
                return True
            ctx.log.append(f"close {stage.joint}: q={scene.joint_qpos(stage.joint):.3f}")
        return False

    def _push_spot(self, stage: Stage, handle: np.ndarray, pull: np.ndarray, mat) -> np.ndarray:
        """Where along a drawer's front the fingers push it shut: the handle, or when the hand
        there would meet something standing in the drawer (it rides along) or the cabinet once
        shut, the nearest clear point of the front, nearest the robot first. At the handle the
        20 cm hand came down onto the bowl just put into libero_10 task 3's bottom drawer and
        pushed from beside it, at full stretch, 6 mm short of shut."""
        scene = self.scene
        side = np.array([-pull[1], pull[0], 0.0])
        box = scene.world_box(stage.object, subtree=False)
        lo, hi = sorted([box.lo @ side, box.hi @ side])
        at = handle @ side
        riders = scene.obstacle_boxes(
            [scene.object_body(n) for n in self.env.objects_dict], exclude=[stage.object]
        )
        fixtures = scene.obstacle_boxes(
            [scene.object_body(n) for n in self.env.fixtures_dict], exclude=[stage.object]
        )
        _, goal_q = self._open_direction(stage)
        shut = abs(goal_q - scene.joint_qpos(stage.joint))
        base = scene.robot_base_pos

        def trouble(p) -> float:  # how deep the hand goes into things, pushing from `p`
            start = p + pull * 0.01
            return max(
                scene.hand_penetration(start, mat, riders, 0.003),
                scene.hand_penetration(start - pull * shut, mat, fixtures, SHUT_MARGIN),
                0.0,
            )

        if trouble(handle) == 0.0:
            return handle
        offsets = np.arange(lo + 0.03 - at, hi - 0.03 - at + 1e-9, 0.01)
        spots = sorted(
            (handle + side * o for o in offsets), key=lambda p: np.linalg.norm(p[:2] - base[:2])
        )
        scored = [(trouble(p), i, p) for i, p in enumerate(spots)]
        clear = [p for t, _, p in scored if t == 0.0]
        best = clear[0] if clear else min(scored, key=lambda x: (x[0], x[1]))[2]
        self.ctx.log.append(f"drawer pushed {float((best - handle) @ side):+.3f} m off its handle")
        return best

    # -- knobs -----------------------------------------------------------------------------------
    def _turn(self, stage: Stage):
        """Knobs on a vertical axis: grasp the knob's raised handle top-down and twist the wrist."""
        scene, ctx = self.scene, self.ctx
        props = _articulated_object(self.env, stage.target).object_properties["articulation"]
        want = "turnon" if stage.kind == "turn_on" else "turnoff"
        if want == "turnon":
            goal_q = min(props["default_turnon_ranges"]) + self.rng.uniform(0.25, 0.4)
        else:
            goal_q = float(np.mean(props["default_turnoff_ranges"]))
        axis = scene.joint_axis_world(stage.joint)
        if abs(axis[2]) < 0.9:
            ctx.log.append(f"{stage.joint}: only knobs turning about a vertical axis are supported")
            return False
        geoms = scene.collision_geoms(stage.object, subtree=False)
        tops = np.array([scene.geom_corners([g])[:, 2].max() for g in geoms])
        lever = [g for g, t in zip(geoms, tops, strict=True) if t >= tops.max() - 0.02]
        base_top = max([t for t in tops if t < tops.max() - 0.02], default=tops.min())
        pts = scene.geom_corners(lever)
        centre = (pts.min(0) + pts.max(0)) / 2
        # The handle's long axis: the direction of the corner farthest from its centre.
        far = pts[np.argmax(np.linalg.norm(pts[:, :2] - centre[:2], axis=1))][:2] - centre[:2]
        finger = np.array([-far[1], far[0]])  # close across the handle
        z = min(base_top + 0.02, tops.max() - 0.006)
        for _attempt in range(2):
            q = scene.joint_qpos(stage.joint)
            sign = np.sign(goal_q - q) * np.sign(axis[2])
            g = Grasp(np.array([*centre[:2], z]), finger / np.linalg.norm(finger), "handle")
            yield from skills.grasp(ctx, g, stage.object, approach=0.06)
            yaw0, q_start = ctx.yaw, scene.joint_qpos(stage.joint)
            for _ in range(60):
                q = scene.joint_qpos(stage.joint)
                done = articulation_is(self.env, scene, stage.target, want)
                if done and abs(q - q_start) >= abs(goal_q - q_start):
                    break
                if abs(ctx.yaw - yaw0) > 1.6:
                    break
                ctx.yaw += sign * 0.06
                yield ctx.action(g.pos)
            yield from skills.hold(ctx, 6, OPEN)
            yield from skills.move_to(ctx, scene.eef_pos + np.array([0, 0, 0.08]), tol=0.02)
            ctx.yaw = 0.0
            if articulation_is(self.env, scene, stage.target, want):
                return True
            ctx.log.append(f"{stage.kind} {stage.joint}: q={scene.joint_qpos(stage.joint):.3f}")
        return False
