"""Replaying recordings: exact re-simulation of every task, and headless rendering."""

import copy
import shutil
import struct
import zlib

import numpy as np
import pytest
from helpers import random_actions

import swarm_mj
from swarm_mj.record import read_recording
from swarm_mj.record.cli import main_replay
from swarm_mj.record.replay import PoseRenderer, frames, render, verify
from swarm_mj.record.writer import record_episodes
from swarm_mj.scene import HEIGHT
from swarm_mj.tasks import TASKS


def _record(path, task, num_envs=2, episodes=2, max_steps=15, seed=0, **kw):
    env = swarm_mj.make_env(task, num_envs=num_envs, seed=seed, max_steps=max_steps, **kw)
    rng = np.random.default_rng(seed + 1)
    record_episodes(env, lambda obs, pos: random_actions(env, rng), episodes, path, seed)
    return env


@pytest.mark.parametrize("task", sorted(TASKS))
def test_verify_is_exact_for_every_task(tmp_path, task, capsys):
    path = tmp_path / f"{task}.mcap"
    _record(path, task)
    report = verify(read_recording(path))
    assert report.steps == 30 and report.segments == 3  # reset + two episode ends
    assert report.exact, {k: v for k, v in report.deviations.items() if v}
    for quantity in (
        "obs",
        "rewards",
        "final_obs",
        "pose/agent_pos",
        "pose/agent_yaw",
        "pose/qpos",
        "contacts/robot_robot",
        "state/physics",
        "state/rng",
        "reset/obs",
        "reset/state/physics",
        "episode_return",
    ):
        assert quantity in report.deviations
    assert any(k.startswith("reward_terms/") for k in report.deviations)
    assert any(k.startswith("events/") for k in report.deviations)
    assert main_replay([str(path), "--verify"]) == 0
    assert "verify: exact: every deviation is 0" in capsys.readouterr().out


def test_verify_discrete_actions_and_a_robot_file_that_moved(tmp_path):
    """Discrete actions replay exactly; a user's robot file deleted after recording is
    replaced by the attached copy."""
    robot = tmp_path / "mybot.xml"
    shutil.copy(swarm_mj.robots.ROBOTS_DIR / "disc.xml", robot)
    path = tmp_path / "discrete.mcap"
    _record(path, "pursuit", episodes=1, max_steps=12, robot=str(robot), discrete_actions=True)
    robot.unlink()
    rec = read_recording(path)
    assert rec.steps[0]["actions"].dtype.kind == "i"
    report = verify(rec)
    assert report.exact and report.steps == 12
    assert any("attached mybot.xml" in note for note in report.notes)


def test_verify_catches_a_deviation(tmp_path, monkeypatch, capsys):
    """The verifier can fail: a logged observation off by 1e-6 is reported, exit 1."""
    path = tmp_path / "run.mcap"
    _record(path, "discovery", episodes=1, max_steps=10)
    rec = read_recording(path)
    tampered = copy.deepcopy(rec)
    tampered.steps[4]["obs"][1, 2, 0] += np.float32(1e-6)
    report = verify(tampered)
    assert not report.exact
    assert report.deviations["obs"] == pytest.approx(1e-6, rel=0.1)
    assert report.deviations["rewards"] == 0
    monkeypatch.setattr("swarm_mj.record.cli.read_recording", lambda _: tampered)
    assert main_replay([str(path), "--verify"]) == 1
    assert "NOT exact: 1 quantities deviate (obs)" in capsys.readouterr().out


def _read_png(path):
    """RGB pixels of a PNG written by write_png (8-bit RGB, filter 0 rows)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    idat, pos = b"", 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        if data[pos + 4 : pos + 8] == b"IDAT":
            idat += data[pos + 8 : pos + 8 + length]
        pos += 12 + length
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + 3 * width)
    assert (rows[:, 0] == 0).all()
    return rows[:, 1:].reshape(height, width, 3)


def test_render_shows_robots_where_they_were(tmp_path, capsys):
    path = tmp_path / "pursuit.mcap"
    env = _record(path, "pursuit", num_envs=1, episodes=2, max_steps=6)
    rec = read_recording(path)
    try:
        PoseRenderer(rec.scene_xml, 64, 64).close()
    except Exception as err:  # no OpenGL on this machine at all
        pytest.skip(f"no headless OpenGL: {err}")
    out = tmp_path / "frames"
    assert main_replay([str(path), "--render", str(out), "--size", "240"]) == 0
    assert "12 PNG frames" in capsys.readouterr().out
    files = sorted(out.glob("episode_*/frame_*.png"))
    assert [f.parent.name for f in files] == ["episode_0000"] * 6 + ["episode_0001"] * 6
    drawer = PoseRenderer(rec.scene_xml, 240, 240)
    for (episode, t, pose), file in zip(frames(rec), files, strict=True):
        assert (file.parent.name, file.name) == (f"episode_{episode:04d}", f"frame_{t:04d}.png")
        image = _read_png(file).astype(int)
        assert image.std() > 20  # not blank, not uniform
        drawer.pose(pose, 0)
        tops = np.concatenate(
            [pose["agent_pos"][0], np.full((4, 1), HEIGHT + env.robot.radius)], axis=1
        )
        for col, row in np.round(drawer.project(tops)).astype(int):
            r, g, b = image[row, col]
            assert b > 120 and b > r + 60, (file.name, col, row, (r, g, b))  # robot blue
        evader = [*pose["evader_pos"][0], HEIGHT + env.robot.radius]
        col, row = np.round(drawer.project(np.array(evader))).astype(int)
        r, g, b = image[row, col]
        assert r > 120 and r > b + 60, (file.name, "evader", (r, g, b))  # evader red
    drawer.close()


def test_render_mp4_when_a_writer_is_installed(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    path = tmp_path / "run.mcap"
    _record(path, "discovery", num_envs=1, episodes=1, max_steps=5)
    (video,) = render(read_recording(path), tmp_path / "run.mp4", width=160, height=160)
    assert video.stat().st_size > 1000
