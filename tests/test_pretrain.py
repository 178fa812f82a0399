"""Reward-free pre-training: data sources, metrics, determinism, OOD detection, the CLI."""

import json

import numpy as np
import pytest
import torch
from gymnasium import spaces

from swarm_mj.comms import SetAutoencoder
from training import pretrain as pt


class FakeSwarmEnv:
    """A Discovery-like stand-in with the env's pre-training interface (no MuJoCo):
    pos(2), vel(2), an all-zero slot(2) and 12 lidar rays that see 7 fixed targets."""

    RAYS, RANGE, VMAX, TARGETS, RADIUS = 12, 0.35, 0.5, 7, 0.05

    def __init__(self, task="discovery", num_envs=4, n_agents=3, seed=0):
        self.num_envs, self.n_agents, self.seed = num_envs, n_agents, seed
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        dim = 6 + self.RAYS
        self.obs_fields = {
            "pos": slice(0, 2),
            "vel": slice(2, 4),
            "slot": slice(4, 6),
            "lidar": slice(6, dim),
        }
        low = np.r_[[-1, -1], [-self.VMAX] * 2, [0, 0], [0] * self.RAYS]
        high = np.r_[[1, 1], [self.VMAX] * 2, [0, 0], [self.RANGE] * self.RAYS]
        self.obs_bounds = (low.astype(np.float32), high.astype(np.float32))
        angles = np.arange(self.RAYS) * 2 * np.pi / self.RAYS
        self._rays = np.stack([np.cos(angles), np.sin(angles)], -1)
        self.actions_seen = []

    def reset(self, seed=None):
        rng = np.random.default_rng(self.seed if seed is None else seed)
        self._pos = rng.uniform(-1, 1, (self.num_envs, self.n_agents, 2))
        self._vel = np.zeros_like(self._pos)
        self._targets = rng.uniform(-1, 1, (self.num_envs, self.TARGETS, 2))
        return self._observe(), {}

    def step(self, actions):
        self.actions_seen.append(np.array(actions))
        self._vel = 0.8 * self._vel + 0.2 * self.VMAX * np.clip(actions, -1, 1)
        self._pos = np.clip(self._pos + 0.1 * self._vel, -1, 1)
        zeros = np.zeros((self.num_envs, self.n_agents), np.float32)
        done = np.zeros(self.num_envs, bool)
        return self._observe(), zeros, done, done, {}

    def agent_positions(self):
        return self._pos.astype(np.float32)

    def _observe(self):
        rel = self._targets[:, None] - self._pos[:, :, None]  # [B, N, T, 2]
        along = np.einsum("bntc,kc->bntk", rel, self._rays)
        miss2 = (rel**2).sum(-1)[..., None] - along**2
        hit = (miss2 <= self.RADIUS**2) & (along > 0)
        depth = along - np.sqrt(np.clip(self.RADIUS**2 - miss2, 0, None))
        lidar = np.clip(np.where(hit, depth, np.inf).min(2), 0, self.RANGE)
        slot = np.zeros(self._pos.shape)
        return np.concatenate([self._pos, self._vel, slot, lidar], -1).astype(np.float32)


def real_env_factory():
    """swarm_mj.make_env, or skip where the env cannot be built here."""
    try:
        from swarm_mj import make_env

        make_env("discovery", num_envs=1, n_agents=1, seed=0)
    except Exception as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"real env unavailable: {exc}")
    return pt.default_env_factory


# ----------------------------------------------------------------------- data sources
def test_uniform_sampler_respects_bounds_and_sizes():
    low = np.array([-1, 0, 2, 5], np.float32)
    high = np.array([1, 0.5, 2, 6], np.float32)
    x, mask = pt.uniform_sampler(low, high, [2, 5])(4000, torch.Generator().manual_seed(0))
    assert x.shape == (4000, 5, 4) and mask.shape == (4000, 5)
    assert (x >= torch.tensor(low)).all() and (x <= torch.tensor(high)).all()
    assert set(mask.sum(1).tolist()) == {2, 5}
    assert abs(float((mask.sum(1) == 2).float().mean()) - 0.5) < 0.05
    assert (x[..., 2] == 2).all()  # zero-width field stays constant
    spread = x[..., 0][mask]
    assert spread.min() < -0.95 and spread.max() > 0.95  # covers the support


def test_rollout_sampler_takes_distinct_agents_of_one_frame():
    frames = torch.arange(50 * 6, dtype=torch.float32).reshape(50, 6, 1)  # value = id
    x, mask = pt.rollout_sampler(frames, [1, 3, 6])(500, torch.Generator().manual_seed(0))
    for s in range(500):
        present = x[s, mask[s], 0].long()
        frame = present // 6
        assert (frame == frame[0]).all()  # one world, one step
        assert len(set(present.tolist())) == len(present)  # distinct agents
    assert set(mask.sum(1).tolist()) == {1, 3, 6}
    with pytest.raises(pt.PretrainError, match="agents"):
        pt.rollout_sampler(frames, [7])


def test_collect_rollouts_uses_uniform_actions_in_bounds():
    env = FakeSwarmEnv(num_envs=3, n_agents=2)
    worlds = pt.collect_rollouts(env, steps=40, seed=0)
    assert worlds.shape == (3, 41, 2, 18) and worlds.dtype == np.float32
    actions = np.stack(env.actions_seen)
    assert actions.shape == (40, 3, 2, 2)
    assert actions.min() >= -1 and actions.max() <= 1 and actions.std() > 0.5
    assert not np.array_equal(worlds[:, 0], worlds[:, -1])  # the worlds moved


def test_noise_element_replaces_exactly_one_present_element():
    x = torch.zeros(300, 4, 3)
    mask = torch.arange(4) < torch.randint(1, 5, (300, 1), generator=torch.Generator())
    noisy, _ = pt.with_noise_element(x, mask, torch.Generator().manual_seed(0))
    changed = (noisy != 0).any(-1)
    assert (changed.sum(1) == 1).all() and not (changed & ~mask).any()


def test_field_r2_handles_constant_fields():
    x = torch.randn(200, 3, 3)
    x[..., 2] = 0.0  # a field with no variance
    mask = torch.ones(200, 3, dtype=torch.bool)
    fields = {"a": slice(0, 2), "const": slice(2, 3)}
    perfect = pt.field_r2(x, x, mask, fields)
    assert perfect == {"a": 1.0, "const": 1.0}
    off = x.clone()
    off[..., 2] += 0.1
    off[..., :2] += 0.1 * torch.randn(200, 3, 2)
    r2 = pt.field_r2(off, x, mask, fields)
    assert r2["const"] == pytest.approx(1 - 0.01, abs=1e-6)  # 1 - MSE against unit variance
    assert 0.97 < r2["a"] < 0.999


# ------------------------------------------------------------------------- training
def tiny_config(tmp_path, **kwargs):
    base = dict(
        set_sizes=(1, 2, 3),
        latent=16,
        iters=30,
        batch=32,
        rollout_envs=4,
        rollout_steps=20,
        heldout_sets=64,
        eval_every=10,
        max_set_size=8,
        out=str(tmp_path / "codec.pt"),
    )
    return pt.PretrainConfig(**{**base, **kwargs})


@pytest.mark.parametrize("data", pt.DATA_SOURCES)
def test_pretrain_writes_checkpoint_and_metrics(tmp_path, data):
    config = tiny_config(tmp_path, data=data)
    model, metrics = pt.pretrain(config, env_factory=FakeSwarmEnv, progress=False)
    saved = json.loads((tmp_path / "codec.json").read_text())
    assert saved["checkpoint"] == str(tmp_path / "codec.pt")
    assert set(saved["heldout"]["r2"]) == {"pos", "vel", "slot", "lidar"}
    assert set(saved["ood"]["flag_rate"]) == {"uniform", "rollout"}
    for rates in saved["ood"]["flag_rate"].values():
        assert {"size_1", "size_3", "size_4", "size_5", "noise", "in_distribution"} <= set(rates)
    assert saved["ood"]["calibrated_on"] == data
    loaded = SetAutoencoder.load(tmp_path / "codec.pt")
    assert loaded.ood_threshold == pytest.approx(metrics["ood"]["threshold"])
    assert loaded.metadata["data"] == data and loaded.metadata["task"] == "discovery"
    assert loaded.metadata["obs_fields"]["lidar"] == [6, 18]
    assert loaded.metadata["set_sizes"] == [1, 2, 3] and loaded.metadata["seed"] == 0
    loaded.check_obs_dim(18, FakeSwarmEnv().obs_fields)
    # the policy's latent scale comes from pre-training sets, fitted beside the threshold
    assert not torch.equal(loaded.latent_std, torch.ones_like(loaded.latent_std))
    assert torch.equal(loaded.latent_mean, model.latent_mean)


def test_same_seed_same_weights_bit_for_bit(tmp_path):
    runs = []
    for name in ("a", "b", "c"):
        seed = 1 if name == "c" else 0
        config = tiny_config(tmp_path, data="rollout", seed=seed, out=str(tmp_path / f"{name}.pt"))
        model, metrics = pt.pretrain(config, env_factory=FakeSwarmEnv, progress=False)
        runs.append((model.state_dict(), metrics))
    (a, ma), (b, mb), (c, _) = runs
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert ma["heldout"] == mb["heldout"] and ma["ood"] == mb["ood"]
    assert not all(torch.equal(a[k], c[k]) for k in a)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"data": "gaussian"}, "data must be"),
        ({"set_sizes": (1, 5), "n_agents": 4}, "exceed n_agents"),
        ({"set_sizes": (40,)}, "max_set_size"),
        ({"iters": 0}, "iters"),
        ({"lr": 0.0}, "lr"),
    ],
)
def test_bad_config_is_a_clear_error(kwargs, match):
    with pytest.raises(pt.PretrainError, match=match):
        pt.PretrainConfig(**kwargs)


def test_defaults_follow_the_paper():
    config = pt.PretrainConfig()
    assert (config.latent, config.iters, config.batch, config.lr) == (72, 15000, 256, 1e-3)
    assert config.resolved_set_sizes == (1, 2, 3, 4) and config.resolved_n_agents == 4
    assert pt.PretrainConfig(set_sizes=(1, 2, 3)).probe_sizes == (4, 5)
    assert pt.PretrainConfig(set_sizes=(4,)).probe_sizes == (1, 2, 3, 5, 6)


# ------------------------------------------------------------ targets on the real env
def test_uniform_pretraining_reaches_the_targets(tmp_path):
    """The issue's bar (size accuracy >= 99.9%, R^2 >= 0.99 per field group) on a shorter
    run than the default 15000 iterations: 4 agents, uniform data, real bounds."""
    config = pt.PretrainConfig(
        set_sizes=(1, 2, 3, 4),
        iters=2500,
        rollout_envs=4,
        rollout_steps=50,
        heldout_sets=2048,
        out=str(tmp_path / "u.pt"),
    )
    _, metrics = pt.pretrain(config, env_factory=real_env_factory(), progress=False)
    heldout = metrics["heldout"]
    assert heldout["size_accuracy"] >= 0.999
    assert set(heldout["r2"]) == {"pos", "vel", "slot", "lidar"}
    assert min(heldout["r2"].values()) >= 0.99, heldout["r2"]


def test_rollout_codec_detects_out_of_distribution_sets(tmp_path):
    """A small codec pre-trained on random-policy rollout sets of 1, 2, 3 agents flags few
    in-distribution 3-sets and nearly all 4-, 5-sets and sets with a noise element."""
    config = pt.PretrainConfig(
        set_sizes=(1, 2, 3),
        latent=32,
        iters=1500,
        data="rollout",
        rollout_envs=8,
        rollout_steps=200,
        heldout_sets=2048,
        out=str(tmp_path / "r.pt"),
    )
    _, metrics = pt.pretrain(config, env_factory=real_env_factory(), progress=False)
    rates = metrics["ood"]["flag_rate"]["rollout"]
    assert rates["size_3"] <= 0.05, rates
    assert rates["size_4"] >= 0.95 and rates["size_5"] >= 0.95, rates
    assert rates["noise"] >= 0.95, rates


# ------------------------------------------------------------------------------- CLI
def test_main_runs_and_prints_a_summary(tmp_path, capsys):
    out = tmp_path / "cli.pt"
    argv = ["--set-sizes", "1,2", "--latent", "8", "--iters", "5", "--batch", "16"]
    argv += ["--rollout-envs", "2", "--rollout-steps", "5", "--heldout-sets", "16"]
    argv += ["--max-set-size", "4", "--out", str(out), "--no-progress"]
    assert pt.main(argv, env_factory=FakeSwarmEnv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["checkpoint"] == str(out) and out.exists() and out.with_suffix(".json").exists()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--set-sizes", "1,x"], "comma-separated"),
        (["--set-sizes", "0,1"], "positive"),
        (["--data", "gaussian"], "invalid choice"),
        (["--set-sizes", "1,2,3", "--n-agents", "2"], "exceed n_agents"),
        (["--iters", "0"], "iters"),
    ],
)
def test_main_bad_arguments_exit_2_without_traceback(argv, match, capsys):
    with pytest.raises(SystemExit) as exit_info:
        pt.main(argv, env_factory=FakeSwarmEnv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_main_unknown_task_exits_2(capsys):
    factory = real_env_factory()
    with pytest.raises(SystemExit) as exit_info:
        pt.main(["--task", "nope", "--iters", "1"], env_factory=factory)
    assert exit_info.value.code == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
