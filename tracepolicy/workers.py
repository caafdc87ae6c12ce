"""Pool workers that end with the job that started them."""

from __future__ import annotations

import ctypes
import signal
import sys

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def exit_with_parent() -> None:
    """Have Linux send this process SIGTERM when its parent dies, however it dies.

    A pool's own shutdown covers a normal exit or an exception, not a parent killed by a signal:
    its spawn workers would then run on, holding CPU and GL contexts. Call it in a worker's
    initializer. A no-op off Linux.
    """
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
