"""Does overlapping the rollout and the update pay on this machine?
``python -m training.bench_overlap [--comms none|agnostic] [--physics-threads N]``

One of time to result's candidates: while the update of iteration k runs in a second
thread, the rollout of iteration k+1 is collected with the policy of iteration k-1 (one
iteration stale; PPO's ratio stays correct, as the stored log-probabilities are the
behaviour policy's). Both halves release the GIL in their C parts (``mujoco.batch``'s step
and rays, torch's kernels), so on two cores they could run side by side. This measures the
env-steps/s of the trainer's default preset both ways, alternating, on the same process and
states. Commit 3555d12 built it into ``train`` (``TrainConfig.overlap``); it ran 1.2-1.4x
the env-steps/s with the physics on one thread but needed about 3x the env steps to the
agnostic threshold (docs/speed.md), so the next commit took it out again.
"""

from __future__ import annotations

import argparse
import copy
import time
from concurrent.futures import ThreadPoolExecutor

import torch

from training import bench_train
from training.config import TrainConfig
from training.envs import default_make_env
from training.rollout import collect_rollout, fill_values
from training.time_to_return import CODEC
from training.train import ppo_update


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--comms", choices=("none", "agnostic"), default="none")
    parser.add_argument("--iterations", type=int, default=6, help="per timed figure")
    parser.add_argument(
        "--physics-threads", type=int, default=None, help="default: every core, as in train"
    )
    args = parser.parse_args(argv)
    codec = {"codec": CODEC.format(seed=0)} if args.comms == "agnostic" else {}
    cfg = TrainConfig.from_dict(
        {"task": "discovery", "n_agents": 4, "seed": 0, "comms": args.comms, **codec}
    )
    torch.set_num_threads(cfg.threads)
    s = bench_train.build(cfg)
    if args.physics_threads is not None:
        s.env = default_make_env(cfg, cfg.num_envs, cfg.seed, nthread=args.physics_threads)

    def update(storage, bootstrap) -> None:
        fill_values(s.policy, storage, *bootstrap)
        storage.compute_returns(cfg.gamma, cfg.gae_lambda)
        ppo_update(s.policy, s.optimizer, s.params, storage, cfg, cfg.kl_coeff, s.rng)

    def sequential() -> None:
        for k in range(args.iterations):
            _, bootstrap = collect_rollout(s.env, s.policy, s.storage, s.generator, k, cfg)
            update(s.storage, bootstrap)

    behaviour, storages = copy.deepcopy(s.policy), [s.storage, copy.deepcopy(s.storage)]
    pool = ThreadPoolExecutor(max_workers=1)

    def overlapped() -> None:
        _, bootstrap = collect_rollout(s.env, behaviour, storages[0], s.generator, 0, cfg)
        for k in range(args.iterations):
            pending = pool.submit(update, storages[k % 2], bootstrap)
            if k + 1 < args.iterations:  # the same rollouts and updates as sequential()
                _, bootstrap = collect_rollout(
                    s.env, behaviour, storages[1 - k % 2], s.generator, k + 1, cfg
                )
            pending.result()
            behaviour.agent.load_state_dict(s.policy.agent.state_dict())

    sequential()  # warm-up
    threads = args.physics_threads or "every core"
    print(
        f"{args.comms}, default preset ({cfg.threads} torch thread(s), physics on {threads}), "
        f"{args.iterations} iterations per figure:"
    )
    for name, run in (("sequential", sequential), ("overlapped", overlapped)) * 2:
        start = time.perf_counter()
        run()
        sps = args.iterations * cfg.batch_env_steps / (time.perf_counter() - start)
        print(f"  {name:<11} {sps:9,.0f} env-steps/s", flush=True)
    pool.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
