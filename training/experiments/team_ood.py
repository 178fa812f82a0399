"""OOD across robot kinds: does a codec that saw one kind flag the sets a new kind joins?

    python -m training.experiments.team_ood --kind disc --joiner diffdrive --out FILE.json

A codec is pre-trained without reward (``training.pretrain``, rollout data) on the messages
of a team of ``n_agents`` robots of one kind, in the element layout every kind shares
(``SwarmEnv.messages``: the shared fields and the sender's kind features). Its threshold
rule (mean + 3 std of the calibration error) then judges full sets from fresh random-policy
rollouts of two teams: the same one-kind team (in distribution), and the team with its last
robot replaced by ``joiner`` (every set holds one element of an unseen kind). The result is
the flag rate of each, beside the threshold, in one JSON file.

Defaults are the pre-training defaults (15,000 Adam steps): minutes on two cores. ``--iters``
and ``--rollout-steps`` make a smoke run (seconds, rates not meaningful).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np
import torch

NAME = "team-ood"


def message_sets(task: str, robot: str, n_agents: int, steps: int, worlds: int, seed: int):
    """Full sets ``x [S, n, D]``, ``mask [S, n]`` of every frame of random-policy rollouts of
    the team ``robot`` (a robot or a team string), in the shared message layout."""
    from swarm_mj import make_env
    from training.pretrain import collect_rollouts

    env = make_env(task, num_envs=worlds, robot=robot, n_agents=n_agents, seed=seed)
    frames = collect_rollouts(env, steps, seed, messages=True)
    x = torch.from_numpy(frames.reshape(-1, n_agents, frames.shape[-1]))
    return x, torch.ones(x.shape[:2], dtype=torch.bool)


def run(args: argparse.Namespace) -> dict:
    from swarm_mj.comms import SetAutoencoder
    from training.pretrain import PretrainConfig, pretrain

    out = Path(args.out)
    codec_path = Path(args.codec) if args.codec else out.with_name(out.stem + "-codec.pt")
    if args.codec:
        codec = SetAutoencoder.load(codec_path)
    else:
        config = PretrainConfig(
            task=args.task,
            robot=args.kind,
            n_agents=args.n_agents,
            data="rollout",
            messages="team",
            iters=args.iters,
            rollout_steps=args.rollout_steps,
            heldout_sets=args.heldout_sets,
            seed=args.seed,
            out=str(codec_path),
        )
        codec, _ = pretrain(config, progress=not args.no_progress)
    if codec.metadata.get("messages") != "team":
        raise SystemExit(f"{codec_path}: not a codec of team messages (pretrain --messages team)")
    n, seed = args.n_agents, args.seed + 1000  # fresh rollouts, never trained on
    mixed = f"{args.kind}:{n - 1},{args.joiner}" if n > 1 else args.joiner
    sets = {
        "in_distribution": message_sets(args.task, args.kind, n, args.steps, args.worlds, seed),
        "with_joiner": message_sets(args.task, mixed, n, args.steps, args.worlds, seed + 1),
    }
    with torch.no_grad():
        rates = {k: float(codec.is_ood(*v).float().mean()) for k, v in sets.items()}
    result = {
        "experiment": NAME,
        "task": args.task,
        "codec": str(codec_path),
        "codec_kinds": codec.metadata.get("kinds"),
        "team_in_distribution": f"{args.kind}:{n}",
        "team_with_joiner": mixed,
        "threshold": codec.ood_threshold,
        "flag_rate": rates,
        "sets": {k: int(v[0].shape[0]) for k, v in sets.items()},
        "iters": None if args.codec else args.iters,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.experiments.team_ood", description=__doc__)
    p.add_argument("--task", default="discovery")
    p.add_argument("--kind", default="disc", help="the one kind the codec is pre-trained on")
    p.add_argument("--joiner", default="diffdrive", help="the unseen kind that joins")
    p.add_argument("--n-agents", type=int, default=4)
    p.add_argument("--iters", type=int, default=15000, help="pre-training Adam steps")
    p.add_argument("--rollout-steps", type=int, default=500, help="pre-training rollout steps")
    p.add_argument("--heldout-sets", type=int, default=4096)
    p.add_argument("--steps", type=int, default=200, help="steps of each judged rollout")
    p.add_argument("--worlds", type=int, default=8, help="worlds of each judged rollout")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--codec", default="", help="an existing team-message codec (skip pretrain)")
    p.add_argument("--out", default="logs/team_ood/disc-diffdrive.json")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    result = run(build_parser().parse_args(argv))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    sys.exit(main())
