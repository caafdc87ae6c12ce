"""Pool workers of a killed job end with it."""

import signal
import subprocess
import sys
import time

import psutil
import pytest

PARENT = """
import sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from tracepolicy.workers import exit_with_parent

init = exit_with_parent if sys.argv[1] == "with" else None
with ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=init) as pool:
    futures = [pool.submit(time.sleep, 120) for _ in range(2)]
    print("started", flush=True)
    time.sleep(120)
"""


def _pool_workers(pid: int) -> list[psutil.Process]:
    """The spawn workers among the children (not multiprocessing's resource tracker)."""
    return [c for c in psutil.Process(pid).children() if "spawn_main" in " ".join(c.cmdline())]


def _workers_after_parent_is_killed(mode: str) -> list[psutil.Process]:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, mode], stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout.readline().strip() == "started"
    deadline = time.monotonic() + 30
    while len(workers := _pool_workers(parent.pid)) < 2:
        assert time.monotonic() < deadline, "the pool's workers never started"
        time.sleep(0.1)
    time.sleep(0.5)  # the initializers have run by now: the tasks are submitted
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    return alive


@pytest.mark.parametrize("mode", ["with", "without"])
def test_pool_workers_end_when_their_parent_is_killed(mode):
    alive = _workers_after_parent_is_killed(mode)
    try:
        if mode == "with":
            assert alive == []
        else:  # the control: without it, a killed parent's spawn workers run on
            assert len(alive) == 2
    finally:
        for p in alive:
            p.kill()
