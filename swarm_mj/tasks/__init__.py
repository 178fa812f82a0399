"""The task registry: one name, one class, one file in this folder, or a plugin.

A task file joins by itself: its class is decorated with ``@register_task``, and importing
this package imports every module in the folder, so adding a task is one new file.

A task in another installed package joins through an entry point of the group
``swarm_mj.tasks``, its name the task's name (docs/write-a-task.md)::

    [project.entry-points."swarm_mj.tasks"]
    sweep = "my_tasks.sweep:Sweep"

Plugins load after the built-in tasks, when this package is imported. A broken plugin (it
does not import, its name is a built-in task's, its class misses the task contract) is
kept out of the registry with one message naming it (``PLUGIN_ERRORS``): the built-in
tasks work, and asking for the broken task raises that message.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import pkgutil
import warnings

from swarm_mj.errors import UserError
from swarm_mj.tasks.base import TASKS, Task, TaskConfig, register_task


class UnknownTaskError(UserError):
    """A task name that no file in ``swarm_mj/tasks`` and no plugin registers."""


class TaskPluginError(UserError):
    """A task plugin (an entry point of ``swarm_mj.tasks``) that cannot be used."""


class TaskPluginWarning(UserWarning):
    """A broken task plugin, said once when it is skipped (the same line as its error)."""


ENTRY_POINT_GROUP = "swarm_mj.tasks"
"""The entry-point group through which other packages add tasks."""

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

BUILTIN_TASKS = frozenset(TASKS)
"""The tasks of this package's own files."""
PLUGIN_ERRORS: dict[str, str] = {}
"""Entry-point name -> the one-line error of a plugin that could not be loaded."""


def load_plugins() -> dict[str, type[Task]]:
    """Register the task of every ``swarm_mj.tasks`` entry point not registered yet (run
    at import; call again after installing a plugin in a running process). Returns the
    tasks it registered; a broken plugin's message goes to ``PLUGIN_ERRORS``."""
    added = {}
    for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if point.name in PLUGIN_ERRORS or (point.name in TASKS and point.name not in BUILTIN_TASKS):
            continue  # seen already
        try:
            cls = _load_plugin(point)
        except TaskPluginError as err:
            PLUGIN_ERRORS[point.name] = str(err)
            warnings.warn(str(err), TaskPluginWarning, stacklevel=2)
            continue
        added[point.name] = cls
    return added


def _load_plugin(point: importlib.metadata.EntryPoint) -> type[Task]:
    dist = getattr(point.dist, "name", None) or "an unknown package"
    where = f"task plugin {point.name!r} ({point.value} in {dist})"
    if point.name in BUILTIN_TASKS:
        raise TaskPluginError(
            f"{where} is named like the built-in task {point.name!r}: give its entry point "
            "and its task another name"
        )
    before = dict(TASKS)
    try:
        cls = point.load()
    except Exception as err:  # any failure of someone else's code: named, not raised
        TASKS.clear()
        TASKS.update(before)  # nothing half-registered stays
        raise TaskPluginError(
            f"{where} does not import ({type(err).__name__}: {err}): fix or uninstall {dist}"
        ) from None
    TASKS.clear()
    TASKS.update(before)  # the plugin's own @register_task, if any, is redone below
    problem = contract_problem(cls, point.name)
    if problem:
        raise TaskPluginError(f"{where} misses the task contract: {problem}")
    TASKS[point.name] = cls
    return cls


def contract_problem(cls: object, name: str) -> str | None:
    """What ``cls`` lacks of the task contract (``swarm_mj.tasks.base.Task``), or None."""
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        return f"{cls!r} is not a subclass of swarm_mj.tasks.Task"
    if getattr(cls, "name", None) != name:
        return f"its name is {getattr(cls, 'name', None)!r}, not the entry point's {name!r}"
    version = getattr(cls, "version", None)
    if not (isinstance(version, str) and version.startswith(f"{name}-v")):
        return f"version = {version!r}: give it '{name}-vN' (N the version number)"
    if not version.rsplit("-v", 1)[1].isdigit():
        return f"version = {version!r}: N in '{name}-vN' must be a whole number"
    config = getattr(cls, "Config", None)
    if not (
        isinstance(config, type)
        and issubclass(config, TaskConfig)
        and dataclasses.is_dataclass(config)
    ):
        return "Config must be a frozen dataclass subclassing swarm_mj.tasks.TaskConfig"
    if cls.reward is Task.reward:
        return "it does not define reward(), which returns its named reward terms"
    return None


load_plugins()


def get_task(name: str) -> type[Task]:
    """The task class registered under ``name``, or one clear error listing the names."""
    try:
        return TASKS[name]
    except KeyError:
        if name in PLUGIN_ERRORS:
            raise TaskPluginError(PLUGIN_ERRORS[name]) from None
        broken = f"; broken plugins: {', '.join(sorted(PLUGIN_ERRORS))}" if PLUGIN_ERRORS else ""
        raise UnknownTaskError(
            f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}{broken}"
        ) from None


__all__ = [
    "BUILTIN_TASKS",
    "ENTRY_POINT_GROUP",
    "PLUGIN_ERRORS",
    "TASKS",
    "Task",
    "TaskConfig",
    "TaskPluginError",
    "TaskPluginWarning",
    "UnknownTaskError",
    "contract_problem",
    "get_task",
    "load_plugins",
    "register_task",
]
