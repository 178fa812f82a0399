#!/usr/bin/env bash
# Set up (if needed) and run the main job: random-policy episodes of every task.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh 2>&1 | grep -v "^WARNING: Location" || true
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/swarm-mj info
.venv/bin/swarm-mj run --episodes 1 --num-envs 8
