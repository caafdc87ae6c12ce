# Diffusion Policy (Chi et al.) with the DP paper's horizons; sizes come from the preset.
# Every key is a tracepolicy.policy.PolicyConfig field; instructions are filled from the data.
cameras: [agentview, robot0_eye_in_hand]
trace_camera: agentview
crop_ratio: 0.9
n_obs_steps: 2
horizon: 16
n_action_steps: 8
trace_mode: ${trace.mode}
language: learned
num_train_timesteps: 100
num_inference_steps: 10
beta_schedule: squaredcos_cap_v2
prediction_type: epsilon
# Trace conditioning options (see tracepolicy.policy.PolicyConfig for each; docs/RESULTS.md screens them):
trace_frame: image          # image | gripper: also the points relative to the gripper's image position
trace_late_fusion: false    # the raw trace numbers also drive the FiLM of the UNet's last two blocks
trace_local_cond: false     # ... and enter every action step through a conv encoder (DP's local_cond)
trace_aux_weight: 0.0       # > 0: predict the trace from the observation features (auxiliary loss)
trace_dropout: 0.0          # training: drop the trace (keep the instruction) in this share of samples
trace_guidance: 1.0         # sampling: classifier-free guidance weight on the trace (1 = none)
trace_raster_style: line    # raster/overlay: line | blobs (a Gaussian per point, trace_raster_width its std)
