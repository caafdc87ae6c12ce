"""`python -m tracepolicy.eval trace-use`: open-loop action error with the own vs a swapped trace."""

import json

import numpy as np
import pytest
import torch
from fixtures import write_tiny_suite
from tracepolicy.envs.libero import get_task

from tracepolicy.eval.cli import main
from tracepolicy.eval.trace_use import trace_use
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import save_checkpoint

TASKS = (0, 1)
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


def _checkpoint(root, trace_mode, step=1, seed=0, **overrides):
    torch.manual_seed(seed)
    cfg = PolicyConfig.preset(
        "smoke",
        trace_mode=trace_mode,
        **overrides,
        instructions=[get_task("libero_goal", t).language for t in TASKS],
        num_inference_steps=2,
    )
    env = {"suite": "libero_goal", "trace_schedule": {"requery_every": None}}
    save_checkpoint(root, step, TracePolicy(cfg, STATS), {"env": env, "train": {}}, STATS)
    return str(root)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("trace_use")
    write_tiny_suite(tmp / "data", tasks=TASKS, demos_per_task=2, size=32)
    return tmp, _checkpoint(tmp / "dp", "none"), _checkpoint(tmp / "dpt", "tokens")


def test_trace_policy_is_scored_with_both_traces_and_dp_with_one(setup):
    tmp, dp, dpt = setup
    result = trace_use([dp, dpt], str(tmp / "data"), samples=16)
    assert set(result[dp]) == {
        "trace_mode",
        "samples",
        "demos",
        "frames",
        "frame_demos",
        "mse_true_trace",
        "frame_mse_true_trace",
        "mse_by_dim_true_trace",
    }
    r = result[dpt]
    # Each frame's demo (4 demos in the data), for screen's demo-level intervals.
    assert len(r["frame_demos"]) == 16 and set(r["frame_demos"]) <= {0, 1, 2, 3}
    assert r["demos"] == len(set(r["frame_demos"]))
    # The error split by action dimension averages back to the error.
    dims = r["mse_by_dim_true_trace"]
    assert list(dims) == ["x", "y", "z", "rx", "ry", "rz", "gripper"]
    assert sum(dims.values()) / 7 == pytest.approx(r["mse_true_trace"], rel=1e-3)
    # Both scored the same frames, each frame's error kept: what screen's paired intervals need.
    assert r["frames"] == result[dp]["frames"] and len(set(r["frames"])) == 16
    assert len(r["frame_mse_true_trace"]) == len(r["frame_mse_swapped_trace"]) == 16
    assert sum(r["frame_mse_true_trace"]) / 16 == pytest.approx(r["mse_true_trace"], rel=1e-3)
    assert r["samples"] == 16 and r["mse_true_trace"] > 0
    # The same diffusion noise in both passes: a differing error is the trace's effect, and an
    # untrained trace policy's actions do depend on the trace.
    assert r["mse_swapped_trace"] != r["mse_true_trace"]
    assert r["swapped_over_true"] == pytest.approx(r["mse_swapped_trace"] / r["mse_true_trace"])
    assert trace_use([dpt], str(tmp / "data"), samples=16)[dpt] == r  # deterministic


def test_spread_is_the_variance_of_two_noise_draws(setup):
    from tracepolicy.eval.trace_use import chunk_errors
    from tracepolicy.training.checkpoint import load_policy
    from tracepolicy.training.dataset import DemoDataset

    tmp, dp, _ = setup
    r = trace_use([dp], str(tmp / "data"), samples=16, spread=True)[dp]
    policy = load_policy(dp).eval()
    files = sorted((tmp / "data").glob("*_demo.hdf5"))
    cfg = policy.cfg
    data = DemoDataset(
        files,
        list(cfg.cameras),
        cfg.image_size,
        cfg.n_obs_steps,
        cfg.horizon,
        require_traces=False,
        progress=False,
    )
    idx = np.asarray(r["frames"])
    _, first = chunk_errors(policy, data, idx, False, with_actions=True)
    _, again = chunk_errors(policy, data, idx, False, with_actions=True)
    _, other = chunk_errors(policy, data, idx, False, noise_seed=1, with_actions=True)
    # One noise seed reproduces its draw; another seed is another draw of the sampler.
    assert np.array_equal(first, again) and not np.allclose(first, other)
    assert r["sample_spread"] == pytest.approx(float(np.square(first - other).mean() / 2))
    # A spread-free call does not pay for the second draw, and scores the rest alike.
    plain = trace_use([dp], str(tmp / "data"), samples=16)[dp]
    assert "sample_spread" not in plain
    assert plain == {k: v for k, v in r.items() if k != "sample_spread"}


def test_a_language_dropout_policy_is_also_scored_on_the_trace_alone(setup):
    tmp = setup[0]
    ckpt = _checkpoint(tmp / "dpt_ld", "tokens", language_dropout=0.5)
    r = trace_use([ckpt], str(tmp / "data"), samples=16)[ckpt]
    alone = r["no_instruction"]
    # Another conditioning vector: other actions than with the instruction, and the trace still counts.
    assert alone["mse_true_trace"] != r["mse_true_trace"]
    assert alone["mse_swapped_trace"] != alone["mse_true_trace"]
    assert alone["swapped_over_true"] == pytest.approx(
        alone["mse_swapped_trace"] / alone["mse_true_trace"]
    )
    assert "no_instruction" not in trace_use([setup[2]], str(tmp / "data"), samples=16)[setup[2]]


def test_cli_writes_json_and_markdown(setup, tmp_path, capsys):
    tmp, dp, dpt = setup
    assert (
        main(
            [
                "trace-use",
                dp,
                dpt,
                "--data",
                str(tmp / "data"),
                "--samples",
                "8",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    result = json.loads((tmp_path / "trace_use.json").read_text())
    assert set(result) == {dp, dpt}
    assert "| tokens | 8 |" in (tmp_path / "trace_use.md").read_text()
    assert "swapped trace" in capsys.readouterr().out


def test_a_folder_without_demos_is_named(tmp_path, setup):
    _, dp, _ = setup
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        trace_use([dp], str(tmp_path))


def test_guidance_weights_are_scored_with_the_same_weights(setup):
    tmp = setup[0]
    ckpt = _checkpoint(tmp / "dpt_drop", "tokens", trace_dropout=0.2)
    r = trace_use([ckpt], str(tmp / "data"), samples=8, guidance=[1.0, 3.0])[ckpt]
    assert set(r["guidance"]) == {"1.0", "3.0"}
    assert r["guidance"]["1.0"] == {
        k: r[k] for k in r["guidance"]["1.0"]
    }  # w = 1 is plain sampling
    assert r["guidance"]["3.0"]["mse_true_trace"] != r["mse_true_trace"]
    # A policy trained without trace dropout has no no-trace model to guide with: not scored.
    plain = setup[2]
    assert "guidance" not in trace_use([plain], str(tmp / "data"), samples=8, guidance=[2.0])[plain]


def test_screen_passes_an_option_only_when_it_reads_the_trace_and_beats_dp(tmp_path, capsys):
    from tracepolicy.eval.trace_use import screen

    result = {
        "runs/dp": {"trace_mode": "none", "samples": 8, "mse_true_trace": 0.040},
        "runs/read_and_better": {
            "trace_mode": "tokens",
            "samples": 8,
            "mse_true_trace": 0.030,
            "mse_swapped_trace": 0.045,
            "swapped_over_true": 1.5,
        },
        "runs/read_not_better": {
            "trace_mode": "tokens",
            "samples": 8,
            "mse_true_trace": 0.038,
            "mse_swapped_trace": 0.057,
            "swapped_over_true": 1.5,
            "guidance": {
                "2.0": {
                    "mse_true_trace": 0.034,
                    "mse_swapped_trace": 0.060,
                    "swapped_over_true": 1.76,
                }
            },
        },
        "runs/ignored": {
            "trace_mode": "tokens",
            "samples": 8,
            "mse_true_trace": 0.030,
            "mse_swapped_trace": 0.030,
            "swapped_over_true": 1.0,
        },
    }
    rows = {(r["arm"], r["variant"]): r for r in screen(result, "runs/dp")}
    assert rows[("read_and_better", "")]["passes"]
    assert not rows[("read_not_better", "")]["passes"]
    assert rows[("read_not_better", "guidance 2.0")]["passes"]  # 0.034 / 0.040 = 0.85
    assert not rows[("ignored", "")]["passes"] and not rows[("dp", "")]["passes"]
    (tmp_path / "tu.json").write_text(json.dumps(result))
    assert (
        main(["screen", str(tmp_path / "tu.json"), "--baseline", "runs/dp", "--out", str(tmp_path)])
        == 0
    )
    assert json.loads((tmp_path / "screen.json").read_text())[1]["passes"] is True
    assert "| read_and_better | plain |" in capsys.readouterr().out
    with pytest.raises(KeyError, match="baseline"):
        screen(result, "runs/missing")


def test_steps_hold_each_budget_against_dp_at_the_same_budget(setup, tmp_path, capsys):
    from tracepolicy.eval.trace_use import screen

    data = str(setup[0] / "data")
    dp, dpt = str(tmp_path / "runs" / "dp"), str(tmp_path / "runs" / "dpt")
    for step in (1, 2):  # other weights at each step: a baseline of the wrong step would show
        _checkpoint(dp, "none", step=step, seed=step)
        _checkpoint(dpt, "tokens", step=step, seed=10 + step)
    argv = ["trace-use", dp, dpt, "--data", data, "--samples", "8", "--steps", "1", "2"]
    assert main([*argv, "--out", str(tmp_path / "tu")]) == 0
    result = json.loads((tmp_path / "tu" / "trace_use.json").read_text())
    assert sorted(result) == [f"{run}/checkpoints/{s:06d}" for run in (dp, dpt) for s in (1, 2)]
    rows = {(r["arm"], r["step"]): r for r in screen(result, dp)}
    for step in (1, 2):
        own = result[f"{dpt}/checkpoints/{step:06d}"]["mse_true_trace"]
        base = result[f"{dp}/checkpoints/{step:06d}"]["mse_true_trace"]
        assert rows[("dpt", step)]["mse_vs_baseline"] == pytest.approx(own / base)
    assert result[f"{dp}/checkpoints/000001"] != result[f"{dp}/checkpoints/000002"]
    (tmp_path / "tu.json").write_text(json.dumps(result))
    capsys.readouterr()
    assert (
        main(["screen", str(tmp_path / "tu.json"), "--baseline", dp, "--out", str(tmp_path)]) == 0
    )
    assert "| dpt | 2 | plain |" in capsys.readouterr().out
    # A trace arm at a step the baseline lacks has no fair baseline: refused, not paired with another.
    del result[f"{dp}/checkpoints/000002"]
    result[f"{dp}/checkpoints/000003"] = result[f"{dp}/checkpoints/000001"]
    with pytest.raises(KeyError, match="no checkpoint at step 2"):
        screen(result, dp)
    # A step that was not kept is named with the steps that were.
    with pytest.raises(SystemExit) as exit_:
        main([*argv[:-2], "3"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "step 3" in err and "[1, 2]" in err and dp in err


def test_screen_intervals_pair_the_same_frames_and_are_wide_when_frames_differ():
    from tracepolicy.eval.trace_use import screen

    rng = np.random.default_rng(0)
    dp_err = rng.gamma(2.0, 0.02, size=256).tolist()

    def arm(errors, frames, swapped=None):
        swapped = swapped or [2 * e for e in errors]
        return {
            "trace_mode": "tokens",
            "samples": 256,
            "frames": frames,
            "mse_true_trace": sum(errors) / len(errors),
            "mse_swapped_trace": sum(swapped) / len(swapped),
            "swapped_over_true": sum(swapped) / sum(errors),
            "frame_mse_true_trace": errors,
            "frame_mse_swapped_trace": swapped,
        }

    frames = list(range(256))
    result = {
        "runs/dp": {
            "trace_mode": "none",
            "samples": 256,
            "frames": frames,
            "mse_true_trace": sum(dp_err) / 256,
            "frame_mse_true_trace": dp_err,
        },
        # 0.8x DP's error on every frame: paired, the interval is the point itself
        "runs/same_frames": arm([0.8 * e for e in dp_err], frames),
        # the same errors said to be of other frames: resampled independently, a wide interval
        "runs/other_frames": arm([0.8 * e for e in dp_err], list(range(256, 512))),
        "runs/old_file": {k: v for k, v in arm(dp_err, frames).items() if "frame" not in k},
    }
    rows = {r["arm"]: r for r in screen(result, "runs/dp")}
    lo, hi = rows["same_frames"]["mse_vs_baseline_ci95"]
    assert lo == pytest.approx(0.8) and hi == pytest.approx(0.8)
    assert rows["same_frames"]["ratio_ci95"] == pytest.approx([2.0, 2.0])
    lo, hi = rows["other_frames"]["mse_vs_baseline_ci95"]
    assert lo < 0.75 and hi > 0.85  # 256 gamma-distributed frames resolve no better than ~+-10%
    # Scores written before per-frame errors were kept: point estimates only.
    assert rows["old_file"]["mse_vs_baseline_ci95"] is None
    assert rows["old_file"]["ratio_ci95"] is None


def test_screen_intervals_resample_whole_demos_when_the_frames_name_them():
    from tracepolicy.eval.trace_use import screen

    # 16 demos of 16 frames, each frame's error its demo's: frames of a demo are alike, as in the
    # held-out data, and the trace arm's error differs from DP's by a factor per demo.
    rng = np.random.default_rng(1)
    demo_dp = rng.gamma(2.0, 0.02, size=16)
    demo_factor = rng.lognormal(0.0, 0.3, size=16)
    demos = np.repeat(np.arange(16), 16)
    dp_err, own_err = demo_dp[demos], (demo_dp * demo_factor)[demos]
    frames = list(range(256))

    def row(errors, mode, with_demos=True):
        r = {
            "trace_mode": mode,
            "samples": 256,
            "frames": frames,
            "mse_true_trace": float(errors.mean()),
            "frame_mse_true_trace": errors.tolist(),
        }
        if mode != "none":
            r.update(
                mse_swapped_trace=float(2 * errors.mean()),
                swapped_over_true=2.0,
                frame_mse_swapped_trace=(2 * errors).tolist(),
            )
        if with_demos:
            r["frame_demos"] = demos.tolist()
        return r

    def arm_row(with_demos):
        result = {
            "runs/dp": row(dp_err, "none", with_demos),
            "runs/arm": row(own_err, "tokens", with_demos),
        }
        return next(r for r in screen(result, "runs/dp") if r["arm"] == "arm")

    new, old = arm_row(True), arm_row(False)
    by_demo, by_frame = new["mse_vs_baseline_ci95"], old["mse_vs_baseline_ci95"]
    assert new["interval_unit"] == "demos" and old["interval_unit"] == "frames"
    # 16 independent demos, not 256 independent frames: about 4x the width (sqrt(256 / 16)).
    assert (by_demo[1] - by_demo[0]) > 2.5 * (by_frame[1] - by_frame[0])
    assert by_demo[0] < new["mse_vs_baseline"] < by_demo[1]
    assert new["ratio_ci95"] == pytest.approx([2.0, 2.0])  # swapped = 2x own on every frame


def test_a_lifted_trace_policy_is_scored_with_the_depths_of_its_traces(tmp_path):
    from tracepolicy.eval.trace_use import chunk_errors
    from tracepolicy.training.dataset import DemoDataset

    files = write_tiny_suite(tmp_path / "data", tasks=TASKS, demos_per_task=2, size=32, depth=0.9)
    # A perspective camera 1 m above the table looking down (lifting needs a depth row).
    camera = [[0.8, 0.0, 0.0, 0.5], [0.0, -0.8, 0.0, 0.5], [0.0, 0.0, -1.0, 1.0]]
    instructions = [get_task("libero_goal", t).language for t in TASKS]
    ckpt = _checkpoint(
        tmp_path / "dp3d",
        "tokens",
        trace_frame="gripper3d",
        trace_late_fusion=True,
        scene_projections={k: camera for k in instructions},
    )
    r = trace_use([ckpt], str(tmp_path / "data"), samples=16)[ckpt]
    assert np.isfinite([r["mse_true_trace"], r["mse_swapped_trace"]]).all()
    assert r["mse_swapped_trace"] != r["mse_true_trace"]
    # The swap hands each sample its neighbour's trace together with the depth it was lifted by.
    from tracepolicy.training.checkpoint import load_policy

    policy = load_policy(ckpt).eval()
    data = DemoDataset(files, image_size=policy.cfg.image_size, trace_depth=True, progress=False)
    pair = np.array([3, len(data) - 1])  # frames of two demos, depths 0.9 and 1.0

    class Rolled:
        def __init__(self, keys):
            self.keys = keys

        def get_batch(self, idx):
            batch = data.get_batch(idx)
            return {**batch, **{k: batch[k].roll(1, 0) for k in self.keys}}

    swapped = chunk_errors(policy, data, pair, swap=True)
    rolled = chunk_errors(policy, Rolled(["trace", "trace_valid", "trace_depth"]), pair, swap=False)
    np.testing.assert_array_equal(swapped, rolled)
    kept_depth = chunk_errors(policy, Rolled(["trace", "trace_valid"]), pair, swap=False)
    assert not np.array_equal(swapped, kept_depth)
