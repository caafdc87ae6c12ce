"""The privileged oracle planner: the trace the ground-truth labels would give, from the live state.

From the live env's current state, the scripted expert runs forward in a separate physics-only copy
of the same task (same init state, so the same fixture layout; state copied with get/set_sim_state)
to the end of its current stage. The recorded states then go through exactly the labeller's code
(`tracepolicy.data.labels`: replay, the manipulated body's path, projection into the upright
agentview camera, `make_trace`, normalisation, the gripper fallback for parts that barely move),
so the oracle is the upper bound for a policy trained on those labels.

The live state comes from `context.env` (a `LiberoEnv`) or, for envs in other processes, from
`context.sim_state` (a flattened state) with `context.suite/task_id/init_state_id`.

A query simulates up to `max_steps` expert steps (seconds on a CPU), and a re-queried evaluation asks
one per env every K steps, so with `workers=N` a batch of queries runs in N processes, each with its
own shadow env. Every query is a function of (init state, live state, step) alone, so the traces are
the same whichever process plans them.
"""

from __future__ import annotations

import multiprocessing
import time
import zlib
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np
from tracepolicy.planners.base import PlanContext, Planner, PlanRequest, Trace, check_image

from tracepolicy.data import labels, sidecar
from tracepolicy.data.experts import GENERATOR_VERSION


class OraclePlanner(Planner):
    name = "oracle"
    needs_env = True  # the harness hands it the live env (or the live state) in PlanContext

    def __init__(
        self, max_steps: int = 300, seed: int = 0, render_profile: str = "fast", workers: int = 1
    ):
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.max_steps = int(max_steps)
        self.seed = int(seed)
        self.render_profile = render_profile
        self.workers = int(workers)  # not in settings(): it changes the speed, not the traces
        self._shadow = None  # LiberoEnv of the last task planned, reused across queries
        self._shadow_key = None
        self._pool: ProcessPoolExecutor | None = None

    def settings(self) -> dict:
        return {
            "max_steps": self.max_steps,
            "seed": self.seed,
            "labeller_version": sidecar.LABELLER_VERSION,
            # The expert's plans are the traces: a changed expert must not be served stale cached ones.
            "expert_version": GENERATOR_VERSION,
        }

    # -- the live state ----------------------------------------------------------------------
    @staticmethod
    def _live(context: PlanContext | None):
        """(suite, task_id, init_state_id, flat state) of the env the query is about."""
        if context is None:
            raise ValueError("the oracle needs a PlanContext with the env (or its sim_state)")
        env = context.env
        state = context.sim_state
        suite, task_id, init_id = context.suite, context.task_id, context.init_state_id
        if env is not None:
            state = env.get_sim_state()
            suite, task_id = env.spec_task.suite, env.spec_task.task_id
            init_id = env.init_state_id if env.init_state_id is not None else init_id
        if state is None or suite is None or task_id is None or init_id is None:
            raise ValueError(
                "the oracle needs context.env (a LiberoEnv after reset), or context.sim_state "
                "with suite, task_id and init_state_id"
            )
        return suite, int(task_id), int(init_id), np.asarray(state, dtype=np.float64)

    def _shadow_env(self, suite: str, task_id: int, size: tuple[int, int]):
        from tracepolicy.envs.libero import LiberoEnv

        key = (suite, task_id, size)
        if self._shadow_key != key:
            self.close()
            self._shadow = LiberoEnv(
                suite,
                task_id,
                cameras=(sidecar.CAMERA,),
                resolution=size,
                render_profile=self.render_profile,
                max_episode_steps=10**6,
            )
            self._shadow_key = key
        return self._shadow

    # -- planning ----------------------------------------------------------------------------
    def rollout_stage(
        self, suite: str, task_id: int, init_id: int, state: np.ndarray, size, step=0
    ):
        """Run the expert from ``state`` to the end of its current stage in the shadow env.
        Returns (states (n, S), the stage as a ``sidecar.Stage`` over those states, whether the
        expert completed the stage)."""
        from tracepolicy.data.experts import ScriptedExpert

        env = self._shadow_env(suite, task_id, size)
        env.reset(options={"init_state_id": init_id})  # same init state -> same fixture layout
        env.set_sim_state(state)
        seed = zlib.crc32(f"{self.seed}/{suite}/{task_id}/{init_id}/{step}".encode())
        expert = ScriptedExpert(env.robosuite_env, seed, env.spec_task.name, env.instruction)
        # Stages already achieved in the live scene are skipped (a re-query after stage one).
        pending = [s for s in expert.stages if not env.robosuite_env._eval_predicate(s.predicate)]
        stage = (pending or expert.stages[-1:])[0]
        states = [env.get_sim_state()]
        completed = not pending
        if pending:
            expert.stages = pending
            stream = expert.actions()
            for _ in range(self.max_steps):
                action = next(stream)
                if expert.current_stage != 0:  # the expert moved on: the stage is over
                    completed = expert.failed_stage is None
                    break
                _, _, terminated, _, info = env.step_physics(np.clip(action, -1.0, 1.0))
                states.append(env.get_sim_state())
                if terminated or info["is_success"]:
                    completed = bool(info["is_success"])
                    break
        states = np.asarray(states)
        st = sidecar.Stage(stage.kind, stage.object, stage.target, 0, len(states))
        return states, st, completed

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        start = time.perf_counter()
        img = check_image(image)
        suite, task_id, init_id, state = self._live(context)
        size = tuple(int(v) for v in img.shape[:2])
        states, stage, completed = self.rollout_stage(
            suite, task_id, init_id, state, size, step=context.step if context else 0
        )
        env = self._shadow
        out = labels.label_demo(env.sim, env.camera_model(sidecar.CAMERA), states, [stage])
        return Trace(
            points=out.trace_once[0],
            valid=True,
            latency_s=time.perf_counter() - start,
            meta={
                "stage": stage.to_dict(),
                "fallback": bool(out.fallback_once[0]),
                "rollout_steps": len(states) - 1,
                "stage_completed": completed,  # False: the expert failed or ran out of steps
            },
        )

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        requests = list(requests)
        if self.workers <= 1 or len(requests) <= 1:
            return super().plan_batch(requests)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),  # MuJoCo/GL state must not fork
                initializer=_start_worker,
                initargs=(self.max_steps, self.seed, self.render_profile),
            )
        futures = []
        for r in requests:
            try:  # a live env cannot cross processes: send its flat state instead
                suite, task_id, init_id, state = self._live(r.context)
            except ValueError as exc:
                futures.append(Trace.failed("error", error=f"{type(exc).__name__}: {exc}"))
                continue
            ctx = PlanContext(
                suite=suite,
                task_id=task_id,
                init_state_id=init_id,
                step=r.context.step,
                sim_state=state,
            )
            futures.append(self._pool.submit(_plan_in_worker, r.image, r.instruction, ctx))
        try:
            return [f if isinstance(f, Trace) else f.result() for f in futures]
        except BrokenProcessPool:  # a worker died (e.g. MuJoCo crashed): start afresh next batch
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
            raise

    def close(self) -> None:
        if self._shadow is not None:
            self._shadow.close()
        self._shadow, self._shadow_key = None, None
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


_WORKER_PLANNER: OraclePlanner | None = None  # one per worker process, with its own shadow env


def _start_worker(max_steps: int, seed: int, render_profile: str) -> None:
    global _WORKER_PLANNER
    from tracepolicy.workers import exit_with_parent

    exit_with_parent()  # the pool is made in the evaluation's main thread, which outlives it
    _WORKER_PLANNER = OraclePlanner(max_steps=max_steps, seed=seed, render_profile=render_profile)


def _plan_in_worker(image: np.ndarray, instruction: str, context: PlanContext) -> Trace:
    return _WORKER_PLANNER.safe_plan(image, instruction, context)
