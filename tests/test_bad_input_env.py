"""Bad input to the library below the recorder: each case one clear UserError naming the
problem, and physically impossible states reported as diverged, never silently wrong."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import place_agents
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import swarm_mj
from swarm_mj.comms import SetAutoencoder
from swarm_mj.comms.pisa import NonFiniteInputError
from swarm_mj.config import Range
from swarm_mj.env import OUTSIDE_ARENA, EnvConfig, StateMismatchError
from swarm_mj.errors import ConfigError, UnknownKeyError, UserError
from swarm_mj.robots import (
    FOOTPRINT_TOLERANCE,
    ROBOTS_DIR,
    RobotContractError,
    load_robot,
)
from swarm_mj.spawn import MARGIN
from swarm_mj.tasks import TASKS

DISC = (ROBOTS_DIR / "disc.xml").read_text()

# --- configs: (task, keyword, value, the text the message must hold) -----------------------
CONFIG_CASES = [
    ("discovery", "num_envs", 2.5, r"num_envs = 2\.5 .*integer >= 1"),
    ("discovery", "num_envs", 0, r"num_envs = 0 .*>= 1"),
    ("discovery", "n_agents", 0, r"n_agents = 0 .*>= 1"),
    ("discovery", "n_agents", True, r"n_agents = True .*integer"),
    ("discovery", "seed", -1, r"seed = -1 .*>= 0"),
    ("discovery", "max_steps", 2.7, r"max_steps = 2\.7 .*integer >= 1"),
    ("discovery", "max_steps", 0, r"max_steps = 0 .*>= 1"),
    ("discovery", "physics_dt", -0.02, r"physics_dt = -0\.02 .*> 0"),
    ("discovery", "control_dt", -0.1, r"control_dt = -0\.1 .*> 0"),
    ("discovery", "control_dt", 0.05, r"control_dt = 0\.05 .*whole multiple.*physics_dt"),
    ("discovery", "physics_dt", math.nan, r"physics_dt = nan .*finite"),
    ("discovery", "lidar_rays", 0, r"lidar_rays = 0 .*>= 1"),
    ("discovery", "lidar_rays", 12.0, r"lidar_rays = 12\.0 .*integer"),
    ("discovery", "lidar_range", 0.0, r"lidar_range = 0\.0 .*> 0"),
    ("discovery", "nthread", 0, r"nthread = 0 .*>= 1"),
    ("discovery", "discrete_actions", "yes", r"discrete_actions = 'yes' .*True or False"),
    ("discovery", "n_targets", -1, r"n_targets = -1 .*>= 1"),
    ("discovery", "n_targets", 0, r"n_targets = 0 .*>= 1"),
    ("discovery", "covering_range", -1, r"covering_range = -1 .*> 0"),
    ("discovery", "target_radius", 0, r"target_radius = 0 .*> 0"),
    ("discovery", "agents_to_cover", 0, r"agents_to_cover = 0 .*>= 1"),
    ("discovery", "lidar_sees", "targets", r"lidar_sees = 'targets' .*tuple"),
    ("discovery", "lidar_sees", ("lasers",), r"lidar_sees.*unknown \['lasers'\]"),
    ("discovery", "n_targets", 500, r"cannot place 504 entities"),
    ("flocking", "path_radius", 1.5, r"path_radius = 1\.5 .*\[0, 1\)"),
    ("flocking", "path_period_steps", 0, r"path_period_steps = 0 .*>= 1"),
    ("flocking", "n_obstacles", -1, r"n_obstacles = -1 .*>= 0"),
    ("flocking", "obstacle_radius", -0.1, r"obstacle_radius = -0\.1 .*> 0"),
    ("flocking", "obstacle_radius", 0.9, r"cannot place"),
    ("flocking", "desired_spacing", math.inf, r"desired_spacing = inf .*finite"),
    ("flocking", "collision_penalty", -1.0, r"collision_penalty = -1\.0 .*>= 0"),
    ("pursuit", "wander_force", 1.5, r"wander_force = 1\.5 .*\[0, 1\]"),
    ("pursuit", "catchers", 0, r"catchers = 0 .*>= 1"),
    ("pursuit", "catch_radius", 0.0, r"catch_radius = 0\.0 .*> 0"),
    ("pursuit", "wall_margin", 0.0, r"wall_margin = 0\.0 .*\(0, 1\]"),
    ("pursuit", "visibility_radius", "far", r"visibility_radius = 'far' .*finite number"),
]


@pytest.mark.parametrize(
    "task, key, value, message", CONFIG_CASES, ids=[f"{c[0]}-{c[1]}-{c[2]!r}" for c in CONFIG_CASES]
)
def test_bad_config_value_fails_at_construction(task, key, value, message):
    with pytest.raises(ConfigError, match=message) as err:
        swarm_mj.make_env(task, **{key: value})
    assert "mujoco" not in str(err.value).lower()  # not MuJoCo's binding signatures


def test_config_error_is_a_value_error_and_a_user_error():
    with pytest.raises(ValueError):
        EnvConfig(max_steps=0)
    assert issubclass(ConfigError, UserError)


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: swarm_mj.make_env("nope"), UserError, r"unknown task 'nope'.*discovery"),
        (lambda: swarm_mj.make_env("discovery", n_target=3), UnknownKeyError, r"'n_target'"),
        (lambda: swarm_mj.make_env("discovery", n_target=3), TypeError, r"discovery keys:"),
        (
            lambda: swarm_mj.make_env("discovery", robot="diffdrive", discrete_actions=True),
            ConfigError,
            r"discrete_actions needs a holonomic robot",
        ),
    ],
)
def test_bad_names(call, error, message):
    with pytest.raises(error, match=message):
        call()


# --- robot files ---------------------------------------------------------------------------
def _with(old: str, new: str) -> str:
    assert old in DISC
    return DISC.replace(old, new)


ROBOT_CASES = [
    (
        "huge_ctrlrange",
        _with('joint="x" gear="1" ctrlrange="-1 1"', 'joint="x" gear="1" ctrlrange="-1e9 1e9"'),
        r"actuator 'fx' has ctrlrange -1e\+09 1e\+09",
    ),
    ("huge_gear", _with('joint="x" gear="1"', 'joint="x" gear="1e6"'), r"actuator 'fx' has gear"),
    (
        "too_fast",
        _with('joint="x" gear="1"', 'joint="x" gear="100"'),
        r"top speed of 40 m/s \(force over damping\)",
    ),
    (
        "declared_too_fast",
        _with(
            '<numeric name="radius" data="0.05"/>',
            '<numeric name="radius" data="0.05"/><numeric name="top_speed" data="100"/>',
        ),
        r"declared top_speed 100 m/s",
    ),
    (
        "radius_below_hull",
        _with('<numeric name="radius" data="0.05"/>', '<numeric name="radius" data="0.02"/>'),
        r"radius 0\.02 is smaller than the robot: geom 'hull' reaches 0\.05",
    ),
    (
        "negative_radius",
        _with('<numeric name="radius" data="0.05"/>', '<numeric name="radius" data="-0.05"/>'),
        r"footprint radius -0\.05 is not positive",
    ),
]


@pytest.mark.parametrize("case, xml, message", ROBOT_CASES, ids=[c[0] for c in ROBOT_CASES])
def test_bad_robot_file_is_refused(tmp_path, case, xml, message):
    path = tmp_path / f"{case}.xml"
    path.write_text(xml)
    with pytest.raises(RobotContractError, match=message) as err:
        swarm_mj.make_env("discovery", robot=str(path))
    assert str(path) in str(err.value) and "missing" not in str(err.value)
    assert isinstance(err.value, UserError)


def test_non_utf8_robot_file_names_the_file(tmp_path):
    path = tmp_path / "latin1.xml"
    path.write_bytes(DISC.replace("Full force", "Full f\xf6rce").encode("latin-1"))
    with pytest.raises(RobotContractError, match=r"latin1\.xml: not UTF-8 text \(byte 0xf6"):
        load_robot(path)


def test_footprint_tolerance_keeps_spawns_apart():
    assert FOOTPRINT_TOLERANCE <= MARGIN / 2  # what lets a geom stick out a little
    for name in ("disc", "square", "diffdrive"):
        load_robot(name)  # every built-in passes its own contract


# --- physically impossible states ----------------------------------------------------------
def _free_robot(tmp_path: Path) -> str:
    """A disc with no ground friction and a strong motor: allowed by the contract (its top
    speed is not force over damping), but it can outrun what the physics step holds."""
    xml = DISC.replace(' damping="2.5"', "").replace('joint="x" gear="1"', 'joint="x" gear="900"')
    assert 'damping="2.5"' not in xml and 'gear="900"' in xml
    path = tmp_path / "free.xml"
    path.write_text(xml)
    return str(path)


@pytest.mark.parametrize("how", ["outside", "too_fast", "runaway_robot"])
def test_impossible_state_counts_as_diverged(tmp_path, how):
    robot = _free_robot(tmp_path) if how == "runaway_robot" else "disc"
    env = swarm_mj.make_env("discovery", num_envs=3, n_agents=2, seed=0, robot=robot)
    env.reset()
    actions = np.zeros((3, 2, 2), np.float32)
    if how == "outside":
        place_agents(env, [[5.0, 0.0], [0.0, 0.0]], world=1)
    elif how == "too_fast":
        env.sim.qvel[1, env.sim.agent_dof[0, 1]] = 10 * env.speed_limit
    else:
        place_agents(env, [[-0.9, 0.0], [0.5, 0.5]], world=1)
        actions[1, 0, 0] = 1.0
    for _ in range(5):
        obs, rew, term, trunc, info = env.step(actions)
        if info["diverged"].any():
            break
    assert info["diverged"].tolist() == [False, True, False]
    assert trunc[1] and (info["final_obs"][1] == 0).all() and rew[1].sum() == 0
    assert (np.abs(obs[..., :2]) <= OUTSIDE_ARENA).all()  # the world was reset
    assert env.observation_space.contains(obs[1, 0])


def test_runaway_robot_never_leaves_the_arena_unreported(tmp_path):
    env = swarm_mj.make_env("discovery", num_envs=4, seed=0, robot=_free_robot(tmp_path))
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        actions = rng.uniform(-1, 1, (4, 4, 2)).astype(np.float32)
        obs, *_, info = env.step(actions)
        assert (np.abs(obs[..., :2]) <= OUTSIDE_ARENA).all()


def test_speed_beyond_the_step_is_refused_when_built():
    with pytest.raises(ConfigError, match=r"0\.4 m/s, more than half.*physics_dt = 0\.5"):
        swarm_mj.make_env("discovery", physics_dt=0.5, control_dt=0.5)


# --- state snapshots -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "other, message",
    [
        (dict(robot="square"), r"another robot file"),
        (dict(max_steps=15), r"another max_steps \(state: 20, this env: 15\)"),
        (dict(lidar_rays=8), r"another lidar_rays \(state: 12, this env: 8\)"),
        (dict(covering_range=0.3), r"another task or task config"),
        (dict(n_agents=3), r"another n_agents"),
    ],
)
def test_set_state_refuses_a_state_of_another_config(other, message):
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0, max_steps=20)
    env.reset()
    state = env.get_state()
    kwargs = dict(num_envs=2, seed=0, max_steps=20) | other
    target = swarm_mj.make_env("discovery", **kwargs)
    target.reset()
    before = target.sim.batch.state.copy()
    with pytest.raises(StateMismatchError, match=message):
        target.set_state(state)
    assert (target.sim.batch.state == before).all()  # nothing changed


def test_set_state_takes_a_state_of_another_seed():
    env = swarm_mj.make_env("pursuit", num_envs=2, seed=0)
    env.reset()
    other = swarm_mj.make_env("pursuit", num_envs=2, seed=5, nthread=1)
    other.set_state(env.get_state())
    assert (other.sim.batch.state == env.sim.batch.state).all()


# --- the set autoencoder -------------------------------------------------------------------
@pytest.fixture(scope="module")
def codec():
    gen = torch.Generator().manual_seed(0)
    model = SetAutoencoder(obs_dim=3, latent_dim=8, max_set_size=4, seed=0)
    x = torch.randn(64, 4, 3, generator=gen)
    mask = torch.ones(64, 4, dtype=torch.bool)
    model.fit_normalisation(x.reshape(-1, 3))
    model.calibrate(x, mask)
    return model


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_codec_refuses_nonfinite_input_and_flags_it_ood(codec, bad):
    x = torch.zeros(3, 4, 3)
    mask = torch.ones(3, 4, dtype=torch.bool)
    x[1, 2, 0] = bad
    with pytest.raises(NonFiniteInputError, match=r"1 set\(s\) \(e\.g\. \[1\]\) have NaN or inf"):
        codec.encode(x, mask)
    assert isinstance(NonFiniteInputError("x"), UserError)
    assert codec.is_ood(x, mask)[1].item() is True
    x[0, 3] = math.nan  # padding may hold anything
    mask[0, 3] = False
    assert torch.isfinite(codec.encode(x[[0, 2]], mask[[0, 2]])).all()


# --- the PettingZoo view -------------------------------------------------------------------
def test_pettingzoo_refuses_an_action_for_an_agent_that_does_not_exist():
    pytest.importorskip("pettingzoo")
    env = swarm_mj.parallel_env("discovery", n_agents=2, seed=0)
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents} | {"agent_9": np.zeros(2)}
    with pytest.raises(UserError, match=r"agents that do not exist: \['agent_9'\]"):
        env.step(actions)


# --- property: inside the ranges builds and runs, outside fails with the field's name ------
def _valid_config(draw) -> tuple[str, dict]:
    task = draw(st.sampled_from(sorted(TASKS)))
    physics_dt = draw(st.sampled_from([0.01, 0.02, 0.05]))
    kwargs = dict(
        num_envs=draw(st.integers(1, 3)),
        n_agents=draw(st.integers(1, 4)),
        seed=draw(st.integers(0, 2**32)),
        max_steps=draw(st.integers(1, 4)),
        physics_dt=physics_dt,
        control_dt=physics_dt * draw(st.integers(1, 3)),
        lidar_rays=draw(st.integers(1, 16)),
        lidar_range=draw(st.floats(0.01, 2.0)),
        nthread=draw(st.sampled_from([None, 1])),
    )
    radius = st.floats(0.01, 0.1)
    if task == "discovery":
        kwargs |= dict(
            n_targets=draw(st.integers(1, 8)),
            target_radius=draw(radius),
            covering_range=draw(st.floats(0.01, 1.0)),
            agents_to_cover=draw(st.integers(1, 3)),
        )
    elif task == "transport":
        kwargs |= dict(
            payload_half_size=draw(st.floats(0.05, 0.2)),
            floor_friction=draw(st.floats(0.1, 1.0)),
            strength=draw(st.floats(0.5, 3.0)),
            goal_radius=draw(st.floats(0.05, 0.3)),
            goal_distance=draw(st.floats(0.0, 1.0)),
        )
    else:
        kwargs |= dict(n_obstacles=draw(st.integers(0, 6)), obstacle_radius=draw(radius))
    if task == "flocking":
        kwargs |= dict(
            path_radius=draw(st.floats(0.0, 0.99)),
            path_period_steps=draw(st.integers(1, 400)),
            desired_spacing=draw(st.floats(0.0, 1.0)),
            collision_penalty=draw(st.floats(0.0, 5.0)),
        )
    if task == "pursuit":
        kwargs |= dict(
            visibility_radius=draw(st.floats(0.01, 2.0)),
            catch_radius=draw(st.floats(0.01, 1.0)),
            catchers=draw(st.integers(1, 3)),
            wander_force=draw(st.floats(0.0, 1.0)),
            wall_margin=draw(st.floats(0.01, 1.0)),
        )
    return task, kwargs


@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.data())
def test_valid_configs_build_step_and_reset(data):
    task, kwargs = _valid_config(data.draw)
    env = swarm_mj.make_env(task, **kwargs)
    obs, _ = env.reset()
    actions = np.ones((env.num_envs, env.n_agents, env.act_dim), np.float32)
    for _ in range(2):
        obs, rew, term, trunc, info = env.step(actions)
    assert np.isfinite(obs).all() and not info["diverged"].any()
    env.reset(seed=1)


def _ranged_fields() -> list[tuple[str, str, Range]]:
    """(task, field, range) of every ranged field of EnvConfig and every task config."""
    out = [("discovery", name, r) for name, r in EnvConfig.field_ranges.items()]
    for task, cls in sorted(TASKS.items()):
        ranges: dict[str, Range] = {}
        for base in reversed(cls.Config.__mro__):
            ranges |= vars(base).get("field_ranges", {})
        out += [(task, name, r) for name, r in ranges.items()]
    return out


@st.composite
def _outside(draw, valid: Range):
    sides = [s for s in ("low", "high") if getattr(valid, s) is not None]
    side = draw(st.sampled_from(sides))
    gap = draw(st.floats(0.0, 1e3))
    edge = valid.low if side == "low" else valid.high
    value = edge - gap if side == "low" else edge + gap
    if value in valid:  # an inclusive edge itself, or a gap too small to survive rounding
        value = edge - 1 if side == "low" else edge + 1
    return value


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_configs_outside_the_ranges_fail_with_the_field_name(data):
    task, name, valid = data.draw(st.sampled_from(_ranged_fields()))
    value = data.draw(st.one_of(_outside(valid), st.just(math.nan), st.just(True), st.just("1")))
    with pytest.raises(ConfigError, match=rf"\.{re.escape(name)} = "):
        swarm_mj.make_env(task, **{name: value})


@pytest.mark.parametrize(
    "content, message",
    [
        (b"\x00garbage" * 100, r"garbage\.pt is not a readable PISA checkpoint \(torch reads it"),
        (None, r"no PISA checkpoint at .*garbage\.pt"),
    ],
)
def test_codec_file_errors_are_user_errors_without_torch_advice(tmp_path, content, message):
    path = tmp_path / "garbage.pt"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(UserError, match=message) as err:
        SetAutoencoder.load(path)
    assert "weights_only" not in str(err.value)
