"""Camera geometry against ground truth no one wrote by hand: MuJoCo's own segmentation render."""

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
from tracepolicy.envs.libero import SETTLE_ACTION, LiberoEnv, SceneRenderer, get_task, n_tasks

pytestmark = [pytest.mark.sim, pytest.mark.slow]

SUITE = "libero_goal"
RESOLUTIONS = [(128, 128), (96, 160)]  # square, and non-square to catch an aspect/axis mix-up
OCCLUSION_MARGIN_M = 0.01
INIT_STATES_PER_TASK = (0, 7)


def _scene_key(task_id: int) -> str:
    """Tasks whose BDDL declares the same regions, fixtures and objects build the same MuJoCo
    model (all of libero_goal shares one kitchen), so one env can show every task's init states."""
    text = Path(get_task(SUITE, task_id).bddl_path).read_text()
    scene = re.search(r"\(:regions.*?\(:objects[^)]*\)", text, re.S)
    assert scene, f"cannot find the scene declaration in {get_task(SUITE, task_id).bddl_path}"
    return scene.group(0)


def _object_bodies(model: mujoco.MjModel, root_body: str) -> set[int]:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_body)
    bodies = set()
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = model.body_parentid[a]
        if a == root:
            bodies.add(b)
    return bodies


def _body_mask(model: mujoco.MjModel, seg: np.ndarray, bodies: set[int]) -> np.ndarray:
    is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
    geom_ids = np.where(is_geom, seg[..., 0], 0)
    geom_in_object = np.isin(model.geom_bodyid, list(bodies))
    return is_geom & geom_in_object[geom_ids]


def _show_init_state(env: LiberoEnv, task_id: int, k: int) -> None:
    if task_id == env.spec_task.task_id:
        env.reset(options={"init_state_id": k})
        return
    env.set_sim_state(get_task(SUITE, task_id).init_states[k])
    for _ in range(10):
        env.step_physics(SETTLE_ACTION)


def _check_state(env: LiberoEnv, renderers: dict, label: str) -> tuple[int, int, int, list[str]]:
    """(hits, hits if the image were raw/upside-down, occluded, failures) over the movable
    objects at each resolution, in the env's current state."""
    model, data = env.sim.model._model, env.sync_kinematics()
    hits = flipped_hits = occluded = 0
    failures = []
    for (h, w), renderer in renderers.items():
        seg = renderer.segmentation(data, "agentview")
        depth = renderer.depth(data, "agentview")
        assert seg.shape == (h, w, 2) and depth.shape == (h, w)
        cam = env.camera_model("agentview", resolution=(h, w))
        for name, obj in env.robosuite_env.objects_dict.items():
            root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)
            proj = cam.project(data.xipos[root])  # the object's centre of mass
            mask = _body_mask(model, seg, _object_bodies(model, obj.root_body))
            if not proj.in_image:
                failures.append(f"{label} {name} @{h}x{w}: centre outside the image")
                continue
            col, row = np.floor(proj.xy).astype(int)
            if mask[row, col]:
                hits += 1
            elif depth[row, col] < proj.depth - OCCLUSION_MARGIN_M:
                occluded += 1  # something in front of the centre (e.g. the cabinet)
            else:
                failures.append(f"{label} {name} @{h}x{w}: centre at {proj.xy} is off its mask")
            flipped_hits += bool(mask[h - 1 - row, col])
    return hits, flipped_hits, occluded, failures


def test_object_centres_project_onto_their_segmentation_masks():
    total_hits = total_flipped = total_occluded = 0
    failures = []
    envs: dict[str, LiberoEnv] = {}
    renderers_by_model: dict = {}
    try:
        for task_id in range(n_tasks(SUITE)):
            key = _scene_key(task_id)
            if key not in envs:
                envs[key] = LiberoEnv(SUITE, task_id, cameras=("agentview",), resolution=128)
            env = envs[key]
            model = env.sim.model._model
            for res in RESOLUTIONS:
                if (key, res) not in renderers_by_model:
                    renderers_by_model[key, res] = SceneRenderer(model, *res, env.render_profile)
            renderers = {res: renderers_by_model[key, res] for res in RESOLUTIONS}
            for k in INIT_STATES_PER_TASK:
                _show_init_state(env, task_id, k)
                hits, flipped, occluded, state_failures = _check_state(
                    env, renderers, f"task {task_id} init {k}"
                )
                total_hits += hits
                total_flipped += flipped
                total_occluded += occluded
                failures += state_failures
    finally:
        for renderer in renderers_by_model.values():
            renderer.close()
        for env in envs.values():
            env.close()
    print(f"hits {total_hits}, occluded {total_occluded}, hits if flipped {total_flipped}")
    assert not failures, "\n".join(failures)
    # Most centres are visible, so the check is not vacuous ...
    assert total_hits >= 3 * total_occluded and total_hits >= 80
    # ... and the convention matters: the same points on an upside-down image mostly miss.
    assert total_flipped < total_hits / 3
