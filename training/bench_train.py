"""Training throughput: ``python -m training.bench_train [--quick]``.

Measures, on this machine, with the trainer's own phase functions:

1. the rollout phase (env step + frozen-encoder latents + batched policy inference +
   storage) in env-steps/s at the default num_envs and 4 agents, for --comms none and a
   frozen 72-dim codec (random weights cost the same as trained ones), next to the bare env
   stepped with random actions;
2. the update phase (batched value pass, GAE and the PPO epochs) as achieved FLOP/s of the
   MLP math, next to a bare torch forward+backward of the same layers at the same
   minibatch; the ratio is the update phase's efficiency;
3. the projected wall time of 12M env steps of the paper's Discovery configuration
   (--preset paper, agnostic comms), split into rollout and update.

FLOPs are counted analytically: a Linear(i, o) on m rows costs 2 m i o forward, as much
again for the weight gradient and, except in the first layer (whose input needs no
gradient), once more for the input gradient. Tanh, the loss and Adam are not counted, so
the achieved figure is a lower bound of the work done.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import platform
import time

import numpy as np
import torch
from torch import nn

from training.config import TrainConfig
from training.ippo import ActorCritic, RolloutStorage
from training.train import (
    STREAM_ACTIONS,
    Comms,
    Policy,
    _seed,
    collect_rollout,
    default_make_env,
    fill_values,
    head_for,
    ppo_update,
)


def linear_flops(net: nn.Module, rows: int, backward: bool) -> float:
    """Analytic FLOPs of the Linear layers of ``net`` on ``rows`` samples."""
    total = 0.0
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for k, layer in enumerate(linears):
        forward = 2.0 * rows * layer.in_features * layer.out_features
        total += forward
        if backward:
            total += forward * (1 if k == 0 else 2)
    return total


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), {platform.system()} {platform.release()}; "
        f"load average {load:.1f} at start (figures are only comparable on an idle machine)"
    )


def build(cfg: TrainConfig, codec_latent: int | None):
    """Env, policy, optimiser and storage as the trainer builds them (codec: random PISA)."""
    env = default_make_env(cfg, cfg.num_envs, cfg.seed)
    head = head_for(env)
    if codec_latent is None:
        comms = Comms(cfg)
    else:
        from swarm_mj.comms import SetAutoencoder, build_sets

        codec = SetAutoencoder(env.obs_dim, latent_dim=codec_latent, max_set_size=32)
        comms = Comms(dataclasses.replace(cfg, comms="agnostic", codec="random"), codec, build_sets)
    in_dim = comms.latent_dim + env.obs_dim
    agent = ActorCritic(in_dim, head.act_dim, False, cfg.width, cfg.depth, seed=cfg.seed)
    policy = Policy(agent, comms, head, env.n_agents, False)
    params = list(agent.parameters())
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps)
    storage = RolloutStorage(
        cfg.rollout_steps,
        env.num_envs,
        env.n_agents,
        env.obs_dim,
        in_dim,
        head.param_dim,
        head.action_shape,
        head.action_dtype,
    )
    return env, policy, optimizer, params, storage


def bench_env(cfg: TrainConfig, steps: int) -> float:
    env = default_make_env(cfg, cfg.num_envs, cfg.seed)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    shape = (env.num_envs, env.n_agents, env.act_dim)
    actions = [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(8)]
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[t % 8])
    return steps * env.num_envs / (time.perf_counter() - start)


def bench_rollout(cfg: TrainConfig, codec_latent: int | None) -> float:
    """env-steps/s of ``collect_rollout`` (after one warm-up rollout)."""
    env, policy, _, _, storage = build(cfg, codec_latent)
    generator = torch.Generator().manual_seed(_seed(cfg.seed, STREAM_ACTIONS))
    collect_rollout(env, policy, storage, generator, 0, cfg)
    start = time.perf_counter()
    collect_rollout(env, policy, storage, generator, 1, cfg)
    return cfg.batch_env_steps / (time.perf_counter() - start)


def bench_update(cfg: TrainConfig, codec_latent: int | None) -> dict[str, float]:
    """Time of the value pass + GAE and of one PPO epoch, on a real rollout's data."""
    env, policy, optimizer, params, storage = build(cfg, codec_latent)
    generator = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    _, bootstrap = collect_rollout(env, policy, storage, generator, 0, cfg)
    one_epoch = dataclasses.replace(cfg, num_epochs=1)
    fill_values(policy, storage, *bootstrap)
    storage.compute_returns(cfg.gamma, cfg.gae_lambda)
    ppo_update(policy, optimizer, params, storage, one_epoch, cfg.kl_coeff, rng)  # warm-up
    start = time.perf_counter()
    fill_values(policy, storage, *bootstrap)
    storage.compute_returns(cfg.gamma, cfg.gae_lambda)
    values_time = time.perf_counter() - start
    start = time.perf_counter()
    ppo_update(policy, optimizer, params, storage, one_epoch, cfg.kl_coeff, rng)
    epoch_time = time.perf_counter() - start
    agent, n = policy.agent, storage.num_samples
    epoch_flops = linear_flops(agent, n, backward=True)
    values_flops = linear_flops(agent.critic, n, backward=False)
    return {
        "values_time": values_time,
        "epoch_time": epoch_time,
        "epoch_flops": epoch_flops,
        "values_flops": values_flops,
        "samples": n,
        "agent": agent,
    }


def bench_bare(agent: ActorCritic, rows: int, reps: int) -> float:
    """FLOP/s of a bare forward+backward of copies of the same layers at ``rows``."""
    actor, critic = copy.deepcopy(agent.actor), copy.deepcopy(agent.critic)
    x = torch.randn(rows, agent.in_dim, generator=torch.Generator().manual_seed(0))
    for _ in range(3):
        (actor(x).sum() + critic(x).sum()).backward()
    start = time.perf_counter()
    for _ in range(reps):
        (actor(x).sum() + critic(x).sum()).backward()
    elapsed = time.perf_counter() - start
    flops = linear_flops(actor, rows, True) + linear_flops(critic, rows, True)
    return reps * flops / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m training.bench_train", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--quick", action="store_true", help="short rollouts (20 steps) for a fast look; noisier"
    )
    parser.add_argument("--threads", type=int, default=TrainConfig.threads)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = TrainConfig()
    paper = TrainConfig.from_dict({}, preset="paper")
    if args.quick:
        cfg = dataclasses.replace(cfg, rollout_steps=20)
    print(f"machine: {machine()}")
    print(
        f"default preset: {cfg.num_envs} worlds x {cfg.rollout_steps} steps, "
        f"{cfg.n_agents} agents, MLP {cfg.depth}x{cfg.width} Tanh, "
        f"{cfg.num_epochs} epochs, minibatch {cfg.minibatch_size}"
    )

    # 1. rollout phase
    env_sps = bench_env(cfg, 200 if args.quick else 400)
    print("\nrollout phase (env + latents + policy inference + storage), env-steps/s:")
    print(f"  bare env, random actions     {env_sps:10,.0f}")
    for name, latent in (("--comms none", None), ("frozen codec, latent 72", 72)):
        print(f"  {name:<28} {bench_rollout(cfg, latent):10,.0f}")

    # 2. update phase
    up = bench_update(cfg, 72)
    mb_rows = cfg.minibatch_size
    bare = bench_bare(up["agent"], mb_rows, 10 if args.quick else 30)
    achieved = (up["epoch_flops"] + up["values_flops"] / cfg.num_epochs) / (
        up["epoch_time"] + up["values_time"] / cfg.num_epochs
    )
    per_iter = up["values_time"] + cfg.num_epochs * up["epoch_time"]
    print(f"\nupdate phase ({up['samples']:,} samples/iteration, frozen codec):")
    print(
        f"  value pass + GAE {up['values_time']:.2f} s, one epoch {up['epoch_time']:.2f} s, "
        f"{cfg.num_epochs} epochs -> {cfg.batch_env_steps / per_iter:,.0f} env-steps/s"
    )
    print(f"  achieved MLP FLOP/s          {achieved / 1e9:8.1f} GFLOP/s")
    print(f"  bare fwd+bwd, batch {mb_rows:<5}    {bare / 1e9:8.1f} GFLOP/s")
    print(f"  ratio                        {achieved / bare:8.2f}")

    # 3. projection of the paper's configuration
    paper_q = dataclasses.replace(paper, rollout_steps=20 if args.quick else 50)
    rollout_sps = bench_rollout(paper_q, 72)
    pu = bench_update(paper_q, 72)
    scale = paper.batch_env_steps / paper_q.batch_env_steps
    update_iter = scale * (pu["values_time"] + paper.num_epochs * pu["epoch_time"])
    iters = paper.num_iterations
    rollout_h = paper.steps / rollout_sps / 3600
    update_h = iters * update_iter / 3600
    paper_bare = bench_bare(pu["agent"], paper.minibatch_size, 5 if args.quick else 15)
    paper_achieved = pu["epoch_flops"] / pu["epoch_time"]
    print(
        f"\npaper preset (Discovery, agnostic): {paper.num_envs} worlds x "
        f"{paper.rollout_steps} steps = {paper.batch_env_steps:,} frames/iteration, "
        f"{paper.num_epochs} epochs, minibatch {paper.minibatch_size}, {iters} iterations"
    )
    print(
        f"  rollout {rollout_sps:,.0f} env-steps/s -> {rollout_h:.2f} h for "
        f"{paper.steps / 1e6:.0f}M steps"
    )
    print(
        f"  update  {update_iter:.0f} s/iteration ({paper_achieved / 1e9:.1f} GFLOP/s, "
        f"bare {paper_bare / 1e9:.1f}) -> {update_h:.2f} h"
    )
    print(
        f"  total   {rollout_h + update_h:.2f} h (the authors: 6-12 h on an A100 + CPU "
        f"workers); with {cfg.num_epochs} epochs instead of {paper.num_epochs}: "
        f"{rollout_h + update_h * cfg.num_epochs / paper.num_epochs:.2f} h"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
