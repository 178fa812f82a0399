"""The robot-model contract: built-ins load, the README's example works, violations fail
with one message that names the file, the problem and the fix."""

import re
from pathlib import Path

import numpy as np
import pytest
from helpers import place_agents

import swarm_mj
from swarm_mj.robots import ROBOTS_DIR, RobotContractError, builtin_robots, load_robot

DISC = (ROBOTS_DIR / "disc.xml").read_text()


def test_builtins_load():
    assert "disc" in builtin_robots()
    disc = load_robot("disc")
    assert disc.radius == 0.05 and disc.actuators == ("fx", "fy") and disc.act_dim == 2


def test_readme_worked_example_runs(tmp_path):
    text = (ROBOTS_DIR / "README.md").read_text()
    xml = re.search(r"```xml\n(.*?)```", text, re.S).group(1)
    path = tmp_path / "my_bot.xml"
    path.write_text(xml)
    env = swarm_mj.make_env("discovery", robot=str(path), n_agents=1, seed=0)
    env.reset()
    place_agents(env, [[-0.9, 0.0]])
    for _ in range(40):
        obs, *_ = env.step(np.array([[[1.0, 0.0]]], np.float32))
    assert obs[0, 0, 2] == pytest.approx(0.4, abs=0.005)  # as the README says


def _write(tmp_path: Path, xml: str) -> str:
    path = tmp_path / "bot.xml"
    path.write_text(xml)
    return str(path)


VIOLATIONS = [
    ("missing", None, "file not found"),
    ("malformed", "<mujoco><worldbody>", "malformed XML"),
    ("no_root", DISC.replace('name="base"', 'name="chassis"'), "top-level body named 'base'"),
    (
        "not_planar",
        DISC.replace(
            '<joint name="y" type="slide" axis="0 1 0"', '<joint name="y" type="slide" axis="0 0 1"'
        ),
        "not constrained to the plane",
    ),
    (
        "ball_joint",
        DISC.replace(
            '<joint name="yaw" type="hinge" axis="0 0 1" damping="0.01"/>',
            '<joint name="yaw" type="hinge" axis="0 0 1"/><body name="b2">'
            '<joint name="f" type="ball"/><geom name="g2" size="0.01"/></body>',
        ),
        "free or ball joints",
    ),
    ("no_actuators", re.sub(r"<actuator>.*</actuator>", "", DISC, flags=re.S), "no actuators"),
    ("no_radius", re.sub(r"<custom>.*</custom>", "", DISC, flags=re.S), "footprint radius missing"),
    ("unnamed", DISC.replace('name="hull" ', ""), "has no name"),
    ("clash", DISC.replace('name="hull"', 'name="agent_hull"'), "clashes with the scene"),
]


@pytest.mark.parametrize("case,xml,message", VIOLATIONS, ids=[v[0] for v in VIOLATIONS])
def test_contract_violation_message(tmp_path, case, xml, message):
    path = str(tmp_path / "absent.xml") if xml is None else _write(tmp_path, xml)
    with pytest.raises(RobotContractError) as err:
        load_robot(path)
    text = str(err.value)
    assert message in text and "Fix:" in text and path in text


def test_unknown_builtin_name_lists_builtins():
    with pytest.raises(RobotContractError, match="built-in robot.*disc"):
        load_robot("nosuchbot")


def test_cli_bad_robot_exits_2_without_traceback(tmp_path, capsys):
    from swarm_mj.cli import main

    assert main(["run", "--task", "discovery", "--robot", str(tmp_path / "x.xml")]) == 2
    err = capsys.readouterr().err
    assert "file not found" in err and "Traceback" not in err
