"""Demo generation: attempt each init state with the scripted expert (physics only), keep the successes,
then render the kept episodes by replaying their `states`.

    python -m tracepolicy.data generate suite=libero_goal demos_per_task=50 workers=2
    python -m tracepolicy.data generate suite=libero_goal layouts=sampled layout_seeds=50 ...

A demo starts from an official init state (`init_states`, the default) or, with `layouts=sampled`, from a
fresh layout that the task's own placement sampler draws from each of `layout_seeds` (an int n: 0..n-1),
never one that coincides with an official init state (`tracepolicy.envs.libero.layouts`). Sampled demos
go to `<cache>/datasets/<suite>-sampled` by default, apart from the official ones.

Every finished attempt is saved on its own (a one-demo shard, or a small JSON for a failure), so an
interrupted run loses nothing and a rerun skips what is done; the task's `{task_name}_demo.hdf5` is
assembled atomically from the shards.
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from tracepolicy import paths
from tracepolicy.data.experts import GENERATOR_VERSION
from tracepolicy.envs.libero.layouts import LAYOUT_KINDS, LAYOUT_SAMPLER_VERSION
from tracepolicy.io import atomic_write

REPORT_NAME = "generation_report.json"
# Official obs key of each camera's frames.
CAMERA_OBS_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}
# layouts=sampled without layout_seeds: as many layouts as a task has official init states.
DEFAULT_LAYOUT_SEEDS = 50


@dataclass
class GenerateConfig:
    suite: str = "libero_goal"
    tasks: list[int] | None = None  # task ids; None: every task of the suite
    demos_per_task: int = 50
    init_states: list[int] | None = None  # init state ids to draw from; None: all 50
    layouts: str = "official"  # official (init_states) | sampled (layout_seeds)
    layout_seeds: Any = None  # layouts=sampled: a list of seeds, or n for 0..n-1 (default 50)
    attempts_per_init: int = 2  # a failed init state is retried with another seed up to this often
    resolution: int = 128
    cameras: list[str] = field(default_factory=lambda: ["agentview", "robot0_eye_in_hand"])
    render_profile: str = "libero"
    seed: int = 0
    workers: int = 1
    out_dir: str | None = None  # default: tracepolicy.paths.dataset_dir(suite)
    max_steps: int | None = None  # default: the suite's episode limit
    progress: bool = True
    coverage_only: bool = False  # attempt every init state once, render nothing, print the rates

    def __post_init__(self):
        if self.demos_per_task < 1:
            raise ValueError(f"demos_per_task must be >= 1, got {self.demos_per_task}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.attempts_per_init < 1:
            raise ValueError(f"attempts_per_init must be >= 1, got {self.attempts_per_init}")
        if self.resolution < 8:
            raise ValueError(f"resolution must be >= 8 pixels, got {self.resolution}")
        if not self.cameras:
            raise ValueError("cameras must name at least one camera")
        if self.layouts not in LAYOUT_KINDS:
            raise ValueError(f"layouts must be one of {LAYOUT_KINDS}, got {self.layouts!r}")
        if self.layouts == "official":
            if self.layout_seeds is not None:
                raise ValueError("layout_seeds needs layouts=sampled")
            return
        if self.init_states is not None:
            raise ValueError(
                "layouts=sampled draws its own layouts: give layout_seeds, not init_states"
            )
        seeds = DEFAULT_LAYOUT_SEEDS if self.layout_seeds is None else self.layout_seeds
        seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
        if not seeds or any(not isinstance(s, int) or s < 0 for s in seeds):
            raise ValueError(f"layout_seeds must be ints >= 0 (or a count n > 0), got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"layout_seeds has repeats: {seeds}")
        self.layout_seeds = seeds


@dataclass(frozen=True)
class Job:
    task_id: int
    init_state_id: int | None  # the official init state; None for a sampled layout
    rep: int  # 0 for the first attempt of an init state, 1.. for retries with other seeds
    layout_seed: int | None = None  # the sampled layout (layouts=sampled)

    @property
    def start(self) -> int:
        """The init state id or layout seed the attempt starts from."""
        return self.init_state_id if self.layout_seed is None else self.layout_seed

    @property
    def reset_options(self) -> dict:
        if self.layout_seed is None:
            return {"init_state_id": self.init_state_id}
        return {"layout_seed": self.layout_seed}


# -- where things go ---------------------------------------------------------------------------
def _out_dir(cfg: GenerateConfig) -> Path:
    return Path(cfg.out_dir) if cfg.out_dir else paths.dataset_dir(cfg.suite, cfg.layouts)


def _layout_tag(cfg: GenerateConfig) -> str:
    """Sampled layouts are cached apart from official ones, keyed by the sampler's version."""
    return f"_{LAYOUT_SAMPLER_VERSION}" if cfg.layouts == "sampled" else ""


def _render_tag(cfg: GenerateConfig) -> str:
    """Shards are only reusable by runs that render the same way with the same seed."""
    cams = "+".join(cfg.cameras)
    tag = f"{cfg.resolution}px_{cfg.render_profile}_{cams}_seed{cfg.seed}_{GENERATOR_VERSION}"
    return tag + _layout_tag(cfg)


def _shard_dir(cfg: GenerateConfig, task_name: str) -> Path:
    return _out_dir(cfg) / ".shards" / task_name / _render_tag(cfg)


def _shard_stem(job: Job) -> str:
    if job.layout_seed is not None:
        return f"layout{job.layout_seed:04d}_rep{job.rep}"
    return f"init{job.init_state_id:02d}_rep{job.rep}"


def _job_seed(cfg: GenerateConfig, job: Job) -> int:
    # A spawn key of its own for sampled layouts: layout seed k and init state k get other seeds.
    spawn = () if job.layout_seed is None else (1,)
    seq = np.random.SeedSequence([cfg.seed, job.task_id, job.start, job.rep], spawn_key=spawn)
    return int(seq.generate_state(1)[0])


def _start_record(env, job: Job) -> dict:
    """Where an attempt started, for its summary: the init state id, or the layout and its check."""
    if job.layout_seed is None:
        return {"init_state_id": job.init_state_id}
    layout = env.layout
    for r in layout.refused:  # resampled: say so where it happens (the demo records it too)
        print(
            f"{env.spec_task.suite} task {job.task_id} layout seed {job.layout_seed}: draw "
            f"{r['draw']} refused, {r['distance_m'] * 1000:.1f} mm from official init state "
            f"{r['init_state_id']}; took draw {layout.draw}",
            file=sys.stderr,
        )
    return {"init_state_id": None, "layout_seed": job.layout_seed, **layout.attrs()}


# -- one attempt (runs in a worker) ---------------------------------------------------------------
_ENVS: dict = {}


def _env_for(cfg: GenerateConfig, task_id: int):
    """One LiberoEnv per task and worker process, built lazily inside the worker."""
    # Everything the env is built with: a cached env of other cameras/resolution/profile would write wrong data.
    key = (cfg.suite, task_id, tuple(cfg.cameras), cfg.resolution, cfg.render_profile)
    if key not in _ENVS:
        from tracepolicy.envs.libero import LiberoEnv

        for env in _ENVS.values():  # a worker only needs the env of the task it is on
            env.close()
        _ENVS.clear()
        _ENVS[key] = LiberoEnv(
            cfg.suite,
            task_id,
            cameras=tuple(cfg.cameras),
            resolution=cfg.resolution,
            render_profile=cfg.render_profile,
        )
    return _ENVS[key]


def render_episode(env, states: np.ndarray) -> dict[str, np.ndarray]:
    """Replay `states` (set state + forward) and read each step's frames and proprioception."""
    frames = {cam: [] for cam in env.cameras}
    proprio: dict[str, list] = {}
    for row in states:
        env.set_sim_state(row)
        for cam, img in env.render_images().items():
            frames[cam].append(img)
        for k, v in env.proprio().items():
            proprio.setdefault(k, []).append(v)
    obs = {CAMERA_OBS_KEYS.get(c, f"{c}_rgb"): np.stack(f) for c, f in frames.items()}
    obs.update({k: np.stack(v) for k, v in proprio.items() if k != "ee_quat"})
    obs["_ee_quat"] = np.stack(proprio["ee_quat"])
    return obs


def run_job(cfg: GenerateConfig, job: Job) -> dict:
    """Attempt one init state; on success render it and save its shard. Returns a summary."""
    from tracepolicy.data.experts import attempt
    from tracepolicy.data.hdf5 import DemoData, write_demo_file

    env = _env_for(cfg, job.task_id)
    shard_dir = _shard_dir(cfg, env.spec_task.name)
    t0 = time.perf_counter()
    ep = attempt(env, job.reset_options, _job_seed(cfg, job), cfg.max_steps)
    t_attempt = time.perf_counter() - t0
    summary = {
        "task_id": job.task_id,
        **_start_record(env, job),
        "rep": job.rep,
        "success": ep.success,
        "steps": ep.num_steps,
        "attempt_s": t_attempt,
        "render_s": 0.0,
        "frames": 0,
        "log": ep.log[-6:],
    }
    if not ep.success:
        atomic_write(shard_dir / f"{_shard_stem(job)}.fail.json", json.dumps(summary))
        return summary
    t1 = time.perf_counter()
    obs = render_episode(env, ep.states)
    quat = obs.pop("_ee_quat")
    T = ep.num_steps
    rewards = np.zeros(T, dtype=np.uint8)
    rewards[-1] = 1
    demo = DemoData(
        actions=ep.actions,
        states=ep.states,
        obs=obs,
        rewards=rewards,
        dones=rewards.copy(),
        # Upstream's robot_states: gripper qpos (2), eef pos (3), eef quat (4).
        robot_states=np.concatenate([obs["gripper_states"], obs["ee_pos"], quat], axis=1),
        attrs={
            "model_file": env.sim.model.get_xml(),
            "init_state": env.start_state,
            **(
                {"init_state_id": job.init_state_id}
                if job.layout_seed is None
                else env.layout.attrs()
            ),
            "tracepolicy_stages": ep.stages,
            "tracepolicy_seed": _job_seed(cfg, job),
        },
    )
    write_demo_file(shard_dir / f"{_shard_stem(job)}.hdf5", [demo], {})
    summary["render_s"] = time.perf_counter() - t1
    summary["frames"] = T * len(cfg.cameras)
    return summary


def _coverage_path(cfg: GenerateConfig, job: Job) -> Path:
    """Where one coverage attempt's result is kept: a rerun with the same expert, seed and step
    limit skips it (rendering settings do not matter, coverage renders nothing)."""
    limit = "suite" if cfg.max_steps is None else str(cfg.max_steps)
    tag = f"{GENERATOR_VERSION}_seed{cfg.seed}_steps-{limit}{_layout_tag(cfg)}"
    return (
        _out_dir(cfg)
        / ".coverage"
        / cfg.suite
        / tag
        / f"task{job.task_id:02d}_{_shard_stem(job)}.json"
    )


def run_attempt_only(cfg: GenerateConfig, job: Job) -> dict:
    """One physics-only attempt (coverage measurement); its result is saved on its own."""
    from tracepolicy.data.experts import attempt

    env = _env_for(cfg, job.task_id)
    t0 = time.perf_counter()
    ep = attempt(env, job.reset_options, _job_seed(cfg, job), cfg.max_steps)
    result = {
        "task_id": job.task_id,
        **_start_record(env, job),
        "success": ep.success,
        "steps": ep.num_steps,
        "attempt_s": time.perf_counter() - t0,
        "log": ep.log[-4:],
    }
    atomic_write(_coverage_path(cfg, job), json.dumps(result))
    return result


def _saved_attempt(cfg: GenerateConfig, job: Job) -> dict | None:
    path = _coverage_path(cfg, job)
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:  # cannot happen with atomic writes; redo the attempt if it does
        return None


def coverage(cfg: GenerateConfig) -> dict[int, dict]:
    """Expert success over the init states of each task (one attempt each, physics only).

    Resumable: each finished attempt is saved on its own and a rerun only runs the missing ones."""
    from tqdm import tqdm

    from tracepolicy.envs.libero import get_task, n_tasks

    task_ids = list(range(n_tasks(cfg.suite))) if cfg.tasks is None else [int(t) for t in cfg.tasks]
    specs = {t: get_task(cfg.suite, t) for t in task_ids}
    jobs = [
        j
        for t, sp in specs.items()
        for j in _candidate_jobs(cfg, t, sp.n_init_states)
        if j.rep == 0
    ]
    saved = {job: _saved_attempt(cfg, job) for job in jobs}
    results = [r for r in saved.values() if r is not None]
    todo = [job for job, r in saved.items() if r is None]
    bar = tqdm(
        total=len(jobs),
        initial=len(results),
        desc=f"coverage {cfg.suite}",
        unit="attempt",
        disable=not cfg.progress,
    )
    if cfg.workers == 1:
        for job in todo:
            results.append(run_attempt_only(cfg, job))
            bar.update(1)
    elif todo:
        with ProcessPoolExecutor(
            cfg.workers, mp_context=get_context("spawn"), initializer=_worker_init
        ) as pool:
            for res in pool.map(run_attempt_only, [cfg] * len(todo), todo):
                results.append(res)
                bar.update(1)
    bar.close()
    table = {}
    starts = "layout_seeds" if cfg.layouts == "sampled" else "init_states"

    def start(r):
        return r.get("layout_seed") if cfg.layouts == "sampled" else r["init_state_id"]

    for t, spec in specs.items():
        mine = sorted((r for r in results if r["task_id"] == t and start(r) is not None), key=start)
        ok = [r for r in mine if r["success"]]
        table[t] = {
            "task": spec.name,
            "attempts": len(mine),
            "successes": len(ok),
            "rate": len(ok) / len(mine) if mine else 0.0,
            "demos": 0,
            "mean_steps": float(np.mean([r["steps"] for r in ok])) if ok else None,
            f"failed_{starts}": [start(r) for r in mine if not r["success"]],
            starts: [start(r) for r in mine],
            "layouts": cfg.layouts,
            "status": "coverage",
            # The report merges runs: each row says which expert, seed and step limit it measured.
            "generator": GENERATOR_VERSION,
            "seed": cfg.seed,
            "max_steps": cfg.max_steps,
        }
    path = _out_dir(cfg) / "expert_coverage.json"
    report = json.loads(path.read_text()) if path.is_file() else {}
    report.setdefault(cfg.suite, {}).update({str(t): row for t, row in table.items()})
    atomic_write(path, json.dumps(report, indent=1, sort_keys=True))
    return table


def _worker_init() -> None:
    import torch

    from tracepolicy.workers import exit_with_parent

    exit_with_parent()  # a killed `generate` leaves no workers behind
    torch.set_num_threads(1)


# -- the task file -------------------------------------------------------------------------------
def _data_attrs(cfg: GenerateConfig, task_id: int) -> dict:
    from tracepolicy.envs.libero import get_task

    spec = get_task(cfg.suite, task_id)
    bddl = Path(spec.bddl_path)
    env_kwargs = {
        "bddl_file_name": str(bddl),
        "camera_names": list(cfg.cameras),
        "camera_heights": cfg.resolution,
        "camera_widths": cfg.resolution,
        "control_freq": 20,
        "controller": "OSC_POSE",
    }
    return {
        "env_args": {
            "type": 1,
            "env_name": spec.name,
            "bddl_file": str(bddl),
            "env_kwargs": env_kwargs,
        },
        "problem_info": {
            "problem_name": spec.name,
            "domain_name": "robosuite",
            "language_instruction": spec.language,
        },
        "bddl_file_name": str(bddl),
        "bddl_file_content": bddl.read_text(),
        "tracepolicy_image_convention": "upright",
        "tracepolicy_render_profile": cfg.render_profile,
        "tracepolicy_resolution": [cfg.resolution, cfg.resolution],
        "tracepolicy_cameras": list(cfg.cameras),
        "tracepolicy_generator_version": GENERATOR_VERSION,
        "tracepolicy_seed": cfg.seed,
        "tracepolicy_suite": cfg.suite,
        "tracepolicy_task_id": task_id,
        "tracepolicy_layouts": cfg.layouts,
        **(
            {"tracepolicy_layout_sampler": LAYOUT_SAMPLER_VERSION}
            if cfg.layouts == "sampled"
            else {}
        ),
    }


def _candidate_jobs(cfg: GenerateConfig, task_id: int, n_init: int) -> list[Job]:
    if cfg.layouts == "sampled":
        seeds = list(cfg.layout_seeds)
        reps = max(cfg.attempts_per_init, -(-cfg.demos_per_task // len(seeds)))
        return [Job(task_id, None, r, layout_seed=s) for r in range(reps) for s in seeds]
    ids = list(range(n_init)) if cfg.init_states is None else list(cfg.init_states)
    for k in ids:
        if not 0 <= k < n_init:
            raise ValueError(
                f"init_states: id {k} is out of range [0, {n_init}) for {cfg.suite} task {task_id}"
            )
    # Demos beyond the number of init states reuse init states with other seeds (rep >= 1).
    reps = max(cfg.attempts_per_init, -(-cfg.demos_per_task // len(ids)))
    return [Job(task_id, k, r) for r in range(reps) for k in ids]


def _assemble(cfg: GenerateConfig, task_id: int, name: str, kept: list[Job]) -> Path:
    from tracepolicy.data.hdf5 import DemoFileReader, write_demo_file

    shard_dir = _shard_dir(cfg, name)

    def demos():  # one shard in memory at a time
        for job in kept:
            with DemoFileReader(shard_dir / f"{_shard_stem(job)}.hdf5") as r:
                yield r.demo(r.demo_keys[0])

    out = _out_dir(cfg) / f"{name}_demo.hdf5"
    return write_demo_file(out, demos(), _data_attrs(cfg, task_id))


def held_out_violations(path: Path, eval_init_states: list[int]) -> list[str]:
    """The demos of the file at `path` that start where evaluation does (empty: none does).

    A demo of an official init state violates when its id is one of `eval_init_states`; one of a
    sampled layout when it was recorded within `OVERLAP_TOLERANCE_M` of an official init state (the
    generator refuses those); a demo that records neither cannot be vouched for."""
    from tracepolicy.data.hdf5 import DemoFileReader
    from tracepolicy.envs.libero.layouts import OVERLAP_TOLERANCE_M

    held_out = {int(k) for k in eval_init_states}
    out = []
    with DemoFileReader(path, validate=False) as r:
        for key in r.demo_keys:
            a = r.demo_attrs(key)
            where = f"{path.name} {key}"
            if a.get("tracepolicy_layout") == "sampled":
                d = float(a.get("tracepolicy_layout_nearest_distance_m", -1.0))
                if d <= OVERLAP_TOLERANCE_M:
                    k = a.get("tracepolicy_layout_nearest_init_state")
                    out.append(f"{where}: a sampled layout {d * 1000:.1f} mm from init state {k}")
            elif "init_state_id" not in a:
                out.append(f"{where}: records no init_state_id or layout seed")
            elif int(a["init_state_id"]) in held_out:
                out.append(f"{where}: official init state {int(a['init_state_id'])}")
    return out


def demo_file_mismatch(
    path: Path,
    demos_per_task: int,
    resolution: int,
    cameras: list[str],
    render_profile: str,
    require_ours: bool = True,
    layouts: str = "official",
) -> str | None:
    """Why the demo file at `path` cannot serve a request, or None when it can.

    A file of ours records its render settings (resolution, profile, cameras) and the kind of its
    layouts (official init states or sampled ones), which must match the request; an upstream file (no
    tracepolicy attrs, official init states) is accepted as it is unless `require_ours`.
    Either kind must hold at least `demos_per_task` demos. An unreadable file raises DemoFileError.
    """
    from tracepolicy.data.hdf5 import DemoFileReader

    if not path.is_file():
        return f"{path}: no such file"
    with DemoFileReader(path, validate=False) as r:
        a, n = r.data_attrs, r.num_demos
    if n < demos_per_task:
        return f"{path} holds {n} demos; data.demos_per_task={demos_per_task} asks for more"
    have_layouts = a.get("tracepolicy_layouts", "official")  # files before the option: official
    if have_layouts != layouts:
        return (
            f"{path} holds {have_layouts} layouts; data.layouts={layouts!r} asks for {layouts} ones"
        )
    if "tracepolicy_resolution" not in a:
        return f"{path}: an upstream file (no recorded render settings)" if require_ours else None
    res = list(np.asarray(a.get("tracepolicy_resolution")).tolist())
    if res != [resolution, resolution]:
        return f"{path} was rendered at {res}; data.render_resolution={resolution} asks for [{resolution}, {resolution}]"
    profile = a.get("tracepolicy_render_profile")
    if profile != render_profile:
        return (
            f"{path} was rendered with profile {profile!r}; data.render_profile={render_profile!r}"
        )
    have = list(a.get("tracepolicy_cameras", []))
    if not set(cameras) <= set(have):
        return f"{path} has cameras {have}; policy.cameras={list(cameras)} needs {sorted(set(cameras) - set(have))}"
    return None


def _holds_exactly(path: Path, cfg: GenerateConfig, n: int) -> bool:
    from tracepolicy.data.hdf5 import DemoFileReader

    if not _existing_file_ok(path, replace(cfg, demos_per_task=n)):
        return False
    with DemoFileReader(path, validate=False) as r:
        return r.num_demos == n


def _existing_file_ok(path: Path, cfg: GenerateConfig) -> bool:
    from tracepolicy.data.hdf5 import DemoFileError

    try:
        why = demo_file_mismatch(
            path,
            cfg.demos_per_task,
            cfg.resolution,
            list(cfg.cameras),
            cfg.render_profile,
            layouts=cfg.layouts,
        )
    except DemoFileError:
        return False  # a damaged file is made again
    return why is None


# -- the driver ----------------------------------------------------------------------------------
def generate(cfg: GenerateConfig) -> dict[int, dict]:
    """Generate (or finish generating) the demo files of `cfg`; returns the per-task table."""
    from tqdm import tqdm

    from tracepolicy.envs.libero import get_task, n_tasks

    task_ids = list(range(n_tasks(cfg.suite))) if cfg.tasks is None else [int(t) for t in cfg.tasks]
    specs = {t: get_task(cfg.suite, t) for t in task_ids}  # validates suite and ids early
    out_dir = _out_dir(cfg)
    table: dict[int, dict] = {}
    pending: dict[int, list[Job]] = {}
    done: dict[int, dict[Job, bool]] = {}
    for t, spec in specs.items():
        table[t] = {
            "task": spec.name,
            "attempts": 0,
            "successes": 0,
            "rate": 0.0,
            "demos": 0,
            "layouts": cfg.layouts,
        }
        if _existing_file_ok(out_dir / f"{spec.name}_demo.hdf5", cfg):
            table[t]["status"] = "exists"
            continue
        shard_dir = _shard_dir(cfg, spec.name)
        done[t] = {}
        for job in _candidate_jobs(cfg, t, spec.n_init_states):
            stem = shard_dir / _shard_stem(job)
            if stem.with_suffix(".hdf5").is_file():
                done[t][job] = True
            elif stem.with_suffix(".fail.json").is_file():
                done[t][job] = False
        pending[t] = [j for j in _candidate_jobs(cfg, t, spec.n_init_states) if j not in done[t]]

    def successes(t):
        return sum(done[t].values())

    def needed(t):
        return cfg.demos_per_task - successes(t)

    def next_jobs(in_flight: dict) -> list[Job]:
        out = []
        for t in pending:
            busy = sum(1 for j in in_flight.values() if j.task_id == t)
            while pending[t] and busy < needed(t) and len(in_flight) + len(out) < 2 * cfg.workers:
                out.append(pending[t].pop(0))
                busy += 1
        return out

    total = sum(max(needed(t), 0) for t in pending)
    bar = tqdm(total=total, desc=f"demos {cfg.suite}", unit="demo", disable=not cfg.progress)
    stats = {"attempt_s": 0.0, "render_s": 0.0, "frames": 0}

    def record(job: Job, summary: dict) -> None:
        done[job.task_id][job] = summary["success"]
        for k in stats:
            stats[k] += summary[k]
        if summary["success"] and successes(job.task_id) <= cfg.demos_per_task:
            bar.update(1)
        bar.set_postfix(task=job.task_id, start=job.start, ok=summary["success"])

    if cfg.workers == 1:
        while jobs := next_jobs({}):
            for j in reversed(jobs[1:]):  # one at a time: give the rest back, in order
                pending[j.task_id].insert(0, j)
            record(jobs[0], run_job(cfg, jobs[0]))
    else:
        ctx = get_context("spawn")  # GL contexts do not survive fork
        with ProcessPoolExecutor(cfg.workers, mp_context=ctx, initializer=_worker_init) as pool:
            in_flight = {}
            while True:
                for job in next_jobs(in_flight):
                    in_flight[pool.submit(run_job, cfg, job)] = job
                if not in_flight:
                    break
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in finished:
                    record(in_flight.pop(fut), fut.result())
    bar.close()

    for t, spec in specs.items():
        if t not in done:
            continue
        ordered = [j for j in _candidate_jobs(cfg, t, spec.n_init_states) if done[t].get(j)]
        kept = ordered[: cfg.demos_per_task]
        attempts = len(done[t])
        table[t].update(
            attempts=attempts,
            successes=successes(t),
            rate=successes(t) / attempts if attempts else 0.0,
            demos=len(kept),
        )
        if len(kept) >= cfg.demos_per_task:
            table[t]["file"] = str(_assemble(cfg, t, spec.name, kept))
            table[t]["status"] = "written"
        else:
            table[t]["status"] = f"short: {len(kept)}/{cfg.demos_per_task} demos"
            path = out_dir / f"{spec.name}_demo.hdf5"
            # Still useful: write what there is, clearly counted in num_demos. A file that already
            # holds exactly these demos is kept as it is (rewriting it would stale its trace labels).
            if kept and not _holds_exactly(path, cfg, len(kept)):
                table[t]["file"] = str(_assemble(cfg, t, spec.name, kept))
            elif kept:
                table[t]["file"] = str(path)
    table_stats = {**stats, "wall_s": bar.format_dict.get("elapsed", 0.0)}
    _write_report(cfg, table, table_stats)
    return table


def _write_report(cfg: GenerateConfig, table: dict[int, dict], stats: dict) -> None:
    path = _out_dir(cfg) / REPORT_NAME
    report = {}
    if path.is_file():
        try:
            report = json.loads(path.read_text())
        except json.JSONDecodeError:
            report = {}
    suite_tab = report.setdefault(cfg.suite, {})
    for t, row in table.items():
        if row.get("status") != "exists":
            suite_tab[str(t)] = row
    report.setdefault("_last_run", {})[cfg.suite] = stats
    atomic_write(path, json.dumps(report, indent=1))


def format_table(table: dict[int, dict]) -> str:
    lines = [f"{'task':>4}  {'attempts':>8}  {'successes':>9}  {'rate':>6}  {'demos':>5}  name"]
    for t, row in sorted(table.items()):
        lines.append(
            f"{t:>4}  {row['attempts']:>8}  {row['successes']:>9}  {row['rate']:>6.1%}  "
            f"{row['demos']:>5}  {row['task']}  [{row.get('status', '')}]"
        )
    return "\n".join(lines)


# -- entry points -------------------------------------------------------------------------------
def ensure_dataset(
    suite: str,
    tasks: list[int] | None = None,
    demos_per_task: int = 50,
    allow_short: bool = False,
    **kwargs,
) -> list[Path]:
    """The demo files of `tasks`, generated first where missing or too small (training calls this).

    A task whose expert cannot produce `demos_per_task` successes raises, unless `allow_short`:
    then its file holds the demos there are (tasks with none are left out, with a warning).
    """
    import warnings

    from tracepolicy.envs.libero import get_task

    cfg = GenerateConfig(suite=suite, tasks=tasks, demos_per_task=demos_per_task, **kwargs)
    table = generate(cfg)
    short = {
        t: r["status"] for t, r in table.items() if r.get("status") not in ("exists", "written")
    }
    if short and not allow_short:
        raise RuntimeError(
            f"could not generate {demos_per_task} demos for {suite} tasks {sorted(short)}: {short}; "
            "raise attempts_per_init, lower demos_per_task or pass allow_short=True"
        )
    if short:
        warnings.warn(f"{suite}: fewer than {demos_per_task} demos for tasks {short}", stacklevel=2)
    out = []
    for t in sorted(table):
        path = _out_dir(cfg) / f"{get_task(suite, t).name}_demo.hdf5"
        if path.is_file():
            out.append(path)
    return out


def parse_config(argv: list[str]) -> GenerateConfig:
    """key=value arguments over the structured config: unknown keys and bad types are errors."""
    from tracepolicy.data.cli_args import parse_key_values

    return parse_key_values("generate", GenerateConfig, argv)


def main(argv: list[str]) -> int:
    from tracepolicy.data.cli_args import help_text, wants_help

    if wants_help(argv):
        print(help_text("generate", __doc__, GenerateConfig))
        return 0
    cfg = parse_config(argv)
    table = coverage(cfg) if cfg.coverage_only else generate(cfg)
    print(format_table(table))
    name = "expert_coverage.json" if cfg.coverage_only else REPORT_NAME
    print(f"report: {_out_dir(cfg) / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
