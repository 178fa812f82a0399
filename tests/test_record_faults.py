"""Bad outputs and concurrent writers of ``record`` and ``replay``: one clear message, exit
status 2, before any work, and nothing already written changes."""

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import swarm_mj
from swarm_mj.errors import UserError
from swarm_mj.record import EpisodeWriter, RecordingError, read_recording
from swarm_mj.record.cli import main_record, main_replay
from swarm_mj.record.writer import OutputExistsError, OutputLockedError, record_episodes

REPO = Path(__file__).resolve().parent.parent


def _digest(path: Path) -> str:
    if path.is_dir():
        return ",".join(sorted(str(p.relative_to(path)) for p in path.rglob("*")))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _no_work(monkeypatch):
    """Fail the test if an env is built or a recording read: the check must come first."""

    def refuse(*args, **kwargs):
        raise AssertionError("the work started before the output was checked")

    monkeypatch.setattr(swarm_mj, "make_env", refuse)
    monkeypatch.setattr("swarm_mj.record.cli.read_recording", refuse)


def _one_line(err: str) -> None:
    assert err.count("\n") == 1 and "Traceback" not in err, err


def test_record_into_a_folder_that_cannot_be_made_fails_first(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    _no_work(monkeypatch)
    for out in (blocker / "sub" / "x.mcap", Path("/proc/swarm-mj-no/x.mcap")):
        assert main_record(["--out", str(out)]) == 2
        err = capsys.readouterr().err
        _one_line(err)
        assert "cannot create the folder" in err and "choose a path" in err
    assert blocker.read_text() == "not a folder"


def test_record_onto_a_folder_even_with_force(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "runs"
    (folder / "kept").mkdir(parents=True)
    before = _digest(folder)
    _no_work(monkeypatch)
    for extra in ([], ["--force"]):
        assert main_record(["--out", str(folder), *extra]) == 2
        err = capsys.readouterr().err
        _one_line(err)
        assert "is a folder" in err and str(folder / "episodes.mcap") in err
    assert _digest(folder) == before


def test_record_refuses_an_existing_file_before_the_work(tmp_path, monkeypatch, capsys):
    out = tmp_path / "kept.mcap"
    out.write_bytes(b"precious")
    _no_work(monkeypatch)
    assert main_record(["--out", str(out)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "exists" in err and "--force" in err
    assert out.read_bytes() == b"precious"
    with pytest.raises(OutputExistsError):  # a UserError and a FileExistsError
        raise OutputExistsError("x")
    assert issubclass(OutputExistsError, UserError) and issubclass(RecordingError, UserError)


def test_replay_render_into_an_unwritable_folder_fails_first(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    _no_work(monkeypatch)
    for out in (blocker / "frames", blocker / "video.mp4", Path("/proc/swarm-mj-no")):
        assert main_replay([str(tmp_path / "any.mcap"), "--render", str(out)]) == 2
        err = capsys.readouterr().err
        _one_line(err)
        assert "--render" in err and "cannot write" in err and "choose a folder" in err
        assert "EGL" not in err and "OSMesa" not in err
    assert main_replay([str(tmp_path / "any.mcap"), "--render", str(blocker)]) == 2
    assert "is a file" in capsys.readouterr().err


def _recorder(path: Path) -> subprocess.Popen:
    code = (
        "import sys; from swarm_mj.record.cli import main_record; "
        "sys.exit(main_record(sys.argv[1:]))"
    )
    args = ["--episodes", "100000", "--max-steps", "10", "--out", str(path)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def test_a_file_being_recorded_has_one_writer(tmp_path, capsys):
    """A second ``record`` of the same file, even with --force, is refused, names the
    process that holds it, and changes nothing of what the first has written."""
    path = tmp_path / "busy.mcap"
    proc = _recorder(path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if proc.poll() is not None:
                pytest.fail(f"recorder exited early: {proc.stderr.read().decode()}")
            try:
                if sum(e.complete for e in read_recording(path).episodes) >= 2:
                    break
            except RecordingError:
                continue
        else:
            pytest.fail("the recorder wrote no 2 episodes within 60 s")
        proc.send_signal(19)  # SIGSTOP: the file stays as it is while we try
        time.sleep(0.1)
        before = _digest(path)
        assert main_record(["--out", str(path), "--force", "--episodes", "1"]) == 2
        err = capsys.readouterr().err
        _one_line(err)
        assert f"being written by process {proc.pid}" in err
        env = swarm_mj.make_env("discovery", seed=0)
        with pytest.raises(OutputLockedError, match="being written"):
            EpisodeWriter(path, env, force=True)
        assert _digest(path) == before
    finally:
        proc.kill()
        proc.wait()
    # once the writer is gone (killed: the OS dropped its lock), --force may take the file
    env = swarm_mj.make_env("discovery", seed=0, max_steps=3)
    record_episodes(env, lambda obs, pos: 0 * pos, 1, path, 0, force=True)
    assert read_recording(path).complete
