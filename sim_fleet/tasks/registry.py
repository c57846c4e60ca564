"""The registry of tasks by name."""

from __future__ import annotations

from sim_fleet.tasks.base import Task
from sim_fleet.tasks.library import Handover, PackItems, PickPlace

TASKS: dict[str, Task] = {task.name: task for task in (PickPlace(), PackItems(), Handover())}


class UnknownTaskError(KeyError):
    """No task of that name; the message lists the valid names."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name
        self.valid = tuple(TASKS)

    def __str__(self) -> str:
        return f"unknown task {self.name!r}; valid tasks are {list(self.valid)}"


def get_task(name: str) -> Task:
    """The task registered under `name`.

    Raises:
        UnknownTaskError: listing the valid names.
    """
    try:
        return TASKS[name]
    except KeyError:
        raise UnknownTaskError(name) from None


def list_tasks() -> list[Task]:
    """All registered tasks, in registration order."""
    return list(TASKS.values())
