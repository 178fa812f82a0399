"""The PISA set autoencoder: invariances, masks, save/load, OOD bookkeeping."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_mj.comms import SetAutoencoder

OBS_DIM, LATENT, MAX_N = 5, 16, 8
TOL = {"rtol": 1e-5, "atol": 1e-5}


def make_model(**kwargs) -> SetAutoencoder:
    model = SetAutoencoder(OBS_DIM, LATENT, MAX_N, seed=3, **kwargs)
    samples = torch.randn(1000, OBS_DIM, generator=torch.Generator().manual_seed(1))
    model.fit_normalisation(samples * torch.tensor([1.0, 2.0, 0.5, 3.0, 1.0]) + 0.7)
    return model.eval()


MODEL = make_model()

finite = st.floats(-10, 10, allow_nan=False, width=32)
element = st.lists(finite, min_size=OBS_DIM, max_size=OBS_DIM)
a_set = st.lists(element, min_size=1, max_size=MAX_N)


def padded(sets: list[list[list[float]]], n_slots: int | None = None, fill: float = 0.0):
    """Stack sets into x [B, N, D] and mask [B, N], padding with ``fill``."""
    n_slots = n_slots or max(len(s) for s in sets)
    x = torch.full((len(sets), n_slots, OBS_DIM), fill)
    mask = torch.zeros(len(sets), n_slots, dtype=torch.bool)
    for b, s in enumerate(sets):
        x[b, : len(s)] = torch.tensor(s)
        mask[b, : len(s)] = True
    return x, mask


@settings(max_examples=60, deadline=None)
@given(elements=a_set, data=st.data())
def test_encode_is_permutation_invariant(elements, data):
    x, mask = padded([elements], MAX_N)
    order = torch.tensor(data.draw(st.permutations(range(MAX_N))))  # padding moves too
    z = MODEL.encode(x, mask)
    z_perm = MODEL.encode(x[:, order], mask[:, order])
    torch.testing.assert_close(z_perm, z, **TOL)


@settings(max_examples=60, deadline=None)
@given(target=a_set, others=st.lists(a_set, min_size=1, max_size=6), data=st.data())
def test_latent_alone_equals_latent_in_any_batch(target, others, data):
    where = data.draw(st.integers(0, len(others)))
    batch = others[:where] + [target] + others[where:]
    alone = MODEL.encode(*padded([target]))
    together = MODEL.encode(*padded(batch, MAX_N))[where : where + 1]
    torch.testing.assert_close(together, alone, **TOL)


@settings(max_examples=40, deadline=None)
@given(
    elements=a_set,
    fill=st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 123.0]),
    data=st.data(),
)
def test_padding_values_never_change_the_latent(elements, fill, data):
    x, mask = padded([elements], MAX_N)
    scattered = torch.tensor(data.draw(st.permutations(range(MAX_N))))
    x, mask = x[:, scattered], mask[:, scattered]  # padding between present elements
    poisoned = torch.where(mask.unsqueeze(-1), x, fill)
    assert torch.equal(MODEL.encode(poisoned, mask), MODEL.encode(x, mask))
    assert torch.isfinite(MODEL.reconstruction_error(poisoned, mask)).all()


def test_nan_padding_gives_finite_gradients():
    model = make_model()
    x = torch.randn(4, MAX_N, OBS_DIM)
    mask = torch.arange(MAX_N) < torch.tensor([[1], [3], [5], [8]])
    x = torch.where(mask.unsqueeze(-1), x, math.nan)
    model.train()
    model.reconstruction_error(x, mask).mean().backward()
    for name, p in model.named_parameters():
        if p.requires_grad:
            assert p.grad is not None and torch.isfinite(p.grad).all(), name


@pytest.mark.parametrize("n", range(1, MAX_N + 1))
def test_every_set_size_encodes_and_decodes(n):
    x = torch.randn(3, n, OBS_DIM)
    mask = torch.ones(3, n, dtype=torch.bool)
    z = MODEL.encode(x, mask)
    assert z.shape == (3, LATENT) and torch.isfinite(z).all()
    x_hat, size = MODEL.decode(z)
    assert x_hat.shape == (3, MAX_N, OBS_DIM) and size.shape == (3,)
    assert size.dtype == torch.long and ((size >= 0) & (size <= MAX_N)).all()
    error = MODEL.reconstruction_error(x, mask)
    assert error.shape == (3,) and torch.isfinite(error).all()


def test_sets_are_sorted_by_rank_within_their_own_set():
    """The error compares decoded element i with the input element of rank i of that set."""
    x = torch.randn(6, MAX_N, OBS_DIM)
    mask = torch.rand(6, MAX_N, generator=torch.Generator().manual_seed(0)) < 0.6
    mask[:, 0] = True
    parts = MODEL.reconstruction_parts(x, mask)
    xs, ms = parts["x_sorted"], parts["mask_sorted"]
    rank = (xs * MODEL.rank.weight[0]).sum(-1)
    for b in range(6):
        n = int(mask[b].sum())
        assert ms[b, :n].all() and not ms[b, n:].any()  # padding last
        assert (rank[b, 1:n] >= rank[b, : n - 1]).all()  # ascending rank
        own = MODEL.normalise(x[b, mask[b]])
        # the sorted rows are exactly this set's own elements
        assert torch.allclose(xs[b, :n].sum(0), own.sum(0), atol=1e-5)
        torch.testing.assert_close(
            xs[b, :n][torch.argsort(xs[b, :n, 0])], own[torch.argsort(own[:, 0])]
        )
        # error = mean squared error over present elements + size cross-entropy
        mse = ((parts["x_hat_sorted"][b, :n] - xs[b, :n]) ** 2).mean()
        torch.testing.assert_close(parts["mse"][b], mse)
    torch.testing.assert_close(parts["error"], parts["mse"] + parts["size_ce"])


def test_decode_returns_raw_units():
    model = make_model()
    z = torch.randn(2, LATENT)
    x_hat, _ = model.decode(z)
    normalised, _ = model._decode_normalised(z, MAX_N)
    torch.testing.assert_close(x_hat, normalised * model.obs_std + model.obs_mean)


def test_constant_fields_are_normalised_with_unit_std():
    model = SetAutoencoder(3, 8, 4)
    samples = torch.stack([torch.randn(50), torch.zeros(50), torch.full((50,), 2.0)], 1)
    model.fit_normalisation(samples)
    assert model.obs_std[1] == 1.0 and model.obs_std[2] == 1.0
    assert model.obs_mean[2] == 2.0


def test_bad_shapes_are_clear_errors():
    with pytest.raises(ValueError, match="max_set_size"):
        MODEL.encode(torch.zeros(1, MAX_N + 1, OBS_DIM), torch.ones(1, MAX_N + 1, dtype=bool))
    with pytest.raises(ValueError, match="expected x"):
        MODEL.encode(torch.zeros(1, 2, OBS_DIM + 1), torch.ones(1, 2, dtype=bool))


def test_same_seed_same_weights_and_global_rng_untouched():
    state = torch.get_rng_state()
    a, b = SetAutoencoder(OBS_DIM, seed=5), SetAutoencoder(OBS_DIM, seed=5)
    c = SetAutoencoder(OBS_DIM, seed=6)
    assert torch.equal(torch.get_rng_state(), state)
    for (name, pa), pb, pc in zip(
        a.named_parameters(), b.parameters(), c.parameters(), strict=True
    ):
        assert torch.equal(pa, pb), name
        if name.endswith("weight") and "norm" not in name and pa.ndim == 2:
            assert not torch.equal(pa, pc), name


def test_rank_is_frozen_by_default_and_trainable_on_request():
    assert not any(p.requires_grad for p in make_model().rank.parameters())
    model = make_model(rank_grad=True)
    model.train()
    x = torch.randn(4, 3, OBS_DIM)
    mask = torch.ones(4, 3, dtype=torch.bool)
    z_plain = MODEL.encode(x, mask)
    torch.testing.assert_close(model.encode(x, mask), z_plain)  # forward unchanged
    model.reconstruction_error(x, mask).mean().backward()
    assert model.rank.weight.grad is not None and model.rank.weight.grad.abs().sum() > 0


def test_ood_threshold_needs_calibration():
    model = make_model()
    x = torch.randn(64, 3, OBS_DIM)
    mask = torch.ones(64, 3, dtype=torch.bool)
    assert model.ood_threshold is None
    with pytest.raises(RuntimeError, match="calibrate"):
        model.is_ood(x, mask)
    mean, std = model.calibrate(x, mask)
    error = model.reconstruction_error(x, mask).detach()
    assert mean == pytest.approx(float(error.mean()), rel=1e-5)
    assert model.ood_threshold == pytest.approx(mean + 3 * std, rel=1e-5)
    flagged = model.is_ood(x, mask)
    assert flagged.dtype == torch.bool and torch.equal(flagged, error > model.ood_threshold)


def test_save_load_round_trip(tmp_path):
    model = make_model()
    x = torch.randn(32, 4, OBS_DIM)
    mask = torch.rand(32, 4) < 0.7
    mask[:, 0] = True
    model.calibrate(x, mask)
    meta = {"task": "discovery", "obs_fields": {"a": slice(0, 2), "b": slice(2, 5)}, "seed": 3}
    path = model.save(tmp_path / "sub" / "codec.pt", metadata=meta)
    loaded = SetAutoencoder.load(path)
    assert loaded.config == model.config
    assert loaded.metadata["task"] == "discovery"
    assert loaded.metadata["obs_fields"] == {"a": [0, 2], "b": [2, 5]}
    assert loaded.ood_threshold == model.ood_threshold
    assert torch.equal(loaded.obs_mean, model.obs_mean) and torch.equal(
        loaded.obs_std, model.obs_std
    )
    assert torch.equal(loaded.encode(x, mask), model.encode(x, mask))
    assert torch.equal(loaded.is_ood(x, mask), model.is_ood(x, mask))
    assert not (tmp_path / "sub" / "codec.pt.tmp").exists()
    loaded.check_obs_dim(OBS_DIM, {"a": slice(0, 2), "b": slice(2, 5)})
    with pytest.raises(ValueError, match=r"codec\.pt.*5-dim.*18"):
        loaded.check_obs_dim(18)
    with pytest.raises(ValueError, match="layout"):
        loaded.check_obs_dim(OBS_DIM, {"a": slice(0, 3), "b": slice(3, 5)})


def test_load_missing_file_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.pt.*swarm-mj pretrain"):
        SetAutoencoder.load(tmp_path / "nope.pt")


@pytest.mark.parametrize("damage", ["garbage", "truncated", "foreign"])
def test_load_corrupt_file_is_one_clear_error(tmp_path, damage):
    path = tmp_path / "codec.pt"
    make_model().save(path)
    if damage == "garbage":
        path.write_bytes(b"not a checkpoint at all")
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    else:
        torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match=r"codec\.pt is not a readable PISA checkpoint"):
        SetAutoencoder.load(path)


def test_latent_standardisation_is_fitted_saved_and_optional(tmp_path):
    model = make_model()
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(256, 4, OBS_DIM, generator=gen)
    mask = torch.rand(256, 4, generator=gen) < 0.7
    mask[:, 0] = True
    raw = model.encode(x, mask)
    assert torch.equal(model.encode(x, mask, standardise=True), raw)  # identity until fitted
    model.fit_latent_normalisation(x, mask)
    z = model.encode(x, mask, standardise=True)
    torch.testing.assert_close(z.mean(dim=0), torch.zeros(LATENT), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(dim=0), torch.ones(LATENT), atol=1e-4, rtol=0)
    assert torch.equal(model.encode(x, mask), raw)  # the raw latent (the decoder's) is unchanged
    loaded = SetAutoencoder.load(model.save(tmp_path / "codec.pt"))
    assert torch.equal(loaded.encode(x, mask, standardise=True), z)
    with pytest.raises(ValueError, match="fit_latent_normalisation"):
        model.fit_latent_normalisation(x[:1], mask[:1])


def test_codec_saved_before_latent_standardisation_loads_with_identity(tmp_path):
    model = make_model()
    path = model.save(tmp_path / "old.pt")
    payload = torch.load(path, weights_only=True)
    for name in ("latent_mean", "latent_std"):
        del payload["state_dict"][name]
    torch.save(payload, path)
    loaded = SetAutoencoder.load(path)
    x, mask = torch.randn(8, 3, OBS_DIM), torch.ones(8, 3, dtype=torch.bool)
    assert torch.equal(loaded.encode(x, mask, standardise=True), model.encode(x, mask))
    # the same for a state dict inside a training checkpoint (a task-specific encoder)
    fresh = SetAutoencoder(OBS_DIM, LATENT, MAX_N, seed=9)
    fresh.load_state_dict(payload["state_dict"])
    assert torch.equal(fresh.encode(x, mask, standardise=True), model.encode(x, mask))
