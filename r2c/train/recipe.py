"""Recipes that continue other recipes: a top-level ``base: OTHER.yaml`` key.

A continuation run (another learning rate, more data, a later start) changes a few keys of the recipe it
continues. With ``base`` it names that recipe (a path relative to its own folder) and lists only what differs;
nested sections merge key by key and a list replaces the base's list whole (jsonargparse applies each
``--config`` over the previous ones). A base may itself have a base.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from r2c.errors import R2CError

BASE_KEY = "base"


def config_chain(recipe: Path) -> list[str]:
    """The ``--config`` values for ``recipe``: its bases' paths first (the farthest first), then the recipe itself
    (its path, or its YAML text without ``base`` when it names one). Raises R2CError in one sentence on a missing
    or unreadable recipe or base, a cycle, or a recipe whose YAML does not parse or is not a mapping of sections."""
    if not recipe.is_file():
        raise R2CError(f"recipe {recipe} does not exist (the bundled ones are in recipes/).")
    chain: list[str] = []
    seen: list[Path] = []
    path = recipe
    while True:
        resolved = path.resolve()
        if resolved in seen:
            names = " -> ".join(str(p) for p in [*seen, resolved])
            raise R2CError(f"recipe {recipe} has a cycle of bases ({names}).")
        seen.append(resolved)
        try:
            content = yaml.safe_load(path.read_text())
        except OSError as err:
            raise R2CError(f"recipe {path} cannot be read: {err.strerror or err}.") from None
        except yaml.YAMLError as err:
            raise R2CError(f"recipe {path} is not valid YAML: {' '.join(str(err).split())[:200]}") from None
        if content is None:
            content = {}
        if not isinstance(content, dict):
            what = f"{content!r:.60}"
            raise R2CError(f"recipe {path} must be a mapping of sections (trainer, model, data, ...), not {what}.")
        base = content.pop(BASE_KEY, None)
        if base is None:
            chain.append(str(path))
            break
        if not isinstance(base, str) or not base:
            raise R2CError(f"recipe {path}: '{BASE_KEY}' must name one recipe file (a path relative to {path.parent}).")
        chain.append(yaml.safe_dump(content, sort_keys=False) if content else "{}")
        parent, path = path, path.parent / base
        if not path.is_file():
            raise R2CError(f"recipe {parent} names the base {base}, and {path} does not exist.")
    return chain[::-1]


def config_args(recipe: Path) -> list[str]:
    """``["--config", C1, "--config", C2, ...]`` for LightningCLI: :func:`config_chain` of ``recipe``."""
    return [arg for config in config_chain(recipe) for arg in ("--config", config)]
