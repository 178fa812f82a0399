"""Building the batched env a training run or a deployment acts in."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch

from swarm_mj.errors import UserError
from training.config import TrainConfig

MakeEnv = Callable[..., object]
"""``make_env(cfg, num_envs, seed, n_agents) -> env``; ``default_make_env`` by default."""


def default_make_env(
    cfg: TrainConfig,
    num_envs: int,
    seed: int,
    n_agents: int | None = None,
    *,
    nthread: int | None = None,
):
    """The real batched MuJoCo env for ``cfg``, on ``cfg.backend`` and ``cfg.device``;
    ``nthread`` physics threads of the C backend (None: every core), so that parallel jobs
    need not oversubscribe the cores."""
    import swarm_mj

    return swarm_mj.make_env(
        cfg.task,
        num_envs=num_envs,
        n_agents=n_agents or cfg.n_agents,
        robot=cfg.robot,
        seed=seed,
        discrete_actions=cfg.discrete_actions,
        max_steps=cfg.max_steps,
        nthread=None if nthread is None else min(nthread, num_envs),
        backend=cfg.backend,
        device=cfg.device,
    )


def build_env(make_env: MakeEnv | None, cfg: TrainConfig, num_envs: int, seed: int, n_agents=None):
    """``make_env``'s env, with a bad task, robot or setting reported as one UserError."""
    try:
        env = (make_env or default_make_env)(cfg, num_envs, seed, n_agents)
    except (ValueError, KeyError, TypeError, FileNotFoundError) as exc:
        raise UserError(f"cannot build the {cfg.task!r} env: {exc}") from exc
    return env


def check_one_kind(env, what: str = "this command") -> None:
    """Refuse a mixed team where only one robot kind works (``swarm-mj train`` trains a
    mixed team with one policy per kind): one message naming the team and what works."""
    if getattr(env, "mixed", False):
        raise UserError(
            f"robot {env.config.robot!r} is a mixed team ({env.team.describe()}); {what} "
            "takes one robot kind: train each kind alone, or use the team's run as it is "
            "(swarm-mj evaluate, record --policy)"
        )


def on_engine(backend: str | None, device: str | None = None) -> MakeEnv:
    """A ``make_env`` that builds a run's env on another physics engine (``backend``,
    ``device``; None keeps the run's own): a policy trained on one backend evaluated on the
    other. ``backend="c"`` alone means the CPU."""
    changes = {k: v for k, v in (("backend", backend), ("device", device)) if v is not None}
    if backend == "c" and device is None:
        changes["device"] = "cpu"

    def make(cfg: TrainConfig, num_envs: int, seed: int, n_agents: int | None = None):
        return default_make_env(dataclasses.replace(cfg, **changes), num_envs, seed, n_agents)

    return make


def device_rollout(env):
    """The env a training rollout steps: on the Warp backend, its ``DeviceEnv``
    (``swarm_mj.device_env``: observations, rewards and resets on the Warp device, read as
    torch tensors with no host copy) when its task has device terms; else the env itself
    (numpy on the host: the C backend, a task from a plugin, a custom ``make_env``'s env)."""
    from swarm_mj.device_env import device_env_of

    return device_env_of(env) or env


def policy_device(cfg: TrainConfig, rollout_env) -> torch.device:
    """Where the policy, its storage and its update run: the GPU of a device-resident
    rollout (``--backend warp --device cuda``), else the CPU (a host rollout on a GPU
    backend copies its observations to the host anyway)."""
    from swarm_mj.device_env import DeviceEnv

    if cfg.device != "cpu" and isinstance(rollout_env, DeviceEnv):
        return rollout_env.device
    return torch.device("cpu")
