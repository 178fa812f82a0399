"""Every Python example in the README and the docs runs, so an example cannot drift from
the API (docs/index.md, "These docs").

Each ```python block of a page is one test, run as written in a fresh namespace inside a
temporary working folder (with a ``logs/``, as a checkout has). An HTML comment on the
line before the block (invisible on the page) says how to run it, words separated by
spaces:

- ``slow``: marked slow (excluded by default; ``pytest -m slow``);
- ``continues``: runs after the page's previous Python block, in its namespace;
- ``fixture=NAME[,NAME]``: what it needs first, from FIXTURES below (a file it reads, a
  plugin installed);
- ``excerpt=PATH``: not run, but it must be a verbatim excerpt of the file PATH;
- ``skip=WHY``: not run (say why; kept for examples that cannot run in a test at all).

    <!-- example: slow fixture=p.mcap -->

An example that needs an optional extra that is missing (it imports a module that is not
installed, or a view says its library is missing) is skipped, naming the module.

The commands a page shows (``swarm-mj CMD ...``, ``python -m MODULE ...``, in shell blocks
and inline code) are not run, but every ``--flag`` they use must appear in their
command's ``--help``. The code blocks of the module docstrings (the API reference shows
them) run in their module's namespace, or are listed in SKETCHES with the reason.
"""

from __future__ import annotations

import ast
import importlib.util
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(
    {
        ROOT / "README.md",
        ROOT / "assets" / "robots" / "README.md",
        *(ROOT / "docs").rglob("*.md"),
    }
)
FENCE = re.compile(r"^```(\w*)\s*$")
ANNOTATION = re.compile(r"^<!--\s*example:(.*?)-->\s*$")


@dataclass
class Example:
    page: Path
    line: int  # of the first code line, 1-based
    language: str
    code: str
    options: dict[str, str] = field(default_factory=dict)
    before: list[Example] = field(default_factory=list)  # run first (`continues`)

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def _options(text: str) -> dict[str, str]:
    words = {}
    for word in text.split():
        key, _, value = word.partition("=")
        words[key] = value
    return words


def collect(page: Path) -> list[Example]:
    """The fenced code blocks of a page, with their annotations."""
    lines = page.read_text().splitlines()
    examples: list[Example] = []
    i = 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if not match or not match.group(1):
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        back = i - 1
        while back >= 0 and not lines[back].strip():
            back -= 1
        note = ANNOTATION.match(lines[back]) if back >= 0 else None
        examples.append(
            Example(
                page,
                i + 2,
                match.group(1),
                "\n".join(lines[i + 1 : end]) + "\n",
                _options(note.group(1)) if note else {},
            )
        )
        i = end + 1
    python = [e for e in examples if e.language in ("python", "py")]
    for previous, example in zip(python, python[1:], strict=False):
        if "continues" in example.options:
            example.before = [*previous.before, previous]
    return examples


ALL = [e for page in PAGES for e in collect(page)]
PYTHON = [e for e in ALL if e.language in ("python", "py")]


def _robot_readme_xml() -> str:
    """The worked example of the robot contract (assets/robots/README.md)."""
    (xml,) = [e for e in ALL if e.page == ROOT / "assets/robots/README.md" and e.language == "xml"]
    return xml.code


def _my_bot(tmp_path: Path, monkeypatch) -> None:
    for name in ("my_bot.xml", "path/to/my_bot.xml"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(_robot_readme_xml())


def _p_mcap(tmp_path: Path, monkeypatch) -> None:
    """What `swarm-mj record --task pursuit --num-envs 4 --out p.mcap` writes, shorter."""
    from swarm_mj.cli import main

    argv = ["record", "--task", "pursuit", "--num-envs", "4", "--episodes", "1"]
    assert main([*argv, "--max-steps", "20", "--out", str(tmp_path / "p.mcap")]) == 0


def _rally(tmp_path: Path, monkeypatch) -> None:
    """The rally plugin of docs/write-a-task.md, installed as pip leaves it."""
    import gymnasium as gym

    import swarm_mj
    from swarm_mj import tasks

    site = tmp_path / "site"
    src = ROOT / "docs/examples/rally_task/rally_task/__init__.py"
    (site / "rally_task").mkdir(parents=True)
    (site / "rally_task/__init__.py").write_text(src.read_text())
    info = site / "rally_task-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rally-task\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[swarm_mj.tasks]\nrally = rally_task:Rally\n")
    monkeypatch.syspath_prepend(str(site))
    before = dict(tasks.TASKS)
    tasks.load_plugins()
    swarm_mj.register_envs()
    yield
    tasks.TASKS.clear()
    tasks.TASKS.update(before)
    gym.registry.pop("swarm_mj/Rally-v1", None)
    for module in [m for m in sys.modules if m.startswith("rally_task")]:
        del sys.modules[module]


def _policy_onnx(tmp_path: Path, monkeypatch) -> None:
    """What `swarm-mj export RUN --out policy.onnx` writes, of a tiny Discovery run."""
    for module in ("onnx", "onnxscript", "onnxruntime"):
        pytest.importorskip(module, reason=f"needs {module}, an optional extra")
    from swarm_mj.cli import main

    run = str(tmp_path / "run")
    tiny = "--num-envs 4 --max-steps 20 --rollout-steps 20 --width 16 --num-epochs 1"
    tiny += " --minibatch-size 80 --eval-every 0 --steps 80 --threads 1 --quiet --no-tensorboard"
    assert main(["train", "--task", "discovery", *tiny.split(), "--out", run]) == 0
    assert main(["export", run, "--out", str(tmp_path / "policy.onnx")]) == 0


def _team_onnx(tmp_path: Path, monkeypatch) -> None:
    """`swarm-mj export RUN --out team.onnx` of a tiny mixed-team (2 disc + 2 diffdrive) run."""
    for module in ("onnx", "onnxscript", "onnxruntime"):
        pytest.importorskip(module, reason=f"needs {module}, an optional extra")
    from swarm_mj.cli import main

    run = str(tmp_path / "team-run")
    tiny = "--num-envs 2 --max-steps 16 --rollout-steps 16 --width 16 --num-epochs 1"
    tiny += " --minibatch-size 64 --eval-every 0 --steps 32 --threads 1 --quiet --no-tensorboard"
    argv = ["train", "--task", "discovery", "--robot", "disc:2,diffdrive:2", *tiny.split()]
    assert main([*argv, "--out", run]) == 0
    assert main(["export", run, "--out", str(tmp_path / "team.onnx")]) == 0


FIXTURES = {
    "my_bot.xml": _my_bot,
    "p.mcap": _p_mcap,
    "rally": _rally,
    "policy.onnx": _policy_onnx,
    "team.onnx": _team_onnx,
}


def _missing(name: str | None) -> str | None:
    """The top-level module of `name` when it is not installed."""
    if not name:
        return None
    top = name.split(".")[0]
    return top if importlib.util.find_spec(top) is None else None


def _skip_if_missing_imports(code: str) -> None:
    for node in ast.walk(ast.parse(code)):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [node.module]
        for name in names:
            if missing := _missing(name):
                pytest.skip(f"needs {missing}, an optional extra that is not installed")


def _missing_cause(err: BaseException) -> str | None:
    """A module that the chain of `err` says is missing and is not installed."""
    while err is not None:
        if isinstance(err, ImportError) and (missing := _missing(err.name)):
            return missing
        err = err.__cause__ or err.__context__
    return None


def _params(examples: list[Example]):
    for example in examples:
        marks = [pytest.mark.slow] if "slow" in example.options else []
        yield pytest.param(example, id=example.id, marks=marks)


@pytest.mark.parametrize("example", list(_params(PYTHON)))
def test_example_runs(example: Example, tmp_path, monkeypatch):
    if "skip" in example.options:
        pytest.skip(example.options["skip"] or "marked skip")
    if "excerpt" in example.options:
        source = (ROOT / example.options["excerpt"]).read_text()
        assert example.code in source, f"{example.id} is not an excerpt of its file"
        return
    chain = [*example.before, example]
    for part in chain:
        _skip_if_missing_imports(part.code)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "logs").mkdir()  # as in a checkout, where the examples run from
    names = [n for part in chain for n in part.options.get("fixture", "").split(",") if n]
    finalizers = []
    for name in dict.fromkeys(names):
        result = FIXTURES[name](tmp_path, monkeypatch)
        if result is not None:  # a generator: set up now, tear down after
            next(result)
            finalizers.append(result)
    namespace: dict = {"__name__": "__docs_example__"}
    try:
        for part in chain:
            exec(compile(part.code, part.id, "exec"), namespace)
    except Exception as err:
        if missing := _missing_cause(err):
            pytest.skip(f"needs {missing}, an optional extra that is not installed")
        raise
    finally:
        for finalizer in finalizers:
            next(finalizer, None)


def test_the_examples_are_found():
    """The collector sees the README's and the docs' examples (a broken fence or pattern
    would otherwise make every test above vanish silently)."""
    pages = {e.page.name for e in PYTHON}
    assert {"README.md", "index.md", "env.md", "recording.md"} <= pages
    assert all(set(e.options) <= {"slow", "continues", "fixture", "excerpt", "skip"} for e in ALL)
    assert all(
        name in FIXTURES for e in ALL for name in e.options.get("fixture", "").split(",") if name
    )


# The commands the pages show, in shell blocks and in inline code: every --flag they use
# must be one their command's --help lists (so a renamed or dropped flag fails here).
COMMAND = re.compile(r"^(swarm-mj [a-z][\w-]*|python -m [\w.]+(?: [a-z][\w-]*)?)")
INLINE = re.compile(r"`((?:swarm-mj|python -m) [^`]+)`")
HISTORY = ("docs/history/", "docs/results.md", "docs/preregistration.md")  # records, not help


def _commands(page: Path) -> list[str]:
    text = page.read_text()
    found = [" ".join(m.group(1).split()) for m in INLINE.finditer(text)]
    for example in collect(page):
        if example.language in ("bash", "sh"):
            for line in example.code.replace("\\\n", " ").splitlines():
                found.append(" ".join(line.split(" #")[0].split()))
    return [c for c in found if COMMAND.match(c)]


def _help(command: str) -> str:
    """The --help text of `swarm-mj CMD` or `python -m MODULE [SUBCOMMAND]`."""
    import contextlib
    import io
    import runpy

    words = command.split()
    out = io.StringIO()
    if words[0] == "swarm-mj":
        from swarm_mj.cli import main

        run, argvs = (lambda argv: main(argv)), [[words[1], "--help"]]
    else:
        module = words[2]

        def run(argv):
            saved = sys.argv
            sys.argv = [module, *argv]
            try:
                runpy.run_module(module, run_name="__main__", alter_sys=False)
            finally:
                sys.argv = saved

        argvs = [[*words[3:4], "--help"], ["--help"]] if len(words) > 3 else [["--help"]]
    for argv in argvs:
        out.seek(0)
        out.truncate()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            try:
                run(argv)
            except SystemExit as exit:
                if exit.code in (0, None):
                    return out.getvalue()
    raise AssertionError(f"`{command} --help` does not run")


@pytest.mark.parametrize(
    "page",
    [p for p in PAGES if not str(p.relative_to(ROOT)).startswith(HISTORY) and _commands(p)],
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_every_flag_of_a_shown_command_exists(page: Path):
    helps: dict[str, str] = {}
    wrong = []
    for command in _commands(page):
        key = COMMAND.match(command).group(1)
        if key not in helps:
            helps[key] = _help(key)
        for flag in re.findall(r"(?<![\w-])(--[a-z][\w-]*)", command):
            if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", helps[key]):
                wrong.append(f"{command!r}: {flag}")
    assert not wrong, f"{page.relative_to(ROOT)} shows flags their command lacks: {wrong}"


# The API reference renders the module docstrings, and a few hold code after `::`. Each
# that parses as Python runs in its module's namespace (as a doctest would), unless it is a
# sketch listed here with the reason; a new one must be one or the other.
SKETCHES = {
    "swarm_mj.benchmarl": "a full default BenchMARL run; docs/env.md's example is its tested form",
    "swarm_mj.gym_register": "the call of docs/env.md's Gymnasium example, tested there",
    "swarm_mj.record.reader": "reads the file of the writer's sketch",
    "swarm_mj.record.writer": "a loop sketch (`while ...:`, a `policy`); tests/test_record.py",
    "swarm_mj.tasks.base": "the order of the env's calls, not code to run",
}


def _docstring_blocks() -> list[tuple[str, str]]:
    """(module, code) of each literal block of a module docstring (read from the source, so
    nothing is imported) that parses as Python."""
    import textwrap

    found = []
    for path in sorted([*(ROOT / "swarm_mj").rglob("*.py"), *(ROOT / "training").rglob("*.py")]):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        lines = (ast.get_docstring(ast.parse(path.read_text())) or "").splitlines()
        for i, line in enumerate(lines):
            if not line.rstrip().endswith("::"):
                continue
            end = i + 1
            while end < len(lines) and (not lines[end].strip() or lines[end].startswith(" ")):
                end += 1
            code = textwrap.dedent("\n".join(lines[i + 1 : end])).strip() + "\n"
            try:
                ast.parse(code)
            except SyntaxError:
                continue  # a layout or a table, not code
            found.append((name, code))
    return found


def test_every_docstring_example_runs_or_is_a_listed_sketch(tmp_path, monkeypatch):
    import importlib

    monkeypatch.chdir(tmp_path)
    blocks = _docstring_blocks()
    assert blocks, "the collector finds no docstring examples"
    for name, code in blocks:
        if name in SKETCHES:
            continue
        namespace = dict(vars(importlib.import_module(name)))
        exec(compile(code, f"{name} docstring", "exec"), namespace)
    unused = set(SKETCHES) - {name for name, _ in blocks}
    assert not unused, f"listed as sketches but no longer in a docstring: {sorted(unused)}"
