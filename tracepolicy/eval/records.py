"""Finished episodes as an append-only JSONL log, and atomic writes for everything else.

The log is what makes an evaluation resumable: an episode is appended (and fsynced) only once it
has finished, so a rerun skips exactly the episodes that are in the log and runs the rest. A torn
last line from a killed process is ignored (that episode simply runs again).
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tracepolicy.errors import BadFileError, OutputExistsError
from tracepolicy.io import atomic_write


@dataclass
class EpisodeRecord:
    suite: str
    task_id: int
    task_name: str
    init_state_id: int
    seed: int
    success: bool
    length: int  # policy steps taken (settle steps excluded)
    limit: int
    sim_error: str | None = None  # the env's divergence report, or an env crash
    policy_error: str | None = None  # e.g. the policy produced non-finite actions
    planner_queries: int = 0
    planner_failures: int = 0
    planner_latency_s: float = 0.0
    planner_failure_kinds: dict[str, int] = field(default_factory=dict)
    planner_repaired: int = 0  # answers with a point count other than 8, resampled
    trace_error_px: float | None = None  # mean point error vs the clean trace (corrupted planners)
    # Goal conditions (of the BDDL conjunction) holding at once, the most at any chunk end.
    goals_met_max: int | None = None
    goals_total: int | None = None
    # Other tasks of the same scene whose goal came to hold during the episode (not at t = 0):
    # a wrong task done. None where the env does not report its scene's tasks.
    other_tasks_done: list[int] | None = None
    start_state_sha1: str | None = None  # digest of the sim state at t = 0 (after settling)
    env_init_state_id: int | None = None  # what the env itself reported in info["init_state_id"]
    video: str | None = None
    wall_s: float = 0.0

    def key(self) -> tuple[str, int, int]:
        return (self.suite, self.task_id, self.init_state_id)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@contextmanager
def exclusive_lock(folder: str | os.PathLike) -> Iterator[None]:
    """Hold an OS lock (flock) on `folder/.lock` for the block; refuse if another process holds it.

    The kernel drops the lock when its holder dies, so a killed run never leaves it behind.
    """
    path = Path(folder) / ".lock"
    with open(path, "a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputExistsError(
                f"{folder}: another evaluation is writing into this folder (it holds {path}); "
                "wait for it to finish or use another out_dir"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


class EpisodeLog:
    """`episodes.jsonl` of one run: load finished episodes, append new ones durably."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.episodes: dict[tuple[str, int, int], dict[str, Any]] = {}
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        lines = self.path.read_text().splitlines()
        good = []
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if lineno == len(lines):  # torn write of a killed run: rerun that episode
                    break
                raise BadFileError(
                    f"{self.path}:{lineno}: corrupt episode record (not JSON); only a torn last "
                    "line is repaired by itself"
                ) from None
            try:
                key = (rec["suite"], int(rec["task_id"]), int(rec["init_state_id"]))
            except (KeyError, TypeError, ValueError):
                raise BadFileError(
                    f"{self.path}:{lineno}: not an episode record (needs suite, task_id, "
                    "init_state_id)"
                ) from None
            if key in self.episodes:
                raise BadFileError(f"{self.path}:{lineno}: episode {key} recorded twice")
            self.episodes[key] = rec
            good.append(line)
        if len(good) != sum(1 for ln in lines if ln.strip()):
            # Drop the torn tail so the next append starts on a clean line.
            atomic_write(self.path, "".join(g + "\n" for g in good))

    def done(self, suite: str, task_id: int, init_state_id: int) -> bool:
        return (suite, task_id, init_state_id) in self.episodes

    def append(self, record: EpisodeRecord) -> None:
        key = record.key()
        if key in self.episodes:
            raise ValueError(f"{self.path}: episode {key} is already recorded")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(record.to_dict())
        with open(self.path, "a") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.episodes[key] = record.to_dict()

    def records(self) -> list[dict[str, Any]]:
        return sorted(
            self.episodes.values(), key=lambda r: (r["suite"], r["task_id"], r["init_state_id"])
        )
