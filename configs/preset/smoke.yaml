# @package _global_
# Seconds on a CPU: tiny dims, a few steps (tests and a first check of a new install).
preset_name: smoke
policy:
  image_size: 32
  down_dims: [16, 32]
  n_groups: 4
  diffusion_step_embed_dim: 16
  encoder_widths: [8, 16]
  encoder_blocks_per_stage: 1
  spatial_softmax_keypoints: 8
  encoder_feature_dim: 16
  condition_dim: 16
  num_inference_steps: 4
data:
  demos_per_task: 2
  render_resolution: 64
  render_profile: fast
batch_size: 8
steps: 4
log_every: 1
save_every: 2
num_threads: 1
optim:
  warmup_steps: 1
wandb:
  mode: disabled
