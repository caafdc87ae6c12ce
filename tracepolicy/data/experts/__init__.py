"""Scripted experts for LIBERO: BDDL goal -> stages -> closed-loop skills -> 7-D OSC_POSE actions.

`GENERATOR_VERSION` versions the experts' behaviour: generated demos, coverage runs and the oracle's
cached traces are keyed by it, so bump it whenever a change alters an expert's actions. The other
names load MuJoCo on first use (PEP 562 `__getattr__`), so reading the version costs nothing.
"""

import importlib

GENERATOR_VERSION = "expert-22"

_LAZY = {
    "ScriptedExpert": "expert",
    "STAGE_KINDS": "plan",
    "Stage": "plan",
    "UnsupportedGoalError": "plan",
    "plan_task": "plan",
    "Episode": "rollout",
    "attempt": "rollout",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "GENERATOR_VERSION",
    "STAGE_KINDS",
    "Episode",
    "ScriptedExpert",
    "Stage",
    "UnsupportedGoalError",
    "attempt",
    "plan_task",
]
