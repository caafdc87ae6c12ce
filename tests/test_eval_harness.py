"""The closed-loop harness on the real LIBERO simulator: protocol order, init-state sequence,
identical episodes across arms, the trace schedule, resume after an interruption."""

import json

import numpy as np
import pytest
from tracepolicy.planners import Planner, Trace

from tracepolicy.eval.compare import compare_runs
from tracepolicy.eval.harness import EvalSettings, episode_seed, evaluate
from tracepolicy.eval.policies import ScriptedPolicy

pytestmark = pytest.mark.sim

SUITE, TASK = "libero_goal", 8
LIMIT = 16  # two 8-action chunks per episode keeps each episode ~1 s


def _actions():
    acts = np.zeros((LIMIT, 7), np.float32)
    acts[:, 2] = 0.5  # move up: a visible, deterministic motion
    acts[:, 6] = -1.0
    return acts


class LinePlanner(Planner):
    """A real (if simple) planner: a straight line from the image centre to the right edge,
    shifted by the query step so each query is distinguishable."""

    name = "line"

    def __init__(self):
        self.calls = []

    def plan(self, image, instruction, context=None):
        self.calls.append((context.init_state_id, context.step, image.shape))
        xs = np.linspace(0.5, 0.9, 8)
        ys = np.full(8, 0.5 + 0.01 * context.step)
        return Trace(np.stack([xs, ys], 1).astype(np.float32), latency_s=0.001)


class BrokenPlanner(Planner):
    name = "broken"

    def plan(self, image, instruction, context=None):
        raise RuntimeError("planner server down")


def _settings(**kw):
    base = dict(
        suite=SUITE,
        tasks=[TASK],
        episodes_per_task=3,
        max_episode_steps=LIMIT,
        videos_per_task=0,
        render_profile="fast",
    )
    return EvalSettings(**{**base, **kw})


def _episodes(folder):
    return [json.loads(ln) for ln in (folder / "episodes.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def dp_arm(tmp_path_factory):
    out = tmp_path_factory.mktemp("dp")
    policy = ScriptedPolicy(_actions(), cameras=("agentview",), resolution=32, record=True)
    summary = evaluate(policy, None, _settings(videos_per_task=1), out, label="DP", progress=False)
    return out, policy, summary


@pytest.fixture(scope="module")
def trace_arm(tmp_path_factory):
    out = tmp_path_factory.mktemp("trace")
    policy = ScriptedPolicy(
        _actions(), cameras=("agentview",), resolution=32, trace_mode="tokens", record=True
    )
    planner = LinePlanner()
    summary = evaluate(
        policy, planner, _settings(requery_every=6), out, label="DP+line", progress=False
    )
    return out, policy, planner, summary


def test_protocol_order_and_init_state_sequence(dp_arm):
    from tracepolicy.envs.libero import LiberoEnv

    out, policy, summary = dp_arm
    eps = _episodes(out)
    assert [e["init_state_id"] for e in eps] == [0, 1, 2]  # in order, one each
    assert [e["env_init_state_id"] for e in eps] == [0, 1, 2]  # what the env itself reported
    assert [e["seed"] for e in eps] == [episode_seed(0, SUITE, TASK, k) for k in range(3)]
    assert all(e["length"] == LIMIT and e["limit"] == LIMIT and not e["success"] for e in eps)
    # "put the bowl on the plate": one goal condition, not met by moving the empty hand up
    assert all(e["goals_total"] == 1 and e["goals_met_max"] == 0 for e in eps)
    assert summary["tasks"][0]["goal_progress"] == 0.0
    # nor does it do another task of the kitchen scene (recorded, and empty)
    assert all(e["other_tasks_done"] == [] for e in eps)
    assert summary["tasks"][0]["wrong_task"]["episodes"] == 0
    assert len(policy.seen) == 3 * 2  # two chunks per 16-step episode
    # The first frame each episode showed the policy is the settled init state k of a fresh env.
    env = LiberoEnv(SUITE, TASK, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        for k in range(3):
            obs, info = env.reset(options={"init_state_id": k})
            first = policy.seen[2 * k]
            assert info["step"] == 0
            np.testing.assert_allclose(first["state"][0, -1], obs["state"], atol=1e-6)
            np.testing.assert_array_equal(
                first["images.agentview"][0, -1], obs["images"]["agentview"]
            )
            # history at t = 0 is the first frame repeated (n_obs = 2)
            np.testing.assert_array_equal(
                first["images.agentview"][0, 0], first["images.agentview"][0, 1]
            )
        # The second chunk sees two consecutive frames after 8 scripted steps: the arm moved up.
        second = policy.seen[1]
        assert (
            second["state"][0, 1, 2] > second["state"][0, 0, 2] > policy.seen[0]["state"][0, 1, 2]
        )
    finally:
        env.close()
    assert summary["suites"][SUITE]["episodes"] == 3
    assert (out / eps[0]["video"]).stat().st_size > 1000 and eps[1]["video"] is None


def test_both_arms_receive_identical_init_states(dp_arm, trace_arm):
    dp_out, dp_policy = dp_arm[0], dp_arm[1]
    tr_out, tr_policy = trace_arm[0], trace_arm[1]
    check = compare_runs([dp_out, tr_out])["identical_episodes"]
    assert check["identical"] and check["start_states_checked"], check
    for a, b in zip(dp_policy.seen[::2], tr_policy.seen[::2], strict=True):
        np.testing.assert_array_equal(a["images.agentview"], b["images.agentview"])
        np.testing.assert_array_equal(a["state"], b["state"])


def test_trace_schedule_queries_at_multiples_of_k(trace_arm):
    out, policy, planner, summary = trace_arm
    # K = 6 over 16 steps: queries at steps 0, 6, 12 (the chunks are split to see those frames).
    assert [(k, s) for k, s, _ in planner.calls] == [(k, s) for k in range(3) for s in (0, 6, 12)]
    assert all(shape == (32, 32, 3) for *_, shape in planner.calls)
    eps = _episodes(out)
    assert all(e["planner_queries"] == 3 and e["planner_failures"] == 0 for e in eps)
    # Chunk 0 (t = 0) used the t = 0 trace; chunk 1 (t = 8) the one made at step 6.
    first, second = policy.seen[0], policy.seen[1]
    assert first["trace_valid"].all() and second["trace_valid"].all()
    assert first["trace"][0, 0, 1] == pytest.approx(0.5) and second["trace"][
        0, 0, 1
    ] == pytest.approx(0.56)
    assert summary["tasks"][0]["planner_queries"] == 9
    assert json.loads((out / "run.json").read_text())["planner"]["name"] == "line"


def test_the_trace_alone_needs_a_policy_that_can_drop_its_instruction(tmp_path):
    policy = ScriptedPolicy(
        _actions(), cameras=("agentview",), resolution=32, trace_mode="tokens", record=True
    )
    settings = _settings(episodes_per_task=1, instruction=False)
    with pytest.raises(ValueError, match="language_dropout"):
        evaluate(policy, LinePlanner(), settings, tmp_path / "a", progress=False)
    policy.no_instruction = "a learned vector"  # what TracePolicy has when trained with dropout
    evaluate(policy, LinePlanner(), settings, tmp_path / "b", progress=False)
    assert policy.seen and all(batch["drop_instruction"].all() for batch in policy.seen)
    # With the instruction (the default) nothing is dropped.
    policy.seen.clear()
    evaluate(policy, LinePlanner(), _settings(episodes_per_task=1), tmp_path / "c", progress=False)
    assert policy.seen and all("drop_instruction" not in batch for batch in policy.seen)


class NanOnSecondEpisode(ScriptedPolicy):
    """Emits NaN actions in the second chunk of its second episode (a diverged network)."""

    def __init__(self, **kw):
        super().__init__(_actions(), **kw)
        self.episodes = 0

    def reset(self):
        super().reset()
        self.episodes += 1

    def predict_action_chunk(self, obs_batch):
        out = super().predict_action_chunk(obs_batch)
        if self.episodes == 2 and self._steps[0] == 16:
            out = out.copy()
            out[:, 3] = np.nan
        return out


def test_planner_failures_and_bad_actions_are_counted_not_fatal(tmp_path):
    policy = NanOnSecondEpisode(
        cameras=("agentview",), resolution=32, trace_mode="tokens", record=True
    )
    summary = evaluate(
        policy, BrokenPlanner(), _settings(episodes_per_task=2), tmp_path, progress=False
    )
    ep0, ep1 = _episodes(tmp_path)
    assert ep0["length"] == LIMIT and ep0["planner_failures"] == 1 and ep0["policy_error"] is None
    assert ep0["planner_failure_kinds"] == {"error": 1}
    assert not policy.seen[0]["trace_valid"].any()  # the policy got no trace, and ran on
    assert ep1["policy_error"] == "non-finite actions at step 8" and ep1["length"] == 8
    assert not ep1["success"] and ep1["sim_error"] is None
    s = summary["suites"][SUITE]
    assert s["planner_failures"] == 2 and s["policy_errors"] == 1 and s["episodes"] == 2


class CrashingPolicy(ScriptedPolicy):
    """Dies (like a killed job) on its n-th chunk."""

    def __init__(self, crash_at, **kw):
        super().__init__(_actions(), **kw)
        self.crash_at, self.calls = crash_at, 0

    def predict_action_chunk(self, obs_batch):
        self.calls += 1
        if self.calls == self.crash_at:
            raise KeyboardInterrupt("interrupted")
        return super().predict_action_chunk(obs_batch)


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    out = tmp_path_factory.mktemp("resume")
    kw = dict(cameras=("agentview",), resolution=32)
    with pytest.raises(KeyboardInterrupt):
        evaluate(
            CrashingPolicy(crash_at=4, **kw), None, _settings(), out, label="DP", progress=False
        )
    first = (out / "episodes.jsonl").read_text().splitlines()
    policy = ScriptedPolicy(_actions(), record=True, **kw)
    summary = evaluate(policy, None, _settings(), out, label="DP", progress=False)
    return out, first, policy, summary, kw


def test_resume_after_interruption(resumed, dp_arm):
    out, first, policy, summary, kw = resumed
    assert len(first) == 1  # episode 0 finished; episode 1 died in its second chunk
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert lines[0] == first[0]  # kept as it was
    assert [json.loads(ln)["init_state_id"] for ln in lines] == [
        0,
        1,
        2,
    ]  # nothing twice, nothing lost
    assert len(policy.seen) == 2 * 2  # only episodes 1 and 2 ran again
    assert summary["suites"][SUITE]["episodes"] == 3
    assert json.loads((out / "summary.json").read_text())["num_episodes"] == 3
    # Same episodes (init states, seeds) as the run that was never interrupted.
    ref = {(e["init_state_id"], e["seed"]) for e in _episodes(dp_arm[0])}
    assert {(e["init_state_id"], e["seed"]) for e in _episodes(out)} == ref
    # A finished run reruns nothing; a different evaluation in the same folder is refused.
    again = ScriptedPolicy(_actions(), record=True, **kw)
    evaluate(again, None, _settings(), out, label="DP", progress=False)
    assert again.seen == []
    with pytest.raises(ValueError, match="different evaluation"):
        evaluate(again, None, _settings(seed=1), out, label="DP", progress=False)


def test_resumed_run_starts_from_the_same_sim_states(resumed, dp_arm):
    """An episode's start does not depend on what its env ran before (nor on an interruption)."""
    check = compare_runs([dp_arm[0], resumed[0]])["identical_episodes"]
    assert check["identical"], check


@pytest.mark.slow
def test_parallel_envs_run_the_same_protocol(tmp_path, dp_arm):
    """num_envs = 2: one AsyncVectorEnv for the task, per-env init states, a done mask."""
    policy = ScriptedPolicy(
        _actions(), cameras=("agentview",), resolution=32, trace_mode="tokens", record=True
    )
    planner = LinePlanner()
    summary = evaluate(
        policy, planner, _settings(num_envs=2, requery_every=6), tmp_path, progress=False
    )
    eps = _episodes(tmp_path)
    assert [e["init_state_id"] for e in eps] == [0, 1, 2]
    assert [e["env_init_state_id"] for e in eps] == [0, 1, 2]
    assert all(e["length"] == LIMIT and e["planner_queries"] == 3 for e in eps)
    # Batches of 2 then 1 (the last env idles); each chunk is predicted for the whole batch.
    assert [len(b["instruction"]) for b in policy.seen] == [2, 2, 1, 1]
    # Same first frames and start states as the serial run (other env, other episode order).
    np.testing.assert_array_equal(
        policy.seen[0]["images.agentview"][:, 0],
        np.concatenate([dp_arm[1].seen[j]["images.agentview"][:, 0] for j in (0, 2)]),
    )
    assert [e["start_state_sha1"] for e in eps] == [
        e["start_state_sha1"] for e in _episodes(dp_arm[0])
    ]
    assert sorted(c[:2] for c in planner.calls) == [(k, s) for k in range(3) for s in (0, 6, 12)]
    assert summary["suites"][SUITE]["episodes"] == 3


def test_a_lifted_trace_policy_gets_the_depth_under_each_new_trace(tmp_path, trace_arm):
    """Through the vector env's workers too (two envs, two init states)."""
    from tracepolicy.envs.libero import LiberoEnv

    from tracepolicy.traces import depth_at_point

    policy = ScriptedPolicy(
        _actions(),
        cameras=("agentview",),
        resolution=32,
        trace_mode="tokens",
        record=True,
        trace_depth=True,
    )
    settings = _settings(episodes_per_task=2, requery_every=8, num_envs=2)
    evaluate(policy, LinePlanner(), settings, tmp_path, progress=False)
    assert len(policy.seen) == 2  # two chunks, both envs in one batch
    depths = np.stack([b["trace_depth"] for b in policy.seen])  # (chunk, env)
    env = LiberoEnv(SUITE, TASK, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        first = []
        for k in (0, 1):
            env.reset(options={"init_state_id": k})
            first.append(depth_at_point(env.render_depth("agentview"), [0.5, 0.5]))
    finally:
        env.close()
    # The trace of step 0 starts at the image centre: its depth is each env's first frame's there;
    # the query at step 8 starts lower in the image, on nearer table, with its own depth.
    np.testing.assert_allclose(depths[0], first, rtol=1e-5)
    assert np.isfinite(depths).all() and (depths[1] < depths[0]).all()
    # A policy that does not lift its trace is given no depth.
    assert all("trace_depth" not in b for b in trace_arm[1].seen)
