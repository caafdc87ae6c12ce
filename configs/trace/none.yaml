# The Diffusion Policy baseline: the trace is ignored.
mode: none
augmentation: {noise_px: 0.0, point_dropout: 0.0, missing_prob: 0.0}
