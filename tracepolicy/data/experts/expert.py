"""The scripted expert: a task's BDDL goal planned into stages, each run with closed-loop skills.

`ScriptedExpert(robosuite_env, rng).actions()` yields one action per control step; after every step it
re-reads the simulator. `current_stage` tells which stage produced the last action (the stage boundaries
that the trace labels use).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from typing import NamedTuple

import mujoco
import numpy as np

from . import push, skills
from .affordances import (
    TILTED_DISH,
    Grasp,
    _unit,
    axis_tilt,
    cup_handle_grasp,
    door_push,
    handle_grasp,
    is_rim_object,
    object_grasp,
    rim_grasp,
)
from .cavity import Cavity, find_cavity
from .plan import Stage, _articulated_object, articulation_is, plan_task
from .scene import Scene
from .skills import CLOSE, FINGERTIP_BELOW_GRIP, OPEN, SkillContext

HOVER = 0.003  # a towed dish's held side is raised this much: less drag on the table
TOW_LOOKAHEAD = 0.05  # the rim side held faces the route this far ahead
# How far from the robot's base a towed dish's centre may go. Past ~0.77 m (the hand leading on
# the rim, at table height) the elbow reaches its joint limit and the tow crawls (libero_goal
# task 5: routes round the cream cheese at x = 0.09-0.11 timed out, those at 0.05 took 197 steps).
TOW_REACH = 0.76
# How far from the base a rim grasp may be taken (the top-down hand, any height from the table to
# the cabinet top). Further out the arm comes down onto it at full stretch, the elbow at its joint
# limit, and then lifts and carries at a crawl (libero_spatial task 6: the bowl next to the cookie
# box at 0.78-0.82 m, 22/50 in time; task 9, the bowl on the cabinet, failed from 0.749 m).
PICK_REACH = 0.75
PUSHER_HALF_WIDTH = 0.012  # closed fingers, from the grip site to their face
TRANSIT_MARGIN = 0.01  # clearance the hand keeps from other things while it crosses over them
APPROACH_SPAN = 0.11  # the descent onto a grasp checked for collisions (approach + its jitter)
GRASP_TOLERANCE = 0.005  # a grasp whose descent grazes things this deep is kept as drawn
GRASP_CLEARANCE = 0.004  # an alternative grasp must keep this clear of everything else
RIM_TURNS = np.radians(np.arange(-180, 180, 15))  # other places round a dish's rim
FINGER_TURNS = (0.0, -0.3, 0.3, -0.6, 0.6, -0.8, 0.8)  # fingers turned off the rim's normal
TILTS = (0.0, -0.3, 0.3)  # the hand leaning about the finger axis
# A finger turn off a rim's normal counts this many times a turn round the rim (`_clear_grasp`).
FINGER_TURN_COST = 3.0
SHUT_MARGIN = 0.01  # the hand pushing a drawer shut keeps this far from the cabinet, as checked (m)
CLOSE_PITCH = np.radians(35)  # a drawer is pushed shut with the fingers leaning this far forward
SLIDE_HOVER = 0.005  # a held thing is raised this much while slid out from under something
PLACE_GAP = 0.01  # an object set down in a region keeps this far from what already stands there
LEVEL_DRAG = 0.08  # the furthest a leaning dish is drawn along the table to fall level (m)
REST_SPEED = 0.02  # m/s: the scene is at rest when no object moves faster
REST_WAIT_STEPS = 40  # at most this long (2 s) for it to come to rest before the first stage
# A hinged door is pushed with the closed fingertips this far below its top, so that only the
# fingers touch it and the palm passes over it.
DOOR_PUSH_DEPTH = 0.035
DOOR_PUSH_RADII = (0.62, 0.75)  # the push point, as a fraction of the door's width from the hinge
CAVITY_GAP = 0.008  # what a thing put into a cavity, and the hand in front of it, keep clear


class Place(NamedTuple):
    """Where a placement puts its object, before any random jitter."""

    xy: np.ndarray  # where the object's origin goes
    floor: float  # the lowest its bottom is lowered to
    rest: float  # the height its bottom comes to rest at
    top: float  # the top it must clear on the way
    holder: str  # the body the place belongs to (the drawer of a region, the plate)
    half: np.ndarray | None  # a region site's half extents; None for a body


def _rotated(v: np.ndarray, angle: float) -> np.ndarray:
    """The 2-D vector `v` turned by `angle` radians (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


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
        # Footprints (xy lo, hi from the origin) as the objects stood when first needed.
        self._footprints: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._cavities: dict[tuple[str, str], Cavity | None] = {}

    # -- the action stream -----------------------------------------------------------------------
    def actions(self) -> Iterator[np.ndarray]:
        # Some init states leave things in flight after the protocol's settle steps (libero_10
        # task 1: the milk starts 2.7 cm into the table and is thrown ~40 cm up, and so are the
        # ketchup and the orange juice). Plan on where they land, not where they are in the air.
        yield from self._wait_for_rest()
        for i, stage in enumerate(self.stages):
            self.current_stage = i
            if self._predicate_holds(stage):
                # Nothing to do (libero_10 task 8 starts with the stove on): acting anyway
                # swept the hand through the pots just set down on it.
                self.ctx.log.append(f"stage {i} ({stage.kind} {stage.object}) already holds")
                continue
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

    def _wait_for_rest(self):
        """Hold still until nothing moves faster than `REST_SPEED` (at most `REST_WAIT_STEPS`)."""
        for _ in range(REST_WAIT_STEPS):
            if self.scene.max_free_body_speed() < REST_SPEED:
                return
            yield self.ctx.action(self.scene.eef_pos)

    # -- pick and place --------------------------------------------------------------------------
    def _category(self, bddl_name: str) -> str:
        obj = self.env.objects_dict.get(bddl_name) or self.env.fixtures_dict.get(bddl_name)
        return f"{type(obj).__name__} {bddl_name}"

    def _pick(self, stage: Stage):
        scene, ctx = self.scene, self.ctx
        category = self._category(stage.bddl_object)
        levelled = False
        for _attempt in range(3):
            g, obstacles = self.choose_grasp(stage, category)
            # To draw a leaning dish along the table, a hold of the rim's top is enough: close as
            # soon as the hand, landing on the dish's high side, stops coming down.
            drag = not levelled and self._dish_tilt(stage.object, category) > TILTED_DISH
            route = self._grasp_route(g, obstacles)
            # Having just let go of a levelled dish, the hand is right over it: come down from low.
            ok = yield from skills.grasp(
                ctx,
                g,
                stage.object,
                approach=0.05 if levelled else 0.08,
                settle=2 if drag else 0,
                via=route,
            )
            if ok and drag:
                levelled = yield from self._set_dish_level(stage, obstacles)
                continue
            if ok:
                yield from self._slide_out(stage, g, obstacles)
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

    def _dish_tilt(self, body: str, category: str) -> float:
        """How far (radians) a dish's axis leans from upright; 0 for anything not a dish."""
        return axis_tilt(self.scene.body_mat(body)) if is_rim_object(category) else 0.0

    def _set_dish_level(self, stage: Stage, obstacles: list):
        """A dish resting on its edge against something (libero_spatial task 5: the bowl slides
        off the ramekin at reset and leans on it at ~50 degrees) cannot be lifted by its wall: the
        hand's 20 cm length lands on the high side, the fingers hold only the rim's top 1 cm, and
        the dish slips out on the lift. Held by the wall, it is drawn along the table the way it
        leans until clear of what it leans on, and let go. It falls back towards level (to 3-24
        degrees in task 5), where it is picked again."""
        scene, ctx = self.scene, self.ctx
        lean = _unit(scene.body_mat(stage.object)[:2, 2])
        box = scene.world_box(stage.object)
        clear = next(
            (
                d
                for d in np.arange(0.01, LEVEL_DRAG + 1e-9, 0.01)
                if self._path_clear(box, lean * d, obstacles, rise=0.0)
            ),
            LEVEL_DRAG,
        )
        target = scene.eef_pos + [*(lean * (clear + 0.03)), 0.0]
        yield from skills.move_to(ctx, target, tol=0.008, max_steps=60, speed=min(ctx.speed, 0.5))
        yield from skills.release(ctx, retreat=0.04)
        yield from self._wait_for_rest()
        tilt = np.degrees(self._dish_tilt(stage.object, self._category(stage.bddl_object)))
        ctx.log.append(
            f"drew the leaning {stage.object} {clear + 0.03:.2f} m clear: now {tilt:.0f} deg"
        )
        return True

    def choose_grasp(self, stage: Stage, category: str | None = None) -> tuple[Grasp, list]:
        """The grasp a pick of `stage.object` goes for (drawn at random, then moved clear of
        the other bodies and within reach), and those bodies' boxes."""
        category = category or self._category(stage.bddl_object)
        obstacles = self.scene.obstacle_boxes(self._scene_bodies(), exclude=[stage.object])
        cavity = self._cavity(stage)
        if cavity is not None:
            g = self._handle_facing(stage, cavity, obstacles)
            if g is not None:
                return g, obstacles
        g = object_grasp(self.scene, stage.object, category, self.rng)
        return self._clear_grasp(g, obstacles, self._resting_place(stage)), obstacles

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

    def _descent_penetration(self, g: Grasp, obstacles: list) -> float:
        """How deep the hand would go into `obstacles` coming straight down onto `g`."""
        mat = skills.top_down_orientation(g.finger_dir, g.tilt)
        return max(
            self.scene.hand_penetration(g.pos + [0, 0, dz], mat, obstacles)
            for dz in np.arange(0.0, APPROACH_SPAN + 1e-9, 0.01)
        )

    def _reach_excess(self, g: Grasp) -> float:
        """How far (m) beyond `PICK_REACH` from the robot's base the hand must go to take `g`."""
        return max(
            0.0, float(np.linalg.norm(g.pos[:2] - self.scene.robot_base_pos[:2])) - PICK_REACH
        )

    def _misplacement(self, g: Grasp, place) -> float:
        """What keeps a rim grasp from carrying its dish well (0: nothing): metres beyond reach
        plus how deep the hand would go into things while setting the dish down."""
        placing = self._placing_penetration(g, place)
        return self._reach_excess(g) + (placing if placing > GRASP_TOLERANCE else 0.0)

    def _placing_penetration(self, g: Grasp, place) -> float:
        """How deep the hand holding the object by `g` would go into the things round `place`
        (`_resting_place`) while setting it down there, from 1 cm above the final pose to
        `APPROACH_SPAN` above it (a hand whose length runs into the drawer above)."""
        if place is None or g.centre is None:
            return -np.inf
        xy, rise, around = place
        pos = np.array([*(xy + g.pos[:2] - g.centre), g.pos[2] + rise])
        mat = skills.top_down_orientation(g.finger_dir, g.tilt)
        return max(
            self.scene.hand_penetration(pos + [0, 0, dz], mat, around)
            for dz in np.arange(0.01, APPROACH_SPAN + 1e-9, 0.01)
        )

    def _clear_grasp(self, g: Grasp, obstacles: list, place=None) -> Grasp:
        """`g`, or when the hand coming down onto it would hit something (an open drawer over a
        bowl), or a dish held there could not be carried well (beyond the arm's easy reach, or
        the hand would run into things setting it down at `place`), the nearest variant whose
        descent is clear and, among those, the least misplaced: elsewhere round a dish's rim,
        the fingers turned off the rim's normal, the hand leaning about the finger axis."""
        pen = self._descent_penetration(g, obstacles)
        rim = g.kind == "rim" and g.centre is not None
        misplaced = self._misplacement(g, place) if rim else 0.0
        if pen <= GRASP_TOLERANCE and misplaced == 0.0:
            return g
        turns = RIM_TURNS if rim else (0.0,)
        fingers = FINGER_TURNS if rim else FINGER_TURNS[:3]
        best, best_key = g, ((0, misplaced, 0.0) if pen <= GRASP_TOLERANCE else (1, pen))
        for a in turns:
            if g.rim is not None:  # round the rim, following its height where the dish tilts
                spot = g.rim
                turned = rim_grasp(self.scene, spot.body, spot.angle + a, spot.inset, spot.drop)
            else:
                xy = g.pos[:2] if g.centre is None else g.centre + _rotated(g.pos[:2] - g.centre, a)
                turned = Grasp(np.array([*xy, g.pos[2]]), _rotated(g.finger_dir, a), g.kind)
            for f in fingers:
                finger = _rotated(turned.finger_dir, f)
                for tilt in TILTS:
                    cand = Grasp(turned.pos, finger, g.kind, tilt, turned.centre, turned.rim)
                    p = self._descent_penetration(cand, obstacles)
                    # Clear ones by misplacement, then by how little they turn; else the least deep.
                    # Fingers turned off a rim's normal pinch its wall aslant, and the dish can
                    # turn out of them on the lift: they count `FINGER_TURN_COST` times a turn round it.
                    key = (
                        (
                            0,
                            self._misplacement(cand, place) if rim else 0.0,
                            abs(a) + FINGER_TURN_COST * abs(f) + abs(tilt) + p,
                        )
                        if p <= -GRASP_CLEARANCE
                        else (1, p)
                    )
                    if key < best_key:
                        best, best_key = cand, key
        moved = np.linalg.norm(best.pos[:2] - g.pos[:2])
        self.ctx.log.append(
            f"grasp descent {pen:.3f} deep, misplaced by {misplaced:.3f}: moved {moved:.3f} m, fingers "
            f"{np.degrees(np.arctan2(*best.finger_dir[::-1])):.0f} deg, tilt {best.tilt:.1f}, "
            f"now {self._descent_penetration(best, obstacles):.3f}"
        )
        return best

    def _grasp_route(self, g: Grasp, obstacles: list, cell: float = 0.01) -> list | None:
        """Waypoints round the things in the way from where the hand is to above `g` (a 1 cm
        grid search at that height, the hand turned as it will be, or higher where the hand
        cannot leave at that height); None: the straight way."""
        scene = self.scene
        mat = skills.top_down_orientation(g.finger_dir, g.tilt)
        above = g.pos + np.array([0, 0, 0.095])
        start = np.array([*scene.eef_pos[:2], above[2]])
        # A hand leaving from among things (a basket it has just let go into), which would
        # sweep them on the straight way down to the approach height, crosses at the lowest
        # height at which it clears them where it is: the straight way dragged the basket along.
        rise = np.arange(above[2], scene.eef_pos[2] + 0.01, 0.01)
        clear = [z for z in rise if scene.hand_penetration([*start[:2], z], mat, obstacles) <= 0]
        raised = (
            len(rise) > 1
            and bool(clear)
            and clear[0] > above[2]
            and self._sweeps(scene.eef_pos, above, mat, obstacles)
        )
        if raised:
            start[2] = above[2] = clear[0]
            self.ctx.log.append(f"crossing at {clear[0]:.3f}: lower, the hand meets things here")
        # What the hand already touches at either end (turned as it will be) does not count.
        allowed = np.maximum(
            np.maximum(
                scene.hand_penetrations(above, mat, obstacles),
                scene.hand_penetrations(start, mat, obstacles),
            ),
            0.0,
        )

        def free(xy) -> bool:
            pens = scene.hand_penetrations([*xy, above[2]], mat, obstacles) - allowed
            return float(np.max(pens, initial=0.0)) <= GRASP_TOLERANCE

        def segment_free(a, b) -> bool:
            n = int(np.linalg.norm(b - a) / cell) + 2
            return all(free(p) for p in np.linspace(a, b, n))

        if segment_free(start[:2], above[:2]):
            return [above] if raised else None
        lo = np.minimum(start[:2], above[:2]) - 0.15
        shape = tuple(
            np.ceil((np.maximum(start[:2], above[:2]) + 0.15 - lo) / cell).astype(int) + 1
        )

        def cell_of(xy) -> tuple:
            return tuple(np.clip(np.round((xy - lo) / cell).astype(int), 0, np.array(shape) - 1))

        src, dst = cell_of(start[:2]), cell_of(above[:2])
        known: dict = {}
        dist, prev, heap = {src: 0.0}, {}, [(0.0, src)]
        while heap:
            d, c = heapq.heappop(heap)
            if c == dst:
                break
            if d > dist[c]:
                continue
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    n = (c[0] + dx, c[1] + dy)
                    if n == c or not (0 <= n[0] < shape[0] and 0 <= n[1] < shape[1]):
                        continue
                    if n not in known:
                        known[n] = n == dst or free(lo + np.array(n) * cell)
                    nd = d + np.hypot(dx, dy)
                    if known[n] and nd < dist.get(n, np.inf):
                        dist[n], prev[n] = nd, c
                        heapq.heappush(heap, (nd, n))
        if dst not in prev:
            self.ctx.log.append("no clear way above the grasp: going straight")
            return None
        path = [dst]
        while path[-1] != src:
            path.append(prev[path[-1]])
        pts = [lo + np.array(c) * cell for c in path[::-1]]
        pts[0], pts[-1] = start[:2], above[:2]
        route, i = [], 0
        while i < len(pts) - 1:  # shortcut: the farthest point reachable in a straight line
            j = len(pts) - 1
            while j > i + 1 and not segment_free(pts[i], pts[j]):
                j -= 1
            route.append(pts[j])
            i = j
        self.ctx.log.append(f"grasp route {np.round(route, 3).tolist()}")
        # Raised, the hand comes down only once it is over the grasp.
        return [np.array([*p, above[2]]) for p in (route if raised else route[:-1])]

    def _sweeps(self, a, b, mat: np.ndarray, obstacles: list, step: float = 0.01) -> bool:
        """Whether the hand, turned to `mat` and moved straight from `a` to `b` (3-D), meets
        something deeper than it does at either end."""
        scene = self.scene
        ends = np.maximum(
            scene.hand_penetrations(a, mat, obstacles), scene.hand_penetrations(b, mat, obstacles)
        )
        ends = np.maximum(ends, 0.0)  # only what it is already in counts as allowed
        n = int(np.linalg.norm(np.subtract(b, a)) / step) + 2
        return any(
            float(np.max(scene.hand_penetrations(p, mat, obstacles) - ends, initial=0.0))
            > GRASP_TOLERANCE
            for p in np.linspace(a, b, n)
        )

    def _column_clear(self, body_box, shift, g: Grasp, obstacles: list) -> bool:
        """Whether nothing is over the held thing (its footprint moved by `shift`) or the hand:
        it can be lifted straight up from there."""
        lo = body_box.lo + [*shift, SLIDE_HOVER]
        for o in obstacles:
            over = np.all(o.lo[:2] < body_box.hi[:2] + shift) and np.all(o.hi[:2] > lo[:2])
            if over and o.hi[2] > lo[2]:
                return False
        mat = skills.top_down_orientation(g.finger_dir, g.tilt)
        eef = self.scene.eef_pos + [*shift, SLIDE_HOVER]
        return all(
            self.scene.hand_penetration(eef + [0, 0, dz], mat, obstacles) <= GRASP_TOLERANCE
            for dz in np.arange(0.0, 0.25, 0.02)
        )

    def _path_clear(self, body_box, shift, obstacles: list, rise: float = SLIDE_HOVER) -> bool:
        """Whether the held thing, raised by `rise` and moved by `shift`, meets nothing."""
        lo = body_box.lo + [*shift, rise]
        hi = body_box.hi + [*shift, rise]
        return not any(np.all(o.lo < hi) and np.all(o.hi > lo) for o in obstacles)

    def _slide_out(self, stage: Stage, g: Grasp, obstacles: list):
        """A held thing with something over it (under an open drawer) is slid out along the
        table, by the shortest way, before it is lifted."""
        scene, ctx = self.scene, self.ctx
        box = scene.world_box(stage.object)
        if self._column_clear(box, np.zeros(2), g, obstacles):
            return False
        dirs = [np.array([np.cos(a), np.sin(a)]) for a in np.radians(np.arange(0, 360, 22.5))]
        for dist in np.arange(0.01, 0.151, 0.01):
            for d in dirs:
                steps = np.arange(0.01, dist + 1e-9, 0.01)
                if all(self._path_clear(box, d * s_, obstacles) for s_ in steps) and (
                    self._column_clear(box, d * dist, g, obstacles)
                ):
                    ctx.log.append(f"slide out {np.round(d * dist, 3).tolist()}")
                    target = scene.eef_pos + [*(d * dist), SLIDE_HOVER]
                    speed = min(ctx.speed, self.rng.uniform(0.45, 0.6))
                    yield from skills.move_to(ctx, target, tol=0.008, max_steps=60, speed=speed)
                    return True
        ctx.log.append("nothing clear to slide out to")
        return False

    def _place(self, stage: Stage) -> Place:
        """The place a placement stage aims at (a region site or a body)."""
        scene, target = self.scene, stage.target
        pred = stage.predicate[0] if stage.predicate else None
        if target in self.env.object_sites_dict and scene.has_site(target):
            pos = scene.site_pos(target)
            half = np.abs(scene.site_mat(target) @ scene.site_size(target))
            floor = pos[2] - half[2] if pred == "in" else pos[2]
            holder = scene.site_body(target)
            xy = pos[:2]
            if pred == "on":
                # Onto a surface things may overhang the region; into a container (a basket) the
                # walls hold the second thing against the first, and a spot off the centre puts
                # it against a wall (libero_10 task 0: the carry stalled there).
                slot = pos[:2] + self._slot_offset(stage, half[:2])
                xy = self._clear_spot(stage, slot, pos[:2], half[:2], floor, holder)
            return Place(xy, floor, floor, pos[2] + half[2], holder, half)
        body = scene.object_body(target)
        box = scene.world_box(body)
        # LIBERO's On compares body origins (within 3 cm), which need not be the geometry's centre.
        xy = scene.body_pos(body)[:2] if pred == "on" else box.center[:2]
        return Place(xy, box.lo[2], box.hi[2], box.hi[2], body, None)

    def _slot_offset(self, stage: Stage, half) -> np.ndarray:
        """Where, from a region's centre, this stage's object goes when several stages put
        things onto the same region (both moka pots onto one burner): side by side in a row,
        in stage order, along the region's axis where the row fits best, `PLACE_GAP` apart.
        Footprints are taken as the objects stand now (a carried thing keeps its yaw)."""
        sharing = [s for s in self.stages if s.kind == "pick_place" and s.target == stage.target]
        if len(sharing) < 2:
            return np.zeros(2)
        feet = [self._footprint(s.object) for s in sharing]
        ext = np.array([hi - lo for lo, hi in feet])  # (n, 2)
        row = ext.sum(axis=0) + PLACE_GAP * (len(sharing) - 1)
        axis = int(np.argmin(row / np.maximum(2 * np.asarray(half), 1e-6)))
        i = sharing.index(stage)
        out = np.zeros(2)
        out[axis] = -row[axis] / 2 + ext[:i, axis].sum() + PLACE_GAP * i + ext[i, axis] / 2
        # The row places footprint centres; the object's origin is offset from its own.
        lo, hi = feet[i]
        return out - (lo + hi) / 2

    def _footprint(self, body: str) -> tuple[np.ndarray, np.ndarray]:
        """The xy extents of `body` relative to its origin, as it stood when first asked."""
        if body not in self._footprints:
            box, origin = self.scene.world_box(body), self.scene.body_pos(body)[:2]
            self._footprints[body] = (box.lo[:2] - origin, box.hi[:2] - origin)
        return self._footprints[body]

    def _clear_spot(
        self, stage: Stage, spot, centre, half, floor: float, holder: str
    ) -> np.ndarray:
        """Where on a region (`centre`, `half` extents) the object's origin goes: `spot`, or
        when another movable thing already stands there, the nearest point of the region at
        which the object's footprint keeps `PLACE_GAP` from it (the second moka pot used to come
        down on the first and shove it off the stove). The least crowded point if none is clear."""
        scene = self.scene
        box, origin = scene.world_box(stage.object), scene.body_pos(stage.object)[:2]
        others = [
            o
            for o in scene.obstacle_boxes(
                [scene.object_body(n) for n in self.env.objects_dict],
                exclude=[stage.object],
                leave_out=[holder],
            )
            if o.hi[2] > floor + 0.005 and o.lo[2] < floor + (box.hi[2] - box.lo[2])
        ]
        spot = np.asarray(spot, dtype=float)
        if not others:
            return spot
        o_lo = np.array([o.lo[:2] for o in others])
        o_hi = np.array([o.hi[:2] for o in others])

        def crowding(p) -> float:  # how deep the footprint at `p` (grown by the gap) overlaps
            lo, hi = p + box.lo[:2] - origin - PLACE_GAP, p + box.hi[:2] - origin + PLACE_GAP
            depth = np.minimum(hi, o_hi) - np.maximum(lo, o_lo)
            return float(np.max(depth.min(axis=1)))

        if crowding(spot) <= 0:
            return spot
        offsets = [np.arange(-r, r + 1e-9, 0.01) for r in np.maximum(half - 0.01, 0.0)]
        grid = centre + np.stack(np.meshgrid(*offsets), axis=-1).reshape(-1, 2)
        grid = grid[np.argsort(np.linalg.norm(grid - spot, axis=1), kind="stable")]
        scores = [crowding(p) for p in grid]
        clear = [p for p, c in zip(grid, scores, strict=True) if c <= 0]
        best = clear[0] if clear else grid[int(np.argmin(scores))]
        self.ctx.log.append(
            f"region crowded: setting {stage.object} down "
            f"{np.round(best - spot, 3).tolist()} from its spot"
        )
        return best

    def _resting_place(self, stage: Stage) -> tuple[np.ndarray, float, list] | None:
        """For a placement: where the object's origin will be set down (before the jitter of
        `_placement`), how far its bottom rises from where it is now to where it will rest (a
        drawer's floor, a plate's top), and the boxes of the things round it. The body it is set
        into or onto is not among them (the hand may touch a drawer's own front wall as the
        object comes to rest: `lower_until_contact` stops there); None for other stages."""
        if stage.kind != "pick_place" or not stage.target:
            return None
        place = self._place(stage)
        around = self.scene.obstacle_boxes(
            self._scene_bodies(), exclude=[stage.object], leave_out=[place.holder]
        )
        rise = float(place.rest - self.scene.world_box(stage.object).lo[2])
        return place.xy, rise, around

    def _placement(self, stage: Stage) -> tuple[np.ndarray, float, float]:
        """(object xy target, lowest bottom z, top of the obstacle to clear) for a placement."""
        place = self._place(stage)
        if place.half is not None:
            jitter = self.rng.uniform(-0.3, 0.3, size=2) * np.minimum(place.half[:2], 0.02)
        else:
            jitter = self.rng.uniform(-0.004, 0.004, size=2)
        return place.xy + jitter, place.floor, place.top

    def _pick_place(self, stage: Stage):
        scene, ctx = self.scene, self.ctx
        ok = yield from self._pick(stage)
        if not ok:
            return False
        cavity = self._cavity(stage)
        if cavity is not None:
            yield from self._put_into_cavity(stage, cavity)
            return self._predicate_holds(stage)
        xy, floor, top = self._placement(stage)
        below = scene.eef_pos[2] - scene.world_box(stage.object).lo[2]
        height = max(top + below + self.rng.uniform(0.04, 0.07), scene.eef_pos[2])
        yield from skills.move_to(ctx, [*scene.eef_pos[:2], height], tol=0.02, max_steps=40)
        yield from skills.carry(ctx, stage.object, xy, height)
        yield from skills.lower_until_contact(ctx, stage.object, floor, object_xy=xy)
        yield from skills.release(ctx)
        return self._predicate_holds(stage)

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

    def _predicate_holds(self, stage: Stage) -> bool:
        return bool(self.env._eval_predicate(stage.predicate))

    # -- push an object across the table ---------------------------------------------------------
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

    def _scene_bodies(self) -> list[str]:
        """The MuJoCo bodies of every BDDL object and fixture."""
        names = [*self.env.objects_dict, *self.env.fixtures_dict]
        return [self.scene.object_body(n) for n in names]

    def _transit_height(self, goal: np.ndarray, mat: np.ndarray, obstacles: list) -> float:
        """The lowest height (at least 3 cm above `goal`) at which the hand, turned to `mat`,
        goes from above where it is to above `goal` without meeting `obstacles` (or meeting one
        no deeper than it must at `goal` itself, e.g. a flat thing under the handle)."""
        scene = self.scene
        start = scene.eef_pos
        allowed = np.maximum(scene.hand_penetrations(goal, mat, obstacles, TRANSIT_MARGIN), 0.0)
        n = int(np.linalg.norm(goal[:2] - start[:2]) / 0.01) + 2
        best, best_excess = goal[2] + 0.03, np.inf
        for z in np.arange(goal[2] + 0.03, max(start[2], goal[2] + 0.03) + 0.1, 0.01):
            excess = max(
                float(
                    np.max(
                        scene.hand_penetrations([*p, z], mat, obstacles, TRANSIT_MARGIN) - allowed,
                        initial=0.0,
                    )
                )
                for p in np.linspace(start[:2], goal[:2], n)
            )
            if excess <= 1e-4:
                return float(z)
            if excess < best_excess:
                best, best_excess = float(z), excess
        return best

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
