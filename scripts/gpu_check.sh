#!/usr/bin/env bash
# The Warp backend's GPU check, in one run of at most 10 minutes (issue #36): env-steps/s of
# Discovery (4 disc robots) on the Warp backend from 256 to 65,536 worlds, end to end and
# physics only, and VMAS on the same GPU in the same run; then training's end-to-end
# env-steps/s with the env, the policy and the update on the device (bench_train --quick)
# and the default's time to return (no comms, seed 0) in the time left.
#
#   bash scripts/gpu_check.sh            # on a machine with an NVIDIA GPU (device cuda)
#   DEVICE=cpu bash scripts/gpu_check.sh # the dry run here: the same code on Warp's CPU
#
# It downloads nothing (a GPU machine may have no network): it needs a Python with a CUDA
# build of torch, the warp extra (mujoco-warp, warp-lang), this package's dependencies and,
# for the VMAS column, vmas. Where they are not installed, scripts/gpu_wheelhouse.sh packs
# them here into .gpu/, to be copied beside this script's checkout there; what is missing
# is said, and that column or step is skipped. The first
# run compiles MuJoCo Warp's kernels for the GPU (minutes; the line "first build and step"
# says how long); they are kept in ~/.cache/swarm-mj/warp for the next run.
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-$([ -x .venv/bin/python ] && echo .venv/bin/python || echo python3)}"
DEVICE="${DEVICE:-cuda}"
BUDGET_S="${BUDGET_S:-200}"  # the sweep starts no new world count after this (compile aside)
START=$SECONDS
LIMIT_S="${LIMIT_S:-570}"  # the whole script, with a margin under 10 minutes
export PYTHONPATH="${PYTHONPATH:+$PYTHONPATH:}$PWD"
export PYTHONUNBUFFERED=1  # a step stopped by its timeout still shows what it printed

# The packages scripts/gpu_wheelhouse.sh packed, where their parts were copied into .gpu/
source scripts/gpu_site.sh
gpu_site || exit 2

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
timeout 360 "$PYTHON" -m swarm_mj.warp_bench --device "$DEVICE" --sweep \
    --sizes "${sizes[@]}" --seconds "$seconds" --budget-s "$BUDGET_S"
status=$?
[ $status -eq 124 ] && echo "gpu_check: the sweep ran past 360 s and was stopped"

echo "gpu_check: training with the env, the policy and the update on $DEVICE (Warp backend)"
timeout 150 "$PYTHON" -m training.bench_train --backend warp --device "$DEVICE" --quick
[ $? -eq 124 ] && echo "gpu_check: bench_train ran past 150 s and was stopped"

left=$((LIMIT_S - (SECONDS - START)))
config=$([ "$DEVICE" = cpu ] && echo smoke || echo default)  # the dry run: the plumbing only
out=$(mktemp -d)
echo "gpu_check: time to return ($config, no comms, seed 0), at most $left s"
if [ "$left" -gt 30 ]; then
    timeout "$left" "$PYTHON" -m training.bench_train --time-to-return --backend warp \
        --device "$DEVICE" --configs "$config" --comms none --seeds 0 --out "$out"
    [ $? -eq 124 ] && echo "gpu_check: time to return not reached within $left s"
fi
rm -rf "$out"
exit $status
