"""Neighbourhoods: each agent's received set of observations, as padded tensors and masks.

Agent i of world b receives its own observation plus that of every agent within
``comm_range`` (``None``: all agents, the paper's full connectivity). Row ``b * N + i`` of
the output is that agent's set; slot j holds agent j's observation and ``mask[b*N+i, j]``
says whether it arrived. The encoder is permutation invariant and ignores masked slots,
so no compaction is needed.
"""

from __future__ import annotations

import numpy as np
import torch

from swarm_mj.errors import UserError


class LinkError(UserError):
    """Sets asked for with shapes or link settings that mean nothing."""


def build_sets(
    obs: np.ndarray | torch.Tensor,
    positions: np.ndarray | torch.Tensor,
    comm_range: float | None = None,
    dropout: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sets ``x [B*N, N, D]`` float32 and ``mask [B*N, N]`` bool from ``obs [B, N, D]`` and
    ``positions [B, N, 2]``.

    ``dropout`` loses each message received from *another* agent independently with that
    probability (a robustness test); an agent's own observation is never dropped. The draws
    come from ``generator``, which is required when ``dropout > 0``.
    """
    obs = torch.as_tensor(obs, dtype=torch.float32)
    positions = torch.as_tensor(positions, dtype=torch.float32)
    if obs.ndim != 3 or positions.ndim != 3 or positions.shape[:2] != obs.shape[:2]:
        raise LinkError(
            f"expected obs [B, N, D] and positions [B, N, 2] with the same B and N, got "
            f"{tuple(obs.shape)} and {tuple(positions.shape)}"
        )
    if comm_range is not None and not comm_range >= 0:
        raise LinkError(f"comm_range must be >= 0 or None, got {comm_range}")
    if not 0.0 <= dropout <= 1.0:
        raise LinkError(f"dropout must be in [0, 1], got {dropout}")
    if dropout > 0 and generator is None:
        raise LinkError("dropout > 0 needs an explicit torch.Generator (generator=...)")

    n_worlds, n_agents, obs_dim = obs.shape
    own = torch.eye(n_agents, dtype=torch.bool, device=obs.device).expand(n_worlds, -1, -1)
    if comm_range is None:
        linked = torch.ones_like(own)
    else:
        offsets = positions.unsqueeze(2) - positions.unsqueeze(1)  # [B, receiver, sender, 2]
        distance = torch.linalg.vector_norm(offsets, dim=-1)
        linked = distance <= comm_range
    if dropout > 0:
        kept = torch.rand(own.shape, generator=generator, device=obs.device) >= dropout
        linked = linked & kept
    mask = (linked | own).reshape(n_worlds * n_agents, n_agents)
    x = obs.unsqueeze(1).expand(n_worlds, n_agents, n_agents, obs_dim)
    return x.reshape(n_worlds * n_agents, n_agents, obs_dim), mask
