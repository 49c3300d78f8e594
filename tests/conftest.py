"""Shared test set-up: offline everything, and paths to the bundled example data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests never touch the network; LIBERO renders offscreen on the CPU.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "datasets" / "examples"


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
