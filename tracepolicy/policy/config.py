"""`PolicyConfig`: every number that fixes what the trace-conditioned Diffusion Policy computes.

A plain dataclass so it works as a hydra structured-config node (`OmegaConf.structured(PolicyConfig)`);
`OmegaConf.to_object(node)` builds the dataclass and so runs the validation in `__post_init__`.
A checkpoint stores `to_dict()` as JSON, which makes it self-describing (the instruction vocabulary is
part of the config for that reason).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TRACE_MODES = ("none", "tokens", "raster", "overlay")
TRACE_FRAMES = ("image", "gripper", "gripper3d")
# The frames that relate the trace to the gripper (they need the scenes' camera projections).
GRIPPER_FRAMES = ("gripper", "gripper3d")
LANGUAGE_MODES = ("learned", "sentence", "none")
BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
PREDICTION_TYPES = ("epsilon", "sample")


@dataclass
class PolicyConfig:
    # Observation.
    cameras: list[str] = field(default_factory=lambda: ["agentview", "robot0_eye_in_hand"])
    trace_camera: str = "agentview"  # the camera the trace is drawn in (raster/overlay)
    image_size: int = 128  # policy resolution (square); other input sizes are resized to it
    crop_ratio: float = 0.9  # random crop in training, centre crop at eval; 1.0 disables
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    action_dim: int = 7
    state_dim: int = 8

    # 1-D conditional UNet.
    down_dims: list[int] = field(default_factory=lambda: [256, 512, 1024])
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    film_scale: bool = True  # FiLM scale + bias (bias only when False)

    # Per-camera ResNet-18-style encoder: stem width = encoder_widths[0], one stage per width.
    encoder_widths: list[int] = field(default_factory=lambda: [64, 128, 256, 512])
    encoder_blocks_per_stage: int = 2
    encoder_group_size: int = 16  # GroupNorm groups = channels // group_size (at least 1)
    spatial_softmax_keypoints: int = 32
    encoder_feature_dim: int = 64

    # Trace conditioning.
    trace_mode: str = "none"
    trace_points: int = 8
    condition_dim: int = 64  # width of the trace-token and language embeddings
    trace_raster_channels: int = 1  # 1: time code only; 2: coverage + time code
    trace_raster_width: float = 1.5  # line width (blobs: the Gaussian's std) in policy pixels
    # "line": the polyline; "blobs": a Gaussian blob per point (time-coded), which a strided
    # encoder picks up more easily than a thin line.
    trace_raster_style: str = "line"
    trace_overlay_alpha: float = 1.0
    # "image": the tokens see the 8 normalised points. "gripper": each point also relative to the
    # gripper's image position at every observation step (the state's end-effector position projected
    # with the scene's fixed trace camera, `scene_projections`), the frame the actions live in.
    # "gripper3d": the trace lifted to 3-D (every point at the depth rendered under its first point,
    # batch key `trace_depth`) and each point's metric offset
    # from the state's end effector, in the world frame the end-effector actions move in.
    trace_frame: str = "image"
    # instruction -> the trace camera's (3, 4) normalised projection in that task's scene; filled from
    # the data at training time (tracepolicy.data.scene_camera) and saved with the checkpoint.
    scene_projections: dict[str, Any] = field(default_factory=dict)
    # Late fusion: the raw trace numbers (gripper-relative in the gripper frame) also drive the FiLM of
    # the UNet's last blocks directly, past the encoder MLP (ATM concatenates its raw tracks likewise).
    trace_late_fusion: bool = False
    # Local condition: the same numbers at every action step of the horizon, through a small conv
    # encoder added to the UNet's first and last feature maps (Diffusion Policy's local_cond path).
    trace_local_cond: bool = False
    # Auxiliary loss: predict the 8 trace points from the observation features (images, state,
    # instruction; never the trace itself) with this weight, so the encoder learns where the traced
    # object is. 0 disables the head.
    trace_aux_weight: float = 0.0
    # Training only: the probability that a sample's trace is replaced by the learned "no trace" input
    # (the instruction is kept), which teaches the unconditional model that guidance needs.
    trace_dropout: float = 0.0
    # Sampling: classifier-free guidance on the trace, eps = eps_no_trace + w (eps_trace - eps_no_trace);
    # 1.0 is plain conditional sampling (no second UNet pass).
    trace_guidance: float = 1.0

    # Language conditioning.
    language: str = "learned"
    instructions: list[str] = field(default_factory=list)
    sentence_model: str = "sentence-transformers/all-MiniLM-L6-v2"
    # Training only: the probability that a sample's instruction is replaced by a learned "no
    # instruction" vector. With language present, a trace that names the same goal is redundant and
    # the policy learns to ignore it (measured: `python -m tracepolicy.eval trace-use`); dropping the
    # instruction sometimes makes the trace carry the task. Evaluation always sees the instruction.
    language_dropout: float = 0.0

    # Diffusion.
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 0.0001
    beta_end: float = 0.02
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    mask_loss_for_padding: bool = False  # DP's default: padded (repeated) actions are targets too

    def __post_init__(self) -> None:
        def fail(key: str, value: Any, expected: str) -> None:
            raise ValueError(f"PolicyConfig.{key}={value!r}: expected {expected}")

        self.cameras = list(self.cameras)
        self.down_dims = [int(d) for d in self.down_dims]
        self.encoder_widths = [int(w) for w in self.encoder_widths]
        self.instructions = [str(s) for s in self.instructions]
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            fail("cameras", self.cameras, "a non-empty list of distinct camera names")
        if self.trace_mode not in TRACE_MODES:
            fail("trace_mode", self.trace_mode, f"one of {TRACE_MODES}")
        if self.trace_frame not in TRACE_FRAMES:
            fail("trace_frame", self.trace_frame, f"one of {TRACE_FRAMES}")
        self.scene_projections = {
            str(k): [[float(x) for x in row] for row in v]
            for k, v in dict(self.scene_projections).items()
        }
        for k, v in self.scene_projections.items():
            if np.asarray(v).shape != (3, 4):
                fail(f"scene_projections[{k!r}]", v, "a (3, 4) projection matrix")
        reads_numbers = (
            self.trace_mode == "tokens" or self.trace_late_fusion or self.trace_local_cond
        )
        if self.trace_frame in GRIPPER_FRAMES and not reads_numbers:
            fail(
                "trace_frame",
                self.trace_frame,
                "'image' unless the points are read as numbers (trace_mode='tokens', "
                "trace_late_fusion or trace_local_cond)",
            )
        for key in ("trace_late_fusion", "trace_local_cond"):
            if getattr(self, key) and self.trace_mode == "none":
                fail(key, True, "False when trace_mode='none'")
        if not 0.0 <= self.trace_dropout < 1.0:
            fail("trace_dropout", self.trace_dropout, "a probability in [0, 1)")
        if self.trace_dropout > 0 and self.trace_mode == "none":
            fail("trace_dropout", self.trace_dropout, "0 when trace_mode='none'")
        if self.trace_guidance < 0:
            fail("trace_guidance", self.trace_guidance, "a weight >= 0 (1.0: no guidance)")
        if self.trace_guidance != 1.0 and self.trace_mode == "none":
            fail("trace_guidance", self.trace_guidance, "1.0 when trace_mode='none'")
        if self.trace_aux_weight < 0:
            fail("trace_aux_weight", self.trace_aux_weight, "a weight >= 0")
        if self.trace_aux_weight > 0 and self.trace_mode in ("raster", "overlay"):
            # the drawn trace is in the image features the head reads: it would copy, not learn
            fail("trace_aux_weight", self.trace_aux_weight, "0 when the trace is drawn on an image")
        if self.trace_mode in ("raster", "overlay") and self.trace_camera not in self.cameras:
            fail("trace_camera", self.trace_camera, f"one of cameras {self.cameras}")
        if self.language not in LANGUAGE_MODES:
            fail("language", self.language, f"one of {LANGUAGE_MODES}")
        if self.language != "none" and not self.instructions:
            fail("instructions", self.instructions, "the instruction vocabulary (non-empty list)")
        if not 0.0 <= self.language_dropout < 1.0:
            fail("language_dropout", self.language_dropout, "a probability in [0, 1)")
        if self.language_dropout > 0 and self.language == "none":
            fail("language_dropout", self.language_dropout, "0 when language='none'")
        if len(set(self.instructions)) != len(self.instructions):
            fail("instructions", self.instructions, "distinct instructions")
        if self.beta_schedule not in BETA_SCHEDULES:
            fail("beta_schedule", self.beta_schedule, f"one of {BETA_SCHEDULES}")
        if self.prediction_type not in PREDICTION_TYPES:
            fail("prediction_type", self.prediction_type, f"one of {PREDICTION_TYPES}")
        if not 0.0 < self.crop_ratio <= 1.0:
            fail("crop_ratio", self.crop_ratio, "a ratio in (0, 1]")
        if self.image_size < 8:
            fail("image_size", self.image_size, "at least 8 pixels")
        for key in ("n_obs_steps", "horizon", "n_action_steps", "action_dim", "state_dim"):
            if getattr(self, key) < 1:
                fail(key, getattr(self, key), "a positive integer")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            fail(
                "n_action_steps",
                self.n_action_steps,
                f"<= horizon - n_obs_steps + 1 = {self.horizon - self.n_obs_steps + 1}",
            )
        if not self.down_dims or self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            fail(
                "horizon", self.horizon, f"a multiple of 2**(len(down_dims)-1) for {self.down_dims}"
            )
        if any(d % self.n_groups for d in self.down_dims):
            fail("down_dims", self.down_dims, f"multiples of n_groups={self.n_groups}")
        if self.kernel_size % 2 != 1:
            fail("kernel_size", self.kernel_size, "an odd integer")
        if self.diffusion_step_embed_dim % 2 or self.diffusion_step_embed_dim < 4:
            fail("diffusion_step_embed_dim", self.diffusion_step_embed_dim, "an even integer >= 4")
        if not self.encoder_widths or min(self.encoder_widths) < 1:
            fail("encoder_widths", self.encoder_widths, "a non-empty list of positive widths")
        if self.feature_map_size < 2:
            fail(
                "encoder_widths",
                self.encoder_widths,
                f"fewer stages: a {self.crop_size}px crop leaves a {self.feature_map_size}x"
                f"{self.feature_map_size} map, too small for spatial-softmax keypoints",
            )
        if self.trace_raster_channels not in (1, 2):
            fail("trace_raster_channels", self.trace_raster_channels, "1 or 2")
        if self.trace_raster_style not in ("line", "blobs"):
            fail("trace_raster_style", self.trace_raster_style, "'line' or 'blobs'")
        if self.trace_raster_width <= 0:
            fail("trace_raster_width", self.trace_raster_width, "a positive width in pixels")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            fail("num_inference_steps", self.num_inference_steps, "in [1, num_train_timesteps]")

    @property
    def crop_size(self) -> int:
        return max(1, int(self.image_size * self.crop_ratio))

    @property
    def feature_map_size(self) -> int:
        """Side of the encoder's last feature map (stem conv /2, max-pool /2, /2 per later stage)."""
        side = (self.crop_size - 1) // 2 + 1
        side = (side - 1) // 2 + 1
        for _ in self.encoder_widths[1:]:
            side = (side - 1) // 2 + 1
        return side

    @property
    def uses_gripper_frame(self) -> bool:
        """The trace is read relative to the gripper (2-D image offsets or 3-D metric ones)."""
        return self.trace_mode != "none" and self.trace_frame in GRIPPER_FRAMES

    @property
    def uses_trace_depth(self) -> bool:
        """The trace is lifted to 3-D with its first point's depth (batch key `trace_depth`)."""
        return self.trace_mode != "none" and self.trace_frame == "gripper3d"

    @property
    def point_dim(self) -> int:
        """Coordinates of one point in the trace's frame: 3 when lifted, else 2."""
        return 3 if self.uses_trace_depth else 2

    @property
    def trace_number_dim(self) -> int:
        """Length of the raw trace vector (late fusion, local condition): the points in the trace
        frame of the newest observation, plus the validity flag."""
        return self.trace_points * self.point_dim + 1

    def camera_channels(self, camera: str) -> int:
        """Input channels of a camera's encoder (raster mode adds channels to the trace camera)."""
        if self.trace_mode == "raster" and camera == self.trace_camera:
            return 3 + self.trace_raster_channels
        return 3

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"PolicyConfig: unknown keys {unknown}; known keys are {sorted(known)}"
            )
        return cls(**data)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> PolicyConfig:
        """The model dims of `configs/preset/<name>.yaml` (smoke, cpu, paper: what train.py trains)."""
        from omegaconf import OmegaConf

        from tracepolicy.paths import config_dir

        folder = config_dir() / "preset"
        path = folder / f"{name}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in folder.glob("*.yaml"))
            raise ValueError(f"unknown policy preset {name!r}: no {path}; expected one of {known}")
        dims = OmegaConf.to_container(OmegaConf.load(path).get("policy") or {}, resolve=True)
        return cls(**{**dims, **overrides})
