"""train.py's hydra configs and the training loop: composition, errors, smoke run, exact resume, NaN guard."""

import json
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures import write_tiny_suite
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf
from safetensors.torch import load_file
from tracepolicy.envs.libero import EPISODE_LIMITS

from tracepolicy.training.checkpoint import load_policy
from tracepolicy.training.config import check_config, episode_limit, register_configs
from tracepolicy.training.dataset import DemoDataset
from tracepolicy.training.loop import NonFiniteLossError, train, train_step

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
register_configs()


def _compose(*overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    write_tiny_suite(root, tasks=(0, 1), lengths=(20, 27), size=64)
    return root


def _smoke(root, *overrides):
    return _compose(
        "preset=smoke",
        f"data.root={root}",
        "data.generate=false",
        "suite.tasks=[0,1]",
        "progress=false",
        *overrides,
    )


@pytest.mark.parametrize("suite", sorted(EPISODE_LIMITS))
def test_every_suite_composes(suite):
    cfg = _compose(f"suite={suite}")
    check_config(cfg)
    assert cfg.suite.name == suite and episode_limit(cfg) == EPISODE_LIMITS[suite]
    assert cfg.suite.requery_every == (15 if suite == "libero_10" else None)


@pytest.mark.parametrize("trace", ["none", "tokens", "raster", "overlay"])
def test_every_trace_mode_composes_into_the_policy(trace):
    cfg = _compose(f"trace={trace}")
    check_config(cfg)
    assert cfg.policy.trace_mode == trace
    assert (cfg.trace.augmentation.noise_px > 0) == (trace != "none")


def test_the_gripper_trace_preset_sets_its_policy_options_and_schedule():
    cfg = _compose("trace=tokens_gripper")
    check_config(cfg)
    assert cfg.policy.trace_mode == "tokens" and cfg.policy.trace_frame == "gripper"
    assert cfg.policy.trace_late_fusion and cfg.policy.trace_local_cond
    assert cfg.suite.requery_every == 15
    # Later overrides still win over the preset.
    cfg = _compose("trace=tokens_gripper", "policy.trace_local_cond=false", "suite.requery_every=8")
    assert not cfg.policy.trace_local_cond and cfg.suite.requery_every == 8


@pytest.mark.parametrize(
    ("preset", "dims", "size"),
    [("smoke", [16, 32], 32), ("cpu", [64, 128, 256], 64), ("paper", [256, 512, 1024], 128)],
)
def test_presets_set_the_model_size(preset, dims, size):
    cfg = _compose(f"preset={preset}")
    check_config(cfg)
    assert (
        cfg.preset_name == preset
        and list(cfg.policy.down_dims) == dims
        and cfg.policy.image_size == size
    )


@pytest.mark.parametrize("preset", ["smoke", "cpu", "paper"])
def test_the_policy_presets_are_the_preset_files(preset):
    from tracepolicy.policy import PolicyConfig

    policy = PolicyConfig.preset(preset, instructions=["task"])
    trained = _compose(f"preset={preset}").policy  # what train.py builds with that preset
    dims = OmegaConf.load(CONFIGS / "preset" / f"{preset}.yaml").policy
    assert dims and all(getattr(policy, k) == trained[k] == dims[k] for k in dims)
    with pytest.raises(ValueError, match="unknown policy preset 'tiny'"):
        PolicyConfig.preset("tiny")


def test_planner_group_is_optional_and_sets_the_schedule():
    has_oracle = (CONFIGS / "planner" / "oracle.yaml").is_file()
    assert (_compose().planner is not None) == has_oracle  # `optional planner: oracle`
    planners = sorted(p.stem for p in (CONFIGS / "planner").glob("*.yaml"))
    for name in planners:
        assert _compose(f"planner={name}").planner is not None
    from tracepolicy.training.config import requery_every

    assert requery_every(_compose("suite=libero_10")) == 15
    assert requery_every(_compose("suite=libero_10", "++planner.requery_every=5")) == 5


def test_bad_config_values_fail_with_the_key():
    with pytest.raises(MissingConfigException, match="suite"):
        _compose("suite=libero_99")
    with pytest.raises(ValueError, match="suite.name='libero_99'"):
        check_config(_compose("suite.name=libero_99"))
    with pytest.raises(Exception, match="batchsize"):
        _compose("batchsize=3")
    with pytest.raises(ValueError, match="missing_prob"):
        check_config(_compose("trace.augmentation.missing_prob=2"))


def test_smoke_run_writes_a_run_folder_and_evaluable_checkpoints(demo_root, tmp_path):
    from tracepolicy.training.checkpoint import load_checkpoint

    last = train(_smoke(demo_root), tmp_path / "run")
    assert last.name == "000004" and (tmp_path / "run" / "config.yaml").is_file()
    ckpt = load_checkpoint(tmp_path / "run")
    env = ckpt.config["env"]
    assert env["suite"] == "libero_goal" and env["tasks"] == [0, 1] and env["episode_limit"] == 300
    assert env["trace_schedule"] == {"requery_every": None, "label": "trace_once"}
    assert (
        env["data_resolution"] == [64, 64]
        and env["resolution"] == 32
        and env["render_profile"] == "fast"
    )
    assert len(ckpt.policy.cfg.instructions) == 2
    # The software it was trained under, for compare to set beside the evaluation's.
    assert ckpt.config["stack"]["packages"]["torch"] == metadata.version("torch")
    assert OmegaConf.load(tmp_path / "run" / "config.yaml").policy.trace_mode == "tokens"
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 4
    with pytest.raises(FileExistsError, match="resume=true"):
        train(_smoke(demo_root), tmp_path / "run")


def test_resume_continues_bitwise(demo_root, tmp_path):
    overrides = ("steps=6", "save_every=3")
    train(_smoke(demo_root, *overrides), tmp_path / "straight")
    train(_smoke(demo_root, *overrides, "stop_after=3"), tmp_path / "resumed")
    assert (tmp_path / "resumed" / "checkpoints" / "last").readlink().name == "000003"
    train(_smoke(demo_root, *overrides, "resume=true"), tmp_path / "resumed")
    for rel in ("model.safetensors", "training_state/model.safetensors"):
        a = load_file(tmp_path / "straight" / "checkpoints" / "000006" / rel)
        b = load_file(tmp_path / "resumed" / "checkpoints" / "000006" / rel)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), (rel, k)
    logs = [
        (tmp_path / d / "metrics.jsonl").read_text().splitlines() for d in ("straight", "resumed")
    ]
    straight, resumed = ([json.loads(x)["loss"] for x in lines] for lines in logs)
    assert len(straight) == 6 and straight == resumed


def test_non_finite_loss_stops_with_a_clear_message():
    from tracepolicy.policy import PolicyConfig, TracePolicy
    from tracepolicy.training.loop import LossModule

    cfg = PolicyConfig.preset("smoke", language="none", trace_mode="none")
    stats = {
        "action": {"min": [-1] * 7, "max": [1] * 7},
        "state": {"min": [-1] * 8, "max": [1] * 8},
    }
    policy = TracePolicy(cfg, stats)
    with torch.no_grad():
        next(policy.unet.parameters()).fill_(float("nan"))
    batch = {
        **{f"images.{c}": torch.zeros(2, 2, 32, 32, 3, dtype=torch.uint8) for c in cfg.cameras},
        "state": torch.zeros(2, 2, 8),
        "action": torch.zeros(2, 16, 7),
        "action_is_pad": torch.zeros(2, 16, dtype=torch.bool),
    }
    opt = torch.optim.AdamW(policy.parameters())
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    before = [p.clone() for p in policy.parameters()]
    with pytest.raises(NonFiniteLossError, match="non-finite training loss at step 7"):
        train_step(LossModule(policy), batch, opt, sched, 1.0, step=7)
    assert all(
        torch.equal(a, b) or torch.isnan(a).any()
        for a, b in zip(before, policy.parameters(), strict=True)
    )


@pytest.mark.slow
def test_one_demo_is_overfitted(tmp_path):
    root = tmp_path / "demos"
    files = write_tiny_suite(root, tasks=(0,), demos_per_task=1, lengths=(10,), size=32)
    cfg = _smoke(
        root,
        "suite.tasks=[0]",
        "data.demos_per_task=1",
        "data.render_resolution=32",
        "steps=400",
        "batch_size=10",
        "save_every=400",
        "optim.lr=3e-3",
        "optim.scheduler=constant_with_warmup",
        "optim.warmup_steps=10",
        "ema.enabled=false",
        "policy.num_inference_steps=10",
        "policy.crop_ratio=1.0",
        "policy.down_dims=[32,64]",
        "policy.diffusion_step_embed_dim=32",
        "trace=none",
    )
    train(cfg, tmp_path / "run")
    losses = [
        json.loads(x)["loss"] for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    assert np.mean(losses[-20:]) < 0.35 * np.mean(losses[:20])

    from tracepolicy.policy import TracePolicy

    policy = load_policy(tmp_path / "run")
    data = DemoDataset(files, image_size=32, require_traces=False, progress=False)
    idx = np.arange(10)
    batch = data.get_batch(idx)
    pred = policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(0))
    start = policy.cfg.n_obs_steps - 1
    target = batch["action"][:, start : start + policy.cfg.n_action_steps]
    err = torch.mean((pred - target) ** 2).item()
    untrained = TracePolicy(policy.cfg, data.stats()).eval()
    before = untrained.predict_action_chunk(batch, generator=torch.Generator().manual_seed(0))
    # Smoke-sized models stay far from a perfect fit in 400 steps; what must show is that training
    # through the whole pipeline (data -> loop -> checkpoint -> load) moves the actions to the demo's.
    assert err < 0.6 * torch.mean((before - target) ** 2).item()


@pytest.mark.sim
@pytest.mark.slow
def test_missing_data_is_generated_and_labelled_in_the_simulator(tmp_path):
    cfg = _compose(
        "preset=smoke",
        "suite.tasks=[8]",
        "data.demos_per_task=1",
        f"data.root={tmp_path / 'demos'}",
        "steps=2",
        "progress=false",
    )
    last = train(cfg, tmp_path / "run")
    demo = tmp_path / "demos" / "put_the_bowl_on_the_plate_demo.hdf5"
    assert demo.is_file() and demo.with_name(demo.stem + ".traces.hdf5").is_file()
    assert load_policy(last).cfg.instructions == ["put the bowl on the plate"]


@pytest.mark.sim
def test_a_gripper_frame_run_records_each_scene_projection_and_resumes(
    demo_root, tmp_path, monkeypatch
):
    """The checkpoint carries the projections it was trained with, so evaluation needs no env for it;
    a stopped run continues (the projections come from the scenes, not from the overrides)."""
    import numpy as np
    from tracepolicy.envs.libero.suites import get_task

    from tracepolicy.data.scene_camera import scene_projection
    from tracepolicy.training.checkpoint import load_checkpoint

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))
    overrides = ("policy.trace_frame=gripper", "policy.trace_late_fusion=true", "steps=4")
    train(_smoke(demo_root, *overrides, "save_every=2", "stop_after=2"), tmp_path / "run")
    train(_smoke(demo_root, *overrides, "save_every=2", "resume=true"), tmp_path / "run")
    assert (tmp_path / "run" / "checkpoints" / "last").readlink().name == "000004"
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines] == [1, 2, 3, 4]
    cfg = load_checkpoint(tmp_path / "run").policy.cfg
    assert cfg.trace_frame == "gripper" and sorted(cfg.scene_projections) == sorted(
        cfg.instructions
    )
    for t in (0, 1):
        np.testing.assert_allclose(
            cfg.scene_projections[get_task("libero_goal", t).language],
            scene_projection("libero_goal", t),
        )


@pytest.mark.sim
def test_a_lifted_trace_run_trains_on_first_point_depths_and_names_missing_ones(
    demo_root, tmp_path, monkeypatch
):
    from tracepolicy.data.sidecar import SidecarError

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))
    # Labels without depths: refused by file and key, with the command that adds them.
    with pytest.raises(SidecarError, match=r"first_depth_requery is missing.*depth=true"):
        train(_smoke(demo_root, "trace=tokens_gripper3d", "steps=1"), tmp_path / "plain")
    deep = tmp_path / "demos3d"
    files = write_tiny_suite(deep, tasks=(0, 1), lengths=(20, 27), size=64, depth=0.9)
    dataset = DemoDataset(files, image_size=64, requery_every=15, trace_depth=True, progress=False)
    batch = dataset.get_batch([0, len(dataset) - 1])  # demo 0 of task 0, the last frame of demo 1
    np.testing.assert_allclose(batch["trace_depth"].numpy(), [0.9, 1.0], rtol=1e-6)
    assert "trace_depth" not in DemoDataset(files, image_size=64, progress=False).get_batch([0])
    last = train(_smoke(deep, "trace=tokens_gripper3d", "steps=2"), tmp_path / "run")
    cfg = load_policy(last).cfg
    assert cfg.trace_frame == "gripper3d" and cfg.trace_late_fusion and cfg.trace_local_cond
    assert sorted(cfg.scene_projections) == sorted(cfg.instructions)


def test_demo_files_that_do_not_match_the_request_are_refused_in_a_users_folder(
    demo_root, tmp_path
):
    from tracepolicy.errors import ConfigError

    # The tiny suite is 2 demos at 64 px, profile fast: asking for other render settings is refused
    # before anything is written, not silently trained on.
    for override, words in (
        ("data.render_resolution=128", r"rendered at \[64, 64\]"),
        ("data.render_profile=libero", "profile 'fast'"),
    ):
        with pytest.raises(ConfigError, match=words):
            train(_smoke(demo_root, override), tmp_path / "run")
        assert not (tmp_path / "run").exists()
    # More demos than the file holds: with allow_short=false refused, else trained on and recorded.
    with pytest.raises(ConfigError, match="holds 2 demos"):
        train(_smoke(demo_root, "data.demos_per_task=3", "data.allow_short=false"), tmp_path / "r")
    # Fewer demos than the file holds: the run trains on exactly the number it records.
    train(_smoke(demo_root, "data.demos_per_task=1", "steps=1"), tmp_path / "one")
    env = load_policy_config(tmp_path / "one")["env"]
    assert env["num_demos"] == 2  # one per task, two tasks


def load_policy_config(run):
    from tracepolicy.training.checkpoint import read_checkpoint_config

    return read_checkpoint_config(run)


@pytest.mark.parametrize("key", ["data.demos_per_task", "data.max_demos_per_task"])
def test_zero_demos_is_refused(key):
    from tracepolicy.errors import ConfigError

    with pytest.raises(ConfigError, match=key):
        check_config(_compose(f"{key}=0"))


def test_a_broken_last_link_resumes_from_the_newest_complete_step(demo_root, tmp_path):
    run = tmp_path / "run"
    train(_smoke(demo_root, "steps=6", "save_every=2", "stop_after=4"), run)
    ckpts = run / "checkpoints"
    before = (ckpts / "000004" / "model.safetensors").read_bytes()
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to("000099")  # dangling
    train(_smoke(demo_root, "steps=6", "save_every=2", "resume=true"), run)
    assert (ckpts / "000004" / "model.safetensors").read_bytes() == before
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]  # resumed at 4, not restarted at 0
    # A newer step folder that is incomplete is never overwritten: the run refuses instead.
    (ckpts / "000008").mkdir()
    from tracepolicy.errors import BadFileError

    with pytest.raises(BadFileError, match=r"\['000008'\]"):
        train(_smoke(demo_root, "steps=10", "save_every=2", "resume=true"), run)
    # Without resume=true, step folders behind a broken link still count as existing checkpoints.
    (ckpts / "last").unlink()
    with pytest.raises(FileExistsError, match="resume=true"):
        train(_smoke(demo_root, "steps=6"), run)


def test_a_refused_resume_writes_nothing(demo_root, tmp_path):
    from tracepolicy.errors import ConfigError

    run = tmp_path / "run"
    train(_smoke(demo_root, "steps=2"), run)
    config = (run / "config.yaml").read_bytes()
    with pytest.raises(ConfigError, match="trace_mode"):
        train(_smoke(demo_root, "steps=4", "resume=true", "trace=raster"), run)
    assert (run / "config.yaml").read_bytes() == config


def test_resume_truncates_metrics_and_removes_stale_temporaries(demo_root, tmp_path):
    run = tmp_path / "run"
    train(_smoke(demo_root, "steps=6", "save_every=3", "stop_after=3"), run)
    # A run killed after logging steps 4-5 (and mid-save): its lines and temp folder go on resume.
    with (run / "metrics.jsonl").open("a") as f:
        f.write('{"step": 4, "loss": 1.0}\n{"step": 5, "loss": 1.0}\n{"step": 6, "lo')
    (run / "checkpoints" / ".000006.abc123").mkdir()
    (run / "checkpoints" / ".last.4242").symlink_to("000003")
    train(_smoke(demo_root, "steps=6", "save_every=3", "resume=true"), run)
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["000003", "000006", "last"]


@pytest.mark.sim
@pytest.mark.slow
def test_a_stale_file_in_the_own_cache_is_regenerated_as_asked(tmp_path, monkeypatch):
    from tracepolicy.data.hdf5 import DemoFileReader
    from tracepolicy.training.checkpoint import read_checkpoint_config

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))
    # What an earlier smoke run left: 2 demos at 64 px, profile fast. This run asks for 1 at 32 px.
    (old,) = write_tiny_suite(tmp_path / "cache" / "datasets" / "libero_goal", tasks=(8,), size=64)
    cfg = _compose(
        "preset=smoke",
        "suite.tasks=[8]",
        "data.demos_per_task=1",
        "data.render_resolution=32",
        "steps=1",
        "progress=false",
    )
    last = train(cfg, tmp_path / "run")
    with DemoFileReader(old) as r:
        assert r.num_demos == 1 and list(r.data_attrs["tracepolicy_resolution"]) == [32, 32]
    env = read_checkpoint_config(last)["env"]
    assert env["data_resolution"] == [32, 32] and env["num_demos"] == 1


def test_held_out_demos_never_train_and_their_loss_is_logged(demo_root, tmp_path, monkeypatch):
    from tracepolicy.training.validation import split_demos

    calls = []
    real = DemoDataset.get_batch

    def spy(self, indices, rng=None, traces=None):
        calls.append(("train" if traces is not None else "val", list(indices)))
        return real(self, indices, rng=rng, traces=traces)

    monkeypatch.setattr(DemoDataset, "get_batch", spy)
    held = ("val_fraction=0.5", "eval_every=2", "val_samples=16")
    train(_smoke(demo_root, *held), tmp_path / "a")
    dataset = DemoDataset(sorted(demo_root.glob("*_demo.hdf5")), image_size=32, progress=False)
    _, val = split_demos(dataset.episode_of_frame, dataset.num_episodes, 0.5, seed=0)
    val_demos = set(dataset.episode_of_frame[val])
    assert len(val_demos) == 2  # whole demos: 2 of the 4
    trained = {i for kind, idx in calls if kind == "train" for i in idx}
    scored = {i for kind, idx in calls if kind == "val" for i in idx}
    assert trained and not trained & set(val.tolist())
    assert scored and set(dataset.episode_of_frame[sorted(scored)]) == val_demos
    rows = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "val_loss" in r] == [2, 4]
    assert all(np.isfinite(r["val_loss"]) for r in rows if "val_loss" in r)
    # The same seed gives the same split and noise; scoring never moves the training run's RNG.
    train(_smoke(demo_root, *held[:1], "eval_every=1000", "val_samples=16"), tmp_path / "b")
    a, b = (load_file(tmp_path / d / "checkpoints" / "000004" / "model.safetensors") for d in "ab")
    assert all(torch.equal(a[k], b[k]) for k in a)
    last = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()][-1]
    assert last["val_loss"] == rows[-1]["val_loss"]


def test_a_held_out_split_keeps_a_demo_to_train_on():
    from tracepolicy.training.validation import split_demos

    episodes = np.repeat(np.arange(4), 5)
    train_idx, val_idx = split_demos(episodes, 4, 0.25, seed=3)
    assert len(val_idx) == 5 and len(set(episodes[val_idx])) == 1
    assert sorted([*train_idx, *val_idx]) == list(range(20))
    assert split_demos(episodes, 4, 0.25, seed=3)[1].tolist() == val_idx.tolist()
    assert split_demos(episodes, 4, 0.0, seed=3)[0].tolist() == list(range(20))
    with pytest.raises(ValueError, match="val_fraction=0.9: holds out 4 of 4 demos"):
        split_demos(episodes, 4, 0.9, seed=3)


def test_a_run_records_the_layouts_it_trained_on_and_refuses_the_other_kind(tmp_path):
    import h5py

    from tracepolicy.errors import ConfigError

    root = tmp_path / "sampled"
    files = write_tiny_suite(root, tasks=(0, 1), lengths=(20, 27), size=64)
    for f in files:  # as `generate layouts=sampled` marks them
        with h5py.File(f, "r+") as h:
            h["data"].attrs["tracepolicy_layouts"] = "sampled"
            for i, key in enumerate(sorted(h["data"])):
                h["data"][key].attrs["tracepolicy_layout"] = "sampled"
                h["data"][key].attrs["tracepolicy_layout_seed"] = 10 + i
    with pytest.raises(ConfigError, match="holds sampled layouts; data.layouts='official'"):
        train(_smoke(root, "steps=1"), tmp_path / "official")
    train(_smoke(root, "data.layouts=sampled", "steps=1"), tmp_path / "run")
    layouts = load_policy_config(tmp_path / "run")["env"]["layouts"]
    assert layouts == {f.name: {"init_states": [], "layout_seeds": [10, 11]} for f in files}
    with pytest.raises(ConfigError, match="data.layouts='fresh'"):
        check_config(_compose("data.layouts=fresh"))


def test_extra_suites_add_the_same_tasks_demos_from_their_layouts(tmp_path, monkeypatch):
    """data.extra_suites trains on the counterparts of the configured tasks in other suites' layouts:
    both folders' files are read (they share file names) and the run records each and the suites."""
    from tracepolicy.errors import ConfigError

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))
    datasets = tmp_path / "cache" / "datasets"
    (goal,) = write_tiny_suite(datasets / "libero_goal", tasks=(8,), lengths=(20, 27))
    (swap,) = write_tiny_suite(
        datasets / "libero_goal_swap", suite="libero_goal_swap", tasks=(8,), lengths=(22, 25)
    )
    assert goal.name == swap.name
    base = ("preset=smoke", "suite.tasks=[8]", "data.generate=false", "progress=false", "steps=1")
    train(_compose(*base), tmp_path / "goal_only")
    train(_compose(*base, "data.extra_suites=[libero_goal_swap]"), tmp_path / "both")
    alone = load_policy_config(tmp_path / "goal_only")["env"]
    env = load_policy_config(tmp_path / "both")["env"]
    assert alone["num_demos"] == 2 and alone["extra_suites"] == []
    assert env["num_demos"] == 4 and env["extra_suites"] == ["libero_goal_swap"]
    assert sorted(env["layouts"]) == [f"libero_goal/{goal.name}", f"libero_goal_swap/{swap.name}"]
    assert env["suite"] == "libero_goal" and env["tasks"] == [8]
    # libero_goal_task changes every goal: its task 8 is no counterpart of libero_goal's
    with pytest.raises(ConfigError, match=r"data.extra_suites: task 8 of libero_goal"):
        train(_compose(*base, "data.extra_suites=[libero_goal_task]"), tmp_path / "refused")
    with pytest.raises(ConfigError, match=r"data.extra_suites=\['libero_goal'\]"):
        check_config(_compose(*base, "data.extra_suites=[libero_goal]"))
    with pytest.raises(ConfigError, match=r"data.extra_suites=\['libero_goal_swap'\]"):
        check_config(
            _compose(*base, f"data.root={tmp_path}", "data.extra_suites=[libero_goal_swap]")
        )
    assert not (tmp_path / "refused").exists()
