"""A small closed-loop skill library producing 7-D OSC_POSE delta actions (gripper -1 open, +1 close).

Each skill is a generator: it yields one action per control step, reads the simulator state again
after every step (through `Scene`), and returns True/False (`ok = yield from skill(...)`) so the
expert can check the result (did it lift? did the drawer open?) and retry.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .affordances import Grasp
from .scene import Scene

OPEN, CLOSE = -1.0, 1.0
FINGERTIP_BELOW_GRIP = 0.013  # the finger pads reach this far below the grip site
POS_GAIN = 15.0  # action = clip(15 * error): reaches within ~1 cm in a few dozen steps
ROT_GAIN = 2.0  # OSC_POSE maps a rotation action of 1 to 0.5 rad
# The gripper pointing down with its fingers closing along world y (LIBERO's start pose).
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

Skill = Generator[np.ndarray, None, bool]


@dataclass
class SkillContext:
    scene: Scene
    rng: np.random.Generator
    speed: float = 1.0  # largest |action| on the position axes
    yaw: float = 0.0  # gripper yaw about world z relative to TOP_DOWN
    gripper: float = OPEN
    orientation: np.ndarray | None = (
        None  # explicit eef rotation (side grasps); None: top-down + yaw
    )
    log: list[str] = field(default_factory=list)

    def action(self, target: np.ndarray, speed: float | None = None) -> np.ndarray:
        s = self.speed if speed is None else speed
        a = np.zeros(7)
        a[:3] = np.clip(POS_GAIN * (np.asarray(target) - self.scene.eef_pos), -s, s)
        a[3:6] = np.clip(ROT_GAIN * self.rotation_error(), -1, 1)
        a[6] = self.gripper
        return a

    def rotation_error(self) -> np.ndarray:
        desired = self.orientation
        if desired is None:
            desired = Rotation.from_euler("z", self.yaw).as_matrix() @ TOP_DOWN
        return Rotation.from_matrix(desired @ self.scene.eef_mat.T).as_rotvec()


def yaw_for_fingers(finger_dir: np.ndarray) -> float:
    """Gripper yaw that makes the fingers close along `finger_dir` (the smaller of two turns)."""
    angle = np.arctan2(finger_dir[1], finger_dir[0]) - np.pi / 2  # TOP_DOWN closes along +y
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def top_down_orientation(finger_dir: np.ndarray, tilt: float = 0.0) -> np.ndarray:
    """The gripper pointing down with its fingers closing along `finger_dir` (horizontal),
    leaning `tilt` radians about the finger axis (the hand's top swings sideways)."""
    yaw = Rotation.from_euler("z", yaw_for_fingers(finger_dir)).as_matrix()
    return yaw @ TOP_DOWN @ Rotation.from_euler("x", tilt).as_matrix()


def pitched_orientation(forward: np.ndarray, pitch: float, yaw: float) -> np.ndarray:
    """The top-down gripper at `yaw`, its fingers then leaning `pitch` radians towards the
    horizontal direction `forward` (the wrist stays behind the fingertips)."""
    f = np.array([forward[0], forward[1], 0.0]) / np.linalg.norm(forward[:2])
    axis = np.array([f[1], -f[0], 0.0])  # turns the pointing (eef z, down) towards `forward`
    down = Rotation.from_euler("z", yaw).as_matrix() @ TOP_DOWN
    return Rotation.from_rotvec(axis * pitch).as_matrix() @ down


def side_orientation(scene: Scene, pointing: np.ndarray, tilt: float = 0.0) -> np.ndarray:
    """An eef rotation pointing the gripper along `pointing` (horizontal), the fingers closing
    vertically when `tilt` = 0 and tilted by `tilt` radians towards the horizontal: the hand is
    ~20 cm long along the finger axis, so tilting it keeps its lower edge off the table's clutter."""
    z = np.asarray(pointing, dtype=float) / np.linalg.norm(pointing)
    side = np.cross(z, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    best, best_angle = None, np.inf
    for up in (1.0, -1.0):
        for lean in (1.0, -1.0):
            x = up * np.cos(tilt) * np.array([0.0, 0.0, 1.0]) + lean * np.sin(tilt) * side
            x = x - z * (x @ z)
            x /= np.linalg.norm(x)
            rot = np.column_stack([x, np.cross(z, x), z])
            angle = np.linalg.norm(Rotation.from_matrix(rot @ scene.eef_mat.T).as_rotvec())
            if angle < best_angle:
                best, best_angle = rot, angle
    return best


def move_to(
    ctx: SkillContext,
    target,
    tol: float = 0.01,
    max_steps: int = 80,
    speed: float | None = None,
    settle: int = 0,
) -> Skill:
    """Go to `target`; with `settle` > 0 also stop once the hand has been blocked (moved < 1 mm)
    for that many steps, e.g. fingertips resting on the table."""
    target = np.asarray(target, dtype=float)
    trail = []
    for _ in range(max_steps):
        if (
            np.linalg.norm(target - ctx.scene.eef_pos) < tol
            and np.linalg.norm(ctx.rotation_error()) < 0.08
        ):
            return True
        trail.append(ctx.scene.eef_pos)
        if settle and len(trail) > settle and np.linalg.norm(trail[-1] - trail[-1 - settle]) < 1e-3:
            return False
        yield ctx.action(target, speed)
    return bool(np.linalg.norm(target - ctx.scene.eef_pos) < 2 * tol)


def hold(ctx: SkillContext, steps: int, gripper: float | None = None) -> Skill:
    """Keep the position while the gripper opens/closes (or just wait)."""
    if gripper is not None:
        ctx.gripper = gripper
    here = ctx.scene.eef_pos
    for _ in range(steps):
        yield ctx.action(here)
    return True


def grasp(
    ctx: SkillContext,
    g: Grasp,
    body: str,
    approach: float = 0.08,
    settle: int = 0,
    via: list | None = None,
) -> Skill:
    """Open, come down over the grasp point, close; True if the fingers hold `body`.
    `settle`: close once the descent has been blocked that many steps (see `move_to`).
    `via`: waypoints to go by on the way above `g` (round things in the way)."""
    scene = ctx.scene
    ctx.orientation = None if g.tilt == 0.0 else top_down_orientation(g.finger_dir, g.tilt)
    ctx.yaw = yaw_for_fingers(g.finger_dir)
    ctx.gripper = OPEN
    above = g.pos + np.array([0, 0, approach + ctx.rng.uniform(0, 0.03)])
    for p in via or []:
        yield from move_to(ctx, [*p[:2], max(p[2], above[2])], tol=0.02, max_steps=60)
    # Rise first when low, so the fingers never sweep through the object.
    if scene.eef_pos[2] < above[2] - 0.02:
        yield from move_to(ctx, [*scene.eef_pos[:2], above[2]], tol=0.02, max_steps=40)
    yield from move_to(ctx, above, tol=0.015, max_steps=80)
    yield from move_to(
        ctx, g.pos, tol=0.006, max_steps=50, speed=min(ctx.speed, 0.6), settle=settle
    )
    yield from hold(ctx, 12, CLOSE)
    return scene.gripper_touches(body) and scene.gripper_opening > 0.004


def lift(ctx: SkillContext, body: str, height: float) -> Skill:
    """Raise the held object to absolute eef height `height`; True if the object came along."""
    scene = ctx.scene
    z0 = scene.body_pos(body)[2]
    target = np.array([*scene.eef_pos[:2], height])
    yield from move_to(ctx, target, tol=0.015, max_steps=60)
    rose = scene.body_pos(body)[2] - z0
    return rose > 0.5 * (height - (scene.eef_pos[2] - rose)) or rose > 0.04


def carry(ctx: SkillContext, body: str, object_target_xy: np.ndarray, height: float) -> Skill:
    """Move the held object horizontally so its origin is over `object_target_xy`."""
    scene = ctx.scene
    offset = scene.body_pos(body)[:2] - scene.eef_pos[:2]
    # A randomised midpoint bends the path a little, so demos are not all straight lines.
    start = scene.eef_pos[:2]
    end = object_target_xy - offset
    mid = (start + end) / 2 + ctx.rng.normal(0, 0.02, size=2)
    yield from move_to(ctx, [*mid, height], tol=0.03, max_steps=60)
    for _ in range(3):  # the object swings in the fingers: re-aim from its measured offset
        offset = scene.body_pos(body)[:2] - scene.eef_pos[:2]
        yield from move_to(ctx, [*(object_target_xy - offset), height], tol=0.008, max_steps=60)
        err = scene.body_pos(body)[:2] - object_target_xy
        if np.linalg.norm(err) < 0.012:
            return True
    return bool(np.linalg.norm(scene.body_pos(body)[:2] - object_target_xy) < 0.025)


def lower_until_contact(
    ctx: SkillContext,
    body: str,
    floor_z: float,
    max_steps: int = 80,
    object_xy: np.ndarray | None = None,
) -> Skill:
    """Lower the held object until it touches something or its bottom reaches `floor_z`.

    With `object_xy`, each step re-aims so the object's origin stays over it: the arm still
    carries momentum from the carry, which otherwise moves the object a few cm on the way down
    (LIBERO's On needs the two origins within 3 cm)."""
    scene = ctx.scene
    for _ in range(max_steps):
        if scene.touches_environment(body):
            return True
        bottom = scene.world_box(body).lo[2]
        if bottom <= floor_z + 0.003:
            return True
        step = np.clip(bottom - floor_z, 0.004, 0.03)
        aim = scene.eef_pos - np.array([0, 0, step])
        if object_xy is not None:
            aim[:2] = np.asarray(object_xy) - (scene.body_pos(body)[:2] - scene.eef_pos[:2])
        yield ctx.action(aim, speed=min(ctx.speed, 0.5))
    return False


def release(ctx: SkillContext, retreat: float = 0.08) -> Skill:
    yield from hold(ctx, 8, OPEN)
    yield from move_to(ctx, ctx.scene.eef_pos + np.array([0, 0, retreat]), tol=0.02, max_steps=30)
    return True


def slide(
    ctx: SkillContext, path: list[np.ndarray], tol: float = 0.01, speed: float = 0.6
) -> Skill:
    """Follow waypoints (e.g. pulling a drawer, sweeping round a knob) at a moderate speed."""
    ok = True
    for p in path:
        ok = (yield from move_to(ctx, p, tol=tol, max_steps=40, speed=speed)) and ok
    return ok
