# @package _global_
# Trace tokens lifted to 3-D: every point on its camera ray at the agentview depth rendered under the
# first point when the trace was made; each point's metric offset from the state's
# end effector, in the world frame the actions move in, feeds the global condition, the UNet's last
# blocks (late fusion) and every action step (local condition). Re-queried every 15 steps like
# tokens_gripper. Training labels carry the first-point depths (`label depth=true`; train.py adds
# them to demos of its own cache). The policy.* keys can still be overridden after it.
trace:
  mode: tokens
  augmentation:
    noise_px: 1.5
    point_dropout: 0.1
    missing_prob: 0.05
policy:
  trace_frame: gripper3d
  trace_late_fusion: true
  trace_local_cond: true
suite:
  requery_every: 15
