"""Planar push planning: where an object can end inside its goal region and how it gets there.

The pushed object is a disc of its footprint radius; every other object and fixture is its
axis-aligned footprint box. A 1 cm grid search finds the cheapest collision-free route (wide berths
cost less) to the free goal cell nearest the region's centre, shortcut into a few waypoints.
"""

from __future__ import annotations

import heapq

import numpy as np

CELL = 0.01
MARGIN = 0.004  # clearance (beyond touching) a route keeps from other things
COMFORT = 0.03  # clearance below which a cell costs extra: keeps routes off obstacles
START_FREE = 0.03  # cells this close to the start are free (it may already touch a neighbour)
# Within this of the reach limit a cell costs extra: keeps the arm off full stretch.
REACH_RAMP = 0.04


def box_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance from (N, 2) points to an axis-aligned 2-D box (0 inside)."""
    d = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    return np.linalg.norm(d, axis=-1)


def clearance(points: np.ndarray, obstacles: list, radius: float) -> np.ndarray:
    """Gap between a disc of `radius` at each point and the nearest obstacle box."""
    points = np.atleast_2d(points)
    if not obstacles:
        return np.full(len(points), np.inf)
    d = np.min([box_distance(points, lo, hi) for lo, hi in obstacles], axis=0)
    return d - radius


def plan_route(
    start: np.ndarray,
    goal_lo: np.ndarray,
    goal_hi: np.ndarray,
    obstacles: list,
    radius: float,
    reach: tuple[np.ndarray, float] | None = None,
) -> list[np.ndarray]:
    """Waypoints (the last one inside the goal box) for the object's centre, from `start`.
    `reach` (robot base xy, distance): the centre stays within that distance of the base."""
    start = np.asarray(start, dtype=float)
    lo = np.minimum(start, goal_lo) - 0.2
    hi = np.maximum(start, goal_hi) + 0.2
    nx, ny = np.ceil((hi - lo) / CELL).astype(int) + 1
    xs, ys = lo[0] + CELL * np.arange(nx), lo[1] + CELL * np.arange(ny)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1)  # (nx, ny, 2)
    gap = clearance(grid.reshape(-1, 2), obstacles, radius).reshape(nx, ny)
    near_start = np.linalg.norm(grid - start, axis=-1) < START_FREE
    free = (gap > MARGIN) | near_start
    far = np.zeros((nx, ny))  # how far past the reach ramp's start a cell is (<= 0: not near)
    if reach is not None:
        far = np.linalg.norm(grid - np.asarray(reach[0])[:2], axis=-1) - (reach[1] - REACH_RAMP)
        free &= (far <= REACH_RAMP) | near_start
    in_goal = np.all((grid >= goal_lo) & (grid <= goal_hi), axis=-1)
    centre = (goal_lo + goal_hi) / 2
    goals = in_goal & free
    if not goals.any():  # nothing clear in the region: the least blocked spot of it
        goals = in_goal & (gap >= gap[in_goal].max() - 1e-9)
        free |= goals
    penalty = 1.0 + 4.0 * np.clip((COMFORT - gap) / COMFORT, 0.0, 1.0)
    penalty += 4.0 * np.clip(far / REACH_RAMP, 0.0, 1.0)
    s = tuple(np.clip(np.round((start - lo) / CELL).astype(int), 0, [nx - 1, ny - 1]))
    cost = _dijkstra(free, penalty, s)
    # The reachable goal cell nearest the region's centre; ties go to the cheaper route.
    score = np.where(goals & np.isfinite(cost), np.linalg.norm(grid - centre, axis=-1), np.inf)
    score = score + 1e-3 * np.where(np.isfinite(cost), cost, 0.0)
    if not np.isfinite(score).any():
        return [np.clip(centre, goal_lo, goal_hi)]
    g = np.unravel_index(np.argmin(score), score.shape)
    cells = _backtrack(cost, penalty, g, s)
    pts = [start] + [grid[c] for c in cells[1:]]
    return _shortcut(pts, free, lo, nx, ny)


_STEPS = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]


def _dijkstra(free: np.ndarray, penalty: np.ndarray, s: tuple) -> np.ndarray:
    cost = np.full(free.shape, np.inf)
    cost[s] = 0.0
    heap = [(0.0, s)]
    while heap:
        c, (i, j) = heapq.heappop(heap)
        if c > cost[i, j]:
            continue
        for dx, dy in _STEPS:
            a, b = i + dx, j + dy
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b]:
                n = c + np.hypot(dx, dy) * 0.5 * (penalty[i, j] + penalty[a, b])
                if n < cost[a, b]:
                    cost[a, b] = n
                    heapq.heappush(heap, (n, (a, b)))
    return cost


def _backtrack(cost: np.ndarray, penalty: np.ndarray, g: tuple, s: tuple) -> list[tuple]:
    path = [g]
    while path[-1] != s:
        i, j = path[-1]
        best, best_c = None, cost[i, j]
        for dx, dy in _STEPS:
            a, b = i + dx, j + dy
            if 0 <= a < cost.shape[0] and 0 <= b < cost.shape[1] and cost[a, b] < best_c:
                best, best_c = (a, b), cost[a, b]
        if best is None:
            break
        path.append(best)
    return path[::-1]


def _shortcut(pts: list, free: np.ndarray, lo: np.ndarray, nx: int, ny: int) -> list[np.ndarray]:
    """Drop waypoints while the straight segment between the kept ones stays on free cells."""

    def clear(a, b):
        n = int(np.ceil(np.linalg.norm(b - a) / (CELL / 2))) + 1
        for p in np.linspace(a, b, n):
            i, j = np.clip(np.round((p - lo) / CELL).astype(int), 0, [nx - 1, ny - 1])
            if not free[i, j]:
                return False
        return True

    return shortcut(pts, clear)


def shortcut(pts: list, clear) -> list:
    """`pts` thinned to its first point and, from each point kept, the farthest later one that
    `clear(a, b)` says the straight segment reaches."""
    out, i = [pts[0]], 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not clear(pts[i], pts[j]):
            j -= 1
        out.append(pts[j])
        i = j
    return out


def lookahead(route: list[np.ndarray], p: np.ndarray, dist: float) -> np.ndarray:
    """The point `dist` further along the polyline `route` than its closest point to `p`."""
    best, best_d, best_s = route[0], np.inf, 0.0
    s = 0.0
    lengths = []
    for a, b in zip(route, route[1:], strict=False):
        seg = b - a
        L = float(np.linalg.norm(seg)) + 1e-9
        t = float(np.clip((p - a) @ seg / L**2, 0.0, 1.0))
        q = a + t * seg
        if np.linalg.norm(p - q) < best_d:
            best, best_d, best_s = q, np.linalg.norm(p - q), s + t * L
        s += L
        lengths.append(L)
    target = best_s + dist
    s = 0.0
    for (a, b), L in zip(zip(route, route[1:], strict=False), lengths, strict=True):
        if s + L >= target:
            return a + (b - a) * (target - s) / L
        s += L
    return route[-1] if len(route) > 1 else best
