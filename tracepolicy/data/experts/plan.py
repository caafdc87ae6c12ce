"""BDDL goal -> an ordered list of manipulation stages.

A stage names the predicate it satisfies, the MuJoCo body it moves (`object`) and its target (a BDDL
region/object name, or the articulation state). Only the goal and the scene's names are used, so a new
task with the same predicates on other objects plans without changes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from .scene import Scene

STAGE_KINDS = ("pick_place", "push", "open", "close", "turn_on", "turn_off")
SUPPORTED_PREDICATES = ("on", "in", "open", "close", "turnon", "turnoff")
# Stages that change where things can go run first, stages that shut things last.
_ORDER = {"open": 0, "pick_place": 1, "push": 1, "turn_on": 1, "turn_off": 1, "close": 2}


class UnsupportedGoalError(ValueError):
    """The skill library has no skill for a goal predicate (or its arguments) of a task."""


@dataclass
class Stage:
    kind: str  # one of STAGE_KINDS
    object: str  # MuJoCo body that is manipulated (object body, drawer body, knob body)
    target: str  # BDDL region/object for placements, the articulated region/fixture otherwise
    bddl_object: str = ""  # the BDDL name behind `object`
    joint: str = ""  # articulation joint for open/close/turn stages
    predicate: list[str] = field(default_factory=list)

    def record(self, start: int, end: int) -> dict:
        """The `tracepolicy_stages` entry of this stage."""
        return {
            "kind": self.kind,
            "object": self.object,
            "target": self.target,
            "start": start,
            "end": end,
        }

    def to_dict(self) -> dict:
        return asdict(self)


def _articulation_joints(env, name: str) -> list[str]:
    """Joints that open/turn a region (a drawer's site) or a fixture (a microwave, a stove)."""
    if name in env.object_sites_dict:
        joints = getattr(env.object_sites_dict[name], "joints", None) or []
    else:
        obj = env.get_object(name)
        joints = [j for j in (getattr(obj, "joints", None) or []) if not j.endswith("joint0")]
    return list(joints)


def _articulated_object(env, name: str):
    """The fixture object whose `is_open`/`turn_on` interprets `name`'s joint values."""
    if name in env.object_sites_dict:
        return env.get_object(env.object_sites_dict[name].parent_name)
    return env.get_object(name)


def articulation_is(env, scene: Scene, name: str, state: str) -> bool:
    """Whether the region/fixture `name` is already `open`/`close`/`turnon`/`turnoff`."""
    obj = _articulated_object(env, name)
    values = [scene.joint_qpos(j) for j in _articulation_joints(env, name)]
    if state == "open":
        return any(obj.is_open(q) for q in values)
    if state == "close":
        return all(obj.is_close(q) for q in values)
    if state == "turnon":
        return any(obj.turn_on(q) for q in values)
    return all(obj.turn_off(q) for q in values)


def plan_task(robosuite_env, task_name: str = "", language: str | None = None) -> list[Stage]:
    """Stages that achieve the task's BDDL goal from the env's current state.

    Raises UnsupportedGoalError naming the task and the predicate when a goal is not covered.
    """
    env = robosuite_env
    scene = Scene(env)
    problem = env.parsed_problem
    task = task_name or problem.get("problem_name", "?")
    words = language.split() if language else list(problem.get("language_instruction", []))
    names = set(env.objects_dict) | set(env.fixtures_dict) | set(env.object_sites_dict)

    def unsupported(pred, why):
        raise UnsupportedGoalError(
            f"task {task!r}: goal predicate {pred} is not supported by the scripted expert ({why}); "
            f"supported predicates: {', '.join(SUPPORTED_PREDICATES)}"
        )

    stages: list[Stage] = []
    for pred in problem["goal_state"]:
        op = pred[0].lower()
        args = pred[1:]
        if op not in SUPPORTED_PREDICATES:
            unsupported(pred, f"no skill for {op!r}")
        for a in args:
            if a not in names:
                unsupported(
                    pred, f"{a!r} is neither an object, a fixture nor a region of the scene"
                )
        if op in ("on", "in"):
            if len(args) != 2:
                unsupported(pred, "expected two arguments")
            obj, target = args
            if obj not in env.objects_dict:
                unsupported(pred, f"{obj!r} is not a movable object")
            # Putting something into a closed drawer needs the drawer opened first.
            into_articulated = (
                op == "in" and target in env.object_sites_dict and _articulation_joints(env, target)
            )
            if into_articulated and not articulation_is(env, scene, target, "open"):
                stages.append(_articulation_stage(env, scene, "open", target, pred))
            kind = "push" if op == "on" and "push" in words else "pick_place"
            stages.append(
                Stage(kind, scene.object_body(obj), target, bddl_object=obj, predicate=list(pred))
            )
        else:
            if len(args) != 1:
                unsupported(pred, "expected one argument")
            if not _articulation_joints(env, args[0]):
                unsupported(pred, f"{args[0]!r} has no joint to open or turn")
            kind = {"open": "open", "close": "close", "turnon": "turn_on", "turnoff": "turn_off"}[
                op
            ]
            stages.append(_articulation_stage(env, scene, kind, args[0], pred))
    stages.sort(key=lambda s: _ORDER[s.kind])  # stable: keeps the BDDL order within a kind
    return stages


def _articulation_stage(env, scene: Scene, kind: str, name: str, pred) -> Stage:
    joint = _articulation_joints(env, name)[0]
    return Stage(
        kind, scene.joint_body(joint), name, bddl_object=name, joint=joint, predicate=list(pred)
    )
