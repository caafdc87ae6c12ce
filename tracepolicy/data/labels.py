"""Ground-truth trace labels for HDF5 demos (ours and upstream) by replaying their ``states``.

For every step t the label is the trace a planner queried at step q(t) would give: the path of the
object manipulated in the stage containing q(t), from q(t) to the end of that stage, projected into
the upright agentview image, smoothed and resampled to 8 points (``tracepolicy.traces.make_trace``)
and normalised by the image size. One physics replay per demo (set state + forward, no rendering)
gives every body's position at every step; all steps are projected at once.

Stages come from a demo's ``tracepolicy_stages`` attribute (our generator; ``start`` inclusive,
``end`` exclusive) or, for upstream demos, from object motion and gripper contact
(``detect_stages``). The tracked point of an object is its centre of mass; of an articulated part
(drawer, door, knob) the geom leading its motion (a drawer's front). Fallback: when the part's
centre barely moves over its stage (a knob turns in place), the trace is the gripper's path to and
through the contact instead (up to the last step the fingers touch the part), and ``fallback`` is
set for those steps.

Replays use the task's ``LiberoEnv`` reset to the demo's ``init_state_id`` (0 if absent), or to its
sampled layout (``tracepolicy_layout_seed``), with the fixture poses of the demo's ``model_file`` (the fixture layout is a model parameter, not part of
``states``; upstream files record theirs only there): ``reset_to_demo``.

Data without simulator states (LeRobot sets) is labelled from the gripper alone
(``label_gripper_path``: grasp to release, the object taken to follow the fingers).

Output: the sidecar ``{task}_demo.traces.hdf5`` (``tracepolicy.data.sidecar``), written through its
``.partial`` file that keeps finished demos, so an interrupted run resumes and the final file
appears atomically.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracepolicy.data.sidecar import (
    CAMERA,
    DEFAULT_REQUERY_EVERY,
    DemoLabels,
    LabelError,
    Stage,
    file_attrs,
    file_resolution,
    is_complete,
    is_current,
    partial_path,
    query_steps,
    stages_from_attr,
    task_of_file,
    write_group,
    writer,
)
from tracepolicy.traces import N_POINTS, depth_at_point, make_trace, normalize

# A stage whose object's centre travels less than this (metres, path length) "barely moves": a
# knob turning in place (its geoms sweep an arc, their centre stays) but not a drawer or a door.
MIN_OBJECT_TRAVEL_M = 0.02
# Upstream stage detection: a body moving faster than this (m per step) is in motion ...
MOTION_SPEED_M = 0.001
# ... and a motion or contact run survives gaps this short (steps).
MOTION_GAP_STEPS = 10
CONTACT_MIN_STEPS = 3
GRIP_SITE = "gripper0_grip_site"
# Stages whose goal is a place (their target's mask is the goal region); for the others (open,
# close, turn) the goal is the part's own pose at the end of its path.
PLACEMENT_KINDS = ("pick_place", "push", "move")
_ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_")
_MOVABLE_JOINTS = (0, 2, 3)  # mjJNT_FREE, mjJNT_SLIDE, mjJNT_HINGE


# ---------------------------------------------------------------- stages


def stage_of_steps(stages: list[Stage], num_steps: int) -> np.ndarray:
    """Stage index of every step; steps between stages belong to the next stage, steps after the
    last stage to the last one (the robot retreats; the object stays where it was put)."""
    ids = np.empty(num_steps, np.int32)
    prev_end = 0
    for i, st in enumerate(stages):
        ids[prev_end : st.end] = i
        prev_end = st.end
    ids[prev_end:] = len(stages) - 1
    return ids


# ---------------------------------------------------------------- bodies of a LIBERO scene


def _body_name(model, b: int) -> str:
    import mujoco

    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"


def movable_bodies(model) -> list[int]:
    """Bodies that can be manipulated: objects with a free joint and articulated fixture parts."""
    out = []
    for b in range(1, model.nbody):
        name = _body_name(model, b)
        if name.startswith(_ROBOT_PREFIXES) or model.body_jntnum[b] == 0:
            continue
        adr = model.body_jntadr[b]
        types = model.jnt_type[adr : adr + model.body_jntnum[b]]
        if any(int(t) in _MOVABLE_JOINTS for t in types):
            out.append(b)
    return out


def resolve_body(model, name: str) -> int:
    """Body id for a stage's ``object``/``target``: a body name, a LIBERO object or fixture name
    (``x`` -> ``x_main``), or a fixture region: ``wooden_cabinet_1_top_region`` is the top drawer
    when exactly one moving part of the fixture has that word, else the fixture itself."""
    names = {_body_name(model, b): b for b in range(model.nbody)}
    for cand in (name, f"{name}_main"):
        if cand in names:
            return names[cand]
    fixtures = sorted((n.removesuffix("_main") for n in names if n.endswith("_main")), key=len)
    for fixture in reversed(fixtures):  # longest fixture name that prefixes the region name
        if not name.startswith(fixture + "_"):
            continue
        word = name[len(fixture) + 1 :].removesuffix("_region")
        parts = [b for b in movable_bodies(model) if _body_name(model, b).startswith(fixture)]
        hits = [b for b in parts if _body_name(model, b).endswith("_" + word)]
        return hits[0] if len(hits) == 1 else names[f"{fixture}_main"]
    known = sorted(n for n in names if n.endswith("_main"))
    raise LabelError(
        f"unknown body {name!r} in this scene (objects and fixtures: {', '.join(known)})"
    )


def subtree_geoms(model, body: int) -> np.ndarray:
    """Geom ids of a body and all bodies below it (what its segmentation mask is made of)."""
    bodies = {body}
    for b in range(body + 1, model.nbody):
        if model.body_parentid[b] in bodies:
            bodies.add(b)
    return np.flatnonzero(np.isin(model.geom_bodyid, list(bodies)))


# ---------------------------------------------------------------- replay


@dataclass
class Track:
    """Privileged quantities of one demo, from one physics replay of its ``states``."""

    bodies: list[int]  # movable body ids
    names: list[str]
    point: np.ndarray  # (T, B, 3) the tracked point of each movable body (see replay_track)
    centroid: np.ndarray  # (T, B, 3) centre of each body: does it move, or turn in place?
    grip: np.ndarray  # (T, 3) gripper site (between the fingertips)
    contact: np.ndarray  # (T, B) bool: a gripper geom touches the body (or a body below it)

    def index(self, body: int) -> int:
        try:
            return self.bodies.index(body)
        except ValueError:
            raise LabelError(
                f"body {body} is not a movable body of this scene ({self.names})"
            ) from None


def replay_track(sim, states: np.ndarray, camera_pos=None) -> Track:
    """Set each row of ``states`` and run forward kinematics; record bodies, gripper and contacts.

    The tracked point of a free object is its centre of mass (inside the object, so on its
    image). An articulated part's mass sits at its joint (a drawer's origin is at the cabinet's
    base), so it is tracked by one of its own geoms: the one leading in the direction the part
    moves over the demo (a drawer's handle side), or, for a part that does not move, the one
    nearest ``camera_pos``."""
    import mujoco

    model, data = sim.model._model, sim.data._data
    states = np.asarray(states, dtype=np.float64)
    expected = sim.get_state().flatten().shape[0]
    if states.ndim != 2 or states.shape[1] != expected:
        raise LabelError(
            f"states has shape {states.shape}; this task's scene expects (T, {expected}) "
            "(a demo of another task, or another LIBERO version?)"
        )
    bodies = movable_bodies(model)
    owner = np.full(model.nbody, -1)  # body -> index of the movable body it belongs to
    for i, b in enumerate(bodies):
        owner[b] = i
    for b in range(1, model.nbody):
        if owner[b] < 0 and owner[model.body_parentid[b]] >= 0:
            owner[b] = owner[model.body_parentid[b]]
    geom_owner = owner[model.geom_bodyid]
    gripper_geom = np.array(
        [_body_name(model, b).startswith("gripper0_") for b in model.geom_bodyid], dtype=bool
    )
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
    if site < 0:
        raise LabelError(f"this scene has no site {GRIP_SITE!r}")
    # Articulated parts: every geom's world position at every step, to pick one afterwards.
    part_geoms = {
        i: np.flatnonzero(model.geom_bodyid == b)
        for i, b in enumerate(bodies)
        if int(model.jnt_type[model.body_jntadr[b]]) != 0 and (model.geom_bodyid == b).any()
    }
    T = len(states)
    point = np.empty((T, len(bodies), 3))
    part_pos = {i: np.empty((T, len(g), 3)) for i, g in part_geoms.items()}
    grip = np.empty((T, 3))
    contact = np.zeros((T, len(bodies)), bool)
    for t in range(T):
        sim.set_state_from_flattened(states[t])
        sim.forward()
        point[t] = data.subtree_com[bodies]
        for i, geoms in part_geoms.items():
            part_pos[i][t] = data.geom_xpos[geoms]
        grip[t] = data.site_xpos[site]
        if data.ncon:
            g = data.contact.geom[: data.ncon]
            for a, b in ((0, 1), (1, 0)):
                hit = gripper_geom[g[:, a]] & (geom_owner[g[:, b]] >= 0)
                contact[t, geom_owner[g[hit, b]]] = True
    centroid = point.copy()
    for i, pos in part_pos.items():
        point[:, i] = pos[:, _leading_geom(pos, camera_pos)]
        centroid[:, i] = pos.mean(axis=1)
    names = [_body_name(model, b) for b in bodies]
    return Track(bodies, names, point, centroid, grip, contact)


def _leading_geom(pos: np.ndarray, camera_pos) -> int:
    """Index of the geom (pos: (T, G, 3)) that leads the part's motion, else nearest the camera."""
    move = (pos[-1] - pos[0]).mean(axis=0)
    if np.linalg.norm(move) > 1e-3:
        return int(np.argmax(pos[0] @ (move / np.linalg.norm(move))))
    if camera_pos is None:
        return 0
    return int(np.argmin(np.linalg.norm(pos[0] - np.asarray(camera_pos), axis=1)))


def fixture_poses(model_xml: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{body: (pos, quat)} of the fixed bodies placed in the world (fixtures: cabinets, stoves,
    ...) in a demo's ``model_file`` XML; empty when the XML has none (or is no MJCF)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(model_xml)
    except ET.ParseError:
        return {}
    out = {}
    for body in root.findall("./worldbody/body"):
        name = body.get("name")
        if not name or body.find("joint") is not None or body.find("freejoint") is not None:
            continue
        pos = np.array(body.get("pos", "0 0 0").split(), dtype=np.float64)
        quat = np.array(body.get("quat", "1 0 0 0").split(), dtype=np.float64)
        if pos.shape == (3,) and quat.shape == (4,):
            out[name] = (pos, quat)
    return out


def reset_to_demo(env, demo_attrs: dict) -> int:
    """Reset ``env`` for replaying a demo's ``states``: to its ``init_state_id`` (0 if absent) or
    its sampled layout (``tracepolicy_layout_seed``), then the fixture poses of its ``model_file`` (LIBERO places fixtures at random at every reset
    and keeps them in the model, not in ``states``: a replay in another layout is off by
    millimetres on drawers and knobs). Returns how many fixture poses were taken from the file."""
    import mujoco

    if demo_attrs.get("tracepolicy_layout") == "sampled":
        env.reset(options={"layout_seed": int(demo_attrs["tracepolicy_layout_seed"])})
    else:
        env.reset(options={"init_state_id": int(demo_attrs.get("init_state_id", 0))})
    model_xml = demo_attrs.get("model_file")
    if isinstance(model_xml, bytes):
        model_xml = model_xml.decode()
    if not model_xml:
        return 0
    model = env.sim.model._model
    poses = fixture_poses(str(model_xml))
    n = 0
    for name, (pos, quat) in poses.items():
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if b > 0 and model.body_parentid[b] == 0 and model.body_jntnum[b] == 0:
            model.body_pos[b], model.body_quat[b] = pos, quat / np.linalg.norm(quat)
            n += 1
    env.sim.forward()
    return n


# ---------------------------------------------------------------- upstream stage detection


def _runs(mask: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """(start, end) inclusive runs of True, joining runs separated by at most ``max_gap`` False."""
    idx = np.flatnonzero(mask)
    if not len(idx):
        return []
    breaks = np.flatnonzero(np.diff(idx) > max_gap + 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def first_contact_step(track: Track) -> int:
    """First step of the first gripper contact run (``CONTACT_MIN_STEPS`` long) on any movable
    body; the demo's length when the gripper never touches one."""
    starts = [
        r[0]
        for b in range(track.contact.shape[1])
        for r in _runs(track.contact[:, b], 2)
        if r[1] - r[0] + 1 >= CONTACT_MIN_STEPS
    ]
    return min(starts, default=len(track.contact))


def detect_stages(track: Track) -> list[Stage]:
    """Stages of a demo without expert metadata, from object motion and gripper contact.

    Motion before the gripper's first contact is settling (objects of an upstream init state
    dropping onto the table) and is ignored. A motion event is a run of steps in which a movable
    body moves (> 1 mm/step) and travels at least ``MIN_OBJECT_TRAVEL_M``; a touch event is a
    contact run on a body that does not travel (a button). Where events of different bodies overlap, the one the gripper touches wins, then
    the one that travels further (a bowl carried onto a plate nudges the plate). Stage k ends where
    its event ends; the last stage runs to the end of the demo.
    """
    T, B = track.contact.shape
    speed = np.zeros((T, B))
    speed[1:] = np.linalg.norm(np.diff(track.centroid, axis=0), axis=2)
    total_speed = speed.sum(axis=0)
    # Upstream init states hold objects a few cm in the air: until the gripper first touches
    # something, whatever moves is falling onto the table (settling), not being manipulated.
    # (A demo whose gripper never touches anything gives no such boundary: motion alone decides.)
    first_touch = first_contact_step(track)
    if first_touch < T:
        speed[:first_touch] = 0.0
    events = []  # (start, end, body index, travel, touched)
    for b in range(B):
        contact_runs = [
            r for r in _runs(track.contact[:, b], 2) if r[1] - r[0] + 1 >= CONTACT_MIN_STEPS
        ]
        moving = _runs(speed[:, b] > MOTION_SPEED_M, MOTION_GAP_STEPS)
        covered = np.zeros(T, bool)
        for s, e in moving:
            travel = speed[s : e + 1, b].sum()
            if travel < MIN_OBJECT_TRAVEL_M:
                continue
            touch = [r for r in contact_runs if r[0] <= e and r[1] >= s]
            # The stage starts when the gripper first touches the object (the grasp).
            s2 = min([s] + [r[0] for r in touch])
            events.append((s2, e, b, travel, bool(touch)))
            covered[s2 : e + 1] = True
        for s, e in contact_runs:
            if not covered[s : e + 1].any():
                events.append((s, e, b, speed[s : e + 1, b].sum(), True))
    # Greedy: keep the strongest event, drop every event overlapping it, repeat.
    kept = []
    for ev in sorted(events, key=lambda ev: (ev[4], ev[3]), reverse=True):
        if all(ev[1] < k[0] or ev[0] > k[1] for k in kept):
            kept.append(ev)
    kept.sort()
    # Close events of one body are one stage (a drawer pulled, let go, pulled again at once); a
    # later bump of the same body while reaching for the next object stays apart.
    merged = []
    for ev in kept:
        if merged and merged[-1][2] == ev[2] and ev[0] - merged[-1][1] <= 2 * MOTION_GAP_STEPS:
            last = merged[-1]
            merged[-1] = (last[0], ev[1], ev[2], last[3] + ev[3], last[4] or ev[4])
        else:
            merged.append(ev)
    kept = merged
    if not kept:
        # Nothing moved and nothing was touched: one stage on whatever moved most.
        b = int(np.argmax(total_speed))
        kept = [(0, T - 1, b, 0.0, False)]
    stages = []
    for s, e, b, travel, _touched in kept:
        kind = "move" if travel >= MIN_OBJECT_TRAVEL_M else "touch"
        stages.append(Stage(kind, track.names[b], None, int(s), int(e) + 1))
    stages[-1].end = T
    return stages


# ---------------------------------------------------------------- labels


def label_track(
    track: Track,
    camera,
    stages: list[Stage],
    stage_bodies: list[int],
    requery_every: int = DEFAULT_REQUERY_EVERY,
) -> DemoLabels:
    """Labels from a replayed track. ``camera`` is a ``CameraModel`` (``.project``, height, width);
    ``stage_bodies`` the body id manipulated in each stage."""
    if requery_every < 1:
        raise ValueError(f"requery_every must be >= 1, got {requery_every}")
    T = len(track.grip)
    size = (camera.height, camera.width)
    # Project everything once: (T, B, 3) -> (T, B, 2) pixels, and the gripper (T, 2).
    point_xy = camera.project(track.point.reshape(-1, 3)).xy.reshape(T, -1, 2)
    grip_xy = camera.project(track.grip).xy
    stage_ids = stage_of_steps(stages, T)
    cols = [track.index(b) for b in stage_bodies]
    travel = [
        np.linalg.norm(np.diff(track.centroid[st.start : st.end, c], axis=0), axis=1).sum()
        for st, c in zip(stages, cols, strict=True)
    ]
    barely = [tr < MIN_OBJECT_TRAVEL_M for tr in travel]

    cache: dict[int, tuple[np.ndarray, bool]] = {}
    paths: dict[int, tuple[np.ndarray, bool]] = {}

    def trace_at(q: int) -> tuple[np.ndarray, bool]:
        if q not in cache:
            s = stage_ids[q]
            st, c = stages[s], cols[s]
            stop = max(st.end, q + 1)  # steps after the last stage: the object where it ended
            if barely[s]:
                # Gripper to and through the contact: up to the last touch of the part, if any.
                touch = np.flatnonzero(track.contact[q:stop, c])
                end = q + int(touch[-1]) if len(touch) else stop - 1
                path = grip_xy[q : end + 1]
            else:
                path = point_xy[q:stop, c]
            paths[q] = (path, barely[s])
            cache[q] = (normalize(make_trace(path, N_POINTS), size), barely[s])
        return cache[q]

    out = {}
    for tag, k in (("requery", requery_every), ("once", None)):
        q = query_steps(T, k)
        traces = np.empty((T, N_POINTS, 2), np.float32)
        fb = np.zeros(T, bool)
        for qs in np.unique(q):
            tr, f = trace_at(int(qs))
            traces[q == qs] = tr
            fb[q == qs] = f
        out[tag] = (traces, q.astype(np.int32), fb)
    rest_px = {}
    for s in range(len(stages)):
        last = s
        while last + 1 < len(stages) and cols[last + 1] == cols[s]:
            last += 1
        rest_px[s] = point_xy[min(stages[last].end, T) - 1, cols[s]]
    return DemoLabels(
        trace_requery=out["requery"][0],
        query_step_requery=out["requery"][1],
        trace_once=out["once"][0],
        query_step_once=out["once"][1],
        stage_id=stage_ids,
        fallback=out["requery"][2],
        fallback_once=out["once"][2],
        stages=stages,
        query_paths=paths,
        rest_px=rest_px,
    )


def grasp_runs(grip: np.ndarray, closed: np.ndarray) -> list[tuple[int, int]]:
    """(grasp, release) half-open step ranges in which the gripper is commanded closed (runs
    split by at most 2 open steps are one) and the grip point travels at least
    ``MIN_OBJECT_TRAVEL_M``: a grasp that carries nothing (a miss, then a regrasp) stays put."""
    out = []
    for s, e in _runs(np.asarray(closed, bool), 2):
        travel = np.linalg.norm(np.diff(grip[s : e + 1], axis=0), axis=1).sum()
        if e - s + 1 >= CONTACT_MIN_STEPS and travel >= MIN_OBJECT_TRAVEL_M:
            out.append((s, e + 1))
    return out


def label_gripper_path(
    grip: np.ndarray,
    closed: np.ndarray,
    camera,
    requery_every: int = DEFAULT_REQUERY_EVERY,
) -> DemoLabels:
    """Labels from the gripper alone (no simulator states): each grasp-to-release run is a stage
    whose object rests where the fingers close on it, follows them, and rests where they open.
    ``grip`` (T, 3) world positions of the grip point (robosuite's ``robot0_eef_pos``),
    ``closed`` (T,) the gripper command (LIBERO: action[6] > 0). The same schedule as
    ``label_demo``; the tracked point is the grip point, not the object's centre, so the trace
    is offset by where the object was held (and wrong where the object does not follow the
    fingers: pushes, knobs, doors). Without any grasp that carries something the trace is the
    gripper's path (``fallback`` set)."""
    grip = np.asarray(grip, dtype=np.float64)
    T = len(grip)
    grasps = grasp_runs(grip, closed)
    runs = grasps or [(0, T)]
    steps = np.arange(T)
    # One stand-in body per grasp: at rest, then carried, then at rest again.
    point = np.stack([grip[np.clip(steps, s, e - 1)] for s, e in runs], axis=1)
    contact = np.stack([(steps >= s) & (steps < e) for s, e in runs], axis=1)
    names = [f"grasp_{k}" for k in range(len(runs))]
    track = Track(list(range(len(runs))), names, point, point, grip, contact)
    stages = [Stage("grasp", n, None, s, e) for n, (s, e) in zip(names, runs, strict=True)]
    stages[-1].end = T
    labels = label_track(track, camera, stages, track.bodies, requery_every)
    if not grasps:
        labels.fallback[:] = labels.fallback_once[:] = True
        labels.stages[0].kind = "no_grasp"
    return labels


def label_demo(
    sim,
    camera,
    states: np.ndarray,
    stages: list[Stage] | None = None,
    requery_every: int = DEFAULT_REQUERY_EVERY,
    goal_targets: dict[str, str] | None = None,
) -> DemoLabels:
    """Replay ``states`` in ``sim`` and label every step. Without ``stages`` (upstream demos) they
    are detected; ``goal_targets`` (object body -> goal target name) then fills in their targets."""
    track = replay_track(sim, states, camera_pos=camera.camera_to_world[:3, 3])
    model = sim.model._model
    if stages is None:
        stages = detect_stages(track)
        for st in stages:
            st.target = (goal_targets or {}).get(st.object)
    return label_track(track, camera, stages, stage_bodies(model, stages, track), requery_every)


def stage_bodies(model, stages: list[Stage], track: Track) -> list[int]:
    """The tracked body each stage's object names. A stage may name a fixture whose moving part is
    a movable child (e.g. its drawer): that part is the one followed."""
    return [_movable_owner(model, resolve_body(model, st.object), track) for st in stages]


def _movable_owner(model, body: int, track: Track) -> int:
    if body in track.bodies:
        return body
    b = body
    while b > 0:
        b = int(model.body_parentid[b])
        if b in track.bodies:
            return b
    kids = [m for m in track.bodies if _is_below(model, m, body)]
    if len(kids) == 1:
        return kids[0]
    raise LabelError(
        f"body {_body_name(model, body)!r} neither moves nor holds exactly one moving part "
        f"(movable bodies: {track.names})"
    )


def _is_below(model, b: int, ancestor: int) -> bool:
    while b > 0:
        if b == ancestor:
            return True
        b = int(model.body_parentid[b])
    return False


def goal_targets_from_problem(robosuite_env, model) -> dict[str, str]:
    """Map the body each binary BDDL goal predicate moves (On/In x y) to its target ``y``."""
    out = {}
    for pred in getattr(robosuite_env, "parsed_problem", {}).get("goal_state", []):
        if len(pred) == 3:
            try:
                out[_body_name(model, resolve_body(model, pred[1]))] = pred[2]
            except LabelError:
                continue
    return out


# ---------------------------------------------------------------- checks that can fail


CHECK_NAMES = ("arc_length", "start_on_object", "end_on_goal", "stage_length", "end_at_rest")
# A stage shorter than this (steps; 0.5 s at 20 Hz) is no manipulation: a grasp, carry and
# release take dozens of steps. Settling mistaken for a stage is a few steps long.
MIN_STAGE_STEPS = 10


@dataclass
class LabelCheck:
    """One check of one query's trace; ``passed`` is None when the check does not apply."""

    demo: str
    query_step: int
    name: str  # one of CHECK_NAMES
    passed: bool | None
    detail: str


def check_arc_length(path_px: np.ndarray, trace_norm: np.ndarray, size, rtol: float = 0.02):
    """The trace advances along the smoothed path and its points are equally spaced along it."""
    from tracepolicy.traces import (
        arc_length_gaps_along,
        cumulative_arc_length,
        denormalize,
        is_arc_length_ordered,
        smooth_path,
    )

    curve = smooth_path(path_px)
    total = cumulative_arc_length(curve)[-1]
    trace_px = denormalize(trace_norm, size)
    if total < 0.5:  # sub-pixel jitter: nothing to order, the trace must sit on the point
        ok = bool(np.allclose(trace_px, curve[0], atol=0.5))
        return ok, "static path: all points on the start" if ok else "static path, moving trace"
    ordered = is_arc_length_ordered(trace_px, curve)
    gaps = arc_length_gaps_along(trace_px, curve)
    spread = float(np.abs(gaps - total / (len(trace_px) - 1)).max() / total)
    ok = ordered and spread <= rtol
    return ok, f"ordered={ordered}, gap error {spread:.3%} of the path length {total:.1f} px"


def point_on_mask(point_px, mask: np.ndarray, tol_px: float) -> tuple[bool, float]:
    """Is a continuous pixel point within ``tol_px`` of a mask pixel? Returns (ok, distance)."""
    from scipy.ndimage import distance_transform_edt

    if not mask.any():
        return False, float("inf")
    h, w = mask.shape
    col, row = int(np.floor(point_px[0])), int(np.floor(point_px[1]))
    if not (0 <= col < w and 0 <= row < h):
        return False, float("inf")
    dist = float(distance_transform_edt(~mask)[row, col])
    return dist <= tol_px, dist


def convex_hull_mask(mask: np.ndarray) -> np.ndarray:
    """The mask filled to the convex hull of its pixel centres."""
    from scipy.spatial import Delaunay, QhullError

    rows, cols = np.nonzero(mask)
    if len(rows) < 3:
        return mask
    try:
        hull = Delaunay(np.stack([cols, rows], axis=1))
    except QhullError:  # all pixels on a line
        return mask
    gr, gc = np.mgrid[: mask.shape[0], : mask.shape[1]]
    inside = hull.find_simplex(np.stack([gc.ravel(), gr.ravel()], axis=1)) >= 0
    return mask | inside.reshape(mask.shape)


def body_mask(env, geoms: np.ndarray, camera: str = CAMERA) -> np.ndarray:
    """Visible pixels of the given geoms in the env's current state (upright)."""
    import mujoco

    seg = env.render_segmentation(camera)
    return (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], geoms)


def check_demo(
    env,
    states: np.ndarray,
    labels: DemoLabels,
    demo: str = "demo",
    tol_px: float = 2.0,
    camera: str = CAMERA,
) -> list[LabelCheck]:
    """Checks of a demo's labels, rendered with ``env`` (reset to the demo's init state):
    arc-length order and spacing for every query; the first point on the manipulated object's
    mask and the last point on the goal region for the first query of each stage (later queries
    can have the object hidden in the gripper). The goal region is the stage target's mask in the
    query frame, or, without a target (open a drawer, turn a knob), the part's mask where its path
    ends. Also per stage: at least ``MIN_STAGE_STEPS`` long, and the first query's trace ending
    within ``2 * tol_px`` of where the stage's object comes to rest (``DemoLabels.rest_px``; not
    for gripper-path fallbacks). Leaves ``env`` in the state of the last checked step."""
    model = env.sim.model._model
    cam = env.camera_model(camera)
    size = (cam.height, cam.width)
    out = []
    for s, st in enumerate(labels.stages):
        n = st.end - st.start
        ok = n >= MIN_STAGE_STEPS
        detail = f"stage {s} ({st.object}) spans {n} steps [{st.start}, {st.end})"
        out.append(LabelCheck(demo, st.start, "stage_length", ok, detail))
    for q, (path, _) in sorted(labels.query_paths.items()):
        ok, detail = check_arc_length(path, labels.trace_requery[q], size)
        out.append(LabelCheck(demo, q, "arc_length", ok, detail))
    gripper = np.flatnonzero(
        [_body_name(model, b).startswith("gripper0_") for b in model.geom_bodyid]
    )
    firsts = {}
    for q in sorted(labels.query_paths):
        firsts.setdefault(int(labels.stage_id[q]), q)
    for s, q in sorted(firsts.items()):
        stage = labels.stages[s]
        trace_px = labels.trace_requery[q] * np.array([cam.width, cam.height])
        path, fallback = labels.query_paths[q]
        part = resolve_body(model, stage.object)
        env.sim.set_state_from_flattened(states[q])
        env.sim.forward()
        if fallback:
            out.append(LabelCheck(demo, q, "end_at_rest", None, "gripper path (fallback)"))
        else:
            dist = float(np.linalg.norm(trace_px[-1] - labels.rest_px[s]))
            ok = dist <= 2 * tol_px
            detail = f"{dist:.1f} px from where {stage.object} comes to rest"
            out.append(LabelCheck(demo, q, "end_at_rest", ok, detail))
        start_geoms = gripper if fallback else subtree_geoms(model, part)
        start_mask = body_mask(env, start_geoms, camera)
        if fallback:  # the grip point sits between the open fingers: the gripper's hull counts
            start_mask = convex_hull_mask(start_mask)
        ok, dist = point_on_mask(trace_px[0], start_mask, tol_px)
        what = "gripper" if fallback else stage.object
        out.append(LabelCheck(demo, q, "start_on_object", ok, f"{dist:.1f} px from {what}"))
        if stage.target and stage.kind in PLACEMENT_KINDS:
            try:
                goal = resolve_body(model, stage.target)
            except LabelError as e:
                out.append(LabelCheck(demo, q, "end_on_goal", None, str(e)))
                continue
            mask = body_mask(env, subtree_geoms(model, goal), camera)
            what = stage.target
        else:
            end = q + len(path) - 1
            env.sim.set_state_from_flattened(states[end])
            env.sim.forward()
            mask = body_mask(env, subtree_geoms(model, part), camera)
            what = f"{stage.object} at step {end}"
        ok, dist = point_on_mask(trace_px[-1], mask, tol_px)
        out.append(LabelCheck(demo, q, "end_on_goal", ok, f"{dist:.1f} px from {what}"))
    return out


# ---------------------------------------------------------------- files


def first_point_depths(env, states: np.ndarray, labels: DemoLabels) -> None:
    """Fill ``labels.depth_requery`` / ``depth_once``: at each query step q, the agentview depth
    rendered from ``states[q]`` at the first point of the trace made there (``depth_at_point``), so
    a trace lifted to 3-D in training is lifted as the live one is (one depth render per query)."""
    rendered: dict[int, np.ndarray] = {}
    out = []
    for traces, q in (
        (labels.trace_requery, labels.query_step_requery),
        (labels.trace_once, labels.query_step_once),
    ):
        depth = np.full(len(q), np.nan, np.float32)
        for qs in np.unique(q):
            rows = np.flatnonzero(q == qs)
            first = traces[rows[0], 0]
            if not np.isfinite(first).all():
                continue
            if int(qs) not in rendered:
                env.sim.set_state_from_flattened(states[int(qs)])
                env.sim.forward()
                rendered[int(qs)] = env.render_depth(CAMERA)
            depth[rows] = depth_at_point(rendered[int(qs)], first)
        out.append(depth)
    labels.depth_requery, labels.depth_once = out


def label_file(
    demo_path,
    sidecar=None,
    requery_every: int = DEFAULT_REQUERY_EVERY,
    force: bool = False,
    check: bool = False,
    progress: bool = True,
    tol_px: float = 2.0,
    env=None,
    depth: bool = False,
) -> tuple[Path, list[LabelCheck]]:
    """Label every demo of one HDF5 file into its sidecar; skips a sidecar that is up to date and
    resumes an interrupted run. With ``check``, runs ``check_demo`` on every demo (renders).
    ``env``: a ``LiberoEnv`` of the file's task at its resolution to reuse (else one is built).
    ``depth``: also render each trace's first-point depth (``first_point_depths``; what
    policy.trace_frame=gripper3d needs)."""
    from tqdm import tqdm

    from tracepolicy.data.hdf5 import ATTR_STAGES, DemoFileReader
    from tracepolicy.envs.libero import LiberoEnv
    from tracepolicy.paths import trace_sidecar

    demo_path = Path(demo_path)
    sidecar = Path(sidecar) if sidecar else trace_sidecar(demo_path)
    if sidecar.resolve() == demo_path.resolve():
        raise LabelError(f"{demo_path}: the sidecar must not be the demo file itself")
    if not force and not check and is_current(demo_path, sidecar, requery_every, depth):
        return sidecar, []
    checks: list[LabelCheck] = []
    with DemoFileReader(demo_path) as reader:
        suite, task_id = task_of_file(reader.data_attrs, demo_path)
        resolution = file_resolution(reader, demo_path)
        attrs = file_attrs(demo_path, requery_every, resolution, suite, task_id, depth)
        if force:
            partial_path(sidecar).unlink(missing_ok=True)
        own_env = env is None
        if own_env:
            env = LiberoEnv(
                suite, task_id, cameras=(CAMERA,), resolution=resolution, render_profile="fast"
            )
        elif (env.spec_task.suite, env.spec_task.task_id, (env.height, env.width)) != (
            suite,
            task_id,
            tuple(resolution),
        ):
            raise LabelError(
                f"{demo_path}: needs an env of {suite} task {task_id} at {resolution}, got "
                f"{env.spec_task.suite} task {env.spec_task.task_id} at {(env.height, env.width)}"
            )
        try:
            goal_targets = goal_targets_from_problem(env.robosuite_env, env.sim.model._model)
            # resume: the complete groups of an interrupted run with these attrs are kept
            with writer(sidecar, attrs, resume=True) as f:
                todo = [k for k in reader.demo_keys if check or not is_complete(f, k)]
                for key in tqdm(todo, desc=f"label {demo_path.name}", disable=not progress):
                    demo_attrs = reader.demo_attrs(key)
                    states = reader._group(key)["states"][()]
                    where = f"{demo_path}: data/{key}"
                    stages = None
                    if ATTR_STAGES in demo_attrs:
                        stages = stages_from_attr(demo_attrs[ATTR_STAGES], len(states), where)
                    reset_to_demo(env, demo_attrs)
                    try:
                        labels = label_demo(
                            env.sim,
                            env.camera_model(CAMERA),
                            states,
                            stages,
                            requery_every,
                            goal_targets,
                        )
                    except LabelError as e:
                        raise LabelError(f"{where}: {e}") from e
                    if check:
                        checks += check_demo(env, states, labels, key, tol_px)
                    if depth:
                        first_point_depths(env, states, labels)
                    write_group(f, key, labels)
                    f.flush()
        finally:
            if own_env:
                env.close()
    return sidecar, checks


# ---------------------------------------------------------------- command line


@dataclass
class LabelConfig:
    """``python -m tracepolicy.data label path=<file or folder> | suite=<suite> ...``"""

    path: str | None = None  # a demo file, or a folder of *_demo.hdf5 files
    suite: str | None = None  # label every demo file of this suite in the cache
    requery_every: int = DEFAULT_REQUERY_EVERY
    force: bool = False  # relabel even when the sidecar is up to date
    check: bool = False  # also run the checks (renders; slower) and print a summary
    tol_px: float = 2.0
    depth: bool = (
        False  # also the first-point depths (one depth render per query; trace_frame=gripper3d)
    )


def demo_files(cfg: LabelConfig) -> list[Path]:
    from tracepolicy.paths import dataset_dir

    if (cfg.path is None) == (cfg.suite is None):
        raise ValueError("give exactly one of path=<demo file or folder> or suite=<suite>")
    root = Path(cfg.path) if cfg.path else dataset_dir(cfg.suite)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise FileNotFoundError(f"no demo file or folder at {root}")
    files = sorted(p for p in root.glob("*_demo.hdf5"))
    if not files:
        raise FileNotFoundError(f"no *_demo.hdf5 files in {root}")
    return files


def summarize_checks(checks: list[LabelCheck]) -> str:
    lines = []
    for name in CHECK_NAMES:
        got = [c for c in checks if c.name == name]
        passed = sum(c.passed is True for c in got)
        skipped = sum(c.passed is None for c in got)
        lines.append(f"{name:16s} {passed}/{len(got) - skipped} passed ({skipped} n/a)")
    lines += [
        f"  FAIL {c.demo} q={c.query_step} {c.name}: {c.detail}"
        for c in checks
        if c.passed is False
    ][:20]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from tracepolicy.data.cli_args import parse_command

    cfg = parse_command("label", LabelConfig, argv)
    if cfg is None:
        return 0
    all_checks = []
    for path in demo_files(cfg):
        sidecar, checks = label_file(
            path, None, cfg.requery_every, cfg.force, cfg.check, True, cfg.tol_px, depth=cfg.depth
        )
        print(f"{path} -> {sidecar}")
        all_checks += checks
    if cfg.check:
        print(summarize_checks(all_checks))
        return 0 if all(c.passed is not False for c in all_checks) else 1
    return 0
