"""Training throughput, phase by phase: ``python -m training.bench_train [--quick]``.

Measures, on this machine, with the trainer's own phase functions (``collect_rollout``,
``fill_values``, ``ppo_update``, timed through their ``timer`` hook):

1. one training iteration of the default run (Discovery, 4 agents, a frozen 72-dim PISA
   codec: random weights cost what trained ones do), phase by phase, for the fp32 and the
   bf16 update; the env's own split (physics, lidar and observations, the rest) and the
   policy's (set building, codec encode, forward and sampling) measured on the same states;
2. end-to-end env-steps/s of every comms variant and of 10 agents, next to the bare env
   stepped with random actions at the same num_envs and threads, in the same run (the
   ratio is what the training loop keeps of the env's speed);
3. the update's achieved FLOP/s against the best bare forward+backward of the same layers
   at the same minibatch, in either precision (the limit on this CPU);
4. the projected wall time of the experiments' ``short`` and ``paper`` budgets;
5. with ``--vs-benchmarl``, BenchMARL's IPPO on VMAS Discovery with matched settings.

FLOPs are counted analytically: a Linear(i, o) on m rows costs 2 m i o forward, as much
again for the weight gradient and, except in the first layer (whose input needs no
gradient), once more for the input gradient. Tanh, the loss and Adam are not counted, so
the achieved figure is a lower bound of the work done.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from swarm_mj import flags
from training import time_to_return
from training.config import PRESETS, TrainConfig, bf16_is_fast
from training.envs import default_make_env, device_rollout, policy_device
from training.ippo import ActorCritic, RolloutStorage
from training.policy import build_policy
from training.rollout import collect_rollout, fill_values
from training.timing import PhaseTimer
from training.train import STREAM_ACTIONS, _seed, ppo_update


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


# ---------------------------------------------------------------------- a trainer's parts
@dataclasses.dataclass
class Setup:
    """What ``train`` builds for one run, without a run folder."""

    cfg: TrainConfig
    env: Any
    """The host env (its parts are timed alone in ``env_split``)."""
    rollout_env: Any
    """What the rollout steps: the env, or its ``DeviceEnv`` on the Warp backend (as in
    ``train``: ``training.envs.device_rollout``)."""
    policy: Any
    storage: RolloutStorage
    optimizer: torch.optim.Optimizer
    params: list
    generator: torch.Generator
    rng: np.random.Generator


def random_codec(folder: Path, obs_dim: int, latent: int = 72) -> str:
    from swarm_mj.comms import SetAutoencoder

    path = folder / f"codec-{obs_dim}.pt"
    if not path.is_file():
        SetAutoencoder(obs_dim, latent_dim=latent, max_set_size=32).save(path)
    return str(path)


def build(cfg: TrainConfig) -> Setup:
    env = default_make_env(cfg, cfg.num_envs, cfg.seed)  # physics on every core, as in train
    rollout_env = device_rollout(env)
    policy = build_policy(cfg, env, seed=cfg.seed)
    device = policy_device(cfg, rollout_env)
    policy.to(device)
    head = policy.head
    storage = RolloutStorage(
        cfg.rollout_steps,
        env.num_envs,
        env.n_agents,
        env.obs_dim,
        policy.agent.in_dim,
        head.param_dim,
        head.action_shape,
        head.action_dtype,
        store_sets=policy.comms.trained,
        device=device,
    )
    params = policy.parameters()
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps)
    generator = torch.Generator(device=device).manual_seed(_seed(cfg.seed, STREAM_ACTIONS))
    rng = np.random.default_rng(0)
    return Setup(cfg, env, rollout_env, policy, storage, optimizer, params, generator, rng)


def _synchronise(device: torch.device) -> None:
    """Wait for a GPU's queued work, so that a wall-clock figure includes it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def iteration(s: Setup, reset_seed: int, timer: PhaseTimer | None = None) -> dict[str, float]:
    """One training iteration as ``train`` runs it; seconds of rollout, values, update."""
    device = s.policy.device
    timer = timer or PhaseTimer(lambda: _synchronise(device))
    t0 = time.perf_counter()
    _, bootstrap = collect_rollout(
        s.rollout_env, s.policy, s.storage, s.generator, reset_seed, s.cfg, timer=timer
    )
    _synchronise(device)
    t1 = time.perf_counter()
    with timer("value pass"):
        fill_values(s.policy, s.storage, *bootstrap)
    with timer("GAE"):
        s.storage.compute_returns(s.cfg.gamma, s.cfg.gae_lambda)
    _synchronise(device)
    t2 = time.perf_counter()
    ppo_update(s.policy, s.optimizer, s.params, s.storage, s.cfg, s.cfg.kl_coeff, s.rng, timer)
    _synchronise(device)
    t3 = time.perf_counter()
    return {"rollout": t1 - t0, "values": t2 - t1, "update": t3 - t2, "total": t3 - t0}


def best_iteration(s: Setup, rounds: int) -> tuple[dict[str, float], PhaseTimer]:
    """The fastest of ``rounds`` iterations (after one warm-up) and its phase timer."""
    iteration(s, 0)
    best, best_timer = None, None
    for k in range(rounds):
        timer = PhaseTimer(lambda: _synchronise(s.policy.device))
        times = iteration(s, k + 1, timer)
        if best is None or times["total"] < best["total"]:
            best, best_timer = times, timer
    return best, best_timer


def bare_env_sps(cfg: TrainConfig, steps: int) -> float:
    """The env alone as the rollout steps it (its ``DeviceEnv`` on the Warp backend, the
    actions already on its device), random actions."""
    env = device_rollout(default_make_env(cfg, cfg.num_envs, cfg.seed))
    device = getattr(env, "device", torch.device("cpu"))
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    shape = (env.num_envs, env.n_agents, env.act_dim)
    actions = [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(8)]
    if device.type != "cpu":
        actions = [torch.from_numpy(a).to(device) for a in actions]
    for t in range(steps // 4):  # warm-up: the first steps of a process run slow
        env.step(actions[t % 8])
    _synchronise(device)
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[t % 8])
    _synchronise(device)
    return steps * env.num_envs / (time.perf_counter() - start)


def _host_env(s: Setup) -> Any:
    """The host env, brought up to the device-resident rollout's state first (on a GPU its
    host arrays lag behind until then, and a host step is refused)."""
    if s.rollout_env is not s.env:
        s.rollout_env.pull_host()
    return s.env


def env_split(s: Setup, steps: int) -> dict[str, float]:
    """Seconds per ``steps`` control steps of the env's parts: physics, lidar and
    observations (``_observe``), and the whole step; the rest is tasks, rewards, resets."""
    env = _host_env(s)
    env.reset(seed=0)
    actions = np.zeros((env.num_envs, env.n_agents, env.act_dim), np.float32)
    out = {}
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    out["env step"] = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(steps):
        env.sim.step(env.config.substeps)
    out["physics"] = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(steps):
        env._observe()
    out["lidar and observations"] = time.perf_counter() - start
    env.reset(seed=0)
    return out


def policy_split(s: Setup, steps: int) -> dict[str, float]:
    """Seconds per ``steps`` calls of the policy's parts on one real observation."""
    env, policy, comms = _host_env(s), s.policy, s.policy.comms
    obs, _ = env.reset(seed=0)
    device = policy.device
    obs_t = torch.from_numpy(obs).to(device)
    pos_t = torch.from_numpy(env.agent_positions().astype(np.float32)).to(device)
    generator = torch.Generator(device=device).manual_seed(0)
    out = {}
    with torch.no_grad():
        if comms.codec is not None:
            start = time.perf_counter()
            for _ in range(steps):
                comms.sets(obs_t, pos_t, generator)
            out["set building (per robot)"] = time.perf_counter() - start
            start = time.perf_counter()
            for _ in range(steps):
                comms.latents(obs_t, pos_t, generator)
            out["sets + codec encode"] = time.perf_counter() - start
        x = policy.observe(obs, env.agent_positions(), generator)
        start = time.perf_counter()
        for _ in range(steps):
            policy.head.sample(policy.agent.dist_params(x), generator)
        out["policy forward + sampling"] = time.perf_counter() - start
    return out


def bare_flops(agent: nn.Module, rows: int, reps: int, precision: str) -> float:
    """FLOP/s of a bare forward+backward of copies of the actor and critic at ``rows``."""
    actor, critic = copy.deepcopy(agent.actor), copy.deepcopy(agent.critic)
    device = next(actor.parameters()).device
    x = torch.randn(rows, agent.in_dim, generator=torch.Generator().manual_seed(0)).to(device)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")

    def step():
        with autocast:
            out = actor(x).float().sum() + critic(x).float().sum()
        out.backward()

    for _ in range(3):
        step()
    _synchronise(device)
    start = time.perf_counter()
    for _ in range(reps):
        step()
    _synchronise(device)
    elapsed = time.perf_counter() - start
    flops = linear_flops(actor, rows, True) + linear_flops(critic, rows, True)
    return reps * flops / elapsed


def bare_precisions(rows: int, reps: int = 10) -> int:
    """``--bare``: ms per forward+backward of the policy and value MLPs (Discovery's input
    of 90) at ``rows`` samples, both precisions, both widths the experiments use."""
    print(f"bare forward+backward of actor and critic, {rows} samples, ms (GFLOP/s):")
    for width in (256, 512):
        agent = ActorCritic(90, 2, discrete=False, width=width)
        flops = linear_flops(agent.actor, rows, True) + linear_flops(agent.critic, rows, True)
        cells = [bare_flops(agent, rows, reps, p) for p in ("fp32", "bf16")]
        shown = [
            f"{p} {1e3 * flops / f:7.1f} ({f / 1e9:5.1f})"
            for p, f in zip(("fp32", "bf16"), cells, strict=True)
        ]
        print(f"  width {width}: {'   '.join(shown)}   bf16 / fp32 time {cells[0] / cells[1]:.2f}")
    return 0


# ---------------------------------------------------------------------- projections
def budget_env_steps(budget_name: str) -> tuple[int, int, int]:
    """``(train runs, their env steps, codec pre-training iterations)`` of every experiment
    of ``budget_name``."""
    from training.experiments import EXPERIMENTS
    from training.experiments.common import resolve_budget, unique

    budget = resolve_budget(budget_name)
    jobs = unique(j for m in EXPERIMENTS.values() for j in m.jobs(budget, budget.seeds))
    runs = [j for j in jobs if j.kind == "train"]
    codecs = [j for j in jobs if j.kind == "pretrain"]
    iters = sum(int(j.config.get("iters", 15000)) for j in codecs)
    return len(runs), sum(int(j.config["steps"]) for j in runs), iters


def codec_iteration_seconds(reps: int = 20) -> float:
    """One pre-training step of the default codec (256 sets of up to 4 elements)."""
    from swarm_mj.comms import SetAutoencoder

    model = SetAutoencoder(18, latent_dim=72, max_set_size=32)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.randn(256, 4, 18, generator=torch.Generator().manual_seed(0))
    mask = torch.ones(256, 4, dtype=torch.bool)
    start = time.perf_counter()
    for _ in range(reps):
        loss, _ = model.loss(x, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return (time.perf_counter() - start) / reps


# ---------------------------------------------------------------------- the report
def _table(rows: list[tuple[str, float]], total: float, per: str) -> list[str]:
    return [f"  {name:<40} {sec:7.3f} s  {100 * sec / total:5.1f}%  {per}" for name, sec in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m training.bench_train", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--quick", action="store_true", help="50-step rollouts, one round: a fast, noisier look"
    )
    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default="default",
        help="the run profiled: the trainer's default, or decisive (the suite's settings, "
        "the default of commit 0ac2d38: the profile before the time-to-result change)",
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: the preset's)"
    )
    parser.add_argument("--rounds", type=int, default=2, help="iterations timed per figure")
    parser.add_argument("--vs-benchmarl", action="store_true", help="BenchMARL in the same run")
    parser.add_argument("--json", default=None, metavar="PATH", help="also write the figures")
    parser.add_argument(
        "--bare",
        action="store_true",
        help="only the bare forward+backward of the actor and critic, fp32 against bf16, at "
        "widths 256 and 512 (does this CPU gain from bf16?)",
    )
    parser.add_argument(
        "--time-to-return",
        action="store_true",
        help="wall seconds to a given training return, per configuration and seed "
        "(training/time_to_return.py); with --table, only the table of the stored results",
    )
    flags.add_engine_flags(parser)  # the policy and the update stay on the CPU
    time_to_return.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.time_to_return or args.table:
        return time_to_return.main(args)  # its jobs' envs on --backend and --device
    engine = {"backend": args.backend, "device": args.device}
    base = TrainConfig.from_dict(
        engine if args.threads is None else {**engine, "threads": args.threads},
        preset=args.preset,
    )
    if args.bare:
        torch.set_num_threads(base.threads)
        print(f"machine: {machine()}, {base.threads} thread(s), bf16 units: {bf16_is_fast()}")
        return bare_precisions(base.minibatch_size)
    if args.json:
        from swarm_mj.outputs import check_writable

        check_writable(args.json, what="--json file")
    if args.vs_benchmarl:
        from training import bench_benchmarl

        if not bench_benchmarl.available():
            parser.error(
                "--vs-benchmarl needs BenchMARL and VMAS: pip install -e '.[benchmarl,bench]'"
            )
    torch.set_num_threads(base.threads)
    rounds = 1 if args.quick else args.rounds
    if args.quick:
        base = dataclasses.replace(base, rollout_steps=50)
    frames = base.batch_env_steps
    report: dict[str, Any] = {"machine": machine(), "frames_per_iteration": frames}
    report |= {"backend": base.backend, "device": base.device}
    print(f"machine: {report['machine']}")
    print(
        f"{args.preset} run: Discovery, {base.num_envs} worlds x {base.rollout_steps} steps, "
        f"{base.n_agents} agents, MLP {base.depth}x{base.width} Tanh, {base.num_epochs} epochs, "
        f"minibatch {base.minibatch_size}, lr {base.lr:g}, {base.threads} torch thread(s), "
        f"{base.precision} update"
        + ("" if base.backend == "c" else f"; env on {base.backend} ({base.device})")
    )
    tmp = Path(tempfile.mkdtemp(prefix="bench-train-"))

    # 1. one iteration, phase by phase, both precisions
    env_sps = bare_env_sps(base, 200 if args.quick else 400)
    print(f"\nbare env, random actions: {env_sps:,.0f} env-steps/s")
    report["bare_env_sps"] = env_sps
    report["phases"] = {}
    for precision in ("fp32", "bf16"):
        cfg = dataclasses.replace(
            base, comms="agnostic", codec=random_codec(tmp, 18), precision=precision
        )
        s = build(cfg)
        times, timer = best_iteration(s, rounds)
        total = times["total"]
        print(
            f"\none iteration, agnostic, {precision} update: {total:.2f} s = "
            f"{frames / total:,.0f} env-steps/s ({frames / total / env_sps:.3f} of the bare env)"
        )
        rollout_rows = [(k, v) for k, v in timer.seconds.items() if k in _ROLLOUT]
        update_rows = [(k, v) for k, v in timer.seconds.items() if k not in _ROLLOUT]
        print(f" rollout {times['rollout']:.3f} s:")
        print("\n".join(_table(rollout_rows, total, "of the iteration")))
        steps = cfg.rollout_steps
        print("  of which, measured alone on the same states:")
        split = {**env_split(s, steps), **policy_split(s, steps)}
        for name, sec in split.items():
            print(f"    {name:<38} {sec:7.3f} s")
        print(f" values and update {times['values'] + times['update']:.3f} s:")
        print("\n".join(_table(update_rows, total, "of the iteration")))
        report["phases"][precision] = {
            "times": times,
            "phases": dict(timer.seconds),
            "alone": split,
            "sps": frames / total,
        }

    # 2. every comms variant and 10 agents, both precisions
    print("\nend to end, env-steps/s (ratio to the bare env at the same num_envs and agents):")
    print(f"  {'variant':<22} {'bare env':>10} {'fp32':>16} {'bf16':>16}")
    variants = {
        "none": dict(comms="none"),
        "agnostic": dict(comms="agnostic", codec=random_codec(tmp, 18)),
        "specific (trained)": dict(comms="specific"),
        "agnostic, 10 agents": dict(comms="agnostic", codec=random_codec(tmp, 18), n_agents=10),
    }
    report["variants"] = {}
    for name, overrides in variants.items():
        cfg = dataclasses.replace(base, **overrides)
        bare = bare_env_sps(cfg, 200 if args.quick else 400)
        cells, row = [], {"bare_env_sps": bare}
        for precision in ("fp32", "bf16"):
            times, _ = best_iteration(build(dataclasses.replace(cfg, precision=precision)), rounds)
            sps = frames / times["total"]
            row[precision] = sps
            cells.append(f"{sps:8,.0f} ({sps / bare:.3f})")
        print(f"  {name:<22} {bare:10,.0f} {cells[0]:>16} {cells[1]:>16}")
        report["variants"][name] = row

    # 3. the update against the bare forward+backward limit
    s = build(dataclasses.replace(base, comms="none"))
    agent, samples = s.policy.agent, base.num_envs * base.rollout_steps * base.n_agents
    reps = 10 if args.quick else 40
    limits = {p: bare_flops(agent, base.minibatch_size, reps, p) for p in ("fp32", "bf16")}
    limit = max(limits.values())
    work = base.num_epochs * linear_flops(agent, samples, backward=True)
    print(
        f"\nupdate vs the bare forward+backward of the same layers at minibatch "
        f"{base.minibatch_size} ({work / 1e9:.0f} GFLOP per iteration):"
    )
    print(f"  bare fp32 {limits['fp32'] / 1e9:6.1f} GFLOP/s, bf16 {limits['bf16'] / 1e9:6.1f}")
    report["update"] = {"limit_flops": limits, "work_flops": work}
    for precision in ("fp32", "bf16"):
        times = report["phases"][precision]["times"]
        achieved = work / times["update"]
        print(
            f"  {precision} update {times['update']:.2f} s: {achieved / 1e9:6.1f} GFLOP/s, "
            f"{times['update'] / (work / limit):.2f}x the limit's time"
        )
        report["update"][precision] = {"seconds": times["update"], "flops": achieved}

    # 4. projections of the experiments' budgets at the measured speed
    codec_s = codec_iteration_seconds()
    print("\nprojected wall time of the experiments (all four, sequential, these threads):")
    report["projections"] = {}
    for budget in ("short", "paper"):
        runs, steps, iters = budget_env_steps(budget)
        row = {}
        for precision in ("fp32", "bf16"):
            sps = report["variants"]["agnostic"][precision]
            row[precision] = (steps / sps + iters * codec_s) / 3600
        print(
            f"  {budget:<6} {runs} runs, {steps / 1e6:.1f}M env steps, {iters:,} codec steps: "
            f"fp32 {row['fp32']:.1f} h, bf16 {row['bf16']:.1f} h"
        )
        report["projections"][budget] = row

    # 5. the peer: BenchMARL with this run's settings (matched), and, when this is not the
    # suite's run, with the suite's settings too (what our default is compared against)
    if args.vs_benchmarl:
        from training import bench_benchmarl

        ours = report["phases"][base.precision]["times"]
        report["benchmarl"] = {}
        peers = {"matched": matched_settings(base)}
        if args.preset != "decisive":
            peers["the suite's settings"] = matched_settings(
                TrainConfig.from_dict({}, preset="decisive")
            )
        for label, settings in peers.items():
            peer = bench_benchmarl.measure(settings=settings)
            report["benchmarl"][label] = peer
            print(f"\n{peer['peer']}, {label} ({settings}):")
            header = f"{f'swarm-mj {args.preset} (agnostic)':>30} {'BenchMARL':>12} {'ratio':>7}"
            print(f"  {'env-steps/s':<14} {header}")
            for phase, mine, theirs in (
                ("collection", frames / ours["rollout"], peer["collection_sps"]),
                ("update", frames / (ours["values"] + ours["update"]), peer["training_sps"]),
                ("overall", frames / ours["total"], peer["total_sps"]),
            ):
                print(f"  {phase:<14} {mine:30,.0f} {theirs:12,.0f} {mine / theirs:6.1f}x")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=str) + "\n")
    return 0


def matched_settings(cfg: TrainConfig) -> dict[str, Any]:
    """BenchMARL's bench settings that match ``cfg`` (``bench_benchmarl.DEFAULT_SETTINGS``)."""
    from training import bench_benchmarl

    return {k: getattr(cfg, k) for k in bench_benchmarl.DEFAULT_SETTINGS if hasattr(cfg, k)}


_ROLLOUT = {
    "policy (sets, codec, forward, sampling)",
    "storage writes",
    "codec metrics",
    "env step",
    "bookkeeping",
    "final-obs inputs",
}
"""The rollout's phases (the rest of the timer's phases belong to values and update)."""


if __name__ == "__main__":  # a machine failure or Ctrl-C is one line, as in swarm-mj
    from swarm_mj.errors import run_reporting

    raise SystemExit(run_reporting("python -m training.bench_train", main))
