"""The gymnasium environment over one LIBERO task, with the published evaluation protocol.

Physics runs without rendering; cameras are rendered on demand (`step` renders, `step_physics` does
not, `execute_chunk` renders only the last frames of an action chunk that a policy reads). Images are
upright (see `tracepolicy.images`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless default; must be set before mujoco loads

import string
from collections.abc import Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from tracepolicy.envs.libero.quiet import import_robosuite_quietly

import_robosuite_quietly()  # before robosuite's first import

from robosuite.utils import transform_utils  # noqa: E402
from tracepolicy.envs.libero import layouts  # noqa: E402
from tracepolicy.envs.libero.camera import CameraModel, camera_model  # noqa: E402
from tracepolicy.envs.libero.render import SceneRenderer, get_profile, retry_gl  # noqa: E402
from tracepolicy.envs.libero.suites import (  # noqa: E402
    TaskSpec,
    episode_limit,
    get_task,
    goal_predicates,
    scene_tasks,
)

DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")
SETTLE_STEPS = 10
SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)  # gripper -1 = open
ACTION_DIM = 7
_DIVERGENCE_WARNINGS = {
    "bad qacc": mujoco.mjtWarning.mjWARN_BADQACC,
    "bad qpos": mujoco.mjtWarning.mjWARN_BADQPOS,
    "bad qvel": mujoco.mjtWarning.mjWARN_BADQVEL,
}


def _resolution(resolution: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(resolution, int | np.integer):
        resolution = (int(resolution), int(resolution))
    h, w = (int(v) for v in resolution)
    if h <= 0 or w <= 0:
        raise ValueError(f"resolution must be positive (H, W) or an int, got {resolution!r}")
    return h, w


def fixture_seed(task_id: int, init_state_id: int) -> int:
    """LIBERO places fixtures (model parameters, not part of the saved state) from numpy's global
    RNG at every reset; seeding it from the init state makes an init state id fix the whole scene."""
    return int(np.random.SeedSequence([task_id, init_state_id]).generate_state(1)[0])


@dataclass
class ChunkResult:
    observations: list[dict]  # one per executed step; "images" only on the rendered ones
    rewards: list[float]
    terminated: bool
    truncated: bool
    info: dict
    n_steps: int = field(init=False)

    def __post_init__(self):
        self.n_steps = len(self.observations)

    @property
    def obs(self) -> dict:
        """The last observation (always with images)."""
        return self.observations[-1]

    @property
    def rendered(self) -> list[dict]:
        """The observations that carry images, in step order (the policy's next n_obs frames)."""
        return [o for o in self.observations if "images" in o]


class LiberoEnv(gym.Env):
    """One LIBERO task. `reset` restores one of the task's 50 fixed init states: the one named by
    `options={"init_state_id": k}`, else the next of `init_state_ids` (passing `seed` restarts that
    cycle); or, with `options={"layout_seed": s}`, a fresh layout that the task's placement sampler
    draws from seed s (`layouts`; the same seed gives the same state bit for bit). Then 10 settle
    steps either way; policy step 0 is the first step after them."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "image_convention": "upright"}

    def __init__(
        self,
        suite: str,
        task_id: int,
        cameras: Sequence[str] = DEFAULT_CAMERAS,
        resolution: int | Sequence[int] = 128,
        render_profile: str = "libero",
        max_episode_steps: int | None = None,
        init_state_ids: Sequence[int] | None = None,
        render_mode: str | None = None,
    ):
        self.spec_task: TaskSpec = get_task(suite, task_id)
        self.cameras = tuple(cameras)
        if not self.cameras:
            raise ValueError("cameras must name at least one camera")
        self.height, self.width = _resolution(resolution)
        self.render_profile = get_profile(render_profile).name
        self.max_episode_steps = (
            episode_limit(suite) if max_episode_steps is None else int(max_episode_steps)
        )
        if self.max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps!r}")
        n_init = self.spec_task.n_init_states
        ids = list(range(n_init)) if init_state_ids is None else [int(i) for i in init_state_ids]
        if not ids or any(not 0 <= i < n_init for i in ids):
            raise ValueError(f"init_state_ids must be non-empty ids in [0, {n_init}), got {ids!r}")
        self.init_state_ids = tuple(ids)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_profile": self.render_profile}

        self._env = retry_gl(self._make_libero_env, f"the LIBERO env for {suite} task {task_id}")
        model = self.sim.model
        for cam in self.cameras:
            if mujoco.mj_name2id(model._model, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
                self.close()
                raise ValueError(f"unknown camera {cam!r} in {suite} task {task_id}")
        self._renderer = SceneRenderer(model._model, self.height, self.width, self.render_profile)

        img = spaces.Box(0, 255, (self.height, self.width, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "images": spaces.Dict({cam: img for cam in self.cameras}),
                "state": spaces.Box(-np.inf, np.inf, (8,), np.float32),
                "instruction": spaces.Text(max_length=512, min_length=0, charset=string.printable),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

        self._cycle_pos = 0
        self._t = 0
        self._init_state_id: int | None = None
        self._start_state: np.ndarray | None = None
        self._layout: layouts.SampledLayout | None = None
        self._sim_error: str | None = None
        self._raw_obs: dict = {}

    def _make_libero_env(self):
        from libero.libero.envs.env_wrapper import ControlEnv

        return ControlEnv(
            bddl_file_name=self.spec_task.bddl_path,
            camera_names=list(self.cameras),
            camera_heights=self.height,
            camera_widths=self.width,
            # Cameras are rendered on demand by SceneRenderer, never by robosuite.
            use_camera_obs=False,
            has_offscreen_renderer=False,
            # Keep one MjModel for the env's life (the renderer is bound to it); a soft reset
            # followed by set_init_state gives the same state as upstream's hard reset.
            hard_reset=False,
            ignore_done=True,
            horizon=10**9,
        )

    # -- privileged access -------------------------------------------------------------------
    @property
    def sim(self):
        """robosuite's MjSim (`sim.model._model` / `sim.data._data` are the raw MuJoCo structs)."""
        return self._env.sim

    @property
    def robosuite_env(self):
        """The LIBERO (robosuite) environment object."""
        return self._env.env

    @property
    def instruction(self) -> str:
        return self.spec_task.language

    @property
    def init_state_id(self) -> int | None:
        return self._init_state_id

    @property
    def start_state(self) -> np.ndarray | None:
        """The state the last reset restored before settling (an official init state or a sampled
        layout's): what the official HDF5 format stores as a demo's `init_state`."""
        return self._start_state

    @property
    def layout(self) -> layouts.SampledLayout | None:
        """The sampled layout of the last reset; None after an official init state."""
        return self._layout

    @property
    def step_count(self) -> int:
        return self._t

    # -- protocol ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._cycle_pos = 0
        options = dict(options or {})
        layout_seed = options.pop("layout_seed", None)
        if layout_seed is not None:
            if options.get("init_state_id") is not None:
                raise ValueError("reset options: give 'init_state_id' or 'layout_seed', not both")
            if not isinstance(layout_seed, int | np.integer) or layout_seed < 0:
                raise ValueError(f"options['layout_seed'] must be an int >= 0, got {layout_seed!r}")
            options.pop("init_state_id", None)
            k = None
        elif "init_state_id" in options and options["init_state_id"] is not None:
            k = options.pop("init_state_id")
            n = self.spec_task.n_init_states
            if not isinstance(k, int | np.integer) or not 0 <= k < n:
                raise ValueError(f"options['init_state_id'] must be an int in [0, {n}), got {k!r}")
            k = int(k)
        else:
            options.pop("init_state_id", None)
            k = self.init_state_ids[self._cycle_pos % len(self.init_state_ids)]
            self._cycle_pos += 1
        if options:
            raise ValueError(
                f"unknown reset options {sorted(options)}; expected 'init_state_id' or 'layout_seed'"
            )

        if k is None:
            self._layout = self._sample_layout(int(layout_seed))
            init_state = self._layout.state
        else:
            saved = np.random.get_state()
            np.random.seed(fixture_seed(self.spec_task.task_id, k))
            try:
                self._env.reset()
            finally:
                np.random.set_state(saved)
            self._layout = None
            init_state = self.spec_task.init_states[k]
        self._clear_gripper_memory()
        if init_state.shape != self.get_sim_state().shape:
            raise ValueError(
                f"init state {k} of {self.spec_task.suite} task {self.spec_task.task_id} has "
                f"{init_state.size} values; this scene's state has {self.get_sim_state().size}"
            )
        # The same protocol for both kinds of start: restore the state, then settle.
        self._raw_obs = self._env.set_init_state(init_state)
        self._init_state_id = k
        self._start_state = np.array(init_state, dtype=np.float64)
        self._sim_error = None
        for _ in range(SETTLE_STEPS):
            self._raw_obs, _, _, _ = self._env.step(SETTLE_ACTION)
        self._sim_error = self._check_divergence()
        self._t = 0
        return self._observation(render=True), {**self._info(success=False), **self.goal_progress()}

    def _object_qpos_addrs(self) -> tuple[list[int], list[str]]:
        """qpos addresses and names of the free-jointed (movable) objects."""
        model = self.sim.model._model
        addrs, names = [], []
        for name, obj in self.robosuite_env.objects_dict.items():
            for joint in obj.joints:
                j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
                if j >= 0 and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                    addrs.append(int(model.jnt_qposadr[j]))
                    names.append(name)
        return addrs, names

    def _sample_layout(self, seed: int) -> layouts.SampledLayout:
        """Draw the layout of `seed` with LIBERO's own reset (fixtures and objects from the BDDL
        regions), refusing draws that coincide with an official init state (`layouts`)."""
        task = self.spec_task
        where = f"{task.suite} task {task.task_id} layout seed {seed}"
        addrs, names = self._object_qpos_addrs()
        saved = np.random.get_state()
        np.random.seed(layouts.layout_rng_seed(task.task_id, seed))
        try:
            # Things placed on a fixture land where the previous reset's layout decides (seen in
            # libero_spatial task 9); a first reset of the same stream makes that layout this
            # seed's own, so the draw does not depend on what the env showed before.
            self._env.reset()
            np.random.seed(layouts.layout_rng_seed(task.task_id, seed))
            refused = []
            for draw in range(layouts.MAX_DRAWS):
                self._env.reset()  # draw >= 1: the next draw of the same stream
                state = self.get_sim_state()
                layouts.check_heights(state, task.init_states, addrs, names, where)
                k, dist = layouts.nearest_init_state(state, task.init_states, addrs)
                if dist > layouts.OVERLAP_TOLERANCE_M:
                    state.setflags(write=False)
                    return layouts.SampledLayout(seed, state, draw, k, dist, tuple(refused))
                refused.append({"draw": draw, "init_state_id": k, "distance_m": dist})
        finally:
            np.random.set_state(saved)
        raise layouts.LayoutError(
            f"{where}: all {layouts.MAX_DRAWS} draws lie within {layouts.OVERLAP_TOLERANCE_M} m of an "
            f"official init state ({refused[:3]}...); pick other layout seeds"
        )

    def _clear_gripper_memory(self) -> None:
        """robosuite grippers integrate their command (`current_action`) across steps; a hard reset
        rebuilds them at zero, our soft reset must do the same or an episode depends on the last."""
        for robot in self.robosuite_env.robots:
            grippers = (
                robot.gripper.values() if isinstance(robot.gripper, dict) else [robot.gripper]
            )
            for gripper in grippers:
                gripper.current_action = np.zeros(gripper.dof)

    def step(self, action):
        """Gymnasium step; the observation carries the rendered camera images."""
        return self._step(action, render=True)

    def step_physics(self, action):
        """Like `step` but renders nothing: the observation has no "images"."""
        return self._step(action, render=False)

    def execute_chunk(self, actions, n_render: int = 2) -> ChunkResult:
        """Run the actions of a chunk (stopping when the episode ends), rendering only the last
        `n_render` steps of the chunk; the final observation always carries images."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != ACTION_DIM or len(actions) == 0:
            raise ValueError(f"actions must be shaped (N >= 1, {ACTION_DIM}), got {actions.shape}")
        if n_render < 0:
            raise ValueError(f"n_render must be >= 0, got {n_render}")
        first_rendered = len(actions) - n_render
        observations, rewards = [], []
        terminated = truncated = False
        info: dict = {}
        for i, action in enumerate(actions):
            obs, reward, terminated, truncated, info = self._step(
                action, render=i >= first_rendered
            )
            observations.append(obs)
            rewards.append(reward)
            if terminated or truncated:
                break
        if observations and "images" not in observations[-1]:
            observations[-1]["images"] = self.render_images()
        info = {**info, **self.goal_progress()}
        return ChunkResult(observations, rewards, terminated, truncated, info)

    def _step(self, action, render: bool):
        if self._start_state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must be shaped ({ACTION_DIM},), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action has non-finite values: {action}")
        self._raw_obs, _, done, _ = self._env.step(action)
        self._t += 1
        self._sim_error = self._check_divergence()
        success = bool(done) and self._sim_error is None
        terminated = success or self._sim_error is not None
        truncated = not terminated and self._t >= self.max_episode_steps
        obs = self._observation(render=render)
        return obs, float(success), terminated, truncated, self._info(success)

    def _check_divergence(self) -> str | None:
        """MuJoCo resets mjData by itself when qacc/qpos/qvel blow up and only counts a warning;
        report that instead of carrying on from a silently reset scene."""
        data = self.sim.data._data
        bad = [
            f"{name} (x{data.warning[w].number}, dof {data.warning[w].lastinfo})"
            for name, w in _DIVERGENCE_WARNINGS.items()
            if data.warning[w].number > 0
        ]
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            bad.append("non-finite qpos/qvel")
        if bad:
            return f"simulation diverged at step {self._t}: " + ", ".join(bad)
        return None

    def _info(self, success: bool) -> dict:
        return {
            "is_success": bool(success),
            "sim_error": self._sim_error,
            "step": self._t,
            "init_state_id": self._init_state_id,
            "layout_seed": None if self._layout is None else self._layout.seed,
            "render_profile": self.render_profile,
        }

    # -- observations ------------------------------------------------------------------------
    def proprio(self) -> dict[str, np.ndarray]:
        """Robot proprioception in the upstream HDF5 `obs/` naming (float64)."""
        raw = self._raw_obs
        quat = np.asarray(raw["robot0_eef_quat"], dtype=np.float64)  # robosuite order: x, y, z, w
        ee_pos = np.asarray(raw["robot0_eef_pos"], dtype=np.float64)
        ee_ori = transform_utils.quat2axisangle(quat.copy())
        return {
            "ee_pos": ee_pos,
            "ee_ori": ee_ori,
            "ee_quat": quat,
            "ee_states": np.concatenate([ee_pos, ee_ori]),
            "gripper_states": np.asarray(raw["robot0_gripper_qpos"], dtype=np.float64),
            "joint_states": np.asarray(raw["robot0_joint_pos"], dtype=np.float64),
        }

    def state_vector(self) -> np.ndarray:
        """The policy's 8-D state: eef pos (3), eef axis-angle (3), gripper qpos (2)."""
        p = self.proprio()
        return np.concatenate([p["ee_pos"], p["ee_ori"], p["gripper_states"]]).astype(np.float32)

    def sync_kinematics(self) -> mujoco.MjData:
        """mjData with body/camera poses computed from the current qpos. After mj_step they lag
        one substep behind qpos; recomputing them makes images and camera models a function of
        the saved state alone, so replaying `states` renders exactly what a live rollout saw.
        These positional stages are recomputed by the next mj_step anyway: physics is unchanged."""
        model, data = self.sim.model._model, self.sim.data._data
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_camlight(model, data)
        return data

    def render_images(self) -> dict[str, np.ndarray]:
        """{camera: (H, W, 3) uint8 upright} of the current state."""
        data = self.sync_kinematics()
        return {cam: self._renderer.render(data, cam) for cam in self.cameras}

    def render_segmentation(self, camera: str) -> np.ndarray:
        """(H, W, 2) int32 upright segmentation (object id, mjtObj type) of `camera`."""
        return self._renderer.segmentation(self.sync_kinematics(), camera)

    def render_depth(self, camera: str) -> np.ndarray:
        """(H, W) float32 upright depth (metres along the optical axis) of `camera`."""
        return self._renderer.depth(self.sync_kinematics(), camera)

    def _observation(self, render: bool) -> dict:
        obs = {"state": self.state_vector(), "instruction": self.instruction}
        if render:
            obs["images"] = self.render_images()
        return obs

    def render(self):
        if self.render_mode == "rgb_array":
            return self._renderer.render(self.sync_kinematics(), self.cameras[0])
        return None

    # -- state and geometry ------------------------------------------------------------------
    def get_sim_state(self) -> np.ndarray:
        """The flattened MuJoCo state (the HDF5 `states` row: time, qpos, qvel)."""
        return np.array(self.sim.get_state().flatten(), dtype=np.float64)

    def set_sim_state(self, flat: np.ndarray) -> None:
        """Restore a flattened state (e.g. a demo's `states` row). The fixture layout is a model
        parameter: reset to the demo's init state id first."""
        flat = np.asarray(flat, dtype=np.float64)
        expected = self.get_sim_state().shape
        if flat.shape != expected:
            raise ValueError(f"sim state must be shaped {expected}, got {flat.shape}")
        self._raw_obs = self._env.regenerate_obs_from_state(flat)

    def camera_model(self, camera: str = "agentview", resolution=None) -> CameraModel:
        """The camera's intrinsics/extrinsics now, at `resolution` (default: the env's)."""
        h, w = (self.height, self.width) if resolution is None else _resolution(resolution)
        self.sync_kinematics()
        return camera_model(self.sim, camera, h, w)

    def check_success(self) -> bool:
        return bool(self._env.check_success())

    def goal_conditions(self) -> list[bool]:
        """Each condition of the task's BDDL goal (a conjunction; success = all hold), evaluated now."""
        env = self._env.env
        return [bool(env._eval_predicate(state)) for state in env.parsed_problem["goal_state"]]

    def scene_tasks_done(self) -> list[int]:
        """The tasks of this scene (`suites.scene_tasks`, this one included) whose whole goal holds
        now. A failed episode that completes another task of its scene did the wrong task: what
        an instruction or a trace is there to prevent."""
        env, task = self._env.env, self.spec_task
        return [
            tid
            for tid in scene_tasks(task.suite, task.task_id)
            if all(env._eval_predicate(state) for state in goal_predicates(task.suite, tid))
        ]

    def goal_progress(self) -> dict:
        """How many goal conditions hold now: partial progress on multi-stage tasks, which a
        success rate near 0 (small training budgets) does not show; and which tasks of the scene
        are done."""
        met = self.goal_conditions()
        return {
            "goals_met": sum(met),
            "goals_total": len(met),
            "scene_tasks_done": self.scene_tasks_done(),
        }

    def close(self):
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderer = None
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None
