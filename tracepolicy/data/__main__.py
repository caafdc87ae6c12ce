"""``python -m tracepolicy.data <command> key=value ...``: generate, label, label-lerobot, lift-error,
contact-sheet.

Each command is a ``main(argv)`` of its own module (or ``module:function``); imports are lazy so
``--help`` is instant.
"""

import importlib
import sys

from tracepolicy.errors import report_user_errors

COMMANDS = {
    "generate": ("tracepolicy.data.generate", "make demonstrations with the scripted experts"),
    "label": ("tracepolicy.data.labels", "write ground-truth trace labels for demo files"),
    "label-lerobot": (
        "tracepolicy.training.lerobot_io:label_main",
        "trace labels for a LeRobot dataset from its end-effector path and gripper events",
    ),
    "lift-error": (
        "tracepolicy.data.lift_error",
        "how far 3-D-lifted trace labels lie from the objects' true paths",
    ),
    "contact-sheet": (
        "tracepolicy.data.contact_sheet",
        "draw first frames with their traces into a PNG",
    ),
}


@report_user_errors
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        lines = [f"  {name:14s} {help_}" for name, (_, help_) in COMMANDS.items()]
        print(
            "usage: python -m tracepolicy.data <command> key=value ...\n\ncommands:\n"
            + "\n".join(lines)
        )
        if argv and argv[0] not in ("-h", "--help"):
            print(f"\nunknown command {argv[0]!r}", file=sys.stderr)
            return 2
        return 0
    module_name, _, function = COMMANDS[argv[0]][0].partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, function or "main")(argv[1:]) or 0


if __name__ == "__main__":
    sys.exit(main())
