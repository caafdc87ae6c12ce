"""key=value arguments over a dataclass config, shared by the ``python -m tracepolicy.data`` commands."""

from __future__ import annotations

import dataclasses


def wants_help(argv: list[str]) -> bool:
    return any(a in ("-h", "--help") for a in argv)


def help_text(command: str, doc: str | None, schema: type) -> str:
    fields = ", ".join(f.name for f in dataclasses.fields(schema))
    return f"{(doc or '').strip()}\n\npython -m tracepolicy.data {command} key=value ...\narguments: {fields}"


def parse_key_values[T](command: str, schema: type[T], argv: list[str]) -> T:
    """Unknown keys, bad types and arguments without '=' exit with a message naming them."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    bad = [a for a in argv if "=" not in a]
    if bad:
        raise SystemExit(f"{command}: expected key=value arguments, got {bad}")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.from_dotlist(argv))
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        raise SystemExit(f"{command}: bad argument: {e}") from None
    except ValueError as e:  # a dataclass __post_init__ check
        raise SystemExit(f"{command}: {e}") from None


def parse_command[T](command: str, schema: type[T], argv: list[str] | None) -> T | None:
    """A command's config from key=value arguments, or None after printing its help (-h / --help)."""
    argv = list(argv or [])
    if wants_help(argv):
        print(help_text(command, schema.__doc__, schema))
        return None
    return parse_key_values(command, schema, argv)
