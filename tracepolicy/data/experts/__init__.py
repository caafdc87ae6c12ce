"""Scripted experts for LIBERO: BDDL goal -> stages -> closed-loop skills -> 7-D OSC_POSE actions.

`GENERATOR_VERSION` versions the experts' behaviour: generated demos, coverage runs and the oracle's
cached traces are keyed by it, so bump it whenever a change alters an expert's actions. The other
names load MuJoCo on first use (PEP 562 `__getattr__`), so reading the version costs nothing.
"""

from tracepolicy.lazy import lazy_attributes

GENERATOR_VERSION = "expert-22"

_LAZY = {
    "expert": ("ScriptedExpert",),
    "plan": ("STAGE_KINDS", "Stage", "UnsupportedGoalError", "plan_task"),
    "rollout": ("Episode", "attempt"),
}


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)

__all__ = ["GENERATOR_VERSION", *(name for names in _LAZY.values() for name in names)]
