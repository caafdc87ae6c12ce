"""Fresh layouts: the env's own placement sampler, seeded, checked against the official init states."""

import numpy as np
import pytest
from tracepolicy.envs.libero import LiberoEnv, layouts


def _env(suite="libero_goal", task=8):
    return LiberoEnv(suite, task, cameras=("agentview",), resolution=32, render_profile="fast")


@pytest.fixture(scope="module")
def env():
    e = _env()
    yield e
    e.close()


def _scene(env):
    """Everything a layout fixes: the start state, the settled state, the fixtures' poses."""
    return (
        env.start_state.copy(),
        env.get_sim_state(),
        env.sim.model.body_pos.copy(),
        env.sim.model.body_quat.copy(),
    )


@pytest.mark.sim
def test_same_layout_seed_gives_the_same_scene_bit_for_bit(env):
    obs, info = env.reset(options={"layout_seed": 3})
    assert info["layout_seed"] == 3 and info["init_state_id"] is None
    first = _scene(env)
    # Whatever the env showed before (official init states, other layouts), and in a fresh env.
    env.reset(options={"init_state_id": 4})
    env.reset(options={"layout_seed": 7})
    env.reset(options={"layout_seed": 3})
    for a, b in zip(first, _scene(env), strict=True):
        np.testing.assert_array_equal(a, b)
    other = _env()
    try:
        other.reset(options={"layout_seed": 3})
        for a, b in zip(first, _scene(other), strict=True):
            np.testing.assert_array_equal(a, b)
    finally:
        other.close()
    # Other seeds are other layouts, and layout seed k is not init state k.
    env.reset(options={"layout_seed": 4})
    assert not np.array_equal(env.start_state, first[0])
    env.reset(options={"init_state_id": 3})
    np.testing.assert_array_equal(env.start_state, env.spec_task.init_states[3])
    assert env.layout is None


@pytest.mark.sim
def test_sampled_layouts_keep_clear_of_every_official_init_state(env):
    addrs, _ = env._object_qpos_addrs()
    inits = env.spec_task.init_states
    # An official init state is at distance 0 from itself: the check would refuse it.
    assert layouts.nearest_init_state(inits[17], inits, addrs) == (17, 0.0)
    for seed in range(5):
        env.reset(options={"layout_seed": seed})
        k, d = layouts.nearest_init_state(env.start_state, inits, addrs)
        assert d > layouts.OVERLAP_TOLERANCE_M
        assert (k, d) == (env.layout.nearest_init_state_id, env.layout.nearest_distance_m)
        # The objects really moved: a layout is not an official state with the robot shifted.
        assert d > 1e-3


@pytest.mark.sim
def test_a_draw_that_coincides_is_refused_and_the_next_draw_is_recorded(env, monkeypatch):
    env.reset(options={"layout_seed": 0})
    plain = env.layout
    assert plain.draw == 0 and plain.refused == ()
    # A tolerance just past the first draw's distance makes that draw coincide.
    monkeypatch.setattr(layouts, "OVERLAP_TOLERANCE_M", plain.nearest_distance_m + 1e-9)
    env.reset(options={"layout_seed": 0})
    kept = env.layout
    assert kept.draw >= 1 and kept.nearest_distance_m > layouts.OVERLAP_TOLERANCE_M
    assert kept.refused[0] == {
        "draw": 0,
        "init_state_id": plain.nearest_init_state_id,
        "distance_m": plain.nearest_distance_m,
    }
    assert not np.array_equal(kept.state, plain.state)
    assert kept.attrs()["tracepolicy_layout_refused"] == list(kept.refused)
    # Nothing clears a tolerance of 10 m: a clear error naming the task and the seed.
    monkeypatch.setattr(layouts, "OVERLAP_TOLERANCE_M", 10.0)
    with pytest.raises(layouts.LayoutError, match="libero_goal task 8 layout seed 0: all 20 draws"):
        env.reset(options={"layout_seed": 0})


@pytest.mark.sim
def test_a_sampler_that_misplaces_objects_on_fixtures_is_refused():
    # libero_spatial task 9 starts the bowl on the cabinet; LIBERO's sampler, under the env's soft
    # reset, puts it 0.9 m above the cabinet top.
    env = _env("libero_spatial", 9)
    try:
        with pytest.raises(layouts.LayoutError, match="akita_black_bowl_1 at z="):
            env.reset(options={"layout_seed": 0})
    finally:
        env.close()


@pytest.mark.sim
def test_layout_seed_and_init_state_are_exclusive(env):
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"layout_seed": 1, "init_state_id": 1})
    with pytest.raises(ValueError, match="layout_seed"):
        env.reset(options={"layout_seed": -1})
