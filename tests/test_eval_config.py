"""configs/eval.yaml over its typed schema: misspelt keys fail, the protocol defaults are the
harness's, and `auto` takes the checkpoint's recorded value."""

from dataclasses import fields

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from tracepolicy.eval.cli import settings_from_config
from tracepolicy.eval.config import EvalConfig, eval_config, register_configs
from tracepolicy.eval.harness import EvalSettings
from tracepolicy.paths import config_dir

CKPT_ENV = {
    "suite": "libero_goal",
    "render_profile": "fast",
    "trace_schedule": {"requery_every": 15},
}


def _compose(*overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=["checkpoint=RUN", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def test_a_misspelt_or_mistyped_key_fails_at_composition():
    with pytest.raises(ConfigCompositionException):
        _compose("videos_per_tsk=1")
    with pytest.raises(ConfigCompositionException):
        _compose("episodes_per_task=many")


def test_the_command_line_defaults_are_the_harness_defaults():
    cfg = eval_config(_compose())
    assert isinstance(cfg, EvalConfig) and cfg.suite.name == "libero_goal"
    settings = settings_from_config(cfg, {})
    own = {f.name for f in fields(EvalSettings)} - {"render_profile"}  # auto, no checkpoint value
    assert {k: getattr(settings, k) for k in own} == {k: getattr(EvalSettings(), k) for k in own}


def test_auto_takes_the_checkpoint_values_and_explicit_ones_win():
    settings = settings_from_config(eval_config(_compose("suite=libero_goal")), CKPT_ENV)
    assert (settings.render_profile, settings.requery_every) == ("fast", 15)
    cfg = eval_config(_compose("render_profile=libero", "requery_every=null", "videos_per_task=0"))
    settings = settings_from_config(cfg, CKPT_ENV)
    assert (settings.render_profile, settings.requery_every, settings.videos_per_task) == (
        "libero",
        None,
        0,
    )


def test_a_python_caller_may_name_the_suite_only():
    cfg = eval_config({"checkpoint": "RUN", "suite": "libero_10", "tasks": [1]})
    assert cfg.suite.name == "libero_10" and cfg.tasks == [1] and cfg.num_envs == 1
