"""Pick and place: a grasp clear of the other things and within reach, the way to it, the lift, and
the place it is set down at."""

from __future__ import annotations

import heapq
from typing import NamedTuple

import numpy as np

from .. import push, skills
from ..affordances import (
    TILTED_DISH,
    Grasp,
    _unit,
    axis_tilt,
    is_rim_object,
    object_grasp,
    rim_grasp,
)
from ..plan import Stage
from .base import StageBase

# How far from the base a rim grasp may be taken (the top-down hand, any height from the table to
# the cabinet top). Further out the arm comes down onto it at full stretch, the elbow at its joint
# limit, and then lifts and carries at a crawl (libero_spatial task 6: the bowl next to the cookie
# box at 0.78-0.82 m, 22/50 in time; task 9, the bowl on the cabinet, failed from 0.749 m).
PICK_REACH = 0.75
APPROACH_SPAN = 0.11  # the descent onto a grasp checked for collisions (approach + its jitter)
GRASP_TOLERANCE = 0.005  # a grasp whose descent grazes things this deep is kept as drawn
GRASP_CLEARANCE = 0.004  # an alternative grasp must keep this clear of everything else
RIM_TURNS = np.radians(np.arange(-180, 180, 15))  # other places round a dish's rim
FINGER_TURNS = (0.0, -0.3, 0.3, -0.6, 0.6, -0.8, 0.8)  # fingers turned off the rim's normal
TILTS = (0.0, -0.3, 0.3)  # the hand leaning about the finger axis
# A finger turn off a rim's normal counts this many times a turn round the rim (`_clear_grasp`).
FINGER_TURN_COST = 3.0
SLIDE_HOVER = 0.005  # a held thing is raised this much while slid out from under something
PLACE_GAP = 0.01  # an object set down in a region keeps this far from what already stands there
LEVEL_DRAG = 0.08  # the furthest a leaning dish is drawn along the table to fall level (m)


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


class PickPlaceStages(StageBase):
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
        # Not `push.plan_route`: that one plans a disc's centre among footprint boxes, with
        # clearance costs and a goal region; this one the turned hand at one height, to one cell.
        route = push.shortcut(pts, segment_free)[1:]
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
