"""The task registry: one name, one class, one file in this folder.

A task file joins by itself: its class is decorated with ``@register_task``, and importing
this package imports every module in the folder, so adding a task is one new file.
"""

from __future__ import annotations

import importlib
import pkgutil

from swarm_mj.errors import UserError
from swarm_mj.tasks.base import TASKS, Task, TaskConfig, register_task


class UnknownTaskError(UserError):
    """A task name that no file in ``swarm_mj/tasks`` registers."""


for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")


def get_task(name: str) -> type[Task]:
    """The task class registered under ``name``, or one clear error listing the names."""
    try:
        return TASKS[name]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}"
        ) from None


__all__ = ["TASKS", "Task", "TaskConfig", "UnknownTaskError", "get_task", "register_task"]
