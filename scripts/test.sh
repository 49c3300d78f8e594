#!/usr/bin/env bash
# Sets up .venv (if needed) and runs the test suite. CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline HF_HUB_OFFLINE=1
.venv/bin/ruff check r2c tests
exec .venv/bin/python -m pytest "$@"
