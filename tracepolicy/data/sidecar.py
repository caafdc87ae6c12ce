"""The trace label sidecar ``{task}_demo.traces.hdf5``: its format, the query-step rule q(t), and
the one writer, reader and validator (layout: docs/ARCHITECTURE.md, "Trace label sidecar").

The labeller (``data/labels.py``), the LeRobot exporter and labeller (``training/lerobot_io.py``),
the training dataset and the learned planner all go through this module; none of them names an
attribute or dataset of the file itself.

Writes go to ``{sidecar}.partial``: a labelling run that stops keeps its finished groups (each
marked ``complete`` last) and resumes from them; the finished file replaces the sidecar atomically
(``tracepolicy.io.commit``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from tracepolicy.data.hdf5 import DemoFileError, DemoFileReader
from tracepolicy.io import commit

LABELLER_VERSION = 2  # 2: settling is no stage; replays use the file's fixture poses
DEFAULT_REQUERY_EVERY = 15
TRACE_POINTS = 8

# File attrs: what the traces are (checked by every reader) ...
CAMERA, IMAGE_CONVENTION, COORDS = "agentview", "upright", "normalized_xy"
FORMAT = {"camera": CAMERA, "image_convention": IMAGE_CONVENTION, "coords": COORDS}
# ... how they were made, and from which file (the up-to-date check).
ATTR_REQUERY_EVERY = "requery_every"
ATTR_LABELLER_VERSION = "labeller_version"
ATTR_RESOLUTION = "resolution"
# Set (True) when the groups also hold the rendered agentview depth at each trace's first point
# (``label depth=true``; what policy.trace_frame=gripper3d trains on).
ATTR_DEPTH = "first_point_depth"
# One group per demo (``demo_i``) or LeRobot episode (``episode_NNNNNN``).
TRACE_REQUERY, QUERY_STEP_REQUERY = "trace_requery", "query_step_requery"
TRACE_ONCE, QUERY_STEP_ONCE = "trace_once", "query_step_once"
STAGE_ID, FALLBACK, FALLBACK_ONCE = "stage_id", "fallback", "fallback_once"
# (T,) float32 metres: agentview depth at the first point of trace_requery[t] / trace_once[t],
# rendered at its query step (``depth_at_point``); NaN where the trace is missing
DEPTH_REQUERY, DEPTH_ONCE = "first_depth_requery", "first_depth_once"
ATTR_STAGES = "stages"  # JSON list of Stage records
ATTR_COMPLETE = "complete"  # written last: a group without it is from an interrupted run


class LabelError(ValueError):
    """A demo that cannot be labelled; the message names the file, demo and what is wrong."""


class SidecarError(DemoFileError):
    """A sidecar that does not follow the layout or the request; the message names file and key."""


# ---------------------------------------------------------------- q(t)


def query_step(t, requery_every: int | None):
    """q(t): the step whose planner query gives the trace at step t (an int or an int array):
    0 with a single query per episode, else (t // K) * K."""
    if requery_every is None:
        return np.zeros_like(t) if isinstance(t, np.ndarray) else 0
    return (t // requery_every) * requery_every


def query_steps(num_steps: int, requery_every: int | None) -> np.ndarray:
    """q(t) for every step t < num_steps, int32."""
    return query_step(np.arange(num_steps, dtype=np.int32), requery_every)


def trace_key(requery_every: int | None) -> str:
    """Which label matches a query schedule: one query at t = 0, or one every K steps."""
    return TRACE_ONCE if requery_every is None else TRACE_REQUERY


def depth_key(requery_every: int | None) -> str:
    """The first-point depth of the trace `trace_key` names."""
    return DEPTH_ONCE if requery_every is None else DEPTH_REQUERY


# ---------------------------------------------------------------- records


@dataclass
class Stage:
    """One stage of a demo: ``object`` (a MuJoCo body) is manipulated over steps ``start <= t < end``
    (half-open, as the expert records it)."""

    kind: str
    object: str
    target: str | None
    start: int
    end: int  # exclusive

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "object": self.object,
            "target": self.target,
            "start": int(self.start),
            "end": int(self.end),
        }


def stages_json(stages: list[Stage]) -> str:
    return json.dumps([s.to_dict() for s in stages])


def stages_from_attr(raw, num_steps: int, where: str = "demo") -> list[Stage]:
    """Parse a stages attribute (JSON string or list of dicts) and check its ranges."""
    if isinstance(raw, bytes):
        raw = raw.decode()
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError as e:
            raise LabelError(f"{where}: tracepolicy_stages is not valid JSON ({e})") from e
    if not isinstance(raw, list) or not raw:
        raise LabelError(f"{where}: tracepolicy_stages must be a non-empty list, got {raw!r}")
    stages = []
    for i, s in enumerate(raw):
        missing = {"kind", "object", "start", "end"} - set(s) if isinstance(s, dict) else {"all"}
        if missing:
            raise LabelError(f"{where}: tracepolicy_stages[{i}] lacks {sorted(missing)}: {s!r}")
        st = Stage(
            str(s["kind"]), str(s["object"]), s.get("target"), int(s["start"]), int(s["end"])
        )
        if not 0 <= st.start < st.end <= num_steps:
            raise LabelError(
                f"{where}: tracepolicy_stages[{i}] has steps [{st.start}, {st.end}); "
                f"expected 0 <= start < end <= {num_steps} (the demo's length)"
            )
        if stages and st.start < stages[-1].end:
            raise LabelError(f"{where}: tracepolicy_stages[{i}] overlaps the stage before it")
        stages.append(st)
    return stages


@dataclass
class DemoLabels:
    """Labels of one demo (a sidecar group) plus what produced each query's trace."""

    trace_requery: np.ndarray  # (T, 8, 2) float32 normalised upright xy
    query_step_requery: np.ndarray  # (T,) int32
    trace_once: np.ndarray  # (T, 8, 2)
    query_step_once: np.ndarray  # (T,)
    stage_id: np.ndarray  # (T,) int32, the stage step t is in
    fallback: np.ndarray  # (T,) bool, trace_requery[t] follows the gripper
    fallback_once: np.ndarray  # (T,) bool, same for trace_once
    stages: list[Stage]
    # (T,) float32 first-point depths of trace_requery / trace_once (``label depth=true``), or None
    depth_requery: np.ndarray | None = None
    depth_once: np.ndarray | None = None
    # query step -> (pixel path the trace was made from, fallback?) for the checks
    query_paths: dict[int, tuple[np.ndarray, bool]] = field(default_factory=dict, repr=False)
    # stage -> pixel position where its object comes to rest: at the end of the last stage of an
    # unbroken run of stages on that object (a stage cut short ends far from it)
    rest_px: dict[int, np.ndarray] = field(default_factory=dict, repr=False)


# ---------------------------------------------------------------- the source file


def task_of_file(data_attrs: dict, path: Path) -> tuple[str, int]:
    """(suite, task id) of a demo file: ours record it; upstream files name their BDDL file."""
    from tracepolicy.envs.libero import SUITES, available_suites, task_names

    if "tracepolicy_suite" in data_attrs and "tracepolicy_task_id" in data_attrs:
        return str(data_attrs["tracepolicy_suite"]), int(data_attrs["tracepolicy_task_id"])
    bddl = str(data_attrs.get("bddl_file_name", ""))
    if not bddl:
        raise LabelError(
            f"{path}: data attrs have neither tracepolicy_suite/tracepolicy_task_id nor "
            "bddl_file_name, so the task is unknown"
        )
    folder, stem = Path(bddl).parent.name, Path(bddl).stem
    # The folder names the suite (a perturbed one too); else the first standard suite with the task.
    for suite in [folder] + [s for s in SUITES if s != folder]:
        if suite in available_suites() and stem in task_names(suite):
            return suite, task_names(suite).index(stem)
    raise LabelError(f"{path}: bddl_file_name {bddl!r} is no task of the LIBERO suites {SUITES}")


def file_resolution(reader, path: Path) -> tuple[int, int]:
    """Label resolution: the file's recorded resolution, else its agentview frames, else 128."""
    res = reader.data_attrs.get("tracepolicy_resolution")
    if isinstance(res, bytes | str):
        try:
            res = json.loads(res)  # write_demo_file JSON-encodes lists
        except json.JSONDecodeError as e:
            raise LabelError(f"{path}: tracepolicy_resolution {res!r} is not [H, W]") from e
    if res is not None:
        res = np.atleast_1d(np.asarray(res, dtype=int))
        return (int(res[0]), int(res[-1]))
    g = reader._data[reader.demo_keys[0]]["obs"]
    if "agentview_rgb" in g:
        return tuple(int(v) for v in g["agentview_rgb"].shape[1:3])
    return (128, 128)


def file_attrs(
    path: Path, requery_every: int, resolution, suite: str, task_id: int, depth: bool = False
) -> dict:
    """The file attrs of the sidecar of demo file ``path`` (format, settings, source identity).
    ``depth``: the groups hold first-point depths too (absent otherwise, so a sidecar with depths
    also matches a request without them)."""
    st = path.stat()
    return ({ATTR_DEPTH: True} if depth else {}) | {
        **FORMAT,
        ATTR_REQUERY_EVERY: int(requery_every),
        "source_file": str(path.name),
        ATTR_LABELLER_VERSION: LABELLER_VERSION,
        ATTR_RESOLUTION: np.asarray(resolution, dtype=np.int64),
        "source_size": int(st.st_size),
        "source_mtime_ns": int(st.st_mtime_ns),
        "suite": suite,
        "task_id": int(task_id),
    }


def attrs_match(f: h5py.File, attrs: dict) -> bool:
    for k, v in attrs.items():
        if k not in f.attrs:
            return False
        have = f.attrs[k]
        if isinstance(have, bytes):
            have = have.decode()
        if not np.array_equal(np.asarray(have), np.asarray(v)):
            return False
    return True


def is_complete(f: h5py.File, key: str) -> bool:
    return key in f and bool(f[key].attrs.get(ATTR_COMPLETE, False))


def source_attrs(
    demo_path: Path, requery_every: int, depth: bool = False
) -> tuple[dict, list[str]]:
    """(the sidecar file attrs for ``demo_path`` at this schedule, the file's demo keys)."""
    with DemoFileReader(demo_path, validate=False) as reader:
        suite, task_id = task_of_file(reader.data_attrs, demo_path)
        resolution = file_resolution(reader, demo_path)
        attrs = file_attrs(demo_path, requery_every, resolution, suite, task_id, depth)
        return attrs, list(reader.demo_keys)


def is_current(
    demo_path, sidecar=None, requery_every: int = DEFAULT_REQUERY_EVERY, depth: bool = False
) -> bool:
    """True when the sidecar exists, was made from this very file with these settings (and, with
    ``depth``, holds first-point depths), and is whole."""
    from tracepolicy.paths import trace_sidecar

    demo_path = Path(demo_path)
    sidecar = Path(sidecar) if sidecar else trace_sidecar(demo_path)
    if not sidecar.is_file():
        return False
    attrs, keys = source_attrs(demo_path, requery_every, depth)
    try:
        with h5py.File(sidecar, "r") as f:
            return attrs_match(f, attrs) and all(is_complete(f, k) for k in keys)
    except OSError:
        return False


# ---------------------------------------------------------------- write


def partial_path(sidecar: Path) -> Path:
    return sidecar.with_name(sidecar.name + ".partial")


@contextmanager
def writer(sidecar: str | os.PathLike, attrs: dict, resume: bool = False) -> Iterator[h5py.File]:
    """An open ``{sidecar}.partial`` with the file attrs ``attrs``; on success it replaces the sidecar.

    ``resume``: a partial file of the same attrs is kept (its complete groups need no relabelling)
    and so is this one when the block fails; without it the partial file starts empty and a failed
    write removes it.
    """
    sidecar = Path(sidecar)
    partial = partial_path(sidecar)
    if resume and partial.exists():
        try:
            with h5py.File(partial, "r") as f:
                stale = not attrs_match(f, attrs)
        except OSError:
            stale = True
        if stale:
            partial.unlink()
    try:
        with h5py.File(partial, "a" if resume else "w") as f:
            f.attrs.update(attrs)
            yield f
    except BaseException:
        if not resume:
            partial.unlink(missing_ok=True)
        raise
    commit(partial, sidecar)


def write_group(f: h5py.File, key: str, labels: DemoLabels) -> None:
    """One demo's (or episode's) labels as group ``key`` of an open sidecar, ``complete`` last."""
    if key in f:
        del f[key]
    g = f.create_group(key)
    g.create_dataset(TRACE_REQUERY, data=labels.trace_requery.astype(np.float32))
    g.create_dataset(QUERY_STEP_REQUERY, data=labels.query_step_requery.astype(np.int32))
    g.create_dataset(TRACE_ONCE, data=labels.trace_once.astype(np.float32))
    g.create_dataset(QUERY_STEP_ONCE, data=labels.query_step_once.astype(np.int32))
    g.create_dataset(STAGE_ID, data=labels.stage_id.astype(np.int32))
    g.create_dataset(FALLBACK, data=labels.fallback.astype(bool))
    g.create_dataset(FALLBACK_ONCE, data=labels.fallback_once.astype(bool))
    for name, values in ((DEPTH_REQUERY, labels.depth_requery), (DEPTH_ONCE, labels.depth_once)):
        if values is not None:
            g.create_dataset(name, data=np.asarray(values, np.float32))
    g.attrs[ATTR_STAGES] = stages_json(labels.stages)
    g.attrs[ATTR_COMPLETE] = True


# ---------------------------------------------------------------- read and validate


def validate(f: h5py.File, requery_every: int | None = None) -> None:
    """Raise `SidecarError` unless the format attrs hold the documented values and, for a re-query
    schedule, ``requery_every`` is the one asked for."""
    for attr, expected in FORMAT.items():
        got = f.attrs.get(attr)
        got = got.decode() if isinstance(got, bytes) else got
        if got != expected:
            raise SidecarError(f"{f.filename}: attr '{attr}' is {got!r}; expected {expected!r}")
    if requery_every is not None:
        k = f.attrs.get(ATTR_REQUERY_EVERY)
        k = None if k is None else int(k)
        if k != int(requery_every):
            raise SidecarError(
                f"{f.filename}: labelled with requery_every={k!r}, but training asks for "
                f"{requery_every}; relabel with that schedule"
            )


def open_sidecar(path: str | os.PathLike, requery_every: int | None = None) -> h5py.File:
    """The sidecar open for reading, validated (`validate`); the caller closes it."""
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise SidecarError(f"{path}: not a readable HDF5 trace sidecar ({e})") from e
    try:
        validate(f, requery_every)
    except BaseException:
        f.close()
        raise
    return f


def read(f: h5py.File, key: str, name: str, length: int | None = None) -> np.ndarray:
    """Dataset ``key/name`` of an open sidecar; a trace's shape is checked against ``length``."""
    where = f"{f.filename}: {key}/{name}"
    if key not in f or name not in f[key]:
        if name in (DEPTH_REQUERY, DEPTH_ONCE):
            raise SidecarError(
                f"{where} is missing: these labels hold no first-point depths (relabel with "
                "`python -m tracepolicy.data label path=DEMO_FILE depth=true`)"
            )
        raise SidecarError(f"{where} is missing")
    if name in (DEPTH_REQUERY, DEPTH_ONCE):
        values = f[key][name][()]
        if length is not None and values.shape != (length,):
            raise SidecarError(f"{where} has shape {values.shape}; expected ({length},)")
        return values
    values = f[key][name][()]
    if length is not None and values.shape != (length, TRACE_POINTS, 2):
        raise SidecarError(
            f"{where} has shape {values.shape}; expected ({length}, {TRACE_POINTS}, 2)"
        )
    return values
