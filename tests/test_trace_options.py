"""The trace-conditioning options: gripper frame, late fusion, local condition, auxiliary head,
trace dropout and guidance. Each must change what the policy computes in the stated way only."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_policy_model import INSTRUCTIONS, STATS, make_batch, predict, tiny_config

from tracepolicy.policy import TracePolicy
from tracepolicy.policy.trace_conditioning import (
    METRIC_SCALE,
    gripper_image_xy,
    lift_trace,
    lifted_trace_numbers,
    trace_numbers,
)
from tracepolicy.policy.unet import ConditionalUnet1d

# A camera 1 m above the origin looking down: normalised xy = 0.5 + world xy (y flipped by the
# projection below); depth 1 for every point at z = 0.
PROJECTION = [[1.0, 0.0, 0.0, 0.5], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]]
PROJECTIONS = {k: PROJECTION for k in INSTRUCTIONS}


def gripper_config(**overrides):
    return tiny_config(
        **{"trace_mode": "tokens", "trace_frame": "gripper", "scene_projections": PROJECTIONS}
        | overrides
    )


def test_gripper_image_xy_matches_a_camera_model_projection():
    from tracepolicy.envs.libero.camera import CameraModel

    rng = np.random.default_rng(0)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = [0.1, -0.2, 3.0]
    cam = CameraModel(
        "cam", np.array([[90.0, 0, 64], [0, 90.0, 48], [0, 0, 1]]), world_to_camera, 96, 128
    )
    points = rng.normal(size=(5, 3)) * 0.3
    expected = cam.project(points).normalized(96, 128)
    P = torch.tensor(cam.normalized_projection_matrix, dtype=torch.float64)[None]
    got = gripper_image_xy(torch.tensor(points)[None], P)[0].numpy()
    np.testing.assert_allclose(got, expected, atol=1e-9)


def test_gripper_frame_reads_the_trace_relative_to_the_gripper():
    torch.manual_seed(0)
    policy = TracePolicy(gripper_config(), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    # Moving the gripper changes the action even where the state's own features are held fixed:
    # the token path sees trace - gripper, so the same trace reads differently.
    moved = dict(batch, state=batch["state"].clone())
    moved["state"][..., 0] += 0.3
    image_frame = TracePolicy(tiny_config(trace_mode="tokens"), STATS).eval()
    tokens = policy.trace_tokens
    cond = policy.conditions(batch)["global"]
    cond_moved = policy.conditions(moved)["global"]
    start = policy.cfg.n_obs_steps * (
        policy.cfg.state_dim + len(policy.cfg.cameras) * policy.cfg.encoder_feature_dim
    )
    token_part = slice(start, start + policy.cfg.condition_dim)
    assert not torch.allclose(cond[:, token_part], cond_moved[:, token_part])
    # ... while an image-frame policy's trace tokens ignore the gripper.
    c0 = image_frame.conditions(batch)["global"][:, token_part]
    c1 = image_frame.conditions(moved)["global"][:, token_part]
    assert torch.equal(c0, c1)
    assert tokens.point_proj.in_features == 2 + 2 * policy.cfg.n_obs_steps


def test_gripper_frame_names_an_instruction_without_a_scene_projection():
    policy = TracePolicy(gripper_config(scene_projections={INSTRUCTIONS[0]: PROJECTION}), STATS)
    batch = make_batch(policy.cfg, 2)
    with pytest.raises(KeyError, match="no scene projection for instruction 'open the top drawer'"):
        policy.conditions(batch)


def test_trace_numbers_are_offsets_from_the_newest_gripper_position_and_zero_when_missing():
    points = torch.full((2, 8, 2), 0.6)
    gripper = torch.tensor([[[0.0, 0.0], [0.5, 0.5]]] * 2)
    numbers = trace_numbers(points, torch.tensor([True, False]), gripper)
    assert numbers.shape == (2, 17)
    assert torch.allclose(numbers[0, :16], torch.full((16,), 0.1 * 4.0))
    assert numbers[0, 16] == 1 and torch.all(numbers[1] == 0)


def _table_camera(seed=0):
    """A camera 1.2 m in front of and 1 m above the origin, looking down at it (as agentview
    looks at the table), at 96 x 128 px."""
    from tracepolicy.envs.libero.camera import CameraModel

    eye, target = np.array([1.2, 0.1, 1.0]), np.zeros(3)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = np.stack([right, down, forward])
    world_to_camera[:3, 3] = -world_to_camera[:3, :3] @ eye
    return CameraModel(
        "cam", np.array([[110.0, 0, 64], [0, 110.0, 48], [0, 0, 1]]), world_to_camera, 96, 128
    )


def test_a_lifted_trace_puts_every_point_on_its_ray_at_the_first_points_depth():
    cam = _table_camera()
    rng = np.random.default_rng(1)
    points = rng.uniform(0.1, 0.9, (8, 2))
    P = torch.tensor(cam.normalized_projection_matrix)[None]
    lifted = lift_trace(torch.tensor(points)[None], torch.tensor([1.4]), P)[0].numpy()
    back = cam.project(lifted)
    np.testing.assert_allclose(back.normalized(96, 128), points, atol=1e-9)
    np.testing.assert_allclose(back.depth, 1.4, atol=1e-9)
    # A path of an object moving at one camera depth comes back exactly, in world coordinates.
    path = cam.camera_to_world[:3, :3] @ np.c_[rng.uniform(-0.3, 0.3, (8, 2)), np.full(8, 1.5)].T
    path = path.T + cam.camera_to_world[:3, 3]
    proj = cam.project(path)
    lifted = lift_trace(torch.tensor(proj.normalized(96, 128))[None], torch.tensor([1.5]), P)
    np.testing.assert_allclose(lifted[0].numpy(), path, atol=1e-9)


def gripper3d_config(**overrides):
    # Lifting needs a perspective camera (PROJECTION above has no depth row).
    table = _table_camera().normalized_projection_matrix.tolist()
    projections = {k: table for k in INSTRUCTIONS}
    return gripper_config(
        **{"trace_frame": "gripper3d", "scene_projections": projections} | overrides
    )


def _depth_batch(cfg, b=2, depth=1.0):
    batch = make_batch(cfg, b)
    batch["trace_depth"] = torch.full((b,), depth)
    return batch


def test_a_lifted_trace_is_read_as_metric_offsets_from_the_end_effector():
    torch.manual_seed(0)
    cfg = gripper3d_config(trace_late_fusion=True, trace_local_cond=True)
    policy = TracePolicy(cfg, STATS).eval()
    assert policy.trace_tokens.point_proj.in_features == 2 + 3 * cfg.n_obs_steps
    assert cfg.trace_number_dim == 3 * 8 + 1
    batch = _depth_batch(cfg)
    base = policy.conditions(batch)
    # Another depth moves the lifted points, another end effector moves the offsets: both change
    # what the UNet is given, through the tokens, late fusion and the local condition alike.
    for changed in (_depth_batch(cfg, depth=1.3), dict(batch, state=batch["state"] + 0.2)):
        other = policy.conditions(changed)
        for key in ("late", "local"):
            assert not torch.allclose(base[key], other[key])
    # The late numbers are the lifted points minus the newest end-effector position, scaled.
    points = batch["trace"].float()
    table = torch.tensor(_table_camera().normalized_projection_matrix).float()
    lifted = lift_trace(points, batch["trace_depth"], table.expand(2, 3, 4))
    expected = (lifted - batch["state"][:, -1:, :3]) * METRIC_SCALE
    torch.testing.assert_close(base["late"][:, :-1], expected.flatten(1))


def test_a_lifted_trace_without_a_usable_depth_counts_as_no_trace():
    torch.manual_seed(0)
    cfg = gripper3d_config(trace_late_fusion=True)
    policy = TracePolicy(cfg, STATS).eval()
    no_depth = _depth_batch(cfg, depth=float("nan"))
    no_trace = dict(_depth_batch(cfg), trace_valid=torch.zeros(2, dtype=torch.bool))
    a, b = policy.conditions(no_depth), policy.conditions(no_trace)
    assert torch.isfinite(a["global"]).all() and torch.equal(a["late"], b["late"])
    torch.testing.assert_close(a["global"], b["global"])
    with pytest.raises(KeyError, match="trace_depth"):
        policy.conditions(make_batch(cfg, 2))
    numbers = lifted_trace_numbers(
        torch.ones(2, 8, 3), torch.tensor([True, False]), torch.zeros(2, 2, 3)
    )
    assert numbers.shape == (2, 25) and torch.all(numbers[1] == 0) and numbers[0, -1] == 1


def test_a_lifted_trace_policy_trains_and_samples_with_guidance():
    torch.manual_seed(0)
    cfg = gripper3d_config(trace_late_fusion=True, trace_dropout=0.2, trace_guidance=2.0)
    policy = TracePolicy(cfg, STATS)
    batch = _depth_batch(cfg)
    loss = policy.compute_loss(batch)
    loss.backward()
    grads = [p.grad for p in policy.trace_tokens.parameters() if p.grad is not None]
    assert torch.isfinite(loss) and grads and all(torch.isfinite(g).all() for g in grads)
    actions = predict(policy.eval(), batch)
    assert actions.shape[0] == 2 and torch.isfinite(actions).all()


def test_late_fusion_drives_only_the_last_two_blocks():
    torch.manual_seed(0)
    unet = ConditionalUnet1d(7, 10, [16, 32], 5, 4, 16, late_cond_dim=17)
    cond = torch.randn(3, 10)
    a = unet.global_film(cond, torch.zeros(3, 17))
    b = unet.global_film(cond, torch.randn(3, 17))
    changed = (a != b).any(dim=0)
    widths = unet.film_widths
    assert not changed[: sum(widths[:-2])].any()
    assert changed[sum(widths[:-2]) :].all()
    with pytest.raises(ValueError, match="late fusion"):
        unet.global_film(cond)


def test_local_condition_changes_the_prediction_and_is_required():
    torch.manual_seed(0)
    unet = ConditionalUnet1d(7, 10, [16, 32], 5, 4, 16, local_cond_dim=18)
    sample, steps, cond = torch.randn(2, 16, 7), torch.tensor([3, 5]), torch.randn(2, 10)
    local = unet.local_features(torch.randn(2, 16, 18))
    assert local.shape == (2, 2, 16, 16)
    out = unet(sample, steps, global_cond=cond, local=local)
    assert not torch.allclose(out, unet(sample, steps, global_cond=cond, local=local * 0))
    with pytest.raises(ValueError, match="local"):
        unet(sample, steps, global_cond=cond)


@pytest.mark.parametrize(
    "options",
    [
        dict(trace_late_fusion=True),
        dict(trace_local_cond=True),
        dict(trace_late_fusion=True, trace_local_cond=True, trace_guidance=2.0),
    ],
)
def test_every_trace_path_changes_the_action(options):
    torch.manual_seed(0)
    policy = TracePolicy(gripper_config(**options), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    other = dict(batch, trace=torch.flip(batch["trace"], dims=[1]) * 0.5 + 0.2)
    assert not torch.allclose(predict(policy, batch), predict(policy, other))
    # Sampling is reproducible with the traced denoiser (second call) as with the first.
    assert torch.equal(predict(policy, batch), predict(policy, batch))


def test_guidance_extrapolates_from_the_no_trace_prediction():
    """w = 0 samples the no-trace model, w = 1 the trace model; other w lie on their line per step."""
    torch.manual_seed(0)
    cfg = gripper_config(trace_late_fusion=True)
    policy = TracePolicy(cfg, STATS).eval()
    batch = make_batch(cfg, 2)
    no_trace = dict(batch, trace_valid=torch.zeros(2, dtype=torch.bool))
    policy.cfg.trace_guidance = 0.0
    assert torch.allclose(predict(policy, batch), predict(policy, no_trace), atol=1e-5)
    policy.cfg.trace_guidance = 1.0
    plain = predict(policy, batch)
    policy.cfg.trace_guidance = 1.0 + 1e-9  # the guided code path with weight ~1
    assert torch.allclose(predict(policy, batch), plain, atol=1e-5)
    policy.cfg.trace_guidance = 3.0
    assert not torch.allclose(predict(policy, batch), plain, atol=1e-3)


def test_trace_dropout_replaces_traces_in_training_only():
    torch.manual_seed(0)
    cfg = tiny_config(trace_mode="tokens", trace_dropout=0.5)
    policy = TracePolicy(cfg, STATS)
    batch = make_batch(cfg, 64)
    policy.eval()
    # The dropped rows' condition equals the no-trace condition; the kept rows' the trace one.
    drop = torch.arange(64) % 2 == 0
    cond = policy.conditions(batch, drop_trace=drop)["global"]
    none = policy.conditions(dict(batch, trace_valid=torch.zeros(64, dtype=torch.bool)))["global"]
    full = policy.conditions(batch)["global"]
    assert torch.equal(cond[drop], none[drop]) and torch.equal(cond[~drop], full[~drop])
    # In training mode compute_loss draws the drop mask itself: the loss then differs from a
    # no-dropout copy of the same weights under the same noise.
    twin = TracePolicy(tiny_config(trace_mode="tokens"), STATS)
    twin.load_state_dict(policy.state_dict())
    policy.train(), twin.train()
    torch.manual_seed(1)
    with_dropout = policy.compute_loss(batch)
    torch.manual_seed(1)
    without = twin.compute_loss(batch)
    assert not torch.allclose(with_dropout, without)


def test_auxiliary_head_learns_the_trace_from_the_observation():
    torch.manual_seed(0)
    cfg = tiny_config(trace_mode="none", trace_aux_weight=1.0, crop_ratio=1.0)
    policy = TracePolicy(cfg, STATS)
    batch = make_batch(cfg, 8)
    cond = policy.conditions(batch)
    first = float(policy.trace_prediction_loss(batch, cond))
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for _ in range(150):
        optimizer.zero_grad()
        policy.trace_prediction_loss(batch, policy.conditions(batch)).backward()
        optimizer.step()
    last = float(policy.trace_prediction_loss(batch, policy.conditions(batch)))
    assert last < 0.1 * first
    # Invalid traces carry no target; the head's term is then zero.
    invalid = dict(batch, trace_valid=torch.zeros(8, dtype=torch.bool))
    assert float(policy.trace_prediction_loss(invalid, policy.conditions(invalid))) == 0.0
    # The head never reads the trace: its input is the same for any trace.
    other = dict(batch, trace=torch.rand(8, 8, 2))
    assert torch.equal(
        policy.conditions(batch)["observation"], policy.conditions(other)["observation"]
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (dict(trace_mode="raster", trace_frame="gripper"), "trace_frame"),
        (dict(trace_mode="none", trace_late_fusion=True), "trace_late_fusion"),
        (dict(trace_mode="none", trace_dropout=0.1), "trace_dropout"),
        (dict(trace_mode="tokens", trace_dropout=1.0), "trace_dropout"),
        (dict(trace_mode="none", trace_guidance=2.0), "trace_guidance"),
        (dict(trace_mode="tokens", trace_guidance=-1.0), "trace_guidance"),
        (dict(trace_aux_weight=-0.1), "trace_aux_weight"),
        (dict(trace_mode="raster", trace_aux_weight=0.1), "trace_aux_weight"),
        (dict(trace_mode="tokens", scene_projections={"a": [[1.0, 2.0]]}), "scene_projections"),
    ],
)
def test_bad_trace_options_are_refused_by_name(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**overrides)


@pytest.mark.sim
def test_scene_projection_puts_the_state_gripper_on_the_grip_site(tmp_path, monkeypatch):
    """The cached scene matrix maps the policy state's end effector onto the gripper in the image."""
    from tracepolicy.envs.libero import LiberoEnv

    from tracepolicy.data import scene_camera

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path))
    P = scene_camera.scene_projection("libero_goal", 8)
    assert (tmp_path / scene_camera.CACHE_NAME).is_file()
    # The second call reads the cache: measuring again would build an env.
    monkeypatch.setattr(scene_camera, "measure_scene_projection", lambda *a: 1 / 0)
    np.testing.assert_array_equal(scene_camera.scene_projection("libero_goal", 8), P)

    env = LiberoEnv("libero_goal", 8, cameras=("agentview",), resolution=128, render_profile="fast")
    try:
        obs, _ = env.reset(options={"init_state_id": 3})
        for _ in range(15):
            obs, *_ = env.step(np.array([0.5, 0.3, -0.3, 0, 0, 0, -1.0]))
        site = env.sim.data.site_xpos[env.sim.model.site_name2id("gripper0_grip_site")]
        expected = env.camera_model("agentview").project(site).xy / 128
    finally:
        env.close()
    state = torch.tensor(obs["state"][:3], dtype=torch.float64)[None, None]
    got = gripper_image_xy(state, torch.tensor(P)[None])[0, 0].numpy()
    assert np.abs(got - expected).max() * 128 < 1.0  # within a pixel at 128 px


def test_blob_raster_peaks_at_each_point_with_its_time_code():
    from tracepolicy.policy.trace_conditioning import draw_trace_blobs

    points = torch.tensor([[[4.5, 4.5], [20.5, 4.5], [20.5, 20.5]]])
    coverage, fraction = draw_trace_blobs(points, torch.tensor([True]), 24, 24, sigma=2.0)
    for k, (x, y) in enumerate([(4, 4), (20, 4), (20, 20)]):
        assert coverage[0, y, x] == pytest.approx(1.0) and fraction[0, y, x] == pytest.approx(k / 2)
    assert coverage[0, 12, 2] < 1e-3  # far from every point
    empty, _ = draw_trace_blobs(points, torch.tensor([False]), 24, 24, sigma=2.0)
    assert torch.all(empty == 0)
    # In a policy, the blob raster conditions the action like the line raster does.
    torch.manual_seed(0)
    policy = TracePolicy(
        tiny_config(trace_mode="raster", trace_raster_style="blobs", trace_raster_width=2.0), STATS
    ).eval()
    batch = make_batch(policy.cfg, 2)
    other = dict(batch, trace=torch.flip(batch["trace"], dims=[1]) * 0.5 + 0.2)
    assert not torch.allclose(predict(policy, batch), predict(policy, other))
