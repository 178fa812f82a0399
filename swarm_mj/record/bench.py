"""Logging overhead: env steps/s with and without recording, in one run on one machine.

``python -m swarm_mj.record.bench [--task discovery] [--num-envs 1] [--steps 2000]`` steps
the same env with the same precomputed random actions three ways: not recording,
recording everything (the Foxglove scene, every world's poses and lidar points), and
recording without them (``scene=False``: the exact data only); each is timed
``--repeats`` times and the best kept. The time of a recording includes opening and
closing the file.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import swarm_mj
from swarm_mj.record.writer import EpisodeWriter, package_versions


def _run(
    task: str, num_envs: int, actions: list[np.ndarray], seed: int, path: Path | None, scene: bool
) -> float:
    env = swarm_mj.make_env(task, num_envs=num_envs, seed=seed)
    obs, _ = env.reset(seed=seed)
    writer = EpisodeWriter(path, env, force=True, scene=scene) if path else None
    start = time.perf_counter()
    if writer is not None:
        writer.write_reset(obs, seed=seed)
    for a in actions:
        obs, rewards, terminated, truncated, info = env.step(a)
        if writer is not None:
            writer.write_step(a, obs, rewards, terminated, truncated, info)
    if writer is not None:
        writer.close()
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m swarm_mj.record.bench", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--task", default="discovery")
    parser.add_argument("--num-envs", type=int, default=1)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = swarm_mj.make_env(args.task, num_envs=args.num_envs, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    shape = (env.num_envs, env.n_agents, env.act_dim)
    actions = [rng.uniform(-1, 1, size=shape).astype(np.float32) for _ in range(args.steps)]
    versions = ", ".join(f"{k} {v}" for k, v in package_versions().items())
    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores; {versions}"
    )
    print(
        f"{args.task}, {args.num_envs} world(s) x {env.n_agents} agents, {args.steps} steps, "
        f"best of {args.repeats}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        variants = {
            "not recording": (None, False),
            "recording, with Foxglove scene": (Path(tmp) / "scene.mcap", True),
            "recording, no scene": (Path(tmp) / "plain.mcap", False),
        }
        best = {name: float("inf") for name in variants}
        for _ in range(args.repeats):
            for name, (path, scene) in variants.items():
                best[name] = min(
                    best[name], _run(args.task, args.num_envs, actions, args.seed, path, scene)
                )
        base = best["not recording"]
        for name, (path, _) in variants.items():
            rate = args.steps * args.num_envs / best[name]
            line = f"  {name:<32} {rate:9.0f} env steps/s"
            if path is not None:
                size = path.stat().st_size
                line += (
                    f"   {100 * (best[name] / base - 1):+6.1f}% time, "
                    f"{size / args.steps:7.0f} bytes/step in the file"
                )
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
