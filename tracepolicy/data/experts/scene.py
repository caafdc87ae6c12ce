"""Privileged read access to a LIBERO scene: end effector, bodies, sites, joints, geometry, contacts.

Wraps the raw ``mujoco`` model/data behind a robosuite LIBERO env so skills read world-frame numbers
without caring whether the env came from ``LiberoEnv`` or LIBERO's own ``OffScreenRenderEnv``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


@dataclass(frozen=True)
class Box:
    """An axis-aligned box; `lo`/`hi` are (3,) corners."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def half(self) -> np.ndarray:
        return (self.hi - self.lo) / 2


class Scene:
    """World-frame state of a robosuite LIBERO env (`env.env` of OffScreenRenderEnv)."""

    def __init__(self, robosuite_env):
        self.env = robosuite_env
        self.model: mujoco.MjModel = robosuite_env.sim.model._model
        self.data: mujoco.MjData = robosuite_env.sim.data._data
        self._geom_cache: dict = {}
        self._subtree_cache: dict = {}
        robot = robosuite_env.robots[0]
        self._eef_site = robot.eef_site_id
        self._gripper_qpos_idx = list(robot._ref_gripper_joint_pos_indexes)
        self._robot_bodies = {
            i
            for i in range(self.model.nbody)
            if (self._name(mujoco.mjtObj.mjOBJ_BODY, i) or "").startswith(
                ("robot0", "gripper0", "mount0")
            )
        }
        self._gripper_bodies = {
            i
            for i in self._robot_bodies
            if self._name(mujoco.mjtObj.mjOBJ_BODY, i).startswith("gripper0")
        }

    # -- names ---------------------------------------------------------------------------------
    def _name(self, kind, i) -> str | None:
        return mujoco.mj_id2name(self.model, kind, i)

    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"no MuJoCo body named {name!r} in this scene")
        return i

    def has_site(self, name: str) -> bool:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0

    def object_body(self, object_name: str) -> str:
        """The MuJoCo body of a BDDL object/fixture (LIBERO names it `{name}_main`)."""
        return self._name(mujoco.mjtObj.mjOBJ_BODY, self.env.obj_body_id[object_name])

    # -- robot -----------------------------------------------------------------------------------
    @property
    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._eef_site].copy()

    @property
    def eef_mat(self) -> np.ndarray:
        return self.data.site_xmat[self._eef_site].reshape(3, 3).copy()

    @property
    def robot_base_pos(self) -> np.ndarray:
        return self.body_pos("robot0_base")

    @property
    def gripper_opening(self) -> float:
        """Distance between the two finger joints' positions (0 closed, ~0.08 fully open)."""
        q = self.data.qpos[self._gripper_qpos_idx]
        return float(q[0] - q[1])

    # -- bodies, sites, joints ---------------------------------------------------------------------
    def body_pos(self, body: str) -> np.ndarray:
        return self.data.xpos[self.body_id(body)].copy()

    def body_mat(self, body: str) -> np.ndarray:
        return self.data.xmat[self.body_id(body)].reshape(3, 3).copy()

    def site_pos(self, site: str) -> np.ndarray:
        return self.data.site(site).xpos.copy()

    def site_mat(self, site: str) -> np.ndarray:
        return self.data.site(site).xmat.reshape(3, 3).copy()

    def site_body(self, site: str) -> str:
        return self._name(mujoco.mjtObj.mjOBJ_BODY, self.model.site(site).bodyid[0])

    def site_size(self, site: str) -> np.ndarray:
        return self.model.site(site).size.copy()

    def joint_qpos(self, joint: str) -> float:
        return float(self.data.qpos[self.model.joint(joint).qposadr[0]])

    def joint_axis_world(self, joint: str) -> np.ndarray:
        j = self.model.joint(joint)
        return self.data.xmat[j.bodyid[0]].reshape(3, 3) @ j.axis

    def joint_anchor_world(self, joint: str) -> np.ndarray:
        return self.data.joint(joint).xanchor.copy()

    def joint_body(self, joint: str) -> str:
        return self._name(mujoco.mjtObj.mjOBJ_BODY, self.model.joint(joint).bodyid[0])

    # -- geometry --------------------------------------------------------------------------------
    def collision_geoms(self, body: str, subtree: bool = True) -> list[int]:
        key = (body, subtree)
        if key not in self._geom_cache:  # the model never changes: compute once per body
            bodies = self._subtree(body) if subtree else {self.body_id(body)}
            self._geom_cache[key] = [
                g
                for g in range(self.model.ngeom)
                if self.model.geom_bodyid[g] in bodies
                and (self.model.geom_contype[g] or self.model.geom_conaffinity[g])
            ]
        return self._geom_cache[key]

    def _is_descendant(self, b: int, root: int) -> bool:
        while b > 0:
            if b == root:
                return True
            b = self.model.body_parentid[b]
        return root == 0

    def geom_corners(self, geoms: list[int]) -> np.ndarray:
        """(8 * len(geoms), 3) world corners of the geoms' local bounding boxes."""
        if not geoms:
            return np.zeros((0, 3))
        g = np.asarray(geoms)
        aabb = self.model.geom_aabb[g]  # (G, 6): local centre, half sizes
        local = aabb[:, None, :3] + _CORNER_SIGNS[None] * aabb[:, None, 3:]  # (G, 8, 3)
        mats = self.data.geom_xmat[g].reshape(-1, 3, 3)
        world = self.data.geom_xpos[g][:, None] + np.einsum("gij,gkj->gki", mats, local)
        return world.reshape(-1, 3)

    def world_box(self, body: str, subtree: bool = True) -> Box:
        pts = self.geom_corners(self.collision_geoms(body, subtree))
        if len(pts) == 0:
            p = self.body_pos(body)
            return Box(p.copy(), p.copy())
        return Box(pts.min(0), pts.max(0))

    def body_frame_box(self, body: str) -> Box:
        """Collision extents in the body's own frame (stable when the object is turned on the table)."""
        pts = self.geom_corners(self.collision_geoms(body))
        p, mat = self.body_pos(body), self.body_mat(body)
        local = (pts - p) @ mat
        return Box(local.min(0), local.max(0))

    def hand_boxes(self) -> list[Box]:
        """The gripper's collision geometry as boxes in the end effector's own frame (mesh
        vertices where it has them): one round the hand, one round the fingers (as they are
        now, e.g. open). What a planned pose of the hand occupies."""
        return list(self._hand_parts().values())

    def palm_depth(self) -> float:
        """How far the palm sits behind the grip site along the approach axis (the end effector's
        z): a top-down grasp cannot close further than this below an object's top."""
        return float(-self._hand_parts()["hand"].hi[2])

    def hand_reach(self, mat: np.ndarray, direction) -> float:
        """How far the hand (not the fingers) reaches from the grip site along the world
        `direction` (unit) with the end effector turned to `mat`."""
        box = self._hand_parts()["hand"]
        corners = box.center + _CORNER_SIGNS * box.half  # (8, 3) in the eef frame
        return float(np.max(corners @ mat.T @ np.asarray(direction, dtype=float)))

    def _hand_parts(self) -> dict[str, Box]:
        if "_hand_parts" not in self._geom_cache:
            parts: dict[str, list] = {"fingers": [], "hand": []}
            for g in range(self.model.ngeom):
                b = self.model.geom_bodyid[g]
                if b not in self._gripper_bodies or not (
                    self.model.geom_contype[g] or self.model.geom_conaffinity[g]
                ):
                    continue
                if self.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                    m = self.model.geom_dataid[g]
                    a, n = self.model.mesh_vertadr[m], self.model.mesh_vertnum[m]
                    mat = self.data.geom_xmat[g].reshape(3, 3)
                    pts = self.data.geom_xpos[g] + self.model.mesh_vert[a : a + n] @ mat.T
                else:
                    pts = self.geom_corners([g])
                name = self._name(mujoco.mjtObj.mjOBJ_BODY, b) or ""
                parts["fingers" if "finger" in name else "hand"].append(pts)
            boxes = {}
            for part, pts in parts.items():
                if pts:
                    local = (np.concatenate(pts) - self.eef_pos) @ self.eef_mat
                    boxes[part] = Box(local.min(0), local.max(0))
            self._geom_cache["_hand_parts"] = boxes
        return self._geom_cache["_hand_parts"]

    def obstacle_boxes(
        self,
        bodies: list[str],
        exclude: list[str] = (),
        leave_out: list[str] = (),
        piece: float | None = None,
    ) -> list[Box]:
        """World boxes of each collision geom of `bodies` (subtrees), leaving out the subtrees
        of `exclude` (the thing being manipulated) and the geoms of the bodies `leave_out`
        (without their subtrees). With `piece`, a geom turned off the world axes is cut into
        pieces about that long first: the world box round a long thin thing at a slant (a door
        standing half open) is far larger than the thing."""
        skip = set().union(*[self._subtree(b) for b in exclude]) if exclude else set()
        skip |= {self.body_id(b) for b in leave_out}
        out = []
        for body in bodies:
            for g in self.collision_geoms(body):
                if self.model.geom_bodyid[g] in skip:
                    continue
                pts = self.geom_corners([g])
                box = Box(pts.min(0), pts.max(0))
                half = self.model.geom_aabb[g][3:]
                if piece is None or np.prod(box.half) < 1.5 * np.prod(half):
                    out.append(box)
                else:
                    out.extend(self._geom_pieces(g, piece))
        return out

    def _geom_pieces(self, g: int, piece: float) -> list[Box]:
        """World boxes of a geom's local bounding box cut into pieces at most `piece` long."""
        centre, half = self.model.geom_aabb[g][:3], self.model.geom_aabb[g][3:]
        n = np.maximum(np.ceil(2 * half / piece), 1).astype(int)
        size = 2 * half / n
        mat = self.data.geom_xmat[g].reshape(3, 3)
        boxes = []
        for idx in np.ndindex(*n):
            c = centre - half + size * (np.array(idx) + 0.5)
            local = c + _CORNER_SIGNS * size / 2
            world = self.data.geom_xpos[g] + local @ mat.T
            boxes.append(Box(world.min(0), world.max(0)))
        return boxes

    def hand_penetration(self, pos, mat, obstacles: list[Box], margin: float = 0.0) -> float:
        """How deep the gripper, with the grip site at `pos` and rotation `mat`, would sink into
        the deepest of `obstacles` grown by `margin` (separating axis test; <= 0: clear)."""
        if not obstacles:
            return -np.inf
        return float(self.hand_penetrations(pos, mat, obstacles, margin).max())

    def hand_penetrations(self, pos, mat, obstacles: list[Box], margin: float = 0.0) -> np.ndarray:
        """`hand_penetration` for each of `obstacles`: (N,)."""
        if not obstacles:
            return np.zeros(0)
        lo = np.array([o.lo for o in obstacles]) - margin
        hi = np.array([o.hi for o in obstacles]) + margin
        c_b, b = (lo + hi) / 2, (hi - lo) / 2  # (N, 3)
        axes = [mat[:, i] for i in range(3)] + list(np.eye(3))
        axes += [np.cross(mat[:, i], e) for i in range(3) for e in np.eye(3)]
        axes = [ax / np.linalg.norm(ax) for ax in axes if np.linalg.norm(ax) > 1e-6]
        worst = np.full(len(obstacles), -np.inf)
        for part in self.hand_boxes():
            c_a, a = np.asarray(pos) + mat @ part.center, part.half
            overlap = np.full(len(obstacles), np.inf)
            for ax in axes:
                r_a = np.sum(a * np.abs(mat.T @ ax))
                overlap = np.minimum(overlap, r_a + b @ np.abs(ax) - np.abs((c_b - c_a) @ ax))
            worst = np.maximum(worst, overlap)
        return worst

    def max_free_body_speed(self) -> float:
        """The fastest linear speed (m/s) of any free-floating body (the movable objects)."""
        speed = 0.0
        for j in np.flatnonzero(self.model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
            adr = self.model.jnt_dofadr[j]
            speed = max(speed, float(np.linalg.norm(self.data.qvel[adr : adr + 3])))
        return speed

    # -- contacts --------------------------------------------------------------------------------
    def _contact_bodies(self):
        for c in self.data.contact[: self.data.ncon]:
            yield self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]

    def _subtree(self, body: str) -> set[int]:
        if body not in self._subtree_cache:
            root = self.body_id(body)
            self._subtree_cache[body] = {
                b for b in range(self.model.nbody) if self._is_descendant(b, root)
            }
        return self._subtree_cache[body]

    def gripper_touches(self, body: str) -> bool:
        mine = self._subtree(body)
        for a, b in self._contact_bodies():
            if (a in mine and b in self._gripper_bodies) or (
                b in mine and a in self._gripper_bodies
            ):
                return True
        return False

    def touches_environment(self, body: str) -> bool:
        """Whether `body` touches anything except the robot (e.g. it has been set down)."""
        mine = self._subtree(body)
        for a, b in self._contact_bodies():
            if a in mine and b not in mine and b not in self._robot_bodies:
                return True
            if b in mine and a not in mine and a not in self._robot_bodies:
                return True
        return False
