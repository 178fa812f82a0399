"""Tasks from outside the package: a plugin found through its entry point works wherever a
built-in task does, and each kind of broken plugin gives one line naming it while the
built-in tasks keep working.

A plugin is "installed" the way pip leaves it: its package and a ``*.dist-info`` folder
with ``entry_points.txt`` on ``sys.path`` (importlib.metadata finds entry points there), so
no pip install is needed. The good plugin is the worked example of docs/write-a-task.md.
"""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import swarm_mj
from swarm_mj import tasks
from swarm_mj.tasks import BUILTIN_TASKS, PLUGIN_ERRORS, TASKS, TaskPluginError

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "rally_task"


def _install(site: Path, dist: str, entry_points: dict[str, str], files: dict[str, str]) -> Path:
    """A package as pip installs it into ``site``: its files and its dist-info."""
    for name, text in files.items():
        (site / name).parent.mkdir(parents=True, exist_ok=True)
        (site / name).write_text(textwrap.dedent(text))
    info = site / f"{dist.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1.0\n")
    lines = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[swarm_mj.tasks]\n{lines}")
    return site


def _install_rally(site: Path) -> Path:
    shutil.copytree(EXAMPLE / "rally_task", site / "rally_task")
    return _install(site, "rally-task", {"rally": "rally_task:Rally"}, {})


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """Put a site folder on sys.path; afterwards drop what its plugins registered."""
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    before, errors = dict(TASKS), dict(PLUGIN_ERRORS)
    yield site
    TASKS.clear()
    TASKS.update(before)
    PLUGIN_ERRORS.clear()
    PLUGIN_ERRORS.update(errors)
    for module in [m for m in sys.modules if m.startswith(("rally_task", "broken_"))]:
        del sys.modules[module]
    import gymnasium

    gymnasium.registry.pop("swarm_mj/Rally-v1", None)


def _load(site: Path) -> dict:
    importlib.invalidate_caches()
    return tasks.load_plugins()


def test_a_plugin_task_is_found_and_works_like_a_built_in(plugins, capsys, tmp_path):
    _install_rally(plugins)
    assert list(_load(plugins)) == ["rally"]
    assert "rally" in TASKS and "rally" not in BUILTIN_TASKS
    env = swarm_mj.make_env("rally", num_envs=3, seed=0, max_steps=8)
    obs, _ = env.reset()
    marker = env.sim.target_xy()
    np.testing.assert_allclose(obs[..., env.obs_fields["slot"]], marker - env.agent_positions())
    _, rewards, *_, info = env.step(np.ones((3, 4, 2), np.float32))
    assert set(info["reward_terms"]) == {"closer"} and np.isfinite(rewards).all()

    from swarm_mj.cli import main

    assert main(["info"]) == 0
    assert "rally" in capsys.readouterr().out
    assert main(["run", "--task", "rally", "--episodes", "1", "--num-envs", "2"]) == 0
    assert "rally" in capsys.readouterr().out
    path = tmp_path / "rally.mcap"
    assert main(["record", "--task", "rally", "--out", str(path), "--episodes", "1"]) == 0
    assert main(["replay", str(path), "--verify"]) == 0
    assert "exact" in capsys.readouterr().out

    import gymnasium

    swarm_mj.register_envs()
    vec = gymnasium.make_vec("swarm_mj/Rally-v1", num_envs=2, seed=1)
    assert vec.reset()[0].shape == (2, 4, 18)

    from pettingzoo.test import parallel_api_test

    parallel_api_test(swarm_mj.parallel_env("rally", seed=0, max_steps=20), num_cycles=25)

    from training import train as train_cli
    from training.config import TrainConfig

    config = TrainConfig.from_dict(
        dict(task="rally", num_envs=2, max_steps=5, rollout_steps=5, width=16, num_epochs=1)
        | dict(minibatch_size=20, eval_every=1, eval_episodes=2, threads=1, steps=20)
    )
    train_cli.train(config, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "eval.jsonl").is_file()


def test_a_plugin_is_found_at_import_in_a_fresh_process(plugins):
    _install_rally(plugins)
    code = "import swarm_mj; e = swarm_mj.make_env('rally'); print(e.task.version)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={"PYTHONPATH": str(plugins), "PATH": "", "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "rally-v1"


BROKEN = {
    "import error": (
        {"nothing": "broken_import:Nothing"},
        {"broken_import.py": "import numpyy\n"},
        "task plugin 'nothing' (broken_import:Nothing in broken-pkg) does not import "
        "(ModuleNotFoundError: No module named 'numpyy'): fix or uninstall broken-pkg",
    ),
    "a built-in's name": (
        {"discovery": "broken_clash:Clash"},
        {"broken_clash.py": "Clash = None\n"},
        "task plugin 'discovery' (broken_clash:Clash in broken-pkg) is named like the "
        "built-in task 'discovery': give its entry point and its task another name",
    ),
    "not a task class": (
        {"helper": "broken_contract:helper"},
        {"broken_contract.py": "def helper():\n    pass\n"},
        "task plugin 'helper' (broken_contract:helper in broken-pkg) misses the task "
        "contract: <function helper",
    ),
    "no reward": (
        {"lazy": "broken_lazy:Lazy"},
        {
            "broken_lazy.py": """
            from swarm_mj.tasks import Task, TaskConfig
            class Lazy(Task):
                name, version, Config = "lazy", "lazy-v1", TaskConfig
            """
        },
        "task plugin 'lazy' (broken_lazy:Lazy in broken-pkg) misses the task contract: it "
        "does not define reward(), which returns its named reward terms",
    ),
    "wrong version": (
        {"odd": "broken_odd:Odd"},
        {
            "broken_odd.py": """
            from swarm_mj.tasks import Task, TaskConfig
            class Odd(Task):
                name, version, Config = "odd", "odd-1", TaskConfig
                def reward(self):
                    return {}, {}
            """
        },
        "task plugin 'odd' (broken_odd:Odd in broken-pkg) misses the task contract: "
        "version = 'odd-1': give it 'odd-vN' (N the version number)",
    ),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_plugin_gives_one_line_naming_it_and_built_ins_work(plugins, case, capsys):
    entry_points, files, message = BROKEN[case]
    _install(plugins, "broken-pkg", entry_points, files)
    with pytest.warns(tasks.TaskPluginWarning) as warned:
        assert _load(plugins) == {}
    (name,) = entry_points
    assert len(warned) == 1 and str(warned[0].message).startswith(message)
    assert "\n" not in PLUGIN_ERRORS[name]
    assert TASKS.keys() == BUILTIN_TASKS  # nothing half-registered
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0)  # the built-ins work
    env.reset()
    env.step(np.zeros((2, 4, 2), np.float32))
    if name not in BUILTIN_TASKS:
        with pytest.raises(TaskPluginError) as err:
            swarm_mj.make_env(name)
        assert str(err.value).startswith(message)
        from swarm_mj.cli import main

        assert main(["run", "--task", name]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert _load(plugins) == {}  # said once: a second load skips it
