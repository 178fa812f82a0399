"""The README's main job: a short headless training run on the default scene.

Pre-trains a small codec without reward (random-policy rollouts of Discovery), trains an
IPPO policy with that frozen task-agnostic codec for a few minutes, logs the evaluation
episodes to MCAP under the run folder, and prints the result next to a random policy's.

    python -m training.quickstart [--steps 1000000] [--out logs/quickstart]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from swarm_mj.record import McapEpisodeSink
from training.config import TrainConfig
from training.pretrain import PretrainConfig, pretrain
from training.train import evaluate_checkpoint, train


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.quickstart", description=__doc__)
    p.add_argument("--task", default="discovery")
    p.add_argument("--steps", type=int, default=1_000_000, help="IPPO env-step budget")
    p.add_argument("--pretrain-iters", type=int, default=2000, help="codec pre-training steps")
    p.add_argument(
        "--pretrain-rollout-steps",
        type=int,
        default=500,
        help="random-policy steps per world of codec pre-training data",
    )
    p.add_argument("--episodes", type=int, default=10, help="final evaluation episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=64, help="worlds per rollout")
    p.add_argument("--max-steps", type=int, default=200, help="control steps per episode")
    p.add_argument("--out", default="logs/quickstart", help="parent of the timestamped run")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # a fresh folder per run: nothing a previous run wrote is touched
    root = Path(args.out) / time.strftime("%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=False)
    start = time.perf_counter()

    print(f"[1/3] reward-free codec pre-training ({args.pretrain_iters} iterations)")
    codec_path = root / "codec.pt"
    _, metrics = pretrain(
        PretrainConfig(
            task=args.task,
            data="rollout",
            iters=args.pretrain_iters,
            seed=args.seed,
            out=str(codec_path),
            rollout_steps=args.pretrain_rollout_steps,
            heldout_sets=min(4096, 8 * args.pretrain_rollout_steps),
        ),
        progress=False,
    )
    held = metrics["heldout"]
    print(
        f"      size accuracy {held['size_accuracy']:.4f}, R^2 "
        + ", ".join(f"{k} {v:.4f}" for k, v in held["r2"].items())
    )

    print(f"[2/3] IPPO with the frozen task-agnostic codec ({args.steps:,} env steps)")
    cfg = TrainConfig.from_dict(
        {
            "task": args.task,
            "comms": "agnostic",
            "codec": str(codec_path),
            "steps": args.steps,
            "seed": args.seed,
            "eval_every": 5,
            "eval_episodes": 4,
            "num_envs": args.num_envs,
            "max_steps": args.max_steps,
            "rollout_steps": args.max_steps,
        }
    )
    run = root / "run"
    train(cfg, run, episode_sink=McapEpisodeSink(root / "episodes" / "training-eval.mcap"))

    print(f"[3/3] evaluation: {args.episodes} episodes, deterministic policy vs random")
    final = root / "episodes" / "final-eval.mcap"
    sink = McapEpisodeSink(final)
    try:
        result = evaluate_checkpoint(run, episodes=args.episodes, sink=sink)
    finally:
        sink.close()  # writes the MCAP footer
    policy, random = result["policy"], result["random"]
    (root / "summary.json").write_text(json.dumps(result, indent=2))
    print(
        f"      policy return {policy['mean']:.2f}  95% CI [{policy['ci_low']:.2f}, "
        f"{policy['ci_high']:.2f}]"
    )
    print(
        f"      random return {random['mean']:.2f}  95% CI [{random['ci_low']:.2f}, "
        f"{random['ci_high']:.2f}]"
    )
    print(f"done in {time.perf_counter() - start:.0f} s; run folder {root}")
    print(f"episodes: {', '.join(str(p) for p in sorted((root / 'episodes').glob('*.mcap')))}")
    print(f"replay one: swarm-mj replay {final} --verify")
    return 0


if __name__ == "__main__":  # a machine failure or Ctrl-C is one line, as in swarm-mj
    from swarm_mj.errors import run_reporting

    raise SystemExit(run_reporting("python -m training.quickstart", main))
