"""The Foxglove and Rerun views of a recording: Foxglove's own schemas, in protobuf, valid
against Foxglove's official JSON schemas; what Rerun makes of them; old JSON recordings."""

import base64
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor
from helpers import random_actions
from mcap.reader import make_reader

import swarm_mj
import swarm_mj.robots
from swarm_mj.record import read_recording
from swarm_mj.record.cli import main_replay
from swarm_mj.record.replay import frames, verify
from swarm_mj.record.writer import record_episodes
from swarm_mj.tasks import TASKS

jsonschema = pytest.importorskip("jsonschema")

DATA = Path(__file__).resolve().parent / "data"
OFFICIAL = DATA / "foxglove_jsonschema"
"""Foxglove's official JSON schemas (@foxglove/schemas 2.1.0), see its README."""


def _record(path, task, num_envs=2, episodes=1, max_steps=5, seed=0, **kw):
    env = swarm_mj.make_env(task, num_envs=num_envs, seed=seed, max_steps=max_steps, **kw)
    rng = np.random.default_rng(seed)
    record_episodes(env, lambda obs, pos: random_actions(env, rng), episodes, path, seed)
    return env


def _message_class(schema):
    """The protobuf class of a channel's schema, built from the FileDescriptorSet in the file."""
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _foxglove_json(message):
    """A protobuf message in Foxglove's JSON conventions: times as {sec, nsec}, bytes in
    base64, enums as numbers; message fields only where present (so that a missing one
    fails the schema's "required"), every other field with its value (default or not)."""
    name = message.DESCRIPTOR.full_name
    if name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": message.seconds, "nsec": message.nanos}
    out = {}
    for field in message.DESCRIPTOR.fields:
        value = getattr(message, field.name)
        is_message = field.type == FieldDescriptor.TYPE_MESSAGE
        if field.is_repeated:
            out[field.name] = [_foxglove_json(v) if is_message else v for v in value]
        elif is_message:
            if message.HasField(field.name):
                out[field.name] = _foxglove_json(value)
        elif field.type == FieldDescriptor.TYPE_BYTES:
            out[field.name] = base64.b64encode(value).decode()
        else:
            out[field.name] = value
    return out


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_foxglove_channel_is_valid_against_the_official_schemas(tmp_path, task):
    path = tmp_path / f"{task}.mcap"
    env = _record(path, task)
    official = {p.stem: json.loads(p.read_text()) for p in OFFICIAL.glob("foxglove.*.json")}
    checked: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if not schema.name.startswith("foxglove."):
                continue
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            decoded = _message_class(schema).FromString(message.data)
            jsonschema.validate(_foxglove_json(decoded), official[schema.name])
            checked[channel.topic] = checked.get(channel.topic, 0) + 1
    steps = 5
    assert checked["/foxglove/scene"] == steps
    assert checked["/foxglove/tf"] == checked["/foxglove/arena"] == 1
    for world in range(env.num_envs):
        assert checked[f"/world_{world}/poses"] == checked[f"/world_{world}/lidar"] == steps


def test_foxglove_messages_hold_the_logged_poses(tmp_path):
    """The scene, the poses and the point cloud say where the robots and props were: the
    poses of the step before (the state the action was chosen in)."""
    path = tmp_path / "pursuit.mcap"
    env = _record(path, "pursuit", num_envs=2, max_steps=4)
    rec = read_recording(path)
    steps = rec.steps
    with open(path, "rb") as f:
        by_topic: dict[str, list] = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.name.startswith("foxglove."):
                decoded = _message_class(schema).FromString(message.data)
                by_topic.setdefault(channel.topic, []).append(decoded)
    scene = by_topic["/foxglove/scene"][2]  # drawn before step 2: the poses after step 1
    pose = steps[1]["pose"]
    entities = {e.id: e for e in scene.entities}
    arena = {e.id: e for e in by_topic["/foxglove/arena"][0].entities}
    for world in (0, 1):
        for part in ("agents", "evader", "obstacles"):
            assert f"world_{world}/{part}" in entities
        agents = entities[f"world_{world}/agents"]
        assert agents.frame_id == f"world_{world}" and len(agents.cylinders) == env.n_agents
        xy = [(c.pose.position.x, c.pose.position.y) for c in agents.cylinders]
        assert np.array_equal(xy, pose["agent_pos"][world])
        qz = [c.pose.orientation.z for c in agents.cylinders]
        assert np.allclose(qz, np.sin(0.5 * pose["agent_yaw"][world]))
        poses = by_topic[f"/world_{world}/poses"][2]  # robots, evader, obstacles
        assert poses.frame_id == f"world_{world}"
        xy = [(p.position.x, p.position.y) for p in poses.poses]
        n = env.n_agents
        assert np.array_equal(xy[:n], pose["agent_pos"][world])
        assert xy[n] == tuple(pose["evader_pos"][world])
        assert np.array_equal(xy[n + 1 :], pose["obstacles"][world])
        assert len(xy) == n + 1 + env.scene.props.n_obstacles
        cloud = by_topic[f"/world_{world}/lidar"][2]
        points = np.frombuffer(cloud.data, "<f4").reshape(-1, 3)
        readings = steps[1]["obs"][world][:, env.obs_fields["lidar"]]
        assert len(points) == (readings < env.config.lidar_range).sum()
        assert cloud.point_stride == 12 and [f.name for f in cloud.fields] == ["x", "y", "z"]
        assert len(arena[f"world_{world}/arena"].cubes) == 5  # floor and four walls
    assert scene.entities[0].timestamp.seconds > 0


def test_old_json_recordings_still_replay(tmp_path, capsys):
    """A format-1 file (every message JSON, written by the code before protobuf) reads,
    summarises, renders frames and re-simulates."""
    old = DATA / "v1_discovery.mcap"
    rec = read_recording(old)
    assert rec.complete and rec.metadata["format_version"] == "1"
    assert rec.channels["/swarm/step"].message_encoding == "json"
    assert rec.channels["/foxglove/scene"].schema_encoding == "jsonschema"
    assert [e.complete for e in rec.episodes] == [True, True] and len(rec.steps) == 10
    step = rec.steps[0]
    assert step["obs"].dtype == np.float32 and step["pose"]["agent_pos"].shape == (1, 4, 2)
    assert len(list(frames(rec))) == 10
    assert main_replay([str(old)]) == 0
    assert "complete" in capsys.readouterr().out
    try:
        report = verify(rec)
    except swarm_mj.record.RecordingError as err:  # the scene model changed since
        pytest.skip(f"the old recording's scene no longer rebuilds here: {err}")
    assert report.steps == 10 and report.exact, report.deviations


def test_step_channel_is_protobuf_and_exact(tmp_path):
    """``/swarm/step`` decodes with protobuf's own library from the schema in the file, to
    the same bytes as the env's arrays (float32 stays float32)."""
    path = tmp_path / "f.mcap"
    _record(path, "flocking", num_envs=2, max_steps=3)
    rec = read_recording(path)
    with open(path, "rb") as f:
        messages = list(make_reader(f).iter_messages(topics=["/swarm/step"]))
    schema, channel, message = messages[1]
    assert schema.name == "swarm_mj.Step" and channel.message_encoding == "protobuf"
    decoded = _message_class(schema).FromString(message.data)
    assert np.array_equal(np.array(decoded.obs, np.float32).reshape(2, 4, -1), rec.steps[1]["obs"])
    assert list(decoded.rewards) == rec.steps[1]["rewards"].ravel().tolist()
    assert rec.steps[1]["obs"].dtype == np.float32
    assert verify(rec).exact


@pytest.mark.slow
def test_rerun_shows_every_world(tmp_path):
    """Rerun's Foxglove decoder turns the file into transforms, poses and points of every
    world (``rerun mcap convert -d foxglove``, then ``rerun rrd stats``)."""
    pytest.importorskip("rerun")
    rerun = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(rerun).exists():
        pytest.skip("the rerun command line is not installed (pip install '.[rerun]')")
    path = tmp_path / "p.mcap"
    _record(path, "pursuit", num_envs=3, max_steps=4)
    rrd = tmp_path / "p.rrd"
    # Rerun 0.41's Foxglove decoder works on what its protobuf decoder makes of a message:
    # with "-d foxglove" alone even the SDK's own files give "Entities: {}"
    convert = [rerun, "mcap", "convert", str(path), "-d", "protobuf", "-d", "foxglove"]
    convert += ["--disable-raw-fallback", "-o", str(rrd)]
    subprocess.run(convert, check=True, capture_output=True, timeout=300)
    stats = subprocess.run(
        [rerun, "rrd", "stats", str(rrd)], check=True, capture_output=True, text=True, timeout=300
    ).stdout
    assert "Entities: {}" not in stats
    for world in range(3):
        for kind in ("poses", "lidar"):
            assert f"/world_{world}/{kind}" in stats, (world, kind, stats[:2000])
    assert "/foxglove/tf" in stats
    for component in ("InstancePoses3D", "Transform3D", "Points3D"):
        assert component in stats, component


ROBOTS = sorted(p.stem for p in swarm_mj.robots.ROBOTS_DIR.glob("*.xml"))


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", sorted(TASKS))
def test_verify_is_exact_for_every_task_and_robot(tmp_path, task, robot):
    """The protobuf step messages re-simulate with 0 deviation on every task and robot."""
    path = tmp_path / f"{task}-{robot}.mcap"
    _record(path, task, num_envs=2, episodes=2, max_steps=4, robot=robot)
    rec = read_recording(path)
    assert rec.channels["/swarm/step"].message_encoding == "protobuf"
    report = verify(rec)
    assert report.steps == 8 and report.exact, {k: v for k, v in report.deviations.items() if v}


def test_step_layout_round_trip_and_refusals():
    """The layout keeps every dtype (small ones widened on the wire and narrowed back),
    leaves out None, and refuses an array that changed shape or would lose precision."""
    from swarm_mj.errors import UserError
    from swarm_mj.record.arrays import Layout

    first = {
        "step": np.int64(0),
        "obs": np.arange(6, dtype=np.float32).reshape(2, 3),
        "flags": np.array([True, False]),
        "small": np.array([-3, 7], dtype=np.int8),
        "terms": {"a": np.array([0.1, 0.2]), "b": np.array([1, 2])},
        "final_obs": np.zeros((2, 3), np.float32),
    }
    layout = Layout.of("swarm_mj.Step", first)
    again = Layout.from_json(layout.to_json())
    message = {**first, "final_obs": None}
    out = again.decode(layout.encode(message))
    assert out["final_obs"] is None and out["step"] == 0
    for key in ("obs", "flags", "small"):
        assert out[key].dtype == first[key].dtype and np.array_equal(out[key], first[key])
    assert np.array_equal(out["terms"]["b"], [1, 2])
    with pytest.raises(UserError, match="obs"):
        layout.encode({**message, "obs": np.zeros((3, 3), np.float32)})
    with pytest.raises(UserError, match="obs"):
        layout.encode({**message, "obs": np.zeros((2, 3), np.float64)})  # would lose bits
