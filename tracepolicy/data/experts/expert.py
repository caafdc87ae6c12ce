"""The scripted expert: a task's BDDL goal planned into stages, each run with closed-loop skills.

`ScriptedExpert(robosuite_env, rng).actions()` yields one action per control step; after every step it
re-reads the simulator. `current_stage` tells which stage produced the last action (the stage boundaries
that the trace labels use). Each kind of stage is run by a mixin of `stages/` (pick and place, into a
cavity, articulations, pushes), which also owns that kind's constants: patch them there.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from . import skills  # noqa: F401  (re-exported)
from .affordances import handle_grasp  # noqa: F401  (re-exported)
from .cavity import Cavity
from .plan import Stage, plan_task
from .scene import Scene
from .skills import OPEN, SkillContext
from .stages.articulation import (  # noqa: F401  (re-exported)
    CLOSE_PITCH,
    DOOR_PUSH_DEPTH,
    DOOR_PUSH_RADII,
    SHUT_MARGIN,
    ArticulationStages,
)
from .stages.base import (  # noqa: F401  (re-exported)
    PUSHER_HALF_WIDTH,
    REST_SPEED,
    REST_WAIT_STEPS,
    TRANSIT_MARGIN,
)
from .stages.cavity import CAVITY_GAP, CavityStages  # noqa: F401  (re-exported)
from .stages.pick_place import (  # noqa: F401  (re-exported)
    APPROACH_SPAN,
    FINGER_TURN_COST,
    FINGER_TURNS,
    GRASP_CLEARANCE,
    GRASP_TOLERANCE,
    LEVEL_DRAG,
    PICK_REACH,
    PLACE_GAP,
    RIM_TURNS,
    SLIDE_HOVER,
    TILTS,
    PickPlaceStages,
    Place,
)
from .stages.push import HOVER, TOW_LOOKAHEAD, TOW_REACH, PushStages  # noqa: F401  (re-exported)


class ScriptedExpert(PickPlaceStages, CavityStages, ArticulationStages, PushStages):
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
