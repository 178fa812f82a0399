"""Headless IPPO training with three communication variants (``swarm-mj train``).

``train`` reads top to bottom like CleanRL's: build env, policy and optimiser; then per
iteration collect a rollout, fill the values, compute GAE, run the PPO epochs, adapt the KL
coefficient, log, evaluate, checkpoint. The phases follow it in this file; the building
blocks are elsewhere: ``ippo`` (networks, heads, storage, GAE, the loss), ``policy``
(links, comms, the policy, the team), ``checkpoint`` (the run folder), ``evaluate``.

A team is groups (``policy.TeamPolicy``): one policy and value network per robot kind, each
with its own rollout storage, GAE, PPO epochs and KL coefficient; the optimiser, the
generators and the comms are the team's. A one-kind team is one group, and its run folder
keeps the plain forms (one network, one KL coefficient, unprefixed metrics) bit for bit; a
mixed team's checkpoint and config.json say which network acts for which agents
(``policies``), and its per-group metrics are named ``GROUP/name``.

Reproducibility and --resume: every random draw comes from objects seeded by ``seed``
(network init, one torch.Generator for actions and message dropout, one numpy Generator for
minibatch order) and each iteration's rollout starts from ``env.reset`` seeded by
(seed, iteration). Iterations therefore never inherit env state, so a checkpoint of the
networks, optimiser, KL coefficient and the two generator states is all a bit-identical
resume needs; no simulator state is saved.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swarm_mj.episodes import EpisodeSink, run_episodes
from swarm_mj.errors import EXIT_USER_ERROR, UserError
from swarm_mj.outputs import hold
from training import checkpoint as files
from training.checkpoint import CHECKPOINT, load_checkpoint, resolve_checkpoint  # noqa: F401
from training.config import PRESETS, TrainConfig, add_config_arguments, config_overrides
from training.envs import (  # noqa: F401
    MakeEnv,
    build_env,
    default_make_env,
    device_rollout,
    policy_device,
)
from training.evaluate import episodes_record, evaluate_checkpoint, summary  # noqa: F401
from training.ippo import RolloutStorage, ppo_loss, update_kl_coeff
from training.loggers import MetricSink, RunLog, default_sinks
from training.policy import (  # noqa: F401
    Comms,
    Links,
    Policy,
    TeamPolicy,
    build_policy,
    build_team,
    head_for,
    load_policy,
)
from training.rollout import collect_rollout, fill_values
from training.timing import Timer, untimed

UsageError = UserError  # the name older callers catch
RESUMABLE = files.RESUMABLE
"""Fields --resume may change: they decide how long and how often, not what is learnt."""
STREAM_ACTIONS, STREAM_MINIBATCH, STREAM_RESET = 1, 2, 3


def _seed(seed: int, *stream: int) -> int:
    """An independent 32-bit seed for one named stream of a run."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])


# ---------------------------------------------------------------------- the trainer
def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    make_env: MakeEnv | None = None,
    episode_sink: EpisodeSink | None = None,
    progress: bool = True,
    stop_after: Callable[[dict[str, Any]], bool] | None = None,
    metric_sinks: Sequence[MetricSink] = (),
) -> dict[str, Any]:
    """Train ``cfg`` into the run folder ``out_dir``; returns the last metrics row.

    ``make_env(cfg, num_envs, seed, n_agents)`` builds the batched env (default: swarm_mj's);
    ``episode_sink`` receives the evaluation episodes (e.g. an MCAP writer). The folder is
    held by this process while it trains: a second trainer in it is refused.
    ``stop_after(row)``, called with each iteration's metrics row, ends the run after that
    iteration when it returns True (a wall-clock budget): the iteration then counts as the
    last one, with the final evaluation and checkpoint. ``metric_sinks`` (``training.loggers``:
    TensorBoard, W&B) receive every row after ``metrics.jsonl`` / ``eval.jsonl`` hold it.
    """
    run = Path(out_dir)
    with hold(run, what="run folder", folder=True):
        return _train(cfg, run, resume, make_env, episode_sink, progress, stop_after, metric_sinks)


def _train(
    cfg, run, resume, make_env, episode_sink, progress, stop_after, metric_sinks=()
) -> dict[str, Any]:
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    ckpt = files.starting_checkpoint(run, resume)
    # a resume continues the run its checkpoint holds, in the physics the policy learnt
    robot = files.robot_record(cfg) if ckpt is None else files.check_resume(run, ckpt, cfg)

    # --- env, policy, optimiser, generators
    env = build_env(make_env, cfg, cfg.num_envs, cfg.seed)
    eval_env = (
        build_env(make_env, cfg, cfg.eval_episodes, cfg.eval_seed) if cfg.eval_every else None
    )
    B, T = env.num_envs, cfg.rollout_steps
    # on the Warp backend the rollout stays on its device where it can (training.envs)
    rollout_env = device_rollout(env)
    # one policy per robot kind (a one-kind team: one group, one policy)
    team = build_team(cfg, env, codec_state=ckpt["codec"] if ckpt else None, seed=cfg.seed)
    team.to(policy_device(cfg, rollout_env))
    comms = team.comms
    optimizer = torch.optim.Adam(team.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
    generator = torch.Generator(device=team.device).manual_seed(_seed(cfg.seed, STREAM_ACTIONS))
    rng = np.random.default_rng(_seed(cfg.seed, STREAM_MINIBATCH))
    kl_coeffs = {group: cfg.kl_coeff for group in team.policies}
    start, global_step = 0, 0
    if ckpt is not None:
        team.load_agent_state(ckpt["agent"])
        optimizer.load_state_dict(ckpt["optimizer"])
        generator.set_state(ckpt["torch_rng"])
        rng.bit_generator.state = ckpt["numpy_rng"]
        kl_coeffs = team.by_group(ckpt["kl_coeff"])
        start, global_step = ckpt["iteration"], ckpt["global_step"]
        for name in ("metrics.jsonl", "eval.jsonl"):
            files.truncate_jsonl(run / name, start)
    files.write_run_config(
        run,
        {
            "train": cfg.to_dict(),
            "env": env.config_dict(),
            "codec": files.codec_record(cfg) if ckpt is None else files.saved_codec_record(run),
            "robot": robot,
            "obs_dim": team.plain({g: p.obs_dim for g, p in team.policies.items()}),
            "latent_dim": comms.latent_dim,
            "policy_in_dim": team.plain({g: p.agent.in_dim for g, p in team.policies.items()}),
            **({"policies": team.record()} if team.mixed else {}),
            "versions": {"torch": torch.__version__, "numpy": np.__version__},
        },
    )
    log = RunLog(run, metric_sinks)  # the files (cut to the checkpoint), then the sinks
    storages = team.storages(T, B)  # group -> RolloutStorage

    def save_checkpoint(iterations_done: int) -> None:
        if comms.trained:  # the task-specific codec, loadable frozen by another run
            meta = {"task": cfg.task, "robot": cfg.robot}
            fields = env.message_fields if team.mixed else getattr(env, "obs_fields", None)
            meta["obs_fields"] = fields
            meta.update(iteration=iterations_done, global_step=global_step)
            set_x = torch.cat([s.set_x for s in storages.values()], dim=2)  # every agent's
            set_mask = torch.cat([s.set_mask for s in storages.values()], dim=2)
            files.ship_specific_codec(run, comms.codec, set_x, set_mask, meta)
        files.save_checkpoint(
            run,
            {
                "iteration": iterations_done,
                "global_step": global_step,
                "kl_coeff": team.plain(kl_coeffs),
                "agent": team.agent_state(),
                "optimizer": optimizer.state_dict(),
                "codec": comms.codec.state_dict() if comms.trained else None,
                "torch_rng": generator.get_state(),
                "numpy_rng": rng.bit_generator.state,
                "config": cfg.to_dict(),
                "robot": robot,  # what decides the run travels with its weights
                **({"policies": team.record()} if team.mixed else {}),
            },
        )

    bar = tqdm(
        total=cfg.num_iterations * cfg.batch_env_steps,
        initial=global_step,
        unit="step",
        unit_scale=True,
        disable=not progress,
        dynamic_ncols=True,
    )
    row: dict[str, Any] = {}
    for iteration in range(start, cfg.num_iterations):
        # --- rollout: T steps of all B worlds from a reset seeded by (seed, iteration)
        t_start = time.perf_counter()
        reset_seed = _seed(cfg.seed, STREAM_RESET, iteration)
        episodes, bootstrap = collect_rollout(
            rollout_env, team, storages, generator, reset_seed, cfg
        )
        rollout_time = time.perf_counter() - t_start

        # --- update, group by group: values in one batched pass, GAE, then the PPO epochs
        t_update = time.perf_counter()
        if cfg.lr_schedule != "constant":  # a constant lr stays as Adam was built with it
            for param_group in optimizer.param_groups:
                param_group["lr"] = cfg.lr_at(iteration)
        stats: dict[str, dict[str, float]] = {}
        for group, policy in team.policies.items():
            storage, kl_used = storages[group], kl_coeffs[group]
            fill_values(policy, storage, *bootstrap[group])
            storage.compute_returns(cfg.gamma, cfg.gae_lambda)
            losses = ppo_update(policy, optimizer, policy.parameters(), storage, cfg, kl_used, rng)
            kl_coeffs[group] = update_kl_coeff(kl_used, losses["kl"], cfg.kl_target)
            stats[group] = {
                **losses,
                "kl_coeff": kl_used,
                "kl_coeff_next": kl_coeffs[group],
                "explained_variance": _explained_variance(storage),
            }
        update_time = time.perf_counter() - t_update
        global_step += B * T

        # --- log, evaluate, checkpoint
        rewards = torch.cat([s.rewards.reshape(-1) for s in storages.values()])
        row = {
            "iteration": iteration + 1,
            "step": global_step,
            **episodes,
            "reward_per_step": float(rewards.mean()),
            **({"lr": cfg.lr_at(iteration)} if cfg.lr_schedule != "constant" else {}),
            **_group_stats(team, stats),
            "rollout_sps": B * T / rollout_time,
            "update_sps": B * T / update_time,
            "sps": B * T / (rollout_time + update_time),
        }
        log.write("metrics", row)
        last = iteration + 1 == cfg.num_iterations or bool(stop_after and stop_after(row))
        if eval_env is not None and ((iteration + 1) % cfg.eval_every == 0 or last):
            term_sums: dict[str, np.ndarray] = {}
            returns, lengths = run_episodes(
                eval_env,
                team.deterministic_act(cfg.eval_seed),
                cfg.eval_seed,
                cfg.max_steps,
                episode_sink,
                iteration=iteration + 1,
                term_sums=term_sums,
            )
            evaluation = {
                "iteration": iteration + 1,
                "step": global_step,
                **episodes_record(returns, lengths, term_sums),
            }
            log.write("eval", evaluation)
            row["eval_return"] = evaluation["mean"]
        if last or (cfg.checkpoint_every and (iteration + 1) % cfg.checkpoint_every == 0):
            save_checkpoint(iteration + 1)
        bar.update(B * T)
        bar.set_postfix(ret=f"{row['episode_return']:.2f}", sps=f"{row['sps']:.0f}", refresh=False)
        if last:
            break
    bar.close()
    log.close()
    if episode_sink is not None:
        episode_sink.close()
    return row


# ---------------------------------------------------------------------- the phases
def _explained_variance(storage: RolloutStorage) -> float:
    """1 - Var(returns - values) / Var(returns) of one group's rollout."""
    var_returns = float(storage.returns.var())
    unexplained = float((storage.returns - storage.values).var())
    return 1 - unexplained / var_returns if var_returns > 0 else math.nan


def _group_stats(team: TeamPolicy, stats: dict[str, dict[str, float]]) -> dict[str, float]:
    """A one-kind team's update statistics under their plain names, a mixed team's as
    ``GROUP/name``."""
    if not team.mixed:
        return team.plain(stats)
    return {f"{group}/{key}": value for group, row in stats.items() for key, value in row.items()}


def ppo_update(
    policy: Policy,
    optimizer: torch.optim.Optimizer,
    params: list,
    storage: RolloutStorage,
    cfg: TrainConfig,
    kl_coeff: float,
    rng: np.random.Generator,
    timer: Timer = untimed,
) -> dict[str, float]:
    """``num_epochs`` passes of shuffled minibatches; returns mean losses and the mean KL
    of the last epoch (the one the KL coefficient adapts to).

    Each epoch gathers every per-sample column once, in its shuffled order, and cuts the
    minibatches as contiguous slices of it: the same rows as one gather per minibatch and
    column, in a tenth of the calls."""
    agent, head, comms = policy.agent, policy.head, policy.comms
    data = storage.flat()
    if cfg.norm_adv:
        adv = data["advantages"]
        data["advantages"] = (adv - adv.mean()) / (adv.std() + 1e-8)
    # re-encode the raw sets when the encoder trains, so the loss reaches it; else the
    # stored rollout inputs (frozen or zero latents) are the policy inputs
    names = ["set_x", "set_mask", "obs"] if comms.trained else ["inputs"]
    names += ["actions", "logprobs", "advantages", "returns", "dist_params"]
    # bf16: the matmuls on the CPU's matrix units, the outputs back in fp32 before the loss
    device_type = storage.rewards.device.type
    autocast = torch.autocast(device_type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16")
    sums: dict[str, float] = defaultdict(float)
    count, last_kl = 0, []
    for epoch in range(cfg.num_epochs):
        with timer("minibatch gathers"):
            perm, num_minibatches = storage.shuffle(cfg.minibatch_size, rng)
            shuffled = {name: data[name][perm] for name in names}
        for rows, idx in zip(
            _slices(perm.shape[0], num_minibatches),
            torch.tensor_split(perm, num_minibatches),
            strict=True,
        ):
            mb = {name: column[rows] for name, column in shuffled.items()}
            with timer("forward"):
                if comms.trained:
                    z = comms.encode(mb["set_x"], mb["set_mask"])
                    x = policy.inputs(z, mb["obs"], rows=idx)
                else:
                    x = mb["inputs"]
                with autocast:
                    new_params, values = agent.dist_params(x), agent.value(x)
                new_params, values = new_params.float(), values.float()  # no-ops in fp32
            with timer("loss"):
                loss, stats = _loss(cfg, head, mb, new_params, values, kl_coeff)
            with timer("backward"):
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
            with timer("optimizer step"):
                if cfg.max_grad_norm > 0:
                    stats["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                optimizer.step()
            with timer("logging"):
                for key, value in stats.items():
                    sums[key] += float(value)
                count += 1
                if epoch == cfg.num_epochs - 1:
                    last_kl.append(float(stats["kl"]))
    out = {key: value / count for key, value in sums.items() if key != "kl"}
    out["kl"] = float(np.mean(last_kl))
    return out


def _loss(cfg: TrainConfig, head, mb: dict, new_params, values, kl_coeff: float):
    """The PPO objective of one minibatch (``ippo.ppo_loss``) from its columns."""
    return ppo_loss(
        head.log_prob(new_params, mb["actions"]),
        mb["logprobs"],
        mb["advantages"],
        values,
        mb["returns"],
        head.kl(mb["dist_params"], new_params),
        head.entropy(new_params),
        cfg.clip,
        kl_coeff,
        cfg.vf_coeff,
        cfg.ent_coeff,
    )


def _slices(n: int, parts: int) -> list[slice]:
    """The ``parts`` contiguous slices of ``range(n)`` that ``torch.tensor_split`` cuts."""
    bounds = [k * (n // parts) + min(k, n % parts) for k in range(parts + 1)]
    return [slice(a, b) for a, b in zip(bounds, bounds[1:], strict=False)]


# ---------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj train",
        description="Headless IPPO training with none / agnostic / specific communication.",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="RUN",
        help="run folder (config.json, metrics.jsonl, eval.jsonl, checkpoints)",
    )
    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="default: the fastest to a learnt policy on 2 cores (python -m "
        "training.bench_train --time-to-return); decisive: the settings the pre-registered "
        "suite ran with; paper: the paper's VMAS table (see training/config.py)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--no-record",
        action="store_true",
        help="do not log evaluation episodes to MCAP (default: RUN/episodes/eval-NNN.mcap)",
    )
    parser.add_argument(
        "--no-tensorboard",
        action="store_true",
        help="no TensorBoard event files (default: RUN/tensorboard, every metric a scalar)",
    )
    parser.add_argument(
        "--wandb", action="store_true", help="also log to Weights & Biases (the wandb extra)"
    )
    add_config_arguments(parser)
    return parser


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run's config: a fresh run from preset + flags, a resumed one from its folder."""
    overrides = config_overrides(args)
    if not args.resume:
        return TrainConfig.from_dict(overrides, preset=args.preset or "default")
    if not (Path(args.out) / "config.json").is_file():
        raise UserError(f"nothing to resume: no {Path(args.out) / 'config.json'}")
    saved = TrainConfig.from_saved(files.read_run_config(Path(args.out))["train"])
    if args.preset is not None:
        raise UserError("--preset cannot change on --resume; the run keeps its config")
    changed = sorted(
        k for k, v in overrides.items() if k not in RESUMABLE and v != getattr(saved, k)
    )
    if changed:
        raise UserError(
            f"--resume keeps the run's config; cannot change {', '.join(changed)} "
            f"(only {', '.join(RESUMABLE)} may change)"
        )
    cfg = dataclasses.replace(saved, **{k: v for k, v in overrides.items() if k in RESUMABLE})
    return files.check_codec_unchanged(cfg, files.saved_codec_record(Path(args.out)))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``swarm-mj train``; bad inputs exit with status 2 and one line."""
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        if cfg.codec is not None and not Path(cfg.codec).is_file():
            raise UserError(
                f"no codec file at {cfg.codec}; write one with swarm-mj pretrain "
                "(or use RUN/codec.pt of a --comms specific run)"
            )
        sink = None
        if not args.no_record:
            from swarm_mj.record import McapEpisodeSink

            # one new file per invocation, so a resumed run never touches an earlier file
            sink = McapEpisodeSink(files.next_episode_file(Path(args.out) / "episodes"))
        sinks = default_sinks(
            tensorboard=not args.no_tensorboard, wandb=args.wandb, config=cfg.to_dict()
        )
        train(
            cfg,
            args.out,
            resume=args.resume,
            progress=not args.quiet,
            episode_sink=sink,
            metric_sinks=sinks,
        )
    except UserError as exc:
        print(f"swarm-mj train: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    return 0


if __name__ == "__main__":  # a machine failure or Ctrl-C is one line, as in swarm-mj
    from swarm_mj.errors import run_reporting

    raise SystemExit(run_reporting("python -m training.train", main))
