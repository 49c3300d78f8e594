#!/usr/bin/env bash
# Sets up .venv (if needed) and runs the test suite. CI runs exactly this. The suite also builds .venv-runtime/,
# the robot computer's install (`pip install .`: numpy, OpenCV, ONNX Runtime, r2c; no torch), once per change of
# pyproject.toml/constraints.txt, and runs the runtime there (tests/test_runtime_install.py).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline HF_HUB_OFFLINE=1
.venv/bin/ruff check r2c tests
exec .venv/bin/python -m pytest "$@"
