"""IPPO building blocks the trainer composes and the tests call directly.

One policy and one value network are shared by every agent (IPPO with parameter sharing):
each agent's row ``[latent, own obs]`` is a sample, so a batch of T steps x B worlds x N
agents is T*B*N independent samples. Everything here is plain torch on explicit
generators; nothing touches global RNG state.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

_LOG_2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------- networks
def mlp(
    in_dim: int, out_dim: int, width: int, depth: int, out_std: float, generator: torch.Generator
) -> nn.Sequential:
    """``depth`` Tanh layers of ``width``; hidden layers orthogonal (gain sqrt 2), the output
    layer N(0, out_std) with zero bias as in the paper (after Andrychowicz et al.)."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(depth):
        linear = nn.Linear(dim, width)
        nn.init.orthogonal_(linear.weight, gain=math.sqrt(2), generator=generator)
        nn.init.zeros_(linear.bias)
        layers += [linear, nn.Tanh()]
        dim = width
    out = nn.Linear(dim, out_dim)
    nn.init.normal_(out.weight, 0.0, out_std, generator=generator)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Separate policy and value MLPs over the same input (no shared trunk, as in TAC).

    The policy outputs the distribution parameters ``dist_params`` read by an action head:
    ``[mean, log_std]`` (Gaussian; log_std a learnt state-independent vector) or logits.
    """

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        discrete: bool,
        width: int = 256,
        depth: int = 2,
        init_log_std: float = 0.0,
        seed: int = 0,
    ):
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        self.in_dim, self.discrete = in_dim, discrete
        self.actor = mlp(in_dim, action_dim, width, depth, 0.01, generator)
        self.critic = mlp(in_dim, 1, width, depth, 0.01, generator)
        self.log_std = (
            None if discrete else nn.Parameter(torch.full((action_dim,), float(init_log_std)))
        )

    def dist_params(self, x: torch.Tensor) -> torch.Tensor:
        out = self.actor(x)
        if self.log_std is None:
            return out
        return torch.cat([out, self.log_std.expand_as(out)], dim=-1)

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)


# ---------------------------------------------------------------------- action heads
class GaussianHead:
    """Diagonal Gaussian over ``act_dim``; the env receives the sample clipped to its box.

    Clipped rather than tanh-squashed: the log-prob stays that of the unclipped sample (as
    CleanRL and RLlib do), the KL is closed-form, and the mean action -- the deterministic
    policy -- is the same function at train and eval time.
    """

    discrete = False

    def __init__(
        self, act_dim: int, low: np.ndarray | float = -1.0, high: np.ndarray | float = 1.0
    ):
        self.act_dim = act_dim
        self.param_dim = 2 * act_dim
        self.action_shape: tuple[int, ...] = (act_dim,)
        self.action_dtype = torch.float32
        self.low = np.broadcast_to(np.asarray(low, dtype=np.float32), (act_dim,))
        self.high = np.broadcast_to(np.asarray(high, dtype=np.float32), (act_dim,))
        self._bounds: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}
        """(low, high) as tensors on a device that actions came from: made once there."""

    def _split(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return params[..., : self.act_dim], params[..., self.act_dim :]

    def sample(self, params: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        mean, log_std = self._split(params)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + log_std.exp() * noise

    def mode(self, params: torch.Tensor) -> torch.Tensor:
        return self._split(params)[0]

    def log_prob(self, params: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        mean, log_std = self._split(params)
        z = (actions - mean) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std - 0.5 * _LOG_2PI).sum(-1)

    def entropy(self, params: torch.Tensor) -> torch.Tensor:
        log_std = self._split(params)[1]
        return (log_std + 0.5 * (1.0 + _LOG_2PI)).sum(-1)

    def kl(self, old: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """KL(old || new), summed over action dims."""
        m0, s0 = self._split(old)
        m1, s1 = self._split(new)
        ratio = torch.exp(2 * (s0 - s1))
        return (s1 - s0 + 0.5 * (ratio + (m0 - m1).square() * torch.exp(-2 * s1)) - 0.5).sum(-1)

    def to_env(self, actions: torch.Tensor) -> np.ndarray | torch.Tensor:
        """The env's actions: a clipped numpy array of CPU ``actions``; on another device, a
        tensor there (what ``swarm_mj.device_env.DeviceEnv`` takes, no copy to the host)."""
        if actions.device.type != "cpu":
            if actions.device not in self._bounds:  # not a host copy every step
                self._bounds[actions.device] = (
                    torch.tensor(np.array(self.low), device=actions.device),
                    torch.tensor(np.array(self.high), device=actions.device),
                )
            return actions.clamp(*self._bounds[actions.device])
        return np.clip(actions.numpy(), self.low, self.high)

    def random(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform random actions over the box (the random-policy baseline)."""
        return rng.uniform(self.low, self.high, size=(*shape, self.act_dim)).astype(np.float32)


class CategoricalHead:
    """Categorical over ``n`` discrete actions; the parameters are logits."""

    discrete = True

    def __init__(self, n: int):
        self.n = n
        self.param_dim = n
        self.action_shape: tuple[int, ...] = ()
        self.action_dtype = torch.int64

    def sample(self, params: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        probs = torch.softmax(params, dim=-1).reshape(-1, self.n)
        return torch.multinomial(probs, 1, generator=generator).reshape(params.shape[:-1])

    def mode(self, params: torch.Tensor) -> torch.Tensor:
        return params.argmax(dim=-1)

    def log_prob(self, params: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return F.log_softmax(params, -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)

    def entropy(self, params: torch.Tensor) -> torch.Tensor:
        logp = F.log_softmax(params, -1)
        return -(logp.exp() * logp).sum(-1)

    def kl(self, old: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """KL(old || new)."""
        lp0, lp1 = F.log_softmax(old, -1), F.log_softmax(new, -1)
        return (lp0.exp() * (lp0 - lp1)).sum(-1)

    def to_env(self, actions: torch.Tensor) -> np.ndarray | torch.Tensor:
        """The env's actions: an int64 numpy array, or on another device a tensor there."""
        if actions.device.type != "cpu":
            return actions.long()
        return actions.numpy().astype(np.int64)

    def random(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, self.n, size=shape, dtype=np.int64)


# ---------------------------------------------------------------------- storage
class RolloutStorage:
    """Preallocated ``[T, B, N, ...]`` buffers of one iteration, flattened to samples.

    ``inputs`` holds each sample's policy input ``[latent, own obs]`` as computed at
    rollout time, so a frozen encoder runs once per step and never again per epoch;
    ``set_x`` / ``set_mask`` hold the raw sets when the encoder is trained and must be
    re-run with gradients in the update. One group of a mixed team (N of its agents) hears
    sets of ``set_size`` elements (the whole team) of ``element_dim`` (the message size).
    ``next_values[t]`` is V of the state after step t (the next obs, or the ended
    episode's final obs), used by ``gae``.
    """

    def __init__(
        self,
        steps: int,
        num_envs: int,
        n_agents: int,
        obs_dim: int,
        in_dim: int,
        param_dim: int,
        action_shape: tuple[int, ...] = (),
        action_dtype: torch.dtype = torch.float32,
        store_sets: bool = False,
        set_size: int | None = None,
        element_dim: int | None = None,
        device: torch.device | str = "cpu",
    ):
        T, B, N = steps, num_envs, n_agents
        S = N if set_size is None else set_size  # a group's agents hear the whole team
        E = obs_dim if element_dim is None else element_dim  # a mixed team's message size
        self.shape = (T, B, N)
        with torch.device(device):  # every buffer on the rollout's device
            self.obs = torch.zeros(T, B, N, obs_dim)
            self.inputs = torch.zeros(T, B, N, in_dim)
            self.set_x = torch.zeros(T, B, N, S, E) if store_sets else None
            self.set_mask = torch.zeros(T, B, N, S, dtype=torch.bool) if store_sets else None
            self.actions = torch.zeros(T, B, N, *action_shape, dtype=action_dtype)
            self.dist_params = torch.zeros(T, B, N, param_dim)
            self.logprobs = torch.zeros(T, B, N)
            self.values = torch.zeros(T, B, N)
            self.next_values = torch.zeros(T, B, N)
            self.rewards = torch.zeros(T, B, N)
            self.terminated = torch.zeros(T, B, dtype=torch.bool)
            self.truncated = torch.zeros(T, B, dtype=torch.bool)
            self.advantages = torch.zeros(T, B, N)
            self.returns = torch.zeros(T, B, N)

    @property
    def num_samples(self) -> int:
        return math.prod(self.shape)

    def compute_returns(self, gamma: float, lam: float) -> None:
        adv, ret = gae(
            self.rewards,
            self.values,
            self.next_values,
            self.terminated.unsqueeze(-1),
            self.truncated.unsqueeze(-1),
            gamma,
            lam,
        )
        self.advantages.copy_(adv)
        self.returns.copy_(ret)

    def flat(self) -> dict[str, torch.Tensor]:
        """Per-sample views ``[T*B*N, ...]``; row (t*B + b)*N + i is agent i, world b, step t."""
        n = self.num_samples
        names = [
            "obs",
            "inputs",
            "set_x",
            "set_mask",
            "actions",
            "dist_params",
            "logprobs",
            "values",
            "advantages",
            "returns",
        ]
        out = {}
        for name in names:
            tensor = getattr(self, name)
            if tensor is not None:
                out[name] = tensor.reshape(n, *tensor.shape[3:])
        return out

    def minibatches(self, size: int, rng: np.random.Generator) -> list[torch.Tensor]:
        """A fresh shuffle split into ``max(1, n // size)`` near-equal minibatches, so every
        sample is used once per epoch and sizes differ by at most one."""
        return list(torch.tensor_split(*self.shuffle(size, rng)))

    def shuffle(self, size: int, rng: np.random.Generator) -> tuple[torch.Tensor, int]:
        """``(permutation, number of minibatches)`` of one epoch (see ``minibatches``)."""
        n = self.num_samples
        perm = torch.from_numpy(rng.permutation(n)).to(self.rewards.device)
        return perm, max(1, n // size)


# ---------------------------------------------------------------------- GAE and loss
def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a ``[T, ...]`` rollout.

    ``next_values[t]`` is V of the state reached by step t. A terminated step bootstraps
    nothing (the episode really ended); a truncated one bootstraps V(final obs), which the
    caller put in ``next_values``. Either way the advantage does not flow back across the
    episode boundary. Returns ``(advantages, returns = advantages + values)``.
    """
    alive = (~terminated).to(values.dtype)
    carry = (~(terminated | truncated)).to(values.dtype)
    deltas = rewards + gamma * next_values * alive - values
    advantages = torch.zeros_like(values)
    running = torch.zeros_like(values[0])
    for t in range(values.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * carry[t] * running
        advantages[t] = running
    return advantages, advantages + values


def ppo_loss(
    logprobs: torch.Tensor,
    old_logprobs: torch.Tensor,
    advantages: torch.Tensor,
    values: torch.Tensor,
    returns: torch.Tensor,
    kl: torch.Tensor,
    entropy: torch.Tensor,
    clip: float,
    kl_coeff: float,
    vf_coeff: float,
    ent_coeff: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """RLlib's PPO objective on one minibatch (all inputs per sample).

    loss = -mean(min(r A, clip(r, 1-e, 1+e) A)) + kl_coeff mean(KL(old||new))
           + vf_coeff mean((V - R)^2) - ent_coeff mean(H),   r = exp(logp - old_logp).
    The value loss is unclipped (the paper's vf clip is infinite) and has no 1/2.
    """
    ratio = torch.exp(logprobs - old_logprobs)
    surrogate = torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages)
    policy_loss = -surrogate.mean()
    value_loss = (values - returns).square().mean()
    kl_mean, entropy_mean = kl.mean(), entropy.mean()
    loss = policy_loss + kl_coeff * kl_mean + vf_coeff * value_loss - ent_coeff * entropy_mean
    with torch.no_grad():
        clip_frac = ((ratio - 1).abs() > clip).float().mean()
    stats = {
        "policy_loss": policy_loss.detach(),
        "value_loss": value_loss.detach(),
        "kl": kl_mean.detach(),
        "entropy": entropy_mean.detach(),
        "clip_frac": clip_frac,
    }
    return loss, stats


def update_kl_coeff(coeff: float, kl: float, target: float) -> float:
    """RLlib's adaptive KL penalty: x1.5 if kl > 2 target, x0.5 if kl < target / 2."""
    if kl > 2.0 * target:
        return coeff * 1.5
    if kl < 0.5 * target:
        return coeff * 0.5
    return coeff
