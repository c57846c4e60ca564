"""Task definitions for the Sonny workcell: descriptions, seeded layouts, progress detection.

Use `get_task(name)` or `list_tasks()`; `TaskProgress` follows an episode frame by frame
(`update_progresses`: many episodes at once, checked per task in numpy) and
`ScriptedExpert` (in `sim_fleet.tasks.expert`) solves a task from frames alone.
"""

from sim_fleet.tasks.base import Scene, Task, TaskProgress, update_progresses
from sim_fleet.tasks.registry import TASKS, UnknownTaskError, get_task, list_tasks

__all__ = [
    "TASKS",
    "Scene",
    "Task",
    "TaskProgress",
    "UnknownTaskError",
    "get_task",
    "list_tasks",
    "update_progresses",
]
