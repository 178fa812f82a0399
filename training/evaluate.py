"""Deterministic evaluation of a trained policy next to a uniform-random one.

``swarm-mj evaluate RUN_OR_CHECKPOINT --episodes 20 [--seed S]`` runs one episode per world
on fixed seeds, once with the policy's mean action (argmax when discrete) and once with
uniform random actions on the same seeds, and prints both means with a 95% Student-t
interval (mean +- t_{0.975, n-1} s / sqrt(n)). The episodes run through the library's
``swarm_mj.episodes.run_episodes``, whose ``EpisodeSink`` hook lets a recorder (the MCAP
writer) receive them.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swarm_mj import flags
from swarm_mj.episodes import EpisodeSink, run_episodes
from swarm_mj.errors import EXIT_USER_ERROR, UserError
from training.checkpoint import resolve_checkpoint
from training.config import TrainConfig
from training.envs import build_env, on_engine
from training.policy import TRAINED, TRAINED_LINKS, Links, _Trained  # noqa: F401
from training.policy import load_policy as policy_from_checkpoint


# ---------------------------------------------------------------------- evaluation
def evaluate_checkpoint(
    path: Path,
    episodes: int = 20,
    seed: int | None = None,
    n_agents: int | None = None,
    make_env: Callable | None = None,
    sink: EpisodeSink | None = None,
    *,
    links: Links | None = None,
    comm_range: float | None | _Trained = TRAINED,
    comm_dropout: float | None = None,
) -> dict[str, Any]:
    """Deterministic policy vs uniform-random actions on the same ``episodes`` seeds, with
    the trained link conditions or those given (see ``training.policy.load_policy``). A
    ``.onnx`` file (``swarm-mj export``) runs on onnxruntime (``evaluate_exported``)."""
    if Path(path).suffix == ".onnx":
        links_given = {"comm_range": comm_range, "comm_dropout": comm_dropout}
        return evaluate_exported(
            Path(path), episodes, seed, n_agents, make_env, sink, **links_given
        )
    checkpoint = resolve_checkpoint(path)
    cfg, env, policy, ckpt = policy_from_checkpoint(
        checkpoint,
        make_env,
        episodes,
        n_agents,
        links=links,
        comm_range=comm_range,
        comm_dropout=comm_dropout,
    )
    torch.set_num_threads(cfg.threads)
    seed = cfg.eval_seed if seed is None else seed
    returns, _ = run_episodes(
        env, policy.deterministic_act(seed), seed, cfg.max_steps, sink, iteration=ckpt["iteration"]
    )
    rng = np.random.default_rng(seed)
    random_act = lambda obs, pos: policy.random_env_actions(obs, rng)  # noqa: E731
    random_returns, _ = run_episodes(
        env, random_act, seed, cfg.max_steps, sink, label="random", iteration=ckpt["iteration"]
    )
    return {
        "checkpoint": str(checkpoint),
        "iteration": ckpt["iteration"],
        "global_step": ckpt["global_step"],
        "task": cfg.task,
        "comms": cfg.comms,
        "n_agents": env.n_agents,
        **engine_of(env),
        "links": {
            "trained": Links.of(cfg).to_dict(),
            "evaluated": policy.comms.links.to_dict(),
        },
        "seed": seed,
        "policy": summary(returns),
        "random": summary(random_returns),
        "returns": returns.tolist(),
        "random_returns": random_returns.tolist(),
    }


def evaluate_exported(
    path: Path,
    episodes: int = 20,
    seed: int | None = None,
    n_agents: int | None = None,
    make_env: Callable | None = None,
    sink: EpisodeSink | None = None,
    *,
    comm_range: float | None | _Trained = TRAINED,
    comm_dropout: float | None = None,
) -> dict[str, Any]:
    """``evaluate_checkpoint`` of an exported policy, acting through ``swarm_mj.deploy`` on
    onnxruntime in the env its metadata describes: on the same seeds it plays the episodes
    the torch policy plays (message dropout draws from numpy's generator instead)."""
    from swarm_mj import deploy

    links: dict[str, Any] = {}
    if not isinstance(comm_range, _Trained):
        links["comm_range"] = comm_range
    if comm_dropout is not None:
        links["comm_dropout"] = comm_dropout
    probe = deploy.load(path, links=links or None)
    meta = probe.metadata
    try:
        cfg = TrainConfig.from_saved(meta["train"])
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from exc
    if n_agents is not None and cfg.agent_id and n_agents != cfg.n_agents:
        raise UserError(
            f"this policy was trained with agent ids for {cfg.n_agents} agents; "
            "it cannot run other counts"
        )
    if n_agents is not None and meta.get("mixed") and n_agents != cfg.n_agents:
        raise UserError(
            f"this policy was exported for the team {cfg.robot!r}, one policy per kind for its "
            f"{cfg.n_agents} agents; it cannot run {n_agents}"
        )
    env = build_env(make_env, cfg, episodes, cfg.eval_seed, n_agents)
    policy = deploy.load(path, env, links=links or None, threads=cfg.threads)
    seed = cfg.eval_seed if seed is None else seed
    source = meta.get("source", {})
    iteration = int(source.get("iteration", -1))
    returns, _ = run_episodes(
        env, policy.deterministic_act(seed), seed, cfg.max_steps, sink, iteration=iteration
    )
    rng = np.random.default_rng(seed)
    random_act = lambda obs, pos: policy.random_env_actions(obs, rng)  # noqa: E731
    random_returns, _ = run_episodes(
        env, random_act, seed, cfg.max_steps, sink, label="random", iteration=iteration
    )
    return {
        "checkpoint": str(path),
        "iteration": iteration,
        "global_step": int(source.get("global_step", 0)),
        "task": cfg.task,
        "comms": cfg.comms,
        "n_agents": env.n_agents,
        **engine_of(env),
        "links": {"trained": meta["links"], "evaluated": dict(policy.links)},
        "seed": seed,
        "policy": summary(returns),
        "random": summary(random_returns),
        "returns": returns.tolist(),
        "random_returns": random_returns.tolist(),
    }


def engine_of(env) -> dict[str, str]:
    """The ``backend`` and ``device`` ``env`` steps on (an env without them: the C engine's)."""
    config = getattr(env, "config", None)
    return {"backend": getattr(config, "backend", "c"), "device": getattr(config, "device", "cpu")}


def load_policy(path: str | Path, env) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The deterministic policy of a run folder or checkpoint, acting in ``env``: the
    ``swarm_mj.episodes.PolicyLoader`` that the front door hands to ``swarm-mj record
    --policy CHECKPOINT``. Returns ``act(obs, positions)``."""
    cfg, _, policy, _ = policy_from_checkpoint(
        resolve_checkpoint(Path(path)),
        make_env=lambda cfg, num_envs, seed, n_agents: env,
        num_envs=env.num_envs,
        n_agents=env.n_agents,
    )
    return policy.deterministic_act(cfg.eval_seed)


# ---------------------------------------------------------------------- statistics
def _t_cdf(x: float, df: int) -> float:
    """Student-t CDF for x >= 0 by Simpson integration of the density (no scipy here)."""
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    n = 2000
    h = x / n
    total = 0.0
    for k in range(n + 1):
        t = k * h
        weight = 1 if k in (0, n) else (4 if k % 2 else 2)
        total += weight * math.exp(log_norm - (df + 1) / 2 * math.log1p(t * t / df))
    return 0.5 + total * h / 3


def t_quantile(p: float, df: int) -> float:
    """Upper quantile t_{p, df} for p in (0.5, 1), by bisection."""
    lo, hi = 0.0, 1000.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _t_cdf(mid, df) < p else (lo, mid)
    return 0.5 * (lo + hi)


def mean_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, low, high)``: Student-t interval of the mean; a single value has zero width."""
    values = np.asarray(values, dtype=np.float64)
    mean = float(values.mean())
    if values.size < 2:
        return mean, mean, mean
    half = (
        t_quantile(0.5 + level / 2, values.size - 1) * values.std(ddof=1) / math.sqrt(values.size)
    )
    return mean, mean - half, mean + half


def summary(values: np.ndarray) -> dict[str, float]:
    mean, low, high = mean_interval(values)
    return {"mean": mean, "ci_low": low, "ci_high": high, "n": int(np.asarray(values).size)}


def episodes_record(
    returns: np.ndarray, lengths: np.ndarray, term_sums: dict[str, np.ndarray]
) -> dict[str, Any]:
    """What a stored evaluation holds of its episodes: the summary of the returns, the mean
    length, every episode's return, and each reward term's episode sums (``run_episodes``'s
    ``term_sums``)."""
    return {
        **summary(returns),
        "mean_length": float(lengths.mean()),
        "returns": returns.tolist(),
        "term_returns": {name: sums.tolist() for name, sums in term_sums.items()},
    }


# ---------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj evaluate",
        description="Evaluate a run's last checkpoint (deterministic policy) next to a "
        "uniform-random policy on the same seeds; 95%% Student-t intervals.",
    )
    parser.add_argument(
        "run",
        metavar="RUN_OR_CHECKPOINT",
        help="a run folder (uses its checkpoint.pt), a checkpoint file, or a policy.onnx "
        "written by swarm-mj export (runs on onnxruntime)",
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes, one per world")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the evaluation worlds (default: the run's eval_seed)",
    )
    parser.add_argument(
        "--n-agents",
        type=int,
        default=None,
        help="evaluate with another agent count (needs agent_id off)",
    )
    parser.add_argument(
        "--comm-range",
        type=_comm_range,
        default=TRAINED,
        metavar="METRES|full",
        help="deploy with this communication range (default: the one it trained with)",
    )
    parser.add_argument(
        "--comm-dropout",
        type=float,
        default=None,
        metavar="P",
        help="deploy with this message-loss probability (default: the trained one)",
    )
    flags.add_engine_flags(parser, run_default=True)
    return parser


def _comm_range(text: str) -> float | None | _Trained:
    if text == "trained":
        return TRAINED
    if text.strip().lower() in ("full", "none"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a range in metres or 'full', got {text!r}"
        ) from None


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``swarm-mj evaluate``; bad inputs exit with status 2 and one line."""
    args = build_parser().parse_args(argv)
    try:
        if args.episodes < 1:
            raise UserError(f"--episodes must be >= 1, got {args.episodes}")
        if args.n_agents is not None and args.n_agents < 1:
            raise UserError(f"--n-agents must be >= 1, got {args.n_agents}")
        engine = args.backend is not None or args.device is not None
        result = evaluate_checkpoint(
            Path(args.run),
            episodes=args.episodes,
            seed=args.seed,
            n_agents=args.n_agents,
            make_env=on_engine(args.backend, args.device) if engine else None,
            comm_range=args.comm_range,
            comm_dropout=args.comm_dropout,
        )
    except UserError as exc:
        print(f"swarm-mj evaluate: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    policy, random = result["policy"], result["random"]
    print(
        f"{result['checkpoint']} (iteration {result['iteration']}, "
        f"{result['global_step']:,} env steps), task {result['task']}, "
        f"comms {result['comms']}, {result['n_agents']} agents, seed {result['seed']}"
        + (
            ""
            if result["backend"] == "c"
            else f", backend {result['backend']} on {result['device']}"
        )
    )
    if result["comms"] != "none":
        for when, links in result["links"].items():
            reach = "full" if links["comm_range"] is None else f"{links['comm_range']:g} m"
            print(f"  links {when}: range {reach}, dropout {links['comm_dropout']:g}")
    for name, stats in (("policy", policy), ("random", random)):
        print(
            f"  {name:<6} mean return {stats['mean']:8.3f}   95% CI "
            f"[{stats['ci_low']:.3f}, {stats['ci_high']:.3f}]   ({stats['n']} episodes)"
        )
    return 0


if __name__ == "__main__":  # a machine failure or Ctrl-C is one line, as in swarm-mj
    from swarm_mj.errors import run_reporting

    raise SystemExit(run_reporting("python -m training.evaluate", main))
