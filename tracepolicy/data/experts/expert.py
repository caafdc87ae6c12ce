"""The scripted expert: a task's BDDL goal planned into stages, each run with closed-loop skills.

`ScriptedExpert(robosuite_env, rng).actions()` yields one action per control step; after every step it
re-reads the simulator. `current_stage` tells which stage produced the last action (the stage boundaries
that the trace labels use).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from . import skills
from .affordances import Grasp, handle_grasp, is_rim_object, object_grasp
from .plan import Stage, _articulated_object, articulation_is, plan_task
from .scene import Scene
from .skills import CLOSE, FINGERTIP_BELOW_GRIP, OPEN, SkillContext


class ScriptedExpert:
    def __init__(
        self,
        robosuite_env,
        rng: np.random.Generator | int | None = None,
        task_name: str = "",
        language: str | None = None,
    ):
        self.env = robosuite_env
        self.rng = np.random.default_rng(rng)
        self.scene = Scene(robosuite_env)
        self.stages: list[Stage] = plan_task(robosuite_env, task_name, language)
        self.ctx = SkillContext(self.scene, self.rng, speed=float(self.rng.uniform(0.7, 1.0)))
        self.current_stage = 0
        self.failed_stage: int | None = None

    # -- the action stream -----------------------------------------------------------------------
    def actions(self) -> Iterator[np.ndarray]:
        for i, stage in enumerate(self.stages):
            self.current_stage = i
            run = {
                "pick_place": self._pick_place,
                "push": self._push,
                "open": self._open_close,
                "close": self._open_close,
                "turn_on": self._turn,
                "turn_off": self._turn,
            }[stage.kind]
            ok = yield from run(stage)
            if not ok:
                self.failed_stage = i
                self.ctx.log.append(f"stage {i} ({stage.kind} {stage.object}) failed")
        # Nothing left to do: hold still with the gripper open until the episode ends.
        self.ctx.gripper = OPEN
        while True:
            yield self.ctx.action(self.scene.eef_pos)

    # -- pick and place --------------------------------------------------------------------------
    def _category(self, bddl_name: str) -> str:
        obj = self.env.objects_dict.get(bddl_name) or self.env.fixtures_dict.get(bddl_name)
        return f"{type(obj).__name__} {bddl_name}"

    def _pick(self, stage: Stage):
        scene, ctx = self.scene, self.ctx
        category = self._category(stage.bddl_object)
        for _attempt in range(3):
            g = object_grasp(scene, stage.object, category, self.rng)
            ok = yield from skills.grasp(ctx, g, stage.object)
            if ok:
                z_obj, z_eef = scene.body_pos(stage.object)[2], scene.eef_pos[2]
                yield from skills.move_to(
                    ctx, [*scene.eef_pos[:2], z_eef + self.rng.uniform(0.08, 0.11)], tol=0.015
                )
                rose = scene.body_pos(stage.object)[2] - z_obj
                if rose > 0.6 * (scene.eef_pos[2] - z_eef) and scene.gripper_touches(stage.object):
                    return True
            ctx.log.append(f"grasp of {stage.object} failed, retrying")
            yield from skills.release(ctx, retreat=0.06)
        return False

    def _placement(self, stage: Stage) -> tuple[np.ndarray, float, float]:
        """(object xy target, lowest bottom z, top of the obstacle to clear) for a placement."""
        scene, target = self.scene, stage.target
        if target in self.env.object_sites_dict and scene.has_site(target):
            pos = scene.site_pos(target)
            half = np.abs(scene.site_mat(target) @ scene.site_size(target))
            xy = pos[:2] + self.rng.uniform(-0.3, 0.3, size=2) * np.minimum(half[:2], 0.02)
            if stage.predicate and stage.predicate[0] == "in":
                return xy, pos[2] - half[2], pos[2] + half[2]
            return xy, pos[2], pos[2] + half[2]
        body = scene.object_body(target)
        box = scene.world_box(body)
        return box.center[:2] + self.rng.uniform(-0.004, 0.004, size=2), box.lo[2], box.hi[2]

    def _pick_place(self, stage: Stage):
        scene, ctx = self.scene, self.ctx
        ok = yield from self._pick(stage)
        if not ok:
            return False
        xy, floor, top = self._placement(stage)
        below = scene.eef_pos[2] - scene.world_box(stage.object).lo[2]
        height = max(top + below + self.rng.uniform(0.04, 0.07), scene.eef_pos[2])
        yield from skills.move_to(ctx, [*scene.eef_pos[:2], height], tol=0.02, max_steps=40)
        yield from skills.carry(ctx, stage.object, xy, height)
        yield from skills.lower_until_contact(ctx, stage.object, floor)
        yield from skills.release(ctx)
        return self._predicate_holds(stage)

    def _predicate_holds(self, stage: Stage) -> bool:
        return bool(self.env._eval_predicate(stage.predicate))

    # -- push an object across the table ---------------------------------------------------------
    def _push(self, stage: Stage):
        """Push an object across the table to a region. Dishes are pushed from inside, by the wall
        they move towards (no room is needed behind them); other things from behind."""
        scene, ctx = self.scene, self.ctx
        if scene.has_site(stage.target):
            goal = scene.site_pos(stage.target)[:2]
        else:
            goal = scene.world_box(scene.object_body(stage.target)).center[:2]
        goal = goal + self.rng.uniform(-0.01, 0.01, size=2)
        box = scene.world_box(stage.object)
        radius = min(box.half[0], box.half[1])
        offset = -(radius + 0.012)  # behind the object
        # Dishes flare outwards: push their rim's top edge, lower the finger wedges under it.
        lift = (
            2 * box.half[2] - 0.005 if is_rim_object(self._category(stage.bddl_object)) else 0.012
        )
        z = box.lo[2] + FINGERTIP_BELOW_GRIP + min(lift, 2 * box.half[2] - 0.004)
        ctx.gripper = CLOSE
        ctx.orientation = None
        for _ in range(2):
            centre = scene.world_box(stage.object).center[:2]
            err = goal - centre
            if np.linalg.norm(err) < 0.015:
                break
            d = err / np.linalg.norm(err)
            ctx.yaw = skills.yaw_for_fingers(np.array([-d[1], d[0]]))  # fingers across the push
            start = centre + d * offset
            yield from skills.move_to(
                ctx, [*scene.eef_pos[:2], max(scene.eef_pos[2], z + 0.1)], tol=0.02
            )
            yield from skills.move_to(ctx, [*start, z + 0.1], tol=0.015)
            yield from skills.move_to(ctx, [*start, z], tol=0.008, speed=0.6)
            speed = min(ctx.speed, self.rng.uniform(0.4, 0.6))
            for _ in range(150):  # push, steering the contact point behind the object each step
                centre = scene.world_box(stage.object).center[:2]
                err = goal - centre
                if np.linalg.norm(err) < 0.012:
                    break
                d = err / np.linalg.norm(err)
                carrot = centre + d * (offset + min(0.04, np.linalg.norm(err) + 0.01))
                yield ctx.action([*carrot, z], speed=speed)
        yield from skills.move_to(ctx, scene.eef_pos + np.array([0, 0, 0.08]), tol=0.02)
        return self._predicate_holds(stage)

    # -- drawers and doors -----------------------------------------------------------------------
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
        """Drawers: take the handle from the front with a sideways gripper and pull; push to close."""
        scene, ctx = self.scene, self.ctx
        if self.env.sim.model.jnt_type[self.env.sim.model.joint_name2id(stage.joint)] != 2:
            ctx.log.append(f"{stage.joint} is not a slide joint: only drawers are supported")
            return False
        pull, goal_q = self._open_direction(stage)
        state = "open" if stage.kind == "open" else "close"
        for _attempt in range(2):
            travel = abs(goal_q - scene.joint_qpos(stage.joint)) + 0.02
            handle = handle_grasp(scene, stage.object, pull).pos
            handle = handle + self.rng.uniform(-0.004, 0.004, size=3) * [1, 0, 1]
            if stage.kind == "open":
                ctx.gripper = OPEN
                ctx.orientation = skills.side_orientation(scene, -pull)
                front = handle + pull * self.rng.uniform(0.10, 0.14)
                yield from skills.move_to(ctx, front + [0, 0, 0.03], tol=0.02, max_steps=60)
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
                ctx.gripper = CLOSE
                ctx.orientation = None
                ctx.yaw = skills.yaw_for_fingers(np.array([-pull[1], pull[0]]))
                front = handle + pull * 0.04
                yield from skills.move_to(ctx, front + np.array([0, 0, 0.08]), tol=0.015)
                yield from skills.move_to(ctx, front, tol=0.01, speed=0.6)
                end = front - pull * (travel + 0.04)
                yield from skills.slide(ctx, list(np.linspace(front, end, 4)[1:]), speed=0.6)
                yield from skills.move_to(ctx, scene.eef_pos + pull * 0.05 + [0, 0, 0.06], tol=0.02)
            ctx.orientation = None
            if articulation_is(self.env, scene, stage.target, state):
                return True
            ctx.log.append(f"{stage.kind} {stage.joint}: q={scene.joint_qpos(stage.joint):.3f}")
        return False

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
