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
