"""Closed-loop LIBERO evaluation: the protocol, the trace schedule, parallel envs, resume.

Protocol (ARCHITECTURE.md "Episode timing"): each episode resets its env to init state k (the env
does reset -> set_init_state -> 10 settle steps), k runs 0..N-1 in order, the suite's episode limit
applies, success is the env's `is_success`. The policy runs in action chunks; the env renders only
the frames the policy (or the planner, or a video) reads. The planner is queried at t = 0 and, with
`requery_every = K`, at every multiple of K: a chunk is split at a query step so the planner sees
the frame of exactly that step, as the training labels do.

Outputs in `out_dir`: `run.json` (what was evaluated), `episodes.jsonl` (one line per finished
episode, append-only: a rerun skips them), `summary.json` and `results.md` (rewritten atomically
after every task), `videos/`.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from tracepolicy.batch_keys import DROP_INSTRUCTION
from tracepolicy.envs.libero import check_suite_name, episode_limit, get_task, n_tasks
from tracepolicy.errors import ConfigError, OutputExistsError
from tracepolicy.io import atomic_write_json, read_json
from tracepolicy.observations import ObsHistory, build_obs_batch
from tracepolicy.planners import PlanContext, PlanRequest, Trace
from tracepolicy.stack import software_stack, stack_differences
from tracepolicy.traces import depth_at_point
from tracepolicy.training.checkpoint import read_checkpoint_config

from .envbatch import EnvError, make_envs, state_digest
from .policies import policy_meta, predict_chunk
from .records import EpisodeLog, EpisodeRecord, exclusive_lock
from .report import write_reports
from .video import EpisodeVideo

PLANNER_CAMERA = "agentview"  # traces live in the upright agentview frame


@dataclass
class EvalSettings:
    suite: str = "libero_goal"
    tasks: list[int] | None = None  # None -> every task of the suite
    episodes_per_task: int = 50
    first_init_state: int = 0
    num_envs: int = 1
    max_episode_steps: int | None = None  # None -> the suite's limit; 600 -> upstream LIBERO
    seed: int = 0
    requery_every: int | None = None  # None -> one query per episode (at t = 0)
    on_planner_failure: str = "keep_last"  # or "none": no trace until the next good query
    videos_per_task: int = 2  # the first episodes of each task are recorded
    video_camera: str = "agentview"
    render_profile: str = "libero"
    device: str = "cpu"
    # False: the policy gets its learned "no instruction" vector instead of the instruction, so the
    # trace alone says what to do (needs a policy trained with policy.language_dropout > 0).
    instruction: bool = True
    # None: sample as the checkpoint says; w: classifier-free guidance w on the trace (a sampling
    # setting; needs a policy trained with policy.trace_dropout > 0, which learned the no-trace model).
    trace_guidance: float | None = None

    def __post_init__(self) -> None:
        def fail(key: str, expected: str) -> None:
            raise ConfigError(f"{key}={getattr(self, key)!r}: expected {expected}")

        check_suite_name(self.suite)
        if self.episodes_per_task < 1:
            fail("episodes_per_task", "a positive integer")
        if self.first_init_state < 0:
            fail("first_init_state", "an init state index >= 0")
        if self.num_envs < 1:
            fail("num_envs", "a positive integer")
        if self.requery_every is not None and self.requery_every < 1:
            fail("requery_every", "None or an integer >= 1")
        if self.on_planner_failure not in ("keep_last", "none"):
            fail("on_planner_failure", "'keep_last' or 'none'")
        if self.videos_per_task < 0:
            fail("videos_per_task", "an integer >= 0")
        if self.trace_guidance is not None and self.trace_guidance < 0:
            fail("trace_guidance", "null (the checkpoint's) or a weight >= 0 (1: no guidance)")
        if self.tasks is not None:
            if isinstance(self.tasks, str | int) or not all(
                isinstance(t, int) and not isinstance(t, bool) for t in self.tasks
            ):
                fail("tasks", "null (every task) or a list of task ids, e.g. tasks=[0,3]")
            self.tasks = [int(t) for t in self.tasks]

    @property
    def limit(self) -> int:
        return self.max_episode_steps or episode_limit(self.suite)

    def init_state_ids(self) -> list[int]:
        return list(range(self.first_init_state, self.first_init_state + self.episodes_per_task))


def episode_seed(base_seed: int, suite: str, task_id: int, init_state_id: int) -> int:
    """The seed of one episode: the same for every arm that evaluates this (task, init state)."""
    blob = f"{base_seed}|{suite}|{task_id}|{init_state_id}".encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little")


@dataclass
class RunInfo:
    """What is being evaluated; a resumed run must match it exactly."""

    policy: dict[str, Any]
    planner: dict[str, Any] | None
    settings: dict[str, Any]
    checkpoint: str | None = None
    label: str | None = None  # e.g. "DP" / "DP+trace" in compare tables
    # The weights evaluated: the step the checkpoint path resolved to and a hash of the weights, so
    # a resumed run never mixes episodes of two models behind the same path.
    weights: dict[str, Any] | None = None
    # The suite the policy was trained on and, when it is not the evaluated one, which trained
    # task each evaluated task stands for: {"suite", "tasks": {evaluated id: trained id}}.
    trained_on: dict[str, Any] | None = None
    # The software and CPU that started the run (tracepolicy.stack): a resumption under another one
    # is allowed, with a warning, since what differs is in the numbers rather than in the protocol;
    # mixed_stack then lists what differs among the folder's episodes, e.g. ["mujoco 3.17.0 vs 3.16.0"].
    stack: dict[str, Any] | None = None
    mixed_stack: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# Settings that may change between a run and its resumption without changing any result.
_RESUME_FREE = {"tasks", "episodes_per_task", "num_envs", "videos_per_task", "device"}


def _check_resume(out_dir: Path, run: dict[str, Any]) -> dict[str, Any]:
    """Refuse to add episodes to a folder of another evaluation; returns the run as the folder
    records it (written now for a new folder)."""
    path = out_dir / "run.json"
    if not path.exists():
        atomic_write_json(path, run)
        return run
    old = read_json(path)

    def comparable(r: dict[str, Any]) -> dict[str, Any]:
        settings = {k: v for k, v in r["settings"].items() if k not in _RESUME_FREE}
        settings.setdefault("instruction", True)  # runs from before the setting existed
        # trained_on follows from the weights (compared above); runs from before it lack it.
        return {
            **r,
            "settings": settings,
            "extra": {},
            "label": None,
            "trained_on": None,
            "stack": None,
            "mixed_stack": None,
        }

    a, b = comparable(old), comparable(json.loads(json.dumps(run)))
    if a.get("weights") != b.get("weights"):
        was, now = a.get("weights") or {}, b.get("weights") or {}
        if not was:
            raise OutputExistsError(
                f"{path}: this output directory records no hash of the weights it evaluated (written "
                "by an older version), so its episodes cannot be matched to these; use a new out_dir"
            )
        raise OutputExistsError(
            f"{path}: this output directory holds episodes of other weights (step "
            f"{was.get('step')}, sha256 {str(was.get('sha256'))[:12]}) than {run.get('checkpoint')} "
            f"now resolves to (step {now.get('step')}, sha256 {str(now.get('sha256'))[:12]}); "
            "use a new out_dir"
        )
    if a != b:
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        diff += sorted(
            f"settings.{k}"
            for k in set(a["settings"]) | set(b["settings"])
            if a["settings"].get(k) != b["settings"].get(k)
        )
        raise ConfigError(
            f"{path}: this output directory holds a different evaluation (differs in {diff}); "
            f"use a new out_dir or delete it to start over"
        )
    changed = stack_differences(old.get("stack"), run.get("stack"))
    if changed:
        print(
            f"warning: {path} was started under other software ({'; '.join(changed)}); the "
            "episodes added now may not match the ones it holds (run.json and compare say so)",
            file=sys.stderr,
        )
        old["mixed_stack"] = sorted({*(old.get("mixed_stack") or []), *changed})
        atomic_write_json(path, old)
    # The reports describe the folder's episodes: the stack it started under and what changed since.
    return {**run, "stack": old.get("stack"), "mixed_stack": old.get("mixed_stack") or []}


def planner_identity(planner) -> dict[str, Any] | None:
    if planner is None:
        return None
    try:
        return json.loads(json.dumps(planner.identity(), default=str))
    except AttributeError:
        return {"name": getattr(planner, "name", type(planner).__name__)}


def evaluate(
    policy,
    planner,
    settings: EvalSettings,
    out_dir: str | Path,
    checkpoint: str | None = None,
    label: str | None = None,
    progress: bool = True,
    trained_on: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Evaluate `policy` (with `planner` traces if the policy reads traces); returns the summary.
    `trained_on` ({"suite", "tasks"}, see `RunInfo`) is recorded in run.json and results.md.

    One evaluation at a time writes into `out_dir` (an OS lock; a second one is refused).
    """
    out_dir = Path(out_dir)
    tasks = settings.tasks if settings.tasks is not None else list(range(n_tasks(settings.suite)))
    check_request(policy, settings, tasks)  # before any env is built or any file written
    out_dir.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(out_dir):
        return _evaluate(
            policy, planner, settings, out_dir, tasks, checkpoint, label, progress, trained_on
        )


def check_request(policy, settings: EvalSettings, tasks: list[int]) -> None:
    """Refuse tasks, init states and instructions that cannot be evaluated, naming the valid ones."""
    count = n_tasks(settings.suite)
    bad = [t for t in tasks if not 0 <= t < count]
    if bad:
        raise ConfigError(f"tasks={tasks}: {bad} not in [0, {count}) for suite {settings.suite!r}")
    cfg = getattr(policy, "cfg", None)
    if settings.trace_guidance is not None and getattr(cfg, "trace_dropout", 0) <= 0:
        raise ConfigError(
            f"trace_guidance={settings.trace_guidance}: guidance needs a trace policy trained with "
            "policy.trace_dropout > 0 (it learned the no-trace model); this one was not"
        )
    vocabulary = list(getattr(cfg, "instructions", None) or [])
    uses_language = getattr(cfg, "language", "none") != "none" and settings.instruction
    for t in tasks:
        spec = get_task(settings.suite, t)
        n = len(spec.init_states)
        last = settings.first_init_state + settings.episodes_per_task - 1
        if last >= n:
            raise ConfigError(
                f"first_init_state={settings.first_init_state} episodes_per_task="
                f"{settings.episodes_per_task} asks for init states up to {last}; task {t} of "
                f"{settings.suite} has init states 0..{n - 1}"
            )
        if uses_language and vocabulary and spec.language not in vocabulary:
            raise ConfigError(
                f"tasks={tasks}: the policy was not trained on task {t} ({spec.language!r}); it "
                f"knows {len(vocabulary)} instructions: {vocabulary[:3]}"
            )


def weights_identity(policy, checkpoint: str | None) -> dict[str, Any] | None:
    """{"step", "sha256"} of the weights being evaluated (None for an object without weights)."""
    state = getattr(policy, "state_dict", None)
    if state is None:
        return None
    h = hashlib.sha256()
    for name, tensor in sorted(state().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    step = read_checkpoint_config(checkpoint).get("step") if checkpoint else None
    return {"step": step, "sha256": h.hexdigest()}


def _evaluate(policy, planner, settings, out_dir, tasks, checkpoint, label, progress, trained_on):
    meta = policy_meta(policy)
    if meta.uses_trace and planner is None:
        raise ValueError(
            f"the policy reads traces (trace_mode={meta.trace_mode!r}) but no planner was given"
        )
    if not meta.uses_trace:
        planner = None  # a trace-free arm never queries: its cost and counters stay clean
    if not settings.instruction and (
        not meta.uses_trace or getattr(policy, "no_instruction", None) is None
    ):
        raise ValueError(
            "instruction=false evaluates a trace policy on its trace alone: it needs a policy "
            "trained with policy.language_dropout > 0 (this one has no learned no-instruction vector)"
        )
    if settings.trace_guidance is not None:  # checked in check_request
        policy.cfg.trace_guidance = float(settings.trace_guidance)
    run = RunInfo(
        policy=asdict(meta),
        planner=planner_identity(planner),
        settings={**asdict(settings), "limit": settings.limit},
        checkpoint=checkpoint,
        label=label,
        weights=weights_identity(policy, checkpoint),
        trained_on=trained_on,
        stack=software_stack(),
    ).to_dict()
    run = _check_resume(out_dir, run)
    log = EpisodeLog(out_dir / "episodes.jsonl")
    ids = settings.init_state_ids()
    todo = sum(1 for t in tasks for k in ids if not log.done(settings.suite, t, k))
    bar = tqdm(
        total=len(tasks) * len(ids),
        initial=len(tasks) * len(ids) - todo,
        desc=f"eval {settings.suite}",
        unit="ep",
        disable=not progress,
    )
    try:
        for task_id in tasks:
            pending = [k for k in ids if not log.done(settings.suite, task_id, k)]
            if pending:
                TaskRunner(policy, meta, planner, settings, task_id, out_dir).run(pending, log, bar)
            write_reports(out_dir, run, log.records())
    finally:
        bar.close()
    summary = write_reports(out_dir, run, log.records())
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return summary


class TaskRunner:
    """Runs the pending episodes of one task, `num_envs` at a time, on one set of envs."""

    def __init__(self, policy, meta, planner, settings: EvalSettings, task_id: int, out_dir: Path):
        self.policy, self.meta, self.planner, self.s = policy, meta, planner, settings
        self.task_id = task_id
        self.spec = get_task(settings.suite, task_id)
        self.out_dir = out_dir
        cams = list(meta.cameras)
        for extra in ([PLANNER_CAMERA] if planner is not None else []) + (
            [settings.video_camera] if settings.videos_per_task else []
        ):
            if extra not in cams:
                cams.append(extra)
        self.env_kwargs = {
            "cameras": tuple(cams),
            "resolution": meta.resolution,
            "render_profile": settings.render_profile,
            "max_episode_steps": settings.max_episode_steps,
        }
        self.needs_env = planner is not None and planner.needs_env

    def run(self, pending: Sequence[int], log: EpisodeLog, bar) -> None:
        n = min(self.s.num_envs, len(pending))
        queue = list(pending)
        envs = make_envs(self.s.suite, self.task_id, n, **self.env_kwargs)
        try:
            while queue:
                batch, queue = queue[:n], queue[n:]
                try:
                    records = self.run_batch(envs, batch)
                except EnvError as err:
                    # The episodes whose env crashed are recorded as simulator errors; the others
                    # of the batch never finished and run again on fresh envs.
                    records = [
                        self.error_record(batch[i], msg) for i, msg in sorted(err.errors.items())
                    ]
                    queue = [k for j, k in enumerate(batch) if j not in err.errors] + queue
                    envs.close(terminate=True)
                    envs = make_envs(self.s.suite, self.task_id, n, **self.env_kwargs)
                for rec in records:
                    log.append(rec)
                    bar.update(1)
        finally:
            envs.close()

    def error_record(self, init_state_id: int, message: str) -> EpisodeRecord:
        s = self.s
        return EpisodeRecord(
            suite=s.suite,
            task_id=self.task_id,
            task_name=self.spec.name,
            init_state_id=init_state_id,
            seed=episode_seed(s.seed, s.suite, self.task_id, init_state_id),
            success=False,
            length=0,
            limit=s.limit,
            sim_error=f"env crashed: {message}",
        )

    # -- one batch of episodes in lockstep -------------------------------------------------
    def run_batch(self, envs, init_ids: list[int]) -> list[EpisodeRecord]:
        s, meta = self.s, self.meta
        b = len(init_ids)
        idx = list(range(b))
        seeds = [episode_seed(s.seed, s.suite, self.task_id, k) for k in init_ids]
        _seed_policy(seeds[0])
        reset = getattr(self.policy, "reset", None)
        if callable(reset):  # a policy with state between chunks (a network has none)
            reset()
        t0 = time.perf_counter()
        histories = [ObsHistory(meta.n_obs_steps, meta.cameras) for _ in idx]
        first_obs, env_ids, digests = [], [], []
        # Tasks of the scene done at t = 0 and at the last chunk end (envs that report them).
        scene_start: list[set[int] | None] = [None] * b
        scene_now: list[set[int] | None] = [None] * b
        for i, k in zip(idx, init_ids, strict=True):
            obs, info = envs.reset(i, k, seeds[i])
            histories[i].reset(obs)
            first_obs.append(obs)
            env_ids.append(info.get("init_state_id"))
            if "scene_tasks_done" in info:
                scene_start[i] = scene_now[i] = set(info["scene_tasks_done"])
            digests.append(state_digest(envs.sim_state(i)))
        instruction = first_obs[0].get("instruction") or self.spec.language
        videos = [
            EpisodeVideo(self.out_dir / "videos", s.suite, self.task_id, k, s.video_camera)
            if k - s.first_init_state < s.videos_per_task
            else None
            for k in init_ids
        ]
        trackers = [self._tracker() for _ in idx]
        last_frame = [obs for obs in first_obs]
        active = [True] * b
        outcome: list[dict[str, Any]] = [
            {"success": False, "length": s.limit, "sim_error": None} for _ in idx
        ]
        # The most goal conditions that held at once (at a chunk end), and how many there are.
        goals_best: list[int | None] = [None] * b
        goals_total: list[int | None] = [None] * b
        t = 0
        self._query(
            envs, trackers, last_frame, [i for i in idx if active[i]], init_ids, t, instruction
        )
        for i in idx:
            if videos[i]:
                videos[i].add(first_obs[i], trackers[i].current())
        while any(active):
            traces, valid, depth = self._held_traces(trackers)
            batch = build_obs_batch(histories, [instruction] * b, traces, valid, depth)
            if not self.s.instruction:
                batch[DROP_INSTRUCTION] = np.ones(b, bool)
            chunk = predict_chunk(self.policy, batch)[:, : meta.n_action_steps]
            n = chunk.shape[1]
            for i in idx:
                if active[i] and not np.isfinite(chunk[i]).all():  # never send NaN into MuJoCo
                    active[i] = False
                    outcome[i] = {
                        "success": False,
                        "length": t,
                        "sim_error": None,
                        "policy_error": f"non-finite actions at step {t}",
                    }
            for a, z in self._segments(t, n):
                run_idx = [i for i in idx if active[i]]
                if not run_idx:
                    break
                renders = [(z - a) if videos[i] else self._n_render(t, n, a, z) for i in run_idx]
                results = envs.execute_chunks(
                    run_idx, [chunk[i, a - t : z - t] for i in run_idx], renders
                )
                for i, res in zip(run_idx, results, strict=True):
                    for frame in res.frames:
                        histories[i].push(frame)
                        if videos[i]:
                            videos[i].add(frame, trackers[i].current())
                    if res.frames:
                        last_frame[i] = res.frames[-1]
                    if "goals_met" in res.info:
                        goals_best[i] = max(goals_best[i] or 0, int(res.info["goals_met"]))
                        goals_total[i] = int(res.info["goals_total"])
                    if "scene_tasks_done" in res.info:
                        scene_now[i] = set(res.info["scene_tasks_done"])
                    if res.done:
                        active[i] = False
                        outcome[i] = {
                            "success": bool(res.info.get("is_success", False)),
                            "length": int(res.info.get("step", a + res.steps)),
                            "sim_error": res.info.get("sim_error"),
                        }
                still = [i for i in run_idx if active[i]]
                if still and z < t + n:  # a mid-chunk query step
                    self._query(envs, trackers, last_frame, still, init_ids, z, instruction)
            t += n
            still = [i for i in idx if active[i]]
            if still and trackers[still[0]].needs_query(t):
                self._query(envs, trackers, last_frame, still, init_ids, t, instruction)
        wall = (time.perf_counter() - t0) / b
        records = []
        for i, k in enumerate(init_ids):
            st = trackers[i].stats
            video_path = videos[i].close(outcome[i]["success"]) if videos[i] else None
            records.append(
                EpisodeRecord(
                    suite=s.suite,
                    task_id=self.task_id,
                    task_name=self.spec.name,
                    init_state_id=k,
                    seed=seeds[i],
                    success=outcome[i]["success"],
                    length=outcome[i]["length"],
                    limit=s.limit,
                    sim_error=outcome[i]["sim_error"],
                    policy_error=outcome[i].get("policy_error"),
                    planner_queries=st.queries,
                    planner_failures=st.num_failures,
                    planner_latency_s=st.latency_sum_s,
                    planner_failure_kinds={kk: v for kk, v in st.failures.items() if v},
                    planner_repaired=st.repaired,
                    trace_error_px=_mean_trace_error(trackers[i]),
                    goals_met_max=goals_best[i],
                    goals_total=goals_total[i],
                    other_tasks_done=_other_tasks_done(scene_start[i], scene_now[i], self.task_id),
                    start_state_sha1=digests[i],
                    env_init_state_id=None if env_ids[i] is None else int(env_ids[i]),
                    video=None if video_path is None else str(video_path.relative_to(self.out_dir)),
                    wall_s=wall,
                )
            )
        return records

    # -- trace schedule ---------------------------------------------------------------------
    def _tracker(self):
        from tracepolicy.planners.schedule import EpisodeTraceTracker, TraceSchedule

        tracker = EpisodeTraceTracker(
            TraceSchedule(self.s.requery_every), self.s.on_planner_failure
        )
        tracker.trace_errors = []
        tracker.first_depth = float("nan")  # of the held trace (trace_depth policies)
        return tracker

    def _segments(self, t: int, n: int) -> list[tuple[int, int]]:
        """Split the chunk [t, t+n) at the query steps strictly inside it."""
        cuts = [t]
        if self.planner is not None and self.s.requery_every:
            k = self.s.requery_every
            cuts += [q for q in range(t + 1, t + n) if q % k == 0]
        cuts.append(t + n)
        return list(zip(cuts[:-1], cuts[1:], strict=False))

    def _n_render(self, t: int, n: int, a: int, z: int) -> int:
        """Frames to render in segment [a, z) of chunk [t, t+n): the ones the policy or planner reads.

        After action s the env shows obs(s+1); the next chunk reads obs(t+n-n_obs+1 .. t+n) and a
        query at z reads obs(z).
        """
        need_from = t + n - self.meta.n_obs_steps + 1
        policy_frames = max(0, z - max(a + 1, need_from) + 1)
        query_frame = 1 if (z < t + n) else 0
        return max(policy_frames, query_frame)

    def _held_traces(self, trackers) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        traces = np.zeros((len(trackers), 8, 2), np.float32)
        valid = np.zeros(len(trackers), bool)
        for i, tr in enumerate(trackers):
            cur = tr.current()
            if cur is not None and cur.valid:
                traces[i], valid[i] = cur.points, True
        if not self.meta.trace_depth:
            return traces, valid, None
        return traces, valid, np.array([tr.first_depth for tr in trackers], np.float32)

    def _query(self, envs, trackers, frames, idx, init_ids, step, instruction) -> None:
        if self.planner is None or not idx:
            return
        requests = []
        for i in idx:
            # Privileged planners (the oracle) read the live state: the flattened sim state always,
            # the env object itself only when it lives in this process. They must not move it.
            env, sim_state = (
                (envs.planner_env(i), envs.sim_state(i)) if self.needs_env else (None, None)
            )
            ctx = PlanContext(
                env=env,
                suite=self.s.suite,
                task_id=self.task_id,
                init_state_id=init_ids[i],
                step=step,
                sim_state=sim_state,
            )
            requests.append(PlanRequest(frames[i]["images"][PLANNER_CAMERA], instruction, ctx))
        answers = self._safe_batch(requests)
        for i, trace in zip(idx, answers, strict=True):
            held = trackers[i].update(step, trace)
            if self.meta.trace_depth and held is trace:
                # A new trace: lifted as in training, with the depth under its first point, rendered
                # from the frame the planner saw (a kept older trace keeps its own depth).
                depth = envs.render_depth(i, PLANNER_CAMERA)
                trackers[i].first_depth = depth_at_point(depth, trace.points[0])
            err = trace.meta.get("trace_error_px") if trace.meta else None
            if err is not None:
                trackers[i].trace_errors.append(float(err))

    def _safe_batch(self, requests):
        try:
            return self.planner.plan_batch(requests)
        except Exception as exc:  # a broken planner never ends a rollout: counted as failures
            return [Trace.failed("error", error=f"{type(exc).__name__}: {exc}") for _ in requests]


def _mean_trace_error(tracker) -> float | None:
    errs = getattr(tracker, "trace_errors", [])
    return float(np.mean(errs)) if errs else None


def _other_tasks_done(
    start: set[int] | None, end: set[int] | None, task_id: int
) -> list[int] | None:
    """The scene's other tasks whose goal holds at the end but did not at t = 0."""
    if start is None or end is None:
        return None
    return sorted(end - start - {task_id})


def _seed_policy(seed: int) -> None:
    """Diffusion sampling noise is seeded per episode batch, identically in every arm."""
    np.random.seed(seed % 2**32)
    try:
        import torch

        torch.manual_seed(seed)
    except ImportError:  # pragma: no cover
        pass
