"""Scripted Pursuit policies: how many catches the task's rules allow, without learning.

``python -m training.experiments.pursuit_scripted`` plays the pilot's 100 evaluation
episodes (``eval_seed`` 12345, 4 pursuers, one world each) with three scripted policies and
prints their catches per episode with a 95% t interval:

- ``random``: uniform-random forces, as the pilot's random reference;
- ``visible-chase``: a pursuer that sees the evader (centre distance within the visibility
  radius, as its observation slot shows it) drives straight at it, otherwise it wanders
  (its heading a random walk) and turns back near a wall. It uses only what a pursuer
  observes, so a learnt no-comms policy can do at least as well;
- ``oracle-chase``: every pursuer always drives straight at the evader, wherever it is.

``--rules N`` plays the rules of former version N (its ``former_versions`` overrides). The
reward terms do not change what a scripted policy does, so only catches are counted.
"""

from __future__ import annotations

import argparse

import numpy as np

from training.config import TrainConfig

EVAL_SEED = TrainConfig.eval_seed
EPISODES = 100
POLICIES = ("random", "visible-chase", "oracle-chase")


def catches(policy: str, rules: dict | None = None, seed: int = EVAL_SEED) -> np.ndarray:
    """Catches in each of the ``EPISODES`` episodes played by the scripted ``policy``."""
    import swarm_mj

    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}: choose one of {', '.join(POLICIES)}")
    env = swarm_mj.make_env("pursuit", num_envs=EPISODES, n_agents=4, **(rules or {}))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-np.pi, np.pi, (EPISODES, env.n_agents))
    total = np.zeros(EPISODES)
    for _ in range(env.config.max_steps):
        pos = env.sim.agent_pos()
        to_evader = env.sim.evader_pos()[:, None] - pos
        chase = to_evader / np.maximum(np.abs(to_evader).max(-1, keepdims=True), 1e-9)
        if policy == "random":
            action = rng.uniform(-1.0, 1.0, pos.shape)
        elif policy == "oracle-chase":
            action = chase
        else:  # visible-chase
            heading += rng.normal(0.0, 0.3, heading.shape)
            wander = np.stack([np.cos(heading), np.sin(heading)], -1)
            wander = np.where(np.abs(pos) > 0.85, -np.sign(pos), wander)
            seen = np.linalg.norm(to_evader, axis=-1, keepdims=True) <= env.task.slot_bound
            action = np.where(seen, chase, wander)
        _, _, _, _, info = env.step(action.astype(np.float32))
        total += info["events"]["catches"]
    return total


def table(rules_version: int | None = None) -> list[str]:
    from swarm_mj.tasks.pursuit import Pursuit
    from training.evaluate import mean_interval

    rules = Pursuit.former_versions[rules_version] if rules_version else None
    version = f"pursuit-v{rules_version}" if rules_version else Pursuit.version
    lines = [
        f"Scripted policies on {version}'s rules, {EPISODES} episodes of eval_seed {EVAL_SEED}",
        "| policy | catches per episode [95% interval] |",
        "|---|---|",
    ]
    for policy in POLICIES:
        mean, low, high = mean_interval(catches(policy, rules))
        lines.append(f"| {policy} | {mean:.2f} [{low:.2f}, {high:.2f}] |")
    return lines


def main(argv: list[str] | None = None) -> int:
    from swarm_mj.tasks.pursuit import Pursuit

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--rules",
        type=int,
        choices=sorted(Pursuit.former_versions),
        help="play former version N's rules",
    )
    args = parser.parse_args(argv)
    print("\n".join(table(args.rules)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
