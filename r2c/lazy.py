"""Lazy re-exports for package ``__init__`` files: a public name is imported from its module on first use, so
importing a package stays cheap and never pulls in heavy dependencies (torch) it does not need."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_getattr(package: str, exports: dict[str, str]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` that resolves ``exports`` (public name -> defining module) on demand."""

    def __getattr__(name: str) -> Any:
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
