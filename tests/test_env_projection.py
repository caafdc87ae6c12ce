"""Camera geometry against ground truth no one wrote by hand: MuJoCo's own segmentation render."""

import mujoco
import numpy as np
import pytest

from tracepolicy.envs.libero import LiberoEnv, SceneRenderer, n_tasks

pytestmark = [pytest.mark.sim, pytest.mark.slow]

SUITE = "libero_goal"
RESOLUTIONS = [(128, 128), (96, 160)]  # square, and non-square to catch an aspect/axis mix-up
OCCLUSION_MARGIN_M = 0.01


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


def _check_task(task_id: int) -> tuple[int, int, int, list[str]]:
    """(hits, hits if the image were raw/upside-down, occluded, failures) over objects and
    resolutions for one task."""
    env = LiberoEnv(SUITE, task_id, cameras=("agentview",), resolution=RESOLUTIONS[0])
    try:
        env.reset(options={"init_state_id": task_id % 50})
        model, data = env.sim.model._model, env.sim.data._data
        objects = env.robosuite_env.objects_dict
        hits = flipped_hits = occluded = 0
        failures = []
        for h, w in RESOLUTIONS:
            renderer = SceneRenderer(model, h, w, env.render_profile)
            try:
                seg = renderer.segmentation(data, "agentview")
                depth = renderer.depth(data, "agentview")
            finally:
                renderer.close()
            assert seg.shape == (h, w, 2) and depth.shape == (h, w)
            cam = env.camera_model("agentview", resolution=(h, w))
            for name, obj in objects.items():
                bodies = _object_bodies(model, obj.root_body)
                centre = data.xipos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)]
                proj = cam.project(centre)
                mask = _body_mask(model, seg, bodies)
                if not proj.in_image:
                    failures.append(f"task {task_id} {name} @{h}x{w}: centre outside the image")
                    continue
                col, row = np.floor(proj.xy).astype(int)
                if mask[row, col]:
                    hits += 1
                elif depth[row, col] < proj.depth - OCCLUSION_MARGIN_M:
                    occluded += 1  # something in front of the centre (e.g. the cabinet)
                else:
                    failures.append(
                        f"task {task_id} {name} @{h}x{w}: centre at {proj.xy} is off its mask"
                    )
                flipped_hits += bool(mask[h - 1 - row, col])
        return hits, flipped_hits, occluded, failures
    finally:
        env.close()


def test_object_centres_project_onto_their_segmentation_masks():
    total_hits = total_flipped = total_occluded = 0
    failures = []
    for task_id in range(n_tasks(SUITE)):
        hits, flipped, occluded, task_failures = _check_task(task_id)
        total_hits += hits
        total_flipped += flipped
        total_occluded += occluded
        failures += task_failures
    assert not failures, "\n".join(failures)
    # Most centres are visible, so the check is not vacuous ...
    assert total_hits >= 3 * total_occluded and total_hits >= 40
    # ... and the convention matters: the same points on an upside-down image mostly miss.
    assert total_flipped < total_hits / 3
