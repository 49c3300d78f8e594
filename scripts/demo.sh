#!/usr/bin/env bash
# Sets up .venv (if needed) and runs the main job on the bundled example data.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export WANDB_MODE="${WANDB_MODE:-offline}" HF_HUB_OFFLINE=1
exec .venv/bin/r2c demo "$@"
