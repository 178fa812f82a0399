"""Deterministic evaluation of a trained policy next to a uniform-random one.

``swarm-mj evaluate RUN_OR_CHECKPOINT --episodes 20 [--seed S]`` runs one episode per world
on fixed seeds, once with the policy's mean action (argmax when discrete) and once with
uniform random actions on the same seeds, and prints both means with a 95% Student-t
interval (mean +- t_{0.975, n-1} s / sqrt(n)). ``EpisodeSink`` is the hook through which a
recorder (the MCAP writer) receives evaluation episodes; the default does nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

TRAINED_LINKS = "trained"
"""The deploy-time link default: the conditions the policy trained with."""


class EpisodeSink:
    """Receives every evaluation step; subclass and override what you need.

    All arrays are batched over the B evaluation worlds. Each world plays exactly one
    episode; ``active[b]`` is False once world b's episode has ended (the env auto-resets
    it, and later steps of that world belong to no evaluation episode).
    """

    def on_reset(
        self, env: Any, obs: np.ndarray, info: dict, *, label: str, iteration: int, seed: int
    ) -> None:
        """All worlds were reset with ``seed``; ``label`` is "policy" or "random"."""

    def on_step(
        self,
        env: Any,
        t: int,
        actions: np.ndarray,
        obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        info: dict,
        active: np.ndarray,
    ) -> None:
        """After control step ``t``; where an episode ended, its last obs is
        ``info["final_obs"]`` and ``obs`` is already the next episode's."""

    def on_episode_end(self, world: int, episode_return: float, episode_length: int) -> None:
        """World ``world`` finished its evaluation episode."""

    def close(self) -> None:
        """No more episodes will come."""


NULL_SINK = EpisodeSink()


def run_episodes(
    env: Any,
    act: Callable[[np.ndarray, np.ndarray], np.ndarray],
    seed: int,
    max_steps: int,
    sink: EpisodeSink | None = None,
    label: str = "policy",
    iteration: int = -1,
) -> tuple[np.ndarray, np.ndarray]:
    """Play one episode in each of the env's worlds from ``env.reset(seed=seed)``.

    ``act(obs [B,N,D], positions [B,N,2]) -> env actions``. Returns the episode returns and
    lengths ``[B]`` as reported by the env.
    """
    sink = sink or NULL_SINK
    obs, info = env.reset(seed=seed)
    sink.on_reset(env, obs, info, label=label, iteration=iteration, seed=seed)
    num = env.num_envs
    returns = np.zeros(num, dtype=np.float64)
    lengths = np.zeros(num, dtype=np.int64)
    active = np.ones(num, dtype=bool)
    for t in range(max_steps):
        actions = act(obs, env.agent_positions())
        obs, rewards, terminated, truncated, info = env.step(actions)
        ended = (np.asarray(terminated) | np.asarray(truncated)) & active
        if ended.any():
            returns[ended] = np.asarray(info["episode_return"])[ended]
            lengths[ended] = np.asarray(info["episode_length"])[ended]
        sink.on_step(env, t, actions, obs, rewards, terminated, truncated, info, active.copy())
        for world in np.flatnonzero(ended):
            sink.on_episode_end(int(world), float(returns[world]), int(lengths[world]))
        active &= ~ended
        if not active.any():
            return returns, lengths
    raise RuntimeError(
        f"{int(active.sum())} evaluation episodes did not end within {max_steps} steps; "
        "the env's time limit should truncate them"
    )


# ---------------------------------------------------------------------- statistics
def load_policy(path: str | Path, env) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The deterministic policy of a run folder or checkpoint, acting in ``env``: the hook
    ``swarm-mj record --policy CHECKPOINT`` uses. Returns ``act(obs, positions)``."""
    from training.train import load_policy as load
    from training.train import resolve_checkpoint

    cfg, _, policy, _ = load(
        resolve_checkpoint(Path(path)),
        make_env=lambda cfg, num_envs, seed, n_agents: env,
        num_envs=env.num_envs,
        n_agents=env.n_agents,
    )
    return policy.deterministic_act(cfg.eval_seed)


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
        help="a run folder (uses its checkpoint.pt) or a checkpoint file",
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
        default=TRAINED_LINKS,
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
    return parser


def _comm_range(text: str) -> float | None | str:
    if text == TRAINED_LINKS:
        return TRAINED_LINKS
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
    from training.train import UsageError, evaluate_checkpoint

    args = build_parser().parse_args(argv)
    try:
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        result = evaluate_checkpoint(
            Path(args.run),
            episodes=args.episodes,
            seed=args.seed,
            n_agents=args.n_agents,
            comm_range=args.comm_range,
            comm_dropout=args.comm_dropout,
        )
    except UsageError as exc:
        print(f"swarm-mj evaluate: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    policy, random = result["policy"], result["random"]
    print(
        f"{result['checkpoint']} (iteration {result['iteration']}, "
        f"{result['global_step']:,} env steps), task {result['task']}, "
        f"comms {result['comms']}, {result['n_agents']} agents, seed {result['seed']}"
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


if __name__ == "__main__":
    sys.exit(main())
