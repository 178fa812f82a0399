#!/usr/bin/env bash
# Set up (if needed) and run the main job: pre-train a small codec without reward, train
# IPPO with it on Discovery for a few minutes, write the evaluation episodes as MCAP under
# logs/quickstart/, and print the result next to a random policy's.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh 2>&1 | grep -v "^WARNING: Location" || true
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/swarm-mj info
.venv/bin/python -m training.quickstart "$@"
