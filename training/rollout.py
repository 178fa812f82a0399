"""The rollout phase of an IPPO iteration: act in every world, store, bootstrap the values.

``collect_rollout`` runs only the policy per step and leaves the values to ``fill_values``,
one batched critic pass over every visited state (big matmuls are the fast ones). A mixed
team (``TeamPolicy``) fills one storage per group; ``fill_values`` then runs per group.

The env is a ``SwarmEnv`` (numpy arrays) or a ``swarm_mj.device_env.DeviceEnv`` (tensors on
its device, with the policy and the storage there too): the bookkeeping is torch on either.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import torch

from training.config import TrainConfig
from training.ippo import RolloutStorage
from training.policy import Policy, TeamPolicy
from training.timing import Timer, untimed


def collect_rollout(
    env,
    policy: Policy | TeamPolicy,
    storage: RolloutStorage | dict[str, RolloutStorage],
    generator: torch.Generator,
    reset_seed: int,
    cfg: TrainConfig,
    timer: Timer = untimed,
):
    """Fill ``storage`` with one rollout from ``env.reset(seed=reset_seed)``.

    Only the policy runs per step; the values are left to ``fill_values``, one batched pass
    over every visited state. Returns the finished episodes' statistics and what
    ``fill_values`` needs to bootstrap: the inputs after the last step and, per step with
    a time-limit end, the inputs of the ended episodes' final obs. A team (``TeamPolicy``
    with a dict group -> storage) gets that bootstrap per group.
    """
    team = policy if isinstance(policy, TeamPolicy) else TeamPolicy.of(policy)
    storages = storage if isinstance(storage, dict) else {next(iter(team.policies)): storage}
    T = next(iter(storages.values())).shape[0]
    comms = team.comms
    obs, info = env.reset(seed=reset_seed)
    returns, lengths, term_totals = [], [], defaultdict(list)
    term_running: dict[str, torch.Tensor] = {}
    codec_rows: list[dict[str, float]] = []
    final_inputs: list[tuple[int, torch.Tensor]] = []
    for t in range(T):
        with timer("policy (sets, codec, forward, sampling)"):
            out = team.step(obs, env.agent_positions(), generator)
        with timer("storage writes"):
            for group, part in out["groups"].items():
                _store(storages[group], t, part, team.policies[group].head)
        if out["sets"] is not None and t % cfg.codec_metrics_every == 0:
            with timer("codec metrics"):
                codec_rows.append(comms.metrics(*out["sets"]))

        with timer("env step"):
            obs, rewards, terminated, truncated, info = env.step(out["env_actions"])
        with timer("bookkeeping"):
            terminated, truncated = as_tensor(terminated), as_tensor(truncated)
            rewards = as_tensor(rewards, np.float32)
            for group, part in storages.items():  # a one-kind team's group is every agent
                own = rewards if not team.mixed else rewards[:, team.groups[group]]
                part.rewards[t] = own
                part.terminated[t] = terminated
                part.truncated[t] = truncated
        if truncated.any():  # time-limit ends bootstrap with V(final obs)
            with timer("final-obs inputs"):
                final_pos = _final_positions(info, env, comms.links.comm_range)
                final_inputs.append((t, team.observe(info["final_obs"], final_pos, generator)))
        with timer("bookkeeping"):
            for name, term in info.get("reward_terms", {}).items():
                term_running[name] = term_running.get(name, 0.0) + as_tensor(term)
            done = terminated | truncated
            if done.any():
                returns += as_tensor(info["episode_return"])[done].tolist()
                lengths += as_tensor(info["episode_length"])[done].tolist()
                for name, running in term_running.items():
                    term_totals[name] += running[done].tolist()
                    running[done] = 0.0
    last_inputs = team.observe(obs, env.agent_positions(), generator)
    episodes = {
        "episode_return": float(np.mean(returns)) if returns else math.nan,
        "episode_length": float(np.mean(lengths)) if lengths else math.nan,
        "episodes": len(returns),
        **{f"reward/{k}": float(np.mean(v)) for k, v in sorted(term_totals.items())},
        **{
            k: float(np.mean([r[k] for r in codec_rows]))
            for k in (codec_rows[0] if codec_rows else {})
        },
    }
    bootstrap = {
        group: (last_inputs[group], [(t, inputs[group]) for t, inputs in final_inputs])
        for group in storages
    }
    return episodes, bootstrap if isinstance(storage, dict) else next(iter(bootstrap.values()))


def as_tensor(value, dtype=None) -> torch.Tensor:
    """An env output as a tensor where it lies: a ``DeviceEnv``'s tensor as it is, a numpy
    array's memory shared (no copy)."""
    if isinstance(value, torch.Tensor):
        return value
    return torch.from_numpy(np.asarray(value, dtype=dtype))


def _store(storage: RolloutStorage, t: int, out: dict, head) -> None:
    """Step ``t``'s policy outputs into the rollout buffers."""
    B, N = storage.shape[1:]
    storage.obs[t] = out["obs"]
    storage.inputs[t] = out["x"].reshape(B, N, -1)
    if storage.set_x is not None:
        storage.set_x[t] = out["sets"][0].reshape(storage.set_x.shape[1:])
        storage.set_mask[t] = out["sets"][1].reshape(storage.set_mask.shape[1:])
    storage.actions[t] = out["actions"].reshape(B, N, *head.action_shape)
    storage.dist_params[t] = out["params"].reshape(B, N, -1)
    storage.logprobs[t] = head.log_prob(out["params"], out["actions"]).reshape(B, N)


def fill_values(
    policy: Policy,
    storage: RolloutStorage,
    last_inputs: torch.Tensor,
    final_inputs: list[tuple[int, torch.Tensor]],
) -> None:
    """``values`` and ``next_values`` of the rollout in one batched critic pass."""
    T, B, N = storage.shape
    rows = storage.inputs.reshape(storage.num_samples, -1)
    extra = torch.cat([last_inputs, *(x for _, x in final_inputs)])
    values = policy.value_rows(torch.cat([rows, extra]))
    storage.values.copy_(values[: storage.num_samples].reshape(T, B, N))
    rest = values[storage.num_samples :].reshape(-1, B, N)
    storage.next_values[:-1] = storage.values[1:]
    storage.next_values[-1] = rest[0]
    for k, (t, _) in enumerate(final_inputs):
        storage.next_values[t] = torch.where(
            storage.truncated[t, :, None], rest[k + 1], storage.next_values[t]
        )


def _final_positions(info: dict, env, comm_range: float | None) -> np.ndarray:
    """Positions of the ended episodes' last states, for their sets' neighbourhoods."""
    if comm_range is None:
        return env.agent_positions()  # unused: full connectivity ignores positions
    if "final_positions" in info:
        return info["final_positions"]
    # the observation carries the world-frame position (obs_fields["pos"]), and so does a
    # mixed team's message of every robot (message_fields["pos"])
    if isinstance(info["final_obs"], dict):
        return env.messages(info["final_obs"])[..., env.message_fields["pos"]]
    return info["final_obs"][..., env.obs_fields["pos"]]
