# @package _global_
# A full libero_goal run on 2 CPU cores in under 90 minutes that still learns the tasks:
# 64x64 two cameras, a narrow ResNet-18-shaped encoder, UNet 64/128/256 (benchmarks/bench_policy.py).
# Measured: ~1.0 CPU-second per batch-64 step (1 thread, tokens) -> ~0.6 s on 2 idle cores, so 8000
# steps (~7 epochs of 50 demos x 10 tasks) take ~80 min; loading 75k frames at 64x64 takes ~15 s.
preset_name: cpu
policy:
  image_size: 64
  down_dims: [64, 128, 256]
  n_groups: 8
  diffusion_step_embed_dim: 64
  encoder_widths: [16, 32, 64, 128]
  spatial_softmax_keypoints: 32
  encoder_feature_dim: 64
  condition_dim: 64
  # Predict the action chunk, not the noise: at CPU budgets (1-8k steps) an epsilon model's DDIM samples are
  # still jittery (docs/RESULTS.md, "Short budgets: sample prediction"); the paper preset keeps epsilon.
  prediction_type: sample
data:
  render_resolution: 64   # render the demos at the policy resolution: 4x cheaper, fits in RAM
batch_size: 64
steps: 8000
log_every: 100
save_every: 1000
keep_checkpoints: 3
num_threads: 2
optim:
  lr: 3.0e-4
  warmup_steps: 500
