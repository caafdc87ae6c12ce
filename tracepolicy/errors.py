"""User errors: a bad value or a bad file the user can fix, as opposed to a bug in the library.

The command lines (train.py, eval.py, ``python -m tracepolicy.*``) print a `UserError` as one line and
exit with status 2; any other exception is a bug and keeps its traceback. Each subclass also derives
from the builtin a caller would expect (ValueError, FileNotFoundError), so ``except ValueError`` still
catches it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import Any

USER_ERROR_EXIT = 2


class UserError(Exception):
    """A mistake in the request or in the user's files; the message names the value or the file."""


class ConfigError(UserError, ValueError):
    """A config value that cannot work (names the key, the value and what is expected)."""


class MissingFileError(UserError, FileNotFoundError):
    """A file or folder the request needs does not exist."""


class OutputExistsError(UserError, FileExistsError):
    """The output folder already holds results that the request would overwrite or mix with."""


class BadFileError(UserError, ValueError):
    """A file exists but is truncated, corrupt or of another kind than expected."""


def report_user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run `fn`; a `UserError` becomes ``error: <message>`` on stderr and exit status 2."""

    @wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(USER_ERROR_EXIT)

    return wrapper
