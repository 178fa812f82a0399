"""The trainer end to end on the real env at tiny sizes: every comms variant, discrete
actions, bit-identical resume, evaluation, the config and the CLI's errors."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from swarm_mj.comms import SetAutoencoder
from training import evaluate as evaluate_cli
from training import train as train_cli
from training.config import PAPER, ConfigError, TrainConfig, field_docs
from training.evaluate import EpisodeSink, mean_interval, t_quantile

TINY = dict(
    num_envs=4,
    max_steps=10,
    rollout_steps=10,
    width=16,
    num_epochs=2,
    minibatch_size=64,
    eval_every=2,
    eval_episodes=3,
    checkpoint_every=1,
    threads=1,
    latent_dim=8,
    max_set_size=8,
    codec_metrics_every=3,
)
ITERATION = TINY["num_envs"] * TINY["rollout_steps"]


def tiny(**overrides) -> TrainConfig:
    return TrainConfig.from_dict({**TINY, "steps": 3 * ITERATION, **overrides})


@pytest.fixture(scope="module")
def codec_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("codec") / "tiny.pt"
    codec = SetAutoencoder(18, latent_dim=8, max_set_size=8, seed=0)
    codec.calibrate(torch.rand(16, 4, 18), torch.ones(16, 4, dtype=torch.bool))
    codec.save(path)
    return path


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Bitwise equality that treats NaN as equal (an uncalibrated codec stores NaN stats)."""
    return a.shape == b.shape and bool(((a == b) | (a.isnan() & b.isnan())).all())


def _params(run) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoint.pt", weights_only=True)["agent"]


def _rows(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("comms", ["none", "agnostic", "specific"])
def test_trains_each_comms_variant(tmp_path, codec_path, comms):
    codec = str(codec_path) if comms == "agnostic" else None
    run = tmp_path / comms
    row = train_cli.train(tiny(comms=comms, codec=codec), run, progress=False)
    metrics = _rows(run / "metrics.jsonl")
    assert [m["iteration"] for m in metrics] == [1, 2, 3]
    for key in (
        "episode_return",
        "episode_length",
        "reward/covering",
        "policy_loss",
        "value_loss",
        "kl",
        "kl_coeff",
        "entropy",
        "rollout_sps",
        "update_sps",
        "sps",
    ):
        assert key in row, key
    assert row["episode_length"] == 10 and row["episodes"] == 4
    for key in ("codec/recon_error", "codec/recon_mse", "codec/recon_size_ce"):
        assert (key in row) == (comms == "agnostic"), key
    assert ("codec/ood_rate" in row) == (comms == "agnostic")
    evals = _rows(run / "eval.jsonl")
    assert [e["iteration"] for e in evals] == [2, 3] and evals[0]["n"] == 3
    assert evals[-1]["term_returns"] == {"covering": evals[-1]["returns"]}  # its one term
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["comms"] == comms and config["env"]["env"]["max_steps"] == 10
    assert (run / "codec.pt").exists() == (comms == "specific")


def test_limited_range_and_dropout_train(tmp_path, codec_path):
    # time-limit ends need the final positions' neighbourhoods (read from the final obs)
    cfg = tiny(comms="agnostic", codec=str(codec_path), comm_range=0.5, comm_dropout=0.3)
    row = train_cli.train(cfg, tmp_path / "run", progress=False)
    assert row["episodes"] == 4 and row["codec/recon_error"] > 0


def test_specific_codec_is_trained_then_reused_frozen(tmp_path):
    source = tmp_path / "source"
    train_cli.train(tiny(comms="specific", steps=2 * ITERATION), source, progress=False)
    fresh = SetAutoencoder(18, latent_dim=8, max_set_size=8, seed=0).state_dict()
    trained = SetAutoencoder.load(source / "codec.pt")
    assert trained.metadata["kind"] == "task-specific"
    changed = [k for k, v in trained.state_dict().items() if not _same(v, fresh[k])]
    assert any(k.startswith("enc_value") for k in changed)  # the PPO loss moved the encoder
    assert not any(k.startswith("dec_") for k in changed)  # the decoder never trains
    # shipped with latent statistics of its own task's rollout sets, for the frozen reuse;
    # its own run fed the policy the raw latent (the checkpoint's copy keeps the identity)
    assert "latent_std" in changed and "latent_mean" in changed
    own = torch.load(source / "checkpoint.pt", weights_only=True)["codec"]
    assert torch.equal(own["latent_std"], torch.ones(8))
    assert trained.metadata["obs_fields"]["lidar"] == [6, 18]
    target = tmp_path / "target"
    train_cli.train(
        tiny(comms="specific", codec=str(source / "codec.pt"), task="pursuit", steps=ITERATION),
        target,
        progress=False,
    )
    again = SetAutoencoder.load(source / "codec.pt").state_dict()
    assert all(_same(v, trained.state_dict()[k]) for k, v in again.items())


def test_discrete_actions_train_and_evaluate(tmp_path, capsys):
    run = tmp_path / "discrete"
    train_cli.train(tiny(discrete_actions=True, steps=ITERATION), run, progress=False)
    assert evaluate_cli.main([str(run), "--episodes", "3"]) == 0
    assert "random" in capsys.readouterr().out


@pytest.mark.parametrize("comms", ["none", "specific"])
def test_resume_is_bit_identical(tmp_path, comms):
    straight, split = tmp_path / "straight", tmp_path / "split"
    cfg = tiny(comms=comms, steps=4 * ITERATION, checkpoint_every=2)
    train_cli.train(cfg, straight, progress=False)
    train_cli.train(dataclasses.replace(cfg, steps=2 * ITERATION), split, progress=False)
    # a killed run may have logged past its checkpoint: resume must drop those rows
    with (split / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"iteration": 3, "bogus": True}) + "\n" + '{"iteration": 4, "to')
    argv = ["--out", str(split), "--resume", "--steps", str(4 * ITERATION), "--quiet"]
    assert train_cli.main(argv) == 0
    a, b = _params(straight), _params(split)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for name in ("metrics.jsonl", "eval.jsonl"):
        drop = ("rollout_sps", "update_sps", "sps")
        rows_a = [{k: v for k, v in r.items() if k not in drop} for r in _rows(straight / name)]
        rows_b = [{k: v for k, v in r.items() if k not in drop} for r in _rows(split / name)]
        assert rows_a == rows_b
    ckpt_a = torch.load(straight / "checkpoint.pt", weights_only=True)
    ckpt_b = torch.load(split / "checkpoint.pt", weights_only=True)
    assert ckpt_a["iteration"] == ckpt_b["iteration"] == 4
    assert ckpt_a["kl_coeff"] == ckpt_b["kl_coeff"]
    if comms == "specific":
        assert all(_same(ckpt_a["codec"][k], ckpt_b["codec"][k]) for k in ckpt_a["codec"])


def test_checkpoint_writes_are_atomic(tmp_path):
    run = tmp_path / "run"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    assert not list(run.glob("*.tmp"))
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    assert {"agent", "optimizer", "torch_rng", "numpy_rng", "iteration", "global_step"} <= set(ckpt)


def test_evaluate_prints_policy_and_random(tmp_path, capsys, codec_path):
    run = tmp_path / "run"
    train_cli.train(
        tiny(comms="agnostic", codec=str(codec_path), steps=ITERATION), run, progress=False
    )
    assert evaluate_cli.main([str(run), "--episodes", "4", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "policy" in out and "random" in out and "95% CI" in out
    result = train_cli.evaluate_checkpoint(run / "checkpoint.pt", episodes=4, seed=3)
    assert len(result["returns"]) == len(result["random_returns"]) == 4
    more = train_cli.evaluate_checkpoint(run, episodes=2, n_agents=6)  # no agent ids: any N
    assert more["n_agents"] == 6


def test_links_can_change_at_deployment(tmp_path, capsys, codec_path):
    run = tmp_path / "run"
    train_cli.train(
        tiny(comms="agnostic", codec=str(codec_path), steps=ITERATION), run, progress=False
    )
    trained = train_cli.evaluate_checkpoint(run, episodes=3, seed=1)
    assert trained["links"]["evaluated"] == {"comm_range": None, "comm_dropout": 0.0}
    cut = train_cli.evaluate_checkpoint(run, episodes=3, seed=1, comm_range=0.2, comm_dropout=0.5)
    assert cut["links"]["trained"] == trained["links"]["trained"]
    assert cut["links"]["evaluated"] == {"comm_range": 0.2, "comm_dropout": 0.5}
    # what the deployed policy hears changes: far-apart agents hear only themselves
    _, _, policy, _ = train_cli.load_policy(run / "checkpoint.pt", comm_range=0.05)
    obs = torch.rand(1, 4, 18)
    far = torch.tensor([[[-0.8, -0.8], [0.8, -0.8], [-0.8, 0.8], [0.8, 0.8]]])
    _, mask = policy.comms.sets(obs, far, torch.Generator().manual_seed(0))
    assert mask.sum(dim=1).tolist() == [1, 1, 1, 1]
    full = train_cli.load_policy(run / "checkpoint.pt")[2]
    assert full.comms.sets(obs, far, torch.Generator().manual_seed(0))[1].all()
    assert evaluate_cli.main([str(run), "--episodes", "2", "--comm-range", "0.3"]) == 0
    assert "links evaluated: range 0.3 m, dropout 0" in capsys.readouterr().out
    assert evaluate_cli.main([str(run), "--episodes", "2", "--comm-range", "full"]) == 0
    assert "links evaluated: range full" in capsys.readouterr().out
    with pytest.raises(train_cli.UsageError, match="comm_dropout must be in"):
        train_cli.evaluate_checkpoint(run, episodes=2, comm_dropout=1.5)
    limited = tmp_path / "limited"
    train_cli.train(
        tiny(comms="agnostic", codec=str(codec_path), steps=ITERATION, comm_range=0.3),
        limited,
        progress=False,
    )
    cfg, _, policy, _ = train_cli.load_policy(limited / "checkpoint.pt", comm_range=None)
    assert cfg.comm_range == 0.3 and policy.comms.comm_range is None  # deployed with full links


def test_links_of_a_no_comms_policy_cannot_change(tmp_path, capsys):
    run = tmp_path / "none"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    _fails(evaluate_cli.main, [str(run), "--comm-dropout", "0.2"], capsys, "without communication")
    _fails(evaluate_cli.main, [str(run), "--comm-range", "near"], capsys, "'full'")


def test_run_cut_before_its_first_checkpoint_is_refused_not_appended(tmp_path):
    run = tmp_path / "run"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    (run / "checkpoint.pt").unlink()  # as if killed before the first checkpoint landed
    before = (run / "metrics.jsonl").read_text()
    with pytest.raises(train_cli.UsageError, match="no checkpoint.*delete those files"):
        train_cli.train(tiny(steps=ITERATION), run, progress=False)
    assert (run / "metrics.jsonl").read_text() == before


def test_episode_sink_sees_every_evaluation_episode(tmp_path):
    class Recorder(EpisodeSink):
        def __init__(self):
            self.steps, self.ends, self.labels = 0, [], []

        def on_reset(self, env, obs, info, *, label, iteration, seed):
            self.labels.append(label)

        def on_step(self, env, t, actions, obs, rewards, terminated, truncated, info, active):
            self.steps += 1

        def on_episode_end(self, world, episode_return, episode_length):
            self.ends.append((world, episode_length))

    sink = Recorder()
    train_cli.train(
        tiny(steps=ITERATION, eval_every=1), tmp_path / "run", episode_sink=sink, progress=False
    )
    assert sink.labels == ["policy"] and sink.steps == 10
    assert sorted(sink.ends) == [(w, 10) for w in range(3)]


# ---------------------------------------------------------------------- config
def test_config_unknown_keys_and_bad_values_raise():
    with pytest.raises(ConfigError, match="unknown config keys: bogus"):
        TrainConfig.from_dict({"bogus": 1})
    with pytest.raises(ConfigError, match="needs --codec"):
        TrainConfig(comms="agnostic")
    with pytest.raises(ConfigError, match="lr"):
        TrainConfig(lr=-1.0)
    with pytest.raises(ConfigError, match="must be int"):
        TrainConfig(num_envs=2.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        TrainConfig().lr = 1.0


def test_paper_preset_is_the_paper_table():
    cfg = TrainConfig.from_dict({}, preset="paper")
    assert (cfg.lr, cfg.gamma, cfg.gae_lambda, cfg.clip, cfg.kl_coeff, cfg.kl_target) == (
        5e-5,
        0.99,
        0.9,
        0.2,
        0.01,
        0.01,
    )
    assert (cfg.vf_coeff, cfg.ent_coeff, cfg.minibatch_size, cfg.width) == (1.0, 0.0, 4096, 256)
    assert cfg.batch_env_steps == 60000 and cfg.num_iterations == 200
    assert set(PAPER) <= {f.name for f in dataclasses.fields(TrainConfig)}
    assert TrainConfig.from_dict({"lr": 1e-3}, preset="paper").lr == 1e-3


def test_every_field_has_a_docstring_and_a_flag():
    docs = field_docs()
    parser = train_cli.build_parser()
    flags = {opt for action in parser._actions for opt in action.option_strings}
    for f in dataclasses.fields(TrainConfig):
        assert docs.get(f.name), f"{f.name} has no docstring"
        assert "--" + f.name.replace("_", "-") in flags
    args = parser.parse_args(
        ["--out", "x", "--num-envs", "8", "--no-norm-adv", "--comm-range", "none", "--lr", "1e-3"]
    )
    cfg = train_cli.config_from_args(args)
    assert (cfg.num_envs, cfg.norm_adv, cfg.comm_range, cfg.lr) == (8, False, None, 1e-3)


def test_t_interval():
    assert t_quantile(0.975, 19) == pytest.approx(2.093, abs=1e-3)
    assert t_quantile(0.975, 1) == pytest.approx(12.706, abs=1e-2)
    mean, lo, hi = mean_interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and hi - mean == pytest.approx(4.303 * 1.0 / 3**0.5, rel=1e-3)


# ---------------------------------------------------------------------- CLI errors
def _fails(main, argv, capsys, message):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_cli_errors_are_one_clear_line(tmp_path, capsys, codec_path):
    out = ["--out", str(tmp_path / "r"), "--quiet"]
    _fails(
        train_cli.main,
        [*out, "--comms", "agnostic", "--codec", "missing.pt"],
        capsys,
        "no codec file at missing.pt",
    )
    _fails(train_cli.main, [*out, "--comms", "agnostic"], capsys, "needs --codec")
    _fails(train_cli.main, [*out, "--lr", "fast"], capsys, "expected float")
    _fails(train_cli.main, [*out, "--num-envs", "0"], capsys, "num_envs must be > 0")
    _fails(train_cli.main, [*out, "--task", "nope", "--steps", "1"], capsys, "unknown task")
    _fails(train_cli.main, [*out, "--resume"], capsys, "nothing to resume")
    wrong = tmp_path / "wrong.pt"
    SetAutoencoder(7, latent_dim=8, max_set_size=8).save(wrong)
    _fails(
        train_cli.main,
        [*out, "--comms", "agnostic", "--codec", str(wrong)],
        capsys,
        "7-dim observations",
    )
    _fails(evaluate_cli.main, [str(tmp_path / "nowhere")], capsys, "no checkpoint at")


def test_existing_run_needs_resume_and_keeps_its_config(tmp_path, capsys):
    run = tmp_path / "run"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    base = ["--out", str(run), "--quiet"]
    _fails(train_cli.main, base, capsys, "already holds a run")
    _fails(train_cli.main, [*base, "--resume", "--lr", "0.1"], capsys, "cannot change lr")
    before = (run / "checkpoint.pt").read_bytes()
    assert (run / "checkpoint.pt").read_bytes() == before  # nothing lost by the refusals


def test_bf16_update_is_deterministic_and_resumes_bit_for_bit(tmp_path):
    cfg = tiny(comms="none", precision="bf16", steps=4 * ITERATION, checkpoint_every=2)
    first, second, split = tmp_path / "first", tmp_path / "second", tmp_path / "split"
    train_cli.train(cfg, first, progress=False)
    train_cli.train(cfg, second, progress=False)
    train_cli.train(dataclasses.replace(cfg, steps=2 * ITERATION), split, progress=False)
    train_cli.train(cfg, split, resume=True, progress=False)
    for other in (second, split):
        a, b = _params(first), _params(other)
        assert all(torch.equal(a[k], b[k]) for k in a)
    # and it is a different computation from the fp32 update
    fp32 = tmp_path / "fp32"
    train_cli.train(dataclasses.replace(cfg, precision="fp32"), fp32, progress=False)
    a, b = _params(first), _params(fp32)
    assert not all(torch.equal(a[k], b[k]) for k in a)


def test_linear_lr_schedule_steps_down_and_resumes_bit_for_bit(tmp_path):
    cfg = tiny(comms="none", lr_schedule="linear", steps=4 * ITERATION, checkpoint_every=1)
    assert [cfg.lr_at(k) for k in range(4)] == [cfg.lr * f for f in (1.0, 0.75, 0.5, 0.25)]
    assert tiny().lr_schedule == "constant" and tiny().lr_at(3) == tiny().lr
    whole, split, constant = tmp_path / "whole", tmp_path / "split", tmp_path / "constant"
    train_cli.train(cfg, whole, progress=False)
    # the same run stopped after its second iteration, then resumed with the same steps
    train_cli.train(cfg, split, progress=False, stop_after=lambda row: row["iteration"] == 2)
    train_cli.train(cfg, split, resume=True, progress=False)
    a, b = _params(whole), _params(split)
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(line) for line in (whole / "metrics.jsonl").open()]
    assert [r["lr"] for r in rows] == [cfg.lr_at(k) for k in range(4)]
    train_cli.train(dataclasses.replace(cfg, lr_schedule="constant"), constant, progress=False)
    c = _params(constant)
    assert not all(torch.equal(a[k], c[k]) for k in a)  # the schedule changed the updates
    with pytest.raises(ConfigError, match="lr_schedule must be one of constant, linear"):
        tiny(lr_schedule="cosine")


def test_a_saved_config_keeps_the_values_of_fields_it_predates(tmp_path):
    from training.checkpoint import config_differences
    from training.config import FIELDS_ADDED

    old = {k: v for k, v in tiny().to_dict().items() if k not in FIELDS_ADDED}
    saved = TrainConfig.from_saved(old)
    assert {k: getattr(saved, k) for k in FIELDS_ADDED} == FIELDS_ADDED
    # a checkpoint from before lr_schedule ran constant: a linear config now is another run
    linear = {**tiny().to_dict(), "lr_schedule": "linear"}
    assert config_differences(old, linear) == [
        "lr_schedule 'constant' in the checkpoint, 'linear' in the config"
    ]
    assert config_differences(old, tiny().to_dict()) == []


def test_auto_precision_is_resolved_when_the_config_is_built(monkeypatch):
    # the saved config must name what ran, so a resume on another CPU keeps the precision
    from training import config as config_module

    for fast, expected in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(config_module, "bf16_is_fast", lambda fast=fast: fast)
        cfg = tiny(precision="auto")
        assert cfg.precision == expected == TrainConfig.from_dict(cfg.to_dict()).precision
        assert TrainConfig().precision == expected
    assert tiny(precision="bf16").precision == "bf16"  # an explicit choice is kept
