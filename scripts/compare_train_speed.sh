#!/usr/bin/env bash
# End-to-end training speed of this checkout against an older commit, on this machine:
# 10-iteration Discovery runs with a frozen agnostic codec (64 worlds x 200 steps, 4 agents),
# alternately old / fp32 / bf16, ROUNDS times; prints the mean env-steps/s of iterations
# 2-10 of each run (metrics.jsonl's sps, rollout_sps, update_sps).
#   bash scripts/compare_train_speed.sh [BASE_COMMIT] [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
BASE="${1:-00b1f60}"
ROUNDS="${2:-2}"
PY="$PWD/.venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
WORK="$(mktemp -d)"
trap 'git worktree remove --force "$WORK/before" >/dev/null 2>&1 || true; rm -rf "$WORK"' EXIT
git worktree add --detach "$WORK/before" "$BASE" >/dev/null 2>&1
# the codec, made by the old code so that both sides can read it
(cd "$WORK/before" && PYTHONPATH="$WORK/before" "$PY" -c "from training.pretrain import main; \
main(['--task', 'discovery', '--set-sizes', '1,2,3,4', '--data', 'rollout', '--iters', '300', \
'--seed', '0', '--out', '$WORK/codec.pt', '--no-progress'])" >/dev/null)
ARGS=(--comms agnostic --codec "$WORK/codec.pt" --steps 128000 --quiet --no-record)
for k in $(seq "$ROUNDS"); do
    (cd "$WORK/before" && PYTHONPATH="$WORK/before" "$PY" -m training.train "${ARGS[@]}" --out "$WORK/old-$k")
    "$PY" -m training.train "${ARGS[@]}" --precision fp32 --out "$WORK/fp32-$k"
    "$PY" -m training.train "${ARGS[@]}" --precision bf16 --out "$WORK/bf16-$k"
done
"$PY" - "$WORK" "$BASE" <<'PY'
import glob, json, sys
work, base = sys.argv[1:]
print(f"env-steps/s, mean of iterations 2-10 per run ({base} = before):")
for name in ("old", "fp32", "bf16"):
    cells = []
    for run in sorted(glob.glob(f"{work}/{name}-*")):
        rows = [json.loads(line) for line in open(run + "/metrics.jsonl")][1:]
        mean = {k: sum(r[k] for r in rows) / len(rows) for k in ("sps", "rollout_sps", "update_sps")}
        cells.append("{sps:,.0f} (rollout {rollout_sps:,.0f}, update {update_sps:,.0f})".format(**mean))
    label = {"old": f"before ({base})", "fp32": "after, fp32", "bf16": "after, bf16"}[name]
    print(f"  {label:<18} " + " | ".join(cells))
PY
