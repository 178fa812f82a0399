"""Playing evaluation episodes, and the sink protocol through which a recorder sees them.

The protocol lives here, in the library, because both sides use it: the MCAP recorder
(``swarm_mj.record.McapEpisodeSink``) implements it and the trainer's evaluation
(``training.evaluate``) calls it through ``run_episodes``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

Act = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``act(obs [B, N, D], positions [B, N, 2]) -> env actions``, for every world at once."""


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
    act: Act,
    seed: int,
    max_steps: int,
    sink: EpisodeSink | None = None,
    label: str = "policy",
    iteration: int = -1,
    term_sums: dict[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Play one episode in each of the env's worlds from ``env.reset(seed=seed)``.

    Returns the episode returns and lengths ``[B]`` as reported by the env. A dict passed
    as ``term_sums`` is filled with each reward term's episode sum ``[B]`` (a task's
    return can mix its objective with shaping: Pursuit's catches are its ``catch`` sums).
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
        if term_sums is not None:
            for name, values in info["reward_terms"].items():
                term_sums.setdefault(name, np.zeros(num, dtype=np.float64))
                term_sums[name] += np.where(active, values, 0.0)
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


PolicyLoader = Callable[[str, Any], Act]
"""``load(path, env) -> act``: a deterministic policy from a checkpoint, acting in ``env``.

The library records a trained policy's episodes (``swarm-mj record --policy CKPT``) through
a loader handed to it by the front door (``swarm_mj/cli.py``), so it never imports the
trainer."""
