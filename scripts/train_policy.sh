#!/usr/bin/env bash
# Issue 13's chain from nothing: expert demonstrations -> LeRobot dataset -> ACT trained with lerobot-train ->
# export/policy-libero/. CPU times measured on the 2-core machine are in docs/policy.md.
#   bash scripts/train_policy.sh            # all steps; a finished step is skipped, training resumes
# Steps: 1) r2c libero demos, two halves side by side (libero_object task 0, initial states 0-39, 5 placements
# each; states 40-49 stay for the rollouts); 2) LeRobot's merge_datasets; 3) remove_feature keeps only what the
# policy reads (agentview RGB, state, action), so training decodes one video instead of three; 4) lerobot-train
# with recipes/policy-act.json (resumes from the last checkpoint); 5) r2c export policy (float16 + references).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline HF_HUB_OFFLINE=1
PY=.venv/bin/python
STEPS="${STEPS:-3000}"
for part in "a 0-19" "b 20-39"; do
  set -- $part
  [ -d "datasets/demos-touch-$1" ] || .venv/bin/r2c libero demos --out "datasets/demos-touch-$1" --init-states "$2" \
    --repeats 5 --seed 0 --quiet &
done
wait
if [ ! -d datasets/demos-touch ]; then
  $PY - <<'PY'
from lerobot.datasets.dataset_tools import merge_datasets
from lerobot.datasets.lerobot_dataset import LeRobotDataset
parts = [LeRobotDataset(f"local/demos-touch-{p}", root=f"datasets/demos-touch-{p}") for p in "ab"]
merge_datasets(parts, "local/demos-touch", output_dir="datasets/demos-touch")
PY
fi
if [ ! -d datasets/demos-touch-policy ]; then
  $PY - <<'PY'
from lerobot.datasets.dataset_tools import remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
full = LeRobotDataset("local/demos-touch", root="datasets/demos-touch")
drop = ["observation.images.wrist", "observation.depth.agentview", "observation.camera.agentview.intrinsics",
        "observation.camera.agentview.pose"]
remove_feature(full, drop, output_dir="datasets/demos-touch-policy", repo_id="local/demos-touch-policy")
PY
fi
if [ -f outputs/policy-act/checkpoints/last/pretrained_model/train_config.json ]; then
  .venv/bin/lerobot-train --config_path=outputs/policy-act/checkpoints/last/pretrained_model/train_config.json \
    --resume=true --steps="$STEPS"
else
  .venv/bin/lerobot-train --config_path=recipes/policy-act.json --steps="$STEPS"
fi
.venv/bin/r2c export policy outputs/policy-act export/policy-libero --references datasets/demos-touch
