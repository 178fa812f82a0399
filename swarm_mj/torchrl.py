"""A TorchRL ``EnvBase`` over the batched env, in the key layout of TorchRL's VMAS wrapper.

One agent group, ``"agents"``; batch size ``[num_envs]``::

    ("agents", "observation")      float32 [num_envs, n_agents, obs_dim]
    ("agents", "action")           float32 [num_envs, n_agents, act_dim]   (continuous)
                                   int64   [num_envs, n_agents]            (discrete_actions)
    ("agents", "reward")           float32 [num_envs, n_agents, 1]  the shared global reward
    ("agents", "info", TERM)       float32 [num_envs, n_agents, 1]  each named reward term
    "done", "terminated",          bool    [num_envs, 1]  one flag per world, shared by its
    "truncated"                                           agents, at the root as VMAS has it

A mixed team (``robots={"disc": 2, "diffdrive": 2}``) has one group per robot kind,
keyed by the kind's name, each with its own sizes (nothing padded)::

    ("disc", "observation")        float32 [num_envs, 2, 18]
    ("diffdrive", "observation")   float32 [num_envs, 2, 20]
    ("disc", "action"), ("diffdrive", "action"), ("disc", "reward"), ...

and ``group_map`` (BenchMARL's word) maps each group to its agents' names.

Autoreset the TorchRL way: ``SwarmEnv`` starts a new episode inside the ``step`` that ends
one (Gymnasium's SAME_STEP). Here ``step`` returns the episode's *last* observation (the
env's ``info["final_obs"]``) with ``done`` set, and keeps the new episode's first
observation until ``reset`` is called with a ``"_reset"`` mask (as ``rollout``,
``step_and_maybe_reset`` and the collectors do): the masked worlds that already started
over return that observation without resetting twice; any other masked world is reset
then. ``reset()`` without a mask starts every world over. ``set_seed(s)`` makes the next
full reset reseed the env's generator with ``s``.

On the Warp backend (``backend="warp"``, ``device="cuda"`` or ``"cpu"``: the Warp device
is the TorchRL device) a one-kind team steps through ``swarm_mj.device_env.DeviceEnv``:
the tensordicts are built from tensors on the device, with no numpy in between.

Needs the ``torchrl`` extra: ``pip install -e '.[torchrl]'``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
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

from swarm_mj.device_env import device_env_of, merge_observations
from swarm_mj.env import Observation, SwarmEnv, make_env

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
        n_agents: int | None = None,
        robot: str | None = None,
        seed: int | None = None,
        device: Any = "cpu",
        robots: Any = None,
        **cfg: Any,
    ):
        warp = cfg.get("backend") == "warp"
        self.swarm: SwarmEnv = make_env(
            task,
            num_envs=num_envs,
            n_agents=n_agents,
            robot=robot,
            seed=seed,
            robots=robots,
            **({"device": str(device)} if warp else {}),  # the Warp device is TorchRL's
            **cfg,
        )
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.device_env = device_env_of(self.swarm)
        """The ``DeviceEnv`` the view steps on the Warp backend (a task with device terms),
        else None: the numpy env, its arrays copied to ``device``."""
        # group key -> agent indices: "agents" for one kind, each kind's name for a team
        self._groups = dict(self.swarm.groups) if self.swarm.mixed else {GROUP: None}
        self.agent_names = [f"agent_{k}" for k in range(self.swarm.n_agents)]
        self.group_map = {
            key: [self.agent_names[k] for k in self._agents(key)] for key in self._groups
        }
        self.term_names = self._reward_term_names()
        self._make_specs()
        self._seed: int | None = None
        # worlds that SwarmEnv already started over, and the observation of every world now
        self._restarted = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._obs: Observation | torch.Tensor | None = None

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

    def _agents(self, key: str) -> np.ndarray:
        """The agent indices of group ``key``."""
        idx = self._groups[key]
        return np.arange(self.swarm.n_agents) if idx is None else idx

    def _kind(self, key: str) -> str:
        """The batched env's group (robot kind) behind group ``key``."""
        return key if self.swarm.mixed else self.swarm.robot.name

    def _make_specs(self) -> None:
        dev = self.device
        observations, actions, rewards = {}, {}, {}
        for key in self._groups:
            n, kind = len(self._agents(key)), self._kind(key)
            space = self.swarm.group_action_spaces[kind]
            if self.swarm.config.discrete_actions:
                assert isinstance(space, gym.spaces.Discrete)
                action = Categorical(int(space.n), shape=(n,), dtype=torch.int64, device=dev)
            else:
                assert isinstance(space, gym.spaces.Box)
                low = torch.as_tensor(np.broadcast_to(space.low, (n, *space.shape)).copy())
                high = torch.as_tensor(np.broadcast_to(space.high, (n, *space.shape)).copy())
                action = Bounded(
                    low, high, shape=(n, *space.shape), dtype=torch.float32, device=dev
                )
            dim = self.swarm.obs_dims[kind]
            obs = Unbounded(shape=(n, dim), dtype=torch.float32, device=dev)
            info = Composite(
                {
                    t: Unbounded(shape=(n, 1), dtype=torch.float32, device=dev)
                    for t in self.term_names
                },
                shape=(n,),
            )
            observation = {"observation": obs}
            if self.term_names:
                observation["info"] = info
            observations[key] = Composite(observation, shape=(n,))
            actions[key] = Composite({"action": action}, shape=(n,))
            rewards[key] = Composite({"reward": Unbounded(shape=(n, 1), device=dev)}, shape=(n,))
        self.full_observation_spec_unbatched = Composite(observations)
        self.full_action_spec_unbatched = Composite(actions)
        self.full_reward_spec_unbatched = Composite(rewards)
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=dev)
        self.full_done_spec_unbatched = Composite(
            {"done": flag.clone(), "terminated": flag.clone(), "truncated": flag.clone()}
        )

    # --- the EnvBase hooks ----------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        env = self.device_env or self.swarm
        obs: Any
        if mask is None or self._obs is None or self._seed is not None:
            obs, _ = env.reset(seed=self._seed)
            self._seed = None
            self._restarted[:] = False
        else:
            mask = mask.reshape(self.num_envs).to(self.device)
            ids = mask & ~self._restarted
            if not ids.any():
                obs = self._obs
            elif self.device_env is not None:
                obs = self.device_env.reset_worlds(ids)
            else:
                obs = self.swarm.reset_worlds(torch.nonzero(ids)[:, 0].cpu().numpy())
            self._restarted[mask] = False
        self._obs = obs
        terms = {t: torch.zeros(self.num_envs, device=self.device) for t in self.term_names}
        out = self._group_td(obs, terms, reward=None)
        false = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.device_env is not None:
            if self.swarm.mixed:
                return self._step_on_device(
                    {k: tensordict.get((k, "action")) for k in self._groups}
                )
            return self._step_on_device(tensordict.get((GROUP, "action")))
        action: np.ndarray | dict[str, np.ndarray]
        if self.swarm.mixed:
            action = {
                key: tensordict.get((key, "action")).detach().cpu().numpy() for key in self._groups
            }
        else:
            action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, terminated, truncated, info = self.swarm.step(action)
        done = terminated | truncated
        self._obs = obs
        self._restarted = torch.as_tensor(done, device=self.device).clone()
        if self.swarm.mixed:
            final = info["final_obs"]
            shown = {g: np.where(done[:, None, None], final[g], o) for g, o in obs.items()}
        else:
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

    def _step_on_device(self, action: Any) -> TensorDictBase:
        """``_step`` through the ``DeviceEnv``: every tensor stays on the device."""
        assert self.device_env is not None
        if isinstance(action, dict):
            action = {key: a.detach() for key, a in action.items()}
        else:
            action = action.detach()
        obs, rewards, terminated, truncated, info = self.device_env.step(action)
        done = terminated | truncated
        self._obs = obs
        self._restarted = done.clone()
        shown = merge_observations(info["final_obs"], obs, done)
        out = self._group_td(shown, info["reward_terms"], reward=rewards)
        for key, value in (("terminated", terminated), ("truncated", truncated), ("done", done)):
            out.set(key, value.reshape(self.num_envs, 1))
        return out

    def _group_td(self, obs, terms, reward) -> TensorDict:
        b, dev = self.num_envs, self.device
        groups = {}
        for key in self._groups:
            idx = self._agents(key)
            n = len(idx)

            def per_agent(world_values, n=n):  # [B] -> [B, n, 1]: one value per world
                col = _float32(world_values, dev).reshape(b, 1, 1)
                return col.repeat(1, n, 1)

            values = obs[key] if self.swarm.mixed else obs
            group = {"observation": _float32(values, dev).clone()}
            if reward is not None:
                r = _float32(reward, dev)
                r = r[:, torch.as_tensor(idx, device=dev)] if self.swarm.mixed else r
                group["reward"] = r.reshape(b, n, 1).clone()
            if self.term_names:
                info = {t: per_agent(terms[t]) for t in self.term_names}
                group["info"] = TensorDict(info, batch_size=(b, n), device=dev)
            groups[key] = TensorDict(group, batch_size=(b, n), device=dev)
        return TensorDict(groups, batch_size=(b,), device=dev)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.swarm.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        c = self.swarm.config
        return (
            f"{type(self).__name__}(task={c.task!r}, num_envs={c.num_envs}, "
            f"n_agents={c.n_agents}, robot={c.robot!r}, batch_size={self.batch_size})"
        )


def _float32(values: Any, device: Any) -> torch.Tensor:
    """A float32 tensor of a numpy array or a tensor, on ``device``."""
    if isinstance(values, torch.Tensor):
        return values.to(device=device, dtype=torch.float32)
    return torch.as_tensor(np.asarray(values, np.float32), device=device)
