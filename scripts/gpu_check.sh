#!/usr/bin/env bash
# The Warp backend's GPU check, in one run of at most 10 minutes (issue #36): env-steps/s of
# Discovery (4 disc robots) on the Warp backend from 256 to 65,536 worlds, end to end and
# physics only, and VMAS on the same GPU in the same run.
#
#   bash scripts/gpu_check.sh            # on a machine with an NVIDIA GPU (device cuda)
#   DEVICE=cpu bash scripts/gpu_check.sh # the dry run here: the same code on Warp's CPU
#
# It installs nothing (a GPU machine may have no network): it needs a Python with this
# package, the warp extra (mujoco-warp, warp-lang) and, for the VMAS column, vmas and a CUDA
# build of torch; what is missing is said, and that column or step is skipped. The first
# run compiles MuJoCo Warp's kernels for the GPU (minutes; the line "first build and step"
# says how long); they are kept in ~/.cache/swarm-mj/warp for the next run.
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-$([ -x .venv/bin/python ] && echo .venv/bin/python || echo python3)}"
DEVICE="${DEVICE:-cuda}"
BUDGET_S="${BUDGET_S:-420}"  # no new world count after this; the agreement comes after
export PYTHONPATH="${PYTHONPATH:+$PYTHONPATH:}$PWD"

echo "gpu_check: $(date -u +%FT%TZ), python $("$PYTHON" -c 'import sys; print(sys.version.split()[0])')"
"$PYTHON" - <<'EOF'
import importlib.util
for name in ("swarm_mj", "mujoco", "mujoco_warp", "warp", "torch", "vmas"):
    found = importlib.util.find_spec(name) is not None
    print(f"  {name}: {'found' if found else 'MISSING'}")
try:
    import torch
    print(f"  torch {torch.__version__}, CUDA available: {torch.cuda.is_available()}")
except ImportError:
    pass
EOF
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv

if [ "$DEVICE" = cpu ]; then
    sizes=(64 256)  # a dry run: the same code path, small and quick
    seconds=0.3
else
    sizes=(256 1024 4096 16384 65536)
    seconds=1.5
fi
timeout 540 "$PYTHON" -m swarm_mj.warp_bench --device "$DEVICE" --sweep \
    --sizes "${sizes[@]}" --seconds "$seconds" --budget-s "$BUDGET_S"
status=$?
[ $status -eq 124 ] && echo "gpu_check: the sweep ran past 540 s and was stopped"
exit $status
