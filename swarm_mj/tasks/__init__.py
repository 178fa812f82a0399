"""The task registry: one name, one class, one file in this folder."""

from __future__ import annotations

from swarm_mj.tasks.base import Task, TaskConfig
from swarm_mj.tasks.discovery import Discovery
from swarm_mj.tasks.flocking import Flocking
from swarm_mj.tasks.pursuit import Pursuit

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Flocking, Discovery, Pursuit)}


def get_task(name: str) -> type[Task]:
    """The task class registered under ``name``, or one clear error listing the names."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(
            f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}"
        ) from None


__all__ = ["TASKS", "Task", "TaskConfig", "get_task"]
