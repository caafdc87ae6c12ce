# @package _global_
# The paper-scale Diffusion Policy: 128x128 two cameras, ResNet-18 widths, UNet 256/512/1024,
# batch 64, 100k steps. Meant for a GPU (torchrun --nproc_per_node=N train.py preset=paper).
preset_name: paper
policy:
  image_size: 128
  down_dims: [256, 512, 1024]
  n_groups: 8
  diffusion_step_embed_dim: 128
  encoder_widths: [64, 128, 256, 512]
  spatial_softmax_keypoints: 32
  encoder_feature_dim: 64
  condition_dim: 64
data:
  render_resolution: 128
batch_size: 64
steps: 100000
log_every: 200
save_every: 10000
keep_checkpoints: 5
optim:
  lr: 1.0e-4
  warmup_steps: 500
