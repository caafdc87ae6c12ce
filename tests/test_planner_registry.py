"""`planner=<name>` builds the class its yaml names; a new planner is one class plus one yaml."""

import json

import numpy as np
import pytest
from hydra.utils import get_class
from omegaconf import OmegaConf
from tracepolicy.planners import (
    CachedPlanner,
    Planner,
    Trace,
    available_planners,
    make_planner,
    planner_config,
)
from tracepolicy.planners.embodied_r1 import ChatVlmPlanner, EmbodiedR1Planner
from tracepolicy.planners.testing_server import ChatCompletionsTestServer, Scenario


class StraightLinePlanner(Planner):
    """The README's worked example: a straight line from `start` to `end` (normalised)."""

    name = "straight_line"

    def __init__(self, start=(0.5, 0.5), end=(0.8, 0.5)):
        self.start, self.end = tuple(start), tuple(end)

    def settings(self):
        return {"start": list(self.start), "end": list(self.end)}

    def plan(self, image, instruction, context=None):
        return Trace(np.linspace(self.start, self.end, 8, dtype=np.float32))


def test_shipped_configs_build_by_name():
    names = available_planners()
    assert {"embodied_r1", "learned", "oracle"} <= set(names)
    for name in names:  # every shipped yaml names an importable Planner class
        assert issubclass(get_class(planner_config(name)._target_), Planner)
    planner = make_planner("embodied_r1", base_url="http://127.0.0.1:9/v1", max_tokens=4096)
    assert isinstance(planner, EmbodiedR1Planner)
    assert planner.identity()["settings"]["max_tokens"] == 4096
    with pytest.raises(ValueError, match="unknown planner 'nope'.*embodied_r1"):
        make_planner("nope")


def test_one_class_plus_one_yaml(tmp_path):
    (tmp_path / "straight_line.yaml").write_text(
        "_target_: test_planner_registry.StraightLinePlanner\nstart: [0.1, 0.9]\nend: [0.9, 0.1]\n"
    )
    cfg = planner_config("straight_line", config_dir=tmp_path)  # what hydra puts in cfg.planner
    planner = make_planner(cfg, cache=tmp_path / "cache")
    assert isinstance(planner, CachedPlanner) and isinstance(planner.planner, StraightLinePlanner)
    trace = planner.plan(np.zeros((8, 8, 3), np.uint8), "anything")
    np.testing.assert_allclose(trace.points[[0, -1]], [[0.1, 0.9], [0.9, 0.1]])
    with pytest.raises(TypeError, match="not a tracepolicy Planner"):
        make_planner(OmegaConf.create({"_target_": "collections.OrderedDict"}))


class NormalisedPointVlm(ChatVlmPlanner):
    """Another VLM (Embodied-R1.5-style): JSON `point_2d` answers on a 0-1000 grid."""

    name = "point_2d_vlm"

    def prompt(self, instruction):
        return f'Point the path for: {instruction}. Answer JSON [{{"point_2d": [x, y]}}, ...] in 0-1000.'

    def to_normalized(self, points_vlm):
        return (np.asarray(points_vlm) / 1000.0).astype(np.float32)


def test_a_different_vlm_is_a_short_subclass():
    answer = json.dumps([{"point_2d": [100 * i, 500]} for i in range(1, 9)])
    with ChatCompletionsTestServer(model="some/other-vlm", default=Scenario(text=answer)) as server:
        vlm = NormalisedPointVlm(base_url=server.base_url, model="some/other-vlm", vlm_size=504)
        trace = vlm.plan(np.zeros((128, 128, 3), np.uint8), "stack the blocks")
    assert trace.valid and not trace.repaired
    np.testing.assert_allclose(trace.points[:, 0], np.arange(1, 9) / 10, atol=1e-6)
    assert server.requests[0]["prompt"].startswith("Point the path for: stack the blocks")


def test_the_oracle_plans_with_one_worker_process_per_eval_env():
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from tracepolicy.eval.config import register_configs

    register_configs()
    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(config_dir=str(configs), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=["planner=oracle", "num_envs=3"])
    oracle = make_planner(cfg.planner, cache=False)
    assert oracle.workers == 3
    assert make_planner("oracle", cache=False).workers == 1  # outside an eval config: one process
