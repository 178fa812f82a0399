"""The task registry matches the files in swarm_mj/tasks: one task a file, joined by itself."""

import importlib
import inspect
import pkgutil

import pytest

import swarm_mj.tasks as tasks
from swarm_mj.errors import UserError
from swarm_mj.tasks import TASKS, Task, get_task, register_task


def _task_classes_by_module() -> dict[str, list[type[Task]]]:
    """Every task (a Task subclass with its own name) defined in each module of the folder;
    shared bases such as ObstacleTask have no name and register nothing."""
    found = {}
    for info in pkgutil.iter_modules(tasks.__path__):
        module = importlib.import_module(f"swarm_mj.tasks.{info.name}")
        found[info.name] = [
            cls
            for _, cls in inspect.getmembers(module, inspect.isclass)
            if issubclass(cls, Task) and "name" in vars(cls) and cls.__module__ == module.__name__
        ]
    return found


def test_registry_is_the_task_files():
    by_module = _task_classes_by_module()
    task_files = {name for name, classes in by_module.items() if classes}
    assert set(TASKS) == task_files  # a task is named after its file
    for name, classes in by_module.items():
        assert len(classes) <= 1, f"{name}.py defines several tasks: one task a file"
        for cls in classes:
            assert TASKS[cls.name] is cls, f"{cls.__name__} is not decorated with @register_task"


def test_get_task_unknown_name_lists_the_registered_ones():
    with pytest.raises(UserError, match="unknown task 'nope'.*discovery, flocking, pursuit"):
        get_task("nope")


def test_a_second_task_under_a_taken_name_is_refused():
    class Impostor(Task):
        name = "discovery"

    with pytest.raises(TypeError, match="registered twice"):
        register_task(Impostor)
    assert TASKS["discovery"] is not Impostor
