"""The trace-conditioned Diffusion Policy: config, model and runtime API."""

from tracepolicy.policy.config import PRESET_POLICY_DIMS, TRACE_MODES, PolicyConfig
from tracepolicy.policy.policy import TracePolicy

__all__ = ["PRESET_POLICY_DIMS", "TRACE_MODES", "PolicyConfig", "TracePolicy"]
