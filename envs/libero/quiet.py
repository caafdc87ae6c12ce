"""Import robosuite without the two notices it prints on every start, keeping everything else.

robosuite logs "No private macro file found!" (+ two lines of advice) because the library runs on
robosuite's default macros on purpose, and its wrappers print "make sure gym is installed" because
only gymnasium is installed (the GymWrapper is never used). Both repeat in every env process and
drown the progress bars; any other message robosuite emits still comes through.
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys

_LOGGED = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
)
_PRINTED = "Warning: make sure gym is installed if you want to use the GymWrapper."


class _DropKnownNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(_LOGGED)


def import_robosuite_quietly() -> None:
    if "robosuite.wrappers" in sys.modules:
        return
    # robosuite's DefaultLogger fetches this logger by name, so the filter is in place before it logs.
    logging.getLogger("robosuite_logs").addFilter(_DropKnownNotices())
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            import robosuite  # noqa: F401
            import robosuite.wrappers  # noqa: F401
    finally:
        kept = [ln for ln in out.getvalue().splitlines(keepends=True) if ln.strip() != _PRINTED]
        sys.stdout.write("".join(kept))
