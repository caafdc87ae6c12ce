# Trace conditioning: the time-coded polyline drawn on the agentview RGB frame.
mode: overlay
# Robustness to planner error: gaussian point noise (policy-frame pixels), interior point dropout
# (the rest re-resampled to 8 points), and an occasionally missing trace.
augmentation:
  noise_px: 1.5
  point_dropout: 0.1
  missing_prob: 0.05
