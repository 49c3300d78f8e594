#!/usr/bin/env bash
# Creates (or refreshes) the project environment in .venv/ with the pinned versions of constraints.txt: the
# robot runtime plus the toolkit, dev and sim extras (a robot computer needs only `pip install .`).
# Idempotent: a stamp of pyproject.toml + constraints.txt skips the install when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
  local cand
  for cand in "${PYTHON:-}" python3.12; do
    if [ -n "$cand" ] && "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
      echo "$cand"; return 0
    fi
  done
  # pyenv installs 3.12 without putting it on the active path.
  for cand in "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
    if [ -x "$cand" ]; then echo "$cand"; return 0; fi
  done
  return 1
}

stamp_now=$(cat pyproject.toml constraints.txt plugins/lerobot_env_r2c/pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ "$(cat .venv/.setup-stamp 2>/dev/null)" = "$stamp_now" ]; then
  echo "setup: .venv is up to date"
  exit 0
fi

PY=$(find_python) || { echo "setup: error: Python 3.12 was not found (set PYTHON=/path/to/python3.12)." >&2; exit 2; }
echo "setup: creating .venv with $PY"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
# The toolkit extra (torch, Lightning, LeRobot, ...) on top of the robot runtime, plus tests and the simulator.
.venv/bin/python -m pip install --quiet -c constraints.txt -e ".[toolkit,dev,sim]"
# The LeRobot plugin that registers `--env.type=r2c_libero` (LeRobot imports installed `lerobot_env_*` packages).
.venv/bin/python -m pip install --quiet --no-deps -e plugins/lerobot_env_r2c
.venv/bin/python -m pip check
echo "$stamp_now" > .venv/.setup-stamp
echo "setup: done"
