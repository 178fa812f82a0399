"""Neighbourhood sets: who hears whom, message dropout, shapes."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from swarm_mj.comms import build_sets


def brute_force(obs, positions, comm_range):
    """One agent at a time: its own observation plus everyone within range."""
    worlds, agents, _ = obs.shape
    sets, masks = [], []
    for b in range(worlds):
        for i in range(agents):
            sets.append(obs[b])
            near = [
                j == i
                or comm_range is None
                or float(np.linalg.norm(positions[b, i] - positions[b, j])) <= comm_range
                for j in range(agents)
            ]
            masks.append(near)
    return np.stack(sets), np.array(masks)


@settings(max_examples=40, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 4), st.integers(1, 6), st.integers(1, 5)),
    comm_range=st.one_of(st.none(), st.floats(0.0, 3.0, width=32)),
    data=st.data(),
)
def test_sets_match_brute_force(shape, comm_range, data):
    worlds, agents, dim = shape
    obs = data.draw(
        hnp.arrays(np.float32, (worlds, agents, dim), elements=st.floats(-5, 5, width=32))
    )
    positions = data.draw(
        hnp.arrays(np.float32, (worlds, agents, 2), elements=st.floats(-1, 1, width=32))
    )
    x, mask = build_sets(obs, positions, comm_range=comm_range)
    want_x, want_mask = brute_force(obs, positions, comm_range)
    assert x.dtype == torch.float32 and mask.dtype == torch.bool
    assert x.shape == (worlds * agents, agents, dim) and mask.shape == (worlds * agents, agents)
    np.testing.assert_array_equal(x.numpy(), want_x)
    np.testing.assert_array_equal(mask.numpy(), want_mask)


def test_row_order_is_world_major():
    obs = torch.arange(2 * 3 * 1, dtype=torch.float32).reshape(2, 3, 1)
    positions = torch.tensor([[[0.0, 0], [0.5, 0], [5, 0]], [[0.0, 0], [9, 0], [9.2, 0]]])
    x, mask = build_sets(obs, positions, comm_range=1.0)
    assert torch.equal(x[4, :, 0], obs[1, :, 0])  # row b*N+i = agent i of world b
    expected = [[1, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 0], [0, 1, 1], [0, 1, 1]]
    assert mask.tolist() == [[bool(v) for v in row] for row in expected]


def test_zero_range_hears_only_itself_and_torch_inputs_work():
    positions = torch.rand(3, 5, 2)
    _, mask = build_sets(torch.randn(3, 5, 4), positions, comm_range=0.0)
    assert torch.equal(mask, torch.eye(5, dtype=torch.bool).repeat(3, 1))


def test_dropout_rate_and_own_observation_kept():
    worlds, agents, p = 200, 10, 0.3
    obs, positions = torch.randn(worlds, agents, 3), torch.zeros(worlds, agents, 2)
    _, mask = build_sets(obs, positions, dropout=p, generator=torch.Generator().manual_seed(0))
    own = torch.eye(agents, dtype=torch.bool).repeat(worlds, 1)
    assert mask[own].all()
    kept = mask[~own].float().mean()
    trials = int((~own).sum())
    assert abs(float(kept) - (1 - p)) < 4 * np.sqrt(p * (1 - p) / trials)
    # each received message is an independent draw: receivers of one sender differ
    per_pair = mask.reshape(worlds, agents, agents).float().mean(0)
    off_diag = per_pair[~torch.eye(agents, dtype=torch.bool)]
    assert (off_diag - (1 - p)).abs().max() < 0.15


def test_dropout_is_reproducible_and_needs_a_generator():
    obs, positions = torch.randn(4, 6, 3), torch.zeros(4, 6, 2)
    a = build_sets(obs, positions, dropout=0.5, generator=torch.Generator().manual_seed(7))[1]
    b = build_sets(obs, positions, dropout=0.5, generator=torch.Generator().manual_seed(7))[1]
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="Generator"):
        build_sets(obs, positions, dropout=0.5)
    full = build_sets(obs, positions, dropout=1.0, generator=torch.Generator())[1]
    assert torch.equal(full, torch.eye(6, dtype=torch.bool).repeat(4, 1))


def test_range_and_dropout_combine():
    positions = torch.tensor([[[0.0, 0], [0.1, 0], [3, 0]]]).repeat(500, 1, 1)
    _, mask = build_sets(
        torch.randn(500, 3, 2),
        positions,
        comm_range=1.0,
        dropout=0.5,
        generator=torch.Generator().manual_seed(1),
    )
    mask = mask.reshape(500, 3, 3)
    assert not mask[:, 0, 2].any() and not mask[:, 2, 0].any()  # out of range, never heard
    assert 0.4 < mask[:, 0, 1].float().mean() < 0.6


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obs": np.zeros((2, 3)), "positions": np.zeros((2, 3, 2))}, "expected obs"),
        ({"obs": np.zeros((2, 3, 4)), "positions": np.zeros((2, 4, 2))}, "expected obs"),
        ({"comm_range": -1.0}, "comm_range"),
        ({"dropout": 1.5, "generator": torch.Generator()}, "dropout"),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, match):
    args = {"obs": np.zeros((2, 3, 4)), "positions": np.zeros((2, 3, 2)), **kwargs}
    with pytest.raises(ValueError, match=match):
        build_sets(**args)


def test_sets_feed_the_encoder():
    from swarm_mj.comms import SetAutoencoder

    obs, positions = torch.randn(2, 4, 6), torch.rand(2, 4, 2)
    x, mask = build_sets(obs, positions, comm_range=0.5)
    z = SetAutoencoder(6, 8, 4).encode(x, mask)
    assert z.shape == (8, 8) and torch.isfinite(z).all()


def test_sets_from_the_real_env():
    """The env's batched arrays go straight in: obs [B, N, D] and agent_positions [B, N, 2]."""
    try:
        from swarm_mj import make_env

        env = make_env("discovery", num_envs=3, n_agents=4, seed=0)
    except Exception as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"real env unavailable: {exc}")
    obs, _ = env.reset(seed=0)
    positions = env.agent_positions()
    x, mask = build_sets(obs, positions, comm_range=0.5)
    want_x, want_mask = brute_force(obs, positions.astype(np.float32), 0.5)
    np.testing.assert_array_equal(x.numpy(), want_x)
    np.testing.assert_array_equal(mask.numpy(), want_mask)
