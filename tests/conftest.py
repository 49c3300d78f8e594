"""Shared test set-up: offline everything, and paths to the bundled example data."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# Tests never touch the network; LIBERO renders offscreen on the CPU.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

# Lightning gives its loggers a handler on the sys.stderr of its first import. Imported inside a test, that is
# pytest's capture of the test, closed after it, and every later run in the process logs into a closed file (the
# one-sentence error checks of tests/test_write_errors.py then read logging tracebacks). Import it here, at the
# real stderr.
import lightning.pytorch  # noqa: F401

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "datasets" / "examples"


@pytest.fixture(autouse=True)
def _no_wandb_service_left() -> object:
    """A training test's offline wandb run is finished and its wandb-core service stopped after the test: the
    service otherwise lives as long as the pytest process and, idle, can keep a core busy for every later test."""
    yield
    wandb = sys.modules.get("wandb")
    if wandb is None:
        return
    if wandb.run is not None:
        wandb.finish()
    wandb.teardown()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def example_dataset() -> Path:
    """The bundled LeRobot v3 example dataset recorded from LIBERO."""
    path = EXAMPLES / "libero-mini"
    if not (path / "meta" / "info.json").is_file():
        pytest.fail(f"the bundled example dataset is missing at {path}")
    return path
