"""The documentation site builds with ``mkdocs build --strict`` (no broken link, anchor or
reference), shows every built-in task's spec, and renders the docstrings' tables."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_mj.tasks import BUILTIN_TASKS, TASKS

if importlib.util.find_spec("mkdocs") is None and not os.environ.get("CI"):  # CI has it
    pytest.skip("needs the docs extra: pip install -e '.[docs]'", allow_module_level=True)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs" / "_ext"))
from rst_docstrings import rst_to_markdown  # noqa: E402


def test_the_site_builds_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    tasks_page = (tmp_path / "tasks" / "index.html").read_text()
    for name in BUILTIN_TASKS:  # each spec rendered from its docstring, its table as a table
        first_line = sys.modules[TASKS[name].__module__].__doc__.splitlines()[0]
        version = re.search(r"``(\S+-v\d+)``", first_line).group(1)
        assert f"<code>{version}</code>" in tasks_page, name
    assert "<td>Termination</td>" in tasks_page
    assert (tmp_path / "api" / "index.html").exists()


def test_every_builtin_task_has_its_spec_on_the_tasks_page():
    page = (ROOT / "docs" / "tasks.md").read_text()
    for name in BUILTIN_TASKS:
        module = TASKS[name].__module__
        assert f"::: {module}\n" in page, f"docs/tasks.md lacks `::: {module}` (task {name!r})"


def test_a_simple_table_becomes_an_html_table():
    doc = """Title (``t-v1``).

=================  ==================================
Props              one marker, radius 0.05,
                   placed with the robots
Reward (global, summed over robots)
  ``closer``       previous minus current distance
Reward (global)    ``a``: +1 per catch
                   ``b``: shaping
=================  ==================================

Per step::

    task.control(t, rng)
"""
    out = rst_to_markdown(doc)
    assert "<tr><td>Props</td><td>one marker, radius 0.05, placed with the robots</td></tr>" in out
    assert '<tr><td colspan="2">Reward (global, summed over robots)</td></tr>' in out
    assert "<tr><td><code>closer</code></td><td>previous minus current distance</td></tr>" in out
    assert "<td><code>a</code>: +1 per catch<br><code>b</code>: shaping</td>" in out
    assert "Per step:\n\n    task.control(t, rng)" in out
    assert "=====" not in out


def test_every_link_of_the_readme_leads_to_a_file():
    """The README, the front page, is outside the site: its links are checked here."""
    text = (ROOT / "README.md").read_text()
    targets = [t.split("#")[0] for t in re.findall(r"\]\(([^)\s]+)\)", text)]
    broken = [t for t in targets if "://" not in t and t and not (ROOT / t).exists()]
    assert not broken, f"README.md links to missing files: {broken}"
