"""The paper's three tasks behind one contract (tasks.base.Task)."""

from __future__ import annotations

from vrx_sim.errors import ConfigurationError
from vrx_sim.tasks.base import Task, TaskStep
from vrx_sim.tasks.place import PlaceTask
from vrx_sim.tasks.push import PushTask
from vrx_sim.tasks.stack import StackTask

TASKS: dict[str, type[Task]] = {t.name: t for t in (PushTask, PlaceTask, StackTask)}


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ConfigurationError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}") from None


__all__ = ["TASKS", "PlaceTask", "PushTask", "StackTask", "Task", "TaskStep", "make_task"]
