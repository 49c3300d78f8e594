#!/usr/bin/env bash
# The libero_object policy of export/policy-libero-object/ from nothing: scripted pick-and-place demonstrations
# in LeRobot's LIBERO layout -> LeRobot's merge_datasets -> a copy with only the policy's features ->
# lerobot-train (ACT, resumes from its last checkpoint) -> r2c export policy (float16 + reference frames).
#   bash scripts/train_policy_object.sh            # every step; a finished step is skipped, training resumes
#   STEPS=20000 bash scripts/train_policy_object.sh
#   WARM_START=0 bash scripts/train_policy_object.sh   # from scratch rather than from the shipped weights
# Initial states 20-39 are recorded; lerobot-eval starts its episodes from states 0, 1, 2, ... (20 per task
# never reach 20) and r2c_libero renders its default reference frames at states 45-49.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline HF_HUB_OFFLINE=1
PY=.venv/bin/python
STEPS="${STEPS:-20000}"
STATES="${STATES:-20-39}"
# One dataset per task (each written atomically, so an interrupted run keeps the finished tasks), two at a time.
record_tasks() {
  for task in "$@"; do
    [ -d "datasets/object-pp-parts/task-$task" ] || .venv/bin/r2c libero pick-place \
      --out "datasets/object-pp-parts/task-$task" --tasks "$task" --init-states "$STATES" --seed 0 --quiet
  done
}
# TASKS="0 1 2 3 4 5" records a subset (the shipped checkpoint's tasks); the two workers take alternate tasks.
read -r -a tasks <<< "${TASKS:-0 1 2 3 4 5 6 7 8 9}"
record_tasks "${tasks[@]:0:1}" "${tasks[@]:2:1}" "${tasks[@]:4:1}" "${tasks[@]:6:1}" "${tasks[@]:8:1}" &
record_tasks "${tasks[@]:1:1}" "${tasks[@]:3:1}" "${tasks[@]:5:1}" "${tasks[@]:7:1}" "${tasks[@]:9:1}" &
wait
if [ ! -d datasets/object-pp ]; then
  $PY - <<'PY'
from pathlib import Path
from lerobot.datasets.dataset_tools import merge_datasets
from lerobot.datasets.lerobot_dataset import LeRobotDataset
roots = sorted(Path("datasets/object-pp-parts").glob("task-*"), key=lambda p: int(p.name.split("-")[1]))
parts = [LeRobotDataset(f"local/object-pp-{p.name}", root=p) for p in roots]
merge_datasets(parts, "local/object-pp", output_dir="datasets/object-pp")
PY
fi
if [ ! -d datasets/object-pp-policy ]; then
  $PY - <<'PY'
from lerobot.datasets.dataset_tools import remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from r2c.libero.pick_place_demos import R2C_ONLY_KEYS
full = LeRobotDataset("local/object-pp", root="datasets/object-pp")
remove_feature(full, list(R2C_ONLY_KEYS), output_dir="datasets/object-pp-policy", repo_id="local/object-pp-policy")
PY
fi
if [ -f outputs/policy-object/checkpoints/last/pretrained_model/train_config.json ]; then
  .venv/bin/lerobot-train --config_path=outputs/policy-object/checkpoints/last/pretrained_model/train_config.json \
    --resume=true --steps="$STEPS"
elif [ "${WARM_START:-1}" = 1 ] && [ -f export/policy-libero-object/model.safetensors ]; then
  # Continue from the shipped checkpoint's weights (a new optimiser); WARM_START=0 trains from scratch.
  .venv/bin/lerobot-train --config_path=recipes/policy-act-object.json --policy.path=export/policy-libero-object \
    --steps="$STEPS"
else
  .venv/bin/lerobot-train --config_path=recipes/policy-act-object.json --steps="$STEPS"
fi
.venv/bin/r2c export policy outputs/policy-object export/policy-libero-object --references datasets/object-pp
