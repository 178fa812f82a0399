"""A TorchRL ``EnvBase`` over the batched env, in the key layout of TorchRL's VMAS wrapper.

One agent group, ``"agents"``; batch size ``[num_envs]``::

    ("agents", "observation")      float32 [num_envs, n_agents, obs_dim]
    ("agents", "action")           float32 [num_envs, n_agents, act_dim]   (continuous)
                                   int64   [num_envs, n_agents]            (discrete_actions)
    ("agents", "reward")           float32 [num_envs, n_agents, 1]  the shared global reward
    ("agents", "info", TERM)       float32 [num_envs, n_agents, 1]  each named reward term
    "done", "terminated",          bool    [num_envs, 1]  one flag per world, shared by its
    "truncated"                                           agents, at the root as VMAS has it

Autoreset the TorchRL way: ``SwarmEnv`` starts a new episode inside the ``step`` that ends
one (Gymnasium's SAME_STEP). Here ``step`` returns the episode's *last* observation (the
env's ``info["final_obs"]``) with ``done`` set, and keeps the new episode's first
observation until ``reset`` is called with a ``"_reset"`` mask (as ``rollout``,
``step_and_maybe_reset`` and the collectors do): the masked worlds that already started
over return that observation without resetting twice; any other masked world is reset
then. ``reset()`` without a mask starts every world over. ``set_seed(s)`` makes the next
full reset reseed the env's generator with ``s``.

Needs the ``torchrl`` extra: ``pip install -e '.[torchrl]'``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_mj.errors import UserError

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise UserError(
        f"swarm_mj.torchrl needs TorchRL ({err.name} is missing): "
        "pip install -e '.[torchrl]' (keeps torch==2.13.0)"
    ) from err

from swarm_mj.env import SwarmEnv, make_env

GROUP = "agents"
"""The one agent group, named as TorchRL's VMAS wrapper names it."""


class SwarmTorchRLEnv(EnvBase):
    """``num_envs`` worlds of ``task`` as one batched TorchRL env (``batch_size=[num_envs]``).

    Keyword arguments are those of ``swarm_mj.make_env`` (``max_steps``, ``discrete_actions``,
    ``lidar_rays``, task fields, ...). ``env.swarm`` is the underlying ``SwarmEnv``.
    """

    def __init__(
        self,
        task: str = "discovery",
        *,
        num_envs: int = 1,
        n_agents: int = 4,
        robot: str = "disc",
        seed: int | None = None,
        device: Any = "cpu",
        **cfg: Any,
    ):
        self.swarm: SwarmEnv = make_env(
            task, num_envs=num_envs, n_agents=n_agents, robot=robot, seed=seed, **cfg
        )
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.group_map = {GROUP: [f"agent_{k}" for k in range(n_agents)]}
        self.agent_names = self.group_map[GROUP]
        self.term_names = self._reward_term_names()
        self._make_specs()
        self._seed: int | None = None
        # worlds that SwarmEnv already started over, and the observation of every world now
        self._restarted = np.zeros(num_envs, dtype=bool)
        self._obs: np.ndarray | None = None

    # --- specs ----------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self.swarm.n_agents

    @property
    def num_envs(self) -> int:
        return self.swarm.num_envs

    @property
    def max_steps(self) -> int:
        return self.swarm.config.max_steps

    def _reward_term_names(self) -> list[str]:
        """The task's reward term names: ``reward()`` is a pure function of the state, so
        one reset shows them; the env's state (its generator too) is put back after."""
        state = self.swarm.get_state()
        self.swarm.reset()
        terms, _ = self.swarm.task.reward()
        self.swarm.set_state(state)
        return sorted(terms)

    def _make_specs(self) -> None:
        n, dev = self.n_agents, self.device
        space = self.swarm.action_space
        if self.swarm.config.discrete_actions:
            action = Categorical(int(space.n), shape=(n,), dtype=torch.int64, device=dev)
        else:
            low = torch.as_tensor(np.broadcast_to(space.low, (n, *space.shape)).copy())
            high = torch.as_tensor(np.broadcast_to(space.high, (n, *space.shape)).copy())
            action = Bounded(low, high, shape=(n, *space.shape), dtype=torch.float32, device=dev)
        obs = Unbounded(shape=(n, self.swarm.obs_dim), dtype=torch.float32, device=dev)
        info = Composite(
            {t: Unbounded(shape=(n, 1), dtype=torch.float32, device=dev) for t in self.term_names},
            shape=(n,),
        )
        observation = {"observation": obs}
        if self.term_names:
            observation["info"] = info
        self.full_observation_spec_unbatched = Composite(
            {GROUP: Composite(observation, shape=(n,))}
        )
        self.full_action_spec_unbatched = Composite(
            {GROUP: Composite({"action": action}, shape=(n,))}
        )
        self.full_reward_spec_unbatched = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(n, 1), device=dev)}, shape=(n,))}
        )
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=dev)
        self.full_done_spec_unbatched = Composite(
            {"done": flag.clone(), "terminated": flag.clone(), "truncated": flag.clone()}
        )

    # --- the EnvBase hooks ----------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or self._obs is None or self._seed is not None:
            obs, _ = self.swarm.reset(seed=self._seed)
            self._seed = None
            self._restarted[:] = False
        else:
            mask = mask.reshape(self.num_envs).cpu().numpy()
            ids = np.nonzero(mask & ~self._restarted)[0]
            obs = self._obs if len(ids) == 0 else self.swarm.reset_worlds(ids)
            self._restarted[mask] = False
        self._obs = obs
        terms = {t: np.zeros(self.num_envs, np.float32) for t in self.term_names}
        out = self._group_td(obs, terms, reward=None)
        false = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, terminated, truncated, info = self.swarm.step(action)
        done = terminated | truncated
        self._obs = obs
        self._restarted = done.copy()
        shown = np.where(done[:, None, None], info["final_obs"], obs) if done.any() else obs
        out = self._group_td(shown, info["reward_terms"], reward=rewards)
        flags = {
            "terminated": terminated,
            "truncated": truncated,
            "done": done,
        }
        for key, value in flags.items():
            out.set(key, torch.as_tensor(value, device=self.device).reshape(self.num_envs, 1))
        return out

    def _group_td(self, obs, terms, reward) -> TensorDict:
        b, n, dev = self.num_envs, self.n_agents, self.device

        def per_agent(world_values):  # [B] -> [B, N, 1]: one value shared by a world's agents
            col = np.asarray(world_values, np.float32).reshape(b, 1, 1)
            return torch.as_tensor(np.repeat(col, n, axis=1), device=dev)

        group = {"observation": torch.as_tensor(np.array(obs, np.float32), device=dev)}
        if reward is not None:
            group["reward"] = torch.as_tensor(
                np.asarray(reward, np.float32).reshape(b, n, 1), device=dev
            )
        if self.term_names:
            info = {t: per_agent(terms[t]) for t in self.term_names}
            group["info"] = TensorDict(info, batch_size=(b, n), device=dev)
        return TensorDict(
            {GROUP: TensorDict(group, batch_size=(b, n), device=dev)}, batch_size=(b,), device=dev
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.swarm.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        c = self.swarm.config
        return (
            f"{type(self).__name__}(task={c.task!r}, num_envs={c.num_envs}, "
            f"n_agents={c.n_agents}, robot={c.robot!r}, batch_size={self.batch_size})"
        )
