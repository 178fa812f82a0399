"""Recording episodes to MCAP: round trip, plain-MCAP view, crash safety, CLI."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import random_actions
from mcap.reader import make_reader
from mcap.writer import Writer

import swarm_mj
from swarm_mj.record import EpisodeWriter, McapEpisodeSink, RecordingError, read_recording
from swarm_mj.record.cli import main_record, main_replay
from swarm_mj.record.replay import verify
from swarm_mj.record.writer import record_episodes

REPO = Path(__file__).resolve().parent.parent


def _record(path, task="discovery", num_envs=1, episodes=2, max_steps=12, seed=0, **kw):
    env = swarm_mj.make_env(task, num_envs=num_envs, seed=seed, max_steps=max_steps, **kw)
    rng = np.random.default_rng(seed)
    record_episodes(env, lambda obs, pos: random_actions(env, rng), episodes, path, seed)
    return env


def test_round_trip_field_by_field(tmp_path):
    """What the file holds equals what the env produced, every field of every step."""
    env = swarm_mj.make_env("pursuit", num_envs=2, seed=3, max_steps=7)
    rng = np.random.default_rng(0)
    path = tmp_path / "run.mcap"
    produced = []
    with EpisodeWriter(path, env, metadata={"run": "round-trip"}) as writer:
        obs, _ = env.reset(seed=5)
        writer.write_reset(obs, seed=5, label="policy", iteration=4)
        first_state = env.get_state()
        reset_obs = obs.copy()
        for _ in range(17):  # 2 full episodes per world, then 3 steps of a third
            actions = random_actions(env, rng)
            obs, rewards, terminated, truncated, info = env.step(actions)
            comms = {
                "latents": rng.normal(size=(2, 4, 3)).astype(np.float32),
                "recon_error": rng.random((2, 4)).astype(np.float32),
                "ood": rng.random((2, 4)) > 0.5,
            }
            writer.write_step(actions, obs, rewards, terminated, truncated, info, **comms)
            produced.append(
                {
                    "actions": actions,
                    "obs": obs.copy(),
                    "rewards": rewards.copy(),
                    "terminated": terminated.copy(),
                    "truncated": truncated.copy(),
                    "diverged": info["diverged"].copy(),
                    "final_obs": info["final_obs"].copy(),
                    "episode_return": info["episode_return"].copy(),
                    "episode_length": info["episode_length"].copy(),
                    "reward_terms": {k: v.copy() for k, v in info["reward_terms"].items()},
                    "events": {k: np.asarray(v).copy() for k, v in info["events"].items()},
                    "pose": {
                        "agent_pos": env.sim.agent_pos(),
                        "agent_vel": env.sim.agent_vel(),
                        "agent_yaw": env.sim.agent_yaw(),
                        "evader_pos": env.sim.evader_pos(),
                        "obstacles": env.sim.mocap_pos[:, env.sim.obstacle_mocap, :2].copy(),
                        "qpos": env.sim.qpos.copy(),
                    },
                    **comms,
                }
            )

    rec = read_recording(path)
    assert rec.complete and rec.problem is None
    assert rec.config == json.loads(json.dumps(env.config_dict()))
    m = rec.metadata
    assert (m["task"], m["robot"], m["num_envs"], m["n_agents"]) == ("pursuit", "disc", "2", "4")
    assert json.loads(m["seed"]) == 3
    assert set(rec.versions) >= {"swarm_mj", "mujoco", "mcap", "numpy"}
    assert rec.extra == {"run": "round-trip"}
    assert rec.scene_xml == env.scene.xml
    assert rec.robot_file == ("disc.xml", env.robot.xml)

    (reset,) = rec.resets
    assert reset["seed"] == 5 and reset["label"] == "policy" and reset["iteration"] == 4
    assert np.array_equal(reset["obs"], reset_obs) and reset["obs"].dtype == np.float32
    steps = rec.steps
    assert len(steps) == len(produced) == 17
    for k, (logged, want) in enumerate(zip(steps, produced, strict=True)):
        assert logged["step"] == k
        for key in (
            "actions",
            "obs",
            "rewards",
            "terminated",
            "truncated",
            "diverged",
            "episode_return",
            "episode_length",
            "latents",
            "recon_error",
            "ood",
        ):
            assert np.array_equal(logged[key], want[key]), (k, key)
        for group in ("reward_terms", "events"):
            assert logged[group].keys() == want[group].keys()
            for name in want[group]:
                assert np.array_equal(logged[group][name], want[group][name]), (k, name)
        for name, value in want["pose"].items():
            assert np.array_equal(logged["pose"][name], value), (k, name)
        done = want["terminated"] | want["truncated"]
        if done.any():
            assert np.array_equal(logged["final_obs"], want["final_obs"])
        else:
            assert logged["final_obs"] is None
        assert logged["t"].tolist() == [k % 7] * 2
    snapshots = rec.snapshots
    assert [s["reason"] for s in snapshots] == ["reset", "autoreset", "autoreset"]
    assert [s["step"] for s in snapshots] == [0, 7, 14]
    state = snapshots[0]["state"]
    assert state["rng"] == first_state["rng"]
    assert np.array_equal(state["physics"], first_state["physics"])
    assert np.array_equal(state["task"]["_heading"], first_state["task"]["_heading"])

    # episodes: ids in order of their first step, returns as the env reported them
    assert [(e.episode, e.world, e.steps) for e in rec.episodes] == [
        (0, 0, 7),
        (1, 1, 7),
        (2, 0, 7),
        (3, 1, 7),
        (4, 0, 3),
        (5, 1, 3),
    ]
    assert [e.complete for e in rec.episodes] == [True] * 4 + [False] * 2
    assert rec.episodes[4].ended and rec.episodes[4].reason == "recording stopped"
    ends = [s for s in produced if (s["terminated"] | s["truncated"]).any()]
    assert rec.episodes[2].episode_return == float(ends[1]["episode_return"][0])
    assert all(e.label == "policy" and e.iteration == 4 and e.seed == 5 for e in rec.episodes)


def test_plain_mcap_reader_sees_foxglove_scene(tmp_path):
    """The Foxglove channels, found with the plain mcap reader: exact schema names, in
    protobuf with the SDK's schemas, one scene message per control step, zstd chunks,
    metadata and attachments. (Their contents: tests/test_mcap_views.py.)"""
    from foxglove.messages import SceneUpdate

    path = tmp_path / "scene.mcap"
    _record(path, "flocking", num_envs=2, episodes=2, max_steps=6)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        scene = channels["/foxglove/scene"]
        assert summary.schemas[scene.schema_id].name == "foxglove.SceneUpdate"
        assert summary.schemas[scene.schema_id].encoding == "protobuf"
        assert summary.schemas[scene.schema_id].data == SceneUpdate.get_schema().data
        assert scene.message_encoding == "protobuf"
        tf = channels["/foxglove/tf"]
        assert summary.schemas[tf.schema_id].name == "foxglove.FrameTransforms"
        for world in (0, 1):
            poses = channels[f"/world_{world}/poses"]
            assert summary.schemas[poses.schema_id].name == "foxglove.PosesInFrame"
            assert json.loads(poses.metadata["names"])[:5] == [
                *(f"agent_{k}" for k in range(4)),
                "obstacle_0",
            ]
            lidar = channels[f"/world_{world}/lidar"]
            assert summary.schemas[lidar.schema_id].name == "foxglove.PointCloud"
        counts = summary.statistics.channel_message_counts
        assert counts[scene.id] == counts[channels["/swarm/step"].id] == 12
        assert counts[channels["/world_1/poses"].id] == 12
        assert counts[channels["/foxglove/arena"].id] == counts[tf.id] == 1
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert {a.name for a in reader.iter_attachments()} == {"scene.xml", "robot/disc.xml"}
        assert "swarm_mj" in {m.name for m in reader.iter_metadata()}


def test_every_episode_end_is_on_disk_before_close(tmp_path):
    """Flushed at each episode end: a reader sees the finished episode while the writer
    is still open (as after a crash)."""
    env = swarm_mj.make_env("discovery", seed=0, max_steps=5)
    rng = np.random.default_rng(0)
    path = tmp_path / "open.mcap"
    writer = EpisodeWriter(path, env)
    obs, _ = env.reset(seed=0)
    writer.write_reset(obs, seed=0)
    for _ in range(7):
        a = random_actions(env, rng)
        writer.write_step(a, *env.step(a))
    rec = read_recording(path)
    assert not rec.complete
    assert [e.complete for e in rec.episodes] == [True]
    assert len(rec.steps) == 5  # the two steps of the next episode are still in memory
    writer.close()
    assert read_recording(path).complete


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / "kept.mcap"
    path.write_bytes(b"precious")
    env = swarm_mj.make_env("discovery", seed=0)
    with pytest.raises(FileExistsError, match="--force"):
        EpisodeWriter(path, env)
    assert path.read_bytes() == b"precious"
    EpisodeWriter(path, env, force=True).close()
    assert read_recording(path).complete


def test_sink_records_training_evaluation_episodes(tmp_path):
    evaluate = pytest.importorskip("training.evaluate")
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0, max_steps=6)
    rng = np.random.default_rng(0)
    sink = McapEpisodeSink(tmp_path / "eval.mcap")
    act = lambda obs, pos: random_actions(env, rng)  # noqa: E731
    evaluate.run_episodes(env, act, 11, 6, sink, label="policy", iteration=3)
    evaluate.run_episodes(env, act, 11, 6, sink, label="random", iteration=3)
    sink.close()
    rec = read_recording(tmp_path / "eval.mcap")
    assert [r["label"] for r in rec.resets] == ["policy", "random"]
    assert [(e.label, e.world, e.complete) for e in rec.episodes] == [
        ("policy", 0, True),
        ("policy", 1, True),
        ("random", 0, True),
        ("random", 1, True),
    ]
    assert all(e.seed == 11 and e.iteration == 3 for e in rec.episodes)
    from swarm_mj.record.replay import verify

    assert verify(rec).exact


def _recorder(path: Path, episodes: int) -> subprocess.Popen:
    code = (
        "import sys; from swarm_mj.record.cli import main_record; "
        "sys.exit(main_record(sys.argv[1:]))"
    )
    args = [
        "--task",
        "discovery",
        "--episodes",
        str(episodes),
        "--max-steps",
        "10",
        "--seed",
        "1",
        "--out",
        str(path),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def test_sigkill_mid_recording_loses_only_the_chunk_in_progress(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    proc = _recorder(path, episodes=100_000)
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if proc.poll() is not None:
                pytest.fail(f"recorder exited early: {proc.stderr.read().decode()}")
            try:
                if sum(e.complete for e in read_recording(path).episodes) >= 4:
                    break
            except RecordingError:
                continue  # not even the metadata yet
        else:
            pytest.fail("the recorder wrote no 4 episodes within 60 s")
        time.sleep(0.05)  # kill it mid-episode, most likely mid-chunk
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    rec = read_recording(path)
    assert not rec.complete
    complete = [e for e in rec.episodes if e.complete]
    assert len(complete) >= 4
    # every episode before the last one is complete, with all of its steps
    assert all(e.complete and e.steps == 10 for e in rec.episodes[:-1])
    assert len(rec.steps) >= 10 * len(complete)
    assert main_replay([str(path), "--verify"]) == 2  # cut off: said so, after the summary
    out, err = capsys.readouterr()
    assert "is incomplete" in err and err.count("\n") == 1
    assert "INCOMPLETE" in out and "Lost: what the writer logged after that" in out
    assert "verify: exact" in out  # the recovered steps re-simulate exactly


def test_truncated_files_recover_or_fail_in_one_line(tmp_path, capsys):
    whole = tmp_path / "whole.mcap"
    _record(whole, episodes=3, max_steps=8)
    data = whole.read_bytes()
    n_complete = []
    for cut in [0, 3, 8, 40, 200] + list(range(400, len(data), len(data) // 23)):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        try:
            rec = read_recording(part)
        except RecordingError as err:
            assert str(part) in str(err) and "\n" not in str(err)
            assert main_replay([str(part)]) == 2
            err_out = capsys.readouterr().err
            assert err_out.count("\n") == 1 and "Traceback" not in err_out
            continue
        assert not rec.complete and rec.lost()
        n_complete.append(sum(e.complete for e in rec.episodes))
        assert all(e.steps == 8 for e in rec.episodes if e.complete)
        assert main_replay([str(part)]) == 2
        out, err = capsys.readouterr()
        assert "INCOMPLETE" in out and err.count("\n") == 1 and "Traceback" not in err
    assert n_complete == sorted(n_complete) and n_complete[-1] >= 2
    # a flipped byte in any one chunk loses that chunk only: the chunks after it are read
    with open(whole, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    # the chunks: the reset and the first step (then the channel table), the rest of
    # episode 0, episodes 1 and 2 (each opening with the state it starts from), the state
    # after the last episode
    assert len(chunks) == 5
    lost_episode = [0, 0, 1, 2, None]
    resimulated = [16, 17, 16, 16, 24]
    for k, chunk in enumerate(chunks):
        corrupt = bytearray(data)
        corrupt[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
        bad = tmp_path / f"corrupt{k}.mcap"
        bad.write_bytes(bytes(corrupt))
        rec = read_recording(bad)
        assert not rec.complete and rec.chunks == 4 and len(rec.lost_chunks) == 1
        assert "checksum" in rec.problem or "decompress" in rec.problem or "damaged" in rec.problem
        kept = [e.episode for e in rec.episodes if e.complete]
        assert kept == [e for e in (0, 1, 2) if e != lost_episode[k]], (k, kept)
        assert "Lost 1 damaged chunk" in rec.lost() and "steps" in rec.lost()
        report = verify(rec)
        assert report.exact and report.steps == resimulated[k], (k, report.deviations)
        assert main_replay([str(bad)]) == 2
        out, err = capsys.readouterr()
        assert "damaged" in out and err.count("\n") == 1
        # killed later (no summary, so no chunk index and no repeated channel records):
        # still every intact chunk after the damaged one
        cut = tmp_path / f"corrupt{k}-cut.mcap"
        cut.write_bytes(bytes(corrupt[: chunks[-1].chunk_start_offset + 40]))
        rec = read_recording(cut)
        assert [e.episode for e in rec.episodes if e.complete] == kept, k
        assert verify(rec).exact


def test_a_damaged_chunk_of_a_cut_off_file_is_skipped_by_scanning(tmp_path):
    """No footer, so no chunk index: a chunk whose length field is damaged is skipped by
    scanning for the next chunk whose checksum holds."""
    whole = tmp_path / "whole.mcap"
    _record(whole, episodes=4, max_steps=6)
    data = whole.read_bytes()
    with open(whole, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    # chunks: reset and first step, the rest of episode 0, episodes 1, 2, 3, the last state
    cut = bytearray(data[: chunks[4].chunk_start_offset + 50])  # killed inside episode 3
    cut[chunks[2].chunk_start_offset + 8] ^= 0x40  # episode 1's chunk length: past the end
    path = tmp_path / "cut.mcap"
    path.write_bytes(bytes(cut))
    rec = read_recording(path)
    assert not rec.complete and not rec.finished and len(rec.lost_chunks) == 1
    assert [e.episode for e in rec.episodes if e.complete] == [0, 2]
    assert rec.lost_chunks[0].offset == chunks[2].chunk_start_offset
    assert rec.lost_chunks[0].end == chunks[3].chunk_start_offset
    assert verify(rec).exact


def test_trailing_bytes_or_a_second_copy_are_reported(tmp_path, capsys):
    whole = tmp_path / "whole.mcap"
    _record(whole, episodes=1, max_steps=4)
    data = whole.read_bytes()
    for name, tail, words in (
        ("garbage", b"\x00junk after the end", "garbage"),
        ("twice", data, "a second MCAP file appended"),
    ):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data + tail)
        rec = read_recording(path)
        assert not rec.complete and rec.trailing_bytes == len(tail)
        assert words in rec.problem
        assert [e.complete for e in rec.episodes] == [True]  # the first copy is all there
        assert main_replay([str(path)]) == 2
        out, err = capsys.readouterr()
        assert "INCOMPLETE" not in out or "more bytes" in out
        assert words in err and err.count("\n") == 1


def test_foreign_files_get_one_clear_error(tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not an mcap file\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:  # a valid MCAP file of someone else's
        w = Writer(f)
        w.start()
        channel = w.register_channel(
            "/chatter", "json", w.register_schema("x", "jsonschema", b"{}")
        )
        w.add_message(channel, 1, b'{"a": 1}', 1)
        w.finish()
    cases = {
        text: "not an MCAP file",
        empty: "empty",
        other: "not a swarm-mj recording",
        tmp_path / "missing.mcap": "cannot open",
    }
    for path, words in cases.items():
        with pytest.raises(RecordingError, match=words):
            read_recording(path)
        assert main_replay([str(path), "--verify"]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1 and "Traceback" not in err


def test_cli_record_then_replay(tmp_path, capsys):
    out = tmp_path / "episodes" / "cli.mcap"
    args = [
        "--task",
        "flocking",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--out",
        str(out),
        "--max-steps",
        "9",
        "--num-envs",
        "2",
        "--n-agents",
        "3",
        "--set",
        "n_obstacles=2",
    ]
    assert main_record(args) == 0
    assert "recorded 4 episodes" in capsys.readouterr().out
    assert main_record(args) == 2  # never clobbers
    assert "exists" in capsys.readouterr().err
    assert main_record([*args, "--force"]) == 0
    capsys.readouterr()
    assert main_replay([str(out)]) == 0
    text = capsys.readouterr().out
    for words in (
        "complete",
        "flocking (flocking-v1)",
        "2 world(s) x 3 agents",
        "4 (4 complete)",
        "18 control steps",
        "/foxglove/scene",
        "foxglove.SceneUpdate",
        "scene.xml",
        "n_obstacles=2",
        "mujoco",
    ):
        assert words in text, words
    assert main_record(["--task", "nope", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert main_record(["--set", "bogus=1", "--out", str(tmp_path / "y.mcap")]) == 2
    assert "bogus" in capsys.readouterr().err


def test_cli_checkpoint_policy_needs_the_training_hook(tmp_path, capsys):
    fake = tmp_path / "checkpoint.pt"
    fake.write_bytes(b"not a checkpoint")
    assert main_record(["--policy", str(fake), "--out", str(tmp_path / "c.mcap")]) == 2
    err = capsys.readouterr().err
    assert "--policy" in err and err.count("\n") == 1
    assert (
        main_record(["--policy", str(tmp_path / "absent.pt"), "--out", str(tmp_path / "d.mcap")])
        == 2
    )
    assert "no such checkpoint" in capsys.readouterr().err
