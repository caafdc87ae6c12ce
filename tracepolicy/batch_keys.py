"""The keys of a policy batch (docs/ARCHITECTURE.md "Batch keys"): what the dataset yields, the
harness builds from live observations and the policy reads. Values arrive in env units."""

IMAGES_PREFIX = "images."  # + camera name: uint8 (B, n_obs, H, W, 3), upright
STATE = "state"  # (B, n_obs, 8): eef pos, axis-angle, gripper qpos
ACTION = "action"  # (B, horizon, 7)
ACTION_IS_PAD = "action_is_pad"  # (B, horizon) bool: actions repeated past the episode's ends
TRACE = "trace"  # (B, 8, 2) normalised upright agentview xy
TRACE_VALID = "trace_valid"  # (B,) bool: False = no trace (the policy's learned empty trace)
# (B,) float: agentview depth (m) at the trace's first point, rendered when the trace was made
# (policy.trace_frame=gripper3d lifts the trace with it); NaN where unknown
TRACE_DEPTH = "trace_depth"
INSTRUCTION = "instruction"  # list of B str
DROP_INSTRUCTION = "drop_instruction"  # optional (B,) bool: the learned no-instruction vector


def image_key(camera: str) -> str:
    """The batch key of a camera's frames, e.g. `images.agentview`."""
    return IMAGES_PREFIX + camera
