# @package _global_
# Trace tokens in the action's frame: each point also relative to the gripper's image position (the
# state's end effector projected with the scene's fixed camera), fed to the global condition, to the
# UNet's last blocks (late fusion) and at every action step (local condition); re-queried every 15 steps
# so the trace starts where the object is now. The policy.* keys can still be overridden after it.
trace:
  mode: tokens
  augmentation:
    noise_px: 1.5
    point_dropout: 0.1
    missing_prob: 0.05
policy:
  trace_frame: gripper
  trace_late_fusion: true
  trace_local_cond: true
suite:
  requery_every: 15
