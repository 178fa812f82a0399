"""The Warp backend (``make_env(..., backend="warp")``) on Warp's CPU device.

Without the ``warp`` extra every test that steps a Warp env skips (``needs_warp``); the
error tests run everywhere. The first run on a machine compiles MuJoCo Warp's kernels (a
few minutes on two cores, once: they are kept in ``swarm_mj.warp_sim.kernel_cache_dir()``).

Agreement tolerance (``TOLERANCE``, metres of robot position over ``HORIZON`` control steps
of random actions): the C engine steps in float64, MuJoCo Warp in float32, whose rounding
(about 6e-8 of a 1 m coordinate per operation) contacts and the solver amplify. Measured
(docs/warp.md, ``python -m swarm_mj.warp_bench --agreement``): disc robots within 7e-6 m;
square robots mostly within 4e-6 m, but a box-box contact that opens one substep apart can
set a world a few millimetres off (4.1e-3 m, pursuit, one of 8 worlds); wheeled robots
(diffdrive) drift by 1-3 cm, stick-slip at the wheels amplifying the same rounding. The
test allows 1e-4 m (disc), 1e-2 m (square) and 5e-2 m (diffdrive).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from helpers import random_actions

import swarm_mj
from swarm_mj import warp_sim
from swarm_mj.errors import ConfigError
from swarm_mj.robots import builtin_robots
from swarm_mj.sim import BatchSim
from swarm_mj.tasks import TASKS

HAVE_WARP = all(importlib.util.find_spec(m) for m in ("warp", "mujoco_warp"))
needs_warp = pytest.mark.skipif(
    not HAVE_WARP, reason="the warp extra is not installed (pip install -e '.[warp]')"
)
TASK_NAMES = sorted(TASKS)
ROBOTS = builtin_robots()
HORIZON = 40
"""Control steps (4 s simulated: control_dt 0.1 s) of the agreement tests."""
TOLERANCE = {"disc": 1e-4, "square": 1e-2, "diffdrive": 5e-2}
"""Metres: the largest robot-position gap allowed between the backends (module docstring)."""


CONTACT_AGREEMENT = {"disc": 0.95, "square": 0.95, "diffdrive": 0.8}
"""The share of (world, step) pairs whose contact counts are equal on both backends: a
contact can open or close one substep apart at float32's rounding (measured: 97.5-100% for
disc and square, 87-97% for diffdrive)."""


def _tolerance(robot: str) -> float:
    return TOLERANCE[robot]


AGREEMENT_CASES = [
    pytest.param(task, robot, marks=[pytest.mark.slow] if robot == "diffdrive" else [])
    for task in TASK_NAMES
    for robot in ROBOTS
]
"""Every task and robot; the wheeled robot's (longer steps: many wheel contacts) are slow."""


# --- everywhere: the errors a user can act on ---------------------------------------------
def test_missing_extra_names_the_install_and_the_pins(monkeypatch):
    monkeypatch.setattr(warp_sim, "_version", lambda p: None if p != "mujoco" else "4.2.0")
    with pytest.raises(warp_sim.WarpBackendError) as err:
        swarm_mj.make_env("discovery", num_envs=1, backend="warp")
    message = str(err.value)
    assert "pip install 'swarm-mj[warp]'" in message
    assert "mujoco-warp==4.2.0" in message and "warp-lang==1.20.1" in message


def test_version_skew_names_both_versions_and_the_pin(monkeypatch):
    versions = {"mujoco": "4.2.0", "mujoco-warp": "4.0.0", "warp-lang": "1.20.1"}
    monkeypatch.setattr(warp_sim, "_version", versions.get)
    with pytest.raises(
        warp_sim.WarpBackendError, match=r"mujoco is 4\.2\.0 and mujoco-warp 4\.0\.0"
    ):
        warp_sim.check_versions()


def test_backend_and_device_are_checked():
    with pytest.raises(ConfigError, match="backend = 'jax'"):
        swarm_mj.make_env("discovery", backend="jax")
    with pytest.raises(ConfigError, match="needs backend='warp'"):
        swarm_mj.make_env("discovery", device="cuda")


@needs_warp
def test_cuda_without_a_gpu_is_one_error_naming_the_devices_there(capfd):
    from swarm_mj.warp_sim import WarpBackendError, load_warp

    wp, _ = load_warp()
    if wp.is_cuda_available():
        pytest.skip("this machine has a GPU")
    capfd.readouterr()
    with pytest.raises(WarpBackendError, match="Warp finds no NVIDIA GPU and driver; devices: cpu"):
        swarm_mj.make_env("discovery", num_envs=2, backend="warp", device="cuda")
    assert "CUDA error" not in capfd.readouterr().err  # not Warp's driver errors first


def test_the_c_backend_stays_the_default():
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0)
    assert env.config.backend == "c" and type(env.sim) is BatchSim
    assert env.config_dict()["env"]["backend"] == "c"


def test_kernel_cache_is_a_user_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("SWARM_MJ_WARP_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert warp_sim.kernel_cache_dir() == tmp_path / "swarm-mj" / "warp"
    monkeypatch.setenv("SWARM_MJ_WARP_CACHE", str(tmp_path / "mine"))
    assert warp_sim.kernel_cache_dir() == tmp_path / "mine"


# --- with the extra: the env contract and agreement with the C engine ---------------------
@needs_warp
@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_contract_on_warp(task, robot):
    """test_env_contract's shapes/dtypes/spaces/finite check, on the Warp backend."""
    env = swarm_mj.make_env(task, num_envs=3, seed=0, max_steps=20, robot=robot, backend="warp")
    assert np.shares_memory(env.sim.qpos, env.sim.data.qpos.numpy())  # views, not copies
    obs, _ = env.reset()
    d = env.obs_dim
    assert obs.shape == (3, 4, d) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(45):  # crosses two episode ends
        previous = obs
        obs, rew, term, trunc, info = env.step(random_actions(env, rng))
        assert obs is not previous and not np.shares_memory(obs, previous)
        assert not info["diverged"].any()
        assert obs.shape == (3, 4, d) and obs.dtype == np.float32
        assert rew.shape == (3, 4) and rew.dtype == np.float32
        assert term.shape == (3,) and trunc.shape == (3,) and term.dtype == bool
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        for agent_obs in obs.reshape(-1, d):
            assert env.observation_space.contains(agent_obs)
        assert (rew == rew[:, :1]).all()
        total = sum(info["reward_terms"].values())
        np.testing.assert_allclose(rew[:, 0], total, rtol=1e-6, atol=1e-6)
        assert info["final_obs"].shape == obs.shape
    assert (env._step < 20).all() and info["episode_length"].max() <= 20


def _pair(task, robot, num_envs=4, **kw):
    c = swarm_mj.make_env(task, num_envs=num_envs, seed=3, robot=robot, max_steps=500, **kw)
    w = swarm_mj.make_env(
        task, num_envs=num_envs, seed=3, robot=robot, max_steps=500, backend="warp", **kw
    )
    return c, w


@needs_warp
@pytest.mark.parametrize(("task", "robot"), AGREEMENT_CASES)
def test_trajectories_agree_and_contacts_match(task, robot):
    c, w = _pair(task, robot)
    obs_c, _ = c.reset()
    obs_w, _ = w.reset()
    np.testing.assert_allclose(obs_w, obs_c, atol=1e-6)  # the same spawn, in float32
    rng = np.random.default_rng(5)
    same_contacts = total = 0
    for _ in range(HORIZON):
        actions = random_actions(c, rng)
        c.step(actions)
        w.step(actions)
        gap = np.abs(w.agent_positions() - c.agent_positions()).max()
        assert gap < _tolerance(robot), gap
        same_contacts += int((w.sim.contact_counts() == c.sim.batch.bind("ncon")).sum())
        total += c.num_envs
    assert same_contacts >= CONTACT_AGREEMENT[robot] * total, (same_contacts, total)


@needs_warp
@pytest.mark.parametrize("robot", ["disc", "square"])
def test_a_c_state_restored_into_warp_steps_to_the_c_trajectory(robot):
    c, w = _pair("pursuit", robot)
    c.reset()
    w.reset(seed=99)  # another start: the restored state must replace it
    rng = np.random.default_rng(1)
    for _ in range(10):
        c.step(random_actions(c, rng))
    w.set_state(c.get_state())
    np.testing.assert_array_equal(w.sim.physics, c.sim.physics.astype(np.float32))
    for _ in range(HORIZON - 10):
        actions = random_actions(c, rng)
        obs_c, rew_c, *_ = c.step(actions)
        obs_w, rew_w, *_ = w.step(actions)
        assert np.abs(w.agent_positions() - c.agent_positions()).max() < _tolerance(robot)
    np.testing.assert_allclose(obs_w, obs_c, atol=10 * _tolerance(robot))


@needs_warp
def test_a_warp_recording_replays_and_verifies_on_warp(tmp_path):
    from swarm_mj.record import read_recording
    from swarm_mj.record.replay import verify
    from swarm_mj.record.writer import record_episodes

    path = tmp_path / "warp.mcap"
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0, max_steps=15, backend="warp")
    rng = np.random.default_rng(1)
    record_episodes(env, lambda obs, pos: random_actions(env, rng), 2, path, 0)
    rec = read_recording(path)
    assert rec.config["env"]["backend"] == "warp"
    report = verify(rec)
    assert report.steps == 30 and report.segments == 3
    assert report.exact, {k: v for k, v in report.deviations.items() if v}


@needs_warp
@pytest.mark.parametrize("task", TASK_NAMES)
def test_lidar_matches_the_c_engine(task):
    """The planar lidar kernel against ``mujoco.batch``'s rays, in the same state: every
    robot (boxes, cylinders, spheres; the evader and the payload seen where tasks see them)."""
    for robot in ROBOTS:
        c, w = _pair(task, robot, num_envs=8)
        c.reset()
        w.reset()
        rng = np.random.default_rng(2)
        for _ in range(8):
            c.step(random_actions(c, rng))
        w.set_state(c.get_state())
        pos = c.sim.agent_pos()
        seen_c = c.sim.lidar(pos, c._rays, c._lidar_mask, c.config.lidar_range)
        seen_w = w.sim.lidar(pos, w._rays, w._lidar_mask, w.config.lidar_range)
        assert (seen_c < c.config.lidar_range).any()  # something in range to agree on
        np.testing.assert_allclose(seen_w, seen_c, atol=1e-5)


@needs_warp
def test_the_agreement_command_measures_the_lidar_too():
    """``warp_bench --agreement``'s lidar column (docs/warp.md's table): the same state's
    rays on both backends, not the trajectories' drift."""
    from swarm_mj import warp_bench

    gap, same, lidar = warp_bench.agreement("pursuit", "diffdrive", num_envs=2, steps=20)
    assert gap > 1e-4  # the wheeled robots drifted apart...
    assert 0.0 <= lidar < 1e-5  # ...yet cast from one state, the rays agree
    assert 0.0 < same <= 1.0


def test_lidar_falls_back_to_general_rays_for_other_geoms():
    import mujoco

    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[1, 1, 1])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.1, 0.2, 0], group=2)
    model = spec.compile()
    only_box = np.array([1, 0, 0, 0, 0, 0], np.uint8)
    assert warp_sim.lidar_geoms(model, only_box).tolist() == [0]
    assert warp_sim.lidar_geoms(model, np.array([1, 0, 1, 0, 0, 0], np.uint8)) is None


@needs_warp
@pytest.mark.slow
def test_the_gpu_scripts_sweep_runs_on_the_cpu_device(capsys):
    """scripts/gpu_check.sh's code path (python -m swarm_mj.warp_bench --sweep), dry."""
    from swarm_mj import warp_bench

    assert warp_bench.main(["--sweep", "--sizes", "8", "--seconds", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "| 8 |" in out and "Warp env steps/s" in out


@needs_warp
@pytest.mark.parametrize("team", [{"disc": 2, "square": 2}, {"disc": 2, "diffdrive": 2}])
def test_a_mixed_team_on_warp_follows_the_c_engine(team):
    """Each kind its actuators and bounds on both engines; a team is held to the tolerance of
    its loosest kind (a wheeled member: its wheels' stick-slip)."""
    tolerance = max(TOLERANCE[kind] for kind in team)
    kw = dict(num_envs=3, seed=3, robots=team, max_steps=500)
    c = swarm_mj.make_env("pursuit", **kw)
    w = swarm_mj.make_env("pursuit", backend="warp", **kw)
    c.reset()
    w.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = {
            g: rng.uniform(-1, 1, (3, len(idx), c.act_dims[g])).astype(np.float32)
            for g, idx in c.groups.items()
        }
        obs_c, *_ = c.step(actions)
        obs_w, *_ = w.step(actions)
        assert np.abs(w.agent_positions() - c.agent_positions()).max() < tolerance
    assert obs_w.keys() == obs_c.keys()
    for group in obs_c:
        assert obs_w[group].shape == obs_c[group].shape and obs_w[group].dtype == np.float32
        np.testing.assert_allclose(obs_w[group], obs_c[group], atol=10 * tolerance)


@needs_warp
def test_torch_views_share_the_warp_state():
    import torch

    env = swarm_mj.make_env("discovery", num_envs=2, seed=0, backend="warp")
    env.reset()
    views = env.sim.torch_views()
    assert views["qpos"].dtype == torch.float32 and views["mocap_pos"].shape[-1] == 3
    views["qpos"][1, env.sim.agent_qpos[0, 0]] = 0.25  # written through torch ...
    assert env.agent_positions()[1, 0, 0] == np.float32(0.25)  # ... read by the env
    env.sim.ctrl[0, 0] = 0.5  # and the other way
    assert views["ctrl"][0, 0].item() == 0.5
