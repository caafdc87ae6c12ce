"""The trace-conditioned Diffusion Policy: config, model and runtime API.

    cfg = PolicyConfig.preset("cpu", trace_mode="raster", instructions=[...])   # or PolicyConfig(...)
    policy = TracePolicy(cfg, stats)   # stats = {"action": {"min", "max"}, "state": {"min", "max"}}
    loss = policy.compute_loss(batch)                 # batch keys as in docs/ARCHITECTURE.md
    chunk = policy.predict_action_chunk(obs_batch)    # (B, n_action_steps, 7), env units
    runner = PolicyRunner(policy); runner.reset(); action = runner.select_action(obs, trace)   # (7,)

`PolicyConfig.preset(name)` takes the model dims of `configs/preset/<name>.yaml` (smoke, cpu, paper).
"""

from tracepolicy.policy.config import TRACE_MODES, PolicyConfig
from tracepolicy.policy.policy import TracePolicy
from tracepolicy.policy.rollout import PolicyRunner

__all__ = ["TRACE_MODES", "PolicyConfig", "PolicyRunner", "TracePolicy"]
