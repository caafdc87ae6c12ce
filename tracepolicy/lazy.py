"""Lazy package attributes (PEP 562): names that load a heavy submodule (MuJoCo) on first use."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable


def lazy_attributes(package: str, modules: dict[str, tuple[str, ...]]) -> tuple[Callable, Callable]:
    """`__getattr__, __dir__ = lazy_attributes(__name__, {submodule: (name, ...)})` in a package's
    `__init__`: `package.name` imports `package.submodule` the first time it is read."""
    names = {name: module for module, members in modules.items() for name in members}

    def __getattr__(name: str):
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)  # later reads skip __getattr__
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
