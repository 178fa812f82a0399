"""Non-overlapping placement of robots and props, for a whole batch at once.

No rejection loop: the arena is cut into a grid of cells wide enough for the largest
entity, each world draws distinct cells (a random permutation, as an argsort of uniform
keys), and each entity is jittered inside its cell. Overlap is impossible by
construction, and the cost is one argsort per reset whatever the crowding.
"""

from __future__ import annotations

import numpy as np

from swarm_mj.errors import ConfigError
from swarm_mj.scene import ARENA_HALF

MARGIN = 0.02
"""Minimum clearance between two spawned entities, and between an entity and a wall."""


def grid_spawn(
    rng: np.random.Generator, n_worlds: int, radii: np.ndarray, half: float = ARENA_HALF
) -> np.ndarray:
    """[n_worlds, len(radii), 2] positions, pairwise clear by MARGIN, inside the walls."""
    radii = np.asarray(radii, dtype=np.float64)
    n = len(radii)
    per_axis = check_fits(radii, half)
    cell = 2 * half / per_axis
    cells = rng.random((n_worlds, per_axis * per_axis)).argsort(axis=1)[:, :n]
    row, col = np.divmod(cells, per_axis)
    centre = np.stack([col, row], axis=-1) * cell - half + cell / 2
    # each entity keeps MARGIN/2 clear of its cell border, so two neighbours keep MARGIN
    slack = cell / 2 - radii - MARGIN / 2
    jitter = rng.uniform(-1.0, 1.0, size=(n_worlds, n, 2)) * slack[None, :, None]
    return centre + jitter


def check_fits(radii: np.ndarray, half: float = ARENA_HALF) -> int:
    """Grid cells per axis for entities of ``radii``; a ``ConfigError`` when they cannot all
    be placed, so a crowded config fails when the env is built, not at its first reset."""
    radii = np.asarray(radii, dtype=np.float64)
    n = len(radii)
    cell = 2 * radii.max() + 2 * MARGIN
    per_axis = int(np.floor(2 * half / cell))
    if per_axis * per_axis < n:
        raise ConfigError(
            f"cannot place {n} entities of radius up to {radii.max():.3g} in the arena "
            f"({per_axis * per_axis} cells): use fewer agents or props, or smaller props"
        )
    return per_axis


def uniform_in_arena(
    rng: np.random.Generator, shape: tuple[int, ...], radius: float, half: float = ARENA_HALF
) -> np.ndarray:
    """Uniform positions [*shape, 2] whose disc of ``radius`` lies inside the walls."""
    bound = half - radius - MARGIN
    return rng.uniform(-bound, bound, size=(*shape, 2))


def farthest_candidate(
    candidates: np.ndarray, others: np.ndarray, clearance: np.ndarray
) -> np.ndarray:
    """Pick, per row, the candidate with the largest clearance from ``others``.

    candidates [M, K, 2]; others [M, J, 2] with ``clearance`` [J] (the distance each
    needs). Returns [M, 2]: the candidate whose smallest margin over the others is largest,
    so a respawn avoids the robots without any rejection loop.
    """
    gap = np.linalg.norm(candidates[:, :, None, :] - others[:, None, :, :], axis=-1)
    margin = (gap - clearance[None, None, :]).min(axis=2)  # [M, K]
    best = margin.argmax(axis=1)
    return candidates[np.arange(len(candidates)), best]
