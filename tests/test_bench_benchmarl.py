"""The BenchMARL peer of ``bench_train --vs-benchmarl``: a tiny run returns every phase."""

import pytest

from training import bench_benchmarl


def test_available_is_a_bool_and_settings_are_checked():
    assert isinstance(bench_benchmarl.available(), bool)
    assert bench_benchmarl.resolve_settings() == bench_benchmarl.DEFAULT_SETTINGS
    with pytest.raises(ValueError, match="num_env"):
        bench_benchmarl.resolve_settings({"num_env": 4})
    with pytest.raises(ValueError, match="multiple of n_agents"):
        bench_benchmarl.resolve_settings({"minibatch_size": 6})


def test_matched_defaults():
    s = bench_benchmarl.DEFAULT_SETTINGS
    assert s["num_envs"] * s["rollout_steps"] == 12_800
    assert s["num_envs"] * s["rollout_steps"] * s["n_agents"] // s["minibatch_size"] == 32
    assert (s["num_epochs"], s["n_agents"], s["width"], s["depth"]) == (4, 4, 256, 2)
    assert (s["gamma"], s["gae_lambda"], s["clip"]) == (0.99, 0.9, 0.2)


@pytest.mark.skipif(not bench_benchmarl.available(), reason="needs .[benchmarl] and .[bench]")
def test_tiny_measure_returns_positive_phase_timings():
    # 4 envs x 10 steps, 2 epochs of 5 minibatches of 8 agent samples (2 frames); one thread
    # so that a loaded machine does not stall BenchMARL in thread contention
    tiny = {"num_envs": 4, "rollout_steps": 10, "num_epochs": 2, "minibatch_size": 32,
            "width": 32, "threads": 1}  # fmt: skip
    torch = pytest.importorskip("torch")
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    r = bench_benchmarl.measure(iterations=1, warmup=0, seed=1, settings=tiny)
    assert r["torch_threads"] == 1
    assert torch.get_num_threads() == threads  # the caller's threads and RNG are kept
    assert torch.equal(torch.get_rng_state(), rng)
    for phase in bench_benchmarl.PHASES:
        assert r[f"{phase}_s"] > 0 and r[f"{phase}_sps"] > 0
    for sub in bench_benchmarl.SUB_PHASES:
        assert f"{sub}_s" in r
    for sub in ("collection_env", "collection_policy", "training_gae", "training_epochs"):
        assert r[f"{sub}_s"] > 0
    assert r["training_gae_s"] + r["training_epochs_s"] <= r["training_s"] * 1.01 + 1e-3
    assert r["collection_env_s"] + r["collection_policy_s"] <= r["collection_s"] * 1.01 + 1e-3
    assert r["frames_per_iteration"] == 40 and r["agent_samples_per_iteration"] == 160
    assert r["minibatches_per_iteration"] == 2 * 5
    assert len(r["per_iteration"]) == 1 and (r["iterations"], r["warmup"]) == (1, 0)
    assert set(r["versions"]) >= {"benchmarl", "torchrl", "vmas", "torch"}
    assert r["settings"]["num_envs"] == 4 and r["settings"]["lr"] == 1e-3
    cfg = r["benchmarl_config"]
    assert cfg["experiment"]["on_policy_minibatch_size"] == 8  # frames of 4 agents
    assert cfg["experiment"]["loggers"] == [] and not cfg["experiment"]["evaluation"]
    assert cfg["model"]["num_cells"] == [32, 32] and cfg["task"]["n_agents"] == 4
    assert cfg["continuous_actions"] is True
    assert "collection" in bench_benchmarl.format_result(r)
