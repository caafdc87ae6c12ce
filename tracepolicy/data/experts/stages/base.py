"""What every kind of stage reads: the scene's bodies, the predicates, a clear height to cross at.

The stage kinds are mixins of `ScriptedExpert` (`..expert`): each runs its stages with the
expert's `scene`, `ctx` (the skills' state), `rng` and `env`, and may call the others'
helpers (a placement into a cavity grasps like any pick).
"""

from __future__ import annotations

import numpy as np

from ..plan import Stage

PUSHER_HALF_WIDTH = 0.012  # closed fingers, from the grip site to their face
TRANSIT_MARGIN = 0.01  # clearance the hand keeps from other things while it crosses over them
REST_SPEED = 0.02  # m/s: the scene is at rest when no object moves faster
REST_WAIT_STEPS = 40  # at most this long (2 s) for it to come to rest before the first stage


class StageBase:
    def _wait_for_rest(self):
        """Hold still until nothing moves faster than `REST_SPEED` (at most `REST_WAIT_STEPS`)."""
        for _ in range(REST_WAIT_STEPS):
            if self.scene.max_free_body_speed() < REST_SPEED:
                return
            yield self.ctx.action(self.scene.eef_pos)

    def _category(self, bddl_name: str) -> str:
        obj = self.env.objects_dict.get(bddl_name) or self.env.fixtures_dict.get(bddl_name)
        return f"{type(obj).__name__} {bddl_name}"

    def _predicate_holds(self, stage: Stage) -> bool:
        return bool(self.env._eval_predicate(stage.predicate))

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
