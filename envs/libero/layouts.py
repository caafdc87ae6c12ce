"""Fresh layouts: start states drawn by the env's own placement sampler instead of an official init state.

On every reset LIBERO samples the task's layout from its BDDL regions: fixtures first, then the objects
(robosuite's placement initializers, driven by numpy's global RNG). An official init state is one such
draw, saved; a sampled layout is another, made reproducible by seeding numpy's RNG from the task and the
layout seed (`layout_rng_seed`). The draw is checked against the task's 50 official init states, which
evaluation uses, and refused where it coincides with one of them (`check_layout`).

The pure checks live here (numpy only); `LiberoEnv.reset(options={"layout_seed": s})` draws.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Where a demo or an episode starts: an official init state, or a layout drawn here.
LAYOUT_KINDS = ("official", "sampled")
# Part of the shard cache key of generated demos: bump it when a seed would map to another layout.
LAYOUT_SAMPLER_VERSION = "layouts-1"
# A sampled layout coincides with an official init state when every movable object stands within this
# distance (metres) of its place there. Measured on libero_goal task 8, libero_spatial task 5 and
# libero_10 task 9: their distinct official init states are never closer than 4.2 mm to each other
# (median nearest neighbour 10-16 mm; the BDDL regions are a few cm wide), and 50 fresh draws each land
# 4.8-6.4 mm at the least (median 10-12 mm) from the nearest official one. 2 mm is half the closest pair
# that LIBERO itself counts as two evaluation scenes, and far above float noise (a replay is exact).
# Positions only: a draw that also differs in yaw differs more, so leaving yaw out can only refuse more.
OVERLAP_TOLERANCE_M = 0.002
# A draw whose object stands this far above or below every official init state's height of that object
# is not a layout of the task: in libero_spatial task 9 LIBERO's sampler, under the env's soft reset,
# puts the bowl 0.9 m above the cabinet top that the official init states put it on.
HEIGHT_MARGIN_M = 0.02
# Refused draws are replaced by the next draws of the same seed's stream, at most this often.
MAX_DRAWS = 20


class LayoutError(ValueError):
    """A layout seed that gives no usable layout; the message names the task and the seed."""


@dataclass(frozen=True)
class SampledLayout:
    """The start state a layout seed gives, and how it was checked."""

    seed: int
    state: np.ndarray = field(repr=False)  # flattened MuJoCo state, as an official init state
    draw: int  # the draw of the seed's stream that was kept (0 unless earlier ones were refused)
    nearest_init_state_id: int  # the official init state closest to it
    nearest_distance_m: float  # max over movable objects of their distance to it
    refused: tuple[dict, ...] = ()  # {"draw", "init_state_id", "distance_m"} of each refused draw

    def attrs(self) -> dict:
        """What a demo records about its layout (HDF5 attributes)."""
        return {
            "tracepolicy_layout": "sampled",
            "tracepolicy_layout_seed": self.seed,
            "tracepolicy_layout_draw": self.draw,
            "tracepolicy_layout_nearest_init_state": self.nearest_init_state_id,
            "tracepolicy_layout_nearest_distance_m": self.nearest_distance_m,
            "tracepolicy_layout_refused": list(self.refused),
        }


def layout_rng_seed(task_id: int, layout_seed: int) -> int:
    """numpy's global seed for a layout seed; a stream of its own (`fixture_seed` draws from
    SeedSequence([task, init state id]) without a spawn key), so layout seed k and init state k differ."""
    seq = np.random.SeedSequence([task_id, layout_seed], spawn_key=(1,))
    return int(seq.generate_state(1)[0])


def object_positions(states: np.ndarray, qpos_addrs: list[int]) -> np.ndarray:
    """(..., O, 3) positions of the movable objects in flattened states (time, qpos, qvel)."""
    states = np.asarray(states, dtype=np.float64)
    return np.stack([states[..., 1 + a : 4 + a] for a in qpos_addrs], axis=-2)


def nearest_init_state(
    state: np.ndarray, init_states: np.ndarray, qpos_addrs: list[int]
) -> tuple[int, float]:
    """(id, distance) of the official init state nearest to `state`: the largest distance of any
    movable object from its place there."""
    mine = object_positions(state, qpos_addrs)
    theirs = object_positions(init_states, qpos_addrs)
    d = np.linalg.norm(theirs - mine, axis=-1).max(axis=-1)
    k = int(np.argmin(d))
    return k, float(d[k])


def check_heights(
    state: np.ndarray, init_states: np.ndarray, qpos_addrs: list[int], names: list[str], where: str
) -> None:
    """Raise LayoutError when an object stands outside the heights the official init states give it."""
    z = object_positions(state, qpos_addrs)[:, 2]
    official = object_positions(init_states, qpos_addrs)[..., 2]
    low, high = official.min(axis=0) - HEIGHT_MARGIN_M, official.max(axis=0) + HEIGHT_MARGIN_M
    for name, zi, lo, hi in zip(names, z, low, high, strict=True):
        if not lo <= zi <= hi:
            raise LayoutError(
                f"{where}: the placement sampler put {name} at z={zi:.3f} m, outside "
                f"[{lo:.3f}, {hi:.3f}] m (the official init states' heights +- {HEIGHT_MARGIN_M} m); "
                "sampled layouts of this task are not supported"
            )
