"""Reliability, second round (issue 37): no command writes outside its output, a resume is
the run it continues, every failure of the machine is one line, what can be checked before
the work is, library errors name field, value and what is valid, and damaged results are
named.

Front-door cases assert the exit status, one line on stderr, no traceback, and that every
file already there keeps its hash; full disks are an injected ``OSError(ENOSPC)`` (and
``/dev/full`` for the MCAP writer's own I/O).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import swarm_mj
from swarm_mj import cli
from swarm_mj.comms import SetAutoencoder
from swarm_mj.errors import ConfigError, UserError, WriteError
from swarm_mj.robots import RobotContractError, load_robot
from tests.test_bad_input_training import PRETRAIN_TINY, TINY, run_cli, tree_hashes
from training import checkpoint as files
from training.experiments import common, decisive_report
from training.experiments.__main__ import main as experiments_main

REPO = Path(__file__).resolve().parents[1]
DISC = (REPO / "assets/robots/disc.xml").read_text()
LONG = "x" * 300


def refused(code: int, err: str, message: str) -> None:
    """Exit 2, one line naming ``message``, no traceback."""
    assert code == 2, err
    assert message in err, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


def no_temporaries(root: Path) -> None:
    assert not [p for p in root.rglob("*.tmp")], list(root.rglob("*.tmp"))


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A finished tiny Discovery run (2 iterations)."""
    root = tmp_path_factory.mktemp("reliability") / "run"
    assert cli.main(["train", "--out", str(root), "--steps", "40", *TINY]) == 0
    return root


def copy_run(run: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(".lock"))
    return copy


# ---------------------------------------------------------------------- 1. outputs
def _page(docs: Path) -> None:
    (docs / "figures").mkdir(parents=True)
    shutil.copy(REPO / "docs/results.md", docs / "results.md")
    (docs / "figures" / "plateau.png").write_bytes(b"\x89PNG a figure")


def test_a_report_over_no_results_refuses_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """The issue's example: the default --docs (./docs) is left as it is."""
    monkeypatch.chdir(tmp_path)
    _page(tmp_path / "docs")
    (tmp_path / "empty").mkdir()
    before = tree_hashes(tmp_path)
    code = experiments_main(["report", "--budget", "decisive", "--out", "empty"])
    refused(code, capsys.readouterr().err, "no finished jobs under empty/decisive")
    assert tree_hashes(tmp_path) == before


def test_a_report_does_not_replace_a_page_of_other_results(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _page(tmp_path / "docs")
    done = tmp_path / "other/decisive/runs/x/DONE"
    done.parent.mkdir(parents=True)
    done.write_text(json.dumps({"job": {}}))
    before = tree_hashes(tmp_path)
    code = experiments_main(["report", "--budget", "decisive", "--out", "other"])
    refused(code, capsys.readouterr().err, "not the page this report made from other/decisive")
    assert tree_hashes(tmp_path) == before
    (tmp_path / "docs/results.md").unlink()  # figures without their page: not ours either
    with pytest.raises(UserError, match="holds figures of no page"):
        decisive_report.check_outputs(Path("other/decisive"), Path("docs"))
    decisive_report.check_outputs(Path("other/decisive"), Path("docs"), force=True)


def test_the_committed_report_passes_its_own_checks(monkeypatch):
    """``report --budget decisive --out results`` rebuilds docs/results.md without --force."""
    monkeypatch.chdir(REPO)
    decisive_report.check_outputs(Path("results/decisive"), Path("docs"))


def test_pretrain_does_not_replace_the_json_beside_its_codec(tmp_path, capsys):
    """``--out F.pt`` writes F.json too: another run's file there is refused, as is
    ``--out F.json`` (its metrics would replace the codec)."""
    (tmp_path / "config.json").write_text('{"train": {}}\n')
    before = tree_hashes(tmp_path)
    code, err = run_cli(["pretrain", "--out", str(tmp_path / "config.pt"), *PRETRAIN_TINY], capsys)
    refused(code, err, "config.json exists; pass --force")
    code, err = run_cli(["pretrain", "--out", str(tmp_path / "c.json"), *PRETRAIN_TINY], capsys)
    refused(code, err, "cannot end in .json")
    assert tree_hashes(tmp_path) == before


HOLDER = textwrap.dedent(
    """
    import sys
    from swarm_mj.outputs import hold
    with hold(sys.argv[1], what="run folder", folder=True):
        print("held", flush=True)
        sys.stdin.read()
    """
)


@pytest.mark.parametrize(
    "argv",
    [
        ["pretrain", "--out", "{run}/codec.pt", *PRETRAIN_TINY],
        ["record", "--out", "{run}/episodes/x.mcap", "--episodes", "1"],
        ["bench", "--json", "{run}/bench.json", "--num-envs", "1"],
    ],
    ids=["pretrain", "record", "bench"],
)
def test_no_command_writes_inside_a_run_folder_another_process_holds(tmp_path, capsys, argv):
    folder = tmp_path / "held"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        before = tree_hashes(tmp_path)
        code, err = run_cli([a.replace("{run}", str(folder)) for a in argv], capsys)
        refused(code, err, f"is in use by process {holder.pid}")
        assert tree_hashes(tmp_path) == before
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)


# ---------------------------------------------------------------------- 2. resume
def test_resume_and_evaluate_refuse_an_edited_config(run, tmp_path, capsys):
    copy = copy_run(run, tmp_path)
    config = json.loads((copy / "config.json").read_text())
    config["train"]["num_envs"] = 3
    (copy / "config.json").write_text(json.dumps(config))
    before = tree_hashes(copy)
    resume = ["train", "--out", str(copy), "--resume", "--steps", "80", "--quiet", "--no-record"]
    code, err = run_cli(resume, capsys)
    refused(code, err, "num_envs 2 in the checkpoint, 3 in the config")
    code, err = run_cli(["evaluate", str(copy), "--episodes", "2"], capsys)
    refused(code, err, "num_envs 2 in the checkpoint, 3 in the config")
    assert tree_hashes(copy) == before


def test_resume_refuses_a_checkpoint_of_another_task(run, tmp_path, capsys):
    other = tmp_path / "flocking"
    argv = ["train", "--out", str(other), "--task", "flocking", "--steps", "20", *TINY]
    assert cli.main(argv) == 0
    copy = copy_run(run, tmp_path)
    shutil.copy(other / "checkpoint.pt", copy / "checkpoint.pt")
    before = tree_hashes(copy)
    code, err = run_cli(["train", "--out", str(copy), "--resume", "--steps", "80", *TINY], capsys)
    refused(code, err, "task 'flocking' in the checkpoint, 'discovery' in the config")
    assert tree_hashes(copy) == before


def test_steps_below_what_the_run_did_are_refused(run, tmp_path, capsys):
    copy = copy_run(run, tmp_path)
    before = tree_hashes(copy)
    code, err = run_cli(["train", "--out", str(copy), "--resume", "--steps", "20", *TINY], capsys)
    refused(code, err, "below the 40 env steps this run has done")
    assert tree_hashes(copy) == before  # config.json not rewritten


def _robot_with_include(folder: Path) -> Path:
    """disc.xml with its actuators in parts/actuators.xml."""
    start, end = DISC.index("  <actuator>"), DISC.index("</actuator>") + len("</actuator>")
    (folder / "parts").mkdir(parents=True)
    (folder / "parts/actuators.xml").write_text(f"<mujoco>\n{DISC[start:end]}\n</mujoco>\n")
    robot = folder / "bot.xml"
    robot.write_text(DISC[:start] + '  <include file="parts/actuators.xml"/>' + DISC[end:])
    return robot


def test_the_robot_hash_covers_its_included_files(tmp_path, capsys):
    robot = _robot_with_include(tmp_path / "robot")
    run = tmp_path / "run"
    argv = ["train", "--out", str(run), "--robot", str(robot), "--steps", "20", *TINY]
    assert cli.main(argv) == 0
    part = tmp_path / "robot/parts/actuators.xml"
    part.write_text(part.read_text().replace('gear="1"', 'gear="2"', 1))
    before = tree_hashes(tmp_path)
    for argv in (
        ["train", "--out", str(run), "--resume", "--steps", "40", *TINY],
        ["evaluate", str(run), "--episodes", "2"],
    ):
        code, err = run_cli(argv, capsys)
        refused(code, err, "a file it includes changed since this run started")
    assert tree_hashes(tmp_path) == before


def test_the_robot_hash_of_a_file_without_includes_is_its_sha256():
    """Runs recorded before includes were hashed keep their robot record."""
    assert files.robot_sha256("disc") == files.sha256(REPO / "assets/robots/disc.xml")


# ---------------------------------------------------------------------- 3. the machine
def _failing_torch_save(monkeypatch, fail_at: int):
    """``torch.save`` in the run folder code: the ``fail_at``-th call writes a few bytes,
    then the disk is full."""
    real, calls = torch.save, []

    def save(payload, f, *args, **kwargs):
        calls.append(f)
        if len(calls) == fail_at:
            f.write(b"PK\x03\x04 half")
            enospc()
        return real(payload, f, *args, **kwargs)

    monkeypatch.setattr(files.torch, "save", save)


@pytest.mark.parametrize("fail_at", [1, 2], ids=["first checkpoint", "second checkpoint"])
def test_a_full_disk_mid_checkpoint_leaves_a_resumable_run(tmp_path, monkeypatch, capsys, fail_at):
    run, whole = tmp_path / "run", tmp_path / "whole"
    argv = ["train", "--steps", "60", *TINY]
    _failing_torch_save(monkeypatch, fail_at)
    code, err = run_cli([*argv, "--out", str(run)], capsys)
    refused(code, err, "No space left on device")
    assert f"{run / 'checkpoint.pt'}" in err
    no_temporaries(tmp_path)
    monkeypatch.undo()
    assert cli.main(["train", "--out", str(run), "--resume", *argv[1:]]) == 0
    assert cli.main([*argv, "--out", str(whole)]) == 0
    a = torch.load(run / "checkpoint.pt", weights_only=True)["agent"]
    b = torch.load(whole / "checkpoint.pt", weights_only=True)["agent"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]


def test_a_full_disk_writing_a_codec_keeps_the_old_one(tmp_path, monkeypatch):
    codec = SetAutoencoder(18, latent_dim=8, max_set_size=8, seed=0)
    path = codec.save(tmp_path / "codec.pt")
    before = tree_hashes(tmp_path)
    monkeypatch.setattr(torch, "save", lambda payload, f: (f.write(b"half"), enospc()))
    with pytest.raises(WriteError, match="No space left on device"):
        codec.save(path)
    assert tree_hashes(tmp_path) == before


def test_a_full_disk_writing_results_keeps_the_old_marker(tmp_path, monkeypatch):
    done = tmp_path / "job" / "DONE"
    common.write_json_atomic(done, {"job": {"kind": "train"}})
    before = tree_hashes(tmp_path)
    real = Path.write_text

    def write_text(self, text, *args, **kwargs):
        real(self, text[:10])
        enospc()

    monkeypatch.setattr(Path, "write_text", write_text)
    with pytest.raises(WriteError, match="No space left on device"):
        common.write_json_atomic(done, {"job": {"kind": "train"}, "result": {}})
    monkeypatch.undo()
    assert tree_hashes(tmp_path) == before


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_record_on_a_full_disk_is_one_line(tmp_path, capsys):
    """The MCAP writer's own I/O (the SDK reports it as a RuntimeError) on a real ENOSPC."""
    out = tmp_path / "full.mcap"
    out.symlink_to("/dev/full")
    code, err = run_cli(["record", "--out", str(out), "--force", "--episodes", "1"], capsys)
    refused(code, err, f"writing {out} failed")
    assert not out.exists() and not out.is_symlink()  # no partial file left


def test_record_with_an_injected_full_disk_is_one_line(tmp_path, monkeypatch, capsys):
    from swarm_mj.record import writer

    monkeypatch.setattr(writer.EpisodeWriter, "write_step", enospc)
    out = tmp_path / "x.mcap"
    code, err = run_cli(["record", "--out", str(out), "--episodes", "1"], capsys)
    refused(code, err, "No space left on device")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--out", "{tmp}/LONG/run", *TINY],
        ["pretrain", "--out", "{tmp}/LONG.pt", *PRETRAIN_TINY],
        ["record", "--out", "{tmp}/LONG.mcap", "--episodes", "1"],
        ["replay", "{tmp}/x.mcap", "--render", "{tmp}/LONG"],
        ["bench", "--json", "{tmp}/LONG.json", "--num-envs", "1"],
        ["evaluate", "{tmp}/LONG"],
        ["experiments", "novel-tasks", "--budget", "smoke", "--out", "{tmp}/LONG"],
    ],
    ids=lambda argv: argv[0],
)
def test_a_name_too_long_is_one_line_from_every_command(tmp_path, capsys, argv):
    argv = [a.replace("{tmp}", str(tmp_path)).replace("LONG", LONG) for a in argv]
    if argv[0] == "experiments":
        code, err = experiments_main(argv[1:]), capsys.readouterr().err
    else:
        code, err = run_cli(argv, capsys)
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "name" in err.lower() or "File name too long" in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--out", "/proc/swarm-mj-test/run", *TINY],
        ["pretrain", "--out", "/proc/swarm-mj-test/c.pt", *PRETRAIN_TINY],
        ["record", "--out", "/proc/swarm-mj-test/x.mcap", "--episodes", "1"],
    ],
    ids=lambda argv: argv[0],
)
def test_a_folder_that_cannot_be_made_is_one_line(capsys, argv):
    """Refused by the up-front check where the user may not write there, else (root) by
    the machine when the folder is made: one line either way."""
    code, err = run_cli(argv, capsys)
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "/proc/swarm-mj-test" in err
    assert not Path("/proc/swarm-mj-test").exists()


def test_ctrl_c_is_one_line_exit_130_and_the_run_resumes(tmp_path, monkeypatch, capsys):
    from training import train as trainer

    real, calls = trainer.collect_rollout, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer, "collect_rollout", interrupted)
    run = tmp_path / "run"
    code, err = run_cli(["train", "--out", str(run), "--steps", "80", *TINY], capsys)
    assert code == 130 and "interrupted" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
    no_temporaries(tmp_path)
    monkeypatch.undo()
    assert torch.load(run / "checkpoint.pt", weights_only=True)["iteration"] == 2
    assert cli.main(["train", "--out", str(run), "--resume", "--steps", "80", *TINY]) == 0


def test_ctrl_c_of_a_real_process_exits_130(tmp_path):
    out = tmp_path / "x.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm_mj.cli", "record", "--out", str(out), "--episodes", "9999"],
        stderr=subprocess.PIPE,
        text=True,
        # a terminal's foreground command: SIGINT at its default even when this test runs
        # under a shell that started it in the background, which leaves SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = 60
    while not out.exists() and deadline > 0 and proc.poll() is None:
        subprocess.run(["sleep", "0.2"])
        deadline -= 0.2
    proc.send_signal(2)  # SIGINT, as Ctrl-C sends
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


SCRIPT = Path(sys.executable).with_name("swarm-mj")
"""The console script of this environment's install."""


@pytest.mark.parametrize(
    "command",
    [
        [sys.executable, "-m", "swarm_mj.cli", "info"],
        [sys.executable, "-m", "training.train", "--help"],  # torch under training's guard
        pytest.param(
            [str(SCRIPT), "info"],
            marks=pytest.mark.skipif(not SCRIPT.exists(), reason="no console script here"),
        ),
    ],
)
def test_ctrl_c_while_a_command_starts_is_one_line_exit_130(command):
    """``import swarm_mj`` (mujoco, gymnasium) and torch take a second or more: a Ctrl-C
    then, before the command's own reporting is in place, still ends it with one line and
    130. The signal goes at a delay inside the imports on these machines; a command that
    finished before it is tried again with a shorter one."""
    for delay in (0.35, 0.2, 0.1):
        proc = subprocess.Popen(
            command,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        subprocess.run(["sleep", str(delay)])
        if proc.poll() is not None:  # done before the signal: too fast a machine for it
            proc.communicate()
            continue
        proc.send_signal(2)
        err = proc.communicate(timeout=60)[1]
        assert proc.returncode == 130, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert "interrupted (Ctrl-C)" in err, err
        return
    pytest.skip("every try finished before its signal")


def test_a_ctrl_c_between_the_guarded_imports_is_one_line_exit_130(tmp_path):
    """The stretch CI once hit by chance: ``swarm_mj``'s imports done, ``swarm_mj.cli``'s
    own imports under way, ``run_reporting`` not yet in place. A ``sitecustomize`` makes the
    Ctrl-C land there every time: the import of ``swarm_mj.flags`` raises it."""
    (tmp_path / "sitecustomize.py").write_text(
        textwrap.dedent(
            """
            import sys

            class CtrlCAtFlags:
                def find_spec(self, name, path=None, target=None):
                    if name == "swarm_mj.flags" and "swarm_mj" in sys.modules:
                        raise KeyboardInterrupt

            sys.meta_path.insert(0, CtrlCAtFlags())
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)])}
    done = subprocess.run(
        [sys.executable, "-m", "swarm_mj.cli", "info"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().splitlines() == [
        "swarm-mj: interrupted (Ctrl-C); what was written before is kept"
    ], done.stderr


def test_a_ctrl_c_raised_through_c_code_still_exits_130():
    """A KeyboardInterrupt that passes through code a C extension runs with ``PyRun_String``
    (as pybind11's ``py::exec`` does) sets CPython's ``_Py_UnhandledKeyboardInterrupt`` even
    when Python code catches it, and CPython then ends the process by SIGINT (-2) instead
    of the 130 a command returns. ``run_reporting`` clears it where it handles the Ctrl-C."""
    import ctypes

    from swarm_mj.errors import run_reporting

    flag = ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt")
    run_string = ctypes.pythonapi.PyRun_String
    run_string.restype = ctypes.py_object
    run_string.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]
    file_input = 257  # Py_file_input

    def a_command() -> int:
        run_string(b"raise KeyboardInterrupt", file_input, {}, {})
        return 0

    try:
        assert run_reporting("swarm-mj probe", a_command) == 130
        assert flag.value == 0
    finally:
        flag.value = 0  # or this test process itself would end by SIGINT


def test_a_program_of_its_own_gets_its_keyboard_interrupt(monkeypatch):
    from swarm_mj.errors import command_imports, command_started

    monkeypatch.setattr(sys, "argv", ["my_experiment.py"])
    assert command_started() is None
    with pytest.raises(KeyboardInterrupt), command_imports():
        raise KeyboardInterrupt
    monkeypatch.setattr(sys, "argv", ["/somewhere/bin/swarm-mj", "train"])
    assert command_started() == "swarm-mj"
    with pytest.raises(SystemExit) as stop, command_imports():
        raise KeyboardInterrupt
    assert stop.value.code == 130


def test_a_ctrl_c_python_would_drop_still_stops_the_command(capsys):
    """A SIGINT that lands in a weakref callback (importlib runs one at the end of every
    import) or a ``__del__`` is printed as "Exception ignored" and dropped by Python: the
    command went on (``record --episodes 9999`` for hours). It is raised again, once."""
    import weakref

    from swarm_mj.errors import run_reporting

    class Lock:
        pass

    def landed_in_the_callback(ref):
        raise KeyboardInterrupt  # where the signal handler ran

    steps = []

    def command():
        lock = Lock()
        ref = weakref.ref(lock, landed_in_the_callback)
        del lock  # the callback runs here; what it raises is unraisable
        for step in range(500):  # 5 s of recording
            time.sleep(0.01)
            steps.append(step)
        return 0 if ref() is None else 1

    other: list = []
    record = other.append
    hook = sys.unraisablehook
    sys.unraisablehook = record
    # Python's own SIGINT handler, as a command started from a terminal has it: a process
    # started in the background of a script inherits SIGINT ignored, and an ignored signal
    # is not raised again (``_thread.interrupt_main`` does nothing then)
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = run_reporting("swarm-mj record", command)
        assert sys.unraisablehook is record  # the hook there before is back
    finally:
        sys.unraisablehook = hook
        signal.signal(signal.SIGINT, handler)
    err = capsys.readouterr().err
    assert code == 130 and len(steps) < 10, (code, len(steps), err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not other  # nothing printed as ignored


def test_other_unraisable_exceptions_still_reach_the_hook_there_was():
    from swarm_mj.errors import ctrl_c_never_lost

    class Broken:
        def __del__(self):
            raise ValueError("a bug in a __del__")

    seen = []
    hook = sys.unraisablehook
    sys.unraisablehook = seen.append
    try:
        with ctrl_c_never_lost():
            Broken()
    finally:
        sys.unraisablehook = hook
    assert [type(u.exc_value) for u in seen] == [ValueError]


# ---------------------------------------------------------------------- 4. late refusals
def test_resume_after_deleted_episode_files_does_not_collide(tmp_path):
    run = tmp_path / "run"
    tiny = [a for a in TINY if a != "--no-record"]
    assert cli.main(["train", "--out", str(run), "--steps", "20", *tiny]) == 0
    assert cli.main(["train", "--out", str(run), "--resume", "--steps", "40", *tiny]) == 0
    (run / "episodes/eval-000.mcap").unlink()
    assert cli.main(["train", "--out", str(run), "--resume", "--steps", "60", *tiny]) == 0
    names = sorted(p.name for p in (run / "episodes").glob("*.mcap"))
    assert names == ["eval-001.mcap", "eval-002.mcap"]


def test_episode_file_names_never_collide(tmp_path):
    assert files.next_episode_file(tmp_path).name == "eval-000.mcap"
    for name in ("eval-000.mcap", "eval-007.mcap", "eval-notes.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert files.next_episode_file(tmp_path).name == "eval-008.mcap"


def test_a_team_too_large_is_refused_before_the_scene_compiles(monkeypatch, capsys):
    import swarm_mj.env

    def compiled(*args, **kwargs):
        raise AssertionError("the scene was compiled before the team was checked")

    monkeypatch.setattr(swarm_mj.env, "build_scene", compiled)
    with pytest.raises(ConfigError, match="cannot place 1007 entities"):
        swarm_mj.make_env("discovery", num_envs=1, n_agents=1000)
    code, err = run_cli(["run", "--n-agents", "1000", "--num-envs", "1"], capsys)
    refused(code, err, "cannot place")


# ---------------------------------------------------------------------- 5. library API
@pytest.mark.parametrize("seed", [2.5, -1, "3", True])
def test_reset_refuses_a_seed_that_is_not_a_natural_number(seed):
    env = swarm_mj.make_env("discovery", num_envs=1)
    with pytest.raises(ConfigError, match=f"seed = {seed!r} .* must be None or an integer >= 0"):
        env.reset(seed=seed)
    env.reset(seed=np.int64(3))  # numpy integers are integers


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.pop("rng"), "the state has no 'rng'"),
        (lambda s: s.update(physics=s["physics"].astype(np.float16)), "is float16; it must"),
        (lambda s: s.update(step=s["step"][:1]), "state['step'] has shape (1,)"),
        (lambda s: s.update(physics=s["physics"].tolist()), "is list; it must be a float64"),
    ],
    ids=["missing key", "float16 physics", "step shape", "not an array"],
)
def test_set_state_refuses_what_get_state_did_not_give(edit, message):
    env = swarm_mj.make_env("discovery", num_envs=2)
    env.reset(seed=0)
    state = env.get_state()
    edit(state)
    with pytest.raises(UserError, match=re.escape(message)):
        env.set_state(state)


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(3, np.float32), "action of agent_1 has shape (3,)"),
        ([[0.0, 0.0]], "action of agent_1 has shape (1, 2)"),
        ("left", "action of agent_1 has shape ()"),
    ],
)
def test_pettingzoo_names_the_agent_and_the_shape_of_a_wrong_action(action, message):
    from swarm_mj.pettingzoo import AgentActionError, parallel_env

    env = parallel_env("discovery")
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions["agent_1"] = action
    with pytest.raises(AgentActionError) as info:
        env.step(actions)
    assert message in str(info.value) and "shape (2,)" in str(info.value)


def test_a_robot_include_resolves_against_the_robot_folder(tmp_path, monkeypatch):
    robot = _robot_with_include(tmp_path / "robot")
    monkeypatch.chdir(tmp_path)  # not the robot's folder
    model = load_robot(robot)
    assert model.actuators == ("fx", "fy") and "<include" not in model.xml
    env = swarm_mj.make_env("discovery", num_envs=1, robot=str(robot))
    env.reset(seed=0)
    (tmp_path / "robot/parts/actuators.xml").unlink()
    with pytest.raises(RobotContractError, match='include file="parts/actuators.xml"> not found'):
        load_robot(robot)


# ---------------------------------------------------------------------- 6. damaged results
def test_a_damaged_done_is_named_and_the_plan_still_prints(tmp_path, capsys):
    shutil.copytree(REPO / "results/decisive", tmp_path / "decisive")
    done = next(iter(sorted((tmp_path / "decisive/runs").glob("*/DONE"))))
    done.write_bytes(done.read_bytes()[:100])  # truncated
    args = ["--budget", "decisive", "--out", str(tmp_path)]
    assert experiments_main(["decisive", *args, "--plan"]) == 0
    err = capsys.readouterr().err
    assert f"{done} is damaged" in err and "computed again" in err, err
    assert "Traceback" not in err and "D4: B =" in err
    before = tree_hashes(tmp_path)
    code = experiments_main(["report", *args, "--docs", str(tmp_path / "docs")])
    refused(code, capsys.readouterr().err, f"damaged result files: {done}")
    assert tree_hashes(tmp_path) == before


def test_a_damaged_metrics_line_is_named_and_the_plan_still_prints(tmp_path, capsys):
    shutil.copytree(REPO / "results/decisive", tmp_path / "decisive")
    metrics = tmp_path / "decisive/runs/discovery-n4-none-s0/metrics.jsonl"
    lines = metrics.read_text().splitlines()
    metrics.write_text("\n".join([*lines[:3], lines[3][:20], *lines[4:]]) + "\n")  # torn line 4
    args = ["--budget", "decisive", "--out", str(tmp_path)]
    assert experiments_main(["decisive", *args, "--plan"]) == 0
    err = capsys.readouterr().err
    assert f"{metrics} line 4 is damaged" in err and "computes the job again" in err, err
    assert "Traceback" not in err and "whole suite still to run" in err
    before = tree_hashes(tmp_path)
    code = experiments_main(["report", *args, "--docs", str(tmp_path / "docs")])
    refused(code, capsys.readouterr().err, f"{metrics} (line 4 is not JSON)")
    assert tree_hashes(tmp_path) == before


# ---------------------------------------------------------------------- outputs, again
def test_replay_render_does_not_replace_frames_or_an_mp4_without_force(tmp_path, capsys):
    mcap = tmp_path / "x.mcap"
    assert cli.main(["record", "--out", str(mcap), "--episodes", "1", "--max-steps", "3"]) == 0
    frames = tmp_path / "frames"
    (frames / "episode_0").mkdir(parents=True)
    (frames / "episode_0/frame_0000.png").write_bytes(b"earlier")
    (tmp_path / "v.mp4").write_bytes(b"earlier")
    for out in (frames, tmp_path / "v.mp4"):
        before = tree_hashes(tmp_path)
        code, err = run_cli(["replay", str(mcap), "--render", str(out)], capsys)
        refused(code, err, "pass --force")
        assert tree_hashes(tmp_path) == before


def test_report_figures_do_not_replace_pngs_without_force(tmp_path, capsys):
    figures = tmp_path / "figures"
    figures.mkdir()
    (figures / "learning_curves.png").write_bytes(b"earlier")
    before = tree_hashes(tmp_path)
    args = ["report", "--budget", "smoke", "--out", str(tmp_path / "results")]
    code = experiments_main([*args, "--figures", str(figures)])
    refused(code, capsys.readouterr().err, "pass --force")
    assert tree_hashes(tmp_path) == before


def test_python_m_training_train_reports_a_machine_failure_in_one_line(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "training.train", "--out", "/proc/swarm-mj-test/run", *TINY],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    refused(done.returncode, done.stderr, "/proc/swarm-mj-test")
