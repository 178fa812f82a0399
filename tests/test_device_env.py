"""The device-resident env (``swarm_mj.device_env.DeviceEnv``) on Warp's CPU device.

It is held to the numpy path (``env.step``) of the same Warp env: from the same state and
the same actions, the same rewards, events, ends and observations, exactly (both read the
same float32 state and cast the same lidar). Its own random draws (placements, respawns)
come from a torch generator, so its trajectories are compared with themselves: the same
seed, the same tensors bit for bit. Its placement and respawn rules are held to
``swarm_mj.spawn``'s on the same draws.

Every test here runs under a GPU's host-mirror rules (``helpers.gpu_mirrors``): a host read
while the device is ahead is refused, so a ``pull_host`` the GPU needs cannot be missing.
"""

from __future__ import annotations

import dataclasses
import json
import unittest.mock

import numpy as np
import pytest
import torch
from helpers import gpu_mirrors
from test_warp_backend import HAVE_WARP, needs_warp

import swarm_mj
from swarm_mj import device_tasks, spawn
from swarm_mj.env import ActionError
from training.config import TrainConfig

W = 32


@pytest.fixture(autouse=True)
def _gpu_rules(monkeypatch):
    gpu_mirrors(monkeypatch)


def _pair(seed: int = 0, **kwargs):
    """A DeviceEnv and a numpy-path twin of the same config, on Warp's CPU device."""
    from swarm_mj.device_env import DeviceEnv

    make = dict(num_envs=W, seed=seed, backend="warp", device="cpu", **kwargs)
    task = make.pop("task", "discovery")
    return DeviceEnv(swarm_mj.make_env(task, **make)), swarm_mj.make_env(task, **make)


def _actions(generator: torch.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    return torch.rand(shape, generator=generator) * 2.4 - 1.2  # some beyond the bounds


RESPAWN_EVENT = {"discovery": "targets_covered", "pursuit": "catches"}
"""The event of a step that draws a respawn, by task (Flocking respawns nothing)."""
TEAM = {"disc": 2, "diffdrive": 2}
"""A mixed team: a holonomic kind and a wheeled one that observes its heading."""
LOCKSTEP = [
    ("discovery", "disc", {}, 0.0),
    ("discovery", "diffdrive", {}, 0.0),
    ("discovery", TEAM, {}, 0.0),
    ("flocking", "disc", {}, 0.0),
    ("flocking", TEAM, {}, 0.0),
    ("pursuit", "disc", {"wander_noise": 0.0}, 0.0),  # the evader's walk draws no numbers
    # the wheeled evader's commands go through float64 atan2, sin and cos, whose last bit
    # torch and numpy may round apart: its step then differs by about 1e-8 (measured 6e-8)
    ("pursuit", "diffdrive", {"wander_noise": 0.0}, 1e-6),
    ("pursuit", {"disc": 2, "square": 2}, {"wander_noise": 0.0}, 0.0),
    ("transport", "disc", {}, 0.0),
    ("transport", "diffdrive", {}, 0.0),
    ("transport", TEAM, {}, 0.0),
]
"""(task, robot or team, rules, observation tolerance): bit for bit unless a tolerance is
given."""


def _team_kwargs(robot) -> dict:
    return {"robots": robot} if isinstance(robot, dict) else {"robot": robot}


def _team_actions(env, generator: torch.Generator):
    """Random actions of every group (a tensor, or a mixed team's dict)."""
    shape = {g: (W, len(idx), env.env.act_dims[g]) for g, idx in env.groups.items()}
    actions = {g: _actions(generator, sh) for g, sh in shape.items()}
    return actions if env.mixed else next(iter(actions.values()))


def _numpy(actions):
    return (
        {g: a.numpy() for g, a in actions.items()} if isinstance(actions, dict) else actions.numpy()
    )


@needs_warp
@pytest.mark.parametrize(("task", "robot", "rules", "atol"), LOCKSTEP)
def test_the_same_state_gives_what_the_numpy_path_gives(task, robot, rules, atol):
    """Each step starts both paths from the device env's state; integers and ends agree
    exactly, rewards within float32 rounding: torch may sum in another order than numpy, and
    a shaping term is a difference of potentials of up to a few units (float32's last bit:
    about 2.4e-7 at 2) summed over the robots, so 5e-6."""
    dev, host = _pair(task=task, max_steps=12, **_team_kwargs(robot), **rules)
    dev.reset()
    host.reset()
    g = torch.Generator().manual_seed(1)
    respawned = 0
    for t in range(30):
        dev.pull_host()
        host.set_state(dev.env.get_state())  # the twin starts each step from the same state
        host.task.set_state(dev.task.get_state())
        host._step[...] = dev._step.numpy()
        host._return[...] = dev._return.numpy()
        a = _team_actions(dev, g)
        o1, r1, te1, tr1, i1 = host.step(_numpy(a))
        o2, r2, te2, tr2, i2 = dev.step(a)
        np.testing.assert_allclose(r2.numpy(), r1, rtol=0, atol=5e-6, err_msg=str(t))
        for name, term in i1["reward_terms"].items():
            np.testing.assert_allclose(i2["reward_terms"][name].numpy(), term, atol=5e-6)
        assert np.array_equal(te1, te2.numpy()) and np.array_equal(tr1, tr2.numpy()), t
        assert i1["events"].keys() == i2["events"].keys()
        for name, event in i1["events"].items():
            assert np.array_equal(event, i2["events"][name].numpy()), (t, name)
        for key in ("episode_length", "diverged", "_final_obs"):
            assert np.array_equal(i1[key], i2[key].numpy()), (t, key)
        # a respawn or a reset draws other numbers on each path: compare the other worlds
        moved = np.zeros(W, bool)
        if task in RESPAWN_EVENT:
            moved = i1["events"][RESPAWN_EVENT[task]] > 0
        _assert_same_obs(host, o1, o2, atol, ~moved & ~(te1 | tr1))
        _assert_same_obs(host, i1["final_obs"], i2["final_obs"], atol, i1["_final_obs"])
        respawned += int(np.sum(moved))
    assert tr1.dtype == bool and r2.shape == r1.shape
    assert task not in RESPAWN_EVENT or respawned > 0  # the respawn path ran


def _assert_same_obs(env, numpy_obs, device_obs, atol: float, worlds: np.ndarray) -> None:
    """The observations of ``worlds`` (every group's, for a team) equal bit for bit (or
    within ``atol``), but for the heading's cos and sin: numpy's and torch's float32
    functions may round the last bit differently (seen: 1 ulp)."""
    if not isinstance(numpy_obs, dict):
        numpy_obs, device_obs = {"all": numpy_obs}, {"all": device_obs}
    for group, theirs in numpy_obs.items():
        ours = device_obs[group]
        assert ours.dtype == torch.float32 and ours.shape == theirs.shape
        ours, theirs = ours.numpy()[worlds], theirs[worlds]
        fields = env.group_obs_fields.get(group, env.obs_fields) if env.mixed else env.obs_fields
        heading = fields.get("heading", slice(0, 0))
        rest = np.ones(theirs.shape[-1], dtype=bool)
        rest[heading] = False
        if atol == 0:
            assert np.array_equal(theirs[..., rest], ours[..., rest]), group
        np.testing.assert_allclose(theirs[..., rest], ours[..., rest], rtol=0, atol=atol)
        np.testing.assert_allclose(theirs[..., heading], ours[..., heading], atol=3e-7)


@needs_warp
@pytest.mark.parametrize("task", sorted(device_tasks.DEVICE_TASKS))
def test_the_same_seed_gives_the_same_tensors_bit_for_bit(task):
    def run(seed):
        dev, _ = _pair(seed=seed, max_steps=10, task=task)
        g = torch.Generator().manual_seed(0)
        out = [dev.reset()[0]]
        for _ in range(25):  # two autoresets
            obs, rewards, *_ = dev.step(_actions(g, (W, 4, 2)))
            out += [obs, rewards]
        return torch.cat([x.reshape(-1) for x in out])

    a, b = run(3), run(3)
    assert torch.equal(a, b)
    assert not torch.equal(a, run(4))


@needs_warp
@pytest.mark.parametrize("task", sorted(device_tasks.DEVICE_TASKS))
def test_a_reset_forgets_what_came_before_it(task):
    """A reset after some steps gives what a fresh env's reset gives, step for step: the
    task's memory keeps one dtype (a float32 memory after a float64 one would round)."""
    used, fresh = _pair(task=task)[0], _pair(task=task)[0]
    g = torch.Generator().manual_seed(0)
    used.reset(seed=1)
    for _ in range(3):
        used.step(_actions(g, (W, 4, 2)))
    assert torch.equal(used.reset(seed=2)[0], fresh.reset(seed=2)[0])
    for _ in range(4):
        a = _actions(g, (W, 4, 2))
        for x, y in zip(used.step(a)[:4], fresh.step(a)[:4], strict=True):
            assert torch.equal(x, y)


@needs_warp
def test_an_ended_episode_resets_in_the_same_step_with_its_final_obs():
    dev, _ = _pair(max_steps=5)
    obs, _ = dev.reset()
    g = torch.Generator().manual_seed(0)
    total = torch.zeros(W, dtype=torch.float64)
    for _ in range(5):
        obs, rewards, terminated, truncated, info = dev.step(_actions(g, (W, 4, 2)))
        total += rewards[:, 0].double()
    assert truncated.all() and not terminated.any()
    assert torch.equal(info["episode_length"], torch.full((W,), 5))
    assert torch.allclose(info["episode_return"].double(), total)
    # the final obs is the ended episode's last, the returned one the new episode's first
    assert not torch.equal(info["final_obs"], obs)
    assert torch.equal(dev._step, torch.zeros(W, dtype=torch.int64))
    pos = obs[..., :2]
    assert (pos.abs() < 1.0).all()
    gap = (pos[:, :, None] - pos[:, None]).norm(dim=-1) + torch.eye(4) * 9
    assert (gap > 2 * dev.env.robot.radius).all()  # the new placement does not overlap
    assert torch.equal(obs[..., 2:4], torch.zeros_like(obs[..., 2:4]))  # at rest


@needs_warp
def test_actions_are_written_to_the_warp_state_and_checked():
    dev, _ = _pair()
    dev.reset()
    a = torch.full((W, 4, 2), 0.5)
    a[0, 0, 0] = 7.0  # clipped to the bound
    dev.step(a)
    ctrl = dev.env.sim.ctrl[:, dev.env.sim.agent_ctrl.reshape(-1)]  # the host view, no copy
    assert ctrl[0, 0] == dev.env.robot.ctrl_high[0] and np.all(ctrl[1] == 0.5)
    a[3, 1, 1] = float("nan")
    with pytest.raises(ActionError, match=r"NaN or inf \(worlds \[3\]\)"):
        dev.step(a)
    with pytest.raises(ActionError, match="shaped"):
        dev.step(torch.zeros(W, 4, 3))
    with pytest.raises(ActionError, match="torch tensor"):
        dev.step([[0.0, 0.0]] * W)
    dev.step(np.full((W, 4, 2), 0.25, np.float32))  # an array is taken as well
    assert np.all(dev.env.sim.ctrl[:, dev.env.sim.agent_ctrl.reshape(-1)] == 0.25)


@needs_warp
def test_discrete_actions_match_the_numpy_path():
    dev, host = _pair(discrete_actions=True)
    dev.reset()
    host.reset()
    dev.pull_host()
    host.set_state(dev.env.get_state())
    a = torch.randint(0, 5, (W, 4), generator=torch.Generator().manual_seed(0))
    o1, r1, *_ = host.step(a.numpy())
    o2, r2, *_ = dev.step(a)
    assert np.array_equal(o1, o2.numpy()) and np.array_equal(r1, r2.numpy())
    with pytest.raises(ActionError, match="0..4"):
        dev.step(torch.full((W, 4), 5))


@needs_warp
def test_a_world_outside_the_walls_is_diverged_and_reset():
    dev, _ = _pair()
    dev.reset()
    dev.state.qpos[2, dev.state.agent_qpos[0, 0]] = 5.0  # through the wall
    obs, rewards, _, truncated, info = dev.step(torch.zeros(W, 4, 2))
    assert info["diverged"][2] and truncated[2] and rewards[2].eq(0).all()
    assert info["diverged"].sum() == 1
    assert obs[2, :, :2].abs().max() < 1.0  # started over
    assert info["final_obs"][2].eq(0).all()  # a diverged world's last state is not shown


@needs_warp
def test_pull_host_brings_the_env_up_to_the_device(monkeypatch):
    """On a GPU the host arrays lag behind device-resident steps: a host read is refused until
    ``pull_host``, which also hands over the task's memory and the episode counters."""
    from swarm_mj.warp_sim import WarpBackendError

    dev, twin = _pair(task="flocking", max_steps=50)
    dev.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        dev.step(_actions(g, (W, 4, 2)))
    monkeypatch.setattr(dev.sim, "on_host", False)  # the host arrays of a GPU
    with pytest.raises(WarpBackendError, match="pull_host"):
        dev.env.get_state()
    dev.pull_host()
    state = dev.env.get_state()
    assert np.array_equal(state["step"], np.full(W, 3))
    assert np.array_equal(state["task"]["_prev_spacing"], dev.task._prev_spacing.numpy())
    twin.reset()
    twin.set_state(state)
    a = _actions(g, (W, 4, 2)).numpy()
    ours, theirs = dev.env.step(a), twin.step(a)  # the numpy path goes on from the device's
    assert all(np.array_equal(x, y) for x, y in zip(ours[:4], theirs[:4], strict=True))


def test_the_device_env_refuses_what_it_cannot_step():
    from swarm_mj.device_env import DeviceEnv, DeviceEnvError

    with pytest.raises(DeviceEnvError, match="backend='warp'"):
        DeviceEnv(swarm_mj.make_env("discovery", num_envs=2))


@needs_warp
def test_the_device_env_names_what_it_steps(monkeypatch):
    from swarm_mj.device_env import DeviceEnv, DeviceEnvError

    assert sorted(device_tasks.DEVICE_TASKS) == ["discovery", "flocking", "pursuit", "transport"]
    monkeypatch.delitem(device_tasks.DEVICE_TASKS, "flocking")  # as a plugin task would be
    env = swarm_mj.make_env("flocking", num_envs=2, backend="warp", device="cpu")
    with pytest.raises(DeviceEnvError, match="tasks with them: .'discovery', 'pursuit', 'tra"):
        DeviceEnv(env)


@needs_warp
def test_a_mixed_team_steps_by_group_and_refuses_a_wrong_dict():
    from swarm_mj.device_env import DeviceEnv

    dev = DeviceEnv.make("discovery", num_envs=W, robots=TEAM)  # Warp's CPU device
    obs, _ = dev.reset()
    assert set(obs) == {"disc", "diffdrive"} and obs["diffdrive"].shape == (W, 2, 20)
    with pytest.raises(ActionError, match="groups \\['disc', 'diffdrive'\\]"):
        dev.step({"disc": torch.zeros(W, 2, 2)})
    with pytest.raises(ActionError, match="actions\\['diffdrive'\\] must be shaped"):
        dev.step({"disc": torch.zeros(W, 2, 2), "diffdrive": torch.zeros(W, 3, 2)})


class _Draws:
    """A numpy-generator stand-in that hands out given draws, in order."""

    def __init__(self, *draws: np.ndarray):
        self.draws = list(draws)

    def random(self, shape):
        out = self.draws.pop(0)
        assert out.shape == tuple(shape)
        return out

    def uniform(self, low, high, size):
        return low + (high - low) * self.random(size)


def test_the_device_placement_is_the_spawn_rule_on_the_same_draws():
    radii = np.array([0.05, 0.05, 0.08, 0.1, 0.05])
    g = torch.Generator().manual_seed(0)
    got = device_tasks.grid_spawn(g, 6, radii, torch.device("cpu")).numpy()
    g.manual_seed(0)
    per_axis = spawn.check_fits(radii)
    keys = torch.rand((6, per_axis * per_axis), generator=g).double().numpy()
    unit = torch.rand((6, 5, 2), generator=g, dtype=torch.float64).numpy()
    want = spawn.grid_spawn(_Draws(keys, unit), 6, radii)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_the_device_respawn_picks_the_numpy_rule_candidate():
    rng = np.random.default_rng(0)
    candidates = rng.uniform(-1, 1, (3, 5, 8, 2))  # [W, T, K, 2]
    others = rng.uniform(-1, 1, (3, 5, 4, 2))
    clearance = np.array([0.25, 0.25, 0.3, 0.1])
    got = device_tasks.farthest_candidate(
        torch.as_tensor(candidates), torch.as_tensor(others), torch.as_tensor(clearance)
    ).numpy()
    want = spawn.farthest_candidate(
        candidates.reshape(15, 8, 2), others.reshape(15, 4, 2), clearance
    ).reshape(3, 5, 2)
    assert np.array_equal(got, want)


# --- training with a device-resident rollout ----------------------------------------------
def test_only_the_warp_backend_rolls_out_on_the_device():
    from swarm_mj.device_env import DeviceEnv
    from training.envs import device_rollout, policy_device

    c_env = swarm_mj.make_env("discovery", num_envs=2)
    assert device_rollout(c_env) is c_env
    cfg = TrainConfig()
    assert policy_device(cfg, c_env) == torch.device("cpu")
    if not HAVE_WARP:
        return
    warp = swarm_mj.make_env("pursuit", num_envs=2, backend="warp", device="cpu")
    assert isinstance(device_rollout(warp), DeviceEnv)
    # on Warp's CPU device the policy stays where it is: the CPU
    assert policy_device(TrainConfig(backend="warp"), device_rollout(warp)).type == "cpu"
    team = swarm_mj.make_env("discovery", robots={"disc": 2, "square": 2}, backend="warp")
    assert isinstance(device_rollout(team), DeviceEnv)  # a mixed team too


@needs_warp
@pytest.mark.parametrize(
    ("comms", "robot"), [("none", "disc"), ("specific", "disc"), ("specific", "disc:2,diffdrive:2")]
)
def test_a_device_resident_run_is_deterministic_and_resumes_bit_for_bit(tmp_path, comms, robot):
    """``train --backend warp``: the rollout steps a DeviceEnv (the trainer's env is the
    Warp env, its rollout the device's), and the run's weights, metrics and codec repeat
    bit for bit, straight or resumed."""
    from swarm_mj.device_env import DeviceEnv
    from training import train as trainer

    seen = []
    real = trainer.collect_rollout

    def spy(env, *args, **kwargs):
        seen.append(type(env))
        return real(env, *args, **kwargs)

    cfg = TrainConfig.from_dict(
        {
            "num_envs": 4, "max_steps": 10, "rollout_steps": 10, "width": 8,
            "minibatch_size": 20, "eval_every": 2, "eval_episodes": 2, "threads": 1,
            "comms": comms, "backend": "warp", "steps": 160, "checkpoint_every": 2,
            "robot": robot, "n_agents": 4,
        }
    )  # fmt: skip
    first, second, split = tmp_path / "a", tmp_path / "b", tmp_path / "split"
    with unittest.mock.patch.object(trainer, "collect_rollout", spy):
        trainer.train(cfg, first, progress=False)
    assert seen == [DeviceEnv] * 4
    trainer.train(cfg, second, progress=False)
    trainer.train(dataclasses.replace(cfg, steps=80), split, progress=False)
    trainer.train(cfg, split, resume=True, progress=False)
    load = lambda run: torch.load(run / "checkpoint.pt", weights_only=True)  # noqa: E731
    a = load(first)
    for other in (second, split):
        b = load(other)
        ours, theirs = _flat(a["agent"]), _flat(b["agent"])
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
        if comms == "specific":
            for k, x in a["codec"].items():  # an uncalibrated codec keeps NaN error stats
                y = b["codec"][k]
                assert bool(((x == y) | (x.isnan() & y.isnan())).all()), k
        drop = ("rollout_sps", "update_sps", "sps")
        rows = [
            [{k: v for k, v in json.loads(line).items() if k not in drop} for line in lines]
            for lines in (
                (run / "metrics.jsonl").read_text().splitlines() for run in (first, other)
            )
        ]
        assert rows[0] == rows[1] and len(rows[0]) == 4
    assert np.isfinite(rows[0][-1]["episode_return"])


def _flat(state: dict) -> dict:
    """A checkpoint's weights, a mixed team's (group -> state dict) flattened."""
    out = {}
    for key, value in state.items():
        if isinstance(value, dict):
            out.update({f"{key}/{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out
