"""How far a lifted trace lies from the object's true 3-D path: the error `trace_frame=gripper3d` starts from.

    python -m tracepolicy.data lift-error path=DEMO_DIR demos_per_file=5 out=DIR

For every query of every demo whose label follows an object (not the gripper fallback), the labelled
2-D trace is lifted with its first-point depth (``policy.trace_conditioning.lift_trace``, as the
policy does) and its first and last points are compared with the tracked object's 3-D position at
the query step and at the end of its stage (one physics replay per demo, as the labeller's). The
sidecars must hold depths (``label depth=true``). Writes ``lift_error.json`` and ``lift_error.md``
(median and 90th percentile per task, in centimetres).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracepolicy.data import sidecar
from tracepolicy.io import atomic_write, atomic_write_json


def file_errors(demo_path: Path, max_demos: int | None = None) -> dict:
    """Per-query first/last-point errors (metres) and path lengths of one labelled demo file."""
    import torch

    from tracepolicy.data import labels
    from tracepolicy.data.hdf5 import ATTR_STAGES, DemoFileReader
    from tracepolicy.data.scene_camera import scene_projection
    from tracepolicy.envs.libero import LiberoEnv
    from tracepolicy.paths import trace_sidecar
    from tracepolicy.policy.trace_conditioning import lift_trace

    first, last, travel = [], [], []
    with DemoFileReader(demo_path) as reader:
        suite, task_id = sidecar.task_of_file(reader.data_attrs, demo_path)
        projection = torch.tensor(scene_projection(suite, task_id), dtype=torch.float64)[None]
        env = LiberoEnv(
            suite, task_id, cameras=(sidecar.CAMERA,), resolution=64, render_profile="fast"
        )
        try:
            with sidecar.open_sidecar(trace_sidecar(demo_path)) as f:
                for key in reader.demo_keys[:max_demos]:
                    states = reader._group(key)["states"][()]
                    attrs = reader.demo_attrs(key)
                    traces = sidecar.read(f, key, sidecar.TRACE_REQUERY, len(states))
                    depth = sidecar.read(f, key, sidecar.DEPTH_REQUERY, len(states))
                    q = f[key][sidecar.QUERY_STEP_REQUERY][()]
                    fallback = f[key][sidecar.FALLBACK][()]
                    stage_id = f[key][sidecar.STAGE_ID][()]
                    labels.reset_to_demo(env, attrs)
                    camera_pos = env.camera_model(sidecar.CAMERA).camera_to_world[:3, 3]
                    track = labels.replay_track(env.sim, states, camera_pos)
                    stages = sidecar.stages_from_attr(attrs[ATTR_STAGES], len(states), key)
                    bodies = labels.stage_bodies(env.sim.model._model, stages, track)
                    for qs in np.unique(q):
                        t = int(np.flatnonzero(q == qs)[0])
                        if fallback[t] or not np.isfinite(depth[t]):
                            continue
                        st = stages[stage_id[t]]
                        path = track.point[
                            qs : max(st.end, qs + 1), track.index(bodies[stage_id[t]])
                        ]
                        lifted = lift_trace(
                            torch.tensor(traces[t], dtype=torch.float64)[None],
                            torch.tensor([float(depth[t])], dtype=torch.float64),
                            projection,
                        )[0].numpy()
                        first.append(float(np.linalg.norm(lifted[0] - path[0])))
                        last.append(float(np.linalg.norm(lifted[-1] - path[-1])))
                        travel.append(float(np.linalg.norm(path[-1] - path[0])))
        finally:
            env.close()
    return {
        "suite": suite,
        "task_id": task_id,
        "first_m": first,
        "last_m": last,
        "travel_m": travel,
    }


def _summary(errors: list[float]) -> dict:
    if not errors:
        return {"median_cm": None, "p90_cm": None}
    return {
        "median_cm": round(100 * float(np.median(errors)), 2),
        "p90_cm": round(100 * float(np.percentile(errors, 90)), 2),
    }


def table(rows: dict[str, dict]) -> str:
    lines = [
        "| demo file | queries | first point, median (p90) cm | last point, median (p90) cm | "
        "object travel, median cm |",
        "| --- | ---: | --- | --- | ---: |",
    ]
    for name, r in rows.items():
        if not r["queries"]:
            lines.append(f"| {name} | 0 | - (gripper-path labels only) | - | - |")
            continue
        f, la = r["first"], r["last"]
        lines.append(
            f"| {name} | {r['queries']} | {f['median_cm']:.1f} ({f['p90_cm']:.1f}) | "
            f"{la['median_cm']:.1f} ({la['p90_cm']:.1f}) | {r['travel_median_cm']:.1f} |"
        )
    return "\n".join(lines) + "\n"


@dataclass
class LiftErrorConfig:
    """``python -m tracepolicy.data lift-error path=<demo file or folder> [demos_per_file=N] [out=DIR]``"""

    path: str | None = None
    demos_per_file: int | None = None  # None: every demo
    out: str | None = None  # default: print only


def main(argv: list[str] | None = None) -> int:
    from tracepolicy.data.cli_args import parse_command
    from tracepolicy.data.labels import LabelConfig, demo_files

    cfg = parse_command("lift-error", LiftErrorConfig, argv)
    if cfg is None:
        return 0
    rows = {}
    for path in demo_files(LabelConfig(path=cfg.path)):
        e = file_errors(path, cfg.demos_per_file)
        rows[path.name] = {
            "suite": e["suite"],
            "task_id": e["task_id"],
            "queries": len(e["first_m"]),
            "first": _summary(e["first_m"]),
            "last": _summary(e["last_m"]),
            "travel_median_cm": _summary(e["travel_m"])["median_cm"],
        }
    md = table(rows)
    print(md, end="")
    if cfg.out:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "lift_error.json", {"path": cfg.path, "files": rows})
        atomic_write(out / "lift_error.md", md)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
