"""Scripted experts for LIBERO: BDDL goal -> stages -> closed-loop skills -> 7-D OSC_POSE actions."""

from .expert import ScriptedExpert
from .plan import STAGE_KINDS, Stage, UnsupportedGoalError, plan_task
from .rollout import Episode, attempt

__all__ = [
    "STAGE_KINDS",
    "Episode",
    "ScriptedExpert",
    "Stage",
    "UnsupportedGoalError",
    "attempt",
    "plan_task",
]
