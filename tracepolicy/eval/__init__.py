"""Closed-loop LIBERO evaluation: the harness, statistics, reports, compare tables and the
trace-robustness sweep. `python eval.py ...` runs it; `python -m tracepolicy.eval compare ...`
puts runs side by side."""

from tracepolicy.eval.compare import compare_runs, write_comparison
from tracepolicy.eval.harness import EvalSettings, episode_seed, evaluate
from tracepolicy.eval.policies import PolicyMeta, ScriptedPolicy, policy_meta
from tracepolicy.eval.stats import wilson_interval

__all__ = [
    "EvalSettings",
    "PolicyMeta",
    "ScriptedPolicy",
    "compare_runs",
    "episode_seed",
    "evaluate",
    "policy_meta",
    "wilson_interval",
    "write_comparison",
]
