"""Task definitions for the Sonny workcell: descriptions, seeded layouts, progress detection.

Use `get_task(name)` or `list_tasks()`; `TaskProgress` follows an episode frame by frame and
`ScriptedExpert` (in `sim_fleet.tasks.expert`) solves a task from frames alone.
"""

from sim_fleet.tasks.base import Scene, Task, TaskProgress
from sim_fleet.tasks.registry import TASKS, UnknownTaskError, get_task, list_tasks

__all__ = ["TASKS", "Scene", "Task", "TaskProgress", "UnknownTaskError", "get_task", "list_tasks"]
